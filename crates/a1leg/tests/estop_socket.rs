//! The e-stop socket with a real `LoopShared`: every datagram, whatever it holds, latches
//! the e-stop and is answered and counted; hostile local clients (stuck, reconnecting,
//! flooding either socket with garbage) delay no operator e-stop; the path works with the
//! status server entirely blocked; socket mode, stale and foreign files; `a1leg estop` and
//! `a1leg status --estop` with and without a daemon.

mod support;
use a1legd::estop::{EstopService, EstopServiceConfig, EstopServiceError};
use a1legd::socket_file::SocketFileError;
use a1legd::status::{Command, Peer, RearmPolicy, StatusServer, StatusServerConfig};
use a1legd_api::estop::{self, EstopError, MAX_REASON_BYTES};
use a1legd_api::status::{self, MAX_CLIENTS, StatusProvider, StatusSnapshot};
use leg_loop::LoopShared;
use leg_loop::supervisor::OperatorRequest;
use std::io::{Read, Write};
use std::os::linux::net::SocketAddrExt;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{SocketAddr, UnixDatagram, UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::Command as Process;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use support::{captured_logs, log_lines_with};

struct Fixture {
    status_socket: PathBuf,
    estop_socket: PathBuf,
    estop: Option<EstopService>,
    status: Option<StatusServer>,
    shared: Arc<LoopShared>,
    commands: crossbeam_channel::Receiver<Command>,
    commands_tx: crossbeam_channel::Sender<Command>,
    // Last: the directory goes after the servers have shut down.
    _dir: tempfile::TempDir,
}

fn provider() -> StatusProvider {
    Arc::new(StatusSnapshot::default)
}

/// A directory with the e-stop service running in it, and no status server.
fn start_estop_only(tag: &str) -> Fixture {
    let dir = tempfile::Builder::new().prefix(tag).tempdir().unwrap();
    let status_socket = dir.path().join("status.sock");
    let estop_socket = estop::socket_beside(&status_socket);
    let shared = Arc::new(LoopShared::new());
    let (tx, rx) = crossbeam_channel::unbounded();
    let service = EstopService::start(EstopServiceConfig {
        socket_path: estop_socket.clone(),
        shared: shared.clone(),
        commands: tx.clone(),
    })
    .unwrap();
    Fixture {
        status_socket,
        estop_socket,
        estop: Some(service),
        status: None,
        shared,
        commands: rx,
        commands_tx: tx,
        _dir: dir,
    }
}

/// Both services, as the daemon runs them.
fn start_both(tag: &str) -> Fixture {
    let mut f = start_estop_only(tag);
    f.status = Some(start_status_server(&f));
    f
}

fn start_status_server(f: &Fixture) -> StatusServer {
    StatusServer::start(StatusServerConfig {
        socket_path: f.status_socket.clone(),
        provider: provider(),
        shared: f.shared.clone(),
        commands: f.commands_tx.clone(),
        rearm: RearmPolicy::for_this_process(None),
        parts: Vec::new(),
    })
    .unwrap()
}

impl Fixture {
    fn service(&self) -> &EstopService {
        self.estop.as_ref().unwrap()
    }

    fn next_command(&self) -> Command {
        self.commands
            .recv_timeout(Duration::from_secs(10))
            .expect("a command reported to the control plane")
    }

    fn next_estop_reason(&self) -> String {
        match self.next_command() {
            Command::Estop { reason, .. } => reason,
            other => panic!("expected an e-stop, got {other:?}"),
        }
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

/// A datagram socket with an abstract address of its own, so the daemon can answer it.
fn bound_socket() -> UnixDatagram {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let name = format!(
        "a1leg-estop-test-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    );
    UnixDatagram::bind_addr(&SocketAddr::from_abstract_name(name).unwrap()).unwrap()
}

/// A client that sends to `path` and reads what comes back (from any socket: the daemon
/// answers from a socket of the answer's own).
struct RawClient {
    socket: UnixDatagram,
    path: PathBuf,
}

impl RawClient {
    fn send(&self, payload: &[u8]) -> std::io::Result<usize> {
        self.socket.send_to(payload, &self.path)
    }
}

fn raw_client(path: &Path) -> RawClient {
    RawClient {
        socket: bound_socket(),
        path: path.to_path_buf(),
    }
}

fn read_answer(client: &RawClient) -> serde_json::Value {
    let socket = &client.socket;
    socket
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut buf = [0u8; 4096];
    let n = socket.recv(&mut buf).expect("an answer");
    assert!(buf[..n].ends_with(b"\n"), "one line");
    serde_json::from_slice(&buf[..n]).unwrap()
}

fn a1leg() -> Process {
    Process::new(env!("CARGO_BIN_EXE_a1leg"))
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

// ---- what a datagram does ----

#[test]
fn an_estop_is_requested_answered_and_reported_with_its_sender() {
    let f = start_estop_only("estop-basic");
    let answer = estop::send(&f.estop_socket, "hand near the calf").unwrap();
    assert!(answer.response.ok, "{answer:?}");
    assert_eq!(answer.response.accepted.as_deref(), Some("estop"));
    assert!(answer.response.id.is_some(), "its id echoed: {answer:?}");
    assert_eq!(answer.sent, 1);
    // Requested before the answer: the loop's next tick sees it.
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    assert_eq!(
        f.next_command(),
        Command::Estop {
            reason: "hand near the calf".into(),
            by: Some(me()),
        }
    );
    let c = f.service().counters();
    assert_eq!((c.received, c.answered, c.unlogged), (1, 1, 0), "{c:?}");
    // A re-arm after it does not replace it before the loop saw it.
    estop::send(&f.estop_socket, "again").unwrap();
    f.shared.request(OperatorRequest::Rearm);
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
}

/// Anyone may send to the client's socket; it takes only the answer with its own id.
#[test]
fn the_client_takes_only_the_answer_carrying_its_id() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estop.sock");
    let fake_daemon = UnixDatagram::bind(&path).unwrap();
    let answering = std::thread::spawn(move || {
        let mut buf = [0u8; 1024];
        let (n, from) = fake_daemon.recv_from(&mut buf).unwrap();
        let payload = String::from_utf8(buf[..n].to_vec()).unwrap();
        let (reason, id) = estop::split_id(&payload);
        assert_eq!(reason, "check the id");
        let id = id.expect("the client sends an id").to_string();
        // Someone else's answers first: no id, another id, not JSON.
        let stranger = UnixDatagram::unbound().unwrap();
        for fake in [
            r#"{"ok":true,"accepted":"fake"}"#.to_string(),
            r#"{"ok":true,"accepted":"fake","id":"0123"}"#.to_string(),
            "garbage".to_string(),
            format!(r#"{{"ok":true,"accepted":"estop","id":"{id}"}}"#),
        ] {
            stranger.send_to_addr(fake.as_bytes(), &from).unwrap();
        }
    });
    let answer = estop::send(&path, "check the id").unwrap();
    assert_eq!(answer.response.accepted.as_deref(), Some("estop"));
    answering.join().unwrap();
}

#[test]
fn every_datagram_is_an_estop_whatever_it_holds_and_is_counted() {
    let f = start_estop_only("estop-garbage");
    let client = raw_client(&f.estop_socket);
    let oversized = "y".repeat(10_000);
    let cases: [(&[u8], &str); 5] = [
        (b"", "operator e-stop"),
        (b"\xff\xfe\x00garbage", "not UTF-8 text"),
        (b"{\"cmd\":\"status\"}", "{\"cmd\":\"status\"}"),
        (b"line one\nline two\x07", "line one line two"),
        (oversized.as_bytes(), "yyyy"),
    ];
    for (i, (payload, reason)) in cases.iter().enumerate() {
        assert_eq!(f.shared.take_request(), OperatorRequest::None);
        client.send(payload).unwrap();
        let answer = read_answer(&client);
        assert_eq!(answer["accepted"], "estop", "case {i}: {answer}");
        assert_eq!(
            f.shared.take_request(),
            OperatorRequest::Estop,
            "case {i} latched the e-stop"
        );
        let got = f.next_estop_reason();
        assert!(got.contains(reason), "case {i}: {got:?}");
        assert!(
            got.len() <= MAX_REASON_BYTES,
            "case {i}: {} bytes",
            got.len()
        );
        assert!(!got.contains('\n'), "case {i}: one log line: {got:?}");
    }
    let c = f.service().counters();
    assert_eq!(c.received, 5, "{c:?}");
    assert_eq!((c.empty, c.not_text, c.oversized), (1, 1, 1), "{c:?}");
    assert_eq!(c.answered, 5, "{c:?}");

    // A sender without an address stops the robot too; there is nothing to answer.
    let unbound = UnixDatagram::unbound().unwrap();
    unbound.send_to(b"from nowhere", &f.estop_socket).unwrap();
    wait_until("the unbound sender's datagram is read", || {
        f.service().counters().received == 6
    });
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    assert_eq!(f.service().counters().unanswerable, 1);
    assert_eq!(f.next_estop_reason(), "from nowhere");
}

#[test]
fn a_flood_is_logged_and_reported_within_a_budget_and_every_datagram_counted() {
    let f = start_estop_only("estop-budget");
    let client = raw_client(&f.estop_socket);
    for i in 0..200 {
        client.send(format!("flood {i}").as_bytes()).unwrap();
        // Read the answers as they come, so none is dropped.
        read_answer(&client);
    }
    // The last one's answer can arrive before the service has counted it.
    let mut reported = 0u64;
    wait_until("every datagram is counted, and logged or not", || {
        reported += f.commands.try_iter().count() as u64;
        let c = f.service().counters();
        c.answered == 200 && reported + c.unlogged == 200
    });
    let c = f.service().counters();
    assert_eq!(c.received, 200, "{c:?}");
    // The burst, and what the rate added while the test sent (a slow machine: a few).
    assert!((20..150).contains(&reported), "{reported} reported: {c:?}");
}

#[test]
fn once_the_loop_has_ended_an_estop_is_answered_with_an_error() {
    let f = start_estop_only("estop-finished");
    f.shared.set_finished();
    let answer = estop::send(&f.estop_socket, "late").unwrap();
    assert!(!answer.response.ok);
    assert!(
        answer.response.error.unwrap().contains("shutting down"),
        "an e-stop the loop can no longer apply is not reported as accepted"
    );
    assert!(f.commands.try_recv().is_err(), "nothing reported");
    let out = a1leg()
        .args(["estop", "late", "--socket"])
        .arg(&f.status_socket)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("refused the e-stop"),
        "{}",
        text(&out.stderr)
    );
}

// ---- the socket file ----

#[test]
fn the_socket_has_mode_0660_and_is_removed_at_shutdown() {
    let mut f = start_estop_only("estop-mode");
    let meta = std::fs::symlink_metadata(&f.estop_socket).unwrap();
    assert!(meta.file_type().is_socket());
    assert_eq!(meta.permissions().mode() & 0o777, 0o660);
    assert_eq!(f.estop_socket.file_name().unwrap(), "estop.sock");
    assert_eq!(f.estop_socket.parent(), f.status_socket.parent());
    // The thread is blocked in its receive: shutdown wakes it at once.
    let t = Instant::now();
    f.estop.take().unwrap().shutdown();
    assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
    assert!(!f.estop_socket.exists(), "socket file removed");
    let err = estop::send(&f.estop_socket, "x").unwrap_err();
    assert!(matches!(err, EstopError::Missing { .. }), "{err}");
    assert_eq!(f.shared.take_request(), OperatorRequest::None);
}

fn config_for(path: &Path) -> EstopServiceConfig {
    let (tx, _) = crossbeam_channel::unbounded();
    EstopServiceConfig {
        socket_path: path.to_path_buf(),
        shared: Arc::new(LoopShared::new()),
        commands: tx,
    }
}

#[test]
fn a_stale_socket_is_replaced_a_live_one_and_other_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("estop.sock");
    // Left by a crashed run: a datagram socket bound, then closed; or a stream socket.
    for stale in ["datagram", "stream"] {
        if stale == "datagram" {
            drop(UnixDatagram::bind(&path).unwrap());
        } else {
            drop(UnixListener::bind(&path).unwrap());
        }
        assert!(path.exists());
        let service = EstopService::start(config_for(&path)).unwrap();
        assert!(estop::send(&path, "x").unwrap().response.ok, "{stale}");
        // A second daemon is refused and leaves the first one serving.
        let err = EstopService::start(config_for(&path)).err().unwrap();
        assert!(
            matches!(
                err,
                EstopServiceError::Socket(SocketFileError::InUse { .. })
            ),
            "{err}"
        );
        assert!(err.to_string().contains("already running"), "{err}");
        assert!(estop::send(&path, "x").unwrap().response.ok);
        service.shutdown();
        assert!(!path.exists());
    }

    // A live socket of another kind is not ours to remove.
    let listener = UnixListener::bind(&path).unwrap();
    let err = EstopService::start(config_for(&path)).err().unwrap();
    assert!(
        matches!(
            err,
            EstopServiceError::Socket(SocketFileError::Probe { .. })
        ),
        "{err}"
    );
    drop(listener);
    std::fs::remove_file(&path).unwrap();

    std::fs::write(&path, "keep me").unwrap();
    let err = EstopService::start(config_for(&path)).err().unwrap();
    assert!(
        matches!(
            err,
            EstopServiceError::Socket(SocketFileError::NotASocket { .. })
        ),
        "{err}"
    );
    let message = err.to_string();
    assert!(
        message.contains(&*path.to_string_lossy()) && message.contains("not a socket"),
        "{message}"
    );
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "keep me");

    let missing = dir.path().join("no-such-dir").join("estop.sock");
    let err = EstopService::start(config_for(&missing)).err().unwrap();
    assert!(
        matches!(
            err,
            EstopServiceError::Socket(SocketFileError::MissingDirectory { .. })
        ),
        "{err}"
    );
}

// ---- the clients ----

#[test]
fn a1leg_estop_stops_and_the_daemon_knows_who_sent_it() {
    let f = start_estop_only("estop-cli");
    let child = a1leg()
        .args(["estop", "cable caught", "--socket"])
        .arg(&f.status_socket)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id() as i32;
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("e-stop accepted"), "{stdout}");
    assert!(
        stdout.contains(&*f.estop_socket.to_string_lossy()),
        "{stdout}"
    );
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    // The kernel's record of the sending process (SCM_CREDENTIALS).
    assert_eq!(
        f.next_command(),
        Command::Estop {
            reason: "cable caught".into(),
            by: Some(Peer { pid, ..me() }),
        }
    );
    // Without a reason.
    let out = a1leg()
        .args(["estop", "--socket"])
        .arg(&f.status_socket)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(f.next_estop_reason(), "operator e-stop");
}

#[test]
fn a1leg_status_estop_goes_over_the_estop_socket() {
    let f = start_both("estop-status-cli");
    let out = a1leg()
        .args(["status", "--estop", "via status", "--json", "--socket"])
        .arg(&f.status_socket)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["accepted"], "estop");
    assert_eq!(f.service().counters().received, 1, "the datagram path");
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    assert_eq!(f.next_estop_reason(), "via status");
}

