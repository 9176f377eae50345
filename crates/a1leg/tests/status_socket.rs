//! The status socket with a fake provider: requests and responses, commands applied to the
//! loop's atomics and reported to the control plane, concurrent clients (idle ones delay
//! nobody, a bounded number at once), e-stop latency, who may re-arm (peer credentials),
//! socket mode, stale socket removal, refusals, and the `a1leg status` client.

mod support;
use a1_proto::Leg;
use a1legd::socket_file::SocketFileError;
use a1legd::status::{
    Command, Peer, RearmGrant, RearmPolicy, StatusServer, StatusServerConfig, StatusServerError,
};
use a1legd_api::config::UnixGroup;
use a1legd_api::status::{self, ClientError, LegSnapshot, Request, StatusProvider, StatusSnapshot};
use leg_loop::supervisor::OperatorRequest;
use leg_loop::{ControllerMode, FaultReason, LegStatus, LoopShared, SupervisorState};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::Command as Process;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use support::{captured_logs, log_lines_with};

/// A provider whose snapshot changes with every call (so the test sees it is called per
/// request, not cached).
fn fake_provider(calls: Arc<AtomicU64>) -> StatusProvider {
    Arc::new(move || {
        let n = calls.fetch_add(1, Ordering::Relaxed) + 1;
        let mut leg = LegSnapshot::of(&LegStatus::new(Leg::FR, ControllerMode::Composite));
        leg.fault_detail = "calf velocity 31.2 rad/s above 30".into();
        leg.estimates.count = 2;
        leg.estimates.leading = vec![0.5, -1.5];
        let mut s = StatusSnapshot {
            state: SupervisorState::Fault,
            fault_reason: FaultReason::Velocity,
            legs: vec![leg],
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
        s
    })
}

struct Fixture {
    socket: PathBuf,
    server: Option<StatusServer>,
    /// The loop's side: what the server requested.
    shared: Arc<LoopShared>,
    commands: crossbeam_channel::Receiver<Command>,
    calls: Arc<AtomicU64>,
    // Last: the directory goes after the server has shut down.
    _dir: tempfile::TempDir,
}

fn start(tag: &str) -> Fixture {
    start_with(tag, RearmPolicy::for_this_process(None))
}

fn start_with(tag: &str, rearm: RearmPolicy) -> Fixture {
    let dir = tempfile::Builder::new().prefix(tag).tempdir().unwrap();
    let socket = dir.path().join("status.sock");
    let calls = Arc::new(AtomicU64::new(0));
    let shared = Arc::new(LoopShared::new());
    let (tx, rx) = crossbeam_channel::bounded(64);
    let server = StatusServer::start(StatusServerConfig {
        socket_path: socket.clone(),
        provider: fake_provider(calls.clone()),
        shared: shared.clone(),
        commands: tx,
        rearm,
        parts: Vec::new(),
    })
    .unwrap();
    Fixture {
        _dir: dir,
        socket,
        server: Some(server),
        shared,
        commands: rx,
        calls,
    }
}

impl Fixture {
    fn server(&self) -> &StatusServer {
        self.server.as_ref().unwrap()
    }

    /// Connections that say nothing, counted by the server before this returns.
    fn idle_clients(&self, n: usize) -> Vec<UnixStream> {
        let before = self.server().open_connections();
        let clients: Vec<UnixStream> = (0..n)
            .map(|_| UnixStream::connect(&self.socket).unwrap())
            .collect();
        wait_until("the idle clients are accepted", || {
            self.server().open_connections() >= before + n
        });
        clients
    }

    fn next_command(&self) -> Command {
        self.commands
            .recv_timeout(Duration::from_secs(10))
            .expect("a command reported to the control plane")
    }
}

fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let until = Instant::now() + Duration::from_secs(10);
    while !done() {
        assert!(Instant::now() < until, "timed out waiting until {what}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn me() -> Peer {
    Peer::this_process()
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
    let leg = s.first_leg().expect("a driven leg");
    assert_eq!(leg.controller_mode, ControllerMode::Composite);
    assert_eq!(leg.estimates.leading, vec![0.5, -1.5]);
    assert_eq!(s.config_generation, 3);
    assert!(s.config_error.unwrap().contains("33.5"));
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
fn rearm_and_estop_are_requested_from_the_loop_and_reported() {
    let f = start("commands");
    let r = status::request(&f.socket, &Request::Rearm).unwrap();
    assert!(r.ok, "{r:?}");
    assert_eq!(r.accepted.as_deref(), Some("rearm"));
    // Applied before the answer: the loop's next tick sees it, with no control plane running.
    assert_eq!(f.shared.take_request(), OperatorRequest::Rearm);
    assert_eq!(f.next_command(), Command::Rearm { by: me() });
    let raw = raw_exchange(
        &f.socket,
        "{\"cmd\":\"estop\",\"reason\":\"hand near the calf\"}\n",
    );
    assert_eq!(raw["accepted"], "estop");
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    assert_eq!(
        f.next_command(),
        Command::Estop {
            reason: "hand near the calf".into(),
            by: Some(me()),
        }
    );
    // An e-stop without a reason still carries one.
    status::request(&f.socket, &Request::Estop { reason: " ".into() }).unwrap();
    match f.next_command() {
        Command::Estop { reason, .. } => assert_eq!(reason, "operator e-stop"),
        other => panic!("expected an e-stop, got {other:?}"),
    }
    // A re-arm right after an e-stop does not replace it before the loop saw it.
    status::request(&f.socket, &Request::Rearm).unwrap();
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    assert_eq!(
        f.calls.load(Ordering::Relaxed),
        0,
        "commands do not build snapshots"
    );
}

#[test]
fn an_estop_does_not_depend_on_the_control_plane() {
    let mut f = start("no-plane");
    let (_, unused) = crossbeam_channel::bounded::<Command>(1);
    drop(std::mem::replace(&mut f.commands, unused));
    let r = status::request(&f.socket, &Request::Estop { reason: "x".into() }).unwrap();
    assert!(r.ok, "{r:?}");
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
}

#[test]
fn commands_are_refused_once_the_loop_has_ended() {
    let f = start("finished");
    f.shared.set_finished();
    let r = status::request(&f.socket, &Request::Rearm).unwrap();
    assert!(!r.ok);
    assert!(r.error.unwrap().contains("shutting down"));
    let r = status::request(&f.socket, &Request::Estop { reason: "x".into() }).unwrap();
    assert!(
        !r.ok,
        "an e-stop the loop can no longer apply is not reported as accepted"
    );
    assert!(r.error.unwrap().contains("shutting down"));
    assert!(f.commands.try_recv().is_err(), "nothing reported");
}

// ---- concurrent clients ----

#[test]
fn idle_clients_delay_no_other_request() {
    let f = start("idle");
    let _idle = f.idle_clients(10);
    let t = Instant::now();
    assert!(status::request(&f.socket, &Request::Status).unwrap().ok);
    let r = status::request(&f.socket, &Request::Estop { reason: "x".into() }).unwrap();
    assert!(r.ok, "{r:?}");
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    // One-at-a-time serving would wait out an idle client's 2 s timeout per client.
    let took = t.elapsed();
    assert!(took < status::IO_TIMEOUT, "two requests took {took:?}");
}

/// The time from connecting to the loop seeing the e-stop, with 10 idle clients holding
/// connections; the response must come back too. Prints the measured latencies (run with
/// `--nocapture`). The 10 ms goal is asserted on the median of several tries; single tries
/// only against a generous bound, as this runs on a loaded machine.
#[test]
fn estop_reaches_the_loop_within_10_ms_with_10_idle_clients() {
    let f = start("latency");
    let mut latencies = Vec::new();
    for _ in 0..15 {
        // Fresh idle clients each try: the server ends idle connections after its timeout.
        let idle = f.idle_clients(10);
        let t0 = Instant::now();
        let stream = UnixStream::connect(&f.socket).unwrap();
        (&stream)
            .write_all(b"{\"cmd\":\"estop\",\"reason\":\"latency\"}\n")
            .unwrap();
        let seen = loop {
            if f.shared.take_request() == OperatorRequest::Estop {
                break t0.elapsed();
            }
            assert!(t0.elapsed() < Duration::from_secs(5), "e-stop never seen");
            std::thread::sleep(Duration::from_micros(50));
        };
        stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        let mut response = String::new();
        BufReader::new(&stream).read_line(&mut response).unwrap();
        let v: serde_json::Value = serde_json::from_str(&response).unwrap();
        assert_eq!(v["accepted"], "estop", "{response}");
        assert!(matches!(f.next_command(), Command::Estop { .. }));
        latencies.push(seen);
        drop((idle, stream));
        wait_until("the connections of this try end", || {
            f.server().open_connections() == 0
        });
    }
    latencies.sort();
    let median = latencies[latencies.len() / 2];
    let max = latencies[latencies.len() - 1];
    println!(
        "e-stop latency with 10 idle clients (connect -> loop flag), {} tries: \
         min {:?}, p50 {median:?}, max {max:?}",
        latencies.len(),
        latencies[0]
    );
    assert!(
        median < Duration::from_millis(10),
        "median {median:?}: {latencies:?}"
    );
    assert!(
        max < Duration::from_secs(1),
        "slowest {max:?}: {latencies:?}"
    );
}

#[test]
fn beyond_the_limit_a_connection_is_refused_at_once_and_nothing_is_done() {
    let f = start("limit");
    let idle = f.idle_clients(status::MAX_CLIENTS);
    assert_eq!(f.server().open_connections(), status::MAX_CLIENTS);
    let t = Instant::now();
    let extra = UnixStream::connect(&f.socket).unwrap();
    // Written before the refusal arrives, or after: either way it is not served (only an
    // e-stop already there is, see below).
    let _ = (&extra).write_all(b"{\"cmd\":\"rearm\"}\n");
    extra
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    // The line, then the end (or a reset, the request having been left unread).
    let mut answer = String::new();
    BufReader::new(&extra).read_line(&mut answer).unwrap();
    assert_eq!(answer, "{\"ok\":false,\"error\":\"too many clients\"}\n");
    assert!(
        t.elapsed() < status::IO_TIMEOUT,
        "refused after {:?}",
        t.elapsed()
    );
    assert_eq!(f.shared.take_request(), OperatorRequest::None);
    assert!(f.commands.try_recv().is_err());

    // Slots free up as clients leave; the library client tries again meanwhile.
    let leaving = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(200));
        drop(idle);
    });
    let r = status::request(&f.socket, &Request::Estop { reason: "x".into() }).unwrap();
    assert!(r.ok, "{r:?}");
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    leaving.join().unwrap();
    wait_until("the idle clients' threads end", || {
        f.server().open_connections() == 0
    });
}

