"""The Python codec against the bytes the real Unitree SDK produced (tests/data/)."""

from __future__ import annotations

import json
import struct

import pytest
from conftest import DATA

from a1sim import codec
from a1sim.codec import POS_STOP_F, VEL_STOP_F, DecodeError, LowCmd, MotorCmd
from a1sim.crc import crc32_words, crc32_words_reference, crc_words_of


def data(name: str) -> bytes:
    return (DATA / name).read_bytes()


# Vectors from the wire-format document (checked there against the SDK's own routine).
CRC_VECTORS = [
    (b"", 0xFFFFFFFF),
    (bytes(4), 0xC704DD7B),
    (b"\xff" * 4, 0x00000000),
    (bytes([1, 2, 3, 4]), 0x1DABE74F),
    (bytes(range(8)), 0x9C08808D),
    (bytes(4 * 151), 0xC0038EC9),
    (bytes(4 * 191), 0xC54DCDDD),
    (bytes(4 * 152), 0xE7CD1C3B),
]


@pytest.mark.parametrize("payload,expected", CRC_VECTORS)
def test_crc_vectors(payload, expected):
    assert crc32_words(payload, len(payload) // 4) == expected
    assert crc32_words_reference(crc_words_of(payload)) == expected


def test_fast_crc_equals_bitwise_definition_on_fixture_bytes():
    for name in ("a1_lowcmd_init.bin", "a1_lowcmd_values.bin", "a1_state.bin"):
        raw = data(name)
        n = len(raw) // 4 - 1
        assert crc32_words(raw, n) == crc32_words_reference(crc_words_of(raw[: 4 * n]))


def test_stored_crcs_of_the_command_fixtures():
    assert struct.unpack_from("<I", data("a1_lowcmd_init.bin"), 606)[0] == 0x1359692F
    assert crc32_words(data("a1_lowcmd_init.bin"), 151) == 0x1359692F
    assert crc32_words(data("a1_lowcmd_values.bin"), 151) == 0x297D9CA7


def test_init_command_encodes_to_the_sdk_bytes():
    assert codec.encode_low_cmd(LowCmd()) == data("a1_lowcmd_init.bin")
    cmd = codec.decode_low_cmd(data("a1_lowcmd_init.bin"))
    assert cmd.level_flag == 0xFF
    for m in cmd.motors:
        assert (m.mode, m.tau, m.kp, m.kd) == (0x0A, 0.0, 0.0, 0.0)
        assert m.q == pytest.approx(POS_STOP_F, rel=1e-7) and m.dq == VEL_STOP_F


def values_command() -> LowCmd:
    cmd = LowCmd(comm_version=0x0102, robot_id=0x0304, sn=0x05060708, bandwidth=9)
    cmd.motors[0] = MotorCmd(0x0A, 1.0, -2.0, 1.5, 20.5, 0.7, (0x11111111, 0x22222222, 0x33333333))
    cmd.motors[1] = MotorCmd(0x00, -0.5, 0.25, -3.25, 1023.9, 2.0)
    cmd.motors[2] = MotorCmd(tau=200.0, kp=2000.0, kd=-1.0)
    cmd.led = [(0xA0 + i, 0xB0 + i, 0xC0 + i) for i in range(4)]
    cmd.wireless_remote = bytes(range(40))
    cmd.reserve = 0xDDCCBBAA
    return cmd


def test_values_command_decodes_to_what_the_sdk_was_given():
    cmd = codec.decode_low_cmd(data("a1_lowcmd_values.bin"))
    assert (cmd.comm_version, cmd.robot_id, cmd.sn, cmd.bandwidth) == (0x0102, 0x0304, 0x05060708, 9)
    m0, m1 = cmd.motors[0], cmd.motors[1]
    assert (m0.mode, m0.q, m0.dq, m0.tau, m0.kp, m0.kd) == (0x0A, 1.0, -2.0, 1.5, 20.5, 0.6875)
    assert m0.reserve == (0x11111111, 0x22222222, 0x33333333)
    assert (m1.mode, m1.q, m1.dq, m1.tau, m1.kd) == (0x00, -0.5, 0.25, -3.25, 2.0)
    assert m1.kp == 32764 / 32  # 1023.9 * 32 = 32764.8, truncated
    # Motor 2 as the SDK wrapped it: 200 N m went out as -56 N m.
    assert cmd.motors[2].tau == -56.0
    assert cmd.led == [(0xA0 + i, 0xB0 + i, 0xC0 + i) for i in range(4)]
    assert cmd.wireless_remote == bytes(range(40)) and cmd.reserve == 0xDDCCBBAA


def test_values_command_encodes_like_the_sdk_except_the_limited_motor():
    golden = data("a1_lowcmd_values.bin")
    ours = codec.encode_low_cmd(values_command())
    assert len(ours) == 610
    motor2 = slice(10 + 27 * 2, 10 + 27 * 3)
    # Everything but motor 2's record and the CRC is byte-identical.
    assert ours[: motor2.start] == golden[: motor2.start]
    assert ours[motor2.stop : 606] == golden[motor2.stop : 606]
    # Motor 2 is limited, not wrapped: tau 127.996, Kp 1023.97 (i16 max), Kd -1 representable.
    tau, kp, kd = struct.unpack_from("<hhh", ours, motor2.start + 9)
    assert (tau, kp, kd) == (32767, 32767, -16)
    assert codec.limited_fields(values_command()) == ["motor[2].tau", "motor[2].kp"]
    assert codec.decode_low_cmd(ours).motors[2].tau == pytest.approx(127.996, abs=1e-3)


def test_fixed_point_truncates_toward_zero_in_f32():
    assert codec.to_fixed(0.7, 16.0) == (11, False)
    assert codec.to_fixed(-0.7, 16.0) == (-11, False)
    assert codec.to_fixed(-1.0 / 512, 256.0) == (0, False)
    assert codec.to_fixed(-200.0, 256.0) == (-32768, True)
    with pytest.raises(ValueError, match="non-finite"):
        codec.to_fixed(float("nan"), 256.0)


def test_state_fixture_decodes_to_the_documented_values():
    st = codec.decode_low_state(data("a1_state.bin"))
    assert (st.level_flag, st.comm_version, st.robot_id, st.sn, st.bandwidth) == (0xFF, 0x0102, 0x0304, 0x05060708, 9)
    f32 = lambda x: struct.unpack("<f", struct.pack("<f", x))[0]  # noqa: E731
    assert st.imu.quaternion == tuple(map(f32, (0.1, 0.2, 0.3, 0.4)))
    assert st.imu.gyroscope == tuple(map(f32, (0.5, 0.6, 0.7)))
    assert st.imu.accelerometer == tuple(map(f32, (0.8, 0.9, 1.0)))
    assert st.imu.rpy == tuple(map(f32, (1.1, 1.2, 1.3)))
    assert st.imu.temperature == 33
    for i, m in enumerate(st.motors):
        assert (m.mode, m.q, m.dq, m.ddq, m.tau_est) == (0x0A, 0.5 + i, -1.0 - i, 100 + i, i + 1.0)
        assert (m.q_raw, m.dq_raw, m.ddq_raw, m.temperature) == (2.0 + i, 3.0 + i, -7 - i, 40 + i)
        assert m.reserve == (0xA0000000 + i, 0xB0000000 + i)
    assert st.foot_force == (10, 20, 30, 40)
    assert st.foot_force_est == (-1, -2, -3, -4)
    assert st.tick == 123456
    assert st.wireless_remote == bytes(100 + k for k in range(40))
    assert st.reserve == 0xCAFEBABE


def test_state_fixture_round_trips_byte_exact():
    raw = data("a1_state.bin")
    assert codec.encode_low_state(codec.decode_low_state(raw)) == raw


def flipped(raw: bytes, offset: int) -> bytes:
    b = bytearray(raw)
    b[offset] ^= 0xFF
    return bytes(b)


def test_flipped_byte_763_is_rejected_and_765_accepted():
    raw = data("a1_state.bin")
    with pytest.raises(DecodeError, match="CRC mismatch"):
        codec.decode_low_state(flipped(raw, 763))
    accepted = codec.decode_low_state(flipped(raw, 765))
    assert accepted.tick == 123456


def test_bad_datagrams_are_rejected_with_the_reason():
    raw = data("a1_lowcmd_init.bin")
    with pytest.raises(DecodeError, match="609 bytes, expected 610"):
        codec.decode_low_cmd(raw[:-1])
    with pytest.raises(DecodeError, match="levelFlag 0x00"):
        codec.decode_low_cmd(codec.encode_low_cmd(LowCmd(level_flag=0)))
    with pytest.raises(DecodeError, match="CRC mismatch"):
        codec.decode_low_cmd(flipped(raw, 100))
    # The two bytes between the covered words and the CRC are not protected.
    assert codec.decode_low_cmd(flipped(raw, 604)).level_flag == 0xFF
    with pytest.raises(DecodeError, match="771"):
        codec.decode_low_state(raw)


def go1_fixture() -> dict[str, bytes]:
    doc = json.loads((DATA / "go1_lowcmd_sdk.json").read_text())
    return {k: bytes.fromhex(v) for k, v in doc.items() if isinstance(v, str)}


def test_go1_command_fixtures():
    fx = go1_fixture()
    assert codec.encode_low_cmd(LowCmd(), "go1") == fx["init"]
    assert struct.unpack_from("<I", fx["init"], 610)[0] == 0x347FF0E2
    cmd = LowCmd()
    cmd.motors[0] = MotorCmd(0x0A, 1.0, -2.0, 1.5, 20.5, 0.7)
    cmd.motors[1] = MotorCmd(0x00, -0.5, 0.25, -3.25, 1023.9, 2.0)
    cmd.wireless_remote = bytes(range(40))
    cmd.reserve = 0x11223344
    assert codec.encode_low_cmd(cmd, "go1") == fx["values"]
    decoded = codec.decode_low_cmd(fx["values"], "go1")
    assert decoded.motors[0].kd == 0.6875 and decoded.reserve == 0x11223344
    # The optional scrambled CRC is not the plain one: rejected by the plain check.
    with pytest.raises(DecodeError, match="CRC mismatch"):
        codec.decode_low_cmd(fx["values_scrambled_crc"], "go1")
    with pytest.raises(DecodeError, match="head"):
        codec.decode_low_cmd(fx["values"][:1] + b"\x00" + fx["values"][2:], "go1")


def test_go1_state_round_trip_and_layout():
    st = codec.LowState(tick=77, foot_force=(1, 2, 3, 4), bms=bytes(range(24)))
    st.motors[5].q = 0.25
    raw = codec.encode_low_state(st, "go1")
    assert len(raw) == 807 and raw[:3] == b"\xfe\xef\xff"
    assert struct.unpack_from("<I", raw, 755)[0] == 77
    assert struct.unpack_from("<f", raw, 75 + 32 * 5 + 1)[0] == 0.25
    assert struct.unpack_from("<I", raw, 803)[0] == crc32_words(raw, 200)
    back = codec.decode_low_state(raw, "go1")
    assert back.foot_force == (1, 2, 3, 4) and back.bms == bytes(range(24))
