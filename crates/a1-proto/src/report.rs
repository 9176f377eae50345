//! What the encoder had to change to put a command or state on the wire.

use crate::{Kind, NUM_MOTORS};
use std::fmt;

/// A value that was not sent as requested.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limited {
    /// What the caller asked for (may be NaN or infinite).
    pub requested: f32,
    /// What the wire carries, decoded back to the user unit.
    pub sent: f32,
}

/// Which motor field was limited.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Field {
    /// Command `q`: non-finite, replaced by [`crate::POS_STOP_F`] (no position loop).
    Q,
    /// Command `dq`: non-finite, replaced by [`crate::VEL_STOP_F`] (no velocity loop).
    Dq,
    /// Command `tau`: outside [-128, 127.996] N m or NaN (sent as 0).
    Tau,
    /// Command `kp`: outside [0, 1023.97] or NaN (sent as 0).
    Kp,
    /// Command `kd`: outside [0, 2047.94] or NaN (sent as 0).
    Kd,
    /// State `tau_est`: outside [-128, 127.996] N m or NaN (sent as 0).
    TauEst,
}

impl Field {
    pub const fn name(self) -> &'static str {
        match self {
            Field::Q => "q",
            Field::Dq => "dq",
            Field::Tau => "tau",
            Field::Kp => "kp",
            Field::Kd => "kd",
            Field::TauEst => "tau_est",
        }
    }
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The limited fields of one motor record (`None`: sent as requested, up to resolution).
/// For a state, `tau` holds `tau_est` and the others stay `None`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct MotorLimits {
    pub q: Option<Limited>,
    pub dq: Option<Limited>,
    pub tau: Option<Limited>,
    pub kp: Option<Limited>,
    pub kd: Option<Limited>,
}

impl MotorLimits {
    pub fn any(&self) -> bool {
        self.q.is_some()
            || self.dq.is_some()
            || self.tau.is_some()
            || self.kp.is_some()
            || self.kd.is_some()
    }
}

/// Per motor, which values were limited on encoding, with requested and sent values. Plain
/// data (`Copy`), built without allocation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncodeReport {
    /// Whether this reports a command or a state encoding (names `tau` vs `tau_est`).
    pub kind: Kind,
    pub motors: [MotorLimits; NUM_MOTORS],
}

impl EncodeReport {
    /// A report with nothing limited.
    pub const fn clean(kind: Kind) -> Self {
        const NONE: MotorLimits = MotorLimits {
            q: None,
            dq: None,
            tau: None,
            kp: None,
            kd: None,
        };
        EncodeReport {
            kind,
            motors: [NONE; NUM_MOTORS],
        }
    }

    /// True if every value went out as requested (up to the fixed-point resolution).
    pub fn is_clean(&self) -> bool {
        !self.any_limited()
    }

    pub fn any_limited(&self) -> bool {
        self.motors.iter().any(MotorLimits::any)
    }

    /// Number of limited values.
    pub fn count(&self) -> usize {
        self.iter().count()
    }

    /// Every limited value as (motor index, field, values), in motor order.
    pub fn iter(&self) -> impl Iterator<Item = (usize, Field, Limited)> + '_ {
        let tau_field = match self.kind {
            Kind::Cmd => Field::Tau,
            Kind::State => Field::TauEst,
        };
        self.motors.iter().enumerate().flat_map(move |(i, m)| {
            [
                (Field::Q, m.q),
                (Field::Dq, m.dq),
                (tau_field, m.tau),
                (Field::Kp, m.kp),
                (Field::Kd, m.kd),
            ]
            .into_iter()
            .filter_map(move |(f, v)| v.map(|v| (i, f, v)))
        })
    }
}

/// One line per limited value: `motor 2 tau: requested 200, sent 127.99609`.
impl fmt::Display for EncodeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut first = true;
        for (motor, field, v) in self.iter() {
            if !first {
                writeln!(f)?;
            }
            first = false;
            write!(
                f,
                "motor {motor} {field}: requested {}, sent {}",
                v.requested, v.sent
            )?;
        }
        if first {
            f.write_str("nothing limited")?;
        }
        Ok(())
    }
}
