//! Which of the four legs a model describes.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// One of the A1's legs, in the URDF / Unitree protocol order (FR, FL, RR, RL).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Leg {
    /// Front right.
    FR,
    /// Front left.
    FL,
    /// Rear right.
    RR,
    /// Rear left.
    RL,
}

impl Leg {
    /// All legs in protocol order.
    pub const ALL: [Leg; 4] = [Leg::FR, Leg::FL, Leg::RR, Leg::RL];

    /// The URDF name prefix, e.g. "FR" (joints are "FR_hip_joint", ...).
    pub fn prefix(self) -> &'static str {
        match self {
            Leg::FR => "FR",
            Leg::FL => "FL",
            Leg::RR => "RR",
            Leg::RL => "RL",
        }
    }

    /// Index in the protocol order FR=0, FL=1, RR=2, RL=3.
    pub fn index(self) -> usize {
        self as usize
    }

    /// +1 for front legs, -1 for rear legs (the sign of the hip's x offset).
    pub fn x_sign(self) -> f64 {
        match self {
            Leg::FR | Leg::FL => 1.0,
            Leg::RR | Leg::RL => -1.0,
        }
    }

    /// +1 for left legs, -1 for right legs (the sign of the hip's y offset).
    pub fn y_sign(self) -> f64 {
        match self {
            Leg::FL | Leg::RL => 1.0,
            Leg::FR | Leg::RR => -1.0,
        }
    }
}

impl fmt::Display for Leg {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.prefix())
    }
}

impl FromStr for Leg {
    type Err = crate::ModelError;

    /// Case-insensitive: "fr", "FR" and "Fr" all give `Leg::FR`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Leg::ALL
            .into_iter()
            .find(|leg| leg.prefix().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| crate::ModelError::UnknownLeg(s.to_string()))
    }
}
