//! The recorder writes MCAP that independent readers accept: synthetic samples and events go
//! through the real `Recorder` thread, the file is read back with the `mcap` package from
//! PyPI (tests/py/read_recording.py, in the project's venv) and with the Rust reader.

use a1legd::recorder::{Recorder, RecorderConfig};
use a1legd_api::recording::read_recording;
use a1legd_api::recording::robot_view::RobotView;
use leg_dynamics::{Leg, LegModel};
use leg_loop::telemetry::{
    self, ControllerMode, Event, EventKind, FaultReason, Sample, SupervisorState,
};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::repo_root;

const T0_NS: u64 = 5_000_000_000;
const TICK_NS: u64 = 1_000_000;

/// The venv's Python (A1_VENV, else <root>/.venv); a clear failure when it is missing.
fn venv_python() -> PathBuf {
    let venv = std::env::var_os("A1_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".venv"));
    let python = venv.join("bin/python");
    assert!(
        python.exists(),
        "no Python venv at {} (set A1_VENV or run scripts/setup-venv): the recording test \
         reads the MCAP file with the PyPI `mcap` package",
        venv.display()
    );
    python
}

fn q_of(k: u64, j: usize) -> f64 {
    let t = k as f64 * 1e-3;
    0.1 * (j as f64 + 1.0) * (std::f64::consts::TAU * 0.5 * t + j as f64).sin()
}

/// A deterministic sample for tick `k`; tick 777 carries a NaN (a supervisor trip).
fn synthetic(k: u64) -> Sample {
    let mut s = Sample {
        tick: k,
        time_ns: T0_NS + k * TICK_NS,
        config_generation: if k < 800 { 1 } else { 2 },
        state: if k < 10 {
            SupervisorState::Connecting
        } else {
            SupervisorState::Run
        },
        mode: ControllerMode::Proposed,
        fresh_state: !k.is_multiple_of(7),
        wake_latency_ns: 1000 + k % 50,
        compute_ns: 20_000 + k % 3,
        estimates_len: 5,
        prediction_error_norm: 1.0 / (1.0 + k as f64),
        sigma_min: 0.25,
        ..Sample::default()
    };
    for j in 0..3 {
        s.q[j] = q_of(k, j);
        s.dq[j] = -s.q[j];
        s.q_d[j] = s.q[j] + 0.01;
        s.q_r[j] = s.q[j] + 0.02;
        s.tau_cmd[j] = (j as f64 + 1.0) * k as f64 * 1e-3;
        s.tau_est[j] = s.tau_cmd[j] * 0.9;
        s.limited[j] = k.is_multiple_of(100) && j == 2;
    }
    for i in 0..5 {
        s.estimates[i] = i as f64 + k as f64 * 1e-4;
    }
    if k == 777 {
        s.q[1] = f64::NAN;
    }
    s
}

fn rt_events() -> Vec<Event> {
    vec![
        Event::new(0, T0_NS, EventKind::Started, "SCHED_FIFO 80 on CPU 1"),
        Event::new(
            10,
            T0_NS + 10 * TICK_NS,
            EventKind::StateChange {
                from: SupervisorState::Connecting,
                to: SupervisorState::Run,
            },
            "first valid state",
        ),
        Event::new(
            1500,
            T0_NS + 1500 * TICK_NS,
            EventKind::Fault {
                reason: FaultReason::Velocity,
            },
            "calf velocity 31 rad/s",
        ),
    ]
}

fn config(dir: &Path) -> RecorderConfig {
    let view =
        RobotView::new(LegModel::a1_nominal(Leg::FR), leg_dynamics::A1_NOMINAL_URDF).unwrap();
    let mut c = RecorderConfig {
        dir: Some(dir.to_path_buf()),
        view: Some(view),
        ..RecorderConfig::default()
    };
    c.metadata
        .insert("config_path".into(), "/etc/a1legd/a1legd.toml".into());
    c
}

const SAMPLES: u64 = 3000;

/// Records SAMPLES samples and four events through the recorder thread; returns the file.
fn record(dir: &Path) -> PathBuf {
    let (mut rt, consumer, events_tx) = telemetry::channel(4096, 64);
    let recorder = Recorder::start(config(dir), consumer).unwrap();
    let path = recorder.path().unwrap().to_path_buf();
    assert!(path.starts_with(dir));
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("a1legd-") && name.ends_with("Z.mcap"),
        "{name}"
    );
    let events = rt_events();
    for k in 0..SAMPLES {
        for e in events.iter().filter(|e| e.tick == k) {
            assert!(rt.push_event(*e));
        }
        if k == 800 {
            // From the control plane's thread: a reload.
            events_tx
                .send(Event::new(
                    800,
                    T0_NS + 800 * TICK_NS,
                    EventKind::ConfigReloaded { generation: 2 },
                    "mode proposed",
                ))
                .unwrap();
        }
        // The ring holds more than the whole run, so nothing can be dropped here.
        assert!(rt.push_sample(synthetic(k)), "sample {k} dropped");
    }
    let stats = recorder.stats();
    let summary = recorder.stop().unwrap().expect("recording enabled");
    assert_eq!(summary.path, path);
    assert_eq!(summary.samples, SAMPLES);
    assert_eq!(summary.events, 4);
    let counters = stats.counters();
    assert!(counters.finished && !counters.recording);
    assert_eq!(counters.samples_written, SAMPLES);
    assert_eq!(counters.events_written, 4);
    assert_eq!(counters.samples_dropped, 0);
    assert_eq!(counters.error, None);
    assert_eq!(
        counters.bytes_written,
        std::fs::metadata(&path).unwrap().len(),
        "byte counter equals the file size"
    );
    assert_eq!(stats.latest_sample().unwrap().tick, SAMPLES - 1);
    path
}

