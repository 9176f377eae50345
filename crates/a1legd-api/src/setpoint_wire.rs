//! The setpoint socket's datagram: joint setpoints streamed to the daemon without ROS, over
//! a local Unix datagram socket beside the status socket ([`socket_beside`]). This module
//! is the reference of the format; `clients/python/a1legd_setpoints.py` is a client of it.
//!
//! One datagram is one point for one or more legs, all numbers little-endian:
//!
//! ```text
//! offset size  field
//! 0      4     magic b"A1SP"
//! 4      1     version = 1
//! 5      1     flags: bit 0 velocities present, bit 1 accelerations present (needs bit 0);
//!              other bits must be 0
//! 6      1     legs: bit i = leg index i carried (FR=0, FL=1, RR=2, RL=3); must not be 0;
//!              bits 4 to 7 must be 0
//! 7      1     reserved, must be 0
//! 8      4     sequence (u32, the client's counter; a gap is counted, never refused)
//! 12     4     after_us (u32): the point is due this long after it arrives (0: now), us
//! 16     96    positions, 12 x f64, rad
//! 112    96    velocities, 12 x f64, rad/s     (only with flag bit 0)
//! 208    96    accelerations, 12 x f64, rad/s^2 (only with flag bit 1)
//! ```
//!
//! The 12 joints are leg by leg (FR, FL, RR, RL), hip, thigh, calf each. A datagram is
//! exactly 112, 208 or 304 bytes long, as its flags say. The values of legs not carried are
//! not read (any bits will do; [`encode`] writes zeros).
//!
//! The daemon checks each point against the joint limits and the driven legs before the
//! loop sees it; nothing is answered (the status counts what was refused, and why).

use leg_loop::handover::LEGS;
use leg_loop::stream::ROBOT_JOINTS;
use std::path::{Path, PathBuf};

/// The setpoint socket's file name, in the status socket's directory.
pub const SOCKET_NAME: &str = "setpoints.sock";
/// The datagram's first bytes.
pub const MAGIC: [u8; 4] = *b"A1SP";
/// The format's version, at offset 4.
pub const VERSION: u8 = 1;
/// Flag bit: velocities follow the positions.
pub const FLAG_VELOCITIES: u8 = 1 << 0;
/// Flag bit: accelerations follow the velocities.
pub const FLAG_ACCELERATIONS: u8 = 1 << 1;
/// Bytes before the positions.
pub const HEADER_BYTES: usize = 16;
/// Bytes of one block of 12 values.
pub const BLOCK_BYTES: usize = ROBOT_JOINTS * 8;
/// The longest datagram (positions, velocities and accelerations).
pub const MAX_DATAGRAM_BYTES: usize = HEADER_BYTES + 3 * BLOCK_BYTES;

const JOINTS_PER_LEG: usize = ROBOT_JOINTS / LEGS;

/// One decoded datagram.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetpointDatagram {
    pub sequence: u32,
    /// The legs carried, by [`a1_proto::Leg::index`].
    pub legs: [bool; LEGS],
    /// The point is due this long after it arrives, us.
    pub after_us: u32,
    /// Positions, rad; legs not carried are 0 when decoded.
    pub q: [f64; ROBOT_JOINTS],
    /// Velocities, rad/s.
    pub dq: Option<[f64; ROBOT_JOINTS]>,
    /// Accelerations, rad/s^2; carried only with velocities.
    pub ddq: Option<[f64; ROBOT_JOINTS]>,
}

/// What is wrong with a datagram.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("a setpoint datagram of {found} bytes; its flags need exactly {expected}")]
    Length { found: usize, expected: usize },
    #[error("not a setpoint datagram: it starts with {found:02x?}, not \"A1SP\"")]
    Magic { found: [u8; 4] },
    #[error("setpoint datagram version {found}; this daemon reads version {VERSION}")]
    Version { found: u8 },
    #[error("unknown flag bits {found:#04x} in a setpoint datagram (only bits 0 and 1 exist)")]
    UnknownFlags { found: u8 },
    #[error("a setpoint datagram with accelerations but no velocities (flag bit 1 needs bit 0)")]
    AccelerationsWithoutVelocities,
    #[error("a setpoint datagram carrying no legs (legs byte 0)")]
    NoLegs,
    #[error("unknown legs bits {found:#04x} in a setpoint datagram (only bits 0 to 3 exist)")]
    UnknownLegs { found: u8 },
    #[error("reserved byte {found:#04x} in a setpoint datagram (must be 0)")]
    Reserved { found: u8 },
}

/// The datagram's length for its `flags` (assumed valid).
pub fn datagram_len(flags: u8) -> usize {
    let blocks = 1
        + usize::from(flags & FLAG_VELOCITIES != 0)
        + usize::from(flags & FLAG_ACCELERATIONS != 0);
    HEADER_BYTES + blocks * BLOCK_BYTES
}

