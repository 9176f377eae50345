//! The setpoint stream without ROS: the repository's Python client (`clients/python`) streams
//! the twelve joints to a real daemon's local socket (four legs, embedded emulator), at 50 Hz
//! positions only, then at 500 Hz with velocities, continuing the same path. No ramp, jump or
//! controller restart once the stream began; every point recorded; the recorded desired path
//! is the generator run again on the recorded points; tracking within 1.5x of the same path
//! from the file; after the stream stops the legs hold its last point.

use hil_tests::streaming::{
    file_baseline, four_legs_from, latency_percentile, replay, rms_between,
};
use hil_tests::{
    embedded_daemon_config, only_recording_in, spawn_daemon, status, venv_python, wait_status,
};
use leg_loop::SupervisorState;
use leg_loop::stream::StreamParams;
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const LONG: Duration = Duration::from_secs(60);

/// The client streams the path in `segments` (`HZ:SECONDS[:v]`), one after the other; its
/// JSON.
fn stream(socket: &Path, segments: &[&str]) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("py/stream_client.py");
    let out = Command::new(venv_python())
        .arg(script)
        .arg(socket)
        .args(segments)
        .output()
        .expect("run the stream client");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "stream_client.py failed ({}): {stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("no JSON ({e}): {stdout}"))
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn a_python_client_streams_every_leg_at_50_and_500_hz_like_the_file_path() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("a1legd.toml");
    let text = four_legs_from(
        embedded_daemon_config(dir.path(), ""),
        "local",
        "local = true",
    );
    std::fs::write(&config, text).unwrap();
    let sock = dir.path().join("status.sock");
    let setpoints = dir.path().join("setpoints.sock");
    let mut daemon = spawn_daemon(&config, &[]);
    let before = wait_status(&sock, LONG, "Run on every leg", |s| {
        s["legs"].as_array().is_some_and(|l| {
            l.len() == 4
                && l.iter()
                    .all(|l| l["state"] == "run" && l["source"] == "local")
        })
    });
    let seconds = 6;
    let plan = [format!("50:{seconds}"), format!("500:{seconds}:v")];
    let streamed_out = stream(&setpoints, &[&plan[0], &plan[1]]);
    std::thread::sleep(Duration::from_millis(1000));
    let after = status(&sock).expect("status");
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(LONG).success());
    let rec = a1legd_api::recording::read_recording(&only_recording_in(&dir.path().join("rec")))
        .expect("the recording");

    let sent = [
        streamed_out["sent"][0].as_u64().unwrap(),
        streamed_out["sent"][1].as_u64().unwrap(),
    ];
    assert_eq!(sent, [50 * seconds as u64, 500 * seconds as u64]);
    let c = &after["loop_counters"]["setpoints"];
    assert_eq!(c["taken"].as_u64().unwrap(), 4 * (sent[0] + sent[1]), "{c}");
    assert_eq!(c["jumps"], 0, "{c}");
    assert_eq!(
        c["controller_restarts"], before["loop_counters"]["setpoints"]["controller_restarts"],
        "no filter restart"
    );
    let first = rec.setpoints.first().expect("points recorded").tick;
    // Until the daemon was told to stop (a second after the last point).
    let last = rec.setpoints.last().expect("points recorded").tick + 500;
    let left_run = rec
        .states
        .iter()
        .filter(|s| (first..last).contains(&s.tick))
        .find(|s| s.state != SupervisorState::Run);
    assert!(
        left_run.is_none(),
        "Run throughout after the first point; left it: {:?}",
        left_run.map(|s| (s.tick, s.leg, s.state, s.fault, s.state_age_ms))
    );
    assert_eq!(rec.setpoints.len() as u64, 4 * (sent[0] + sent[1]));
    // Held at the last point.
    let last_q = f64s(&streamed_out["last_q"]);
    for leg in after["legs"].as_array().unwrap() {
        let q_d = f64s(&leg["q_d"]);
        for j in 0..3 {
            assert!((q_d[j] - last_q[j]).abs() < 1e-3, "{q_d:?} {last_q:?}");
        }
    }
    for leg in a1_proto::Leg::ALL {
        let (compared, worst) = replay(&rec, leg, &StreamParams::default(), u64::MAX);
        assert!(
            compared as u64 > 2 * 1000 * seconds as u64,
            "{leg}: {compared} ticks"
        );
        assert_eq!(worst, 0.0, "{leg}: the replay differs by {worst:e} rad");
    }
    let windows = [(2000, 6000), (8000, 12000)];
    let file = file_baseline(&windows);
    let streamed: Vec<f64> = windows
        .iter()
        .map(|&(a, b)| rms_between(&rec, first + a, first + b))
        .collect();
    eprintln!(
        "RMS |q - q_d|: file {:.2e} / {:.2e} rad, stream at 50 Hz {:.2e}, at 500 Hz {:.2e} rad",
        file[0], file[1], streamed[0], streamed[1]
    );
    for k in 0..2 {
        assert!(
            streamed[k] <= 1.5 * file[k],
            "window {k}: {} against {}",
            streamed[k],
            file[k]
        );
    }
    let fast_from = first + 1000 * seconds as u64 + 500;
    let p50 = latency_percentile(&rec, fast_from, u64::MAX, 0.5);
    let p99 = latency_percentile(&rec, fast_from, u64::MAX, 0.99);
    eprintln!(
        "arrival to command at 500 Hz: p50 {} us, p99 {} us",
        p50 / 1000,
        p99 / 1000
    );
    assert!(p50 < 1_500_000, "p50 {p50} ns");
}
