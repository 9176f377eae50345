//! Which robot's wire variant is spoken, and telling command from state by length.

use crate::{A1_LOWCMD_LEN, A1_LOWSTATE_LEN, GO1_LOWCMD_LEN, GO1_LOWSTATE_LEN};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The wire variant: Unitree A1 (SDK v3.2 .. 3.3.4) or Go1 (SDK v3.8.x).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Robot {
    #[default]
    A1,
    Go1,
}

impl Robot {
    /// Every variant, for iteration in tests and tools.
    pub const ALL: [Robot; 2] = [Robot::A1, Robot::Go1];

    /// Length of this robot's command datagram.
    pub const fn cmd_len(self) -> usize {
        match self {
            Robot::A1 => A1_LOWCMD_LEN,
            Robot::Go1 => GO1_LOWCMD_LEN,
        }
    }

    /// Length of this robot's state datagram.
    pub const fn state_len(self) -> usize {
        match self {
            Robot::A1 => A1_LOWSTATE_LEN,
            Robot::Go1 => GO1_LOWSTATE_LEN,
        }
    }

    /// Datagram length of `kind` on this robot.
    pub const fn len(self, kind: Kind) -> usize {
        match kind {
            Kind::Cmd => self.cmd_len(),
            Kind::State => self.state_len(),
        }
    }

    /// Lowercase name, as in JSON and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Robot::A1 => "a1",
            Robot::Go1 => "go1",
        }
    }
}

impl fmt::Display for Robot {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown robot name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown robot {found:?}, expected \"a1\" or \"go1\"")]
pub struct ParseRobotError {
    pub found: String,
}

impl FromStr for Robot {
    type Err = ParseRobotError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.eq_ignore_ascii_case("a1") {
            Ok(Robot::A1)
        } else if s.eq_ignore_ascii_case("go1") {
            Ok(Robot::Go1)
        } else {
            Err(ParseRobotError {
                found: s.to_owned(),
            })
        }
    }
}

/// Which of the two datagrams a buffer holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// `LowCmd`, PC -> robot.
    Cmd,
    /// `LowState`, robot -> PC.
    State,
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Kind::Cmd => "command",
            Kind::State => "state",
        })
    }
}

/// Tells a command from a state by its length (the only thing that distinguishes them on the
/// wire); `None` if `len` is neither of `robot`'s lengths.
pub const fn detect(robot: Robot, len: usize) -> Option<Kind> {
    if len == robot.cmd_len() {
        Some(Kind::Cmd)
    } else if len == robot.state_len() {
        Some(Kind::State)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_reject_unknown() {
        for r in Robot::ALL {
            assert_eq!(r.to_string().parse::<Robot>(), Ok(r));
        }
        assert_eq!("GO1".parse::<Robot>(), Ok(Robot::Go1));
        let e = "b1".parse::<Robot>().unwrap_err();
        assert!(e.to_string().contains("\"b1\""), "{e}");
    }

    #[test]
    fn detect_by_length() {
        assert_eq!(detect(Robot::A1, 610), Some(Kind::Cmd));
        assert_eq!(detect(Robot::A1, 771), Some(Kind::State));
        assert_eq!(detect(Robot::Go1, 614), Some(Kind::Cmd));
        assert_eq!(detect(Robot::Go1, 807), Some(Kind::State));
        assert_eq!(detect(Robot::A1, 614), None);
        assert_eq!(detect(Robot::Go1, 0), None);
    }
}
