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
use adaptive::{Controller, ControllerConfig, Diagnostics};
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
    progress: impl FnMut(u64),
) -> anyhow::Result<Run> {
    let cfg = config_of(scenario, config);
    let mut lp = emulated_loop(name, &cfg, scenario)?;
    let truth = TruthOfRun::new(&lp, &scenario.truth)?;
    let phase = run_phase(&mut lp, &cfg, scenario.duration, &truth, progress);
    let c = lp.controller();
    let final_estimates = (0..c.parameter_count())
        .map(|i| {
            (
                c.parameter_name(i).to_string(),
                c.physical_estimate(i),
                truth.rho[i] * c.scales()[i],
            )
        })
        .collect();
    let period = cfg.controller.period;
    Ok(Run {
        name: name.to_string(),
        config: cfg.controller.clone(),
        samples: phase.samples,
        true_masses: truth.masses,
        failure: phase.failure,
        identifiable_rank: truth.rank,
        parameter_count: c.parameter_count(),
        final_estimates,
        ramp_s: phase.run_start.map_or(phase.ticks, |r| r - 1) as f64 * period,
        limited_ticks: lp.status_counts().limited_ticks,
    })
}

/// The experiment's loop on the scenario's emulated leg, at rest at [`START_POSE`].
fn emulated_loop(
    name: &str,
    cfg: &Config,
    scenario: &Scenario,
) -> anyhow::Result<ControlLoop<PlantLink>> {
    let robot = EmulatedRobot::new(
        &scenario.truth,
        &[scenario.leg],
        Robot::A1,
        Vec3::from(START_POSE),
        scenario.seed,
        Duration::from_nanos(cfg.realtime.period_ns),
    )
    .context("building the emulated leg")?;
    experiment_loop(PlantLink::new(robot, Robot::A1), cfg, &scenario.nominal)
        .with_context(|| format!("controller `{name}`"))
}

/// What a run is judged against: the true parameters in the controller's relative scaling,
/// their identifiable part, the true masses and the plant's joint range.
struct TruthOfRun {
    rho: Vec<f64>,
    estimates: EstimateTruth,
    rank: usize,
    masses: [f64; 3],
    lower: Vec3,
    upper: Vec3,
}

impl TruthOfRun {
    fn new(lp: &ControlLoop<PlantLink>, truth: &Truth) -> anyhow::Result<Self> {
        let controller = lp.controller();
        let plant = lp.link().robot().plant();
        let rho = controller.relative_of(
            plant.model(),
            &truth.armature,
            &truth.viscous,
            &truth.coulomb,
        );
        let (projector, rank) = controller.identifiable_projector();
        let estimates = EstimateTruth::new(rho.clone(), projector)
            .context("the truth has no identifiable part to measure the estimates against")?;
        let p = plant.model().params_full10();
        let (lower, upper) = plant.joint_limits();
        Ok(TruthOfRun {
            rho,
            estimates,
            rank,
            masses: [p[0], p[10], p[20]],
            lower,
            upper,
        })
    }

    /// Why the run is not a result when the leg is 0.3 rad past a hard stop (an unstable
    /// run) or its state is not finite; `t` is the time the state is at.
    fn out_of_range(&self, lp: &ControlLoop<PlantLink>, t: f64) -> Option<String> {
        let (q, _) = lp.link().robot().plant().true_state();
        let outside = (0..3).any(|j| q[j] < self.lower[j] - 0.3 || q[j] > self.upper[j] + 0.3);
        (outside || !q.iter().all(|v| v.is_finite())).then(|| {
            format!(
                "the leg left its joint range at t = {t:.3} s (q = [{:.2}, {:.2}, {:.2}])",
                q[0], q[1], q[2]
            )
        })
    }
}

/// The Run phase's samples, why it stopped early if it did, its first tick and the ticks
/// taken in all (connecting and the ramp included).
struct RunPhase {
    samples: Vec<Sample>,
    failure: Option<String>,
    run_start: Option<u64>,
    ticks: u64,
}

/// Ticks the loop in lockstep with the plant until the Run phase has lasted `duration` or
/// the run fails.
fn run_phase(
    lp: &mut ControlLoop<PlantLink>,
    cfg: &Config,
    duration: f64,
    truth: &TruthOfRun,
    mut progress: impl FnMut(u64),
) -> RunPhase {
    let period = cfg.controller.period;
    let period_ns = cfg.realtime.period_ns;
    let ticks = (duration / period).round() as u64;
    let start_budget = (START_BUDGET_S / period).round() as u64;
    let mut phase = RunPhase {
        samples: Vec::with_capacity(ticks as usize),
        failure: None,
        run_start: None,
        ticks: 0,
    };
    let mut clock = ManualClock::new(0);
    while (phase.samples.len() as u64) < ticks {
        phase.ticks += 1;
        let k = phase.ticks;
        clock.sleep_until_ns(k * period_ns);
        // The true state the state about to be read was sampled from.
        let (q_true, _) = lp.link().robot().plant().true_state();
        let out = lp.tick(&clock, clock.now_ns());
        let s = out.sample();
        if s.state == SupervisorState::Fault {
            let t = phase.run_start.map_or(0.0, |r| (k - r) as f64 * period);
            phase.failure = Some(trip_text(lp, s, t));
            break;
        }
        let Some(d) = out.driven().next().and_then(|o| o.diagnostics) else {
            if phase.run_start.is_none() && k > start_budget {
                phase.failure = Some(format!(
                    "the loop did not reach Run within {START_BUDGET_S} s (state {})",
                    s.state
                ));
                break;
            }
            continue;
        };
        let r0 = *phase.run_start.get_or_insert(k);
        let t = (k - r0) as f64 * period;
        let param_error = truth
            .estimates
            .error(lp.controller().estimates())
            .unwrap_or(f64::NAN);
        phase.samples.push(sample_of(s, &d, q_true, t, param_error));
        if let Some(why) = truth.out_of_range(lp, t + period) {
            phase.failure = Some(why);
            break;
        }
        let run_tick = phase.samples.len() as u64 - 1;
        if run_tick.is_multiple_of(100) {
            progress(run_tick);
        }
    }
    phase
}

/// Why the supervisor tripped, at `t` into the Run phase.
fn trip_text(lp: &ControlLoop<PlantLink>, s: &leg_loop::telemetry::Sample, t: f64) -> String {
    format!(
        "the supervisor tripped ({}{}) at t = {t:.3} s",
        s.fault,
        lp.supervisor()
            .fault_joint()
            .map_or(String::new(), |j| format!(" on joint {j}"))
    )
}

/// One Run tick's sample from the loop's telemetry, the controller's diagnostics and the
/// true joint positions.
fn sample_of(
    s: &leg_loop::telemetry::Sample,
    d: &Diagnostics,
    q_true: Vec3,
    t: f64,
    param_error: f64,
) -> Sample {
    Sample {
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
    }
}
