//! Behaviour of the filter bank and the control laws on an exact rigid-body model.

mod common;

use adaptive::config::{
    Bounds, Coefficients, ControllerConfig, FrictionFeedForward, InputHold, Mode, RigidSet,
    Scaling, SpreadKind, Update,
};
use adaptive::filters::MomentumFilters;
use adaptive::layout::Layout;
use adaptive::{ControlError, ControlInput, Controller};
use common::{RigidPlant, closed_loop, start_pose};
use leg_dynamics::{Leg, LegModel, Vec3};

fn no_friction(mut c: ControllerConfig) -> ControllerConfig {
    c.friction = FrictionFeedForward {
        viscous: [0.0; 3],
        coulomb: [0.0; 3],
        smoothing: 0.05,
    };
    c
}

/// The paper's set describes the diagonalized model exactly.
fn exact_nominal() -> LegModel {
    LegModel::a1_nominal(Leg::FR).diagonalized().unwrap()
}

fn exact_truth() -> LegModel {
    LegModel::a1_true_2022(Leg::FR).diagonalized().unwrap()
}

/// Open-loop torque: gravity of the model plus a multi-sine, held over each period.
fn excitation(model: &LegModel, q: &Vec3, t: f64) -> Vec3 {
    model.gravity(q)
        + Vec3::new(
            0.8 * (5.0 * t).sin(),
            1.5 * (3.3 * t).sin() + 0.5 * (11.0 * t).cos(),
            0.6 * (7.1 * t).sin(),
        )
}

/// Largest |Y_i theta - y_i| relative to the largest |y_i| over `duration` seconds with the
/// filter bank sampled every `period` and the plant integrated finely in between.
fn prediction_residual_stored(hold: InputHold, period: f64, duration: f64) -> f64 {
    let model = exact_nominal();
    let mut config = no_friction(ControllerConfig::paper());
    config.filters.regressor_hold = hold;
    config.period = period;
    let layout = Layout::<21>::new(&config, &model).unwrap();
    let mut filters = MomentumFilters::<21>::new(&config.filters, period).unwrap();
    let rho = layout.to_relative(&layout.nominal);
    let mut plant = RigidPlant::new(model.clone(), start_pose());
    let (mut worst, mut largest) = (0.0f64, 0.0f64);
    let ticks = (duration / period).round() as usize;
    let substeps = ((period / 2e-5 - 1e-9).ceil() as usize).max(1);
    let zero = Vec3::zeros();
    let mut held = Vec3::zeros();
    for k in 0..=ticks {
        let phi_p = layout.phi_p(&model, &plant.q, &plant.dq);
        let phi_h = layout.phi_h(&model, &plant.q, &plant.dq);
        let psi_rho = if k == 0 {
            filters.reset(&phi_p, &phi_h, &zero);
            filters.psi_times(&rho)
        } else {
            filters.advance(&held, &phi_p, &phi_h, &zero, &rho)
        };
        for (i, psi_rho_i) in psi_rho.iter().enumerate().take(filters.order()) {
            let e = filters.regressor(i, &phi_p) * rho - filters.output(i);
            // The fused product the controller uses is the same Psi_i rho.
            let fused = psi_rho_i + filters.beta()[i] * (phi_p * rho) - filters.output(i);
            assert!((fused - e).amax() <= 1e-9 * (1.0 + e.amax()), "filter {i}");
            worst = worst.max(e.amax());
            largest = largest.max(filters.output(i).amax());
        }
        held = excitation(&model, &plant.q, k as f64 * period);
        plant.step(&held, period, substeps);
    }
    assert!(
        largest > 0.1,
        "the excitation moved the filters ({largest})"
    );
    worst / largest
}

