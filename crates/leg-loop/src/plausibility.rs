//! Plausibility: a state that the motor cannot physically have produced is not used.
//!
//! Each fresh state of a leg is compared with the last plausible one: a joint that moved
//! farther than the motor can in the time between them, a speed beyond the motor's limit or
//! one that disagrees with the change of position, a torque estimate beyond the motor's peak,
//! a temperature that jumps, or a value that is not finite makes it implausible. The loop then
//! goes on with the last plausible state (the controller and the supervisor see no new state
//! this tick), counts the reason, and the supervisor trips only if implausible states last
//! for `implausible_fault_ns` ([`crate::supervisor`]).
//!
//! A lasting change that is real (an encoder that was re-zeroed, a leg knocked while the loop
//! is not driving it) is adopted once it has lasted `implausible_fault_ns` and the last
//! `start_states` states agree with each other, and only while the leg is not being driven
//! (not in Ramp or Run), so no new pose ever reaches the controller without a trip first, and
//! a burst shorter than the fault time is never adopted (it is as good as lost states).

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::names::{FaultReason, Implausible};
use crate::supervisor::{Measured, SupervisorParams};
use crate::telemetry::JOINTS;

impl Implausible {
    /// The fault a lasting implausibility latches: a temperature at the fault threshold
    /// is believed as an overheat (the conservative reading), a non-finite value keeps its
    /// name, anything else is an implausible state.
    pub fn fault(self, m: &Measured, p: &SupervisorParams) -> FaultReason {
        match self {
            Implausible::NonFinite => FaultReason::NonFinite,
            Implausible::Temperature if m.temperature.iter().any(|&t| t >= p.temperature_fault) => {
                FaultReason::Overheat
            }
            _ => FaultReason::Implausible,
        }
    }
}

/// A state and when it arrived (the loop's clock, ns, and the robot's tick, ms).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Seen {
    m: Measured,
    at_ns: u64,
    tick: Option<u32>,
}

/// What the filter made of one fresh state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// The state to use, if it is plausible.
    pub plausible: Option<Measured>,
    /// Why it is not, and the joint.
    pub rejected: Option<(Implausible, usize)>,
}

/// The filter of one leg.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlausibilityFilter {
    reference: Option<Seen>,
    /// The last rejected state and how many consecutive rejected states agree with it.
    candidate: Option<Seen>,
    agreeing: u32,
    /// Since when every fresh state has been implausible, ns.
    since_ns: Option<u64>,
    /// The last rejection (reason, joint) and the state it was found in.
    last_rejection: Option<(Implausible, usize, Measured)>,
}

impl PlausibilityFilter {
    /// Judges a fresh state `m` that arrived at `now_ns` with robot tick `tick` (`None` when
    /// the robot does not fill it). `may_adopt`: the leg is not driven (a lasting change may
    /// become the new reference).
    pub fn judge(
        &mut self,
        m: Measured,
        tick: Option<u32>,
        now_ns: u64,
        p: &SupervisorParams,
        may_adopt: bool,
    ) -> Verdict {
        let seen = Seen {
            m,
            at_ns: now_ns,
            tick,
        };
        let rejected = absolute_check(&m, p).or_else(|| {
            self.reference
                .as_ref()
                .and_then(|r| relative_check(r, &seen, p))
        });
        let Some((reason, joint)) = rejected else {
            self.accept(seen);
            return Verdict {
                plausible: Some(m),
                rejected: None,
            };
        };
        self.since_ns.get_or_insert(now_ns);
        self.last_rejection = Some((reason, joint, m));
        let agrees = self.candidate.as_ref().is_some_and(|c| {
            absolute_check(&m, p).is_none() && relative_check(c, &seen, p).is_none()
        });
        self.agreeing = if agrees { self.agreeing + 1 } else { 1 };
        self.candidate = Some(seen);
        let lasting = self.implausible_for_ns(now_ns) >= p.implausible_fault_ns;
        if may_adopt
            && lasting
            && self.agreeing >= p.start_states.max(1)
            && absolute_check(&m, p).is_none()
        {
            self.accept(seen);
            return Verdict {
                plausible: Some(m),
                rejected: None,
            };
        }
        Verdict {
            plausible: None,
            rejected: Some((reason, joint)),
        }
    }

