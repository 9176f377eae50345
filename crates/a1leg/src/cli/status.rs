//! `a1leg status`: asks the daemon for its status over the status socket, or sends it a
//! re-arm, a source switch or an e-stop (the e-stop over the e-stop socket, as `a1leg estop`
//! does).

use a1legd_api::recording::RecorderCounters;
use a1legd_api::status::{self, Request, Response};
use a1legd_api::status::{
    EstimatesSummary, LegSnapshot, LiveCounters, Ros2Counters, RtStatus, StatusSnapshot,
};
use anyhow::{Context, bail};
use leg_loop::telemetry::{FaultReason, Percentiles, SupervisorState, TimingSummary};
use std::fmt::Write as _;
use std::path::PathBuf;

/// The daemon's status socket when it runs under systemd (`RuntimeDirectory=a1legd`).
pub use a1legd_api::status::DEFAULT_SOCKET;

/// Arguments of `a1leg status`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Status socket of the daemon.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_SOCKET)]
    pub socket: PathBuf,
    /// Re-arm after a fault (the leg ramps back to the trajectory).
    #[arg(long, conflicts_with_all = ["estop", "source"])]
    pub rearm: bool,
    /// Switch what drives the path: file (the configuration's trajectory), ros2 or local
    /// (setpoint streams). A stream continues from where the path is; the file ramps.
    #[arg(long, value_name = "SOURCE", conflicts_with = "estop", value_parser = parse_source)]
    pub source: Option<leg_loop::names::PathSource>,
    /// With --source: only this leg (FR, FL, RR, RL); default every driven leg.
    #[arg(long, value_name = "LEG", requires = "source")]
    pub leg: Option<a1_proto::Leg>,
    /// E-stop now: latch a fault (joint damping) with this reason.
    #[arg(long, value_name = "REASON")]
    pub estop: Option<String>,
    /// Print the daemon's raw JSON answer instead of the summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    if let Some(reason) = &args.estop {
        // Over the e-stop socket, which no other client can delay (`a1leg estop`).
        let sent = super::estop::send(&args.socket, reason)?;
        if args.json {
            println!("{}", serde_json::to_string(&sent.response)?);
        } else {
            println!("e-stop sent to the daemon on {}", sent.socket.display());
            print_state_after_command(args);
        }
        return Ok(());
    }
    let request = if args.rearm {
        Request::Rearm
    } else if let Some(source) = args.source {
        Request::Source {
            source,
            leg: args.leg,
        }
    } else {
        Request::Status
    };
    if args.json {
        let line = status::request_raw(&args.socket, &request)?;
        print!("{line}");
        let response: Response = serde_json::from_str(&line)
            .with_context(|| format!("the daemon's answer is not a valid response: {line}"))?;
        if !response.ok {
            bail!("{}", response.error.unwrap_or_default());
        }
        return Ok(());
    }
    let response = status::request(&args.socket, &request)?;
    if !response.ok {
        bail!(
            "the daemon refused the request: {}",
            response.error.unwrap_or_else(|| "no reason given".into())
        );
    }
    match request {
        Request::Status => {
            let snapshot = response
                .status
                .context("the daemon answered without a status")?;
            print!(
                "{}{}",
                format_summary(
                    &snapshot,
                    response.recorder.as_ref(),
                    response.live.as_ref()
                ),
                format_ros2(&snapshot, response.ros2.as_ref())
            );
            if let Some(l) = &response.local_setpoints {
                print!("{}", format_local(l));
            }
        }
        Request::Rearm => {
            println!("re-arm sent to the daemon on {}", args.socket.display());
            print_state_after_command(args);
        }
        Request::Source { source, leg } => {
            let which = leg.map_or("every driven leg".to_string(), |l| format!("leg {l}"));
            println!(
                "source {source} for {which} sent to the daemon on {}",
                args.socket.display()
            );
            print_state_after_command(args);
        }
        // Sent above, over the e-stop socket.
        Request::Estop { .. } => {}
    }
    Ok(())
}

/// The RT loop applies commands at its next tick; show the state shortly after.
fn print_state_after_command(args: &Args) {
    std::thread::sleep(std::time::Duration::from_millis(50));
    if let Ok(Response {
        status: Some(s), ..
    }) = status::request(&args.socket, &Request::Status)
    {
        println!("state: {}", state_text(&s));
        let sources: Vec<String> = s
            .legs
            .iter()
            .map(|l| format!("{} {}", l.leg, l.source))
            .collect();
        println!("paths: {}", sources.join(", "));
        if let Some(e) = &s.config_error {
            println!("last refusal: {e}");
        }
    }
}

