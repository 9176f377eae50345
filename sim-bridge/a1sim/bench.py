"""python -m a1sim.bench: physics speed and lockstep round trip (numbers, not pass/fail).

Reports simulated seconds per wall second of the legs alone (no sockets), the server's work
per command (decode, one period, encode) in process, and the lockstep round trip through a
loopback socket to a server thread next to a bare UDP ping-pong of the same datagram sizes.
`--legs` picks the simulated legs (default FR, the numbers in sim-bridge/README.md).
"""

from __future__ import annotations

import argparse
import socket
import statistics
import threading
import time

from . import codec
from . import truth as truth_file
from .cli import DEFAULT_TRUTH
from .codec import LowCmd, MotorCmd
from .leg import RobotSim
from .model import LEGS, parse_legs
from .server import STANDING_POSE, RobotServer


def _servo_cmd(n_legs: int = 1) -> list[MotorCmd]:
    return [MotorCmd(q=q, dq=0.0, kp=30.0, kd=1.0) for q in STANDING_POSE] * n_legs


def physics_rate(truth, seconds: float, legs=("FR",)) -> float:
    sim = RobotSim(truth, legs, STANDING_POSE)
    cmd = _servo_cmd(len(sim.legs))
    n = int(seconds / 0.001)
    t0 = time.perf_counter()
    for _ in range(n):
        sim.step(cmd, 0.001)
    return n * 0.001 / (time.perf_counter() - t0)


def _servo_low_cmd(legs) -> LowCmd:
    """Every simulated leg held at the standing pose, each on its own slots."""
    cmd = LowCmd()
    for leg in legs:
        i = 3 * LEGS.index(leg)
        cmd.motors[i : i + 3] = _servo_cmd()
    return cmd


def server_work_us(truth, n: int, legs=("FR",)) -> float:
    server = RobotServer(RobotSim(truth, legs, STANDING_POSE))
    cmd = _servo_low_cmd(server.legs)
    raw = codec.encode_low_cmd(cmd)
    t0 = time.perf_counter()
    for _ in range(n):
        server.handle(raw)
    return (time.perf_counter() - t0) / n * 1e6


def _echo(sock: socket.socket, reply_for, stop: threading.Event) -> None:
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            data, addr = sock.recvfrom(2048)
        except TimeoutError:
            continue
        reply = reply_for(data)
        if reply is not None:
            sock.sendto(reply, addr)


def round_trip_us(reply_for, request: bytes, n: int) -> float:
    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", 0))
    stop = threading.Event()
    thread = threading.Thread(target=_echo, args=(srv, reply_for, stop), daemon=True)
    thread.start()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(5.0)
    addr = srv.getsockname()
    samples = []
    try:
        for _ in range(n):
            t0 = time.perf_counter()
            cli.sendto(request, addr)
            cli.recvfrom(2048)
            samples.append(time.perf_counter() - t0)
    finally:
        stop.set()
        thread.join()
        srv.close()
        cli.close()
    return statistics.median(samples) * 1e6


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m a1sim.bench", description=__doc__)
    p.add_argument("--truth", default=str(DEFAULT_TRUTH))
    p.add_argument("--seconds", type=float, default=2.0, help="simulated seconds for the physics rate")
    p.add_argument("-n", type=int, default=2000, help="commands per round-trip measurement")
    p.add_argument("--legs", type=parse_legs, default=("FR",), help="simulated legs: all or FR,FL,... (default FR)")
    args = p.parse_args()
    truth = truth_file.load(args.truth)
    legs = ",".join(args.legs)
    print(f"physics alone ({legs}, {truth.integrator_dt * 1e3:g} ms substeps): "
          f"{physics_rate(truth, args.seconds, args.legs):.1f} simulated s per wall s")
    print(f"server work per command (decode + 1 ms period + encode): {server_work_us(truth, args.n, args.legs):.0f} us")
    server = RobotServer(RobotSim(truth, args.legs, STANDING_POSE))
    cmd = codec.encode_low_cmd(LowCmd())
    state = bytes(771)
    bare = round_trip_us(lambda _data: state, cmd, args.n)
    lockstep = round_trip_us(server.handle, cmd, args.n)
    print(f"bare UDP ping-pong 610/771 B (threads, one process): median {bare:.0f} us")
    print(f"lockstep round trip: median {lockstep:.0f} us ({lockstep / bare:.1f}x the ping-pong)")


if __name__ == "__main__":
    main()
