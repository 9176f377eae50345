//! Reference signals: the paper's harmonic reference and the critically damped reference
//! model that turns it into a smooth desired trajectory starting at the measured pose.

use nalgebra::{Matrix2, Vector3};
use serde::{Deserialize, Serialize};

pub use crate::point::TrajectoryPoint;

/// q_r,i(t) = offset_i + amplitude_i sin(2 pi frequency_i t).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HarmonicReference {
    /// Centre per joint (hip, thigh, calf), rad.
    pub offset: [f64; 3],
    /// Amplitude per joint, rad.
    pub amplitude: [f64; 3],
    /// Frequency per joint, Hz.
    pub frequency_hz: [f64; 3],
}

impl Default for HarmonicReference {
    fn default() -> Self {
        Self::paper()
    }
}

impl HarmonicReference {
    /// The paper's amplitudes and frequencies with the calf centre moved from -1 to -1.6 rad
    /// so that the calf stays inside its limits (-2.70 .. -0.92 rad) in the URDF convention.
    pub fn paper() -> Self {
        HarmonicReference {
            offset: [-0.1, 0.64, -1.6],
            amplitude: [0.3, 1.0, -0.57],
            frequency_hz: [0.95, 0.66, 1.05],
        }
    }

    /// The reference and its first two derivatives at time `t` (s).
    pub fn at(&self, t: f64) -> TrajectoryPoint {
        let mut p = TrajectoryPoint {
            q: Vector3::zeros(),
            dq: Vector3::zeros(),
            ddq: Vector3::zeros(),
        };
        for j in 0..3 {
            let w = std::f64::consts::TAU * self.frequency_hz[j];
            let (sin, cos) = (w * t).sin_cos();
            p.q[j] = self.offset[j] + self.amplitude[j] * sin;
            p.dq[j] = self.amplitude[j] * w * cos;
            p.ddq[j] = -self.amplitude[j] * w * w * sin;
        }
        p
    }

    /// The reference started softly ([`faded_in`]).
    pub fn faded_in(&self, t: f64, fade_in: f64) -> TrajectoryPoint {
        faded_in(t, fade_in, |tau| self.at(tau))
    }

    /// Smallest and largest position each joint reaches.
    pub fn range(&self) -> [(f64, f64); 3] {
        [0, 1, 2].map(|j| {
            let a = self.amplitude[j].abs();
            (self.offset[j] - a, self.offset[j] + a)
        })
    }
}

/// A path `at` started softly: its clock eases in over `fade_in` s (a C2 time warp tau(t) with
/// tau'(0) = 0 rising to 1 at `fade_in`), so the path starts at rest whatever its speed at
/// t = 0, then runs at its own pace, `fade_in` / 2 behind. 0 is no fade-in.
pub fn faded_in(t: f64, fade_in: f64, at: impl Fn(f64) -> TrajectoryPoint) -> TrajectoryPoint {
    // NaN and negative durations are no fade-in.
    let fade_in = if fade_in > 0.0 { fade_in } else { 0.0 };
    if t >= fade_in || fade_in == 0.0 {
        return at(t - fade_in / 2.0);
    }
    let u = (t / fade_in).max(0.0);
    let tau = fade_in * (u * u * u - 0.5 * u * u * u * u);
    let rate = 3.0 * u * u - 2.0 * u * u * u;
    let rate_dot = (6.0 * u - 6.0 * u * u) / fade_in;
    let p = at(tau);
    TrajectoryPoint {
        q: p.q,
        dq: p.dq * rate,
        ddq: p.ddq * (rate * rate) + p.dq * rate_dot,
    }
}

/// The path the loop follows: the configured harmonic, or a spline through points (from
/// ROS 2 setpoints). Cloning shares the points; evaluating allocates nothing.
#[derive(Debug, Clone, PartialEq)]
pub enum PathReference {
    Harmonic(HarmonicReference),
    Points(std::sync::Arc<crate::spline::SplinePath>),
}

impl PathReference {
    pub fn at(&self, t: f64) -> TrajectoryPoint {
        match self {
            PathReference::Harmonic(h) => h.at(t),
            PathReference::Points(p) => p.at(t),
        }
    }

    /// The path started softly ([`faded_in`]).
    pub fn faded_in(&self, t: f64, fade_in: f64) -> TrajectoryPoint {
        faded_in(t, fade_in, |tau| self.at(tau))
    }

    /// Smallest and largest position each joint reaches.
    pub fn range(&self) -> [(f64, f64); 3] {
        match self {
            PathReference::Harmonic(h) => h.range(),
            PathReference::Points(p) => p.range(),
        }
    }