fn parse_source(text: &str) -> Result<leg_loop::names::PathSource, String> {
    leg_loop::names::PathSource::from_name(text).ok_or_else(|| {
        let names: Vec<&str> = leg_loop::names::PathSource::names().collect();
        format!("expected one of {}", names.join(", "))
    })
}

fn state_text(s: &StatusSnapshot) -> String {
    if s.state == SupervisorState::Fault || s.fault_reason != FaultReason::None {
        let mut t = format!("{} ({})", s.state.as_str(), s.fault_reason.as_str());
        let detail = s.first_leg().map_or("", |l| l.fault_detail.as_str());
        if !detail.is_empty() {
            let _ = write!(t, ": {detail}");
        }
        t
    } else {
        s.state.as_str().to_string()
    }
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

fn percentiles(p: &Percentiles) -> String {
    format!(
        "p50 {} / p99 {} / p99.9 {} / max {} us (n={})",
        us(p.p50_ns),
        us(p.p99_ns),
        us(p.p999_ns),
        us(p.max_ns),
        p.count
    )
}

fn joints(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:+.3}")).collect();
    format!("[{}]", parts.join(", "))
}

/// The human-readable status, one topic per line.
pub fn format_summary(
    s: &StatusSnapshot,
    recorder: Option<&RecorderCounters>,
    live: Option<&LiveCounters>,
) -> String {
    let mut o = String::new();
    write_state_and_config(&mut o, s);
    write_realtime(&mut o, &s.rt);
    write_timing(&mut o, &s.timing);
    write_loop_counters(&mut o, s);
    if let Some(first) = s.first_leg() {
        write_joints_and_motors(&mut o, first);
    }
    if s.legs.len() > 1 {
        // Several legs: the lines above are the first one's; one line each here.
        write_legs(&mut o, &s.legs);
    }
    if let Some(first) = s.first_leg() {
        write_estimates(&mut o, &first.estimates);
    }
    write_recorder(&mut o, recorder);
    if let Some(l) = live {
        write_live_view(&mut o, l);
    }
    o
}

/// The state, the controller and its configuration, the connection.
fn write_state_and_config(o: &mut String, s: &StatusSnapshot) {
    let _ = writeln!(o, "state:        {}", state_text(s));
    let _ = writeln!(
        o,
        "controller:   {} (config generation {}{})",
        s.first_leg().map_or("-", |l| l.controller_mode.name()),
        s.config_generation,
        if s.config_path.is_empty() {
            String::new()
        } else {
            format!(", {}", s.config_path)
        }
    );
    if let Some(e) = &s.config_error {
        let _ = writeln!(o, "config error: last reload refused: {e}");
    }
    let _ = writeln!(
        o,
        "connected:    {} (uptime {:.1} s, heartbeat {})",
        if s.connected {
            "yes"
        } else {
            "no valid state yet"
        },
        s.uptime_s,
        s.heartbeat
    );
}

/// The real-time line and a line for each reason it is degraded.
fn write_realtime(o: &mut String, rt: &RtStatus) {
    let _ = writeln!(
        o,
        "real-time:    {} — {}",
        if rt.realtime { "yes" } else { "DEGRADED" },
        realtime_details(rt)
    );
    for reason in rt.degraded_reasons.iter().filter(|r| !r.is_empty()) {
        let _ = writeln!(o, "              degraded: {reason}");
    }
}

/// Scheduling, pinning, memory locking, timer slack and page faults of the loop thread.
fn realtime_details(rt: &RtStatus) -> String {
    let mut text = if rt.sched_fifo {
        format!("SCHED_FIFO priority {}", rt.priority)
    } else {
        "not SCHED_FIFO".to_string()
    };
    match rt.cpu {
        Some(cpu) if rt.pinned => {
            let _ = write!(text, ", pinned to CPU {cpu}");
        }
        Some(cpu) => {
            let _ = write!(text, ", NOT pinned (wanted CPU {cpu})");
        }
        None => text.push_str(", not pinned"),
    }
    text.push_str(if rt.memory_locked {
        ", memory locked"
    } else {
        ", memory NOT locked"
    });
    if rt.timer_slack_1ns {
        text.push_str(", timer slack 1 ns");
    }
    if let Some(n) = rt.page_faults {
        let _ = write!(text, ", {n} page faults in the loop");
    }
    text
}

