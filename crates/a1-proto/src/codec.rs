//! Encoding and decoding of the four datagrams with explicit little-endian field codecs.

use crate::crc::{crc_coverage, crc32_words, go1_scramble_crc};
use crate::fixed::{
    kd_from_wire, kd_to_wire, kp_from_wire, kp_to_wire, tau_from_wire, tau_to_wire,
};
use crate::layout::{
    A1_CMD, A1_STATE, CmdLayout, GO1_CMD, GO1_STATE, MOTOR_CMD_LEN, MOTOR_STATE_LEN, StateLayout,
};
use crate::report::{EncodeReport, MotorFlags};
use crate::types::{BmsCmd, BmsState, Imu, Led, LowCmd, LowState, MotorCmd, MotorState};
use crate::{GO1_HEAD, Kind, LOWLEVEL, NUM_MOTORS, POS_STOP_F, Robot, VEL_STOP_F};

/// Why a datagram was rejected. Every variant carries what was found and what was expected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("wrong length: found {found} bytes, expected {expected}")]
    WrongLength { found: usize, expected: usize },
    #[error(
        "bad head: found {:02X} {:02X}, expected {:02X} {:02X}",
        found[0], found[1], expected[0], expected[1]
    )]
    BadHead { found: [u8; 2], expected: [u8; 2] },
    /// `computed` is the CRC word the datagram should carry under the accepted convention
    /// (the plain CRC when either is accepted).
    #[error("bad CRC: stored 0x{stored:08X}, computed 0x{computed:08X}")]
    BadCrc { stored: u32, computed: u32 },
    #[error("bad level flag: found 0x{found:02X}, expected 0x{expected:02X}")]
    BadLevelFlag { found: u8, expected: u8 },
}

/// Why a command or state could not be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("output buffer too small: found {found} bytes, expected at least {expected}")]
    BufferTooSmall { found: usize, expected: usize },
    #[error("{field} = {found} does not fit the {robot} wire field (at most {max})")]
    HeaderOutOfRange {
        field: &'static str,
        found: u32,
        max: u32,
        robot: Robot,
    },
}

/// Which CRC word the encoder writes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CrcWrite {
    /// The plain CRC (what both SDKs use for low-level traffic).
    #[default]
    Compute,
    /// The Go1's optional scrambled CRC ([`crate::go1_scramble_crc`]).
    ComputeScrambled,
    /// The struct's `crc` field as it is (fault injection, byte-exact re-encoding).
    Keep,
}

/// Which CRC convention the decoder accepts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CrcAccept {
    #[default]
    Plain,
    /// Only the Go1's scrambled CRC.
    Scrambled,
    /// Plain or scrambled.
    Either,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EncodeOptions {
    pub crc: CrcWrite,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecodeOptions {
    pub crc: CrcAccept,
}

const fn cmd_layout(robot: Robot) -> &'static CmdLayout {
    match robot {
        Robot::A1 => &A1_CMD,
        Robot::Go1 => &GO1_CMD,
    }
}

const fn state_layout(robot: Robot) -> &'static StateLayout {
    match robot {
        Robot::A1 => &A1_STATE,
        Robot::Go1 => &GO1_STATE,
    }
}

// Field access. Offsets come from `layout` and the buffers have been checked to be exactly
// the datagram length, so the slices are always in range.

#[inline(always)]
fn put<const K: usize>(buf: &mut [u8], at: usize, bytes: [u8; K]) {
    buf[at..at + K].copy_from_slice(&bytes);
}

#[inline(always)]
fn get<const K: usize>(buf: &[u8], at: usize) -> [u8; K] {
    let mut a = [0u8; K];
    a.copy_from_slice(&buf[at..at + K]);
    a
}