    fn accept(&mut self, seen: Seen) {
        self.reference = Some(seen);
        self.candidate = None;
        self.agreeing = 0;
        self.since_ns = None;
    }

    /// How long every fresh state has been implausible at `now_ns` (0: the last was
    /// plausible), ns.
    pub fn implausible_for_ns(&self, now_ns: u64) -> u64 {
        self.since_ns.map_or(0, |t| now_ns.saturating_sub(t))
    }

    /// The fault a lasting implausibility latches, with its joint, if states are
    /// implausible now.
    pub fn lasting_fault(&self, p: &SupervisorParams) -> Option<(FaultReason, usize)> {
        self.since_ns?;
        let (reason, joint, m) = self.last_rejection?;
        Some((reason.fault(&m, p), joint))
    }
}

/// What no motor can report, whatever came before.
fn absolute_check(m: &Measured, p: &SupervisorParams) -> Option<(Implausible, usize)> {
    for j in 0..JOINTS {
        let finite = m.q[j].is_finite()
            && m.dq[j].is_finite()
            && m.tau_est[j].is_finite()
            && m.temperature[j].is_finite();
        if !finite {
            return Some((Implausible::NonFinite, j));
        }
    }
    for j in 0..JOINTS {
        if m.dq[j].abs() > p.plausible_velocity {
            return Some((Implausible::Velocity, j));
        }
        if m.tau_est[j].abs() > p.plausible_torque {
            return Some((Implausible::Torque, j));
        }
    }
    None
}

/// How much less robot time than wall time may pass between two states (late arrivals), s.
const ROBOT_TIME_SLACK_S: f64 = 5e-3;

