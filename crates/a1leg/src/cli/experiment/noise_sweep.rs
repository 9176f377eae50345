//! `a1leg experiment --sweep noise`: every law of the plan at several joint-velocity noise
//! levels of the emulated motors, each with the loop's Kalman estimate (the default), with the
//! low-pass baseline and with the reported velocity as it is (`raw`: what the laws see without
//! an estimator), over the seeds. Writes noise.json (every run's figures and their spread), noise.md (the
//! tables) and fig_noise.png (median RMS and parameter error against the noise).

// The tables index the levels, the estimators and the laws together by position.
#![allow(clippy::needless_range_loop)]

use std::path::Path;

use adaptive::ControllerConfig;
use anyhow::Context;
use leg_loop::names::VelocityEstimator;
use serde_json::json;

use super::metrics::{FINAL_WINDOW_S, MAIN_THRESHOLD, errors, rms_last, transient_time};
use super::output_files::write_table;
use super::runner::{self, Scenario};
use super::seeds::{Spread, spread, value_cell};
use super::tasks::run_tasks;
use crate::plotting::{Panel, Series, panels};

/// Standard deviations of the reported joint velocity, rad/s.
pub const LEVELS: [f64; 6] = [0.0, 0.02, 0.05, 0.1, 0.2, 0.5];
/// What the laws take as joint velocity.
pub const ESTIMATORS: [VelocityEstimator; 3] = [
    VelocityEstimator::Kalman,
    VelocityEstimator::LowPass,
    VelocityEstimator::Raw,
];

/// One run's figures.
#[derive(Debug, Clone)]
struct Cell {
    rms: Option<f64>,
    param_ratio: Option<f64>,
    transient: Option<f64>,
    failure: Option<String>,
}

/// One figure of a run, if it has it.
type Figure = fn(&Cell) -> Option<f64>;

/// One (level, estimator, law, seed) of the sweep.
#[derive(Debug, Clone, Copy)]
struct Task {
    level: usize,
    estimator: usize,
    law: usize,
    seed: usize,
}

fn tasks(laws: usize, seeds: usize) -> Vec<Task> {
    let mut out = Vec::new();
    for level in 0..LEVELS.len() {
        for estimator in 0..ESTIMATORS.len() {
            for law in 0..laws {
                for seed in 0..seeds {
                    out.push(Task {
                        level,
                        estimator,
                        law,
                        seed,
                    });
                }
            }
        }
    }
    out
}

fn cell_of(run: &runner::Run) -> Cell {
    let times: Vec<f64> = run.samples.iter().map(|s| s.t).collect();
    let (e_d, _) = errors(&run.samples);
    let first = run.samples.first().map(|s| s.param_error);
    let last = run.samples.last().map(|s| s.param_error);
    let completed = run.failure.is_none();
    Cell {
        rms: rms_last(&times, &e_d, FINAL_WINDOW_S).filter(|_| completed),
        param_ratio: match (first, last) {
            (Some(a), Some(b)) if a > 0.0 && completed => Some(b / a),
            _ => None,
        },
        transient: transient_time(&times, &e_d, MAIN_THRESHOLD).filter(|_| completed),
        failure: run.failure.clone(),
    }
}

/// Runs the sweep on `jobs` threads and writes its outputs into `out`.
pub fn run(
    plan: &[(String, ControllerConfig)],
    scenario: &Scenario,
    seeds: &[u64],
    jobs: usize,
    out: &Path,
) -> anyhow::Result<()> {
    let tasks = tasks(plan.len(), seeds.len());
    let cells = run_tasks(tasks.len(), jobs, |i| {
        let t = &tasks[i];
        let mut s = scenario.clone();
        s.truth.sensors.velocity_noise_std = LEVELS[t.level];
        s.seed = seeds[t.seed];
        with_estimator(&mut s.daemon, ESTIMATORS[t.estimator]);
        let (name, config) = &plan[t.law];
        runner::run(name, config, &s, |_| {})
            .map(|r| cell_of(&r))
            .with_context(|| {
                format!(
                    "noise {} rad/s, {}, `{name}`, seed {}",
                    LEVELS[t.level], ESTIMATORS[t.estimator], s.seed
                )
            })
    })?;
    let done: Vec<(Task, Cell)> = tasks.into_iter().zip(cells).collect();
    let names: Vec<&str> = plan.iter().map(|(n, _)| n.as_str()).collect();
    let table = Table {
        names: &names,
        seeds,
        cells: &done,
    };
    write_table(out, "noise", &table.json(), &table.markdown())?;
    table.figure(&out.join("fig_noise.png"))
}

/// The sweep's results, in task order.
struct Table<'a> {
    names: &'a [&'a str],
    seeds: &'a [u64],
    cells: &'a [(Task, Cell)],
}

