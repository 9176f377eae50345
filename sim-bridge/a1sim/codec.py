"""Unitree low-level LowCmd / LowState datagrams, A1 (610 / 771 bytes) and Go1 (614 / 807).

Little-endian, byte-packed. In the motor records tau, Kp, Kd (command) and tauEst (state) are
16-bit fixed point (x 256, x 32, x 16, x 256), the product taken in f32 and truncated toward
zero. The Unitree library wraps out-of-range values silently; this encoder limits them to the
representable range instead and `limited_fields` names what was limited.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from .crc import crc32_words

# The SDK's "no position / velocity loop" markers (f32 bytes B9 D2 FF 4E and 00 00 7A 46).
POS_STOP_F = 2.146e9
VEL_STOP_F = 16000.0

MODE_SERVO = 0x0A
MODE_BRAKE = 0x00
LOW_LEVEL = 0xFF
N_MOTORS = 20

TAU_SCALE = 256.0
KP_SCALE = 32.0
KD_SCALE = 16.0
I16_MIN, I16_MAX = -32768, 32767

ROBOTS = ("a1", "go1")
GO1_HEAD = b"\xfe\xef"

_MOTOR_CMD = struct.Struct("<BffhhhIII")  # 27 bytes
_MOTOR_STATE = struct.Struct("<BffhhffhbII")  # 32 bytes
_IMU = struct.Struct("<4f3f3f3fb")  # 53 bytes
_A1_HEADER = struct.Struct("<BHHIB")  # 10 bytes
_GO1_HEADER = struct.Struct("<2sBB2I2IH")  # 22 bytes
_FEET = struct.Struct("<4h")
_U32 = struct.Struct("<I")

assert _MOTOR_CMD.size == 27 and _MOTOR_STATE.size == 32 and _IMU.size == 53


@dataclass(frozen=True)
class Layout:
    """Offsets of one robot's datagrams."""

    cmd_len: int
    cmd_motors: int
    cmd_remote: int
    cmd_reserve: int
    state_len: int
    state_imu: int
    state_motors: int
    state_foot_force: int
    state_foot_force_est: int
    state_tick: int
    state_remote: int
    state_reserve: int

    @property
    def cmd_crc_words(self) -> int:
        return self.cmd_len // 4 - 1

    @property
    def state_crc_words(self) -> int:
        return self.state_len // 4 - 1


LAYOUTS = {
    "a1": Layout(610, 10, 562, 602, 771, 10, 63, 703, 711, 719, 723, 763),
    "go1": Layout(614, 22, 566, 606, 807, 22, 75, 739, 747, 755, 759, 799),
}


class DecodeError(ValueError):
    """A datagram that is not a valid LowCmd / LowState; the message says what was wrong.

    `kind` is one of wrong_length, bad_head, bad_level_flag, bad_crc."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass
class MotorCmd:
    mode: int = MODE_SERVO
    q: float = POS_STOP_F
    dq: float = VEL_STOP_F
    tau: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    reserve: tuple[int, int, int] = (0, 0, 0)


@dataclass
class LowCmd:
    """Fields of both robots; the other robot's header fields are ignored when encoding."""

    level_flag: int = LOW_LEVEL
    motors: list[MotorCmd] = field(default_factory=lambda: [MotorCmd() for _ in range(N_MOTORS)])
    wireless_remote: bytes = bytes(40)
    reserve: int = 0
    # A1 header and LEDs.
    comm_version: int = 0
    robot_id: int = 0
    sn: int = 0
    bandwidth: int = 0
    led: list[tuple[int, int, int]] = field(default_factory=lambda: [(0, 0, 0)] * 4)
    # Go1 header and battery command.
    frame_reserve: int = 0
    go1_sn: tuple[int, int] = (0, 0)
    go1_version: tuple[int, int] = (0, 0)
    bms_off: int = 0
    bms_reserve: bytes = bytes(3)


@dataclass
class MotorState:
    mode: int = MODE_SERVO
    q: float = 0.0
    dq: float = 0.0
    ddq: int = 0
    tau_est: float = 0.0
    q_raw: float = 0.0
    dq_raw: float = 0.0
    ddq_raw: int = 0
    temperature: int = 0
    reserve: tuple[int, int] = (0, 0)