    /// Whether the path comes from points (setpoints) rather than the configuration.
    pub fn is_points(&self) -> bool {
        matches!(self, PathReference::Points(_))
    }
}

/// Critically damped reference model per joint,
/// ddq_d + 2 w (dq_d - dq_r) + w^2 (q_d - q_r) = ddq_r.
///
/// In the deviation e = q_d - q_r the model is autonomous, e'' + 2 w e' + w^2 e = 0, so given
/// the reference and its derivatives at the sample instants the discretization is exact:
/// [e, e'](k+1) = exp(A T) [e, e'](k) with the closed-form exponential of the double
/// eigenvalue -w.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceModel {
    omega: f64,
    transition: Matrix2<f64>,
    /// Deviation from the reference (position, velocity) per joint.
    deviation: [nalgebra::Vector2<f64>; 3],
}

impl ReferenceModel {
    /// A model with natural frequency `omega` (rad/s) sampled every `period` (s).
    pub fn new(omega: f64, period: f64) -> Self {
        ReferenceModel {
            omega,
            transition: critically_damped_transition(omega, period),
            deviation: [nalgebra::Vector2::zeros(); 3],
        }
    }

    pub fn omega(&self) -> f64 {
        self.omega
    }

    /// Starts the desired trajectory at the measured state (q, dq), given the reference at
    /// the same instant.
    pub fn reset(&mut self, q: &Vector3<f64>, dq: &Vector3<f64>, reference: &TrajectoryPoint) {
        for j in 0..3 {
            self.deviation[j] =
                nalgebra::Vector2::new(q[j] - reference.q[j], dq[j] - reference.dq[j]);
        }
    }

    /// The desired trajectory at the current instant for the reference point at this
    /// instant.
    pub fn desired(&self, reference: &TrajectoryPoint) -> TrajectoryPoint {
        let w = self.omega;
        let mut d = *reference;
        for j in 0..3 {
            let (e, de) = (self.deviation[j][0], self.deviation[j][1]);
            d.q[j] += e;
            d.dq[j] += de;
            d.ddq[j] += -2.0 * w * de - w * w * e;
        }
        d
    }

    /// Advances the model by one period.
    pub fn advance(&mut self) {
        for j in 0..3 {
            self.deviation[j] = self.transition * self.deviation[j];
        }
    }
}

/// exp(A t) for A = [[0, 1], [-w^2, -2 w]]: e^{-w t} [[1 + w t, t], [-w^2 t, 1 - w t]].
pub fn critically_damped_transition(omega: f64, t: f64) -> Matrix2<f64> {
    let decay = (-omega * t).exp();
    decay * Matrix2::new(1.0 + omega * t, t, -omega * omega * t, 1.0 - omega * t)
}

/// Tracking variables of the passivity-based laws (method.md section 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    /// q - q_d.
    pub q_err: Vector3<f64>,
    /// dq - dq_d.
    pub dq_err: Vector3<f64>,
    /// s = dq_err + lambda q_err.
    pub s: Vector3<f64>,
    /// dq_s = dq_d - lambda q_err.
    pub dq_s: Vector3<f64>,
    /// ddq_s = ddq_d - lambda dq_err.
    pub ddq_s: Vector3<f64>,
}