#[test]
fn without_an_estop_socket_the_clients_use_the_status_socket_of_an_older_daemon() {
    let mut f = start_both("estop-fallback");
    f.estop.take().unwrap().shutdown();
    let out = a1leg()
        .args(["estop", "old daemon", "--socket"])
        .arg(&f.status_socket)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains(&*f.status_socket.to_string_lossy()),
        "{}",
        text(&out.stdout)
    );
    assert_eq!(f.shared.take_request(), OperatorRequest::Estop);
    assert_eq!(f.next_estop_reason(), "old daemon");
}

#[test]
fn a1leg_estop_without_a_daemon_exits_non_zero_naming_the_sockets() {
    let dir = tempfile::tempdir().unwrap();
    let status_socket = dir.path().join("status.sock");
    let estop_socket = estop::socket_beside(&status_socket);
    let run = || {
        let out = a1leg()
            .args(["estop", "x", "--socket"])
            .arg(&status_socket)
            .output()
            .unwrap();
        (out.status.code(), text(&out.stderr))
    };
    // Nothing at all.
    let (code, stderr) = run();
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("not running"), "{stderr}");
    assert!(
        stderr.contains(&*estop_socket.to_string_lossy()),
        "{stderr}"
    );
    assert!(
        stderr.contains(&*status_socket.to_string_lossy()),
        "{stderr}"
    );

    // A stale e-stop socket file (a crashed daemon).
    drop(UnixDatagram::bind(&estop_socket).unwrap());
    let (code, stderr) = run();
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("nothing is serving the e-stop socket")
            && stderr.contains(&*estop_socket.to_string_lossy()),
        "{stderr}"
    );
    std::fs::remove_file(&estop_socket).unwrap();

    // A socket that takes the datagrams and never answers.
    let silent = UnixDatagram::bind(&estop_socket).unwrap();
    let t = Instant::now();
    let (code, stderr) = run();
    let took = t.elapsed();
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("did not answer") && stderr.contains(&*estop_socket.to_string_lossy()),
        "{stderr}"
    );
    assert!(took >= estop::ANSWER_TIMEOUT, "gave up after {took:?}");
    // It sent again while it waited.
    silent.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 64];
    let mut sent = 0;
    while silent.recv(&mut buf).is_ok() {
        sent += 1;
    }
    assert!(sent > 1, "sent {sent} times");

    // Not allowed to write the socket (as root, everything is allowed).
    if me().uid != 0 {
        std::fs::set_permissions(&estop_socket, std::fs::Permissions::from_mode(0o000)).unwrap();
        let (code, stderr) = run();
        assert_eq!(code, Some(2), "{stderr}");
        assert!(stderr.contains("not allowed"), "{stderr}");
    }
}