@dataclass
class Imu:
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    gyroscope: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accelerometer: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    temperature: int = 0


@dataclass
class LowState:
    level_flag: int = LOW_LEVEL
    imu: Imu = field(default_factory=Imu)
    motors: list[MotorState] = field(default_factory=lambda: [MotorState() for _ in range(N_MOTORS)])
    foot_force: tuple[int, int, int, int] = (0, 0, 0, 0)
    foot_force_est: tuple[int, int, int, int] = (0, 0, 0, 0)
    tick: int = 0
    wireless_remote: bytes = bytes(40)
    reserve: int = 0
    comm_version: int = 0
    robot_id: int = 0
    sn: int = 0
    bandwidth: int = 0
    frame_reserve: int = 0
    go1_sn: tuple[int, int] = (0, 0)
    go1_version: tuple[int, int] = (0, 0)
    bms: bytes = bytes(24)


def _layout(robot: str) -> Layout:
    try:
        return LAYOUTS[robot]
    except KeyError:
        raise ValueError(f"unknown robot {robot!r}, expected one of {', '.join(ROBOTS)}") from None


def to_fixed(value: float, scale: float) -> tuple[int, bool]:
    """The SDK's i16 = trunc(f32(value) * f32(scale)), limited instead of wrapped.

    Returns (raw, limited). A non-finite value is an error: it has no meaning on the wire.
    """
    if not math.isfinite(value):
        raise ValueError(f"cannot encode non-finite value {value}")
    product = float(np.float32(value) * np.float32(scale))
    raw = math.trunc(product)
    if raw > I16_MAX:
        return I16_MAX, True
    if raw < I16_MIN:
        return I16_MIN, True
    return raw, False


def limited_fields(cmd: LowCmd) -> list[str]:
    """Names (e.g. "motor[2].tau") of every value the encoder limits to its i16 range."""
    out = []
    for i, m in enumerate(cmd.motors):
        for name, value, scale in (("tau", m.tau, TAU_SCALE), ("kp", m.kp, KP_SCALE), ("kd", m.kd, KD_SCALE)):
            if to_fixed(value, scale)[1]:
                out.append(f"motor[{i}].{name}")
    return out


def _finish(buf: bytearray, n_crc_words: int) -> bytes:
    _U32.pack_into(buf, len(buf) - 4, crc32_words(buf, n_crc_words))
    return bytes(buf)


def _check_crc(data: bytes, n_crc_words: int, what: str) -> None:
    stored = _U32.unpack_from(data, len(data) - 4)[0]
    computed = crc32_words(data, n_crc_words)
    if stored != computed:
        raise DecodeError("bad_crc", f"{what}: CRC mismatch, stored 0x{stored:08X}, computed 0x{computed:08X}")


def _check_frame(data: bytes, robot: str, expected_len: int, what: str) -> None:
    """Length, Go1 head and levelFlag, in the order the robot would reject them."""
    if len(data) != expected_len:
        raise DecodeError("wrong_length", f"{what}: {len(data)} bytes, expected {expected_len}")
    if robot == "a1":
        level = data[0]
    else:
        if data[0:2] != GO1_HEAD:
            raise DecodeError("bad_head", f"{what}: head {data[0:2].hex(' ')}, expected fe ef")
        level = data[2]
    if level != LOW_LEVEL:
        raise DecodeError("bad_level_flag", f"{what}: levelFlag 0x{level:02X}, expected 0xFF (low level)")