/// Reads a datagram, refusing anything the format does not allow.
pub fn decode(bytes: &[u8]) -> Result<SetpointDatagram, WireError> {
    // The header's fields are checked in order as far as the bytes go, so that a datagram
    // of something else is named by its first wrong field rather than by its length.
    if let Some(&found) = bytes.first_chunk::<4>()
        && found != MAGIC
    {
        return Err(WireError::Magic { found });
    }
    if let Some(&found) = bytes.get(4)
        && found != VERSION
    {
        return Err(WireError::Version { found });
    }
    let flags = bytes.get(5).copied().unwrap_or(0);
    if flags & !(FLAG_VELOCITIES | FLAG_ACCELERATIONS) != 0 {
        return Err(WireError::UnknownFlags { found: flags });
    }
    if flags & FLAG_ACCELERATIONS != 0 && flags & FLAG_VELOCITIES == 0 {
        return Err(WireError::AccelerationsWithoutVelocities);
    }
    let expected = datagram_len(flags);
    if bytes.len() != expected {
        return Err(WireError::Length {
            found: bytes.len(),
            expected,
        });
    }
    let legs_byte = bytes[6];
    if legs_byte == 0 {
        return Err(WireError::NoLegs);
    }
    if legs_byte >> LEGS != 0 {
        return Err(WireError::UnknownLegs { found: legs_byte });
    }
    if bytes[7] != 0 {
        return Err(WireError::Reserved { found: bytes[7] });
    }
    let legs: [bool; LEGS] = std::array::from_fn(|i| legs_byte & (1 << i) != 0);
    let u32_at =
        |at: usize| u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let block = |index: usize| -> [f64; ROBOT_JOINTS] {
        let start = HEADER_BYTES + index * BLOCK_BYTES;
        std::array::from_fn(|j| {
            if !legs[j / JOINTS_PER_LEG] {
                return 0.0;
            }
            let at = start + 8 * j;
            let mut raw = [0u8; 8];
            raw.copy_from_slice(&bytes[at..at + 8]);
            f64::from_le_bytes(raw)
        })
    };
    Ok(SetpointDatagram {
        sequence: u32_at(8),
        legs,
        after_us: u32_at(12),
        q: block(0),
        dq: (flags & FLAG_VELOCITIES != 0).then(|| block(1)),
        ddq: (flags & FLAG_ACCELERATIONS != 0).then(|| block(2)),
    })
}

/// Writes `d` as a datagram; legs not carried are written as zeros. Accelerations without
/// velocities are left out: the format carries them only with velocities, and inventing
/// velocities would ask the legs for a different path.
pub fn encode(d: &SetpointDatagram) -> Vec<u8> {
    let ddq = d.dq.and(d.ddq);
    let mut flags = 0;
    if d.dq.is_some() {
        flags |= FLAG_VELOCITIES;
    }
    if ddq.is_some() {
        flags |= FLAG_ACCELERATIONS;
    }
    let legs_byte = (0..LEGS)
        .filter(|&i| d.legs[i])
        .fold(0u8, |b, i| b | (1 << i));
    let mut out = Vec::with_capacity(datagram_len(flags));
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&[VERSION, flags, legs_byte, 0]);
    out.extend_from_slice(&d.sequence.to_le_bytes());
    out.extend_from_slice(&d.after_us.to_le_bytes());
    let mut block = |values: &[f64; ROBOT_JOINTS]| {
        for (j, v) in values.iter().enumerate() {
            let v = if d.legs[j / JOINTS_PER_LEG] { *v } else { 0.0 };
            out.extend_from_slice(&v.to_le_bytes());
        }
    };
    for values in [Some(&d.q), d.dq.as_ref(), ddq.as_ref()]
        .into_iter()
        .flatten()
    {
        block(values);
    }
    out
}