#[inline(always)]
fn get_u16(buf: &[u8], at: usize) -> u16 {
    u16::from_le_bytes(get(buf, at))
}
#[inline(always)]
fn get_i16(buf: &[u8], at: usize) -> i16 {
    i16::from_le_bytes(get(buf, at))
}
#[inline(always)]
fn get_u32(buf: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(get(buf, at))
}
#[inline(always)]
fn get_f32(buf: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(get(buf, at))
}
#[inline(always)]
fn get_f32s<const N: usize>(buf: &[u8], at: usize) -> [f32; N] {
    std::array::from_fn(|k| get_f32(buf, at + 4 * k))
}
#[inline(always)]
fn put_f32s(buf: &mut [u8], at: usize, values: &[f32]) {
    for (k, v) in values.iter().enumerate() {
        put(buf, at + 4 * k, v.to_le_bytes());
    }
}

/// Non-finite targets would be sent to the motor as NaN / infinity; the stop markers disable
/// the respective loop instead. Returns the value to send and whether it was replaced.
#[inline(always)]
fn finite_or(requested: f32, marker: f32) -> (f32, bool) {
    if requested.is_finite() {
        (requested, false)
    } else {
        (marker, true)
    }
}

// ---------------------------------------------------------------- header

struct Header {
    head: [u8; 2],
    level_flag: u8,
    frame_reserve: u8,
    comm_version: u16,
    robot_id: u16,
    sn: [u32; 2],
    version: [u32; 2],
    band_width: u16,
}

fn check_header(robot: Robot, band_width: u16) -> Result<(), EncodeError> {
    if robot == Robot::A1 && band_width > u8::MAX as u16 {
        return Err(EncodeError::HeaderOutOfRange {
            field: "band_width",
            found: band_width as u32,
            max: u8::MAX as u32,
            robot,
        });
    }
    Ok(())
}

fn put_header(buf: &mut [u8], robot: Robot, h: &Header) {
    match robot {
        Robot::A1 => {
            put(buf, 0, [h.level_flag]);
            put(buf, 1, h.comm_version.to_le_bytes());
            put(buf, 3, h.robot_id.to_le_bytes());
            put(buf, 5, h.sn[0].to_le_bytes());
            // Range checked by `check_header`.
            put(buf, 9, [h.band_width as u8]);
        }
        Robot::Go1 => {
            put(buf, 0, GO1_HEAD);
            put(buf, 2, [h.level_flag]);
            put(buf, 3, [h.frame_reserve]);
            put(buf, 4, h.sn[0].to_le_bytes());
            put(buf, 8, h.sn[1].to_le_bytes());
            put(buf, 12, h.version[0].to_le_bytes());
            put(buf, 16, h.version[1].to_le_bytes());
            put(buf, 20, h.band_width.to_le_bytes());
        }
    }
}

fn get_header(buf: &[u8], robot: Robot) -> Header {
    match robot {
        Robot::A1 => Header {
            head: [0; 2],
            level_flag: buf[0],
            frame_reserve: 0,
            comm_version: get_u16(buf, 1),
            robot_id: get_u16(buf, 3),
            sn: [get_u32(buf, 5), 0],
            version: [0; 2],
            band_width: buf[9] as u16,
        },
        Robot::Go1 => Header {
            head: get(buf, 0),
            level_flag: buf[2],
            frame_reserve: buf[3],
            comm_version: 0,
            robot_id: 0,
            sn: [get_u32(buf, 4), get_u32(buf, 8)],
            version: [get_u32(buf, 12), get_u32(buf, 16)],
            band_width: get_u16(buf, 20),
        },
    }
}

const fn level_flag_offset(robot: Robot) -> usize {
    match robot {
        Robot::A1 => 0,
        Robot::Go1 => 2,
    }
}

