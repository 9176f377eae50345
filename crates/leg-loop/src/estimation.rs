//! Joint-velocity estimation: what the controllers take as dq.
//!
//! A real A1 reports dq as its motor's own estimate, about 0.1 rad/s of noise; its encoder
//! position is precise (1e-5 rad steps) and arrives at 1 kHz. The default estimator is a
//! Kalman filter per joint on the encoder positions alone: a constant-acceleration model
//! (position, velocity, acceleration driven by white jerk), predicted over the robot's own
//! time between states, so a lost state widens the step instead of corrupting the derivative.
//! Its one tuning is the bandwidth: the jerk intensity is set so that the filter's poles sit
//! at about that frequency (for a chain of three integrators the steady-state Kalman filter
//! has Butterworth poles of radius (q / r)^(1/6)). `lowpass` (a first-order low-pass of the
//! reported dq) is the baseline; `raw` passes the report through.
//!
//! The estimate feeds the controllers only. The supervisor's checks (velocity trip, damping
//! bounds, plausibility) keep the raw report: it is the conservative reading there, a fast
//! joint is never hidden behind a filter's lag.

use crate::names::VelocityEstimator;
use nalgebra::{Matrix3, Vector3};

/// Standard deviation of an encoder reading, rad: a 1e-5 rad step's quantization error
/// (step / sqrt(12)). The filter's gains depend only on the ratio of jerk to this.
const POSITION_NOISE: f64 = 3e-6;
/// Initial velocity uncertainty, rad/s: the reported dq the filter starts from is this good.
const INITIAL_VELOCITY_STD: f64 = 0.3;
/// Initial acceleration uncertainty, rad/s^2.
const INITIAL_ACCELERATION_STD: f64 = 50.0;
/// A gap between states longer than this restarts the estimate from the state, s.
const RESTART_GAP_S: f64 = 0.05;

/// The estimator's settings (`[estimation]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimationParams {
    pub velocity: VelocityEstimator,
    /// Kalman filter bandwidth, Hz.
    pub kalman_bandwidth_hz: f64,
    /// Cut-off of the low-pass baseline, Hz.
    pub lowpass_cutoff_hz: f64,
}

impl Default for EstimationParams {
    fn default() -> Self {
        EstimationParams {
            velocity: VelocityEstimator::Kalman,
            kalman_bandwidth_hz: 40.0,
            lowpass_cutoff_hz: 20.0,
        }
    }
}

impl EstimationParams {
    /// Continuous white-jerk intensity that puts the Kalman filter's poles at the bandwidth,
    /// rad^2 / s^5.
    fn jerk_intensity(&self) -> f64 {
        let omega = std::f64::consts::TAU * self.kalman_bandwidth_hz;
        POSITION_NOISE * POSITION_NOISE * omega.powi(6)
    }
}

/// One joint's constant-acceleration Kalman filter.
#[derive(Debug, Clone, Copy, PartialEq)]
struct JointKalman {
    /// Position, velocity, acceleration.
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

impl JointKalman {
    fn start(q: f64, dq: f64) -> JointKalman {
        JointKalman {
            x: Vector3::new(q, dq, 0.0),
            p: Matrix3::from_diagonal(&Vector3::new(
                POSITION_NOISE * POSITION_NOISE,
                INITIAL_VELOCITY_STD * INITIAL_VELOCITY_STD,
                INITIAL_ACCELERATION_STD * INITIAL_ACCELERATION_STD,
            )),
        }
    }

    /// Predicts over `dt` s under white jerk of intensity `jerk`, then takes position `q`.
    fn step(&mut self, q: f64, dt: f64, jerk: f64) {
        let (dt2, dt3) = (dt * dt, dt * dt * dt);
        let f = Matrix3::new(1.0, dt, 0.5 * dt2, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
        let (dt4, dt5) = (dt3 * dt, dt3 * dt2);
        let q_noise = jerk
            * Matrix3::new(
                dt5 / 20.0,
                dt4 / 8.0,
                dt3 / 6.0,
                dt4 / 8.0,
                dt3 / 3.0,
                dt2 / 2.0,
                dt3 / 6.0,
                dt2 / 2.0,
                dt,
            );
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + q_noise;
        // Scalar measurement of the position: the gain is P's first column over its (0, 0).
        let innovation = q - self.x[0];
        let s = self.p[(0, 0)] + POSITION_NOISE * POSITION_NOISE;
        let gain = self.p.column(0) / s;
        self.x += gain * innovation;
        self.p -= gain * self.p.row(0);
        // Keep P symmetric against rounding.
        self.p = 0.5 * (self.p + self.p.transpose());
    }
}

/// A leg's velocity estimator, fed every plausible fresh state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegEstimator {
    kind: VelocityEstimator,
    kalman: [JointKalman; 3],
    /// Robot time of the last state, s (the robot's tick, or the loop's clock without one).
    last_time_s: Option<f64>,
    /// The joint velocities last estimated, rad/s (the low-pass's own state too).
    dq: [f64; 3],
}

impl Default for LegEstimator {
    fn default() -> Self {
        LegEstimator {
            kind: VelocityEstimator::Kalman,
            kalman: [JointKalman::start(0.0, 0.0); 3],
            last_time_s: None,
            dq: [0.0; 3],
        }
    }
}

impl LegEstimator {
    /// Takes a plausible state (`q`, reported `dq`) sampled at robot time `time_s`.
    pub fn update(&mut self, q: &[f64; 3], dq: &[f64; 3], time_s: f64, params: &EstimationParams) {
        let last = self.last_time_s.replace(time_s);
        let Some(dt) = last
            .map(|last| time_s - last)
            .filter(|dt| *dt > 0.0 && *dt <= RESTART_GAP_S)
        else {
            self.restart(q, dq, params.velocity);
            return;
        };
        if params.velocity != self.kind {
            // A switch carries the last estimate over: no step in what the controller sees.
            let carried = self.dq;
            self.restart(q, &carried, params.velocity);
        }
        match self.kind {
            VelocityEstimator::Raw => self.dq = *dq,
            VelocityEstimator::LowPass => {
                let blend = 1.0 - (-std::f64::consts::TAU * params.lowpass_cutoff_hz * dt).exp();
                for (smooth, reported) in self.dq.iter_mut().zip(dq) {
                    *smooth += blend * (reported - *smooth);
                }
            }
            VelocityEstimator::Kalman => {
                let jerk = params.jerk_intensity();
                for ((filter, out), q) in self.kalman.iter_mut().zip(&mut self.dq).zip(q) {
                    filter.step(*q, dt, jerk);
                    *out = filter.x[1];
                }
            }
        }
    }

