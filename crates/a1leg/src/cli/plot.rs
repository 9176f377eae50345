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
    let t0 = first.time_ns;
    let seconds = |time_ns: u64| time_ns.saturating_sub(t0) as f64 * 1e-9;
    let line = |label: &str, pts: Vec<(f64, f64)>| {
        Series::new(label, plotting::decimate(&pts, max_points))
    };
    let time_axis = "t (s)";
    let mut written = Vec::new();

    // Tracking: measured against desired and reference, per joint.
    let tracking: Vec<Panel> = (0..JOINTS)
        .map(|j| {
            let q = recording
                .states
                .iter()
                .map(|m| (seconds(m.time_ns), m.q[j]))
                .collect();
            let q_d = recording
                .commands
                .iter()
                .map(|m| (seconds(m.time_ns), m.q_d[j]))
                .collect();
            let q_r = recording
                .commands
                .iter()
                .map(|m| (seconds(m.time_ns), m.q_r[j]))
                .collect();
            Panel::new(format!("{} position", JOINT_NAMES[j]), time_axis, "rad")
                .with(line("q (measured)", q))
                .with(line("q_d (desired)", q_d).dashed())
                .with(
                    line("q_r (reference)", q_r)
                        .color(plotting::PALETTE[7])
                        .dashed(),
                )
        })
        .collect();
    written.push(save(out, "tracking.png", "Tracking", &tracking, SIZE_3)?);

    // Tracking error q_d - q, joining state and command of the same tick.
    let errors: Vec<Panel> = (0..JOINTS)
        .map(|j| {
            let pts = recording
                .states
                .iter()
                .zip(&recording.commands)
                .filter(|(s, c)| s.tick == c.tick)
                .map(|(s, c)| (seconds(s.time_ns), c.q_d[j] - s.q[j]))
                .collect();
            Panel::new(
                format!("{} tracking error", JOINT_NAMES[j]),
                time_axis,
                "q_d - q (rad)",
            )
            .with(line("q_d - q", pts))
        })
        .collect();
    written.push(save(
        out,
        "tracking_error.png",
        "Tracking error",
        &errors,
        SIZE_3,
    )?);

    // Torque: commanded (after limits), asked for by the controller, estimated by the motor.
    let torque: Vec<Panel> = (0..JOINTS)
        .map(|j| {
            let cmd = recording
                .commands
                .iter()
                .map(|m| (seconds(m.time_ns), m.tau_cmd[j]))
                .collect();
            let raw = recording
                .commands
                .iter()
                .map(|m| (seconds(m.time_ns), m.tau_raw[j]))
                .collect();
            let est = recording
                .states
                .iter()
                .map(|m| (seconds(m.time_ns), m.tau_est[j]))
                .collect();
            Panel::new(format!("{} torque", JOINT_NAMES[j]), time_axis, "N m")
                .with(line("tau_cmd (sent)", cmd))
                .with(line("tau_est (motor)", est))
                .with(
                    line("tau_raw (controller)", raw)
                        .color(plotting::PALETTE[7])
                        .dashed(),
                )
        })
        .collect();
    written.push(save(out, "torque.png", "Joint torque", &torque, SIZE_3)?);

    // Motor temperatures, one panel: derating and the fault act on the hottest.
    let mut heat = Panel::new("motor temperature", time_axis, "deg C");
    for (j, name) in JOINT_NAMES.iter().enumerate() {
        let pts = recording
            .states
            .iter()
            .map(|m| (seconds(m.time_ns), m.temperature[j]))
            .collect();
        heat = heat.with(line(name, pts));
    }
    written.push(save(
        out,
        "temperature.png",
        "Motor temperature",
        std::slice::from_ref(&heat),
        (1400, 500),
    )?);

    // Estimates: the parameters, the prediction error and the excitation.
    let count = recording
        .estimates
        .iter()
        .map(|m| m.estimates.len())
        .max()
        .unwrap_or(0);
    let mut parameters = Panel::new(
        format!("parameter estimates ({count})"),
        time_axis,
        "estimate",
    );
    for i in 0..count {
        let pts = recording
            .estimates
            .iter()
            .filter_map(|m| m.estimates.get(i).map(|v| (seconds(m.time_ns), *v)))
            .collect();
        // Labels only for the first few: a legend of 39 entries hides the plot.
        let label = if i < 8 {
            format!("theta[{i}]")
        } else {
            String::new()
        };
        parameters = parameters.with(line(&label, pts));
    }
    let prediction = Panel::new("momentum prediction error", time_axis, "norm")
        .with(line(
            "|prediction error|",
            recording
                .estimates
                .iter()
                .map(|m| (seconds(m.time_ns), m.prediction_error_norm))
                .collect(),
        ))
        .log_y();
    let sigma = Panel::new("excitation", time_axis, "sigma_min")
        .with(line(
            "sigma_min",
            recording
                .estimates
                .iter()
                .map(|m| (seconds(m.time_ns), m.sigma_min))
                .collect(),
        ))
        .log_y();
    written.push(save(
        out,
        "estimates.png",
        "Estimates",
        &[parameters, prediction, sigma],
        SIZE_3,
    )?);

    // Timing of the loop.
    let wake = Panel::new("wake latency", time_axis, "us").with(line(
        "wake latency",
        recording
            .timing
            .iter()
            .map(|m| (seconds(m.time_ns), m.wake_latency_ns as f64 * 1e-3))
            .collect(),
    ));
    let compute = Panel::new("compute time", time_axis, "us").with(line(
        "wake-up to command sent",
        recording
            .timing
            .iter()
            .map(|m| (seconds(m.time_ns), m.compute_ns as f64 * 1e-3))
            .collect(),
    ));
    written.push(save(
        out,
        "timing.png",
        "Loop timing",
        &[wake, compute],
        (1400, 800),
    )?);
    Ok(written)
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