fn read_with_python(path: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/read_recording.py");
    let out = Command::new(venv_python())
        .arg(&script)
        .arg(path)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the Python mcap reader failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&stdout).unwrap()
}

fn approx(v: &Value, want: f64) -> bool {
    v.as_f64().is_some_and(|x| (x - want).abs() < 1e-12)
}

#[test]
fn python_mcap_reads_channels_schemas_counts_and_values() {
    let dir = tempfile::tempdir().unwrap();
    let path = record(dir.path());
    let r = read_with_python(&path);
    assert_eq!(r["problems"], serde_json::json!([]), "{}", r["problems"]);

    // Channels: five topics of JSON tick data with JSON schemas that describe them, the
    // streamed points (none in this run), the leg's transforms (Foxglove's protobuf schema)
    // and the URDF.
    let channels = r["channels"].as_object().unwrap();
    let mut topics: Vec<&str> = channels.keys().map(String::as_str).collect();
    topics.sort_unstable();
    assert_eq!(
        topics,
        [
            "/command",
            "/estimates",
            "/events",
            "/robot_description",
            "/setpoints",
            "/state",
            "/tf",
            "/timing"
        ]
    );
    for (topic, c) in channels {
        match topic.as_str() {
            "/tf" => {
                assert_eq!(c["message_encoding"], "protobuf");
                assert_eq!(c["schema_encoding"], "protobuf");
                assert_eq!(c["schema_name"], "foxglove.FrameTransforms");
            }
            "/robot_description" => {
                assert_eq!(c["schema_name"], "std_msgs/String");
                assert!(c["schema"]["properties"]["data"].is_object());
            }
            _ => {
                assert_eq!(c["message_encoding"], "json", "{topic}");
                assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
                assert!(
                    c["schema_name"].as_str().unwrap().starts_with("a1legd."),
                    "{topic}"
                );
                assert_eq!(c["schema"]["type"], "object", "{topic}");
                assert!(c["schema"]["properties"]["tick"].is_object(), "{topic}");
            }
        }
    }
    // Every tenth tick's transforms, the whole chain, and the URDF once.
    assert_eq!(r["counts"]["/tf"], SAMPLES / 10);
    assert_eq!(r["counts"]["/robot_description"], 1);
    assert_eq!(
        r["frames"],
        serde_json::json!([
            ["FR_calf", "FR_foot"],
            ["FR_hip", "FR_thigh"],
            ["FR_thigh", "FR_calf"],
            ["trunk", "FR_hip"]
        ])
    );
    assert_eq!(
        channels["/state"]["schema"]["properties"]["q"]["maxItems"],
        3
    );

    // Counts, from the messages and from the summary's statistics.
    for topic in ["/state", "/command", "/estimates", "/timing"] {
        assert_eq!(r["counts"][topic], SAMPLES, "{topic}");
    }
    assert_eq!(r["counts"]["/events"], 4);
    // Four messages a tick, the events, /tf every tenth tick and the URDF once.
    assert_eq!(
        r["statistics"]["message_count"],
        4 * SAMPLES + 4 + SAMPLES / 10 + 1
    );

    // Values.
    let first_state = &r["first"]["/state"];
    assert_eq!(first_state["tick"], 0);
    assert_eq!(first_state["state"], "connecting");
    assert_eq!(r["last"]["/state"]["tick"], SAMPLES - 1);
    assert_eq!(r["last"]["/state"]["state"], "run");
    assert_eq!(r["last"]["/state"]["config_generation"], 2);
    let tick1 = &r["by_tick"]["1"];
    for j in 0..3 {
        assert!(approx(&tick1["/state"]["q"][j], q_of(1, j)), "{tick1}");
        assert!(approx(&tick1["/command"]["q_d"][j], q_of(1, j) + 0.01));
        assert!(approx(&tick1["/command"]["q_r"][j], q_of(1, j) + 0.02));
        assert!(approx(
            &tick1["/command"]["tau_cmd"][j],
            (j as f64 + 1.0) * 1e-3
        ));
    }
    let est = &tick1["/estimates"];
    assert_eq!(est["estimates"].as_array().unwrap().len(), 5);
    assert!(approx(&est["estimates"][4], 4.0 + 1e-4));
    assert!(approx(&est["prediction_error_norm"], 0.5));
    assert_eq!(tick1["/timing"]["wake_latency_ns"], 1001);
    assert_eq!(tick1["/timing"]["compute_ns"], 20_001);
    // The NaN of tick 777 is a JSON null; its neighbours are untouched.
    let tick777 = &r["by_tick"]["777"]["/state"];
    assert_eq!(tick777["q"][1], Value::Null);
    assert!(approx(&tick777["q"][0], q_of(777, 0)));

    // Events in time order, with their details.
    let events = r["events"].as_array().unwrap();
    let kinds: Vec<&str> = events.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(
        kinds,
        ["started", "state_change", "config_reloaded", "fault"]
    );
    assert_eq!(events[1]["from"], "connecting");
    assert_eq!(events[1]["to"], "run");
    assert_eq!(events[2]["generation"], 2);
    assert_eq!(events[3]["reason"], "velocity");
    assert_eq!(events[3]["message"], "calf velocity 31 rad/s");

    // Log times: wall clock (ns since the Unix epoch) = monotonic time + one fixed offset,
    // written into the metadata.
    let offsets = r["log_time_offsets"].as_array().unwrap();
    assert_eq!(offsets.len(), 1, "{offsets:?}");
    let meta = &r["metadata"]["a1legd"];
    assert_eq!(meta["clock"], "CLOCK_MONOTONIC");
    assert_eq!(meta["config_path"], "/etc/a1legd/a1legd.toml");
    assert_eq!(
        meta["monotonic_to_unix_ns"].as_str().unwrap(),
        offsets[0].to_string()
    );
    let start = r["statistics"]["message_start_time"].as_u64().unwrap();
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    // The synthetic monotonic times are a few seconds; mapped, they land within a day of
    // now (a monotonic clock that counts since boot, mapped to wall time).
    let day = 86_400_000_000_000u64;
    assert!(
        start + day > now && start < now + day,
        "start {start} vs now {now}"
    );
}

