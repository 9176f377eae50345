//! The paper's figures from experiment runs: Fig. 3 (joint tracking), Fig. 4 (mass
//! estimates against the truth), Fig. 5 (||q~|| and ||theta~||, log scale), and the CSV.

use std::io::Write;
use std::path::Path;

use anyhow::Context;

use super::runner::Run;
use crate::plotting::{PALETTE, Panel, Series, decimate, panels};

const JOINTS: [&str; 3] = a1_proto::Joint::NAMES;
const MAX_POINTS: usize = 2500;

fn pts(run: &Run, f: impl Fn(&super::runner::Sample) -> f64) -> Vec<(f64, f64)> {
    let all: Vec<(f64, f64)> = run.samples.iter().map(|s| (s.t, f(s))).collect();
    decimate(&all, MAX_POINTS)
}

/// Fig. 3: one column per run, one row per joint: q, q_d and q_r.
pub fn tracking(path: &Path, title: &str, runs: &[&Run]) -> anyhow::Result<()> {
    let mut grid = Vec::new();
    for (j, joint) in JOINTS.iter().enumerate() {
        for run in runs {
            grid.push(
                Panel::new(format!("{}: {joint} joint", run.name), "t (s)", "rad")
                    .with(Series::new("q (true)", pts(run, |s| s.q[j])).color(PALETTE[0]))
                    .with(
                        Series::new("q_d", pts(run, |s| s.q_d[j]))
                            .color(PALETTE[1])
                            .dashed(),
                    )
                    .with(
                        Series::new("q_r", pts(run, |s| s.q_r[j]))
                            .color(PALETTE[7])
                            .dashed(),
                    ),
            );
        }
    }
    panels(
        path,
        title,
        &grid,
        runs.len(),
        (700 * runs.len() as u32, 1050),
    )
}

/// Fig. 4: estimated body masses against the true ones, one panel per run.
pub fn masses(path: &Path, title: &str, runs: &[&Run]) -> anyhow::Result<()> {
    let mut grid = Vec::new();
    for run in runs {
        let mut p = Panel::new(format!("{}: mass estimates", run.name), "t (s)", "kg");
        for j in 0..3 {
            p = p.with(
                Series::new(format!("{} estimate", JOINTS[j]), pts(run, |s| s.masses[j]))
                    .color(PALETTE[j]),
            );
            let end = run.samples.last().map(|s| s.t).unwrap_or(0.0);
            p = p.with(
                Series::new(
                    format!("{} true", JOINTS[j]),
                    vec![(0.0, run.true_masses[j]), (end, run.true_masses[j])],
                )
                .color(PALETTE[j])
                .dashed(),
            );
        }
        grid.push(p);
    }
    panels(path, title, &grid, 1, (1200, 450 * runs.len() as u32))
}

/// Fig. 5: ||q - q_d|| (and ||q - q_r||) and the identifiable-subspace parameter error, log.
pub fn convergence(path: &Path, title: &str, runs: &[&Run]) -> anyhow::Result<()> {
    let mut top = Panel::new("||q - q_d|| (solid), ||q - q_r|| (dashed)", "t (s)", "rad").log_y();
    let mut bottom = Panel::new(
        "relative parameter error on the identifiable subspace",
        "t (s)",
        "||P(theta^ - theta)|| / ||P theta||",
    )
    .log_y();
    for (i, run) in runs.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        top = top.with(Series::new(run.name.clone(), pts(run, |s| (s.q - s.q_d).norm())).color(c));
        top = top.with(
            Series::new("", pts(run, |s| (s.q - s.q_r).norm()))
                .color(c)
                .dashed(),
        );
        bottom = bottom.with(Series::new(run.name.clone(), pts(run, |s| s.param_error)).color(c));
    }
    panels(path, title, &[top, bottom], 1, (1200, 1000))
}

/// The time series of a run (every tick), including what `a1leg identify` needs:
/// measured q, dq (the motors' report and the loop's estimate) and the applied torque.
pub fn csv(path: &Path, run: &Run) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let mut header = vec!["t".to_string()];
    for prefix in [
        "q", "q_meas", "dq_meas", "dq_est", "q_d", "q_r", "tau", "mass",
    ] {
        for j in JOINTS {
            header.push(format!("{prefix}_{j}"));
        }
    }
    header.extend(
        [
            "param_error",
            "sigma_min",
            "prediction_error",
            "prediction_norm",
        ]
        .map(String::from),
    );
    writeln!(w, "{}", header.join(","))?;
    for s in &run.samples {
        let mut row = vec![format!("{:.4}", s.t)];
        for v in [s.q, s.q_meas, s.dq_meas, s.dq_est, s.q_d, s.q_r, s.tau] {
            row.extend(v.iter().map(|x| format!("{x:.7}")));
        }
        row.extend(s.masses.iter().map(|x| format!("{x:.6}")));
        row.extend(
            [
                s.param_error,
                s.sigma_min,
                s.prediction_error,
                s.prediction_norm,
            ]
            .map(|x| format!("{x:.6e}")),
        );
        writeln!(w, "{}", row.join(","))?;
    }
    w.flush()?;
    Ok(())
}
