//! The fast step against the reference computation (dense Gram matrix of the extended
//! regressor, nalgebra's Cholesky) over 10 s of a deterministic synthetic trajectory through
//! the leg model: torques and estimates must agree to 1e-9 relative at every step, sigma_min^2 to 1e-9
//! of the Gram matrix's trace (the accuracy any eigenvalue of it has).

use super::Engine;
use crate::config::Mode;
use crate::{ControlInput, ControlOutput, ControllerConfig};
use leg_dynamics::{Leg, LegModel, Vec3};
use nalgebra::SVector;

const STEPS: usize = 10_000;
const TOLERANCE: f64 = 1e-9;

/// Largest entry-wise difference relative to the larger vector's largest entry.
fn relative(a: &[f64], b: &[f64]) -> f64 {
    let scale = a
        .iter()
        .chain(b)
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(1e-300);
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// The measured state follows the reference path with a lag and a deterministic ripple, so
/// the regressors and the filter bank see a rich, repeatable signal; the applied torque is
/// the previous command, saturated as the loop would.
fn input_at(config: &ControllerConfig, k: usize, last_tau: &Vec3) -> ControlInput {
    let t = k as f64 * config.period;
    let d = config.reference.at(t);
    let lag = config.reference.at((t - 0.02).max(0.0));
    let ripple = Vec3::new(
        0.02 * (7.3 * t).sin(),
        -0.015 * (5.1 * t + 0.4).cos(),
        0.01 * (9.7 * t).sin(),
    );
    let dripple = Vec3::new(
        0.02 * 7.3 * (7.3 * t).cos(),
        0.015 * 5.1 * (5.1 * t + 0.4).sin(),
        0.01 * 9.7 * (9.7 * t).cos(),
    );
    ControlInput {
        q: lag.q + ripple,
        dq: lag.dq + dripple,
        q_d: d.q,
        dq_d: d.dq,
        ddq_d: d.ddq,
        applied_tau: last_tau.map(|v| v.clamp(-33.5, 33.5)),
    }
}

/// Runs the fast and the reference step side by side; returns the largest relative
/// differences of torque, estimates and sigma_min^2 (relative to trace G) over the run.
fn compare<const L: usize>(config: &ControllerConfig) -> [f64; 3] {
    let nominal = LegModel::a1_nominal(Leg::FR);
    let mut fast = Engine::<L>::new(config, &nominal).expect("valid config");
    let mut reference = Engine::<L>::new(config, &nominal).expect("valid config");
    let first = input_at(config, 0, &Vec3::zeros());
    fast.reset(&first.q, &first.dq);
    reference.reset(&first.q, &first.dq);
    let mut last_tau = Vec3::zeros();
    let mut worst = [0.0f64; 3];
    let mut sigma_seen = 0;
    for k in 0..STEPS {
        let input = input_at(config, k, &last_tau);
        let a: ControlOutput = fast.step(&input).expect("fast step");
        let b: ControlOutput = reference.step_reference(&input).expect("reference step");
        let d_tau = relative(a.tau.as_slice(), b.tau.as_slice());
        let d_rho = relative(fast.rho().as_slice(), reference.rho().as_slice());
        let (sa, sb) = (a.diagnostics.sigma_min, b.diagnostics.sigma_min);
        // sigma_min^2 is an eigenvalue of P G P: rounding in G moves it by about
        // eps ||G|| whatever its size, so it is compared relative to the trace of G.
        let d_sigma = if sa.is_nan() && sb.is_nan() {
            0.0
        } else {
            sigma_seen += 1;
            (sa * sa - sb * sb).abs() / reference.gram.trace().max(1e-300)
        };
        assert_eq!(
            a.diagnostics.sigma_min_age_ticks, b.diagnostics.sigma_min_age_ticks,
            "step {k}"
        );
        assert!(
            d_tau <= TOLERANCE && d_rho <= TOLERANCE && d_sigma <= TOLERANCE,
            "{:?} step {k}: torque {d_tau:e}, estimates {d_rho:e}, sigma_min {d_sigma:e}",
            config.mode
        );
        worst = [
            worst[0].max(d_tau),
            worst[1].max(d_rho),
            worst[2].max(d_sigma),
        ];
        last_tau = b.tau;
    }
    // The run must have moved the estimates, or the comparison proves little.
    let moved: SVector<f64, L> = fast.rho() - fast.rho0();
    assert!(
        moved.norm() > 1e-3,
        "estimates hardly moved: {}",
        moved.norm()
    );
    if config.diagnostics.sigma_min_every > 0 {
        assert!(sigma_seen > 0, "sigma_min never computed");
    }
    worst
}

#[test]
fn tuned_step_equals_the_reference_over_10_s() {
    for mode in [Mode::Proposed, Mode::Composite] {
        let mut c = ControllerConfig::tuned();
        c.mode = mode;
        let worst = compare::<39>(&c);
        eprintln!("tuned {mode:?}: torque, estimates, sigma_min {worst:?}");
    }
    let mut c = ControllerConfig::tuned();
    c.diagnostics.sigma_min_every = 7;
    let worst = compare::<39>(&c);
    eprintln!("tuned, sigma_min every 7: {worst:?}");
}

#[test]
fn paper_step_equals_the_reference_over_10_s() {
    let worst = compare::<21>(&ControllerConfig::paper());
    eprintln!("paper: torque, estimates, sigma_min {worst:?}");
    let mut c = ControllerConfig::paper();
    c.update = crate::config::Update::SemiImplicit;
    let worst = compare::<21>(&c);
    eprintln!("paper, semi-implicit: {worst:?}");
}

#[test]
fn regressor_rows_touch_only_their_bodies_and_actuator() {
    let nominal = LegModel::a1_nominal(Leg::FR);
    let engine = Engine::<39>::new(&ControllerConfig::tuned(), &nominal).expect("valid");
    // At most row 0: 30 rigid + 3 hip actuator columns, row 1: 20 + 3, row 2: 10 + 3; some
    // of those are structurally zero too (e.g. the hip's mass: its origin is on the axis).
    assert_eq!(engine.filters.support().size(), 56);
}

#[test]
fn the_portable_build_equals_the_reference_too() {
    // This machine's CPU may take the wide build everywhere else; here the portable one.
    crate::wide::portable_only(|| {
        let worst = compare::<39>(&ControllerConfig::tuned());
        eprintln!("tuned, portable build: {worst:?}");
        let worst = compare::<21>(&ControllerConfig::paper());
        eprintln!("paper, portable build: {worst:?}");
    });
}