// ---- hostile clients ----

/// The status server can be entirely stuck (here: a listener that never accepts, every
/// connection waiting in its backlog): the e-stop path shares nothing with it.
#[test]
fn the_estop_works_while_the_status_socket_is_blocked() {
    let f = start_estop_only("estop-blocked");
    let never_accepts = UnixListener::bind(&f.status_socket).unwrap();
    let waiting: Vec<UnixStream> = (0..16)
        .filter_map(|_| UnixStream::connect(&f.status_socket).ok())
        .collect();
    assert!(!waiting.is_empty());
    for args in [
        &["estop", "blocked"][..],
        &["status", "--estop", "blocked"][..],
    ] {
        let t = Instant::now();
        let out = a1leg()
            .args(args)
            .arg("--socket")
            .arg(&f.status_socket)
            .output()
            .unwrap();
        assert!(out.status.success(), "{args:?}: {}", text(&out.stderr));
        assert_eq!(f.shared.take_request(), OperatorRequest::Estop, "{args:?}");
        assert_eq!(f.next_estop_reason(), "blocked");
        // `status --estop` then asks the blocked socket for the state, and gives up.
        println!(
            "a1leg {args:?} with the status socket blocked: {:?}",
            t.elapsed()
        );
    }
    drop((waiting, never_accepts));
}

