//! `a1leg experiment`: the paper's experiment offline. The controllers run at 1 kHz against
//! the emulated true leg (leg-plant: 2022 rigid-body set, armature, friction, sensor effects,
//! motor limits, the wire's torque rounding), no network. Writes metrics.json, one CSV per
//! controller and the figures of the paper (Fig. 3, 4, 5), per seed; over several seeds also
//! the table of smallest and largest values (seeds.json, seeds.md). The runs (seed x
//! controller) are independent and deterministic, so they run in parallel (`--jobs`) and give
//! the same bytes as one after another; wall-clock figures go to timing.json only.

pub mod figures;
pub mod metrics;
pub mod noise_sweep;
mod output_files;
pub mod runner;
pub mod seeds;
mod tasks;

use std::io::IsTerminal;
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use adaptive::{ControllerConfig, Mode};
use anyhow::{Context, bail};
use leg_dynamics::{Leg, LegModel};
use leg_plant::Truth;
use serde_json::json;

use output_files::{write_json, write_table};
use runner::{Run, Scenario};
use seeds::{Seeds, parse_seeds};
use tasks::{lock, run_tasks};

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
    /// Every law at joint-velocity noise 0, 0.02, 0.05, 0.1, 0.2 and 0.5 rad/s, with the
    /// Kalman estimate, the low-pass and the raw report: noise.md, noise.json, fig_noise.png.
    Noise,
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
    #[arg(long, default_value_t = 1, conflicts_with = "seeds")]
    pub seed: u64,
    /// Several seeds, the whole plan on each: a range `A..B` (inclusive: `1..20` is 20 seeds),
    /// a comma list `1,3,7`, or both (`1..5,9`); at most 1000, no repeats. With more than one,
    /// seed N's outputs go to OUT/seed-N/ and OUT gets seeds.json and seeds.md (smallest and
    /// largest value per metric over the seeds).
    #[arg(long, value_parser = parse_seeds)]
    pub seeds: Option<Seeds>,
    /// Runs at once (default: the number of cores); above 1, a seed's figures are also drawn
    /// side by side. The outputs do not depend on it.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    pub jobs: Option<u16>,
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
    /// The legs to run the experiment on: "all" or names separated by commas. Each leg is
    /// its own 3-DoF chain (trunk fixed) with its own nominal model and truth (rear legs
    /// mirrored); several legs write OUT/<leg>/ each and a table of the legs, legs.md.
    #[arg(long, default_value = "FR")]
    pub legs: a1_proto::LegSet,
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

fn preset_name(p: Preset) -> &'static str {
    match p {
        Preset::Paper => "paper",
        Preset::Tuned => "tuned",
    }
}

/// What the outputs of every seed share.
struct Outputs<'a> {
    preset: &'static str,
    base: &'a ControllerConfig,
    duration: f64,
    sweep: Option<Sweep>,
    jobs: usize,
}

/// Wall-clock time of one run (kept out of metrics.json, which stays deterministic).
struct RunTiming {
    seed: u64,
    name: String,
    wall_s: f64,
    simulated_s: f64,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 600.0) {
        bail!(
            "--duration is {}, expected 0 < duration <= 600 s",
            args.duration
        );
    }
    let base = preset_config(args)?;
    let truth = truth_of(args)?;
    let daemon = daemon_config_of(args, &base)?;
    let seeds = args
        .seeds
        .as_ref()
        .map_or_else(|| vec![args.seed], |s| s.list.clone());
    let legs: Vec<Leg> = args.legs.legs().collect();
    let (scenarios, dirs) = scenarios_of(args, &legs, &seeds, &truth, &daemon);
    if args.sweep == Some(Sweep::Noise) {
        if legs.len() > 1 {
            bail!("--sweep noise runs on one leg; give --legs one leg");
        }
        return run_noise_sweep(args, &base, &scenarios[0], &seeds);
    }
    for dir in &dirs {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating output directory {}", dir.display()))?;
    }
    let plan = plan(&base, args.controller, args.sweep);
    let tasks = scenarios.len() * plan.len();
    let outputs = Outputs {
        preset: preset_name(args.preset),
        base: &base,
        duration: args.duration,
        sweep: args.sweep,
        jobs: jobs_for(args, tasks),
    };
    let ticks_per_run = (args.duration / base.period).round() as u64;
    let bar = progress_bar(ticks_per_run * tasks as u64, tasks, outputs.jobs);
    let started = Instant::now();
    let result = execute(
        &plan,
        &scenarios,
        &dirs,
        &outputs,
        ticks_per_run,
        bar.as_ref(),
    );
    let wall_s = started.elapsed().as_secs_f64();
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let (seed_metrics, timings) = result?;
    report_legs(args, &legs, &seeds, &plan, &seed_metrics)?;
    report_timing(&args.out, outputs.jobs, wall_s, &plan, &timings)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