#[test]
fn momentum_prediction_is_exact_with_an_exact_model() {
    // Fine sampling: the discretized bank reproduces Y_i theta = y_i to 1e-9.
    let fine = prediction_residual_stored(InputHold::Foh, 2e-6, 0.2);
    assert!(fine < 1e-9, "relative residual {fine:e} at T = 2 us");
    // At the control rate the residual is the discretization error of the state-dependent
    // input: second order with first-order hold, first order with zero-order hold.
    let foh_1ms = prediction_residual_stored(InputHold::Foh, 1e-3, 2.0);
    let foh_half = prediction_residual_stored(InputHold::Foh, 5e-4, 2.0);
    let zoh_1ms = prediction_residual_stored(InputHold::Zoh, 1e-3, 2.0);
    let zoh_half = prediction_residual_stored(InputHold::Zoh, 5e-4, 2.0);
    eprintln!(
        "residual: fine {fine:e}, FOH {foh_1ms:e} -> {foh_half:e}, ZOH {zoh_1ms:e} -> {zoh_half:e}"
    );
    assert!(foh_1ms < 1e-2, "FOH at 1 kHz: {foh_1ms:e}");
    assert!(
        foh_half < 0.35 * foh_1ms,
        "FOH order: {foh_1ms:e} -> {foh_half:e}"
    );
    assert!(
        zoh_half > 0.4 * zoh_1ms && zoh_half < 0.6 * zoh_1ms,
        "ZOH order: {zoh_1ms:e} -> {zoh_half:e}"
    );
    assert!(zoh_1ms > 10.0 * foh_1ms);
}

fn run_estimates(config: &ControllerConfig, ticks: usize) -> (Vec<Vec3>, Vec<f64>) {
    let mut c = Controller::new(config, &exact_nominal()).unwrap();
    let mut plant = RigidPlant::new(exact_truth(), start_pose());
    let mut taus = Vec::new();
    closed_loop(&mut c, &mut plant, ticks, 4, |_, _, out, _, _| {
        taus.push(out.tau)
    });
    (taus, c.estimates().to_vec())
}

#[test]
fn zero_gamma_p_gives_the_non_composite_law() {
    let mut conventional = no_friction(ControllerConfig::paper());
    conventional.mode = Mode::Conventional;
    let mut composite = conventional.clone();
    composite.mode = Mode::Composite;
    composite.gains.gamma_p = 0.0;
    let (tau_a, est_a) = run_estimates(&conventional, 1500);
    let (tau_b, est_b) = run_estimates(&composite, 1500);
    assert_eq!(tau_a, tau_b);
    assert_eq!(est_a, est_b);
    // With gamma_p > 0 the composite law differs.
    composite.gains.gamma_p = 0.5;
    let (_, est_c) = run_estimates(&composite, 1500);
    assert_ne!(est_a, est_c);

    // The proposed law with gamma_p = 0 does not depend on the filter bank at all.
    let mut proposed = no_friction(ControllerConfig::paper());
    proposed.gains.gamma_p = 0.0;
    let mut other_filters = proposed.clone();
    other_filters.filters.alpha = Coefficients::Spread {
        spread: SpreadKind::Log,
        min: 1.0,
        max: 50.0,
    };
    let (tau_p, est_p) = run_estimates(&proposed, 1500);
    let (tau_q, est_q) = run_estimates(&other_filters, 1500);
    assert_eq!(tau_p, tau_q);
    assert_eq!(est_p, est_q);
}

fn lyapunov_trace(mode: Mode, gamma_p: f64) -> Vec<f64> {
    let mut config = no_friction(ControllerConfig::paper());
    config.mode = mode;
    config.gains.gamma_p = gamma_p;
    config.period = 2e-4;
    let nominal = exact_nominal();
    let truth = exact_truth();
    let mut c = Controller::new(&config, &nominal).unwrap();
    let rho_true = c.relative_of(&truth, &[0.0; 3], &[0.0; 3], &[0.0; 3]);
    let mut plant = RigidPlant::new(truth.clone(), start_pose());
    let mut trace = Vec::new();
    closed_loop(
        &mut c,
        &mut plant,
        10_000,
        2,
        |_, input, out, plant, ctrl| {
            let m = plant.model.mass_matrix(&input.q);
            trace.push(ctrl.lyapunov(&m, &out.diagnostics.s, &rho_true));
        },
    );
    trace
}

