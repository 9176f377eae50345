"""The robot side of the Unitree low-level protocol over UDP, with the MuJoCo legs behind it.

The simulated legs (any set of the four, see leg.RobotSim) take their motor records from
every command: leg FR slots 0-2, FL 3-5, RR 6-8, RL 9-11 (hip, thigh, calf); the motors of
the legs not simulated report the standing pose and echo their commanded mode.

Every valid LowCmd is answered with exactly one LowState, sent to the command's source.
Malformed datagrams (wrong length, levelFlag or head, bad CRC) are counted and get no answer.

Clocks:
- lockstep: each valid command advances the physics by exactly one period, then the state
  is sent (deterministic, as fast as the peer sends);
- realtime: the physics advances one period per period of wall time under the newest
  command; each command is answered at once with the newest state.

Watchdog (realtime only; in lockstep simulated time only moves with commands; off unless
set): no valid command for `watchdog` seconds puts the simulated legs' motors in mode 0x00
(brake) until the next one. Before the first command they brake.

The behaviour, state contents and counters mirror crates/mock-motor (without its faults).
"""

from __future__ import annotations

import json
import math
import selectors
import signal
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from . import codec
from .codec import MODE_BRAKE, N_MOTORS, Imu, LowState, MotorState
from .leg import AMBIENT_TEMPERATURE, BRAKE, RobotSim
from .model import LEGS, leg_set

LEG_INDEX = {leg: i for i, leg in enumerate(LEGS)}
# The pose the motors of the legs not simulated hold and report, and the simulated legs'
# default start (hip, thigh, calf), rad: mock-motor's STANDING_POSE.
STANDING_POSE = (0.0, 0.8, -1.5)
GRAVITY = 9.81
# A realtime server this many periods behind skips ahead instead of catching up.
MAX_LAG_PERIODS = 100
# The fault counters of mock-motor's stats; sim-bridge injects no faults, so they stay zero.
_FAULT_COUNTERS = ("dropped_by_fault", "blacked_out", "duplicated", "delayed", "reordered",
                   "corrupted", "truncated")


@dataclass
class Stats:
    """mock-motor's counters, written as the same JSON."""

    commands_received: int = 0
    states_sent: int = 0
    malformed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ("total", "wrong_length", "bad_head", "bad_crc", "bad_level_flag"), 0))
    time_simulated_s: float = 0.0
    watchdog_trips: int = 0
    overruns: int = 0
    send_errors: int = 0

    def count_malformed(self, kind: str) -> None:
        self.malformed["total"] += 1
        self.malformed[kind] += 1

    def to_json(self) -> dict:
        out = {
            "commands_received": self.commands_received,
            "states_sent": self.states_sent,
            "malformed": dict(self.malformed),
        }
        out.update(dict.fromkeys(_FAULT_COUNTERS, 0))
        out.update({
            "time_simulated_s": self.time_simulated_s,
            "watchdog_trips": self.watchdog_trips,
            "overruns": self.overruns,
            "send_errors": self.send_errors,
            "exited_by_fault": False,
        })
        return out