/// Length, head, CRC, level flag, in that order; returns the stored CRC word.
fn check_frame(
    robot: Robot,
    bytes: &[u8],
    len: usize,
    crc_at: usize,
    opts: &DecodeOptions,
) -> Result<u32, DecodeError> {
    if bytes.len() != len {
        return Err(DecodeError::WrongLength {
            found: bytes.len(),
            expected: len,
        });
    }
    if robot == Robot::Go1 {
        let head: [u8; 2] = get(bytes, 0);
        if head != GO1_HEAD {
            return Err(DecodeError::BadHead {
                found: head,
                expected: GO1_HEAD,
            });
        }
    }
    let stored = get_u32(bytes, crc_at);
    let plain = crc32_words(&bytes[..crc_coverage(len)]);
    let ok = match opts.crc {
        CrcAccept::Plain => stored == plain,
        CrcAccept::Scrambled => stored == go1_scramble_crc(plain),
        CrcAccept::Either => stored == plain || stored == go1_scramble_crc(plain),
    };
    if !ok {
        let computed = match opts.crc {
            CrcAccept::Scrambled => go1_scramble_crc(plain),
            CrcAccept::Plain | CrcAccept::Either => plain,
        };
        return Err(DecodeError::BadCrc { stored, computed });
    }
    let flag = bytes[level_flag_offset(robot)];
    if flag != LOWLEVEL {
        return Err(DecodeError::BadLevelFlag {
            found: flag,
            expected: LOWLEVEL,
        });
    }
    Ok(stored)
}

fn finish_crc(buf: &mut [u8], len: usize, crc_at: usize, keep: u32, opts: &EncodeOptions) {
    let crc = match opts.crc {
        CrcWrite::Compute => crc32_words(&buf[..crc_coverage(len)]),
        CrcWrite::ComputeScrambled => go1_scramble_crc(crc32_words(&buf[..crc_coverage(len)])),
        CrcWrite::Keep => keep,
    };
    put(buf, crc_at, crc.to_le_bytes());
}

// ---------------------------------------------------------------- command

/// Writes one command record; returns the limited fields as report slot bits.
#[inline(always)]
fn put_motor_cmd(rec: &mut [u8; MOTOR_CMD_LEN], m: &MotorCmd) -> MotorFlags {
    let (q, q_lim) = finite_or(m.q, POS_STOP_F);
    let (dq, dq_lim) = finite_or(m.dq, VEL_STOP_F);
    let tau = tau_to_wire(m.tau);
    let kp = kp_to_wire(m.kp);
    let kd = kd_to_wire(m.kd);
    put(rec, 0, [m.mode]);
    put(rec, 1, q.to_le_bytes());
    put(rec, 5, dq.to_le_bytes());
    put(rec, 9, tau.raw.to_le_bytes());
    put(rec, 11, kp.raw.to_le_bytes());
    put(rec, 13, kd.raw.to_le_bytes());
    for (k, r) in m.reserve.iter().enumerate() {
        put(rec, 15 + 4 * k, r.to_le_bytes());
    }
    q_lim as MotorFlags
        | (dq_lim as MotorFlags) << 1
        | (tau.limited as MotorFlags) << 2
        | (kp.limited as MotorFlags) << 3
        | (kd.limited as MotorFlags) << 4
}

#[inline(always)]
fn get_motor_cmd(rec: &[u8; MOTOR_CMD_LEN]) -> MotorCmd {
    MotorCmd {
        mode: rec[0],
        q: get_f32(rec, 1),
        dq: get_f32(rec, 5),
        tau: tau_from_wire(get_i16(rec, 9)),
        kp: kp_from_wire(get_i16(rec, 11)),
        kd: kd_from_wire(get_i16(rec, 13)),
        reserve: [get_u32(rec, 15), get_u32(rec, 19), get_u32(rec, 23)],
    }
}

/// Encodes `cmd` for `robot` into the first `robot.cmd_len()` bytes of `out` with the plain
/// CRC. Out-of-range fixed-point values are limited (never wrapped) and listed in the report.
pub fn encode_cmd(cmd: &LowCmd, robot: Robot, out: &mut [u8]) -> Result<EncodeReport, EncodeError> {
    encode_cmd_with(cmd, robot, out, &EncodeOptions::default())
}