/// Clients holding every slot cannot keep an e-stop out: the listener serves one whose line
/// has already arrived (the library client sends again until one has).
#[test]
fn beyond_the_limit_an_estop_already_sent_is_served_by_the_listener() {
    let f = start("limit-estop");
    let _idle = f.idle_clients(status::MAX_CLIENTS);
    let t = Instant::now();
    let r = status::request(
        &f.socket,
        &Request::Estop {
            reason: "crowded".into(),
        },
    )
    .unwrap();
    let took = t.elapsed();
    assert!(r.ok, "{r:?}");
    assert_eq!(r.accepted.as_deref(), Some("estop"));
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    assert_eq!(
        f.next_command(),
        Command::Estop {
            reason: "crowded".into(),
            by: Some(me()),
        }
    );
    // Not by waiting for a slot: the idle clients hold theirs for IO_TIMEOUT.
    assert!(took < status::IO_TIMEOUT / 2, "took {took:?}");
    assert_eq!(f.server().open_connections(), status::MAX_CLIENTS);
}

#[test]
fn a_client_trickling_its_request_is_answered_at_the_deadline() {
    let f = start("trickle");
    let stream = UnixStream::connect(&f.socket).unwrap();
    let t = Instant::now();
    let writer = stream.try_clone().unwrap();
    let trickle = std::thread::spawn(move || {
        // One byte every 100 ms would keep a per-read timeout happy for minutes.
        for b in b"{\"cmd\":\"status\"".iter().cycle().take(60) {
            if (&writer).write_all(&[*b]).is_err() {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    stream
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let mut response = String::new();
    BufReader::new(&stream).read_line(&mut response).unwrap();
    let took = t.elapsed();
    let v: serde_json::Value = serde_json::from_str(&response).unwrap();
    assert_eq!(v["ok"], false);
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .contains("no complete request line within 2 s"),
        "{response}"
    );
    assert!(
        took >= status::IO_TIMEOUT - Duration::from_millis(100) && took < 3 * status::IO_TIMEOUT,
        "answered after {took:?}"
    );
    drop(stream);
    trickle.join().unwrap();
}

#[test]
fn shutdown_ends_open_connections_without_waiting_for_their_timeout() {
    let mut f = start("shutdown");
    let idle = f.idle_clients(5);
    let t = Instant::now();
    f.server.take().unwrap().shutdown();
    let took = t.elapsed();
    assert!(took < status::IO_TIMEOUT / 2, "shutdown took {took:?}");
    for c in &idle {
        c.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let mut rest = Vec::new();
        // Closed by the server: end of file (an error line may come first).
        (&*c).read_to_end(&mut rest).expect("closed by the server");
        assert!(
            rest.is_empty() || rest.ends_with(b"\n"),
            "{:?}",
            String::from_utf8_lossy(&rest)
        );
    }
    assert!(!f.socket.exists());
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
    assert_eq!(f.shared.take_request(), OperatorRequest::None);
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
        shared: Arc::new(LoopShared::new()),
        commands: tx,
        rearm: RearmPolicy::for_this_process(None),
        parts: Vec::new(),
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
    assert!(
        matches!(
            err,
            StatusServerError::Socket(SocketFileError::InUse { .. })
        ),
        "{err}"
    );
    assert!(err.to_string().contains("already running"), "{err}");
    assert!(status::request(&socket, &Request::Status).unwrap().ok);
    drop(server);
}

#[test]
fn missing_directory_and_non_socket_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-dir").join("status.sock");
    let err = StatusServer::start(config_for(&missing)).err().unwrap();
    assert!(matches!(
        err,
        StatusServerError::Socket(SocketFileError::MissingDirectory { .. })
    ));
    let text = err.to_string();
    assert!(
        text.contains("no-such-dir") && text.contains("does not exist"),
        "{text}"
    );

    let regular = dir.path().join("status.sock");
    std::fs::write(&regular, "keep me").unwrap();
    let err = StatusServer::start(config_for(&regular)).err().unwrap();
    assert!(
        matches!(
            err,
            StatusServerError::Socket(SocketFileError::NotASocket { .. })
        ),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&regular).unwrap(), "keep me");
}

fn a1leg() -> Process {
    Process::new(env!("CARGO_BIN_EXE_a1leg"))
}

/// A copy of `a1leg` that any user can run, whatever the modes of the directories above
/// the checkout (a clone under root's 0700 home, or in a `mktemp -d` directory, is not
/// reachable by another user).
struct ReachableA1leg {
    dir: tempfile::TempDir,
}

impl ReachableA1leg {
    /// `None` when the temp directory's own parents keep other users out (TMPDIR set to
    /// such a place): nothing placed there can be reached.
    fn new() -> Option<Self> {
        let dir = tempfile::Builder::new()
            .prefix("a1leg-bin")
            .tempdir()
            .unwrap();
        std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
        let bin = dir.path().join("a1leg");
        std::fs::copy(env!("CARGO_BIN_EXE_a1leg"), &bin).unwrap();
        std::fs::set_permissions(&bin, std::fs::Permissions::from_mode(0o755)).unwrap();
        every_parent_is_searchable(dir.path()).then_some(Self { dir })
    }

    fn command(&self) -> Process {
        Process::new(self.dir.path().join("a1leg"))
    }
}

/// Whether every directory from `/` down to `dir` lets others through (o+x).
fn every_parent_is_searchable(dir: &Path) -> bool {
    dir.ancestors()
        .all(|d| std::fs::metadata(d).is_ok_and(|m| m.permissions().mode() & 0o001 != 0))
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
    assert_eq!(v["status"]["legs"][0]["controller_mode"], "composite");
    assert_eq!(v["status"]["config_generation"], 3);
}

/// Runs `a1leg status ARGS --socket SOCKET`; returns its pid and output.
fn run_a1leg(args: &[&str], socket: &Path) -> (u32, std::process::Output) {
    let child = a1leg()
        .arg("status")
        .args(args)
        .arg("--socket")
        .arg(socket)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    (pid, child.wait_with_output().unwrap())
}

#[test]
fn a1leg_status_sends_rearm_and_estop() {
    let f = start("cli-commands");
    let (pid, out) = run_a1leg(&["--rearm"], &f.socket);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The credentials are the client process's, as the kernel saw it connect.
    let by = Peer {
        pid: pid as i32,
        ..me()
    };
    assert_eq!(f.next_command(), Command::Rearm { by });
    let (pid, out) = run_a1leg(&["--estop", "cable caught"], &f.socket);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        f.next_command(),
        Command::Estop {
            reason: "cable caught".into(),
            by: Some(Peer {
                pid: pid as i32,
                ..me()
            }),
        }
    );
}