#[test]
fn rust_reader_reads_the_same_recording() {
    let dir = tempfile::tempdir().unwrap();
    let path = record(dir.path());
    let rec = read_recording(&path).unwrap();
    assert!(rec.has_summary);
    assert_eq!(rec.states.len() as u64, SAMPLES);
    assert_eq!(rec.commands.len() as u64, SAMPLES);
    assert_eq!(rec.estimates.len() as u64, SAMPLES);
    assert_eq!(rec.timing.len() as u64, SAMPLES);
    assert_eq!(rec.events.len(), 4);
    assert_eq!(rec.unknown_messages, 0);
    for (k, (s, c)) in rec.states.iter().zip(&rec.commands).enumerate() {
        let want = synthetic(k as u64);
        assert_eq!(s.tick, k as u64);
        assert_eq!(c.tick, k as u64);
        assert_eq!(s.time_ns, want.time_ns);
        assert_eq!(s.state, want.state);
        // JSON text round trips to within an ulp (serde_json's default float parser).
        let close = |a: &[f64; 3], b: &[f64; 3]| {
            a.iter()
                .zip(b)
                .all(|(x, y)| (x - y).abs() <= 1e-15 * (1.0 + y.abs()))
        };
        assert!(close(&c.tau_cmd, &want.tau_cmd), "tick {k}");
        assert_eq!(c.limited, want.limited);
        if k == 777 {
            assert!(s.q[1].is_nan());
            assert!((s.q[0] - want.q[0]).abs() < 1e-15);
        } else {
            assert!(close(&s.q, &want.q), "tick {k}: {:?} vs {:?}", s.q, want.q);
        }
    }
    let want = synthetic(42);
    assert_eq!(rec.estimates[42].estimates.len(), 5);
    for (got, want) in rec.estimates[42].estimates.iter().zip(want.estimates()) {
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    }
    assert_eq!(
        rec.events[3].kind,
        EventKind::Fault {
            reason: FaultReason::Velocity
        }
    );
    assert_eq!(rec.events[3].message.as_str(), "calf velocity 31 rad/s");
    assert_eq!(rec.metadata["config_path"], "/etc/a1legd/a1legd.toml");
}