fn write_timing(o: &mut String, t: &TimingSummary) {
    let _ = writeln!(o, "wake latency: {}", percentiles(&t.wake_latency));
    let _ = writeln!(o, "compute:      {}", percentiles(&t.compute));
    let _ = writeln!(o, "state to cmd: {}", percentiles(&t.state_to_command));
    let _ = writeln!(
        o,
        "deadlines:    {} missed, {} skipped",
        t.deadline_misses, t.skipped_deadlines
    );
}

/// The loop's ticks, the states it did not use, and the wire protocol's counters.
fn write_loop_counters(o: &mut String, s: &StatusSnapshot) {
    let l = &s.loop_counters;
    let _ = writeln!(
        o,
        "loop:         {} ticks, {} without fresh state, {} torque-limited, dropped {} samples / {} events",
        l.ticks, l.stale_ticks, l.limited_ticks, l.samples_dropped, l.events_dropped
    );
    let implausible: Vec<String> = l
        .implausible_states
        .iter()
        .map(|(reason, n)| format!("{n} {reason}"))
        .collect();
    let _ = writeln!(
        o,
        "states:       age {:.1} ms, {} late, {} tick jumps, implausible: {}",
        l.state_age_ms,
        l.late_states,
        l.tick_jumps,
        if implausible.is_empty() {
            "none".to_string()
        } else {
            implausible.join(", ")
        }
    );
    let p = &s.protocol;
    let _ = writeln!(
        o,
        "protocol:     sent {} ({} errors), received {} valid, {} invalid, {} foreign, {} \
         superseded",
        p.sent, p.send_errors, p.received_valid, p.received_invalid, p.foreign_source, p.superseded
    );
}

/// The first leg's joints, motor temperatures and torque derating.
fn write_joints_and_motors(o: &mut String, s: &LegSnapshot) {
    let _ = writeln!(
        o,
        "joints:       q {}  q_d {}  tau {}",
        joints(&s.q),
        joints(&s.q_d),
        joints(&s.tau_cmd)
    );
    let derating = if s.torque_derating < 1.0 {
        format!(
            "  torque limit derated to {:.0} %",
            100.0 * s.torque_derating
        )
    } else {
        String::new()
    };
    let _ = writeln!(
        o,
        "motors:       {:.0} / {:.0} / {:.0} deg C{derating}",
        s.temperature[0], s.temperature[1], s.temperature[2]
    );
}

/// One line per driven leg.
fn write_legs(o: &mut String, legs: &[LegSnapshot]) {
    for l in legs {
        let fault = if l.fault_detail.is_empty() {
            String::new()
        } else {
            format!("  fault {}", l.fault_detail)
        };
        let _ = writeln!(
            o,
            "leg {}:       {:<10} {:<12} |q-q_d| {:.4} rad  tau {}  motors {:.0} / {:.0} / {:.0} deg C{fault}",
            l.leg,
            l.state.as_str(),
            l.controller_mode.name(),
            l.tracking_error,
            joints(&l.tau_cmd),
            l.temperature[0],
            l.temperature[1],
            l.temperature[2],
        );
    }
}

/// The count of parameters, the first six estimates, the prediction error and excitation.
fn write_estimates(o: &mut String, e: &EstimatesSummary) {
    let shown: Vec<String> = e
        .leading
        .iter()
        .take(6)
        .map(|x| format!("{x:.4}"))
        .collect();
    let _ = writeln!(
        o,
        "estimates:    {} parameters [{}{}], prediction error {:.3e}, sigma_min {:.3e}",
        e.count,
        shown.join(", "),
        if e.leading.len() > shown.len() {
            ", ..."
        } else {
            ""
        },
        e.prediction_error_norm,
        e.sigma_min
    );
}

fn write_recorder(o: &mut String, recorder: Option<&RecorderCounters>) {
    let Some(r) = recorder else {
        let _ = writeln!(o, "recording:    (no recorder)");
        return;
    };
    let file = r.path.as_deref().unwrap_or("(not recording)");
    let _ = writeln!(
        o,
        "recording:    {} — {} samples, {} events, {:.1} MiB{}{}",
        file,
        r.samples_written,
        r.events_written,
        r.bytes_written as f64 / (1024.0 * 1024.0),
        if r.samples_dropped > 0 {
            format!(", {} samples dropped", r.samples_dropped)
        } else {
            String::new()
        },
        r.error
            .as_ref()
            .map(|e| format!(", STOPPED: {e}"))
            .unwrap_or_default()
    );
}