impl Tracking {
    pub fn new(
        q: &Vector3<f64>,
        dq: &Vector3<f64>,
        desired: &TrajectoryPoint,
        lambda: f64,
    ) -> Tracking {
        let q_err = q - desired.q;
        let dq_err = dq - desired.dq;
        Tracking {
            q_err,
            dq_err,
            s: dq_err + lambda * q_err,
            dq_s: desired.dq - lambda * q_err,
            ddq_s: desired.ddq - lambda * dq_err,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn harmonic_reference_stays_inside_the_a1_limits() {
        let r = HarmonicReference::paper().range();
        let limits = leg_dynamics::LegModel::a1_nominal(leg_dynamics::Leg::FR).joint_limits();
        for j in 0..3 {
            assert!(
                r[j].0 > limits[j].0 + 0.05 && r[j].1 < limits[j].1 - 0.05,
                "joint {j}"
            );
        }
    }

    #[test]
    fn harmonic_derivatives_match_finite_differences() {
        let r = HarmonicReference::paper();
        let h = 1e-5;
        for &t in &[0.0, 0.37, 1.9] {
            let (a, b, c) = (r.at(t - h), r.at(t), r.at(t + h));
            assert!(((c.q - a.q) / (2.0 * h) - b.dq).norm() < 1e-6);
            assert!(((c.dq - a.dq) / (2.0 * h) - b.ddq).norm() < 1e-5);
        }
    }

    #[test]
    fn discretization_matches_the_closed_form_solution() {
        // Constant reference: the deviation follows e(t) = (e0 + (de0 + w e0) t) e^{-w t}.
        let omega = 8.0;
        let period = 1e-3;
        let reference = TrajectoryPoint {
            q: Vector3::new(0.1, 0.5, -1.5),
            dq: Vector3::zeros(),
            ddq: Vector3::zeros(),
        };
        let q0 = Vector3::new(0.3, 0.9, -1.8);
        let dq0 = Vector3::new(-1.0, 0.4, 2.0);
        let mut model = ReferenceModel::new(omega, period);
        model.reset(&q0, &dq0, &reference);
        let mut worst: f64 = 0.0;
        for k in 0..3000 {
            let t = k as f64 * period;
            let d = model.desired(&reference);
            for j in 0..3 {
                let e0 = q0[j] - reference.q[j];
                let de0 = dq0[j];
                let c = de0 + omega * e0;
                let decay = (-omega * t).exp();
                let e = (e0 + c * t) * decay;
                let de = (c - omega * (e0 + c * t)) * decay;
                let dde = -2.0 * omega * de - omega * omega * e;
                worst = worst
                    .max((d.q[j] - reference.q[j] - e).abs())
                    .max((d.dq[j] - de).abs())
                    .max((d.ddq[j] - dde).abs());
            }
            model.advance();
        }
        assert!(
            worst < 1e-12,
            "largest deviation from the closed form {worst}"
        );
    }

    #[test]
    fn desired_trajectory_satisfies_the_model_ode_for_a_moving_reference() {
        let omega = 8.0;
        let period = 1e-4;
        let r = HarmonicReference::paper();
        let mut model = ReferenceModel::new(omega, period);
        model.reset(&Vector3::new(0.0, 0.9, -1.8), &Vector3::zeros(), &r.at(0.0));
        let mut prev = model.desired(&r.at(0.0));
        assert!((prev.q - Vector3::new(0.0, 0.9, -1.8)).norm() < 1e-15);
        for k in 1..5000 {
            model.advance();
            let t = k as f64 * period;
            let rp = r.at(t);
            let d = model.desired(&rp);
            // Velocity is the derivative of position (trapezoid), acceleration follows the ODE.
            let dq_fd = (d.q - prev.q) / period;
            assert!((dq_fd - 0.5 * (d.dq + prev.dq)).norm() < 1e-5, "k = {k}");
            let residual =
                d.ddq + 2.0 * omega * (d.dq - rp.dq) + omega * omega * (d.q - rp.q) - rp.ddq;
            assert!(residual.norm() < 1e-9);
            prev = d;
        }
        // After 0.5 s (4 time constants) the model has nearly joined the reference.
        assert!((prev.q - r.at(4999.0 * period).q).norm() < 0.05);
    }

    #[test]
    fn the_fade_in_starts_at_rest_and_joins_the_path_smoothly() {
        let h = HarmonicReference::paper();
        let fade = 1.0;
        let p0 = h.faded_in(0.0, fade);
        assert_eq!(p0.q, h.at(0.0).q);
        assert_eq!(p0.dq, Vector3::zeros());
        assert_eq!(p0.ddq, Vector3::zeros());
        // Continuous at the end of the fade-in, in position, velocity and acceleration.
        let (a, b) = (h.faded_in(fade - 1e-7, fade), h.faded_in(fade + 1e-7, fade));
        assert!((a.q - b.q).amax() < 1e-6);
        assert!((a.dq - b.dq).amax() < 1e-5);
        assert!((a.ddq - b.ddq).amax() < 1e-3);
        // The derivatives are the derivatives of the position (central differences).
        for t in [0.1, 0.5, 0.9, 1.5] {
            let e = 1e-6;
            let (m, c, p) = (
                h.faded_in(t - e, fade),
                h.faded_in(t, fade),
                h.faded_in(t + e, fade),
            );
            assert!(((p.q - m.q) / (2.0 * e) - c.dq).amax() < 1e-5, "dq at {t}");
            assert!(
                ((p.dq - m.dq) / (2.0 * e) - c.ddq).amax() < 1e-3,
                "ddq at {t}"
            );
        }
        // No fade-in: the path itself.
        assert_eq!(h.faded_in(0.3, 0.0), h.at(0.3));
    }
}