/// Where the daemon serving `status_socket` serves its setpoint socket: [`SOCKET_NAME`] in
/// the same directory (so a client needs only the status socket's path).
pub fn socket_beside(status_socket: &Path) -> PathBuf {
    match status_socket.parent() {
        Some(dir) => dir.join(SOCKET_NAME),
        None => PathBuf::from(SOCKET_NAME),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The example of `clients/python/tests/golden_setpoint.hex`: velocities, legs FR and RL.
    fn golden_example() -> SetpointDatagram {
        let mut q = [0.0; ROBOT_JOINTS];
        let mut dq = [0.0; ROBOT_JOINTS];
        q[..3].copy_from_slice(&[0.1, 0.8, -1.6]);
        q[9..].copy_from_slice(&[-0.1, 0.9, -1.7]);
        dq[..3].copy_from_slice(&[0.5, -0.25, 1.0]);
        dq[9..].copy_from_slice(&[-0.5, 0.25, -1.0]);
        SetpointDatagram {
            sequence: 7,
            legs: [true, false, false, true],
            after_us: 20_000,
            q,
            dq: Some(dq),
            ddq: None,
        }
    }

    /// The hex file's bytes: `#` starts a comment line, whitespace is ignored.
    fn golden_bytes() -> Vec<u8> {
        let text = include_str!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../clients/python/tests/golden_setpoint.hex"
        ));
        let digits: String = text
            .lines()
            .filter(|l| !l.trim_start().starts_with('#'))
            .flat_map(|l| l.chars())
            .filter(|c| !c.is_whitespace())
            .collect();
        assert_eq!(digits.len() % 2, 0, "an odd number of hex digits");
        (0..digits.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&digits[i..i + 2], 16).expect("hex digits"))
            .collect()
    }

    fn full_example() -> SetpointDatagram {
        SetpointDatagram {
            sequence: u32::MAX,
            legs: [true; LEGS],
            after_us: 1,
            q: std::array::from_fn(|j| j as f64 * 0.125 - 0.7),
            dq: Some(std::array::from_fn(|j| -(j as f64))),
            ddq: Some(std::array::from_fn(|j| j as f64 * 10.0)),
        }
    }

    #[test]
    fn the_encoder_writes_the_golden_datagram() {
        let bytes = encode(&golden_example());
        assert_eq!(bytes.len(), 208);
        assert_eq!(bytes, golden_bytes());
        assert_eq!(decode(&golden_bytes()), Ok(golden_example()));
    }

    #[test]
    fn datagrams_round_trip_for_each_layout() {
        let full = full_example();
        let velocities = SetpointDatagram { ddq: None, ..full };
        let positions = SetpointDatagram {
            dq: None,
            ddq: None,
            legs: [false, true, true, false],
            ..full
        };
        for (d, len) in [(full, 304), (velocities, 208), (positions, 112)] {
            let bytes = encode(&d);
            assert_eq!(bytes.len(), len);
            let back = decode(&bytes).unwrap();
            // Legs not carried come back as zeros.
            let keep = |v: [f64; ROBOT_JOINTS]| {
                std::array::from_fn(|j| {
                    if d.legs[j / JOINTS_PER_LEG] {
                        v[j]
                    } else {
                        0.0
                    }
                })
            };
            assert_eq!(
                back,
                SetpointDatagram {
                    q: keep(d.q),
                    dq: d.dq.map(keep),
                    ddq: d.ddq.map(keep),
                    ..d
                }
            );
        }
    }

    #[test]
    fn accelerations_without_velocities_are_not_written() {
        let d = SetpointDatagram {
            dq: None,
            ..full_example()
        };
        let bytes = encode(&d);
        assert_eq!((bytes.len(), bytes[5]), (112, 0));
        assert_eq!(decode(&bytes).unwrap().ddq, None);
    }

    #[test]
    fn the_values_of_legs_not_carried_are_not_read() {
        let mut bytes = encode(&golden_example());
        // FL's positions and velocities: any bits, a NaN among them.
        for at in (HEADER_BYTES + 3 * 8..HEADER_BYTES + 6 * 8).chain(112 + 24..112 + 48) {
            bytes[at] = 0xff;
        }
        assert_eq!(decode(&bytes), Ok(golden_example()));
    }

    #[test]
    fn each_fault_of_a_datagram_is_named() {
        let good = encode(&golden_example());
        let with = |at: usize, value: u8| {
            let mut b = good.clone();
            b[at] = value;
            decode(&b).unwrap_err()
        };
        assert_eq!(with(0, b'X'), WireError::Magic { found: *b"X1SP" });
        assert_eq!(with(4, 2), WireError::Version { found: 2 });
        assert_eq!(with(5, 0x05), WireError::UnknownFlags { found: 0x05 });
        assert_eq!(with(5, 0x02), WireError::AccelerationsWithoutVelocities);
        assert_eq!(with(6, 0), WireError::NoLegs);
        assert_eq!(with(6, 0x11), WireError::UnknownLegs { found: 0x11 });
        assert_eq!(with(7, 1), WireError::Reserved { found: 1 });
        // The flags say positions only: 112 bytes, not 208.
        assert_eq!(
            with(5, 0),
            WireError::Length {
                found: 208,
                expected: 112
            }
        );
        let length = |b: &[u8]| decode(b).unwrap_err();
        assert_eq!(
            length(&good[..207]),
            WireError::Length {
                found: 207,
                expected: 208
            }
        );
        let mut long = good.clone();
        long.extend_from_slice(&[0; 300]);
        assert_eq!(
            length(&long),
            WireError::Length {
                found: 508,
                expected: 208
            }
        );
        assert_eq!(
            length(&[]),
            WireError::Length {
                found: 0,
                expected: 112
            }
        );
        assert_eq!(
            length(b"A1S"),
            WireError::Length {
                found: 3,
                expected: 112
            }
        );
        assert!(with(5, 0).to_string().contains("208 bytes"));
        assert!(with(0, b'X').to_string().contains("A1SP"));
    }

    #[test]
    fn the_setpoint_socket_sits_beside_the_status_socket() {
        assert_eq!(
            socket_beside(Path::new(crate::status::DEFAULT_SOCKET)),
            Path::new("/run/a1legd/setpoints.sock")
        );
        assert_eq!(
            socket_beside(Path::new("status.sock")),
            Path::new("setpoints.sock")
        );
    }
}