fn write_live_view(o: &mut String, l: &LiveCounters) {
    let _ = writeln!(
        o,
        "live view:    {} — {} client{}{}",
        l.url,
        l.clients,
        if l.clients == 1 { "" } else { "s" },
        if l.dropped > 0 {
            format!(", {} items dropped", l.dropped)
        } else {
            String::new()
        }
    );
}

/// What drives each leg's path and what the streams did, and the ROS 2 interface's counters
/// when it runs.
pub fn format_ros2(s: &StatusSnapshot, ros2: Option<&Ros2Counters>) -> String {
    let mut o = String::new();
    if s.legs.iter().any(|l| l.source.is_stream()) {
        let sources: Vec<String> = s
            .legs
            .iter()
            .map(|l| format!("{} {}", l.leg, l.source))
            .collect();
        let c = &s.loop_counters.setpoints;
        let _ = writeln!(
            o,
            "paths:        {}; {} points taken, {} jumps, {} silences{}",
            sources.join(", "),
            c.taken,
            c.jumps,
            c.timeouts,
            counts_by_reason(&c.refused, ", refused: ", "")
        );
        let _ = writeln!(
            o,
            "setpoint to cmd: {}",
            percentiles(&s.timing.setpoint_to_command)
        );
    }
    if let Some(r) = ros2 {
        let _ = writeln!(
            o,
            "ros2:         domain {} — {} published{}, setpoints {} accepted, {} refused{}",
            r.domain_id,
            r.published,
            if r.write_refused > 0 {
                format!(" ({} refused by a full writer)", r.write_refused)
            } else {
                String::new()
            },
            r.setpoints_accepted,
            r.setpoints_refused,
            last_refusal(r.last_refusal.as_deref())
        );
    }
    o
}

/// The local setpoint socket's counters.
pub fn format_local(l: &a1legd_api::status::SetpointSocketCounters) -> String {
    format!(
        "local:        {} datagrams, {} accepted, {} refused{}, {} sequence gaps, {} ring full{}\n",
        l.received,
        l.accepted,
        l.refused,
        counts_by_reason(&l.by_reason, " (", ")"),
        l.sequence_gaps,
        l.ring_full,
        last_refusal(l.last_refusal.as_deref())
    )
}

/// "N reason, M reason" between `before` and `after`, or nothing when there are no counts.
fn counts_by_reason(
    counts: &std::collections::BTreeMap<String, u64>,
    before: &str,
    after: &str,
) -> String {
    if counts.is_empty() {
        return String::new();
    }
    let parts: Vec<String> = counts.iter().map(|(r, n)| format!("{n} {r}")).collect();
    format!("{before}{}{after}", parts.join(", "))
}

