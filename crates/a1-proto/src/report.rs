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

    /// The five per-motor slots, in report order.
    const SLOTS: usize = 5;

    const fn slot(self) -> usize {
        match self {
            Field::Q => 0,
            Field::Dq => 1,
            Field::Tau | Field::TauEst => 2,
            Field::Kp => 3,
            Field::Kd => 4,
        }
    }

    /// What the encoder puts on the wire for a requested value it had to limit, in user units.
    fn sent_for(self, requested: f32) -> f32 {
        match self {
            Field::Q => crate::POS_STOP_F,
            Field::Dq => crate::VEL_STOP_F,
            Field::Tau | Field::TauEst => crate::fixed::quantize_tau(requested),
            Field::Kp => crate::fixed::quantize_kp(requested),
            Field::Kd => crate::fixed::quantize_kd(requested),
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

/// Bits of one motor's limited fields, in [`Field`] slot order (bit 0 = q ... bit 4 = kd).
pub(crate) type MotorFlags = u8;

/// Per motor, which values were limited on encoding, with requested and sent values. Plain
/// data (`Copy`, a few hundred bytes), built without allocation: a bit per motor field, and the
/// requested values of the motors that have a bit set (the sent value follows from it).
#[derive(Clone, Copy, Debug)]
pub struct EncodeReport {
    /// Whether this reports a command or a state encoding (names `tau` vs `tau_est`).
    pub kind: Kind,
    /// Bit `5 * motor + slot`.
    limited: u128,
    /// Requested values per motor in slot order; meaningful where `limited` has a bit.
    requested: [[f32; Field::SLOTS]; NUM_MOTORS],
}

impl EncodeReport {
    /// A report with nothing limited.
    pub const fn clean(kind: Kind) -> Self {
        EncodeReport {
            kind,
            limited: 0,
            requested: [[0.0; Field::SLOTS]; NUM_MOTORS],
        }
    }

    /// Records that `motor` had the fields in `flags` limited; `requested` in slot order.
    #[cold]
    pub(crate) fn record(
        &mut self,
        motor: usize,
        flags: MotorFlags,
        requested: [f32; Field::SLOTS],
    ) {
        self.limited |= (flags as u128) << (Field::SLOTS * motor);
        self.requested[motor] = requested;
    }

    /// True if every value went out as requested (up to the fixed-point resolution).
    pub fn is_clean(&self) -> bool {
        self.limited == 0
    }

    pub fn any_limited(&self) -> bool {
        !self.is_clean()
    }

    /// Number of limited values.
    pub fn count(&self) -> usize {
        self.limited.count_ones() as usize
    }

    fn tau_field(&self) -> Field {
        match self.kind {
            Kind::Cmd => Field::Tau,
            Kind::State => Field::TauEst,
        }
    }

    /// The limited value of `field` of `motor`, if it was limited (`Tau` and `TauEst` name
    /// the same slot). `None` for a motor index past the last.
    pub fn get(&self, motor: usize, field: Field) -> Option<Limited> {
        if motor >= NUM_MOTORS {
            return None;
        }
        let bit = Field::SLOTS * motor + field.slot();
        (self.limited >> bit & 1 == 1).then(|| {
            let requested = self.requested[motor][field.slot()];
            Limited {
                requested,
                sent: field.sent_for(requested),
            }
        })
    }

    /// All limited fields of one motor.
    pub fn motor(&self, motor: usize) -> MotorLimits {
        MotorLimits {
            q: self.get(motor, Field::Q),
            dq: self.get(motor, Field::Dq),
            tau: self.get(motor, self.tau_field()),
            kp: self.get(motor, Field::Kp),
            kd: self.get(motor, Field::Kd),
        }
    }

    /// Every limited value as (motor index, field, values), in motor order.
    pub fn iter(&self) -> impl Iterator<Item = (usize, Field, Limited)> + '_ {
        let fields = [Field::Q, Field::Dq, self.tau_field(), Field::Kp, Field::Kd];
        (0..NUM_MOTORS).flat_map(move |i| {
            fields
                .into_iter()
                .filter_map(move |f| self.get(i, f).map(|v| (i, f, v)))
        })
    }
}

/// Equal when the same fields are limited from the same requested values (bit for bit).
impl PartialEq for EncodeReport {
    fn eq(&self, other: &Self) -> bool {
        self.kind == other.kind
            && self.limited == other.limited
            && self
                .iter()
                .zip(other.iter())
                .all(|(a, b)| a.2.requested.to_bits() == b.2.requested.to_bits())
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        LowCmd, LowState, MotorCmd, POS_STOP_F, Robot, VEL_STOP_F, encode_cmd, encode_state,
    };

    #[test]
    fn every_field_reports_requested_and_sent() {
        let mut cmd = LowCmd::init(Robot::A1);
        cmd.motor_cmd[19] = MotorCmd::pd(f32::NAN, f32::INFINITY, 5000.0, -3.0, f32::NAN);
        cmd.motor_cmd[0] = MotorCmd::torque(-300.0);
        let mut out = [0u8; crate::MAX_DATAGRAM_LEN];
        let r = encode_cmd(&cmd, Robot::A1, &mut out).expect("encodes");
        assert_eq!(r.count(), 6);
        assert_eq!(
            r.get(0, Field::Tau).map(|l| l.sent),
            Some(crate::fixed::TAU_MIN)
        );
        let m = r.motor(19);
        assert_eq!(m.q.map(|l| l.sent), Some(POS_STOP_F));
        assert!(m.q.is_some_and(|l| l.requested.is_nan()));
        assert_eq!(
            m.dq.map(|l| (l.requested, l.sent)),
            Some((f32::INFINITY, VEL_STOP_F))
        );
        assert_eq!(m.kp.map(|l| l.sent), Some(crate::fixed::KP_MAX));
        assert_eq!(m.kd.map(|l| (l.requested, l.sent)), Some((-3.0, 0.0)));
        assert_eq!(m.tau.map(|l| l.sent), Some(0.0));
        assert_eq!(r.motor(5), MotorLimits::default());
        assert_eq!(r.get(20, Field::Tau), None);
        let order: Vec<_> = r.iter().map(|(i, f, _)| (i, f)).collect();
        assert_eq!(
            order,
            [
                (0, Field::Tau),
                (19, Field::Q),
                (19, Field::Dq),
                (19, Field::Tau),
                (19, Field::Kp),
                (19, Field::Kd)
            ]
        );
        assert_eq!(r, r);
        assert_ne!(r, EncodeReport::clean(Kind::Cmd));
        assert!(
            r.to_string()
                .starts_with("motor 0 tau: requested -300, sent -128")
        );
    }

    #[test]
    fn state_reports_name_tau_est() {
        let mut state = LowState::default_for(Robot::Go1);
        state.motor_state[3].tau_est = 1e6;
        let mut out = [0u8; crate::MAX_DATAGRAM_LEN];
        let r = encode_state(&state, Robot::Go1, &mut out).expect("encodes");
        let all: Vec<_> = r.iter().collect();
        assert_eq!(all.len(), 1);
        assert_eq!((all[0].0, all[0].1), (3, Field::TauEst));
        assert_eq!(all[0].2.sent, crate::fixed::TAU_MAX);
        assert_eq!(r.get(3, Field::TauEst), r.get(3, Field::Tau));
        assert_eq!(
            EncodeReport::clean(Kind::State).to_string(),
            "nothing limited"
        );
    }
}
