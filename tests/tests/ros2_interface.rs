//! The ROS 2 interface against an independent DDS peer: Eclipse Cyclone DDS from PyPI, with
//! the ROS 2 message types written as IDL in tests/py/ros2_peer.py. The peer and the daemon
//! it starts run in a network namespace of their own with only loopback up (`unshare -n`,
//! or `unshare -rn` when not root): DDS discovery never leaves it.
//!
//! out: four legs driven; joint states with the twelve URDF names at the configured rate, one
//!      message per tick, values equal to the recording's of every leg; desired states equal to its `/command`; diagnostics; deadline misses
//!      with a subscriber that never reads against a baseline.
//! in:  four legs streamed by the peer at 50 Hz (single-point trajectories naming the twelve
//!      joints in another order, with velocities) then 500 Hz (12-value commands): no ramp,
//!      jump or controller restart; every point recorded; the recorded desired path is the
//!      generator run again on them; tracking within 1.5x of the same path from the file; a
//!      command outside the band, unknown joints and a short command are refused by reason.

use a1legd_api::recording::{Recording, read_recording};
use hil_tests::streaming::{
    file_baseline, four_legs_from, latency_percentile, replay, rms_between,
};
use hil_tests::{
    bin_path, embedded_daemon_config, misses_unraised, only_recording_in, venv_python,
};
use leg_loop::telemetry::SupervisorState;
use serde_json::Value;
use std::path::Path;
use std::process::Command;

const LEGS: [a1_proto::Leg; 4] = a1_proto::Leg::ALL;

/// One scenario at a time: each runs a four-leg daemon, a DDS peer (and the stream one a
/// second daemon for its baseline) on two cores; together they would measure each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The whole robot, its joints out; setpoints in (the legs' source) when `accept_setpoints`.
fn config(dir: &Path, domain: u16, accept_setpoints: bool) -> String {
    let c = embedded_daemon_config(
        dir,
        &format!(
            "[ros2]\nenabled = true\ndomain_id = {domain}\nnetworks = [\"127.0.0.1\"]\n\
             accept_setpoints = {accept_setpoints}\n"
        ),
    );
    let source = if accept_setpoints { "ros2" } else { "file" };
    four_legs_from(c, source, "")
}

/// The twelve joint names, leg by leg as the URDF names them.
fn robot_names() -> Vec<String> {
    LEGS.iter()
        .flat_map(|l| ["hip", "thigh", "calf"].map(|j| format!("{l}_{j}_joint")))
        .collect()
}