/// The measured failure: three idle clients made `a1leg status --estop` time out after 4 s.
#[test]
fn a1leg_status_estop_gets_through_three_idle_clients() {
    let f = start("cli-idle");
    let _idle = f.idle_clients(3);
    let t = Instant::now();
    let (_, out) = run_a1leg(&["--estop", "crowded socket"], &f.socket);
    let took = t.elapsed();
    assert!(
        out.status.success(),
        "after {took:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("e-stop sent"));
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    assert!(matches!(
        f.next_command(),
        Command::Estop { reason, .. } if reason == "crowded socket"
    ));
    // Not after waiting out the idle clients' timeouts.
    assert!(took < status::IO_TIMEOUT, "took {took:?}");
}

#[test]
fn a1leg_status_estop_waits_for_a_free_slot_when_the_server_is_full() {
    let f = start("cli-full");
    let idle = f.idle_clients(status::MAX_CLIENTS);
    let child = a1leg()
        .args(["status", "--estop", "full", "--socket"])
        .arg(&f.socket)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    drop(idle);
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
}

// ---- who may re-arm ----

fn ops_group() -> UnixGroup {
    UnixGroup {
        name: "ops".into(),
        gid: 2000,
    }
}

fn policy(group: Option<UnixGroup>) -> RearmPolicy {
    RearmPolicy {
        daemon_uid: 500,
        group,
    }
}

fn peer(uid: u32, gid: u32) -> Peer {
    Peer { uid, gid, pid: 42 }
}

fn no_lookup(uid: u32) -> std::io::Result<Option<Vec<u32>>> {
    panic!("the user database was asked about uid {uid} though uid and gid decide");
}

#[test]
fn rearm_decision_from_synthetic_credentials() {
    // The daemon's user and root, with or without a group, without asking the database.
    for p in [policy(None), policy(Some(ops_group()))] {
        assert_eq!(
            p.authorize(&peer(500, 100), no_lookup),
            Ok(RearmGrant::DaemonUser)
        );
        assert_eq!(p.authorize(&peer(0, 0), no_lookup), Ok(RearmGrant::Root));
    }
    // No group: nobody else, whatever their groups.
    let e = policy(None)
        .authorize(&peer(1001, 2000), no_lookup)
        .unwrap_err();
    assert_eq!(e.uid, 1001);
    assert_eq!(
        e.to_string(),
        "re-arm refused: uid 1001 is not the daemon's user (uid 500) or root, and \
         status.rearm_group is not set"
    );
    let with = policy(Some(ops_group()));
    // The primary gid the kernel reported.
    assert_eq!(
        with.authorize(&peer(1001, 2000), no_lookup),
        Ok(RearmGrant::PrimaryGroup)
    );
    // The groups the database lists for the peer's uid.
    let mut asked = None;
    let grant = with.authorize(&peer(1001, 100), |uid| {
        asked = Some(uid);
        Ok(Some(vec![100, 27, 2000]))
    });
    assert_eq!(grant, Ok(RearmGrant::GroupMember));
    assert_eq!(asked, Some(1001), "looked up by the peer's uid");
    let e = with
        .authorize(&peer(1001, 100), |_| Ok(Some(vec![100, 27])))
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "re-arm refused: uid 1001 is not the daemon's user (uid 500), root, or a member of \
         group ops (gid 2000)"
    );
    let e = with.authorize(&peer(1001, 100), |_| Ok(None)).unwrap_err();
    assert!(e.to_string().contains("no user entry"), "{e}");
    let e = with
        .authorize(&peer(1001, 100), |_| {
            Err(std::io::Error::other("ldap down"))
        })
        .unwrap_err();
    assert!(
        e.to_string().contains("could not be read: ldap down"),
        "{e}"
    );
}