/// [`encode_cmd`] with a choice of CRC word.
pub fn encode_cmd_with(
    cmd: &LowCmd,
    robot: Robot,
    out: &mut [u8],
    opts: &EncodeOptions,
) -> Result<EncodeReport, EncodeError> {
    let layout = cmd_layout(robot);
    let len = layout.len;
    if out.len() < len {
        return Err(EncodeError::BufferTooSmall {
            found: out.len(),
            expected: len,
        });
    }
    check_header(robot, cmd.band_width)?;
    let buf = &mut out[..len];
    put_header(
        buf,
        robot,
        &Header {
            head: cmd.head,
            level_flag: cmd.level_flag,
            frame_reserve: cmd.frame_reserve,
            comm_version: cmd.comm_version,
            robot_id: cmd.robot_id,
            sn: cmd.sn,
            version: cmd.version,
            band_width: cmd.band_width,
        },
    );
    let mut report = EncodeReport::clean(Kind::Cmd);
    let motors = &mut buf[layout.motors..layout.motors + NUM_MOTORS * MOTOR_CMD_LEN];
    let records = motors.as_chunks_mut::<MOTOR_CMD_LEN>().0;
    for (i, (rec, m)) in records.iter_mut().zip(&cmd.motor_cmd).enumerate() {
        let flags = put_motor_cmd(rec, m);
        if flags != 0 {
            report.record(i, flags, [m.q, m.dq, m.tau, m.kp, m.kd]);
        }
    }
    if let Some(at) = layout.led {
        for (k, led) in cmd.led.iter().enumerate() {
            put(buf, at + 3 * k, [led.r, led.g, led.b]);
        }
    }
    if let Some(at) = layout.bms {
        put(buf, at, [cmd.bms.off]);
        put(buf, at + 1, cmd.bms.reserve);
    }
    put(buf, layout.remote, cmd.wireless_remote);
    put(buf, layout.reserve, cmd.reserve.to_le_bytes());
    finish_crc(buf, len, layout.crc, cmd.crc, opts);
    Ok(report)
}

/// Decodes a command datagram (exactly `robot.cmd_len()` bytes), checking head (Go1), plain
/// CRC and level flag.
pub fn decode_cmd(robot: Robot, bytes: &[u8]) -> Result<LowCmd, DecodeError> {
    decode_cmd_with(robot, bytes, &DecodeOptions::default())
}

/// [`decode_cmd`] with a choice of accepted CRC convention.
pub fn decode_cmd_with(
    robot: Robot,
    bytes: &[u8],
    opts: &DecodeOptions,
) -> Result<LowCmd, DecodeError> {
    let layout = cmd_layout(robot);
    let crc = check_frame(robot, bytes, layout.len, layout.crc, opts)?;
    let h = get_header(bytes, robot);
    let motors = &bytes[layout.motors..layout.motors + NUM_MOTORS * MOTOR_CMD_LEN];
    let mut motor_cmd = [MotorCmd::default(); NUM_MOTORS];
    for (m, rec) in motor_cmd
        .iter_mut()
        .zip(motors.as_chunks::<MOTOR_CMD_LEN>().0)
    {
        *m = get_motor_cmd(rec);
    }
    let led = match layout.led {
        Some(at) => std::array::from_fn(|k| {
            let [r, g, b] = get(bytes, at + 3 * k);
            Led { r, g, b }
        }),
        None => [Led::default(); 4],
    };
    let bms = match layout.bms {
        Some(at) => BmsCmd {
            off: bytes[at],
            reserve: get(bytes, at + 1),
        },
        None => BmsCmd::default(),
    };
    Ok(LowCmd {
        head: h.head,
        level_flag: h.level_flag,
        frame_reserve: h.frame_reserve,
        comm_version: h.comm_version,
        robot_id: h.robot_id,
        sn: h.sn,
        version: h.version,
        band_width: h.band_width,
        motor_cmd,
        led,
        bms,
        wireless_remote: get(bytes, layout.remote),
        reserve: get_u32(bytes, layout.reserve),
        crc,
    })
}

// ---------------------------------------------------------------- state

