//! The torque limiter of the command stage, with the one switch blend: after a configuration
//! switch the commanded torque moves at most `max_step` N m per tick for `ticks` ticks, so a
//! new law or new gains never make the torque jump.

use crate::telemetry::JOINTS;

/// What the limiter made of the controller's torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limited {
    /// Torque to command, N m.
    pub tau: [f64; JOINTS],
    /// Joints whose torque was changed.
    pub clipped: [bool; JOINTS],
}

impl Limited {
    pub fn any_clipped(&self) -> bool {
        self.clipped.iter().any(|&c| c)
    }
}

/// Torque limits and the switch blend.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueLimiter {
    /// The torque commanded at the previous tick (zero when it sent none).
    last: [f64; JOINTS],
    blend_left: u32,
    blend_max_step: f64,
    /// Largest torque change between consecutive ticks during the current or last blend.
    blend_peak_step: f64,
}

impl Default for TorqueLimiter {
    fn default() -> Self {
        Self {
            last: [0.0; JOINTS],
            blend_left: 0,
            blend_max_step: f64::INFINITY,
            blend_peak_step: 0.0,
        }
    }
}

impl TorqueLimiter {
    /// Starts a blend of `ticks` ticks with steps of at most `max_step` N m.
    pub fn begin_blend(&mut self, ticks: u32, max_step: f64) {
        self.blend_left = ticks;
        self.blend_max_step = max_step;
        self.blend_peak_step = 0.0;
    }

    /// Ticks left of the blend.
    pub fn blend_left(&self) -> u32 {
        self.blend_left
    }

    /// Largest torque change per tick in the current or last blend, N m.
    pub fn blend_peak_step(&self) -> f64 {
        self.blend_peak_step
    }

    /// Clamps `raw` to +-`limit` and, during a blend, to within `max_step` of the last tick.
    pub fn limit(&mut self, raw: [f64; JOINTS], limit: [f64; JOINTS]) -> Limited {
        let mut out = Limited {
            tau: [0.0; JOINTS],
            clipped: [false; JOINTS],
        };
        let blending = self.blend_left > 0;
        let mut step: f64 = 0.0;
        for j in 0..JOINTS {
            let mut t = raw[j].clamp(-limit[j], limit[j]);
            if blending {
                let s = self.blend_max_step;
                // The limit wins over the blend: a lowered limit holds from its first tick.
                t = t
                    .clamp(self.last[j] - s, self.last[j] + s)
                    .clamp(-limit[j], limit[j]);
                step = step.max((t - self.last[j]).abs());
            }
            out.clipped[j] = t != raw[j];
            out.tau[j] = t;
        }
        if blending {
            self.blend_peak_step = self.blend_peak_step.max(step);
            self.blend_left -= 1;
        }
        self.last = out.tau;
        out
    }

    /// A tick that sent no controller torque (ramp, damping, stop): a blend in progress ends,
    /// since the controller restarts when Run begins again.
    pub fn idle(&mut self) {
        self.last = [0.0; JOINTS];
        self.blend_left = 0;
    }
}

/// The damping gain for a joint the robot reports at `dq`: `kd`, lowered so that the braking
/// torque at that speed stays within `limit`. Damping is passive by construction (kp 0,
/// dq_des 0): a wrong speed can only weaken it, never drive the joint. An unknown speed
/// (not finite) cannot be bounded against: the damping stays whole, since it can only take
/// energy out of the leg (the loop passes only plausible, finite speeds).
pub fn damping_gain(kd: f64, dq: f64, limit: f64) -> f64 {
    let kd = kd.max(0.0);
    if !dq.is_finite() {
        return kd;
    }
    let implied = kd * dq.abs();
    if implied <= limit {
        kd
    } else {
        (limit / dq.abs()).max(0.0)
    }
}