#[test]
fn the_user_database_lists_groups_of_real_users_only() {
    let groups = a1legd::status::peer::user_groups(me().uid).unwrap();
    assert!(
        groups.as_ref().is_some_and(|g| !g.is_empty()),
        "this process's user has an entry with a login group: {groups:?}"
    );
    assert_eq!(
        a1legd::status::peer::user_groups(3_999_999_999).unwrap(),
        None
    );
}

#[test]
fn the_daemons_own_user_may_rearm_over_the_socket() {
    let f = start("rearm-own");
    let r = status::request(&f.socket, &Request::Rearm).unwrap();
    assert!(r.ok, "{r:?}");
    assert_eq!(f.shared.take_request(), OperatorRequest::Rearm);
    assert_eq!(f.next_command(), Command::Rearm { by: me() });
}

/// Re-arm by another user over a real socket: refused without a group, allowed through the
/// primary gid or the user database. As root, the client runs as `nobody` (uid 65534) with
/// primary group 0, the socket's group, and the database lists nobody's login group 65534;
/// otherwise the server takes the daemon to be another user and uses this process's group.
#[test]
fn rearm_by_another_user_is_refused_unless_in_the_group_over_the_socket() {
    let is_root = me().uid == 0;
    let (daemon_uid, client_uid) = if is_root {
        (0, 65534)
    } else {
        (me().uid + 1, me().uid)
    };
    let client_gid = if is_root { 0 } else { me().gid };
    // A group only the user database knows the client is in (its login group).
    let listed_gid = if is_root { 65534 } else { me().gid };
    let client = match (is_root, ReachableA1leg::new()) {
        (true, None) => {
            eprintln!(
                "skipped: the temp directory {} is not reachable by another user, so no \
                 client can run as one (set TMPDIR to a directory others may enter)",
                std::env::temp_dir().display()
            );
            return;
        }
        (_, client) => client,
    };
    let rearm_as_client = |f: &Fixture| -> (bool, String) {
        if !is_root {
            let r = status::request(&f.socket, &Request::Rearm).unwrap();
            return (r.ok, r.error.unwrap_or_default());
        }
        let dir = f.socket.parent().unwrap();
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o750)).unwrap();
        use std::os::unix::process::CommandExt;
        let out = client
            .as_ref()
            .expect("a reachable a1leg as root")
            .command()
            .args(["status", "--rearm", "--socket"])
            .arg(&f.socket)
            .uid(client_uid)
            .gid(client_gid)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        (out.status.success(), stderr)
    };

    let f = start_with(
        "rearm-refused",
        RearmPolicy {
            daemon_uid,
            group: None,
        },
    );
    let (ok, error) = rearm_as_client(&f);
    assert!(!ok);
    assert!(
        error.contains(&format!(
            "re-arm refused: uid {client_uid} is not the daemon's user"
        )),
        "{error}"
    );
    assert_eq!(f.shared.take_request(), OperatorRequest::None);
    assert!(f.commands.try_recv().is_err());
    // Whoever may not re-arm may still stop the leg.
    let r = status::request(&f.socket, &Request::Estop { reason: "x".into() }).unwrap();
    assert!(r.ok);

    for gid in [client_gid, listed_gid] {
        let group = UnixGroup {
            name: format!("g{gid}"),
            gid,
        };
        let f = start_with(
            "rearm-group",
            RearmPolicy {
                daemon_uid,
                group: Some(group),
            },
        );
        let (ok, error) = rearm_as_client(&f);
        assert!(ok, "group {gid}: {error}");
        assert_eq!(f.shared.take_request(), OperatorRequest::Rearm);
        match f.next_command() {
            Command::Rearm { by } => assert_eq!((by.uid, by.gid), (client_uid, client_gid)),
            other => panic!("expected a re-arm, got {other:?}"),
        }
    }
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
/// `a1leg status` tells a missing daemon (no socket, or a socket nobody serves) from a path
/// that is not a socket and from a socket this user may not use (naming its owner, group and
/// mode, or the directory that keeps the user out), each with what to do.
#[test]
fn a1leg_status_tells_not_running_from_not_allowed_from_not_a_socket() {
    let status_of = |client: Process, socket: &Path| -> (Option<i32>, String) {
        let mut client = client;
        let out = client
            .args(["status", "--socket"])
            .arg(socket)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let dir = tempfile::tempdir().unwrap();

    let stale = dir.path().join("stale.sock");
    drop(UnixListener::bind(&stale).unwrap());
    for socket in [dir.path().join("missing.sock"), stale] {
        let (code, stderr) = status_of(a1leg(), &socket);
        assert_eq!(code, Some(2), "{stderr}");
        assert!(stderr.contains("the daemon is not running"), "{stderr}");
        assert!(stderr.contains("systemctl start a1legd"), "{stderr}");
        assert!(stderr.contains(&*socket.to_string_lossy()), "{stderr}");
    }

    let regular = dir.path().join("regular");
    std::fs::write(&regular, "").unwrap();
    let (code, stderr) = status_of(a1leg(), &regular);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("is not a socket but a regular file"),
        "{stderr}"
    );
    assert!(!stderr.contains("not running"), "{stderr}");

    // A running daemon's socket, mode 0660, that this client may not use.
    let f = start("not-allowed");
    let is_root = me().uid == 0;
    let reachable = ReachableA1leg::new();
    let (client, uid) = match (&reachable, is_root) {
        (Some(r), true) => {
            use std::os::unix::process::CommandExt;
            let mut c = r.command();
            c.uid(65534).gid(65534);
            (c, 65534)
        }
        (None, true) => {
            eprintln!("skipped the not-allowed cases: the temp directory is closed to others");
            return;
        }
        // The owner without write permission is refused like a stranger.
        (_, false) => {
            std::fs::set_permissions(&f.socket, std::fs::Permissions::from_mode(0o000)).unwrap();
            (a1leg(), me().uid)
        }
    };
    let socket_dir = f.socket.parent().unwrap();
    std::fs::set_permissions(socket_dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    let (code, stderr) = status_of(client, &f.socket);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "not allowed to use the status socket {}",
            f.socket.display()
        )),
        "{stderr}"
    );
    assert!(stderr.contains(&format!("you are uid {uid}")), "{stderr}");
    assert!(stderr.contains("the socket is owned by user"), "{stderr}");
    assert!(stderr.contains(&format!("(uid {})", me().uid)), "{stderr}");
    let mode = if is_root { "mode 0660" } else { "mode 0000" };
    assert!(stderr.contains(mode), "{stderr}");
    assert!(stderr.contains("added to that group"), "{stderr}");
    assert!(!stderr.contains("not running"), "{stderr}");

    // As root, a directory above the socket that the client cannot enter is named instead.
    if let Some(r) = &reachable
        && is_root
    {
        use std::os::unix::process::CommandExt;
        std::fs::set_permissions(socket_dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let mut c = r.command();
        c.uid(65534).gid(65534);
        let (code, stderr) = status_of(c, &f.socket);
        assert_eq!(code, Some(2), "{stderr}");
        assert!(
            stderr.contains(&format!(
                "the directory {} is owned by user",
                socket_dir.display()
            )),
            "{stderr}"
        );
        assert!(stderr.contains("mode 0700"), "{stderr}");
    }
}