/// " (last: WHY)" after a count of refusals, when one was refused.
fn last_refusal(why: Option<&str>) -> String {
    why.map(|e| format!(" (last: {e})")).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use a1legd_api::status::LegSnapshot;
    use leg_loop::LegStatus;
    use leg_loop::names::PathSource;
    use leg_loop::telemetry::ControllerMode;

    #[test]
    fn summary_names_state_fault_mode_and_degraded_rt() {
        let mut leg = LegSnapshot::of(&LegStatus::new(a1_proto::Leg::FR, ControllerMode::Hold));
        leg.fault_detail = "no state for 25 ms".into();
        let mut s = StatusSnapshot {
            state: SupervisorState::Fault,
            fault_reason: FaultReason::StateTimeout,
            legs: vec![leg],
            config_generation: 4,
            config_error: Some("bad key".into()),
            ..StatusSnapshot::default()
        };
        s.rt.degraded_reasons = vec!["SCHED_FIFO refused: EPERM".into()];
        s.timing.wake_latency.p999_ns = 42_000;
        let text = format_summary(&s, None, None);
        assert!(
            text.contains("fault (state_timeout): no state for 25 ms"),
            "{text}"
        );
        assert!(text.contains("hold (config generation 4"), "{text}");
        assert!(text.contains("last reload refused: bad key"), "{text}");
        assert!(text.contains("DEGRADED"), "{text}");
        assert!(text.contains("SCHED_FIFO refused: EPERM"), "{text}");
        assert!(text.contains("p99.9 42.0"), "{text}");
    }

    #[test]
    fn summary_shows_each_leg_when_several_are_driven() {
        use a1legd_api::status::EstimatesSummary;
        let leg = |leg: a1_proto::Leg, state, fault_detail: &str| LegSnapshot {
            leg,
            state,
            fault_reason: FaultReason::None,
            fault_detail: fault_detail.into(),
            controller_mode: ControllerMode::Proposed,
            source: PathSource::File,
            q: [0.0; 3],
            q_d: [0.0; 3],
            tau_cmd: [1.5, -2.0, 0.25],
            temperature: [31.0, 32.0, 33.0],
            torque_derating: 1.0,
            tracking_error: 0.0123,
            estimates: EstimatesSummary::default(),
        };
        let s = StatusSnapshot {
            legs: vec![
                leg(a1_proto::Leg::FR, SupervisorState::Fault, "other_leg"),
                leg(
                    a1_proto::Leg::RL,
                    SupervisorState::Fault,
                    "position_band on joint 2",
                ),
            ],
            ..StatusSnapshot::default()
        };
        let text = format_summary(&s, None, None);
        assert!(text.contains("leg FR:"), "{text}");
        assert!(text.contains("fault position_band on joint 2"), "{text}");
        assert!(text.contains("|q-q_d| 0.0123 rad"), "{text}");
        assert!(text.contains("31 / 32 / 33 deg C"), "{text}");
        // One leg: no per-leg block (the lines above are that leg's).
        let one = StatusSnapshot {
            legs: vec![leg(a1_proto::Leg::FR, SupervisorState::Run, "")],
            ..StatusSnapshot::default()
        };
        assert!(!format_summary(&one, None, None).contains("leg FR:"));
    }

    #[test]
    fn summary_says_when_ros2_setpoints_drive_the_path() {
        let mut leg = LegSnapshot::of(&LegStatus::new(a1_proto::Leg::FR, ControllerMode::Proposed));
        leg.source = PathSource::Ros2;
        let mut s = StatusSnapshot {
            legs: vec![leg],
            ..StatusSnapshot::default()
        };
        s.loop_counters.setpoints.taken = 250;
        s.loop_counters
            .setpoints
            .refused
            .insert("not_the_source".into(), 3);
        let r = Ros2Counters {
            domain_id: 3,
            published: 900,
            setpoints_accepted: 2,
            setpoints_refused: 1,
            last_refusal: Some("joint_names [\"hip\"]".into()),
            ..Ros2Counters::default()
        };
        let text = format_ros2(&s, Some(&r));
        assert!(
            text.contains("paths:        FR ros2; 250 points taken, 0 jumps, 0 silences, refused: 3 not_the_source"),
            "{text}"
        );
        assert!(text.contains("setpoint to cmd:"), "{text}");
        assert!(
            text.contains(
                "domain 3 — 900 published, setpoints 2 accepted, 1 refused (last: joint_names"
            ),
            "{text}"
        );
        s.legs[0].source = PathSource::File;
        assert_eq!(format_ros2(&s, None), "");
    }

    #[test]
    fn summary_shows_the_live_view_and_what_it_dropped() {
        let l = LiveCounters {
            url: "ws://127.0.0.1:8765".into(),
            clients: 1,
            dropped: 12,
        };
        let text = format_summary(&StatusSnapshot::default(), None, Some(&l));
        assert!(
            text.contains("live view:    ws://127.0.0.1:8765 — 1 client, 12 items dropped"),
            "{text}"
        );
        assert!(!format_summary(&StatusSnapshot::default(), None, None).contains("live view"));
    }

    #[test]
    fn summary_shows_recorder_counters() {
        let r = RecorderCounters {
            recording: true,
            path: Some("/var/lib/a1legd/recordings/a1legd-x.mcap".into()),
            samples_written: 5000,
            samples_dropped: 7,
            bytes_written: 3 * 1024 * 1024,
            ..RecorderCounters::default()
        };
        let text = format_summary(&StatusSnapshot::default(), Some(&r), None);
        assert!(text.contains("a1legd-x.mcap — 5000 samples"), "{text}");
        assert!(text.contains("3.0 MiB, 7 samples dropped"), "{text}");
    }
}
