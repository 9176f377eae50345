"""Stream joint setpoints to a1legd over its local setpoint socket (no ROS needed).

Each call to ``SetpointClient.send`` sends one datagram: one point for one or more legs,
which the daemon checks against the joint limits and the legs it drives and hands to its
1 kHz loop. Nothing is answered: the daemon's status counts what it took and refused. The
format is documented in ``crates/a1legd-api/src/setpoint_wire.rs``.

Joints are in the order FR, FL, RR, RL, each hip, thigh, calf (12 values, rad), or given as
a dict of some legs, ``{"FR": [hip, thigh, calf], ...}``. Example, a 50 Hz loop::

    import math, time
    from a1legd_setpoints import SetpointClient

    with SetpointClient("/run/a1legd/setpoints.sock") as client:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10.0:
            t = time.monotonic() - t0
            thigh = 0.8 + 0.2 * math.sin(2 * math.pi * 0.5 * t)
            client.send({"FR": [0.0, thigh, -1.6]}, after_s=0.02)
            time.sleep(0.02)

Standard library only (CPython 3.11).
"""

from __future__ import annotations

import math
import socket
import struct
from collections.abc import Iterable, Mapping, Sequence
from typing import Union

DEFAULT_PATH = "/run/a1legd/setpoints.sock"
MAGIC = b"A1SP"
VERSION = 1
FLAG_VELOCITIES = 0x01
FLAG_ACCELERATIONS = 0x02
LEGS = ("FR", "FL", "RR", "RL")
JOINTS_PER_LEG = 3
JOINTS = len(LEGS) * JOINTS_PER_LEG
MAX_AFTER_US = 2**32 - 1

_HEADER = struct.Struct("<4sBBBBII")
_BLOCK = struct.Struct(f"<{JOINTS}d")

Values = Union[Sequence[float], Mapping[str, Sequence[float]]]


def _leg_names(legs: Iterable[str]) -> list[str]:
    names = list(legs)
    for name in names:
        if name not in LEGS:
            raise ValueError(f"unknown leg {name!r}: the legs are {', '.join(LEGS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"a leg named twice in {names}")
    return names


def _block(what: str, values: Values, legs: list[str]) -> list[float]:
    """The 12 values of ``values`` (a list of 12, or a dict by leg), zeros for legs not in
    ``legs``."""
    out = [0.0] * JOINTS
    if isinstance(values, Mapping):
        _leg_names(values.keys())
        for leg in legs:
            if leg not in values:
                raise ValueError(f"{what}: no values for leg {leg}")
            part = list(values[leg])
            if len(part) != JOINTS_PER_LEG:
                raise ValueError(
                    f"{what}[{leg!r}]: {len(part)} values, expected {JOINTS_PER_LEG} "
                    "(hip, thigh, calf)"
                )
            at = LEGS.index(leg) * JOINTS_PER_LEG
            out[at : at + JOINTS_PER_LEG] = [float(v) for v in part]
        return out
    flat = list(values)
    if len(flat) != JOINTS:
        raise ValueError(
            f"{what}: {len(flat)} values, expected {JOINTS} (FR, FL, RR, RL; hip, thigh, "
            "calf each) or a dict by leg"
        )
    for leg in legs:
        at = LEGS.index(leg) * JOINTS_PER_LEG
        out[at : at + JOINTS_PER_LEG] = [float(v) for v in flat[at : at + JOINTS_PER_LEG]]
    return out


def encode(
    q: Values,
    dq: Values | None = None,
    ddq: Values | None = None,
    legs: Iterable[str] | None = None,
    after_s: float = 0.0,
    sequence: int = 0,
) -> bytes:
    """One setpoint datagram.

    ``q``, ``dq`` and ``ddq`` (positions rad, velocities rad/s, accelerations rad/s^2) are
    each 12 values or a dict by leg. ``legs`` are the legs the point is for; by default the
    dict's legs, or all four for a list of 12. ``after_s``: the point is due this long after
    it arrives. Accelerations need velocities.
    """
    if legs is None:
        legs = list(q.keys()) if isinstance(q, Mapping) else list(LEGS)
    names = _leg_names(legs)
    if not names:
        raise ValueError("no legs: a setpoint is for at least one leg")
    if ddq is not None and dq is None:
        raise ValueError("accelerations need velocities (the format has no accelerations alone)")
    if not math.isfinite(after_s) or after_s < 0.0:
        raise ValueError(f"after_s must be a finite time >= 0, not {after_s}")
    after_us = round(after_s * 1e6)
    if after_us > MAX_AFTER_US:
        raise ValueError(
            f"after_s {after_s} is beyond what the format carries ({MAX_AFTER_US} us)"
        )
    if not 0 <= sequence <= 2**32 - 1:
        raise ValueError(f"sequence {sequence} does not fit in 32 bits")
    flags = 0
    blocks = [_block("q", q, names)]
    if dq is not None:
        flags |= FLAG_VELOCITIES
        blocks.append(_block("dq", dq, names))
    if ddq is not None:
        flags |= FLAG_ACCELERATIONS
        blocks.append(_block("ddq", ddq, names))
    legs_byte = sum(1 << LEGS.index(leg) for leg in names)
    header = _HEADER.pack(MAGIC, VERSION, flags, legs_byte, 0, sequence, after_us)
    return header + b"".join(_BLOCK.pack(*b) for b in blocks)


class SetpointClient:
    """Sends setpoint datagrams to the daemon's setpoint socket at ``path``."""

    def __init__(self, path: str = DEFAULT_PATH) -> None:
        self.path = str(path)
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sequence = 0

    def send(
        self,
        q: Values,
        dq: Values | None = None,
        ddq: Values | None = None,
        legs: Iterable[str] | None = None,
        after_s: float = 0.0,
    ) -> int:
        """Sends one point (see ``encode``); returns the sequence number it carried."""
        sequence = self._sequence
        datagram = encode(q, dq, ddq, legs=legs, after_s=after_s, sequence=sequence)
        # Sent to the path each time (not connected): a restarted daemon's new socket is
        # found without reopening the client.
        self._socket.sendto(datagram, self.path)
        self._sequence = (sequence + 1) % 2**32
        return sequence

    def close(self) -> None:
        self._socket.close()

    def __enter__(self) -> SetpointClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