/// Hostile local clients, each on its own thread until `stop` is set.
struct Hostiles {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    /// Garbage datagrams the flooders got through.
    datagrams: Arc<AtomicU64>,
    /// Connections the status-socket clients made.
    connections: Arc<AtomicU64>,
}

impl Hostiles {
    fn new() -> Hostiles {
        Hostiles {
            stop: Arc::new(AtomicBool::new(false)),
            threads: Vec::new(),
            datagrams: Arc::new(AtomicU64::new(0)),
            connections: Arc::new(AtomicU64::new(0)),
        }
    }

    fn spawn(&mut self, body: impl FnOnce(Arc<AtomicBool>) + Send + 'static) {
        let stop = self.stop.clone();
        self.threads.push(std::thread::spawn(move || body(stop)));
    }

    /// Clients that connect, never finish a request, and connect again whenever the server
    /// closes them (at its timeout, or at once when it is full).
    fn stuck_status_clients(&mut self, socket: &Path, n: usize) {
        for _ in 0..n {
            let socket = socket.to_path_buf();
            let connections = self.connections.clone();
            self.spawn(move |stop| {
                let mut buf = [0u8; 256];
                while !stop.load(Ordering::Relaxed) {
                    let Ok(mut stream) = UnixStream::connect(&socket) else {
                        std::thread::sleep(Duration::from_millis(1));
                        continue;
                    };
                    connections.fetch_add(1, Ordering::Relaxed);
                    // Half a request, then silence.
                    let _ = stream.write_all(b"{\"cmd\":");
                    let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
                    while !stop.load(Ordering::Relaxed) {
                        match stream.read(&mut buf) {
                            Ok(0) => break,
                            Ok(_) => {}
                            Err(e)
                                if matches!(
                                    e.kind(),
                                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                                ) => {}
                            Err(_) => break,
                        }
                    }
                }
            });
        }
    }