#[test]
fn every_command_is_logged_with_who_sent_it() {
    let logs = captured_logs();
    let f = start("logged");
    let who = format!("uid={} gid={} pid={}", me().uid, me().gid, me().pid);
    let reason = format!("log check {}", me().pid);
    assert!(
        status::request(
            &f.socket,
            &Request::Estop {
                reason: reason.clone()
            }
        )
        .unwrap()
        .ok
    );
    assert!(status::request(&f.socket, &Request::Rearm).unwrap().ok);
    let estops = log_lines_with(&logs, &reason);
    assert!(
        estops
            .iter()
            .any(|l| l.contains("WARN") && l.contains("operator e-stop") && l.contains(&who)),
        "{estops:?}"
    );
    let rearms = log_lines_with(&logs, "operator re-arm");
    assert!(
        rearms
            .iter()
            .any(|l| l.contains(&who) && l.contains("allowed=")),
        "{rearms:?}"
    );
    // A refused re-arm, from credentials the test makes up.
    let stranger = Peer {
        uid: 1001,
        gid: 100,
        pid: 777_777,
    };
    let config = StatusServerConfig {
        rearm: RearmPolicy {
            daemon_uid: 500,
            group: None,
        },
        ..config_for(&f.socket)
    };
    let r = a1legd::status::answer(b"{\"cmd\":\"rearm\"}\n", Some(stranger), &config);
    assert_eq!(
        r.error.as_deref(),
        Some(
            "re-arm refused: uid 1001 is not the daemon's user (uid 500) or root, and \
             status.rearm_group is not set"
        )
    );
    let refused = log_lines_with(&logs, "pid=777777");
    assert!(
        refused
            .iter()
            .any(|l| l.contains("re-arm refused") && l.contains("uid=1001 gid=100")),
        "{refused:?}"
    );
}