/// The emulated leg: the truth file's or the built-in 2022 leg, with `--payload`.
fn truth_of(args: &Args) -> anyhow::Result<Truth> {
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
    Ok(truth)
}

/// The daemon configuration the loop runs with: `--daemon-config`, else the daemon's
/// defaults.
fn daemon_config_of(
    args: &Args,
    base: &ControllerConfig,
) -> anyhow::Result<a1legd_api::config::Config> {
    match &args.daemon_config {
        Some(path) => a1legd_api::config::Config::load(path)
            .with_context(|| format!("--daemon-config {}", path.display())),
        None => runner::default_daemon_config(base),
    }
}

/// Where a leg's outputs go: OUT itself, or OUT/<leg>/ when there are several legs.
fn leg_dir(out: &Path, leg: Leg, several_legs: bool) -> PathBuf {
    if several_legs {
        out.join(leg.name())
    } else {
        out.to_path_buf()
    }
}

/// The scenarios leg by leg, each leg's seeds in order, and the directory of each.
fn scenarios_of(
    args: &Args,
    legs: &[Leg],
    seeds: &[u64],
    truth: &Truth,
    daemon: &a1legd_api::config::Config,
) -> (Vec<Scenario>, Vec<PathBuf>) {
    let mut scenarios = Vec::new();
    let mut dirs = Vec::new();
    for &leg in legs {
        let leg_out = leg_dir(&args.out, leg, legs.len() > 1);
        for &seed in seeds {
            scenarios.push(Scenario {
                truth: truth.clone(),
                nominal: LegModel::a1_nominal(leg),
                daemon: runner::daemon_config_for_leg(daemon, leg),
                duration: args.duration,
                seed,
                leg,
            });
            // One seed writes into the leg's folder itself, as before `--seeds` existed.
            dirs.push(if seeds.len() > 1 {
                leg_out.join(format!("seed-{seed}"))
            } else {
                leg_out.clone()
            });
        }
    }
    (scenarios, dirs)
}

/// A progress bar over every tick of every run, on a terminal only.
fn progress_bar(ticks: u64, tasks: usize, jobs: usize) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = indicatif::ProgressBar::new(ticks);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:>28} [{bar:40}] {percent:>3}% {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message(format!("0/{tasks} runs, {jobs} jobs"));
    Some(bar)
}

/// Per leg the seeds table (several seeds) or one line per controller (one seed), and over
/// several legs the table of the legs. `seed_metrics` is leg by leg, each leg's seeds in
/// order.
fn report_legs(
    args: &Args,
    legs: &[Leg],
    seeds: &[u64],
    plan: &[(String, ControllerConfig)],
    seed_metrics: &[serde_json::Value],
) -> anyhow::Result<()> {
    let preset = preset_name(args.preset);
    let names: Vec<&str> = plan.iter().map(|(n, _)| n.as_str()).collect();
    let several_legs = legs.len() > 1;
    for (&leg, leg_metrics) in legs.iter().zip(seed_metrics.chunks(seeds.len())) {
        if several_legs {
            eprintln!("{leg}:");
        }
        if seeds.len() > 1 {
            let per_seed: Vec<(u64, &serde_json::Value)> =
                seeds.iter().copied().zip(leg_metrics).collect();
            let text = args.seeds.as_ref().map_or("", |s| s.text.as_str());
            let (table, markdown) = seeds::seeds_table(preset, text, &names, &per_seed);
            write_table(
                &leg_dir(&args.out, leg, several_legs),
                "seeds",
                &table,
                &markdown,
            )?;
        } else if let Some(m) = leg_metrics.first() {
            print_summary(plan, m);
        }
    }
    if several_legs {
        // The first seed's figures of every leg side by side.
        let per_leg: Vec<(Leg, &serde_json::Value)> = legs
            .iter()
            .copied()
            .zip(seed_metrics.iter().step_by(seeds.len()))
            .collect();
        let (table, markdown) = seeds::legs_table(preset, seeds[0], &per_leg);
        write_table(&args.out, "legs", &table, &markdown)?;
    }
    Ok(())
}

