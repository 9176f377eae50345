//! `a1leg plot RECORDING --out DIR`: tracking, torque, estimate and timing plots (PNG) from an
//! MCAP recording of the daemon.

use crate::plotting::{self, Panel, Series};
use a1legd_api::recording::{Recording, read_recording};
use anyhow::{Context, bail};
use leg_loop::telemetry::{EventKind, JOINTS};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Arguments of `a1leg plot`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An MCAP recording written by a1legd.
    #[arg(value_name = "RECORDING")]
    pub recording: PathBuf,
    /// Directory for the PNG files (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Most points drawn per line (longer runs are decimated evenly).
    #[arg(long, default_value_t = 4000)]
    pub max_points: usize,
    /// The leg to plot (FR, FL, RR, RL); default: the first leg the recording has.
    #[arg(long)]
    pub leg: Option<a1_proto::Leg>,
}

const JOINT_NAMES: [&str; JOINTS] = a1_proto::Joint::NAMES;
const SIZE_3: (u32, u32) = (1400, 1200);

pub fn run(args: &Args) -> anyhow::Result<()> {
    let recording = read_recording(&args.recording)?
        .of_leg(args.leg)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.recording.display()))?;
    let written = write_plots(&recording, &args.out, args.max_points)
        .with_context(|| format!("plotting {}", args.recording.display()))?;
    print!("{}", describe(&recording, &args.recording));
    for path in written {
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Writes every plot into `out`; returns the files written.
pub fn write_plots(
    recording: &Recording,
    out: &Path,
    max_points: usize,
) -> anyhow::Result<Vec<PathBuf>> {
    let Some(first) = recording.states.first() else {
        bail!("the recording has no /state messages: nothing to plot");
    };
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create the output directory {}", out.display()))?;
    let lines = Lines {
        t0: first.time_ns,
        max_points,
    };
    PLOTS
        .iter()
        .map(|(name, title, panels_of, size)| {
            save(out, name, title, &panels_of(recording, &lines), *size)
        })
        .collect()
}

/// The panels of one plot.
type PanelsOf = fn(&Recording, &Lines) -> Vec<Panel>;

/// Every plot, in the order written: its file, title, panels and size in pixels.
const PLOTS: [(&str, &str, PanelsOf, (u32, u32)); 6] = [
    ("tracking.png", "Tracking", tracking, SIZE_3),
    (
        "tracking_error.png",
        "Tracking error",
        tracking_error,
        SIZE_3,
    ),
    ("torque.png", "Joint torque", torque, SIZE_3),
    (
        "temperature.png",
        "Motor temperature",
        temperature,
        (1400, 500),
    ),
    ("estimates.png", "Estimates", estimates, SIZE_3),
    ("timing.png", "Loop timing", timing, (1400, 800)),
];

const TIME_AXIS: &str = "t (s)";

/// Makes the plotted lines: time in seconds from the first state, at most `max_points`
/// points each.
struct Lines {
    t0: u64,
    max_points: usize,
}

impl Lines {
    fn seconds(&self, time_ns: u64) -> f64 {
        time_ns.saturating_sub(self.t0) as f64 * 1e-9
    }

    fn line(&self, label: &str, pts: Vec<(f64, f64)>) -> Series {
        Series::new(label, plotting::decimate(&pts, self.max_points))
    }

    /// A line of one value per message; `point` gives the message's time (ns) and value.
    fn over_time<M>(
        &self,
        label: &str,
        messages: &[M],
        point: impl Fn(&M) -> (u64, f64),
    ) -> Series {
        let pts = messages
            .iter()
            .map(|m| {
                let (time_ns, value) = point(m);
                (self.seconds(time_ns), value)
            })
            .collect();
        self.line(label, pts)
    }
}

/// A panel per joint titled "<joint> `what`", filled by `fill` with the joint's lines.
fn per_joint(what: &str, unit: &str, fill: impl Fn(usize, Panel) -> Panel) -> Vec<Panel> {
    (0..JOINTS)
        .map(|j| {
            let panel = Panel::new(format!("{} {what}", JOINT_NAMES[j]), TIME_AXIS, unit);
            fill(j, panel)
        })
        .collect()
}

/// A line drawn grey and dashed: the one the others are read against.
fn in_background(line: Series) -> Series {
    line.color(plotting::PALETTE[7]).dashed()
}

/// Measured against desired and reference, per joint.
fn tracking(recording: &Recording, lines: &Lines) -> Vec<Panel> {
    per_joint("position", "rad", |j, panel| {
        let (states, commands) = (&recording.states, &recording.commands);
        panel
            .with(lines.over_time("q (measured)", states, |m| (m.time_ns, m.q[j])))
            .with(
                lines
                    .over_time("q_d (desired)", commands, |m| (m.time_ns, m.q_d[j]))
                    .dashed(),
            )
            .with(in_background(lines.over_time(
                "q_r (reference)",
                commands,
                |m| (m.time_ns, m.q_r[j]),
            )))
    })
}

/// The tracking error q_d - q, joining state and command of the same tick.
fn tracking_error(recording: &Recording, lines: &Lines) -> Vec<Panel> {
    per_joint("tracking error", "q_d - q (rad)", |j, panel| {
        let pts = recording
            .states
            .iter()
            .zip(&recording.commands)
            .filter(|(s, c)| s.tick == c.tick)
            .map(|(s, c)| (lines.seconds(s.time_ns), c.q_d[j] - s.q[j]))
            .collect();
        panel.with(lines.line("q_d - q", pts))
    })
}

/// Commanded (after limits), asked for by the controller, estimated by the motor.
fn torque(recording: &Recording, lines: &Lines) -> Vec<Panel> {
    per_joint("torque", "N m", |j, panel| {
        let (states, commands) = (&recording.states, &recording.commands);
        panel
            .with(lines.over_time("tau_cmd (sent)", commands, |m| (m.time_ns, m.tau_cmd[j])))
            .with(lines.over_time("tau_est (motor)", states, |m| (m.time_ns, m.tau_est[j])))
            .with(in_background(lines.over_time(
                "tau_raw (controller)",
                commands,
                |m| (m.time_ns, m.tau_raw[j]),
            )))
    })
}

/// Motor temperatures in one panel: derating and the fault act on the hottest.
fn temperature(recording: &Recording, lines: &Lines) -> Vec<Panel> {
    let panel = JOINT_NAMES.iter().enumerate().fold(
        Panel::new("motor temperature", TIME_AXIS, "deg C"),
        |panel, (j, name)| {
            panel.with(lines.over_time(name, &recording.states, |m| (m.time_ns, m.temperature[j])))
        },
    );
    vec![panel]
}

/// The parameters, the prediction error and the excitation.
fn estimates(recording: &Recording, lines: &Lines) -> Vec<Panel> {
    let count = recording
        .estimates
        .iter()
        .map(|m| m.estimates.len())
        .max()
        .unwrap_or(0);
    let mut parameters = Panel::new(
        format!("parameter estimates ({count})"),
        TIME_AXIS,
        "estimate",
    );
    for i in 0..count {
        let pts = recording
            .estimates
            .iter()
            .filter_map(|m| m.estimates.get(i).map(|v| (lines.seconds(m.time_ns), *v)))
            .collect();
        // Labels only for the first few: a legend of 39 entries hides the plot.
        let label = if i < 8 {
            format!("theta[{i}]")
        } else {
            String::new()
        };
        parameters = parameters.with(lines.line(&label, pts));
    }
    let prediction = Panel::new("momentum prediction error", TIME_AXIS, "norm")
        .with(
            lines.over_time("|prediction error|", &recording.estimates, |m| {
                (m.time_ns, m.prediction_error_norm)
            }),
        )
        .log_y();
    let sigma = Panel::new("excitation", TIME_AXIS, "sigma_min")
        .with(lines.over_time("sigma_min", &recording.estimates, |m| {
            (m.time_ns, m.sigma_min)
        }))
        .log_y();
    vec![parameters, prediction, sigma]
}

/// The loop's wake latency and compute time, us.
fn timing(recording: &Recording, lines: &Lines) -> Vec<Panel> {
    let wake = Panel::new("wake latency", TIME_AXIS, "us").with(lines.over_time(
        "wake latency",
        &recording.timing,
        |m| (m.time_ns, m.wake_latency_ns as f64 * 1e-3),
    ));
    let compute = Panel::new("compute time", TIME_AXIS, "us").with(lines.over_time(
        "wake-up to command sent",
        &recording.timing,
        |m| (m.time_ns, m.compute_ns as f64 * 1e-3),
    ));
    vec![wake, compute]
}

fn save(
    out: &Path,
    name: &str,
    title: &str,
    panels: &[Panel],
    size: (u32, u32),
) -> anyhow::Result<PathBuf> {
    let path = out.join(name);
    plotting::panels(&path, title, panels, 1, size)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// A short text account of the recording: length, samples, events.
pub fn describe(recording: &Recording, path: &Path) -> String {
    use std::fmt::Write as _;
    let mut o = String::new();
    let duration = match (recording.states.first(), recording.states.last()) {
        (Some(a), Some(b)) => b.time_ns.saturating_sub(a.time_ns) as f64 * 1e-9,
        _ => 0.0,
    };
    let _ = writeln!(
        o,
        "{}: {} samples over {:.3} s, {} events{}",
        path.display(),
        recording.states.len(),
        duration,
        recording.events.len(),
        if recording.has_summary {
            ""
        } else {
            " (no summary: the recording was not finished)"
        }
    );
    if let Some(why) = &recording.truncated {
        let _ = writeln!(
            o,
            "  the file ends early ({why}): what follows is what it holds"
        );
    }
    if let Some(dropped) = recording.timing.last().map(|t| t.samples_dropped)
        && dropped > 0
    {
        let _ = writeln!(o, "  {dropped} samples were dropped while recording");
    }
    let t0 = recording.states.first().map_or(0, |s| s.time_ns);
    for e in &recording.events {
        let t = e.time_ns.saturating_sub(t0) as f64 * 1e-9;
        let what = event_kind_text(&e.kind);
        let message = e.message.as_str();
        let _ = writeln!(
            o,
            "  {t:9.3} s  tick {:>8}  {what}{}{}",
            e.tick,
            if message.is_empty() { "" } else { ": " },
            message
        );
    }
    o
}

/// `kind field=value ...` from the event kind's JSON form (stays correct when kinds are
/// added).
fn event_kind_text(kind: &EventKind) -> String {
    let Ok(Value::Object(fields)) = serde_json::to_value(kind) else {
        return format!("{kind:?}");
    };
    let mut text = fields
        .get("kind")
        .and_then(Value::as_str)
        .unwrap_or("event")
        .to_string();
    for (key, value) in fields.iter().filter(|(k, _)| k.as_str() != "kind") {
        let value = value
            .as_str()
            .map_or_else(|| value.to_string(), str::to_string);
        text.push_str(&format!(" {key}={value}"));
    }
    text
}
