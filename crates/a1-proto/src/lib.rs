//! The Unitree A1 (and Go1) low-level UDP wire format.
//!
//! The packets on the wire are not the SDK's header structs: the SDK library repacks `tau`,
//! `Kp`, `Kd` (command) and `ddq`, `tauEst`, `ddq_raw` (state) into 16-bit fixed point, so the
//! A1 command is 610 bytes and the state 771 bytes (Go1: 614 / 807). This crate encodes and
//! decodes exactly those bytes:
//!
//! - typed [`LowCmd`] / [`LowState`] for both robots ([`Robot`]),
//! - [`encode_cmd`] / [`decode_cmd`] / [`encode_state`] / [`decode_state`]: explicit
//!   little-endian codecs with wire sizes pinned at compile time,
//! - the word-wise CRC-32/MPEG-2 ([`crc32_words`]),
//! - fixed point that never wraps: out-of-range values are limited and listed in an
//!   [`EncodeReport`] ([`fixed`]),
//! - command helpers ([`MotorCmd::torque`], [`MotorCmd::pd`], ...), joint indices
//!   ([`motor_index`]), the wireless remote ([`Remote`]),
//! - UDP endpoints for the PC and the robot side ([`udp`]).
//!
//! The JSON form (serde) of [`LowCmd`] and [`LowState`] uses the SDK's field names in
//! snake_case; see [`LowCmd`] for which header fields apply to which robot and how `crc` is
//! treated.

mod codec;
pub mod crc;
pub mod fixed;
mod joints;
mod layout;
mod remote;
mod report;
mod robot;
mod serde_array;
mod types;
pub mod udp;

pub use codec::{
    CrcAccept, CrcWrite, DecodeError, DecodeOptions, EncodeError, EncodeOptions, decode_cmd,
    decode_cmd_with, decode_state, decode_state_with, encode_cmd, encode_cmd_with, encode_state,
    encode_state_with,
};
pub use crc::{crc_coverage, crc32_words, go1_scramble_crc, go1_unscramble_crc};
pub use fixed::{
    Fixed, kd_from_wire, kd_to_wire, kp_from_wire, kp_to_wire, quantize_kd, quantize_kp,
    quantize_tau, tau_from_wire, tau_to_wire,
};
pub use joints::{Joint, Leg, LegSet, ParseJointError, ParseLegError, motor_index};
pub use remote::{Buttons, ParseButtonError, Remote};
pub use report::{EncodeReport, Field, Limited, MotorLimits};
pub use robot::{Kind, ParseRobotError, Robot, detect};
pub use types::{BmsCmd, BmsState, Imu, Led, LowCmd, LowState, MotorCmd, MotorState};

/// A1 command datagram length on the wire (PC -> robot).
pub const A1_LOWCMD_LEN: usize = 610;
/// A1 state datagram length on the wire (robot -> PC).
pub const A1_LOWSTATE_LEN: usize = 771;
/// Go1 (SDK v3.8.x) command datagram length on the wire.
pub const GO1_LOWCMD_LEN: usize = 614;
/// Go1 (SDK v3.8.x) state datagram length on the wire.
pub const GO1_LOWSTATE_LEN: usize = 807;
/// The longest datagram of either robot.
pub const MAX_DATAGRAM_LEN: usize = max(
    max(A1_LOWCMD_LEN, A1_LOWSTATE_LEN),
    max(GO1_LOWCMD_LEN, GO1_LOWSTATE_LEN),
);
/// Motor records in every command and state (12 used by the legs, 8 unused but transmitted).
pub const NUM_MOTORS: usize = 20;
/// Motors actually driven on a quadruped: 4 legs x 3 joints.
pub const NUM_LEG_MOTORS: usize = 12;

/// The SDK's "no position loop" marker for `q` (f32 bytes B9 D2 FF 4E).
pub const POS_STOP_F: f32 = 2.146e9;
/// The SDK's "no velocity loop" marker for `dq` (f32 bytes 00 00 7A 46).
pub const VEL_STOP_F: f32 = 16000.0;
/// Motor mode: servo (FOC closed loop).
pub const MODE_SERVO: u8 = 0x0A;
/// Motor mode: stop / damping / brake.
pub const MODE_STOP: u8 = 0x00;
/// `levelFlag` of low-level traffic (both robots).
pub const LOWLEVEL: u8 = 0xFF;
/// `levelFlag` of high-level traffic on the A1.
pub const A1_HIGHLEVEL: u8 = 0x00;
/// `levelFlag` of high-level traffic on the Go1.
pub const GO1_HIGHLEVEL: u8 = 0xEE;
/// First two bytes of every Go1 datagram.
pub const GO1_HEAD: [u8; 2] = [0xFE, 0xEF];

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}