/// Writes one state record; returns the limited fields (only `tau_est` can be).
#[inline(always)]
fn put_motor_state(rec: &mut [u8; MOTOR_STATE_LEN], m: &MotorState) -> MotorFlags {
    let tau = tau_to_wire(m.tau_est);
    put(rec, 0, [m.mode]);
    put(rec, 1, m.q.to_le_bytes());
    put(rec, 5, m.dq.to_le_bytes());
    put(rec, 9, m.ddq.to_le_bytes());
    put(rec, 11, tau.raw.to_le_bytes());
    put(rec, 13, m.q_raw.to_le_bytes());
    put(rec, 17, m.dq_raw.to_le_bytes());
    put(rec, 21, m.ddq_raw.to_le_bytes());
    put(rec, 23, m.temperature.to_le_bytes());
    put(rec, 24, m.reserve[0].to_le_bytes());
    put(rec, 28, m.reserve[1].to_le_bytes());
    (tau.limited as MotorFlags) << 2
}

#[inline(always)]
fn get_motor_state(rec: &[u8; MOTOR_STATE_LEN]) -> MotorState {
    MotorState {
        mode: rec[0],
        q: get_f32(rec, 1),
        dq: get_f32(rec, 5),
        ddq: get_i16(rec, 9),
        tau_est: tau_from_wire(get_i16(rec, 11)),
        q_raw: get_f32(rec, 13),
        dq_raw: get_f32(rec, 17),
        ddq_raw: get_i16(rec, 21),
        temperature: i8::from_le_bytes([rec[23]]),
        reserve: [get_u32(rec, 24), get_u32(rec, 28)],
    }
}

fn put_imu(buf: &mut [u8], at: usize, imu: &Imu) {
    put_f32s(buf, at, &imu.quaternion);
    put_f32s(buf, at + 16, &imu.gyroscope);
    put_f32s(buf, at + 28, &imu.accelerometer);
    put_f32s(buf, at + 40, &imu.rpy);
    put(buf, at + 52, imu.temperature.to_le_bytes());
}

fn get_imu(buf: &[u8], at: usize) -> Imu {
    Imu {
        quaternion: get_f32s(buf, at),
        gyroscope: get_f32s(buf, at + 16),
        accelerometer: get_f32s(buf, at + 28),
        rpy: get_f32s(buf, at + 40),
        temperature: i8::from_le_bytes([buf[at + 52]]),
    }
}

fn put_bms_state(buf: &mut [u8], at: usize, b: &BmsState) {
    put(buf, at, [b.version_h, b.version_l, b.bms_status, b.soc]);
    put(buf, at + 4, b.current.to_le_bytes());
    put(buf, at + 8, b.cycle.to_le_bytes());
    put(buf, at + 10, b.bq_ntc.map(|v| v as u8));
    put(buf, at + 12, b.mcu_ntc.map(|v| v as u8));
    put(buf, at + 14, b.cell_vol);
}

fn get_bms_state(buf: &[u8], at: usize) -> BmsState {
    let [version_h, version_l, bms_status, soc] = get(buf, at);
    BmsState {
        version_h,
        version_l,
        bms_status,
        soc,
        current: i32::from_le_bytes(get(buf, at + 4)),
        cycle: get_u16(buf, at + 8),
        bq_ntc: get::<2>(buf, at + 10).map(|v| v as i8),
        mcu_ntc: get::<2>(buf, at + 12).map(|v| v as i8),
        cell_vol: get(buf, at + 14),
    }
}

fn put_i16s(buf: &mut [u8], at: usize, values: &[i16]) {
    for (k, v) in values.iter().enumerate() {
        put(buf, at + 2 * k, v.to_le_bytes());
    }
}

fn get_i16s<const N: usize>(buf: &[u8], at: usize) -> [i16; N] {
    std::array::from_fn(|k| get_i16(buf, at + 2 * k))
}

/// Encodes `state` for `robot` into the first `robot.state_len()` bytes of `out` with the plain
/// CRC. `tau_est` is fixed point: out-of-range values are limited and reported.
pub fn encode_state(
    state: &LowState,
    robot: Robot,
    out: &mut [u8],
) -> Result<EncodeReport, EncodeError> {
    encode_state_with(state, robot, out, &EncodeOptions::default())
}