    /// A client that connects as fast as it can and sends garbage lines.
    fn status_garbage_flood(&mut self, socket: &Path) {
        let socket = socket.to_path_buf();
        let connections = self.connections.clone();
        self.spawn(move |stop| {
            let mut i = 0u64;
            let mut buf = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let Ok(mut stream) = UnixStream::connect(&socket) else {
                    continue;
                };
                connections.fetch_add(1, Ordering::Relaxed);
                i += 1;
                let line = match i % 3 {
                    0 => b"\xff\xfe garbage\n".to_vec(),
                    1 => vec![b'z'; 8000],
                    _ => b"{\"cmd\":\"launch\"}\n".to_vec(),
                };
                let _ = stream.set_write_timeout(Some(Duration::from_millis(100)));
                let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
                let _ = stream.write_all(&line);
                buf.clear();
                let _ = stream.read_to_end(&mut buf);
            }
        });
    }

    /// A sender of garbage datagrams of every size to the e-stop socket, which never reads
    /// the answers (its queue fills: the daemon must not wait on it). `connected`: to the
    /// e-stop socket, which lifts the limit of its queue for datagrams from that socket.
    fn estop_garbage_flood(&mut self, socket: &Path, connected: bool) {
        let client = bound_socket();
        if connected {
            client.connect(socket).unwrap();
        }
        let socket = socket.to_path_buf();
        let datagrams = self.datagrams.clone();
        self.spawn(move |stop| {
            client
                .set_write_timeout(Some(Duration::from_millis(50)))
                .unwrap();
            let junk: Vec<u8> = (0..3000u32).map(|i| (i * 7 + 3) as u8).collect();
            let mut i = 0usize;
            while !stop.load(Ordering::Relaxed) {
                i = (i * 31 + 17) % junk.len();
                let sent = if connected {
                    client.send(&junk[..i])
                } else {
                    client.send_to(&junk[..i], &socket)
                };
                if sent.is_ok() {
                    datagrams.fetch_add(1, Ordering::Relaxed);
                }
            }
        });
    }

    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads {
            t.join().unwrap();
        }
    }
}