/// Threads for `tasks` runs: `--jobs`, else the number of cores, never more than the runs.
fn jobs_for(args: &Args, tasks: usize) -> usize {
    args.jobs
        .map_or_else(
            || std::thread::available_parallelism().map_or(1, NonZeroUsize::get),
            usize::from,
        )
        .clamp(1, tasks.max(1))
}

/// `--sweep noise`: the plan's laws (without a gain sweep) on `scenario` at every level.
fn run_noise_sweep(
    args: &Args,
    base: &ControllerConfig,
    scenario: &Scenario,
    seeds: &[u64],
) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating output directory {}", args.out.display()))?;
    let laws = plan(base, args.controller, None);
    let runs = noise_sweep::LEVELS.len() * noise_sweep::ESTIMATORS.len() * laws.len() * seeds.len();
    let started = Instant::now();
    noise_sweep::run(&laws, scenario, seeds, jobs_for(args, runs), &args.out)?;
    eprintln!(
        "noise sweep: {runs} runs in {:.1} wall s; wrote {}",
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}

/// Runs every (seed, controller) of the plan on `--jobs` threads and writes each seed's
/// outputs as soon as its last run ends (which frees that seed's samples). Returns each
/// seed's metrics and each run's timing, in plan order whatever order the runs finished in.
fn execute(
    plan: &[(String, ControllerConfig)],
    scenarios: &[Scenario],
    dirs: &[PathBuf],
    outputs: &Outputs,
    ticks_per_run: u64,
    bar: Option<&indicatif::ProgressBar>,
) -> anyhow::Result<(Vec<serde_json::Value>, Vec<RunTiming>)> {
    let per_seed = plan.len();
    let tasks = scenarios.len() * per_seed;
    let finished = AtomicUsize::new(0);
    let runs: Vec<Mutex<Option<Run>>> = (0..tasks).map(|_| Mutex::new(None)).collect();
    let left: Vec<AtomicUsize> = scenarios
        .iter()
        .map(|_| AtomicUsize::new(per_seed))
        .collect();
    let results = run_tasks(tasks, outputs.jobs, |i| {
        let (si, ci) = (i / per_seed, i % per_seed);
        let (name, config) = &plan[ci];
        let scenario = &scenarios[si];
        let t0 = Instant::now();
        let result = run_with_progress(name, config, scenario, ticks_per_run, bar);
        let wall_s = t0.elapsed().as_secs_f64();
        if let Some(b) = bar {
            let done = finished.fetch_add(1, Ordering::Relaxed) + 1;
            b.set_message(format!("{done}/{tasks} runs"));
        }
        let run = result.with_context(|| format!("seed {}, controller `{name}`", scenario.seed))?;
        // The CSV needs this run alone: written now, in parallel with the other runs.
        figures::csv(&dirs[si].join(format!("timeseries_{name}.csv")), &run)?;
        let timing = RunTiming {
            seed: scenario.seed,
            name: name.clone(),
            wall_s,
            simulated_s: run.ramp_s + run.samples.len() as f64 * run.config.period,
        };
        *lock(&runs[i]) = Some(run);
        // The task that ends a seed's last run writes that seed's outputs.
        if left[si].fetch_sub(1, Ordering::AcqRel) != 1 {
            return Ok((timing, None));
        }
        let seed_runs: Vec<Run> = runs[si * per_seed..(si + 1) * per_seed]
            .iter()
            .filter_map(|m| lock(m).take())
            .collect();
        let metrics = write_outputs(&dirs[si], &seed_runs, scenario, outputs)?;
        Ok((timing, Some(metrics)))
    })?;
    let (timings, metrics): (Vec<RunTiming>, Vec<Option<serde_json::Value>>) =
        results.into_iter().unzip();
    // One run of each seed wrote its outputs, and the runs are in seed order.
    let metrics: Vec<serde_json::Value> = metrics.into_iter().flatten().collect();
    if metrics.len() != scenarios.len() {
        bail!("a seed's outputs were not written");
    }
    Ok((metrics, timings))
}