class RobotServer:
    """The robot behind `sim`'s legs. `legs`, if given, names them again (as the one-leg
    server's `leg` argument did) and must be the simulation's."""

    def __init__(
        self,
        sim: RobotSim,
        robot: str = "a1",
        legs: str | Iterable[str] | None = None,
        clock: str = "lockstep",
        period: float = 0.001,
        watchdog: float | None = None,
    ) -> None:
        if robot not in codec.ROBOTS:
            raise ValueError(f"unknown robot {robot!r}, expected one of {', '.join(codec.ROBOTS)}")
        if legs is not None and leg_set(legs) != sim.legs:
            raise ValueError(f"legs {','.join(leg_set(legs))} given, the simulation has {','.join(sim.legs)}")
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"unknown clock {clock!r}, expected lockstep or realtime")
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period {period} s, expected a finite number > 0")
        self.sim = sim
        self.robot = robot
        self.legs = sim.legs
        # The motor slot of each simulated joint (joint k of the simulation is slot
        # slots[k]), and the slots that only echo their mode.
        self.slots = [3 * LEG_INDEX[leg] + j for leg in self.legs for j in range(3)]
        self._echo_slots = [s for s in range(12) if s not in self.slots]
        self.clock = clock
        self.period = period
        self.watchdog = watchdog
        self.stats = Stats()
        self._brake = [BRAKE] * sim.n_joints
        self.commands = list(self._brake)
        # Modes echoed for the twelve leg motor slots (the other legs' echo their command).
        self.modes = [MODE_BRAKE] * 12
        self.braking = False
        self.periods = 0
        self._last_valid: float | None = None
        self._period_ns = round(period * 1e9)
        self._writer = _template(robot)
        self._state = self._compose()

    # One datagram in, at most one datagram out.
    def handle(self, data: bytes, now: float | None = None) -> bytes | None:
        try:
            self.commands, modes = codec.decode_motor_commands(data, self.robot, self.slots)
        except codec.DecodeError as e:
            self.stats.count_malformed(e.kind)
            return None
        self.stats.commands_received += 1
        self.modes = list(modes)
        self._last_valid = time.monotonic() if now is None else now
        self.braking = False
        if self.clock == "lockstep":
            self.advance()
        else:
            self._state = self._compose()
        self.stats.states_sent += 1
        return self._state

    def advance(self) -> None:
        """One period of physics under the current commands (brake while the watchdog holds)."""
        cmds = self._brake if self.braking else self.commands
        self.sim.step(cmds, self.period)
        self.periods += 1
        self.stats.time_simulated_s = self.sim.time
        self._state = self._compose()

    def check_watchdog(self, now: float) -> None:
        if self.watchdog is None or self._last_valid is None or self.braking:
            return
        if now - self._last_valid > self.watchdog:
            self.braking = True
            self.stats.watchdog_trips += 1
            self._state = self._compose()

    def _compose(self) -> bytes:
        s = self.sim.sensors()
        w = self._writer
        for i, slot in enumerate(self.slots):
            mode = MODE_BRAKE if self.braking else self.modes[slot]
            w.motor(slot, MotorState(
                mode=mode, q=s.q[i], dq=s.dq[i], tau_est=s.tau_est[i],
                q_raw=s.q[i], dq_raw=s.dq[i], temperature=s.temperature[i],
            ))
        for slot in self._echo_slots:
            w.mode(slot, self.modes[slot])
        # The robot's tick counts milliseconds of its own clock.
        return w.finish(self.periods * self._period_ns // 1_000_000)


# The name of the one-leg days: LegServer(LegSim(truth, "RL"), "a1", "RL") still works.
LegServer = RobotServer


def _template(robot: str) -> codec.StateWriter:
    """The parts of the state that do not change: static IMU, the other legs' pose."""
    motors = [MotorState(mode=0, temperature=0) for _ in range(N_MOTORS)]
    for slot in range(12):
        q = STANDING_POSE[slot % 3]
        motors[slot] = MotorState(mode=MODE_BRAKE, q=q, q_raw=q, temperature=int(AMBIENT_TEMPERATURE))
    state = LowState(
        imu=Imu(accelerometer=(0.0, 0.0, GRAVITY), temperature=int(AMBIENT_TEMPERATURE)),
        motors=motors,
    )
    return codec.StateWriter(state, robot)


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"listen address {text!r}, expected HOST:PORT (e.g. 127.0.0.1:8007)")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"listen address {text!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"listen address {text!r}: port {number} is not in 0..65535")
    return host, number


def serve(
    server: RobotServer,
    listen: tuple[str, int],
    duration: float | None = None,
    stats_json: Path | None = None,
    ready=print,
) -> Stats:
    """Runs until `duration` wall seconds have passed or SIGINT / SIGTERM; writes the stats."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(listen)
    sock.setblocking(False)
    host, port = sock.getsockname()[:2]
    ready(f"a1sim listening on {host}:{port} ({server.robot}, {server.clock}, legs {','.join(server.legs)})")
    stop = {"now": False}

    def on_signal(signum, frame):  # noqa: ARG001
        stop["now"] = True

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    start = time.monotonic()
    next_tick = start + server.period
    try:
        while not stop["now"]:
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            if server.clock == "realtime":
                # Every period that is due runs before the next command is answered.
                behind = int((now - next_tick) / server.period) if now > next_tick else 0
                if behind > MAX_LAG_PERIODS:
                    server.stats.overruns += behind
                    next_tick += behind * server.period
                while now >= next_tick:
                    server.check_watchdog(next_tick)
                    server.advance()
                    next_tick += server.period
                timeout = max(0.0, next_tick - time.monotonic())
            else:
                timeout = 0.05
            if duration is not None:
                timeout = min(timeout, max(0.0, start + duration - now))
            if sel.select(timeout):
                _drain(sock, server)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        sel.close()
        sock.close()
        if stats_json is not None:
            Path(stats_json).write_text(json.dumps(server.stats.to_json(), indent=2) + "\n")
    return server.stats


def _drain(sock: socket.socket, server: RobotServer) -> None:
    while True:
        try:
            data, addr = sock.recvfrom(2048)
        except (BlockingIOError, InterruptedError):
            return
        except ConnectionRefusedError:
            # An ICMP error from an earlier send to a peer that has gone; not a datagram.
            continue
        reply = server.handle(data)
        if reply is not None:
            try:
                sock.sendto(reply, addr)
            except OSError:
                # The peer vanished; the robot does not care either.
                server.stats.send_errors += 1
                server.stats.states_sent -= 1