def encode_low_cmd(cmd: LowCmd, robot: str = "a1") -> bytes:
    lay = _layout(robot)
    if len(cmd.motors) != N_MOTORS:
        raise ValueError(f"LowCmd has {len(cmd.motors)} motors, expected {N_MOTORS}")
    buf = bytearray(lay.cmd_len)
    if robot == "a1":
        _A1_HEADER.pack_into(buf, 0, cmd.level_flag, cmd.comm_version, cmd.robot_id, cmd.sn, cmd.bandwidth)
        for k, (r, g, b) in enumerate(cmd.led):
            buf[550 + 3 * k : 553 + 3 * k] = bytes((r, g, b))
    else:
        _GO1_HEADER.pack_into(
            buf, 0, GO1_HEAD, cmd.level_flag, cmd.frame_reserve, *cmd.go1_sn, *cmd.go1_version, cmd.bandwidth
        )
        buf[562] = cmd.bms_off
        buf[563:566] = bytes(cmd.bms_reserve)
    for i, m in enumerate(cmd.motors):
        _MOTOR_CMD.pack_into(
            buf,
            lay.cmd_motors + 27 * i,
            m.mode,
            m.q,
            m.dq,
            to_fixed(m.tau, TAU_SCALE)[0],
            to_fixed(m.kp, KP_SCALE)[0],
            to_fixed(m.kd, KD_SCALE)[0],
            *m.reserve,
        )
    buf[lay.cmd_remote : lay.cmd_remote + 40] = bytes(cmd.wireless_remote).ljust(40, b"\0")[:40]
    _U32.pack_into(buf, lay.cmd_reserve, cmd.reserve)
    return _finish(buf, lay.cmd_crc_words)


def decode_low_cmd(data: bytes, robot: str = "a1") -> LowCmd:
    lay = _layout(robot)
    what = f"{robot.upper()} LowCmd"
    data = bytes(data)
    _check_frame(data, robot, lay.cmd_len, what)
    _check_crc(data, lay.cmd_crc_words, what)
    cmd = LowCmd(motors=[])
    if robot == "a1":
        cmd.level_flag, cmd.comm_version, cmd.robot_id, cmd.sn, cmd.bandwidth = _A1_HEADER.unpack_from(data, 0)
        cmd.led = [tuple(data[550 + 3 * k : 553 + 3 * k]) for k in range(4)]
    else:
        _, cmd.level_flag, cmd.frame_reserve, s0, s1, v0, v1, cmd.bandwidth = _GO1_HEADER.unpack_from(data, 0)
        cmd.go1_sn, cmd.go1_version = (s0, s1), (v0, v1)
        cmd.bms_off = data[562]
        cmd.bms_reserve = data[563:566]
    for i in range(N_MOTORS):
        mode, q, dq, tau, kp, kd, r0, r1, r2 = _MOTOR_CMD.unpack_from(data, lay.cmd_motors + 27 * i)
        cmd.motors.append(MotorCmd(mode, q, dq, tau / TAU_SCALE, kp / KP_SCALE, kd / KD_SCALE, (r0, r1, r2)))
    cmd.wireless_remote = data[lay.cmd_remote : lay.cmd_remote + 40]
    cmd.reserve = _U32.unpack_from(data, lay.cmd_reserve)[0]
    return cmd


def encode_low_state(state: LowState, robot: str = "a1") -> bytes:
    lay = _layout(robot)
    if len(state.motors) != N_MOTORS:
        raise ValueError(f"LowState has {len(state.motors)} motors, expected {N_MOTORS}")
    buf = bytearray(lay.state_len)
    if robot == "a1":
        _A1_HEADER.pack_into(
            buf, 0, state.level_flag, state.comm_version, state.robot_id, state.sn, state.bandwidth
        )
    else:
        _GO1_HEADER.pack_into(
            buf, 0, GO1_HEAD, state.level_flag, state.frame_reserve, *state.go1_sn, *state.go1_version,
            state.bandwidth,
        )
        buf[715:739] = bytes(state.bms).ljust(24, b"\0")[:24]
    imu = state.imu
    _IMU.pack_into(
        buf, lay.state_imu, *imu.quaternion, *imu.gyroscope, *imu.accelerometer, *imu.rpy, imu.temperature
    )
    for i, m in enumerate(state.motors):
        _MOTOR_STATE.pack_into(
            buf,
            lay.state_motors + 32 * i,
            m.mode,
            m.q,
            m.dq,
            m.ddq,
            to_fixed(m.tau_est, TAU_SCALE)[0],
            m.q_raw,
            m.dq_raw,
            m.ddq_raw,
            m.temperature,
            *m.reserve,
        )
    _FEET.pack_into(buf, lay.state_foot_force, *state.foot_force)
    _FEET.pack_into(buf, lay.state_foot_force_est, *state.foot_force_est)
    _U32.pack_into(buf, lay.state_tick, state.tick & 0xFFFFFFFF)
    buf[lay.state_remote : lay.state_remote + 40] = bytes(state.wireless_remote).ljust(40, b"\0")[:40]
    _U32.pack_into(buf, lay.state_reserve, state.reserve)
    return _finish(buf, lay.state_crc_words)