/// One run, advancing `bar` by its ticks (a run that stopped early still counts as done).
fn run_with_progress(
    name: &str,
    config: &ControllerConfig,
    scenario: &Scenario,
    ticks_per_run: u64,
    bar: Option<&indicatif::ProgressBar>,
) -> anyhow::Result<Run> {
    let mut shown = 0;
    let result = runner::run(name, config, scenario, |k| {
        if let Some(b) = bar {
            b.inc(k.saturating_sub(shown));
            shown = k;
        }
    });
    if let Some(b) = bar {
        b.inc(ticks_per_run.saturating_sub(shown));
    }
    result
}

/// Writes one seed's metrics.json and figures into `dir` (the runs in plan order; each run's
/// CSV is written when it ends) and returns its metrics.
fn write_outputs(
    dir: &Path,
    runs: &[Run],
    scenario: &Scenario,
    o: &Outputs,
) -> anyhow::Result<serde_json::Value> {
    let mut controllers = serde_json::Map::new();
    for r in runs {
        controllers.insert(r.name.clone(), metrics::of_run(r, o.duration));
    }
    let metrics = json!({
        "preset": o.preset,
        "controllers": controllers,
        "scenario": scenario_json(scenario, o),
        "config": o.base,
    });
    write_json(&dir.join("metrics.json"), &metrics)?;
    draw_figures(dir, &figure_plan(runs, o.sweep), o)?;
    Ok(metrics)
}

/// metrics.json's account of the scenario: the run's length, the daemon's settings and the
/// emulated leg.
fn scenario_json(scenario: &Scenario, o: &Outputs) -> serde_json::Value {
    json!({
        "duration_s": o.duration,
        "period_s": o.base.period,
        "seed": scenario.seed,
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
    })
}

type Draw = fn(&Path, &str, &[&Run]) -> anyhow::Result<()>;

/// A figure of a seed: its file, what it shows, how it is drawn and the runs it shows.
type Figure<'a> = (&'static str, &'static str, Draw, Vec<&'a Run>);

/// The paper's figures (Fig. 3 to 5) and, with the gain sweep, its figure. A figure whose
/// runs are all missing from the plan shows every run.
fn figure_plan(runs: &[Run], sweep: Option<Sweep>) -> Vec<Figure<'_>> {
    let find = |n: &str| runs.iter().find(|r| r.name == n);
    let some_or_all = |names: &[&str]| {
        let found: Vec<&Run> = names.iter().filter_map(|n| find(n)).collect();
        if found.is_empty() {
            runs.iter().collect()
        } else {
            found
        }
    };
    let shown = some_or_all(&["conventional", "proposed"]);
    let main = some_or_all(&[
        "conventional",
        "proposed",
        "composite",
        "proposed_gamma_p_0",
    ]);
    let mut figs: Vec<Figure> = vec![
        (
            "fig3_tracking.png",
            "Joint tracking",
            figures::tracking,
            shown.clone(),
        ),
        ("fig4_masses.png", "Mass estimates", figures::masses, shown),
        (
            "fig5_convergence.png",
            "Convergence",
            figures::convergence,
            main,
        ),
    ];
    if sweep == Some(Sweep::Gains) {
        let sweep: Vec<&Run> = [
            "conventional",
            "conventional_gamma_c_x10",
            "proposed",
            "proposed_gains_x5",
        ]
        .iter()
        .filter_map(|n| find(n))
        .collect();
        figs.push((
            "fig_sweep_gains.png",
            "Gain robustness",
            figures::convergence,
            sweep,
        ));
    }
    figs
}