#[test]
fn lyapunov_function_does_not_grow_on_an_exact_model() {
    for (mode, gamma_p) in [
        (Mode::Conventional, 0.0),
        (Mode::Composite, 0.5),
        (Mode::Proposed, 0.5),
        (Mode::Proposed, 0.0),
    ] {
        let v = lyapunov_trace(mode, gamma_p);
        let v0 = v[0];
        assert!(v0 > 0.0);
        // Sampling makes single steps rise by O(T^2): allow 1e-7 of V0 per step.
        let mut worst_rise: f64 = 0.0;
        for w in v.windows(2) {
            worst_rise = worst_rise.max(w[1] - w[0]);
        }
        assert!(
            worst_rise <= 1e-7 * v0,
            "{mode:?} gamma_p {gamma_p}: rise {worst_rise:e} (V0 {v0:e})"
        );
        assert!(*v.last().unwrap() < v0, "{mode:?}: V did not decrease");
    }
}

#[test]
fn proposed_law_tracks_an_exact_model() {
    let config = no_friction(ControllerConfig::paper());
    let mut c = Controller::new(&config, &exact_nominal()).unwrap();
    let mut plant = RigidPlant::new(exact_truth(), start_pose());
    let (mut early, mut late) = (0.0f64, 0.0f64);
    closed_loop(&mut c, &mut plant, 6000, 2, |k, _, out, _, _| {
        let e = out.diagnostics.q_err.norm();
        if (500..1500).contains(&k) {
            early = early.max(e);
        }
        if k >= 5000 {
            late = late.max(e);
        }
    });
    eprintln!(
        "proposed on the exact model: max |q - q_d| {early:.4} (0.5-1.5 s), {late:.4} (5-6 s)"
    );
    assert!(
        late < 0.6 * early && late < 0.1,
        "early {early}, late {late}"
    );
}

#[test]
fn switching_keeps_estimates_and_changes_the_law_at_once() {
    let config = no_friction(ControllerConfig::paper());
    let nominal = exact_nominal();
    let mut hold = config.clone();
    hold.mode = Mode::Hold;
    hold.hold.kp = [200.0; 3];
    let mut before_switch = Vec::new();
    let mut c = Controller::new(&config, &nominal).unwrap();
    let mut plant = RigidPlant::new(exact_truth(), start_pose());
    let reference = adaptive::reference::HarmonicReference::paper();
    let mut model = adaptive::reference::ReferenceModel::new(8.0, config.period);
    model.reset(&plant.q, &plant.dq, &reference.at(0.0));
    c.reset(&plant.q, &plant.dq);
    let mut applied = Vec3::zeros();
    let mut pose_at_switch = Vec3::zeros();
    for k in 0..1500 {
        if k == 1000 {
            let kept = c.estimates().to_vec();
            assert_ne!(
                kept,
                c.nominal_estimates(),
                "the estimates adapted before the switch"
            );
            before_switch = kept.clone();
            pose_at_switch = plant.q;
            c.switch_to(&hold).unwrap();
            assert_eq!(c.estimates(), &kept[..], "estimates carried over");
            assert_eq!(c.mode(), Mode::Hold);
        }
        let d = model.desired(&reference.at(k as f64 * config.period));
        let out = c
            .step(&ControlInput {
                q: plant.q,
                dq: plant.dq,
                q_d: d.q,
                dq_d: d.dq,
                ddq_d: d.ddq,
                applied_tau: applied,
            })
            .unwrap();
        if k >= 1000 {
            // The new law from the first step on: the loop, not the law, blends the torque.
            assert_eq!(out.diagnostics.mode, Mode::Hold);
        }
        plant.step(&out.tau, config.period, 2);
        applied = out.tau;
        model.advance();
    }
    // Stiff hold: the leg stays near where it was when the law switched.
    let drift = (plant.q - pose_at_switch).amax();
    assert!(
        drift < 0.05,
        "hold drifted {drift} rad from the switch pose"
    );
    // Hold mode keeps the estimates frozen.
    assert_eq!(c.estimates(), &before_switch[..]);

    // The parameterization cannot change on a switch.
    let mut other = hold.clone();
    other.parameters.rigid = RigidSet::Full10;
    let e = c.switch_to(&other).unwrap_err().to_string();
    assert!(e.contains("parameters.rigid"), "{e}");
}

