//! The live view against an independent client: a1legd (embedded emulator, realtime) serves
//! Foxglove's WebSocket protocol, and tests/py/live_client.py (Python `websockets` and
//! `protobuf` from PyPI, written from the protocol's description) connects to it.
//!
//! One daemon drives all four legs and serves the whole test, in order: a client observes
//! (channels and schemas, the share of the loop's states that arrive, every leg's `/state`,
//! each leg's foot placed by the transforms against `a1leg model eval` of that leg, the URDF
//! with every leg); the loop runs 10 s with no client (the baseline); a client
//! subscribes to everything and then reads nothing for 30 s (deadline misses and memory
//! against the baseline); the daemon stops and the recording, read with the PyPI `mcap`
//! package, has the channels and schemas the live view advertised.

use hil_tests::{
    Proc, embedded_daemon_config, free_tcp_port, misses_unraised, num, only_recording_in,
    spawn_daemon, status_request, venv_python, wait_status,
};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// Memory the daemon may grow by while a client stalls for 30 s: the SDK's backlog of 1024
/// messages of about 600 bytes and the socket buffers are well under it; an unbounded queue
/// at 3000 messages a second would pass it in seconds.
const STALL_RSS_BOUND_KIB: u64 = 8 * 1024;

/// The whole robot: every leg driven, drawn and plotted.
fn config(dir: &Path, port: u16) -> String {
    embedded_daemon_config(
        dir,
        &format!("[live]\nenabled = true\nlisten = \"127.0.0.1:{port}\"\n"),
    )
    .replace("leg = \"FR\"", "legs = \"all\"")
}

const LEGS: [&str; 4] = ["FR", "FL", "RR", "RL"];

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("py").join(name)
}

fn run_json(cmd: &mut Command, what: &str) -> Value {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {what}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{what} failed ({}): {stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("{what} printed no JSON ({e}): {stdout}"))
}

fn client(mode: &str, url: &str, seconds: u32) -> Value {
    run_json(
        Command::new(venv_python())
            .arg(script("live_client.py"))
            .args([mode, url, &seconds.to_string()]),
        &format!("live_client.py {mode}"),
    )
}

/// The daemon's resident memory, KiB.
fn rss_kib(daemon: &Proc) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", daemon.pid()))
        .expect("read /proc/<pid>/status");
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS in /proc/<pid>/status")
}

/// Ticks and deadline misses so far.
fn loop_counts(socket: &Path) -> (f64, f64) {
    let s = wait_status(socket, Duration::from_secs(5), "a status", |_| true);
    (
        num(&s, "loop_counters.ticks"),
        num(&s, "timing.deadline_misses"),
    )
}

/// topic -> (schema name, schema encoding, message encoding, schema) as the live view
/// advertised it; JSON schemas parsed, protobuf descriptors as the base64 text.
fn advertised(observed: &Value) -> BTreeMap<String, (String, String, String, Value)> {
    observed["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| {
            let schema = match c["schemaEncoding"].as_str() {
                Some("jsonschema") => serde_json::from_str(c["schema"].as_str().unwrap())
                    .expect("a JSON schema parses"),
                _ => c["schema"].clone(),
            };
            (
                c["topic"].as_str().unwrap().to_string(),
                (
                    c["schemaName"].as_str().unwrap().to_string(),
                    c["schemaEncoding"].as_str().unwrap_or("").to_string(),
                    c["encoding"].as_str().unwrap().to_string(),
                    schema,
                ),
            )
        })
        .collect()
}

fn check_observation(o: &Value) {
    assert_eq!(o["problems"], serde_json::json!([]), "{}", o["problems"]);
    assert_eq!(o["subprotocol"], "foxglove.sdk.v1");
    let channels = advertised(o);
    let kinds: Vec<(&str, &str, &str)> = channels
        .iter()
        .map(|(t, (name, _, enc, _))| (t.as_str(), name.as_str(), enc.as_str()))
        .collect();
    assert_eq!(
        kinds,
        [
            ("/command", "a1legd.Command", "json"),
            ("/estimates", "a1legd.Estimates", "json"),
            ("/events", "a1legd.Event", "json"),
            ("/robot_description", "std_msgs/String", "json"),
            ("/state", "a1legd.State", "json"),
            ("/tf", "foxglove.FrameTransforms", "protobuf"),
            ("/timing", "a1legd.Timing", "json"),
        ]
    );
    // At full rate, at least 90 % of the loop's ticks in the window reach the client.
    let span = num(o, "last_tick") - num(o, "first_tick") + 1.0;
    let got = num(o, "distinct_ticks");
    assert!(span >= 4000.0, "the window covered only {span} ticks");
    assert!(
        got >= 0.9 * span,
        "{got} of {span} states arrived ({:.1} %)",
        100.0 * got / span
    );
    let urdf = o["urdf"]
        .as_str()
        .expect("the URDF arrived on /robot_description");
    assert!(urdf.contains("<link name=\"trunk\">"), "{urdf}");
    for leg in LEGS {
        for link in ["hip", "thigh", "calf", "foot"] {
            let name = format!("{leg}_{link}");
            assert!(urdf.contains(&format!("<link name=\"{name}\">")), "{name}");
        }
    }
    assert!(urdf.contains("<visual>"), "{urdf}");
    assert_eq!(
        o["state_legs"],
        serde_json::json!(["FL", "FR", "RL", "RR"]),
        "every leg's /state"
    );
}