#[test]
fn samples_dropped_by_a_full_ring_are_counted_and_recorded_as_such() {
    let dir = tempfile::tempdir().unwrap();
    // A ring of 16 filled before the recorder drains anything: the RT side keeps going and
    // drops the rest.
    let (mut rt, consumer, _events_tx) = telemetry::channel(16, 4);
    let accepted = (0..100).filter(|&k| rt.push_sample(synthetic(k))).count();
    assert_eq!(accepted, 16);
    let recorder = Recorder::start(config(dir.path()), consumer).unwrap();
    let stats = recorder.stats();
    let summary = recorder.stop().unwrap().unwrap();
    assert_eq!(summary.samples, 16);
    let counters = stats.counters();
    assert_eq!(counters.samples_dropped, 84);
    assert_eq!(counters.samples_written, 16);
    let rec = read_recording(&summary.path).unwrap();
    let ticks: Vec<u64> = rec.states.iter().map(|s| s.tick).collect();
    assert_eq!(
        ticks,
        (0..16).collect::<Vec<_>>(),
        "the oldest samples are kept"
    );
    assert!(rec.timing.iter().all(|t| t.samples_dropped == 84));
}

#[test]
fn recorder_finishes_on_its_own_when_the_rt_loop_is_gone() {
    let dir = tempfile::tempdir().unwrap();
    let (mut rt, consumer, events_tx) = telemetry::channel(4096, 8);
    let recorder = Recorder::start(config(dir.path()), consumer).unwrap();
    for k in 0..50 {
        assert!(rt.push_sample(synthetic(k)));
    }
    drop(rt);
    drop(events_tx);
    let stats = recorder.stats();
    let deadline = Instant::now() + Duration::from_secs(60);
    while !stats.counters().finished {
        assert!(Instant::now() < deadline, "recorder did not finish");
        std::thread::sleep(Duration::from_millis(10));
    }
    let summary = recorder.stop().unwrap().unwrap();
    assert_eq!(summary.samples, 50);
    assert!(read_recording(&summary.path).unwrap().has_summary);
}

