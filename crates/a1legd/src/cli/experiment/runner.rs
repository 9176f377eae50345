//! The offline closed loop: the controller at 1 kHz against the emulated true leg
//! (leg-plant), torques through the A1 limits and the wire's fixed point, no network.

use adaptive::reference::{HarmonicReference, ReferenceModel};
use adaptive::{ControlInput, Controller, ControllerConfig};
use anyhow::Context;
use leg_dynamics::{Leg, LegModel, Vec3};
use leg_plant::{MotorCommand, Plant, Truth};
use nalgebra::{DMatrix, DVector};

/// The leg starts at rest here, away from the reference's start (-0.1, 0.64, -1.6).
pub const START_POSE: [f64; 3] = [0.0, 0.9, -1.8];
/// Natural frequency of the reference model, rad/s (the paper's).
pub const REFERENCE_OMEGA: f64 = 8.0;

/// One recorded tick.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub t: f64,
    /// True joint state (what the metrics judge).
    pub q: Vec3,
    /// Measured joint state (what the controller saw).
    pub q_meas: Vec3,
    pub dq_meas: Vec3,
    pub q_d: Vec3,
    pub q_r: Vec3,
    /// Torque that acted (after limits and wire rounding), N m.
    pub tau: Vec3,
    pub masses: [f64; 3],
    /// ||P (rho^ - rho*)|| / ||P rho*|| on the identifiable subspace.
    pub param_error: f64,
    pub sigma_min: f64,
    pub prediction_error: f64,
    pub prediction_norm: f64,
}

/// Result of one controller's run.
#[derive(Debug, Clone)]
pub struct Run {
    pub name: String,
    pub config: ControllerConfig,
    pub samples: Vec<Sample>,
    /// The true masses (hip, thigh, calf + foot + payload), kg.
    pub true_masses: [f64; 3],
    /// Set when the run stopped early: the controller refused a step or the leg left its
    /// workspace.
    pub failure: Option<String>,
    pub identifiable_rank: usize,
    pub parameter_count: usize,
    pub final_estimates: Vec<(String, f64, f64)>,
}

/// Everything that defines the scenario (the same for every controller).
#[derive(Debug, Clone)]
pub struct Scenario {
    pub truth: Truth,
    pub nominal: LegModel,
    pub reference: HarmonicReference,
    pub duration: f64,
    pub seed: u64,
}

/// Runs `config` on the scenario. `progress` is called with the tick index every 100 ticks.
pub fn run(
    name: &str,
    config: &ControllerConfig,
    scenario: &Scenario,
    mut progress: impl FnMut(u64),
) -> anyhow::Result<Run> {
    let period = config.period;
    let q0 = Vec3::from(START_POSE);
    let mut plant = Plant::new(&scenario.truth, Leg::FR, q0, scenario.seed)
        .context("building the emulated leg")?;
    let mut controller = Controller::new(config, &scenario.nominal)
        .with_context(|| format!("controller `{name}`"))?;
    let truth = &scenario.truth;
    let rho_true = DVector::from_vec(controller.relative_of(
        plant.model(),
        &truth.armature,
        &truth.viscous,
        &truth.coulomb,
    ));
    let (projector, rank): (DMatrix<f64>, usize) = controller.identifiable_projector();
    let truth_norm = (&projector * &rho_true).norm();
    let true_masses = {
        let p = plant.model().params_full10();
        [p[0], p[10], p[20]]
    };
    let torque_limit = truth.motor.torque_limit;

    let sensors = plant.sensors();
    let mut reference_model = ReferenceModel::new(REFERENCE_OMEGA, period);
    // The desired trajectory starts at the measured pose, at rest.
    reference_model.reset(&sensors.q, &Vec3::zeros(), &scenario.reference.at(0.0));
    controller.reset(&sensors.q, &sensors.dq);

    let ticks = (scenario.duration / period).round() as u64;
    let mut samples = Vec::with_capacity(ticks as usize);
    let mut applied = Vec3::zeros();
    let mut failure = None;
    let (lower, upper) = plant.joint_limits();
    for k in 0..ticks {
        let t = k as f64 * period;
        let sensors = plant.sensors();
        let reference = scenario.reference.at(t);
        let desired = reference_model.desired(&reference);
        let input = ControlInput {
            q: sensors.q,
            dq: sensors.dq,
            q_d: desired.q,
            dq_d: desired.dq,
            ddq_d: desired.ddq,
            applied_tau: applied,
        };
        let out = match controller.step(&input) {
            Ok(o) => o,
            Err(e) => {
                failure = Some(format!("controller error at t = {t:.3} s: {e}"));
                break;
            }
        };
        // Safety limit, then the wire's fixed point (what the motor receives).
        let tau = out.tau.map(|v| {
            let limited = v.clamp(-torque_limit, torque_limit);
            f64::from(a1_proto::quantize_tau(limited as f32))
        });
        let commands = [0, 1, 2].map(|j| MotorCommand::torque(tau[j]));
        let (q_true, _) = plant.true_state();
        let est = DVector::from_column_slice(controller.estimates());
        let param_error = (&projector * (est - &rho_true)).norm() / truth_norm;
        samples.push(Sample {
            t,
            q: q_true,
            q_meas: sensors.q,
            dq_meas: sensors.dq,
            q_d: desired.q,
            q_r: reference.q,
            tau,
            masses: out.diagnostics.masses,
            param_error,
            sigma_min: out.diagnostics.sigma_min,
            prediction_error: out.diagnostics.prediction_error_norm,
            prediction_norm: out.diagnostics.prediction_norm,
        });
        plant.step(&commands, period);
        applied = tau;
        reference_model.advance();
        // A leg driven 0.3 rad into a hard stop is an unstable run, not a result.
        let (q_now, _) = plant.true_state();
        if (0..3).any(|j| q_now[j] < lower[j] - 0.3 || q_now[j] > upper[j] + 0.3)
            || !q_now.iter().all(|v| v.is_finite())
        {
            failure = Some(format!(
                "the leg left its joint range at t = {:.3} s (q = [{:.2}, {:.2}, {:.2}])",
                t + period,
                q_now[0],
                q_now[1],
                q_now[2]
            ));
            break;
        }
        if k.is_multiple_of(100) {
            progress(k);
        }
    }
    let final_estimates = (0..controller.parameter_count())
        .map(|i| {
            (
                controller.parameter_name(i).to_string(),
                controller.physical_estimate(i),
                rho_true[i] * controller.scales()[i],
            )
        })
        .collect();
    Ok(Run {
        name: name.to_string(),
        config: config.clone(),
        samples,
        true_masses,
        failure,
        identifiable_rank: rank,
        parameter_count: controller.parameter_count(),
        final_estimates,
    })
}
