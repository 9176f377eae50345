//! `a1leg experiment`: the paper's experiment offline. The controllers run at 1 kHz against
//! the emulated true leg (leg-plant: 2022 rigid-body set, armature, friction, sensor effects,
//! motor limits, the wire's torque rounding), no network. Writes metrics.json, one CSV per
//! controller and the figures of the paper (Fig. 3, 4, 5).

pub mod figures;
pub mod metrics;
pub mod runner;

use std::io::IsTerminal;
use std::path::PathBuf;

use adaptive::{ControllerConfig, Mode};
use anyhow::{Context, bail};
use leg_dynamics::{Leg, LegModel};
use leg_plant::Truth;
use serde_json::json;

use runner::{Run, Scenario};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    Paper,
    Tuned,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Which {
    Proposed,
    Conventional,
    Composite,
    /// Proposed, conventional, composite and the ablation gamma_p = 0.
    All,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Sweep {
    /// Conventional with gamma_c x10, proposed with lambda, gamma_c, gamma_p x5.
    Gains,
}

/// Arguments of `a1leg experiment`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Controller preset (`paper`: the paper's setup; `tuned`: the daemon's default).
    #[arg(long, value_enum, default_value = "tuned")]
    pub preset: Preset,
    /// Which controller(s) to run.
    #[arg(long, value_enum, default_value = "all")]
    pub controller: Which,
    /// Simulated time per controller, s.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// A full controller configuration (TOML) used instead of the preset's.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Truth file of the emulated leg (default: the built-in 2022 leg, assets/truth/a1-2022.toml).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Foot payload unknown to the controller, kg (overrides the truth file's).
    #[arg(long)]
    pub payload: Option<f64>,
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
    /// The daemon configuration the loop runs with (ramp, limits, timeouts, trajectory; its
    /// controller section is replaced by the preset's). Default: the daemon's built-in
    /// defaults.
    #[arg(long)]
    pub daemon_config: Option<PathBuf>,
    /// Also run a robustness sweep.
    #[arg(long, value_enum)]
    pub sweep: Option<Sweep>,
}

fn preset_config(args: &Args) -> anyhow::Result<ControllerConfig> {
    let config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading controller config {}", path.display()))?;
            toml::from_str::<ControllerConfig>(&text)
                .with_context(|| format!("parsing controller config {}", path.display()))?
        }
        None => match args.preset {
            Preset::Paper => ControllerConfig::paper(),
            Preset::Tuned => ControllerConfig::tuned(),
        },
    };
    config
        .validate()
        .with_context(|| "invalid controller config".to_string())?;
    Ok(config)
}

fn with_mode(base: &ControllerConfig, mode: Mode) -> ControllerConfig {
    let mut c = base.clone();
    c.mode = mode;
    c
}