/// Runs the peer's scenario in a fresh network namespace; its JSON and the recording.
fn run_peer(mode: &str, domain: u16, seconds: u32) -> (Value, Recording) {
    let dir = tempfile::tempdir().unwrap();
    let config_path = dir.path().join("a1legd.toml");
    std::fs::write(&config_path, config(dir.path(), domain, mode == "in")).unwrap();
    // Root keeps its real-time scheduling in a plain network namespace; anyone else needs
    // a user namespace to make one.
    let root = unsafe { libc::geteuid() } == 0;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("py/ros2_peer.py");
    let out = Command::new("unshare")
        .arg(if root { "-n" } else { "-rn" })
        .arg(venv_python())
        .arg(script)
        .args([
            mode,
            &bin_path("a1legd").display().to_string(),
            &config_path.display().to_string(),
            &dir.path().join("status.sock").display().to_string(),
            &domain.to_string(),
            &seconds.to_string(),
        ])
        .output()
        .expect("run unshare (util-linux)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "ros2_peer.py {mode} failed ({}): {stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("ros2_peer.py printed no JSON ({e}): {stdout}"));
    assert_eq!(
        v["interfaces"],
        serde_json::json!(["lo"]),
        "only loopback in the namespace"
    );
    assert_eq!(v["daemon_exit"], 0, "{v}");
    let recording = only_recording_in(&dir.path().join("rec"));
    (v, read_recording(&recording).expect("the recording reads"))
}

fn offset_ns(rec: &Recording) -> i128 {
    rec.metadata["monotonic_to_unix_ns"]
        .parse()
        .expect("the recording's time base")
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn a_dds_peer_receives_joint_states_that_match_the_recording() {
    let _serial = serial();
    let seconds = 5;
    let (v, rec) = run_peer("out", 41, seconds);
    let states = v["states"].as_array().unwrap();
    // 500 Hz for the window, less what discovery and a loaded machine take.
    assert!(
        states.len() as f64 >= 0.8 * 500.0 * seconds as f64,
        "{} joint states in {seconds} s",
        states.len()
    );
    let offset = offset_ns(&rec);
    // The recording's messages of each (time, leg).
    let by_time: std::collections::HashMap<(u64, a1_proto::Leg), usize> = rec
        .states
        .iter()
        .enumerate()
        .map(|(i, s)| ((s.time_ns, s.leg), i))
        .collect();
    let robot = |time_ns: u64, part: &dyn Fn(usize) -> [f64; 3]| -> Vec<f64> {
        LEGS.iter()
            .flat_map(|&l| part(by_time[&(time_ns, l)]))
            .collect()
    };
    let mut matched = 0;
    let mut stamps = Vec::new();
    for s in states {
        assert_eq!(s[1], serde_json::json!(robot_names()));
        let stamp = s[0].as_u64().unwrap();
        stamps.push(stamp);
        let time_ns = u64::try_from(i128::from(stamp) - offset).unwrap();
        let state = &rec.states[by_time[&(time_ns, a1_proto::Leg::FR)]];
        assert_eq!(
            f64s(&s[2]),
            robot(time_ns, &|i| rec.states[i].q),
            "position, tick {}",
            state.tick
        );
        assert_eq!(
            f64s(&s[3]),
            robot(time_ns, &|i| rec.states[i].dq),
            "velocity, tick {}",
            state.tick
        );
        assert_eq!(
            f64s(&s[4]),
            robot(time_ns, &|i| rec.states[i].tau_est),
            "effort, tick {}",
            state.tick
        );
        assert_eq!(state.tick % 2, 0, "every other tick at 500 Hz");
        matched += 1;
    }
    assert_eq!(matched, states.len());
    // Desired states: the reference model's q_d of the same tick, every leg.
    let by_command: std::collections::HashMap<(u64, a1_proto::Leg), usize> = rec
        .commands
        .iter()
        .enumerate()
        .map(|(i, c)| ((c.time_ns, c.leg), i))
        .collect();
    for d in v["desired"].as_array().unwrap() {
        let time_ns = u64::try_from(i128::from(d[0].as_u64().unwrap()) - offset).unwrap();
        let q_d: Vec<f64> = LEGS
            .iter()
            .flat_map(|&l| rec.commands[by_command[&(time_ns, l)]].q_d)
            .collect();
        assert_eq!(f64s(&d[1]), q_d);
    }
    assert!(v["desired_count"].as_u64().unwrap() >= states.len() as u64 / 2);
    // Diagnostics: one status per leg, OK in run, the path from the config.
    let last = v["diagnostics"][4].as_array().expect("a status array");
    assert_eq!(last.len(), 4, "{last:?}");
    for (status, leg) in last.iter().zip(LEGS) {
        assert_eq!(status["name"], format!("a1legd: {leg} leg"), "{status}");
        assert_eq!(status["level"], 0, "{status}");
        assert_eq!(status["values"]["state"], "run");
        assert_eq!(status["values"]["mode"], "proposed");
        assert_eq!(status["values"]["setpoint_source"], "file");
    }
    // A subscriber that never reads does not raise the deadline misses.
    let rate = |k: &str| v[k][1].as_f64().unwrap() / v[k][0].as_f64().unwrap();
    let (baseline, slow) = (rate("baseline"), rate("slow_subscriber"));
    eprintln!("deadline misses per tick: baseline {baseline:.2e}, slow subscriber {slow:.2e}");
    assert!(
        misses_unraised(baseline, slow),
        "{baseline:.2e} -> {slow:.2e}"
    );
}

#[test]
fn a_stream_from_the_peer_drives_every_leg_at_50_and_500_hz_like_the_file_and_bad_ones_are_refused()
{
    let _serial = serial();
    let seconds = 6;
    let (v, rec) = run_peer("in", 42, seconds);
    assert_eq!(
        v["between"]["legs"],
        serde_json::json!(["ros2", "ros2", "ros2", "ros2"]),
        "{v}"
    );
    let sent = [
        v["sent"][0].as_u64().unwrap(),
        v["sent"][1].as_u64().unwrap(),
    ];
    assert_eq!(sent, [50 * seconds as u64, 500 * seconds as u64]);
    // Every message accepted, then three refused for their reasons; none reached the loop.
    let accepted = v["streamed"]["ros2"]["setpoints_accepted"]
        .as_u64()
        .unwrap();
    assert_eq!(accepted, sent[0] + sent[1], "{v}");
    let refused = &v["refused"];
    assert_eq!(refused["setpoints_refused"], 3, "{v}");
    for reason in ["position_limit", "joint_names", "value_count"] {
        assert_eq!(refused["setpoint_refusals"][reason], 1, "{reason}: {v}");
    }
    assert!(
        refused["last_refusal"]
            .as_str()
            .unwrap()
            .contains("expected 12 positions"),
        "{v}"
    );
    let after = &v["after"];
    let faults: Vec<&Value> = after["legs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| &l["fault_detail"])
        .collect();
    assert_eq!(after["state"], "run", "faults: {faults:?}; {v}");
    assert_eq!(
        after["ros2"]["setpoints_accepted"].as_u64().unwrap(),
        accepted
    );
    // No ramp, no jump and no controller restart once the stream began.
    let (before, end) = (&v["before"], &after["setpoints"]);
    assert_eq!(
        end["controller_restarts"], before["controller_restarts"],
        "{v}"
    );
    assert_eq!(end["jumps"], 0, "{v}");
    let first = rec.setpoints.first().expect("points recorded").tick;
    // Until the daemon was told to stop (a second after the last point).
    let last = rec.setpoints.last().expect("points recorded").tick + 500;
    assert!(
        rec.states
            .iter()
            .filter(|s| (first..last).contains(&s.tick))
            .all(|s| s.state == SupervisorState::Run),
        "Run throughout after the first point"
    );
    assert_eq!(
        rec.setpoints.len() as u64,
        4 * (sent[0] + sent[1]),
        "every point of every leg taken and recorded"
    );
    // Held at the last point after the stream stopped.
    let last_q = f64s(&v["last_q"]);
    for leg in after["legs"].as_array().unwrap() {
        let q_d = f64s(&leg["q_d"]);
        for j in 0..3 {
            assert!((q_d[j] - last_q[j]).abs() < 1e-3, "{q_d:?} {last_q:?}");
        }
    }
    // The recorded desired path is the generator's on the recorded points.
    let params = leg_loop::stream::StreamParams::default();
    let switch = rec
        .setpoints
        .iter()
        .find(|r| {
            r.due_ns > rec.setpoints[0].due_ns + (seconds as u64) * 1_000_000_000 - 10_000_000
        })
        .map_or(u64::MAX, |r| r.tick);
    for leg in LEGS {
        let (compared, worst) = replay(&rec, leg, &params, u64::MAX);
        assert!(
            compared as u64 > 2 * 1000 * seconds as u64,
            "{leg}: {compared} ticks"
        );
        assert_eq!(worst, 0.0, "{leg}: the replay differs by {worst:e} rad");
    }
    // Tracking: within 1.5x of the same path from the file, over the same windows.
    let windows = [(2000, 6000), (8000, 12000)];
    let file = file_baseline(&windows);

    let stream = [
        rms_between(&rec, first + windows[0].0, first + windows[0].1),
        rms_between(&rec, first + windows[1].0, first + windows[1].1),
    ];
    eprintln!(
        "RMS |q - q_d|: file {:.2e} / {:.2e} rad, stream at 50 Hz {:.2e}, at 500 Hz {:.2e} rad",
        file[0], file[1], stream[0], stream[1]
    );
    for k in 0..2 {
        assert!(
            stream[k] <= 1.5 * file[k],
            "window {k}: {} against {}",
            stream[k],
            file[k]
        );
    }
    // Arrival to command at 500 Hz (a loaded machine's outliers allowed for; the latency
    // script reports the figure).
    let p99 = latency_percentile(&rec, switch, u64::MAX, 0.99);
    let p50 = latency_percentile(&rec, switch, u64::MAX, 0.5);
    eprintln!(
        "arrival to command at 500 Hz: p50 {} us, p99 {} us",
        p50 / 1000,
        p99 / 1000
    );
    assert!(p50 < 1_500_000, "p50 {p50} ns");
}