/// Each leg's foot the transforms place, against `a1leg model eval` of that leg at the same
/// tick's angles.
fn check_foot_against_the_model(o: &Value) {
    let pairs = o["pairs"].as_array().expect("pairs");
    for leg in LEGS {
        let of_leg: Vec<&Value> = pairs.iter().filter(|p| p["leg"] == leg).collect();
        assert!(
            of_leg.len() >= 4,
            "only {} /tf-/state pairs of {leg}",
            of_leg.len()
        );
        for pair in of_leg.iter().step_by(of_leg.len() / 2) {
            check_pair(leg, pair);
        }
    }
}

fn check_pair(leg: &str, pair: &Value) {
    assert_eq!(
        pair["stamp_ns"], pair["log_time"],
        "stamped with the log time"
    );
    let chain = &pair["chain"];
    let frame = |link: &str| format!("{leg}_{link}");
    assert_eq!(
        chain,
        &serde_json::json!([
            ["trunk", frame("hip")],
            [frame("hip"), frame("thigh")],
            [frame("thigh"), frame("calf")],
            [frame("calf"), frame("foot")]
        ])
    );
    let q: Vec<String> = pair["q"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| format!("{}", v.as_f64().unwrap()))
        .collect();
    let eval = run_json(
        Command::new(hil_tests::bin_path("a1leg")).args([
            "model",
            "eval",
            "--leg",
            leg,
            "--q",
            &q.join(","),
        ]),
        "a1leg model eval",
    );
    for k in 0..3 {
        let tf = pair["foot"][k].as_f64().unwrap();
        let model = eval["foot_position"][k].as_f64().unwrap();
        assert!(
            (tf - model).abs() <= 1e-6,
            "{leg} foot[{k}]: transforms {tf} vs model {model} at q = {q:?}"
        );
    }
}

#[test]
fn a_foxglove_client_sees_the_leg_live_and_the_recording_matches() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_tcp_port();
    let config_path = dir.path().join("a1legd.toml");
    std::fs::write(&config_path, config(dir.path(), port)).unwrap();
    let socket = dir.path().join("status.sock");
    let mut daemon = spawn_daemon(&config_path, &[]);
    wait_status(&socket, Duration::from_secs(30), "run", |s| {
        s["state"] == "run"
    });
    let url = format!("ws://127.0.0.1:{port}");

    let observed = client("observe", &url, 5);
    check_observation(&observed);
    check_foot_against_the_model(&observed);

    // Baseline: 10 s with nobody connected.
    let (ticks0, misses0) = loop_counts(&socket);
    std::thread::sleep(Duration::from_secs(10));
    let (ticks1, misses1) = loop_counts(&socket);
    // A client that subscribes to everything and never reads, for 30 s.
    let rss_before = rss_kib(&daemon);
    let stalled = client("stall", &url, 30);
    let rss_after = rss_kib(&daemon);
    let (ticks2, misses2) = loop_counts(&socket);
    assert_eq!(stalled["subscribed"], 7, "{stalled}");
    let baseline_rate = (misses1 - misses0) / (ticks1 - ticks0);
    let stalled_rate = (misses2 - misses1) / (ticks2 - ticks1);
    eprintln!(
        "deadline misses per tick: baseline {baseline_rate:.2e}, stalled client {stalled_rate:.2e}; \
         RSS {rss_before} -> {rss_after} KiB"
    );
    assert!(
        misses_unraised(baseline_rate, stalled_rate),
        "a stalled client raised the deadline misses from {baseline_rate:.2e} to {stalled_rate:.2e} per tick"
    );
    assert!(
        rss_after <= rss_before + STALL_RSS_BOUND_KIB,
        "RSS grew from {rss_before} to {rss_after} KiB with a stalled client"
    );
    let s = wait_status(&socket, Duration::from_secs(5), "still running", |_| true);
    assert_eq!(s["state"], "run", "the loop left run: {s:#}");
    let response = status_request(&socket, r#"{"cmd":"status"}"#).expect("a status answer");
    assert_eq!(response["live"]["url"], url.as_str(), "{response:#}");
    assert_eq!(
        response["live"]["clients"], 0,
        "the stalled client has gone"
    );

    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(20)).success());

    // The recording has the channels, schema names and schemas the live view advertised.
    let recording = only_recording_in(&dir.path().join("rec"));
    let read = run_json(
        Command::new(venv_python())
            .arg(
                Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("../crates/a1legd/tests/py/read_recording.py"),
            )
            .arg(&recording),
        "read_recording.py",
    );
    assert_eq!(
        read["problems"],
        serde_json::json!([]),
        "{}",
        read["problems"]
    );
    let mut recorded: BTreeMap<String, (String, String, String, Value)> = read["channels"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(topic, c)| {
            (
                topic.clone(),
                (
                    c["schema_name"].as_str().unwrap().to_string(),
                    c["schema_encoding"].as_str().unwrap().to_string(),
                    c["message_encoding"].as_str().unwrap().to_string(),
                    c["schema"].clone(),
                ),
            )
        })
        .collect();
    // The streamed points a leg took are the recording's alone (the live view shows the
    // path they made on /command).
    assert!(
        recorded.remove("/setpoints").is_some(),
        "the recording has its /setpoints channel"
    );
    assert_eq!(recorded, advertised(&observed));
}
