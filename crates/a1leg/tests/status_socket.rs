//! The status socket with a fake provider: requests and responses, command forwarding,
//! socket mode, stale socket removal, refusals, and the `a1leg status` client.

use a1legd::status::{Command, StatusServer, StatusServerConfig, StatusServerError};
use a1legd_api::status::{self, ClientError, Request, StatusProvider, StatusSnapshot};
use leg_loop::{ControllerMode, FaultReason, SupervisorState};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::Command as Process;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// A provider whose snapshot changes with every call (so the test sees it is called per
/// request, not cached).
fn fake_provider(calls: Arc<AtomicU64>) -> StatusProvider {
    Arc::new(move || {
        let n = calls.fetch_add(1, Ordering::Relaxed) + 1;
        let mut s = StatusSnapshot {
            state: SupervisorState::Fault,
            fault_reason: FaultReason::Velocity,
            fault_detail: "calf velocity 31.2 rad/s above 30".into(),
            controller_mode: ControllerMode::Composite,
            config_generation: 3,
            config_path: "/etc/a1legd/a1legd.toml".into(),
            config_error: Some("a1legd.toml: limits.torque = 50: above 33.5 N m".into()),
            heartbeat: 1000 * n,
            ..StatusSnapshot::default()
        };
        s.rt.sched_fifo = true;
        s.rt.priority = 80;
        s.protocol.received_valid = 4321;
        s.timing.wake_latency.p99_ns = 12_345;
        s.estimates.count = 2;
        s.estimates.leading = vec![0.5, -1.5];
        s
    })
}

struct Fixture {
    socket: PathBuf,
    server: Option<StatusServer>,
    commands: crossbeam_channel::Receiver<Command>,
    calls: Arc<AtomicU64>,
    // Last: the directory goes after the server has shut down.
    _dir: tempfile::TempDir,
}

fn start(tag: &str) -> Fixture {
    let dir = tempfile::Builder::new().prefix(tag).tempdir().unwrap();
    let socket = dir.path().join("status.sock");
    let calls = Arc::new(AtomicU64::new(0));
    let (tx, rx) = crossbeam_channel::bounded(4);
    let server = StatusServer::start(StatusServerConfig {
        socket_path: socket.clone(),
        provider: fake_provider(calls.clone()),
        commands: tx,
        recorder: None,
    })
    .unwrap();
    Fixture {
        _dir: dir,
        socket,
        server: Some(server),
        commands: rx,
        calls,
    }
}

fn raw_exchange(socket: &Path, line: &str) -> serde_json::Value {
    let stream = UnixStream::connect(socket).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    (&stream).write_all(line.as_bytes()).unwrap();
    let mut response = String::new();
    BufReader::new(&stream).read_line(&mut response).unwrap();
    assert!(response.ends_with('\n'), "one line: {response:?}");
    serde_json::from_str(&response).unwrap()
}

#[test]
fn status_request_returns_the_providers_snapshot() {
    let f = start("snapshot");
    let first = status::request(&f.socket, &Request::Status).unwrap();
    assert!(first.ok);
    let s = first.status.unwrap();
    assert_eq!(s.state, SupervisorState::Fault);
    assert_eq!(s.fault_reason, FaultReason::Velocity);
    assert_eq!(s.controller_mode, ControllerMode::Composite);
    assert_eq!(s.config_generation, 3);
    assert!(s.config_error.unwrap().contains("33.5"));
    assert_eq!(s.estimates.leading, vec![0.5, -1.5]);
    assert_eq!(s.heartbeat, 1000);
    let second = status::request(&f.socket, &Request::Status).unwrap();
    assert_eq!(
        second.status.unwrap().heartbeat,
        2000,
        "provider called per request"
    );
    assert_eq!(f.calls.load(Ordering::Relaxed), 2);

    // The raw wire form, as other clients (socat, scripts) see it.
    let raw = raw_exchange(&f.socket, "{\"cmd\":\"status\"}\n");
    assert_eq!(raw["ok"], true);
    assert_eq!(raw["status"]["state"], "fault");
    assert_eq!(raw["status"]["rt"]["priority"], 80);
    assert_eq!(raw["status"]["protocol"]["received_valid"], 4321);
    assert_eq!(raw["status"]["timing"]["wake_latency"]["p99_ns"], 12_345);
}

#[test]
fn rearm_and_estop_are_forwarded_as_commands() {
    let f = start("commands");
    let r = status::request(&f.socket, &Request::Rearm).unwrap();
    assert!(r.ok, "{r:?}");
    assert_eq!(r.accepted.as_deref(), Some("rearm"));
    assert_eq!(
        f.commands.recv_timeout(Duration::from_secs(10)).unwrap(),
        Command::Rearm
    );
    let raw = raw_exchange(
        &f.socket,
        "{\"cmd\":\"estop\",\"reason\":\"hand near the calf\"}\n",
    );
    assert_eq!(raw["accepted"], "estop");
    assert_eq!(
        f.commands.recv_timeout(Duration::from_secs(10)).unwrap(),
        Command::Estop {
            reason: "hand near the calf".into()
        }
    );
    // An e-stop without a reason still carries one.
    status::request(&f.socket, &Request::Estop { reason: " ".into() }).unwrap();
    match f.commands.recv_timeout(Duration::from_secs(10)).unwrap() {
        Command::Estop { reason } => assert_eq!(reason, "operator e-stop"),
        other => panic!("expected an e-stop, got {other:?}"),
    }
    assert_eq!(
        f.calls.load(Ordering::Relaxed),
        0,
        "commands do not build snapshots"
    );
}