#[test]
fn non_finite_input_is_an_error_not_a_torque() {
    let mut c =
        Controller::new(&ControllerConfig::tuned(), &LegModel::a1_nominal(Leg::FR)).unwrap();
    let q = start_pose();
    c.reset(&q, &Vec3::zeros());
    let good = ControlInput {
        q,
        dq: Vec3::zeros(),
        q_d: q,
        dq_d: Vec3::zeros(),
        ddq_d: Vec3::zeros(),
        applied_tau: Vec3::zeros(),
    };
    assert!(c.step(&good).unwrap().tau.iter().all(|v| v.is_finite()));
    let before = c.estimates().to_vec();
    let mut bad = good;
    bad.dq[1] = f64::NAN;
    assert_eq!(c.step(&bad), Err(ControlError::NonFinite { what: "dq" }));
    let mut bad = good;
    bad.applied_tau[2] = f64::INFINITY;
    assert_eq!(
        c.step(&bad),
        Err(ControlError::NonFinite {
            what: "applied_tau"
        })
    );
    let mut bad = good;
    bad.q_d[0] = f64::NEG_INFINITY;
    assert_eq!(c.step(&bad), Err(ControlError::NonFinite { what: "q_d" }));
    assert_eq!(
        c.estimates(),
        &before[..],
        "a rejected step changes nothing"
    );
    assert!(c.step(&good).is_ok());
}

#[test]
fn estimates_stay_in_their_bounds() {
    let mut config = no_friction(ControllerConfig::paper());
    config.gains.gamma_c = 50.0;
    config.bounds = Bounds {
        relative_box: Some(0.2),
        physical: true,
    };
    config.update = Update::SemiImplicit;
    config.parameters.scaling = Scaling::Physical;
    let mut c = Controller::new(&config, &exact_nominal()).unwrap();
    let rho0 = c.nominal_estimates().to_vec();
    let mut plant = RigidPlant::new(exact_truth(), start_pose());
    let mut moved = 0.0f64;
    closed_loop(&mut c, &mut plant, 2000, 2, |_, _, _, _, ctrl| {
        for (r, r0) in ctrl.estimates().iter().zip(&rho0) {
            assert!((r - r0).abs() <= 0.2 + 1e-12);
            moved = moved.max((r - r0).abs());
        }
        for body in 0..3 {
            assert!(ctrl.physical_estimate(3 + 7 * body) > 0.0);
        }
    });
    assert!(moved > 0.19, "the bound was reached ({moved})");
}

#[test]
fn parameter_names_and_counts() {
    let c = Controller::new(&ControllerConfig::tuned(), &LegModel::a1_nominal(Leg::FR)).unwrap();
    assert_eq!(c.parameter_count(), 39);
    assert_eq!(c.parameter_name(0), "hip.m");
    assert_eq!(c.parameter_name(30), "hip.armature");
    assert_eq!(c.parameter_name(38), "calf.coulomb");
    let p = Controller::new(&ControllerConfig::paper(), &LegModel::a1_nominal(Leg::FR)).unwrap();
    assert_eq!(p.parameter_count(), 21);
    assert_eq!(p.parameter_name(3), "hip.m");
    // Nominal scaling: every non-zero nominal relative parameter is +-1.
    assert!(
        p.nominal_estimates()
            .iter()
            .all(|r| *r == 0.0 || (r.abs() - 1.0).abs() < 1e-12)
    );
    assert!(p.nominal_estimates().iter().filter(|r| **r == 0.0).count() <= 2);
    // The identifiable subspace is smaller than the parameter space.
    let (_, rank_p) = p.identifiable_projector();
    let (_, rank_t) = c.identifiable_projector();
    assert!(rank_p < 21 && rank_p > 8, "paper rank {rank_p}");
    assert!(rank_t < 39 && rank_t > rank_p, "tuned rank {rank_t}");
}