#[test]
fn a_recording_cut_short_keeps_what_reached_the_disk() {
    let dir = tempfile::tempdir().unwrap();
    let path = record(dir.path());
    let whole = std::fs::read(&path).unwrap();
    // Cut inside the data (a full disk, a power cut): no footer, a partial last record.
    for keep in [whole.len() / 2, whole.len() - 100] {
        std::fs::write(&path, &whole[..keep]).unwrap();
        let rec = read_recording(&path).unwrap();
        assert!(!rec.has_summary);
        let why = rec.truncated.as_deref().expect("the cut is reported");
        assert!(!why.is_empty());
        // What was read is a prefix of the run, tick by tick.
        for (k, s) in rec.states.iter().enumerate() {
            assert_eq!(s.tick, k as u64);
        }
    }
    // Not MCAP at all is still an error, not an empty recording.
    std::fs::write(&path, b"not a recording").unwrap();
    assert!(read_recording(&path).is_err());
}

#[test]
fn disabled_recording_still_drains_and_keeps_the_latest_sample() {
    let (mut rt, consumer, _events_tx) = telemetry::channel(64, 4);
    let recorder = Recorder::start(RecorderConfig::default(), consumer).unwrap();
    assert!(recorder.path().is_none());
    let stats = recorder.stats();
    // More samples than the ring holds: only possible if the recorder drains it.
    let mut pushed = 0u64;
    let deadline = Instant::now() + Duration::from_secs(60);
    while pushed < 500 {
        assert!(Instant::now() < deadline, "the recorder does not drain");
        if rt.push_sample(synthetic(pushed)) {
            pushed += 1;
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    assert!(recorder.stop().unwrap().is_none());
    let counters = stats.counters();
    assert_eq!(counters.samples_not_recorded, 500);
    assert_eq!(counters.samples_written, 0);
    assert!(!counters.recording && counters.path.is_none());
    assert_eq!(stats.latest_sample().unwrap().tick, 499);
}

#[test]
fn two_runs_in_the_same_second_get_distinct_files() {
    let dir = tempfile::tempdir().unwrap();
    let (_rt1, c1, _e1) = telemetry::channel(4, 4);
    let (_rt2, c2, _e2) = telemetry::channel(4, 4);
    let a = Recorder::start(config(dir.path()), c1).unwrap();
    let b = Recorder::start(config(dir.path()), c2).unwrap();
    assert_ne!(a.path(), b.path());
    let a = a.stop().unwrap().unwrap();
    let b = b.stop().unwrap().unwrap();
    assert!(read_recording(&a.path).unwrap().has_summary);
    assert!(read_recording(&b.path).unwrap().has_summary);
}

#[test]
fn an_unwritable_directory_is_a_clear_error_at_start() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path()).unwrap();
    let blocker = dir.path().join("not-a-dir");
    std::fs::write(&blocker, "file").unwrap();
    let (_rt, consumer, _e) = telemetry::channel(4, 4);
    let err = Recorder::start(config(&blocker.join("recordings")), consumer)
        .err()
        .unwrap();
    let text = err.to_string();
    assert!(
        text.contains("recording directory") && text.contains("not-a-dir"),
        "{text}"
    );
}
