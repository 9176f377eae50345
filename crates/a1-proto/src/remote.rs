//! The 40-byte `wirelessRemote` field, in Unitree's `xRockerBtnDataStruct` layout:
//! head u8[2] @0, buttons u16 @2 (bit 0..15: R1, L1, start, select, R2, L2, F1, F2, A, B, X,
//! Y, up, right, down, left), then f32 lx @4, rx @8, ry @12, L2 @16, ly @20, idle u8[16] @24.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::{BitOr, BitOrAssign};
use std::str::FromStr;

/// Set of pressed remote buttons (the SDK's `xKeySwitchUnion`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Buttons(pub u16);

macro_rules! buttons {
    ($( $bit:literal $konst:ident $getter:ident $name:literal ),* $(,)?) => {
        impl Buttons {
            $( pub const $konst: Buttons = Buttons(1 << $bit); )*

            /// Every button with its name, in bit order.
            pub const ALL: [(Buttons, &'static str); 16] = [$( (Buttons::$konst, $name) ),*];

            $(
                #[doc = concat!("Whether ", $name, " is pressed.")]
                pub const fn $getter(self) -> bool {
                    self.0 & (1 << $bit) != 0
                }
            )*
        }
    };
}

buttons! {
    0 R1 r1 "R1",
    1 L1 l1 "L1",
    2 START start "start",
    3 SELECT select "select",
    4 R2 r2 "R2",
    5 L2 l2 "L2",
    6 F1 f1 "F1",
    7 F2 f2 "F2",
    8 A a "A",
    9 B b "B",
    10 X x "X",
    11 Y y "Y",
    12 UP up "up",
    13 RIGHT right "right",
    14 DOWN down "down",
    15 LEFT left "left",
}

impl Buttons {
    pub const NONE: Buttons = Buttons(0);

    pub const fn bits(self) -> u16 {
        self.0
    }

    /// True if every button of `other` is pressed (an empty `other` is always contained).
    pub const fn contains(self, other: Buttons) -> bool {
        self.0 & other.0 == other.0
    }

    /// True if any button of `other` is pressed.
    pub const fn intersects(self, other: Buttons) -> bool {
        self.0 & other.0 != 0
    }

    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
}

impl BitOr for Buttons {
    type Output = Buttons;
    fn bitor(self, rhs: Buttons) -> Buttons {
        Buttons(self.0 | rhs.0)
    }
}

impl BitOrAssign for Buttons {
    fn bitor_assign(&mut self, rhs: Buttons) {
        self.0 |= rhs.0;
    }
}

/// Pressed buttons joined by `+` (`L2+A`), or `none`.
impl fmt::Display for Buttons {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut first = true;
        for (b, name) in Buttons::ALL {
            if self.contains(b) {
                if !first {
                    f.write_str("+")?;
                }
                f.write_str(name)?;
                first = false;
            }
        }
        if first {
            f.write_str("none")?;
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown remote button {found:?}, expected names joined by '+' from R1, L1, start, select, R2, L2, F1, F2, A, B, X, Y, up, right, down, left"
)]
pub struct ParseButtonError {
    pub found: String,
}

/// Parses one button name or several joined by `+` (`"L2+A"`), case-insensitive.
impl FromStr for Buttons {
    type Err = ParseButtonError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut set = Buttons::NONE;
        for part in s.split('+') {
            let part = part.trim();
            let found = Buttons::ALL
                .iter()
                .find(|(_, name)| name.eq_ignore_ascii_case(part))
                .ok_or_else(|| ParseButtonError {
                    found: part.to_owned(),
                })?;
            set |= found.0;
        }
        Ok(set)
    }
}

/// The decoded wireless remote: buttons and sticks (sticks nominally in -1 .. 1, `l2` the
/// analog trigger in 0 .. 1).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Remote {
    pub head: [u8; 2],
    pub buttons: Buttons,
    pub lx: f32,
    pub rx: f32,
    pub ry: f32,
    pub l2: f32,
    pub ly: f32,
    pub idle: [u8; 16],
}

