//! The ROS 2 interface against an independent DDS peer: Eclipse Cyclone DDS from PyPI, with
//! the ROS 2 message types written as IDL in tests/py/ros2_peer.py. The peer and the daemon
//! it starts run in a network namespace of their own with only loopback up (`unshare -n`,
//! or `unshare -rn` when not root): DDS discovery never leaves it.
//!
//! out: four legs driven; joint states with the twelve URDF names at the configured rate, one
//!      message per tick, values equal to the recording's of every leg; desired states equal to its `/command`; diagnostics; deadline misses
//!      with a subscriber that never reads against a baseline.
//! in:  (one leg) a trajectory within the limits is followed (the recording's raw path after the
//!      transition is the spline through its points); one outside the band, one with unknown
//!      joints and a short command are refused, counted, and change nothing.

use a1legd_api::recording::{Recording, read_recording};
use adaptive::spline::{PathEnd, SplinePath};
use hil_tests::{
    bin_path, embedded_daemon_config, misses_unraised, only_recording_in, venv_python,
};
use leg_loop::telemetry::{EventKind, SupervisorState};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

const LEGS: [a1_proto::Leg; 4] = a1_proto::Leg::ALL;

/// Joints out: the whole robot. Setpoints in: one leg (they drive the first driven leg).
fn config(dir: &Path, domain: u16, accept_setpoints: bool) -> String {
    let c = embedded_daemon_config(
        dir,
        &format!(
            "[ros2]\nenabled = true\ndomain_id = {domain}\nnetworks = [\"127.0.0.1\"]\n\
             accept_setpoints = {accept_setpoints}\n"
        ),
    );
    if accept_setpoints {
        c
    } else {
        c.replace("leg = \"FR\"", "legs = \"all\"")
    }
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
        assert_eq!(status["values"]["setpoint_source"], "config");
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
fn a_trajectory_from_the_peer_is_followed_and_bad_ones_are_refused() {
    let (v, rec) = run_peer("in", 42, 4);
    assert_eq!(v["accepted"]["setpoints_accepted"], 1, "{v}");
    assert_eq!(v["held"]["path_source"], "ros2");
    // Refused: the band, the joint names, the command's length; counted, last one named.
    assert_eq!(v["refused"]["setpoints_refused"], 3, "{v}");
    let last = v["refused"]["last_refusal"].as_str().unwrap();
    assert!(last.contains("commands: 2 values"), "{last}");
    assert_eq!(v["after"]["ros2"]["setpoints_accepted"], 1);
    assert_eq!(v["after"]["state"], "run");

    // The recording: after the hand-over the loop ramps to the path's start, then its raw
    // path is the spline through the peer's points, faded in as every path is, then held.
    let points: Vec<(f64, [f64; 3])> = v["trajectory"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let q = f64s(&p[1]);
            (p[0].as_f64().unwrap(), [q[0], q[1], q[2]])
        })
        .collect();
    let times: Vec<f64> = points.iter().map(|p| p.0).collect();
    let positions: Vec<[f64; 3]> = points.iter().map(|p| p.1).collect();
    let spline = SplinePath::from_points(&times, &positions, PathEnd::Hold).unwrap();
    let generation = rec
        .events
        .iter()
        .find_map(|e| match e.kind {
            EventKind::ConfigApplied { generation, .. } if generation > 1 => Some(generation),
            _ => None,
        })
        .expect("the setpoint's configuration was applied");
    let run_tick = rec
        .events
        .iter()
        .filter(|e| {
            matches!(
                e.kind,
                EventKind::StateChange {
                    to: SupervisorState::Run,
                    ..
                }
            )
        })
        .map(|e| e.tick)
        .find(|&t| {
            rec.states
                .iter()
                .any(|s| s.tick == t && s.config_generation == generation)
        })
        .expect("run again on the new path");
    let fade_in = 0.2;
    let mut compared = 0;
    let mut worst: f64 = 0.0;
    for c in rec.commands.iter().filter(|c| c.tick >= run_tick) {
        let t = (c.tick - run_tick) as f64 * 1e-3;
        if t > 3.0 {
            break;
        }
        let expected = spline_faded(&spline, t, fade_in);
        for (got, want) in c.q_r.iter().zip(expected) {
            worst = worst.max((got - want).abs());
        }
        compared += 1;
    }
    assert!(compared > 2500, "{compared} ticks on the path");
    assert!(
        worst < 1e-9,
        "the raw path leaves the spline by {worst:e} rad"
    );
    // Held at the last point until the daemon stops, the refused setpoints changing nothing.
    let last_run = rec
        .states
        .iter()
        .rev()
        .find(|s| s.state == SupervisorState::Run)
        .unwrap();
    assert_eq!(
        last_run.config_generation, generation,
        "no hand-over after the refusals"
    );
    let end = rec
        .commands
        .iter()
        .find(|c| c.tick == last_run.tick)
        .unwrap();
    for (got, want) in end.q_r.iter().zip(positions[2]) {
        assert!(
            (got - want).abs() < 1e-12,
            "held {:?}, last point {:?}",
            end.q_r,
            positions[2]
        );
    }
}

fn spline_faded(spline: &SplinePath, t: f64, fade_in: f64) -> [f64; 3] {
    let p = adaptive::reference::faded_in(t, fade_in, |tau| spline.at(tau));
    [p.q[0], p.q[1], p.q[2]]
}