/// Stands in for the loop: takes the request as the loop does each tick (here every
/// 50 us) and reports when it saw an e-stop.
fn loop_stand_in(
    shared: Arc<LoopShared>,
    stop: Arc<AtomicBool>,
) -> (JoinHandle<()>, crossbeam_channel::Receiver<Instant>) {
    let (tx, rx) = crossbeam_channel::unbounded();
    let thread = std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            if shared.take_request() == OperatorRequest::Estop {
                let _ = tx.send(Instant::now());
            }
            std::thread::sleep(Duration::from_micros(50));
        }
    });
    (thread, rx)
}

fn summary(what: &str, latencies: &mut [Duration]) -> (Duration, Duration) {
    latencies.sort();
    let p50 = latencies[latencies.len() / 2];
    let max = latencies[latencies.len() - 1];
    println!(
        "{what}, {} e-stops: min {:?}, p50 {p50:?}, max {max:?}",
        latencies.len(),
        latencies[0]
    );
    (p50, max)
}

/// The tester's attack and more: more stuck clients than the status server has slots, all
/// reconnecting whenever closed, a garbage flood on the status socket, then two garbage
/// floods on the e-stop socket. Every operator e-stop still gets through, the library's and
/// `a1leg estop`'s. Prints the latencies (run with `--nocapture`); single e-stops are held
/// only to a generous bound, as this runs on a loaded machine.
#[test]
fn hostile_clients_on_both_sockets_delay_no_operator_estop() {
    let f = start_both("estop-hostile");
    let mut hostiles = Hostiles::new();
    hostiles.stuck_status_clients(&f.status_socket, MAX_CLIENTS + 8);
    hostiles.status_garbage_flood(&f.status_socket);
    let server = f.status.as_ref().unwrap();
    wait_until("the stuck clients hold every slot", || {
        server.open_connections() == MAX_CLIENTS
    });
    // The attack works on the status socket: a status request waits for a free slot.
    let t = Instant::now();
    let crowded = status::request(&f.status_socket, &status::Request::Status);
    println!(
        "status request with every slot held: {:?} after {:?}",
        crowded.as_ref().map(|r| r.ok),
        t.elapsed()
    );

    // Phase 1: only the status socket is attacked; the loop's flag is ours alone.
    let stop_loop = Arc::new(AtomicBool::new(false));
    let (loop_thread, seen) = loop_stand_in(f.shared.clone(), stop_loop.clone());
    let mut to_flag = Vec::new();
    for i in 0..20 {
        // A resent e-stop may have been seen twice: start from a clean slate.
        while seen.try_recv().is_ok() {}
        let t0 = Instant::now();
        let answer = estop::send(&f.estop_socket, &format!("hostile {i}")).unwrap();
        assert!(answer.response.ok, "{answer:?}");
        let at = seen
            .recv_timeout(Duration::from_secs(10))
            .expect("the loop sees the e-stop");
        to_flag.push(at.saturating_duration_since(t0));
    }
    let (_, max_flag) = summary(
        "stuck, reconnecting and garbage status clients: send -> loop's flag",
        &mut to_flag,
    );

    // Phase 2: the e-stop socket flooded too (every garbage datagram latches the e-stop as
    // well, so the flag says nothing of ours: the answer to ours does, sent after it).
    hostiles.estop_garbage_flood(&f.estop_socket, true);
    hostiles.estop_garbage_flood(&f.estop_socket, false);
    wait_until("the floods reach the e-stop socket", || {
        hostiles.datagrams.load(Ordering::Relaxed) > 10_000
    });
    let mut to_answer = Vec::new();
    for i in 0..20 {
        let t0 = Instant::now();
        let answer = estop::send(&f.estop_socket, &format!("flooded {i}")).unwrap();
        assert!(answer.response.ok, "{answer:?}");
        to_answer.push(t0.elapsed());
        seen.recv_timeout(Duration::from_secs(10))
            .expect("the loop sees the e-stop");
    }
    let (_, max_answer) = summary(
        "and two garbage floods on the e-stop socket: send -> answer",
        &mut to_answer,
    );

    // The real binary, under all of it.
    let t = Instant::now();
    let out = a1leg()
        .args(["estop", "under attack", "--socket"])
        .arg(&f.status_socket)
        .output()
        .unwrap();
    let cli_took = t.elapsed();
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("e-stop accepted"));
    println!("a1leg estop under all of it (process start included): {cli_took:?}");
    let c = f.service().counters();
    println!(
        "e-stop socket: {} datagrams, {} answered, {} answers dropped, {} not logged one by \
         one; status socket: {} hostile connections",
        c.received,
        c.answered,
        c.answers_dropped,
        c.unlogged,
        hostiles.connections.load(Ordering::Relaxed)
    );
    hostiles.stop();
    stop_loop.store(true, Ordering::Relaxed);
    loop_thread.join().unwrap();

    // Generous bounds: a loaded 2-core machine must not make this fail.
    assert!(max_flag < Duration::from_secs(1), "{to_flag:?}");
    assert!(max_answer < Duration::from_secs(1), "{to_answer:?}");
    assert!(cli_took < Duration::from_secs(5), "{cli_took:?}");
    // The floods were real: the daemon read them all and waited on none of the flooders.
    assert!(c.received > 10_000, "{c:?}");
    assert!(c.answers_dropped > 0, "the flooders never read: {c:?}");
    assert!(c.unlogged > 0, "{c:?}");
}

// ---- logs ----

#[test]
fn an_estop_is_logged_with_who_sent_it() {
    let logs = captured_logs();
    let f = start_estop_only("estop-logged");
    let reason = format!("log check {}", me().pid);
    assert!(estop::send(&f.estop_socket, &reason).unwrap().response.ok);
    let who = format!("uid={} gid={} pid={}", me().uid, me().gid, me().pid);
    // Logged after the answer: wait for the line.
    wait_until("the e-stop is logged", || {
        log_lines_with(&logs, &reason)
            .iter()
            .any(|l| l.contains("WARN") && l.contains("operator e-stop") && l.contains(&who))
    });
}