/// The named controller configurations to run, all with the preset's lambda and gamma_c.
pub fn plan(
    base: &ControllerConfig,
    which: Which,
    sweep: Option<Sweep>,
) -> Vec<(String, ControllerConfig)> {
    let mut runs = Vec::new();
    let proposed = with_mode(base, Mode::Proposed);
    let conventional = with_mode(base, Mode::Conventional);
    match which {
        Which::Proposed => runs.push(("proposed".to_string(), proposed.clone())),
        Which::Conventional => runs.push(("conventional".to_string(), conventional.clone())),
        Which::Composite => runs.push(("composite".to_string(), with_mode(base, Mode::Composite))),
        Which::All => {
            runs.push(("proposed".to_string(), proposed.clone()));
            runs.push(("conventional".to_string(), conventional.clone()));
            runs.push(("composite".to_string(), with_mode(base, Mode::Composite)));
            let mut ablation = proposed.clone();
            ablation.gains.gamma_p = 0.0;
            runs.push(("proposed_gamma_p_0".to_string(), ablation));
        }
    }
    if sweep == Some(Sweep::Gains) {
        for (name, c) in [("proposed", &proposed), ("conventional", &conventional)] {
            if !runs.iter().any(|(n, _)| n == name) {
                runs.push((name.to_string(), c.clone()));
            }
        }
        let mut conv = conventional.clone();
        conv.gains.gamma_c *= 10.0;
        runs.push(("conventional_gamma_c_x10".to_string(), conv));
        let mut prop = proposed.clone();
        prop.gains.lambda *= 5.0;
        prop.gains.gamma_c *= 5.0;
        prop.gains.gamma_p *= 5.0;
        runs.push(("proposed_gains_x5".to_string(), prop));
    }
    runs
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 600.0) {
        bail!(
            "--duration is {}, expected 0 < duration <= 600 s",
            args.duration
        );
    }
    let base = preset_config(args)?;
    let mut truth = match &args.truth {
        Some(path) => {
            Truth::from_path(path).with_context(|| format!("truth file {}", path.display()))?
        }
        None => Truth::a1_2022(),
    };
    if let Some(p) = args.payload {
        if !(p.is_finite() && p >= 0.0) {
            bail!("--payload is {p}, expected a non-negative mass in kg");
        }
        truth.payload_mass = p;
    }
    let daemon = match &args.daemon_config {
        Some(path) => a1legd_api::config::Config::load(path)
            .with_context(|| format!("--daemon-config {}", path.display()))?,
        None => runner::default_daemon_config(&base)?,
    };
    let scenario = Scenario {
        truth,
        nominal: LegModel::a1_nominal(Leg::FR),
        daemon,
        duration: args.duration,
        seed: args.seed,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating output directory {}", args.out.display()))?;
    let preset_name = match args.preset {
        Preset::Paper => "paper",
        Preset::Tuned => "tuned",
    };
    let plan = plan(&base, args.controller, args.sweep);
    let ticks_per_run = (args.duration / base.period).round() as u64;
    let bar = if std::io::stderr().is_terminal() {
        let bar = indicatif::ProgressBar::new(ticks_per_run * plan.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{msg:>28} [{bar:40}] {percent:>3}% {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Some(bar)
    } else {
        None
    };
    let mut runs: Vec<Run> = Vec::new();
    for (i, (name, config)) in plan.iter().enumerate() {
        if let Some(b) = &bar {
            b.set_message(name.clone());
        }
        let offset = i as u64 * ticks_per_run;
        let r = runner::run(name, config, &scenario, |k| {
            if let Some(b) = &bar {
                b.set_position(offset + k);
            }
        })?;
        runs.push(r);
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }

    let mut controllers = serde_json::Map::new();
    for r in &runs {
        controllers.insert(r.name.clone(), metrics::of_run(r, args.duration));
    }
    let metrics = json!({
        "preset": preset_name,
        "controllers": controllers,
        "scenario": {
            "duration_s": args.duration,
            "period_s": base.period,
            "seed": args.seed,
            "start_pose_rad": runner::START_POSE,
            "reference_omega_rad_s": scenario.daemon.trajectory.omega,
            "fade_in_s": scenario.daemon.trajectory.fade_in_s,
            "reference": scenario.daemon.trajectory.reference,
            "torque_limit_nm": scenario.daemon.limits.torque,
            "ramp": {
                "max_velocity_rad_s": scenario.daemon.supervisor.ramp_max_velocity,
                "min_ticks": scenario.daemon.supervisor.ramp_min_ticks,
            },
            "time_origin": "the first Run tick, after the daemon's connect and ramp",
            "truth": {
                "rigid_body": "2022 set",
                "armature": scenario.truth.armature,
                "viscous": scenario.truth.viscous,
                "coulomb": scenario.truth.coulomb,
                "coulomb_smoothing": scenario.truth.coulomb_smoothing,
                "payload_mass_kg": scenario.truth.payload_mass,
                "encoder_resolution_rad": scenario.truth.sensors.encoder_resolution,
                "velocity_noise_std_rad_s": scenario.truth.sensors.velocity_noise_std,
            },
            "thresholds_rad": metrics::THRESHOLDS,
            "param_error_monotone_tolerance": format!("{} x initial", metrics::MONOTONE_TOLERANCE),
        },
        "config": base,
    });
    let path = args.out.join("metrics.json");
    std::fs::write(&path, serde_json::to_string_pretty(&metrics)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    for r in &runs {
        figures::csv(&args.out.join(format!("timeseries_{}.csv", r.name)), r)?;
    }

    let find = |n: &str| runs.iter().find(|r| r.name == n);
    let pair: Vec<&Run> = ["conventional", "proposed"]
        .iter()
        .filter_map(|n| find(n))
        .collect();
    let shown: Vec<&Run> = if pair.is_empty() {
        runs.iter().collect()
    } else {
        pair
    };
    let title = |what: &str| format!("{what} ({preset_name} preset, emulated 2022 leg)");
    figures::tracking(
        &args.out.join("fig3_tracking.png"),
        &title("Joint tracking"),
        &shown,
    )?;
    figures::masses(
        &args.out.join("fig4_masses.png"),
        &title("Mass estimates"),
        &shown,
    )?;
    let main: Vec<&Run> = [
        "conventional",
        "proposed",
        "composite",
        "proposed_gamma_p_0",
    ]
    .iter()
    .filter_map(|n| find(n))
    .collect();
    let main = if main.is_empty() {
        runs.iter().collect()
    } else {
        main
    };
    figures::convergence(
        &args.out.join("fig5_convergence.png"),
        &title("Convergence"),
        &main,
    )?;
    if args.sweep.is_some() {
        let sweep: Vec<&Run> = [
            "conventional",
            "conventional_gamma_c_x10",
            "proposed",
            "proposed_gains_x5",
        ]
        .iter()
        .filter_map(|n| find(n))
        .collect();
        figures::convergence(
            &args.out.join("fig_sweep_gains.png"),
            &title("Gain robustness"),
            &sweep,
        )?;
    }
    for r in &runs {
        let m = &controllers[&r.name];
        eprintln!(
            "{:>26}: transient(0.05) {:>8} s  rms last 2 s {:.4} rad  param error {:.3} -> {:.3}{}",
            r.name,
            m["transient_time_s"]
                .as_f64()
                .map_or("never".to_string(), |v| format!("{v:.3}")),
            m["rms_tracking_error_last_2s_rad"]
                .as_f64()
                .unwrap_or(f64::NAN),
            m["param_error_initial"].as_f64().unwrap_or(f64::NAN),
            m["param_error_final"].as_f64().unwrap_or(f64::NAN),
            r.failure
                .as_ref()
                .map(|f| format!("  ({f})"))
                .unwrap_or_default(),
        );
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