/// Draws the figures into `dir`.
fn draw_figures(dir: &Path, figs: &[Figure], o: &Outputs) -> anyhow::Result<()> {
    let draw = |(file, what, f, runs): &Figure| {
        let title = format!("{what} ({} preset, emulated 2022 leg)", o.preset);
        f(&dir.join(file), &title, runs)
    };
    // The PNGs take a good part of a seed's time (a third of a tuned run's); with --jobs > 1
    // they are drawn side by side, or a single seed would leave the other cores idle.
    if o.jobs > 1 {
        std::thread::scope(|s| {
            let handles: Vec<_> = figs.iter().map(|fig| s.spawn(|| draw(fig))).collect();
            handles
                .into_iter()
                .try_for_each(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
        })
    } else {
        figs.iter().try_for_each(draw)
    }
}

/// One line per controller of a single-seed run.
fn print_summary(plan: &[(String, ControllerConfig)], metrics: &serde_json::Value) {
    for (name, _) in plan {
        let m = &metrics["controllers"][name];
        eprintln!(
            "{:>26}: transient(0.05) {:>8} s  rms last 2 s {:.4} rad  param error {:.3} -> {:.3}{}",
            name,
            m["transient_time_s"]
                .as_f64()
                .map_or("never".to_string(), |v| format!("{v:.3}")),
            m["rms_tracking_error_last_2s_rad"]
                .as_f64()
                .unwrap_or(f64::NAN),
            m["param_error_initial"].as_f64().unwrap_or(f64::NAN),
            m["param_error_final"].as_f64().unwrap_or(f64::NAN),
            m["failure"]
                .as_str()
                .map(|f| format!("  ({f})"))
                .unwrap_or_default(),
        );
    }
}

/// Simulated seconds per wall second, overall (the runs and the writing of their outputs)
/// and per run (one run alone on its thread), on stderr and in OUT/timing.json.
fn report_timing(
    out: &Path,
    jobs: usize,
    wall_s: f64,
    plan: &[(String, ControllerConfig)],
    timings: &[RunTiming],
) -> anyhow::Result<()> {
    let rate = |sim: f64, wall: f64| if wall > 0.0 { sim / wall } else { f64::NAN };
    let simulated_s: f64 = timings.iter().map(|t| t.simulated_s).sum();
    eprintln!(
        "timing: {} run{} on {jobs} job{}, {simulated_s:.1} simulated s in {wall_s:.2} wall \
         s: {:.1} simulated s per wall s",
        timings.len(),
        if timings.len() == 1 { "" } else { "s" },
        if jobs == 1 { "" } else { "s" },
        rate(simulated_s, wall_s),
    );
    let per_controller: Vec<String> = plan
        .iter()
        .map(|(name, _)| {
            let rates: Vec<f64> = timings
                .iter()
                .filter(|t| &t.name == name)
                .map(|t| rate(t.simulated_s, t.wall_s))
                .collect();
            let lo = rates.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = rates.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if format!("{lo:.1}") == format!("{hi:.1}") {
                format!("{name} {lo:.1}")
            } else {
                format!("{name} {lo:.1}-{hi:.1}")
            }
        })
        .collect();
    eprintln!(
        "        per run (simulated s per wall s): {}",
        per_controller.join(", ")
    );
    let runs: Vec<serde_json::Value> = timings
        .iter()
        .map(|t| {
            json!({
                "seed": t.seed,
                "controller": t.name,
                "wall_s": t.wall_s,
                "simulated_s": t.simulated_s,
                "simulated_s_per_wall_s": rate(t.simulated_s, t.wall_s),
            })
        })
        .collect();
    let timing = json!({
        "jobs": jobs,
        "wall_s": wall_s,
        "simulated_s": simulated_s,
        "simulated_s_per_wall_s": rate(simulated_s, wall_s),
        "note": "wall_s: all runs and the writing of their outputs; per run: the run alone (connect, ramp and the Run phase), on one thread",
        "runs": runs,
    });
    write_json(&out.join("timing.json"), &timing)
}