def decode_low_state(data: bytes, robot: str = "a1") -> LowState:
    lay = _layout(robot)
    what = f"{robot.upper()} LowState"
    data = bytes(data)
    _check_frame(data, robot, lay.state_len, what)
    _check_crc(data, lay.state_crc_words, what)
    st = LowState(motors=[])
    if robot == "a1":
        st.level_flag, st.comm_version, st.robot_id, st.sn, st.bandwidth = _A1_HEADER.unpack_from(data, 0)
    else:
        _, st.level_flag, st.frame_reserve, s0, s1, v0, v1, st.bandwidth = _GO1_HEADER.unpack_from(data, 0)
        st.go1_sn, st.go1_version = (s0, s1), (v0, v1)
        st.bms = data[715:739]
    v = _IMU.unpack_from(data, lay.state_imu)
    st.imu = Imu(tuple(v[0:4]), tuple(v[4:7]), tuple(v[7:10]), tuple(v[10:13]), v[13])
    for i in range(N_MOTORS):
        mode, q, dq, ddq, tau, q_raw, dq_raw, ddq_raw, temp, r0, r1 = _MOTOR_STATE.unpack_from(
            data, lay.state_motors + 32 * i
        )
        st.motors.append(MotorState(mode, q, dq, ddq, tau / TAU_SCALE, q_raw, dq_raw, ddq_raw, temp, (r0, r1)))
    st.foot_force = _FEET.unpack_from(data, lay.state_foot_force)
    st.foot_force_est = _FEET.unpack_from(data, lay.state_foot_force_est)
    st.tick = _U32.unpack_from(data, lay.state_tick)[0]
    st.wireless_remote = data[lay.state_remote : lay.state_remote + 40]
    st.reserve = _U32.unpack_from(data, lay.state_reserve)[0]
    return st


def decode_leg_commands(data: bytes, robot: str, first_motor: int) -> tuple[list[MotorCmd], bytes]:
    """The server's fast path: validates a LowCmd like `decode_low_cmd` and returns only the
    three records from `first_motor` on and the mode bytes of the twelve leg motors."""
    return decode_motor_commands(data, robot, range(first_motor, first_motor + 3))


def decode_motor_commands(data: bytes, robot: str, slots) -> tuple[list[MotorCmd], bytes]:
    """The server's fast path: validates a LowCmd like `decode_low_cmd` and returns only the
    records of the motor slots `slots` (in that order) and the mode bytes of the twelve leg
    motors."""
    lay = _layout(robot)
    what = f"{robot.upper()} LowCmd"
    _check_frame(data, robot, lay.cmd_len, what)
    _check_crc(data, lay.cmd_crc_words, what)
    records = []
    for i in slots:
        mode, q, dq, tau, kp, kd, r0, r1, r2 = _MOTOR_CMD.unpack_from(data, lay.cmd_motors + 27 * i)
        records.append(MotorCmd(mode, q, dq, tau / TAU_SCALE, kp / KP_SCALE, kd / KD_SCALE, (r0, r1, r2)))
    modes = bytes(data[lay.cmd_motors + 27 * i] for i in range(12))
    return records, modes


class StateWriter:
    """Encodes a sequence of LowStates that differ only in motor records and the tick: the
    rest of the datagram is laid out once (the server's fast path)."""

    def __init__(self, template: LowState, robot: str = "a1") -> None:
        self.layout = _layout(robot)
        self.buf = bytearray(encode_low_state(template, robot))

    def motor(self, i: int, m: MotorState) -> None:
        _MOTOR_STATE.pack_into(
            self.buf, self.layout.state_motors + 32 * i, m.mode, m.q, m.dq, m.ddq,
            to_fixed(m.tau_est, TAU_SCALE)[0], m.q_raw, m.dq_raw, m.ddq_raw, m.temperature, *m.reserve,
        )

    def mode(self, i: int, mode: int) -> None:
        self.buf[self.layout.state_motors + 32 * i] = mode

    def finish(self, tick: int) -> bytes:
        _U32.pack_into(self.buf, self.layout.state_tick, tick & 0xFFFFFFFF)
        return _finish(self.buf, self.layout.state_crc_words)
