"""The robot side of the Unitree low-level protocol over UDP, with the MuJoCo leg behind it.

Every valid LowCmd is answered with exactly one LowState, sent to the command's source.
Malformed datagrams (wrong length, levelFlag or head, bad CRC) are counted and get no answer.

Clocks:
- lockstep: each valid command advances the physics by exactly one period, then the state
  is sent (deterministic, as fast as the peer sends);
- realtime: the physics advances one period per period of wall time under the newest
  command; each command is answered at once with the newest state.

Watchdog (realtime only; in lockstep simulated time only moves with commands): no valid
command for `watchdog` seconds puts the leg's motors in mode 0x00 (brake) until the next one.
"""

from __future__ import annotations

import json
import math
import selectors
import signal
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import codec
from .codec import MODE_BRAKE, N_MOTORS, Imu, LowState, MotorState
from .leg import AMBIENT_TEMPERATURE, BRAKE, IDLE, LegSim

LEG_INDEX = {"FR": 0, "FL": 1, "RR": 2, "RL": 3}
# The pose the other nine motors hold and report (hip, thigh, calf), rad: the A1's
# standing pose.
OTHER_LEGS_POSE = (0.0, 0.9, -1.8)
GRAVITY = 9.81
# Realtime: if the loop falls further behind than this, it drops the lost time instead of
# running the physics in a burst.
MAX_CATCH_UP = 0.1


@dataclass
class Stats:
    commands_received: int = 0
    states_sent: int = 0
    malformed: int = 0
    malformed_by_reason: dict[str, int] = field(default_factory=dict)
    watchdog_trips: int = 0
    late_periods_dropped: int = 0
    simulated_seconds: float = 0.0

    def count_malformed(self, reason: str) -> None:
        self.malformed += 1
        self.malformed_by_reason[reason] = self.malformed_by_reason.get(reason, 0) + 1

    def to_json(self) -> dict:
        return {
            "commands_received": self.commands_received,
            "states_sent": self.states_sent,
            "malformed": self.malformed,
            "malformed_by_reason": dict(sorted(self.malformed_by_reason.items())),
            "dropped_by_fault": 0,
            "watchdog_trips": self.watchdog_trips,
            "late_periods_dropped": self.late_periods_dropped,
            "simulated_seconds": self.simulated_seconds,
        }


def _reason(err: codec.DecodeError) -> str:
    text = str(err)
    for key in ("bytes, expected", "head", "levelFlag", "CRC"):
        if key in text:
            return {"bytes, expected": "length", "head": "head", "levelFlag": "level_flag", "CRC": "crc"}[key]
    return "other"


class LegServer:
    def __init__(
        self,
        sim: LegSim,
        robot: str = "a1",
        leg: str = "FR",
        clock: str = "lockstep",
        period: float = 0.001,
        watchdog: float | None = 0.1,
    ) -> None:
        if robot not in codec.ROBOTS:
            raise ValueError(f"unknown robot {robot!r}, expected one of {', '.join(codec.ROBOTS)}")
        if leg not in LEG_INDEX:
            raise ValueError(f"unknown leg {leg!r}, expected one of {', '.join(LEG_INDEX)}")
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"unknown clock {clock!r}, expected lockstep or realtime")
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period {period} s, expected a finite number > 0")
        self.sim = sim
        self.robot = robot
        self.first_motor = 3 * LEG_INDEX[leg]
        self.clock = clock
        self.period = period
        self.watchdog = watchdog
        self.stats = Stats()
        self.commands = [IDLE, IDLE, IDLE]
        self.modes = [codec.MODE_SERVO] * 3
        self.braking = False
        self.tick = 0
        self._last_valid: float | None = None
        self._state = self._compose()

    # One datagram in, at most one datagram out.
    def handle(self, data: bytes, now: float | None = None) -> bytes | None:
        try:
            cmd = codec.decode_low_cmd(data, self.robot)
        except codec.DecodeError as e:
            self.stats.count_malformed(_reason(e))
            return None
        self.stats.commands_received += 1
        self.commands = cmd.motors[self.first_motor : self.first_motor + 3]
        self.modes = [m.mode for m in self.commands]
        self._last_valid = time.monotonic() if now is None else now
        self.braking = False
        if self.clock == "lockstep":
            self.advance()
        self.stats.states_sent += 1
        return self._state

    def advance(self) -> None:
        """One period of physics under the current commands (brake while the watchdog holds)."""
        cmds = [BRAKE, BRAKE, BRAKE] if self.braking else self.commands
        self.sim.step(cmds, self.period)
        self.tick = (self.tick + round(self.period * 1000)) & 0xFFFFFFFF
        self.stats.simulated_seconds = self.sim.time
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
        motors = [MotorState(mode=0, temperature=0) for _ in range(N_MOTORS)]
        for slot in range(12):
            j = slot % 3
            if self.first_motor <= slot < self.first_motor + 3:
                i = slot - self.first_motor
                mode = MODE_BRAKE if self.braking else self.modes[i]
                motors[slot] = MotorState(
                    mode=mode, q=s.q[i], dq=s.dq[i], tau_est=s.tau_est[i],
                    q_raw=s.q[i], dq_raw=s.dq[i], temperature=s.temperature[i],
                )
            else:
                q = OTHER_LEGS_POSE[j]
                motors[slot] = MotorState(
                    mode=codec.MODE_SERVO, q=q, q_raw=q, temperature=int(AMBIENT_TEMPERATURE)
                )
        state = LowState(
            imu=Imu(accelerometer=(0.0, 0.0, GRAVITY), temperature=int(AMBIENT_TEMPERATURE)),
            motors=motors,
            tick=self.tick,
        )
        return codec.encode_low_state(state, self.robot)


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
    server: LegServer,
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
    ready(f"a1sim listening on {host}:{port} ({server.robot}, {server.clock})")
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
                timeout = max(0.0, next_tick - now)
            else:
                timeout = 0.05 if duration is None else min(0.05, max(0.0, start + duration - now))
            if sel.select(timeout):
                _drain(sock, server)
            if server.clock == "realtime":
                now = time.monotonic()
                if now - next_tick > MAX_CATCH_UP:
                    lost = int((now - next_tick) / server.period)
                    server.stats.late_periods_dropped += lost
                    next_tick += lost * server.period
                while now >= next_tick:
                    server.check_watchdog(now)
                    server.advance()
                    next_tick += server.period
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        sel.close()
        sock.close()
        if stats_json is not None:
            Path(stats_json).write_text(json.dumps(server.stats.to_json(), indent=2) + "\n")
    return server.stats


def _drain(sock: socket.socket, server: LegServer) -> None:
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
                pass