    fn restart(&mut self, q: &[f64; 3], dq: &[f64; 3], kind: VelocityEstimator) {
        self.kind = kind;
        for j in 0..3 {
            self.kalman[j] = JointKalman::start(q[j], dq[j]);
        }
        self.dq = *dq;
    }

    /// The joint velocities last estimated, rad/s.
    pub fn velocity(&self) -> [f64; 3] {
        self.dq
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A joint on q = a sin(w t) (plus an offset), read through a 1e-5 rad encoder.
    fn sine(t: f64) -> (f64, f64) {
        let (a, w) = (0.3, std::f64::consts::TAU * 1.5);
        let q = -1.0 + a * (w * t).sin();
        ((q / 1e-5).round() * 1e-5, a * w * (w * t).cos())
    }

    fn gaussian(state: &mut u64) -> f64 {
        // Sum of 12 uniforms minus 6: close enough to a standard normal for a test signal.
        (0..12)
            .map(|_| {
                *state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (*state >> 11) as f64 / (1u64 << 53) as f64
            })
            .sum::<f64>()
            - 6.0
    }

    /// RMS velocity error over the last 2 of 3 s at 1 kHz, the report carrying 0.1 rad/s of
    /// noise; `lost` drops every n-th state.
    fn rms_error(params: &EstimationParams, lost_every: Option<u64>) -> f64 {
        let mut est = LegEstimator::default();
        let mut rng = 7;
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..3000u64 {
            let t = k as f64 * 1e-3;
            let (q, dq) = sine(t);
            let reported = dq + 0.1 * gaussian(&mut rng);
            if lost_every.is_some_and(|m| k % m == 0) {
                continue;
            }
            est.update(&[q; 3], &[reported; 3], t, params);
            if k >= 1000 {
                sum += (est.velocity()[0] - dq).powi(2);
                n += 1;
            }
        }
        (sum / n as f64).sqrt()
    }

    #[test]
    fn the_kalman_filter_beats_the_low_pass_and_the_raw_report_on_a_known_signal() {
        let params = EstimationParams::default();
        let kalman = rms_error(&params, None);
        let lowpass = rms_error(
            &EstimationParams {
                velocity: VelocityEstimator::LowPass,
                ..params
            },
            None,
        );
        let raw = rms_error(
            &EstimationParams {
                velocity: VelocityEstimator::Raw,
                ..params
            },
            None,
        );
        assert!((raw - 0.1).abs() < 0.01, "raw {raw}");
        // The low-pass trades noise for lag (on this 2.8 rad/s sine, more lag than noise).
        assert!(
            kalman < 0.1 * lowpass.min(raw),
            "kalman {kalman} lowpass {lowpass} raw {raw}"
        );
        assert!(kalman < 0.01, "kalman {kalman}");
    }

    #[test]
    fn lost_states_widen_the_step_instead_of_breaking_the_derivative() {
        let params = EstimationParams::default();
        let every = rms_error(&params, None);
        let lossy = rms_error(&params, Some(3));
        assert!(lossy < 2.0 * every + 1e-3, "lossy {lossy} every {every}");
    }

    #[test]
    fn a_switch_of_estimator_carries_the_estimate_over() {
        let mut params = EstimationParams::default();
        let mut est = LegEstimator::default();
        for k in 0..500 {
            let t = k as f64 * 1e-3;
            let (q, dq) = sine(t);
            est.update(&[q; 3], &[dq + 0.05; 3], t, &params);
        }
        let before = est.velocity()[0];
        params.velocity = VelocityEstimator::LowPass;
        let (q, dq) = sine(0.5);
        est.update(&[q; 3], &[dq + 0.05; 3], 0.5, &params);
        let after = est.velocity()[0];
        assert!(
            (after - before).abs() < 0.1,
            "before {before} after {after}"
        );
    }

    #[test]
    fn a_long_gap_or_a_clock_going_back_restarts_from_the_report() {
        let params = EstimationParams::default();
        let mut est = LegEstimator::default();
        for k in 0..100 {
            let t = k as f64 * 1e-3;
            est.update(&[0.1 * t; 3], &[0.1; 3], t, &params);
        }
        est.update(&[0.5; 3], &[2.0; 3], 1.0, &params);
        assert_eq!(est.velocity(), [2.0; 3]);
        est.update(&[0.5; 3], &[-1.0; 3], 0.9, &params);
        assert_eq!(est.velocity(), [-1.0; 3]);
    }
}
