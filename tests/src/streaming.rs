//! What the streaming tests read from a daemon's recording: tracking error over a window of
//! ticks, and the leg's stream generator run again on the recorded points, to compare with
//! the recorded desired path.

use crate::{embedded_daemon_config, only_recording_in, spawn_daemon};
use a1_proto::Leg;
use a1legd_api::recording::{Recording, read_recording};
use leg_loop::SupervisorState;
use leg_loop::stream::{JointState3, StreamGenerator, StreamParams, StreamPoint};
use std::collections::HashMap;

/// The daemon configuration's additions for a four-leg streaming run from `source`.
pub fn four_legs_from(config: String, source: &str, extra: &str) -> String {
    let legs = config.replace("leg = \"FR\"", "legs = \"all\"");
    format!("{legs}\n[setpoints]\nsource = \"{source}\"\n{extra}\n")
}

/// The RMS errors of the same path as the streams send (`tests/py/streamed_path.py`) from the
/// configuration's `[trajectory]`, four legs on the embedded emulator, over `windows` of
/// ticks after Run: what a stream is held to.
pub fn file_baseline(windows: &[(u64, u64)]) -> Vec<f64> {
    let dir = std::env::temp_dir().join(format!("a1legd-file-baseline-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a scratch folder");
    let config = dir.join("a1legd.toml");
    let text = four_legs_from(embedded_daemon_config(&dir, ""), "file", "");
    std::fs::write(&config, text).expect("the configuration");
    let last = windows.iter().map(|w| w.1).max().unwrap_or(0);
    let seconds = last / 1000 + 4;
    let mut daemon = spawn_daemon(&config, &["--duration", &seconds.to_string()]);
    let exit = daemon.wait(std::time::Duration::from_secs(seconds + 60));
    assert!(exit.success(), "the file run ended with {exit:?}");
    let rec = read_recording(&only_recording_in(&dir.join("rec"))).expect("the recording");
    let _ = std::fs::remove_dir_all(&dir);
    let run = run_tick(&rec);
    windows
        .iter()
        .map(|&(a, b)| rms_between(&rec, run + a, run + b))
        .collect()
}

/// The first tick at which every leg is in Run.
pub fn run_tick(rec: &Recording) -> u64 {
    rec.legs()
        .iter()
        .map(|&l| {
            rec.states
                .iter()
                .find(|s| s.leg == l && s.state == SupervisorState::Run)
                .map_or(u64::MAX, |s| s.tick)
        })
        .max()
        .expect("a leg recorded")
}

/// RMS of |q - q_d| over every joint of every leg in the ticks `from..to`.
pub fn rms_between(rec: &Recording, from: u64, to: u64) -> f64 {
    let desired: HashMap<(u64, Leg), [f64; 3]> = rec
        .commands
        .iter()
        .filter(|c| (from..to).contains(&c.tick))
        .map(|c| ((c.tick, c.leg), c.q_d))
        .collect();
    let (mut sum, mut n) = (0.0, 0usize);
    for s in rec.states.iter().filter(|s| (from..to).contains(&s.tick)) {
        if let Some(q_d) = desired.get(&(s.tick, s.leg)) {
            for (q, q_d) in s.q.iter().zip(q_d) {
                sum += (q - q_d).powi(2);
                n += 1;
            }
        }
    }
    assert!(n > 0, "no ticks recorded in {from}..{to}");
    (sum / n as f64).sqrt()
}

/// Leg `leg`'s generator run again from its first Run tick: restarted there on the recorded
/// measured state, offered each recorded point in the tick that took it, stepped at each
/// tick's wake-up. Returns the ticks compared up to `to` and the largest difference from the
/// recorded desired path (q_d, dq_d) and raw path (q_r).
pub fn replay(rec: &Recording, leg: Leg, params: &StreamParams, to: u64) -> (usize, f64) {
    let wake: HashMap<u64, u64> = rec
        .timing
        .iter()
        .map(|t| (t.tick, t.time_ns + t.wake_latency_ns))
        .collect();
    let commands: HashMap<u64, &a1legd_api::recording::channels::CommandMessage> = rec
        .commands
        .iter()
        .filter(|c| c.leg == leg)
        .map(|c| (c.tick, c))
        .collect();
    let states: Vec<_> = rec.states.iter().filter(|s| s.leg == leg).collect();
    let start = states
        .iter()
        .position(|s| s.state == SupervisorState::Run)
        .expect("the leg reached Run");
    let mut points = rec.setpoints.iter().filter(|r| r.leg == leg).peekable();
    let mut g = StreamGenerator::default();
    let (mut compared, mut worst) = (0, 0.0f64);
    for (k, s) in states[start..].iter().enumerate() {
        if s.tick >= to || s.state != SupervisorState::Run {
            break;
        }
        let now = wake[&s.tick];
        while let Some(r) = points.next_if(|r| r.tick <= s.tick) {
            if r.tick == s.tick {
                let p = StreamPoint {
                    due_ns: r.due_ns,
                    q: r.q,
                    dq: r.dq,
                    ddq: r.ddq,
                    ..StreamPoint::default()
                };
                g.offer(p, r.arrival_ns, now, params, [0.0; 3]);
            }
        }
        if k == 0 {
            let measured = JointState3 {
                q: s.q,
                dq: s.dq_est,
                ddq: [0.0; 3],
            };
            g.restart(measured, now, params);
        }
        let d = g.step(now, params);
        let c = commands[&s.tick];
        let target = g.target();
        let pairs = [(&d.q, &c.q_d), (&d.dq, &c.dq_d), (&target, &c.q_r)];
        for (mine, recorded) in pairs {
            for (a, b) in mine.iter().zip(recorded) {
                worst = worst.max((a - b).abs());
            }
        }
        compared += 1;
    }
    (compared, worst)
}

/// The percentile `p` (0..1) of the recorded points' arrival-to-command latencies of ticks
/// `from..to`, ns.
pub fn latency_percentile(rec: &Recording, from: u64, to: u64, p: f64) -> u64 {
    let mut l: Vec<u64> = rec
        .setpoints
        .iter()
        .filter(|r| r.leg == Leg::FR && (from..to).contains(&r.tick))
        .map(|r| r.latency_ns)
        .collect();
    assert!(!l.is_empty(), "no points in {from}..{to}");
    l.sort_unstable();
    l[((l.len() - 1) as f64 * p).round() as usize]
}
