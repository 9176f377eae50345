"""The setpoint client against the documented format: the golden datagram the Rust encoder
also writes, the errors a caller gets, and a real datagram socket round trip."""

from __future__ import annotations

import socket
import struct
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import a1legd_setpoints as sp  # noqa: E402

GOLDEN = Path(__file__).resolve().parent / "golden_setpoint.hex"

# The golden file's example (see its comment).
GOLDEN_Q = {"FR": [0.1, 0.8, -1.6], "RL": [-0.1, 0.9, -1.7]}
GOLDEN_DQ = {"FR": [0.5, -0.25, 1.0], "RL": [-0.5, 0.25, -1.0]}


def golden_bytes() -> bytes:
    lines = [
        line for line in GOLDEN.read_text().splitlines() if not line.lstrip().startswith("#")
    ]
    return bytes.fromhex("".join("".join(lines).split()))


def decode(datagram: bytes) -> dict:
    """An independent reading of the format, with struct only."""
    magic, version, flags, legs, reserved, sequence, after_us = struct.unpack_from(
        "<4sBBBBII", datagram
    )
    blocks = [
        list(struct.unpack_from("<12d", datagram, 16 + 96 * i))
        for i in range((len(datagram) - 16) // 96)
    ]
    return {
        "magic": magic,
        "version": version,
        "flags": flags,
        "legs": legs,
        "reserved": reserved,
        "sequence": sequence,
        "after_us": after_us,
        "blocks": blocks,
        "length": len(datagram),
    }


def test_encode_writes_the_golden_datagram():
    expected = golden_bytes()
    assert len(expected) == 208
    got = sp.encode(GOLDEN_Q, dq=GOLDEN_DQ, after_s=0.02, sequence=7)
    assert got.hex() == expected.hex()
    # The same point as 12 values with the legs named.
    flat = [0.1, 0.8, -1.6, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0, -0.1, 0.9, -1.7]
    flat_dq = [0.5, -0.25, 1.0] + [0.0] * 6 + [-0.5, 0.25, -1.0]
    assert sp.encode(flat, dq=flat_dq, legs=["FR", "RL"], after_s=0.02, sequence=7) == expected


def test_lengths_follow_the_flags():
    q = [0.0, 0.7, -1.5] * 4
    assert len(sp.encode(q)) == 112
    assert len(sp.encode(q, dq=[0.0] * 12)) == 208
    assert len(sp.encode(q, dq=[0.0] * 12, ddq=[0.0] * 12)) == 304
    fields = decode(sp.encode(q, dq=[0.0] * 12, ddq=[1.0] * 12))
    assert fields["flags"] == 0x03
    assert fields["legs"] == 0x0F


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"q": [0.0] * 11}, "11 values, expected 12"),
        ({"q": {"FR": [0.0, 0.7]}}, "2 values, expected 3"),
        ({"q": {"XX": [0.0, 0.7, -1.5]}}, "unknown leg 'XX'"),
        ({"q": [0.0] * 12, "legs": ["FR", "front"]}, "unknown leg 'front'"),
        ({"q": [0.0] * 12, "legs": ["FR", "FR"]}, "named twice"),
        ({"q": [0.0] * 12, "legs": []}, "no legs"),
        ({"q": {"FR": [0.0, 0.7, -1.5]}, "legs": ["FL"]}, "no values for leg FL"),
        ({"q": [0.0] * 12, "ddq": [0.0] * 12}, "accelerations need velocities"),
        ({"q": [0.0] * 12, "dq": [0.0] * 13}, "dq: 13 values"),
        ({"q": [0.0] * 12, "after_s": -0.1}, "after_s must be"),
        ({"q": [0.0] * 12, "after_s": 5000.0}, "beyond what the format carries"),
    ],
)
def test_wrong_arguments_are_refused_clearly(kwargs, message):
    with pytest.raises(ValueError, match=message):
        sp.encode(**kwargs)


def test_a_client_sends_datagrams_a_socket_can_read(tmp_path):
    path = tmp_path / "setpoints.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    server.settimeout(5.0)
    try:
        with sp.SetpointClient(str(path)) as client:
            assert client.send({"FL": [0.05, 0.7, -1.4]}, after_s=0.02) == 0
            assert (
                client.send(
                    [0.0, 0.7, -1.5] * 4,
                    dq=[0.1] * 12,
                    ddq=[-0.2] * 12,
                    legs=["FR", "RR"],
                )
                == 1
            )
            with pytest.raises(ValueError):
                client.send([0.0] * 3)
            # A refused call uses no sequence number.
            assert client.send({"RL": [0.0, 0.7, -1.5]}) == 2
        first, second, third = (decode(server.recv(512)) for _ in range(3))
    finally:
        server.close()

    assert first["magic"] == b"A1SP"
    assert (first["version"], first["reserved"]) == (1, 0)
    assert (first["flags"], first["legs"], first["length"]) == (0, 0b0010, 112)
    assert (first["sequence"], first["after_us"]) == (0, 20000)
    assert first["blocks"][0] == [0.0] * 3 + [0.05, 0.7, -1.4] + [0.0] * 6

    assert (second["flags"], second["legs"], second["length"]) == (3, 0b0101, 304)
    assert (second["sequence"], second["after_us"]) == (1, 0)
    q, dq, ddq = second["blocks"]
    assert q == [0.0, 0.7, -1.5] + [0.0] * 3 + [0.0, 0.7, -1.5] + [0.0] * 3
    assert dq == [0.1] * 3 + [0.0] * 3 + [0.1] * 3 + [0.0] * 3
    assert ddq == [-0.2] * 3 + [0.0] * 3 + [-0.2] * 3 + [0.0] * 3

    assert (third["sequence"], third["legs"]) == (2, 0b1000)