/// The share s in [0, 1] of a PD command's gains (kp, kd) that keeps what it implies at the
/// measured state, |s (kp (q_des - q) + kd (dq_des - dq))|, within `limit`. The set-point
/// stays where the plan has it: a wrong measurement can only weaken the command (smaller
/// gains), never move its target. An unknown state gets no gain.
pub fn pd_gain_scale(
    q_des: f64,
    dq_des: f64,
    kp: f64,
    kd: f64,
    q: f64,
    dq: f64,
    limit: f64,
) -> f64 {
    let implied = (kp * (q_des - q) + kd * (dq_des - dq)).abs();
    if !implied.is_finite() {
        return 0.0;
    }
    if implied <= limit {
        1.0
    } else {
        (limit / implied).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_limit_clips_and_says_which_joint() {
        let mut l = TorqueLimiter::default();
        let out = l.limit([25.0, -3.0, -40.0], [20.0, 20.0, 33.5]);
        assert_eq!(out.tau, [20.0, -3.0, -33.5]);
        assert_eq!(out.clipped, [true, false, true]);
    }

    #[test]
    fn a_blend_bounds_each_step_then_ends() {
        let mut l = TorqueLimiter::default();
        l.limit([5.0, 0.0, 0.0], [20.0; 3]);
        l.begin_blend(3, 0.5);
        let steps: Vec<f64> = (0..3)
            .map(|_| l.limit([-5.0, 0.0, 0.0], [20.0; 3]).tau[0])
            .collect();
        assert_eq!(steps, vec![4.5, 4.0, 3.5]);
        assert_eq!(l.blend_peak_step(), 0.5);
        assert_eq!(l.blend_left(), 0);
        // Over: the raw torque passes.
        assert_eq!(l.limit([-5.0, 0.0, 0.0], [20.0; 3]).tau[0], -5.0);
    }

    #[test]
    fn a_lowered_limit_holds_at_once_even_during_a_blend() {
        let mut l = TorqueLimiter::default();
        l.limit([15.0, 0.0, 0.0], [20.0; 3]);
        l.begin_blend(100, 0.5);
        let out = l.limit([15.0, 0.0, 0.0], [5.0; 3]);
        assert_eq!(out.tau[0], 5.0);
        assert!(out.clipped[0]);
    }

    /// A ramp command's gains shrink so that the torque it implies stays within the bound;
    /// small errors keep the full gains. The set-point is not an input of the bound.
    #[test]
    fn a_pd_command_is_weakened_to_the_torque_bound_its_set_point_kept() {
        // 40 x 0.5 rad = 20 N m asked; the bound is 5.
        let s = pd_gain_scale(-1.0, 0.0, 40.0, 1.5, -1.5, 0.0, 5.0);
        assert!((s * 40.0 * 0.5 - 5.0).abs() < 1e-12, "{s}");
        assert_eq!(pd_gain_scale(-1.49, 0.0, 40.0, 1.5, -1.5, 0.0, 5.0), 1.0);
        assert_eq!(pd_gain_scale(-1.0, 0.0, 40.0, 1.5, f64::NAN, 0.0, 5.0), 0.0);
    }

    /// Damping of a fast joint: the gain falls so the braking torque stays within the bound;
    /// a glitched speed only weakens it; an unknown speed keeps the whole (passive) gain.
    #[test]
    fn damping_is_bounded_by_its_gain_never_by_a_set_point() {
        assert_eq!(damping_gain(2.0, 1.0, 5.0), 2.0);
        assert!((damping_gain(2.0, 10.0, 5.0) * 10.0 - 5.0).abs() < 1e-12);
        assert!((damping_gain(2.0, -40.0, 5.0) - 0.125).abs() < 1e-12);
        assert_eq!(damping_gain(2.0, f64::NAN, 5.0), 2.0);
        assert_eq!(damping_gain(2.0, f64::INFINITY, 5.0), 2.0);
        assert_eq!(damping_gain(-1.0, 1.0, 5.0), 0.0);
    }
}
