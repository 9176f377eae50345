//! The offline closed loop: the daemon's own tick (supervisor, ramp, limits, switch blend,
//! the wire's rounding both ways) against the emulated true leg in process (leg-loop's
//! leg-plant's PlantLink), lockstep, as fast as the CPU allows.
//!
//! The leg starts at rest at [`START_POSE`]; the loop connects, ramps to the trajectory start
//! and runs the controller. Samples and metrics cover the Run phase, with time counted from
//! its first tick; the ramp before it is reported as `ramp_s`.

use a1_proto::Robot;
use a1legd_api::config::Config;
use a1legd_api::recording::estimate_error::EstimateTruth;
use adaptive::{Controller, ControllerConfig};
use anyhow::Context;
use leg_dynamics::{Leg, LegModel, Vec3};
use leg_loop::{Clock, ControlLoop, ManualClock, RobotLink, SupervisorState};
use leg_plant::{EmulatedRobot, PlantLink, Truth};
use std::time::Duration;

/// The leg starts at rest here, away from the reference's start (-0.1, 0.64, -1.7).
pub const START_POSE: [f64; 3] = [0.0, 0.9, -1.8];
/// Longest the loop may take to connect and ramp before a run counts as failed, s.
const START_BUDGET_S: f64 = 30.0;

/// One recorded tick of the Run phase.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// Time since the first Run tick, s.
    pub t: f64,
    /// True joint state (what the metrics judge).
    pub q: Vec3,
    /// Measured joint state (what the controller saw).
    pub q_meas: Vec3,
    pub dq_meas: Vec3,
    /// The loop's velocity estimate (what the controller used).
    pub dq_est: Vec3,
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
    /// Set when the run stopped early: the supervisor tripped, the controller refused a step
    /// or the leg left its workspace.
    pub failure: Option<String>,
    pub identifiable_rank: usize,
    pub parameter_count: usize,
    pub final_estimates: Vec<(String, f64, f64)>,
    /// Connecting and ramp before the first Run tick, s.
    pub ramp_s: f64,
    /// Ticks whose controller torque the loop's limiter clipped (torque limit or switch
    /// blend) on at least one joint.
    pub limited_ticks: u64,
}

/// Everything that defines the scenario (the same for every controller).
#[derive(Debug, Clone)]
pub struct Scenario {
    pub truth: Truth,
    pub nominal: LegModel,
    /// The daemon configuration the loop runs with (supervisor, ramp, limits, trajectory);
    /// each run puts its own controller in.
    pub daemon: Config,
    pub duration: f64,
    pub seed: u64,
    /// The leg the experiment runs on (its nominal model is `nominal`).
    pub leg: Leg,
}

/// `daemon` driving leg `leg` alone, with the robot-wide settings (any leg tables of
/// `daemon` for that leg apply).
pub fn daemon_config_for_leg(daemon: &Config, leg: Leg) -> Config {
    let mut cfg = daemon.clone();
    let own = cfg.legs[leg.index()].take();
    cfg.legs = Default::default();
    cfg.legs[leg.index()] = own;
    cfg.robot.legs = a1_proto::LegSet::of(&[leg]);
    cfg
}

/// The daemon's built-in configuration for the experiment: exactly its defaults (a config
/// file with only `[robot]`): the ramp, timeouts, stopping, the protection band, the torque
/// limit and the trajectory (the paper's path with the calf centred at -1.7 rad: with the
/// paper's moved centre, -1.6, the calf reaches the band during the conventional law's
/// transient and the supervisor trips), the paper's reference model and the 0.2 s fade-in.
/// Only the period follows the controller's (the same 1 ms for both presets).
pub fn default_daemon_config(base: &ControllerConfig) -> anyhow::Result<Config> {
    let mut cfg = Config::parse("[robot]\n", std::path::Path::new("experiment.toml"))
        .context("the daemon's built-in configuration")?;
    cfg.realtime.period_ns = (base.period * 1e9).round() as u64;
    cfg.supervisor.period = base.period;
    Ok(cfg)
}

/// The daemon configuration of a run: the scenario's, with the run's controller (whose
/// reference path is the trajectory, as the daemon's config loader sets it).
fn config_of(scenario: &Scenario, config: &ControllerConfig) -> Config {
    let mut cfg = scenario.daemon.clone();
    cfg.controller = config.clone();
    cfg.controller.reference = cfg.trajectory.reference;
    cfg
}

/// The experiment's loop: the daemon's tick with the parameters the daemon derives from
/// `cfg`, and a controller on `nominal`. What [`run`] drives through the in-process plant.
pub fn experiment_loop<L: RobotLink>(
    link: L,
    cfg: &Config,
    nominal: &LegModel,
) -> anyhow::Result<ControlLoop<L>> {
    let controller = Controller::new(&cfg.controller, nominal).context("controller")?;
    let mut controllers: leg_loop::PerLeg<Box<Controller>> = Default::default();
    controllers[cfg.first_leg().index()] = Some(Box::new(controller));
    ControlLoop::new(link, cfg.loop_params(1), controllers).context("the experiment's loop")
}

