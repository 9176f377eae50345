//! Leg and joint names and their motor slot: motor = 3 leg + joint. The one leg type of the
//! workspace: the dynamics model (leg-dynamics) re-exports it.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A leg, in the SDK's and the URDF's order (FR = 0, FL = 1, RR = 2, RL = 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Leg {
    FR = 0,
    FL = 1,
    RR = 2,
    RL = 3,
}

/// A joint of a leg: hip (abduction) = 0, thigh = 1, calf = 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Joint {
    Hip = 0,
    Thigh = 1,
    Calf = 2,
}

/// The motor record index of `joint` on `leg` (0..12).
pub const fn motor_index(leg: Leg, joint: Joint) -> usize {
    3 * leg as usize + joint as usize
}

impl Leg {
    pub const ALL: [Leg; 4] = [Leg::FR, Leg::FL, Leg::RR, Leg::RL];

    pub const fn index(self) -> usize {
        self as usize
    }

    /// Motor index of `joint` on this leg.
    pub const fn motor(self, joint: Joint) -> usize {
        motor_index(self, joint)
    }

    /// The three motor indices of this leg: hip, thigh, calf.
    pub const fn motors(self) -> [usize; 3] {
        [
            motor_index(self, Joint::Hip),
            motor_index(self, Joint::Thigh),
            motor_index(self, Joint::Calf),
        ]
    }

    /// "FR", ...: also the URDF's name prefix (joints are "FR_hip_joint", ...).
    pub const fn name(self) -> &'static str {
        match self {
            Leg::FR => "FR",
            Leg::FL => "FL",
            Leg::RR => "RR",
            Leg::RL => "RL",
        }
    }

    /// +1 for front legs, -1 for rear legs (the sign of the hip's x offset).
    pub const fn x_sign(self) -> f64 {
        match self {
            Leg::FR | Leg::FL => 1.0,
            Leg::RR | Leg::RL => -1.0,
        }
    }

    /// +1 for left legs, -1 for right legs (the sign of the hip's y offset).
    pub const fn y_sign(self) -> f64 {
        match self {
            Leg::FL | Leg::RL => 1.0,
            Leg::FR | Leg::RR => -1.0,
        }
    }
}

impl Joint {
    pub const ALL: [Joint; 3] = [Joint::Hip, Joint::Thigh, Joint::Calf];
    /// Every joint's name, in joint order.
    pub const NAMES: [&'static str; 3] =
        [Joint::Hip.name(), Joint::Thigh.name(), Joint::Calf.name()];

    pub const fn index(self) -> usize {
        self as usize
    }

    pub const fn name(self) -> &'static str {
        match self {
            Joint::Hip => "hip",
            Joint::Thigh => "thigh",
            Joint::Calf => "calf",
        }
    }
}

impl fmt::Display for Leg {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for Joint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown leg `{found}`, expected one of FR, FL, RR, RL")]
pub struct ParseLegError {
    pub found: String,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown joint {found:?}, expected one of hip, thigh, calf")]
pub struct ParseJointError {
    pub found: String,
}

/// Case-insensitive, surrounding blanks ignored: "FR", "fr", " Fr", ...
impl FromStr for Leg {
    type Err = ParseLegError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Leg::ALL
            .into_iter()
            .find(|l| l.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| ParseLegError {
                found: s.to_owned(),
            })
    }
}

/// A set of legs, as command lines and configurations write it: "all", or leg names separated
/// by commas ("FR,RL"). In leg order, each leg once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LegSet([bool; 4]);

impl LegSet {
    pub const ALL: LegSet = LegSet([true; 4]);

    /// The set of `legs`.
    pub fn of(legs: &[Leg]) -> LegSet {
        let mut set = [false; 4];
        for l in legs {
            set[l.index()] = true;
        }
        LegSet(set)
    }

    pub fn contains(self, leg: Leg) -> bool {
        self.0[leg.index()]
    }

    /// The legs, in leg order.
    pub fn legs(self) -> impl Iterator<Item = Leg> {
        Leg::ALL.into_iter().filter(move |l| self.contains(*l))
    }

    pub fn is_empty(self) -> bool {
        !self.0.iter().any(|&b| b)
    }
}

impl fmt::Display for LegSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = self.legs().map(Leg::name).collect();
        f.write_str(&names.join(","))
    }
}

/// "all", or names separated by commas; an empty list is refused.
impl FromStr for LegSet {
    type Err = ParseLegError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.trim().eq_ignore_ascii_case("all") {
            return Ok(LegSet::ALL);
        }
        let mut legs = Vec::new();
        for part in s.split(',') {
            legs.push(part.parse::<Leg>()?);
        }
        Ok(LegSet::of(&legs))
    }
}

/// Case-insensitive: "hip", "thigh", "calf".
impl FromStr for Joint {
    type Err = ParseJointError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Joint::ALL
            .into_iter()
            .find(|j| j.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| ParseJointError {
                found: s.to_owned(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leg_sets_read_all_or_names_in_leg_order() {
        assert_eq!("all".parse::<LegSet>(), Ok(LegSet::ALL));
        let set: LegSet = "rl, FR".parse().unwrap();
        assert_eq!(set.legs().collect::<Vec<_>>(), [Leg::FR, Leg::RL]);
        assert_eq!(set.to_string(), "FR,RL");
        assert_eq!("FR,FR".parse::<LegSet>().unwrap().legs().count(), 1);
        let e = "FR,XX".parse::<LegSet>().unwrap_err();
        assert_eq!(e.found, "XX");
        assert!("".parse::<LegSet>().is_err());
    }

    #[test]
    fn indices_follow_the_sdk() {
        assert_eq!(motor_index(Leg::FR, Joint::Hip), 0);
        assert_eq!(motor_index(Leg::FR, Joint::Calf), 2);
        assert_eq!(motor_index(Leg::FL, Joint::Thigh), 4);
        assert_eq!(motor_index(Leg::RR, Joint::Hip), 6);
        assert_eq!(motor_index(Leg::RL, Joint::Calf), 11);
        assert_eq!(Leg::RL.motors(), [9, 10, 11]);
    }

    #[test]
    fn signs_follow_the_body_layout() {
        assert_eq!((Leg::FR.x_sign(), Leg::FR.y_sign()), (1.0, -1.0));
        assert_eq!((Leg::RL.x_sign(), Leg::RL.y_sign()), (-1.0, 1.0));
    }

    #[test]
    fn parse_names() {
        assert_eq!("fl".parse::<Leg>(), Ok(Leg::FL));
        assert_eq!("RR".parse::<Leg>(), Ok(Leg::RR));
        assert_eq!("Calf".parse::<Joint>(), Ok(Joint::Calf));
        assert_eq!(" rl ".parse::<Leg>(), Ok(Leg::RL));
        let e = "FX".parse::<Leg>().unwrap_err();
        assert!(e.to_string().contains("`FX`"));
        assert!("knee".parse::<Joint>().is_err());
    }
}