/// What the motor cannot have done since `from`.
fn relative_check(from: &Seen, to: &Seen, p: &SupervisorParams) -> Option<(Implausible, usize)> {
    // Wall time bounds the robot time between the two (a late state covers no more of it),
    // plus a period for the jitter of arrivals.
    let wall_s = to.at_ns.saturating_sub(from.at_ns) as f64 * 1e-9 + p.period;
    // The robot's own clock, when it has one and it advanced plausibly, for the speed check.
    let robot_s = match (from.tick, to.tick) {
        (Some(a), Some(b)) => {
            let ms = b.wrapping_sub(a) as i32;
            (ms > 0).then_some(f64::from(ms) * 1e-3)
        }
        _ => None,
    }
    // A robot clock far behind the wall time (states it did not count) is not believed.
    .filter(|&s| s <= wall_s + p.period && s >= wall_s - ROBOT_TIME_SLACK_S)
    .unwrap_or(wall_s);
    for j in 0..JOINTS {
        let moved = to.m.q[j] - from.m.q[j];
        if moved.abs() > p.plausible_velocity * wall_s + p.plausible_position_margin {
            return Some((Implausible::Position, j));
        }
        let mean_speed = 0.5 * (to.m.dq[j] + from.m.dq[j]);
        if (moved / robot_s - mean_speed).abs() > p.plausible_velocity_mismatch {
            return Some((Implausible::VelocityMismatch, j));
        }
        if (to.m.temperature[j] - from.m.temperature[j]).abs() > p.plausible_temperature_step {
            return Some((Implausible::Temperature, j));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn at(q: [f64; 3], dq: [f64; 3]) -> Measured {
        Measured {
            q,
            dq,
            tau_est: [0.0; 3],
            temperature: [35.0; 3],
            buttons: 0,
        }
    }

    fn p() -> SupervisorParams {
        SupervisorParams::default()
    }

    /// A leg moving at 1 rad/s on every joint, one state per millisecond.
    fn moving(k: u32) -> Measured {
        let q = -1.0 + f64::from(k) * 1e-3;
        at([q, q + 1.5, q - 0.5], [1.0; 3])
    }

    fn feed(f: &mut PlausibilityFilter, k: u32, m: Measured, may_adopt: bool) -> Verdict {
        f.judge(m, Some(k), u64::from(k) * MS, &p(), may_adopt)
    }

    #[test]
    fn a_smoothly_moving_leg_is_plausible_throughout() {
        let mut f = PlausibilityFilter::default();
        for k in 0..500 {
            let v = feed(&mut f, k, moving(k), false);
            assert_eq!(v.plausible, Some(moving(k)), "state {k}");
        }
        assert_eq!(f.implausible_for_ns(500 * MS), 0);
    }

    #[test]
    fn each_kind_of_glitch_is_rejected_alone_and_the_next_state_is_used() {
        type Glitch = (Implausible, fn(&mut Measured));
        let glitches: [Glitch; 6] = [
            (Implausible::Position, |m| m.q[2] += 0.8),
            (Implausible::Velocity, |m| m.dq[1] = 40.0),
            (Implausible::VelocityMismatch, |m| m.dq[0] += 12.0),
            (Implausible::Torque, |m| m.tau_est[1] = 200.0),
            (Implausible::Temperature, |m| m.temperature[0] = 90.0),
            (Implausible::NonFinite, |m| m.q[1] = f64::NAN),
        ];
        for (reason, glitch) in glitches {
            let mut f = PlausibilityFilter::default();
            for k in 0..10 {
                feed(&mut f, k, moving(k), false);
            }
            let mut bad = moving(10);
            glitch(&mut bad);
            let v = feed(&mut f, 10, bad, false);
            assert_eq!(v.plausible, None, "{reason}");
            assert_eq!(v.rejected.map(|r| r.0), Some(reason));
            assert_eq!(f.implausible_for_ns(10 * MS), 0);
            assert_eq!(f.implausible_for_ns(11 * MS), MS);
            assert_eq!(
                feed(&mut f, 11, moving(11), false).plausible,
                Some(moving(11))
            );
            assert_eq!(f.implausible_for_ns(11 * MS), 0, "{reason}");
        }
    }

    #[test]
    fn a_lasting_jump_is_adopted_only_while_the_leg_is_not_driven() {
        let mut f = PlausibilityFilter::default();
        let still = |q: f64| at([0.0, 1.0, q], [0.0; 3]);
        for k in 0..5 {
            feed(&mut f, k, still(-1.5), false);
        }
        // The calf reads 0.5 rad elsewhere from now on.
        for k in 5..100 {
            assert_eq!(
                feed(&mut f, k, still(-1.0), false).plausible,
                None,
                "state {k}"
            );
        }
        assert_eq!(f.implausible_for_ns(100 * MS), 95 * MS);
        assert_eq!(f.lasting_fault(&p()), Some((FaultReason::Implausible, 2)));
        // Not driven (in Fault): the new pose is adopted once it has agreed for long enough.
        let adopted = (100..200)
            .find(|&k| feed(&mut f, k, still(-1.0), true).plausible.is_some())
            .expect("adopted");
        assert_eq!(adopted, 100, "it had agreed for long enough already");
        assert_eq!(f.lasting_fault(&p()), None);
    }

    #[test]
    fn an_overheat_that_lasts_is_believed_as_an_overheat() {
        let mut f = PlausibilityFilter::default();
        feed(&mut f, 0, moving(0), false);
        let mut hot = moving(1);
        hot.temperature = [121.0; 3];
        assert!(feed(&mut f, 1, hot, false).plausible.is_none());
        assert_eq!(f.lasting_fault(&p()), Some((FaultReason::Overheat, 0)));
    }
}