/// [`encode_state`] with a choice of CRC word.
pub fn encode_state_with(
    state: &LowState,
    robot: Robot,
    out: &mut [u8],
    opts: &EncodeOptions,
) -> Result<EncodeReport, EncodeError> {
    let layout = state_layout(robot);
    let len = layout.len;
    if out.len() < len {
        return Err(EncodeError::BufferTooSmall {
            found: out.len(),
            expected: len,
        });
    }
    check_header(robot, state.band_width)?;
    let buf = &mut out[..len];
    put_header(
        buf,
        robot,
        &Header {
            head: state.head,
            level_flag: state.level_flag,
            frame_reserve: state.frame_reserve,
            comm_version: state.comm_version,
            robot_id: state.robot_id,
            sn: state.sn,
            version: state.version,
            band_width: state.band_width,
        },
    );
    put_imu(buf, layout.imu, &state.imu);
    let mut report = EncodeReport::clean(Kind::State);
    let motors = &mut buf[layout.motors..layout.motors + NUM_MOTORS * MOTOR_STATE_LEN];
    let records = motors.as_chunks_mut::<MOTOR_STATE_LEN>().0;
    for (i, (rec, m)) in records.iter_mut().zip(&state.motor_state).enumerate() {
        let flags = put_motor_state(rec, m);
        if flags != 0 {
            report.record(i, flags, [0.0, 0.0, m.tau_est, 0.0, 0.0]);
        }
    }
    if let Some(at) = layout.bms {
        put_bms_state(buf, at, &state.bms);
    }
    put_i16s(buf, layout.foot_force, &state.foot_force);
    put_i16s(buf, layout.foot_force_est, &state.foot_force_est);
    put(buf, layout.tick, state.tick.to_le_bytes());
    put(buf, layout.remote, state.wireless_remote);
    put(buf, layout.reserve, state.reserve.to_le_bytes());
    finish_crc(buf, len, layout.crc, state.crc, opts);
    Ok(report)
}

/// Decodes a state datagram (exactly `robot.state_len()` bytes), checking head (Go1), plain
/// CRC and level flag.
pub fn decode_state(robot: Robot, bytes: &[u8]) -> Result<LowState, DecodeError> {
    decode_state_with(robot, bytes, &DecodeOptions::default())
}

/// [`decode_state`] with a choice of accepted CRC convention.
pub fn decode_state_with(
    robot: Robot,
    bytes: &[u8],
    opts: &DecodeOptions,
) -> Result<LowState, DecodeError> {
    let layout = state_layout(robot);
    let crc = check_frame(robot, bytes, layout.len, layout.crc, opts)?;
    let h = get_header(bytes, robot);
    let motors = &bytes[layout.motors..layout.motors + NUM_MOTORS * MOTOR_STATE_LEN];
    let mut motor_state = [MotorState::default(); NUM_MOTORS];
    for (m, rec) in motor_state
        .iter_mut()
        .zip(motors.as_chunks::<MOTOR_STATE_LEN>().0)
    {
        *m = get_motor_state(rec);
    }
    let bms = match layout.bms {
        Some(at) => get_bms_state(bytes, at),
        None => BmsState::default(),
    };
    Ok(LowState {
        head: h.head,
        level_flag: h.level_flag,
        frame_reserve: h.frame_reserve,
        comm_version: h.comm_version,
        robot_id: h.robot_id,
        sn: h.sn,
        version: h.version,
        band_width: h.band_width,
        imu: get_imu(bytes, layout.imu),
        motor_state,
        bms,
        foot_force: get_i16s(bytes, layout.foot_force),
        foot_force_est: get_i16s(bytes, layout.foot_force_est),
        tick: get_u32(bytes, layout.tick),
        wireless_remote: get(bytes, layout.remote),
        reserve: get_u32(bytes, layout.reserve),
        crc,
    })
}