#[test]
fn commands_are_refused_when_the_daemon_stopped_listening() {
    let mut f = start("disconnected");
    let (_, unused) = crossbeam_channel::bounded::<Command>(1);
    drop(std::mem::replace(&mut f.commands, unused));
    let r = status::request(&f.socket, &Request::Rearm).unwrap();
    assert!(!r.ok);
    assert!(r.error.unwrap().contains("shutting down"));
}

#[test]
fn bad_requests_get_an_error_line_and_the_server_keeps_serving() {
    let f = start("bad");
    let raw = raw_exchange(&f.socket, "{\"cmd\":\"selfdestruct\"}\n");
    assert_eq!(raw["ok"], false);
    let error = raw["error"].as_str().unwrap();
    assert!(
        error.contains("selfdestruct") && error.contains("status"),
        "{error}"
    );
    let raw = raw_exchange(&f.socket, "hello\n");
    assert!(raw["error"].as_str().unwrap().contains("not JSON"));
    let huge = format!(
        "{{\"cmd\":\"estop\",\"reason\":\"{}\"}}\n",
        "x".repeat(10_000)
    );
    let raw = raw_exchange(&f.socket, &huge);
    assert!(raw["error"].as_str().unwrap().contains("longer than"));
    assert!(f.commands.try_recv().is_err(), "nothing forwarded");
    assert!(status::request(&f.socket, &Request::Status).unwrap().ok);
}

#[test]
fn socket_has_mode_0660_and_is_removed_on_shutdown() {
    let mut f = start("mode");
    let meta = std::fs::symlink_metadata(&f.socket).unwrap();
    assert!(meta.file_type().is_socket());
    assert_eq!(meta.permissions().mode() & 0o777, 0o660);
    f.server.take().unwrap().shutdown();
    assert!(!f.socket.exists(), "socket file removed");
    let err = status::request(&f.socket, &Request::Status).unwrap_err();
    assert!(matches!(err, ClientError::NotRunning { .. }));
    assert!(
        err.to_string().contains(&*f.socket.to_string_lossy()),
        "{err}"
    );
}

fn config_for(socket: &Path) -> StatusServerConfig {
    let (tx, _rx) = crossbeam_channel::bounded(1);
    StatusServerConfig {
        socket_path: socket.to_path_buf(),
        provider: fake_provider(Arc::new(AtomicU64::new(0))),
        commands: tx,
        recorder: None,
    }
}

#[test]
fn stale_socket_is_replaced_but_a_live_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("status.sock");
    // A socket file left by a crashed run: bound, then the listener closed.
    drop(UnixListener::bind(&socket).unwrap());
    assert!(socket.exists());
    let server = StatusServer::start(config_for(&socket)).unwrap();
    assert!(status::request(&socket, &Request::Status).unwrap().ok);

    // A second daemon on the same socket is refused and leaves the first one serving.
    let err = StatusServer::start(config_for(&socket)).err().unwrap();
    assert!(matches!(err, StatusServerError::InUse { .. }), "{err}");
    assert!(err.to_string().contains("already running"), "{err}");
    assert!(status::request(&socket, &Request::Status).unwrap().ok);
    drop(server);
}

#[test]
fn missing_directory_and_non_socket_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-dir").join("status.sock");
    let err = StatusServer::start(config_for(&missing)).err().unwrap();
    assert!(matches!(err, StatusServerError::MissingDirectory { .. }));
    let text = err.to_string();
    assert!(
        text.contains("no-such-dir") && text.contains("does not exist"),
        "{text}"
    );

    let regular = dir.path().join("status.sock");
    std::fs::write(&regular, "keep me").unwrap();
    let err = StatusServer::start(config_for(&regular)).err().unwrap();
    assert!(matches!(err, StatusServerError::NotASocket { .. }), "{err}");
    assert_eq!(std::fs::read_to_string(&regular).unwrap(), "keep me");
}

fn a1leg() -> Process {
    Process::new(env!("CARGO_BIN_EXE_a1leg"))
}

#[test]
fn a1leg_status_prints_a_summary_and_json() {
    let f = start("cli");
    let out = a1leg()
        .args(["status", "--socket"])
        .arg(&f.socket)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("fault"), "{stdout}");
    assert!(stdout.contains("velocity"), "{stdout}");
    assert!(stdout.contains("composite"), "{stdout}");
    assert!(stdout.contains("SCHED_FIFO"), "{stdout}");

    let out = a1leg()
        .args(["status", "--json", "--socket"])
        .arg(&f.socket)
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["status"]["controller_mode"], "composite");
    assert_eq!(v["status"]["config_generation"], 3);
}

#[test]
fn a1leg_status_sends_rearm_and_estop() {
    let f = start("cli-commands");
    let out = a1leg()
        .args(["status", "--rearm", "--socket"])
        .arg(&f.socket)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        f.commands.recv_timeout(Duration::from_secs(10)).unwrap(),
        Command::Rearm
    );
    let out = a1leg()
        .args(["status", "--estop", "cable caught", "--socket"])
        .arg(&f.socket)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        f.commands.recv_timeout(Duration::from_secs(10)).unwrap(),
        Command::Estop {
            reason: "cable caught".into()
        }
    );
}

#[test]
fn a1leg_status_exits_2_naming_the_socket_when_the_daemon_is_not_running() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("status.sock");
    let out = a1leg()
        .args(["status", "--socket"])
        .arg(&socket)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("not running"), "{stderr}");
    assert!(stderr.contains(&*socket.to_string_lossy()), "{stderr}");
}