/// Runs `config` on the scenario. `progress` is called with the Run tick every 100 ticks.
pub fn run(
    name: &str,
    config: &ControllerConfig,
    scenario: &Scenario,
    mut progress: impl FnMut(u64),
) -> anyhow::Result<Run> {
    let cfg = config_of(scenario, config);
    let period = cfg.controller.period;
    let period_ns = cfg.realtime.period_ns;
    let truth = &scenario.truth;
    let robot = EmulatedRobot::new(
        truth,
        &[scenario.leg],
        Robot::A1,
        Vec3::from(START_POSE),
        scenario.seed,
        Duration::from_nanos(period_ns),
    )
    .context("building the emulated leg")?;
    let mut lp = experiment_loop(PlantLink::new(robot, Robot::A1), &cfg, &scenario.nominal)
        .with_context(|| format!("controller `{name}`"))?;
    let controller = lp.controller();
    let plant = lp.link().robot().plant();
    let rho_true = controller.relative_of(
        plant.model(),
        &truth.armature,
        &truth.viscous,
        &truth.coulomb,
    );
    let (projector, rank) = controller.identifiable_projector();
    let estimate_truth = EstimateTruth::new(rho_true.clone(), projector)
        .context("the truth has no identifiable part to measure the estimates against")?;
    let true_masses = {
        let p = plant.model().params_full10();
        [p[0], p[10], p[20]]
    };
    let (lower, upper) = plant.joint_limits();

    let ticks = (scenario.duration / period).round() as u64;
    let start_budget = (START_BUDGET_S / period).round() as u64;
    let mut samples = Vec::with_capacity(ticks as usize);
    let mut failure = None;
    let mut run_start: Option<u64> = None;
    let mut clock = ManualClock::new(0);
    let mut k: u64 = 0;
    while (samples.len() as u64) < ticks {
        k += 1;
        let deadline = k * period_ns;
        clock.sleep_until_ns(deadline);
        // The true state the state about to be read was sampled from.
        let (q_true, _) = lp.link().robot().plant().true_state();
        let out = lp.tick(&clock, clock.now_ns());
        let s = out.sample();
        if s.state == SupervisorState::Fault {
            let t = run_start.map_or(0.0, |r| (k - r) as f64 * period);
            failure = Some(format!(
                "the supervisor tripped ({}{}) at t = {t:.3} s",
                s.fault,
                lp.supervisor()
                    .fault_joint()
                    .map_or(String::new(), |j| format!(" on joint {j}"))
            ));
            break;
        }
        let Some(d) = out.driven().next().and_then(|o| o.diagnostics) else {
            if run_start.is_none() && k > start_budget {
                failure = Some(format!(
                    "the loop did not reach Run within {START_BUDGET_S} s (state {})",
                    s.state
                ));
                break;
            }
            continue;
        };
        let r0 = *run_start.get_or_insert(k);
        let t = (k - r0) as f64 * period;
        let param_error = estimate_truth
            .error(lp.controller().estimates())
            .unwrap_or(f64::NAN);
        samples.push(Sample {
            t,
            q: q_true,
            q_meas: Vec3::from(s.q),
            dq_meas: Vec3::from(s.dq),
            dq_est: Vec3::from(s.dq_est),
            q_d: Vec3::from(s.q_d),
            q_r: Vec3::from(s.q_r),
            tau: Vec3::from(s.tau_cmd).map(|v| f64::from(a1_proto::quantize_tau(v as f32))),
            masses: d.masses,
            param_error,
            sigma_min: d.sigma_min,
            prediction_error: d.prediction_error_norm,
            prediction_norm: d.prediction_norm,
        });
        // A leg driven 0.3 rad into a hard stop is an unstable run, not a result.
        let (q_now, _) = lp.link().robot().plant().true_state();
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
        let run_tick = samples.len() as u64 - 1;
        if run_tick.is_multiple_of(100) {
            progress(run_tick);
        }
    }
    let c = lp.controller();
    let final_estimates = (0..c.parameter_count())
        .map(|i| {
            (
                c.parameter_name(i).to_string(),
                c.physical_estimate(i),
                rho_true[i] * c.scales()[i],
            )
        })
        .collect();
    Ok(Run {
        name: name.to_string(),
        config: cfg.controller.clone(),
        samples,
        true_masses,
        failure,
        identifiable_rank: rank,
        parameter_count: c.parameter_count(),
        final_estimates,
        ramp_s: run_start.map_or(k, |r| r - 1) as f64 * period,
        limited_ticks: lp.status_counts().limited_ticks,
    })
}