fn f32_at(raw: &[u8; 40], at: usize) -> f32 {
    f32::from_le_bytes([raw[at], raw[at + 1], raw[at + 2], raw[at + 3]])
}

impl Remote {
    /// Decodes the 40 bytes; every byte pattern is valid (sticks may be NaN if the sender
    /// put garbage there).
    pub fn decode(raw: &[u8; 40]) -> Remote {
        let mut idle = [0u8; 16];
        idle.copy_from_slice(&raw[24..40]);
        Remote {
            head: [raw[0], raw[1]],
            buttons: Buttons(u16::from_le_bytes([raw[2], raw[3]])),
            lx: f32_at(raw, 4),
            rx: f32_at(raw, 8),
            ry: f32_at(raw, 12),
            l2: f32_at(raw, 16),
            ly: f32_at(raw, 20),
            idle,
        }
    }

    /// The 40 wire bytes (for emulators and tests).
    pub fn encode(&self) -> [u8; 40] {
        let mut raw = [0u8; 40];
        raw[0..2].copy_from_slice(&self.head);
        raw[2..4].copy_from_slice(&self.buttons.0.to_le_bytes());
        for (k, v) in [self.lx, self.rx, self.ry, self.l2, self.ly]
            .iter()
            .enumerate()
        {
            raw[4 + 4 * k..8 + 4 * k].copy_from_slice(&v.to_le_bytes());
        }
        raw[24..40].copy_from_slice(&self.idle);
        raw
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bit_order_follows_the_sdk_bitfield() {
        // R1 is the least significant bit of the first button byte (raw[2]); left the most
        // significant of the second (raw[3]).
        let mut raw = [0u8; 40];
        raw[2] = 0b0000_0001;
        assert!(Remote::decode(&raw).buttons.r1());
        raw[2] = 0b0010_0000;
        assert!(Remote::decode(&raw).buttons.l2());
        raw[2] = 0;
        raw[3] = 0b0000_0001;
        assert!(Remote::decode(&raw).buttons.a());
        raw[3] = 0b1000_0000;
        let b = Remote::decode(&raw).buttons;
        assert!(b.left() && !b.a() && !b.down());
    }

    #[test]
    fn sticks_at_their_offsets() {
        let mut raw = [0u8; 40];
        raw[4..8].copy_from_slice(&0.25f32.to_le_bytes());
        raw[8..12].copy_from_slice(&(-0.5f32).to_le_bytes());
        raw[12..16].copy_from_slice(&0.75f32.to_le_bytes());
        raw[16..20].copy_from_slice(&1.0f32.to_le_bytes());
        raw[20..24].copy_from_slice(&(-1.0f32).to_le_bytes());
        let r = Remote::decode(&raw);
        assert_eq!(
            (r.lx, r.rx, r.ry, r.l2, r.ly),
            (0.25, -0.5, 0.75, 1.0, -1.0)
        );
    }

    #[test]
    fn encode_decode_round_trip_keeps_every_byte() {
        let raw: [u8; 40] = std::array::from_fn(|k| (k * 7 + 3) as u8);
        assert_eq!(Remote::decode(&raw).encode(), raw);
    }

    #[test]
    fn contains_and_parse() {
        let b = Buttons::L2 | Buttons::A;
        assert!(b.contains(Buttons::L2));
        assert!(b.contains(Buttons::L2 | Buttons::A));
        assert!(!b.contains(Buttons::L2 | Buttons::B));
        assert!(b.intersects(Buttons::B | Buttons::A));
        assert_eq!("l2+A".parse::<Buttons>(), Ok(b));
        assert_eq!(b.to_string(), "L2+A");
        assert!("L3".parse::<Buttons>().is_err());
        assert_eq!(Buttons::NONE.to_string(), "none");
    }
}