impl Table<'_> {
    fn of(&self, level: usize, estimator: usize, law: usize) -> impl Iterator<Item = &Cell> {
        self.cells
            .iter()
            .filter(move |(t, _)| t.level == level && t.estimator == estimator && t.law == law)
            .map(|(_, c)| c)
    }

    fn spread_of(
        &self,
        level: usize,
        estimator: usize,
        law: usize,
        f: impl Fn(&Cell) -> Option<f64>,
    ) -> Spread {
        let values: Vec<Option<f64>> = self.of(level, estimator, law).map(f).collect();
        spread(&values)
    }

    /// Median over the seeds (of the runs that have the figure).
    fn median(
        &self,
        level: usize,
        estimator: usize,
        law: usize,
        f: impl Fn(&Cell) -> Option<f64>,
    ) -> Option<f64> {
        let mut v: Vec<f64> = self.of(level, estimator, law).filter_map(f).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    }

    fn json(&self) -> serde_json::Value {
        let runs: Vec<serde_json::Value> = self
            .cells
            .iter()
            .map(|(t, c)| {
                json!({
                    "velocity_noise_std_rad_s": LEVELS[t.level],
                    "estimator": ESTIMATORS[t.estimator].as_str(),
                    "controller": self.names[t.law],
                    "seed": self.seeds[t.seed],
                    "rms_tracking_error_last_2s_rad": c.rms,
                    "param_error_end_over_start": c.param_ratio,
                    "transient_time_s": c.transient,
                    "failure": c.failure,
                })
            })
            .collect();
        json!({
            "levels_rad_s": LEVELS,
            "estimators": ESTIMATORS.map(|e| e.as_str()),
            "controllers": self.names,
            "seeds": self.seeds,
            "runs": runs,
        })
    }

    fn markdown(&self) -> String {
        let mut md = format!(
            "Noise sweep: {} seeds ({}..{}); smallest-largest over the seeds.\n",
            self.seeds.len(),
            self.seeds.first().copied().unwrap_or(0),
            self.seeds.last().copied().unwrap_or(0)
        );
        md += &self.summary_table();
        let figures: [(&str, Figure); 2] = [
            ("RMS tracking error, last 2 s, rad", |c| c.rms),
            ("parameter error, end / start", |c| c.param_ratio),
        ];
        for (title, f) in figures {
            md += &format!("\nEvery law: {title}\n\n| dq noise, rad/s | estimator |");
            for n in self.names {
                md += &format!(" {n} |");
            }
            md += "\n|---|---|";
            md += &"---|".repeat(self.names.len());
            md += "\n";
            for level in 0..LEVELS.len() {
                for estimator in 0..ESTIMATORS.len() {
                    md += &format!("| {} | {} |", LEVELS[level], ESTIMATORS[estimator]);
                    for law in 0..self.names.len() {
                        let s = self.spread_of(level, estimator, law, f);
                        md += &format!(" {} |", value_cell(&s));
                    }
                    md += "\n";
                }
            }
        }
        md
    }

    /// The headline: the proposed and the conventional law side by side, with the ratio of
    /// their RMS errors per seed (where both laws ran). Empty without both laws.
    fn summary_table(&self) -> String {
        let find = |name: &str| self.names.iter().position(|n| *n == name);
        let (Some(p), Some(c)) = (find("proposed"), find("conventional")) else {
            return String::new();
        };
        let mut md = String::from(
            "\n| dq noise, rad/s | estimator | proposed RMS, last 2 s (rad) | conventional RMS | conventional / proposed | proposed parameter error end / start | conventional |\n|---|---|---|---|---|---|---|\n",
        );
        for level in 0..LEVELS.len() {
            for estimator in 0..ESTIMATORS.len() {
                let ratios: Vec<Option<f64>> = self
                    .of(level, estimator, p)
                    .zip(self.of(level, estimator, c))
                    .map(|(p, c)| match (p.rms, c.rms) {
                        (Some(p), Some(c)) if p > 0.0 => Some(c / p),
                        _ => None,
                    })
                    .collect();
                let cell = |law, f: Figure| value_cell(&self.spread_of(level, estimator, law, f));
                md += &format!(
                    "| {} | {} | {} | {} | {} | {} | {} |\n",
                    LEVELS[level],
                    ESTIMATORS[estimator],
                    cell(p, |c| c.rms),
                    cell(c, |c| c.rms),
                    value_cell(&spread(&ratios)),
                    cell(p, |c| c.param_ratio),
                    cell(c, |c| c.param_ratio),
                );
            }
        }
        md
    }

    fn figure(&self, path: &Path) -> anyhow::Result<()> {
        let mut rms = Panel::new(
            "RMS tracking error, last 2 s (median over seeds)",
            "joint-velocity noise, rad/s",
            "rad",
        )
        .log_y();
        let mut param = Panel::new(
            "parameter error end / start (median over seeds)",
            "joint-velocity noise, rad/s",
            "ratio",
        );
        let palette = crate::plotting::PALETTE;
        for law in 0..self.names.len() {
            for estimator in 0..ESTIMATORS.len() {
                let label = format!("{} ({})", self.names[law], ESTIMATORS[estimator]);
                let line = |f: Figure| {
                    let points = (0..LEVELS.len())
                        .filter_map(|l| self.median(l, estimator, law, f).map(|v| (LEVELS[l], v)))
                        .collect();
                    let s = Series::new(label.clone(), points).color(palette[law % palette.len()]);
                    // The default estimator solid, the others dashed.
                    if estimator == 0 { s } else { s.dashed() }
                };
                rms = rms.with(line(|c| c.rms));
                param = param.with(line(|c| c.param_ratio));
            }
        }
        panels(path, "", &[rms, param], 2, (1800, 700))
    }
}

/// `daemon` with the controllers' joint velocity from `estimator`.
fn with_estimator(daemon: &mut a1legd_api::config::Config, estimator: VelocityEstimator) {
    daemon.estimation.velocity = estimator;
}
