//! The status socket's server (the protocol is [`a1legd_api::status`]).
//!
//! One request line per connection, one response line, then the server closes it (what
//! `a1leg status` and `socat` clients expect; bytes after the first line are ignored).
//!
//! Clients are served concurrently: a listener thread accepts and hands each connection to
//! its own short-lived thread, at most [`MAX_CLIENTS`] at once; beyond that a new connection
//! gets `{"ok":false,"error":"too many clients"}` at once and is closed, unless the e-stop
//! request line it already sent can be read without waiting (then the listener applies and
//! answers it: clients holding every slot cannot keep an e-stop out). A connection must
//! deliver its request line within [`IO_TIMEOUT`] of being accepted (a total, so a client
//! trickling bytes cannot hold its slot longer) and take the answer within [`IO_TIMEOUT`];
//! an idle or stuck client holds only its own thread and slot, never another request.
//!
//! Re-arm and e-stop are applied here, on the connection's thread, straight into the loop's
//! wait-free [`LoopShared`]: the loop sees them at its next tick, whatever the control plane
//! is doing. The control plane is only notified (it records the e-stop's reason). Who sent a
//! command comes from the kernel (SO_PEERCRED, [`peer`]); every command is logged with it, and
//! a re-arm is refused unless [`RearmPolicy`] allows that peer.
//!
//! The operator's e-stop does not depend on any of this: the e-stop socket ([`crate::estop`])
//! has no connections to hold; `a1leg estop` and `a1leg status --estop` use it.
//!
//! The server runs on plain threads with blocking std sockets, independent of the control
//! plane's runtime: a status query and an e-stop must work even when the control plane is
//! busy reloading a configuration, and the work (one snapshot, one line) is too small for
//! async to help.
//!
//! The socket is created with mode 0660 (owner and group: the operators' group), a stale
//! socket file from a crashed run is removed at start, and a live one (another daemon
//! serving it) is refused.

pub mod peer;

use a1legd_api::status::{
    IO_TIMEOUT, MAX_CLIENTS, MAX_REQUEST_BYTES, Request, Response, StatusProvider,
    TOO_MANY_CLIENTS, parse_request,
};
use leg_loop::LoopShared;
use leg_loop::supervisor::OperatorRequest;
pub use peer::{Peer, RearmGrant, RearmPolicy, RearmRefused};
use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::Shutdown;
use std::os::fd::AsRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the control plane is told: commands the status server applied (to record), and
/// source switches to apply.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// Leave a latched fault (the supervisor ramps back to the trajectory).
    Rearm { by: Peer },
    /// Latch a fault now (damping), with the operator's reason; `by` is `None` when the
    /// peer's credentials could not be read (an e-stop is applied anyway).
    Estop { reason: String, by: Option<Peer> },
    /// Make `source` what drives `leg` (every driven leg: `None`); the control plane checks
    /// the configuration serves it.
    Source {
        source: leg_loop::names::PathSource,
        leg: Option<a1_proto::Leg>,
        by: Peer,
    },
}

/// Why the status server could not start.
#[derive(Debug, thiserror::Error)]
pub enum StatusServerError {
    #[error(transparent)]
    Socket(#[from] crate::socket_file::SocketFileError),
    #[error("cannot start the status server thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// What the server needs from the daemon.
#[derive(Clone)]
pub struct StatusServerConfig {
    pub socket_path: PathBuf,
    /// Builds the snapshot for a status request (called on the connection's thread).
    pub provider: StatusProvider,
    /// The loop's atomics: re-arm and e-stop are requested here directly.
    pub shared: Arc<LoopShared>,
    /// Told of every applied command (the control plane records them); a full or closed
    /// channel does not stop a command.
    pub commands: crossbeam_channel::Sender<Command>,
    /// Who may re-arm.
    pub rearm: RearmPolicy,
    /// The running services' counters (the recording, the live view, ROS 2, the setpoint
    /// socket), each reported next to the snapshot.
    pub parts: Vec<Arc<dyn StatusPart>>,
}

/// A service's counters in the status response: each service fills its own part, so the
/// server knows none of them.
pub trait StatusPart: Send + Sync {
    fn report(&self, response: &mut Response);
}

/// The connections being served, so that shutdown can end them and wait for their threads.
#[derive(Default)]
struct Open {
    next_id: u64,
    streams: HashMap<u64, Arc<UnixStream>>,
}

/// What the listener and the connection threads share.
struct Inner {
    config: StatusServerConfig,
    shutdown: AtomicBool,
    open: Mutex<Open>,
    /// Signalled whenever a connection ends.
    closed: Condvar,
}

impl Inner {
    fn open(&self) -> MutexGuard<'_, Open> {
        self.open.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// A connection's place among the open ones; freed when its thread ends (also on a panic).
struct Slot {
    inner: Arc<Inner>,
    id: u64,
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.inner.open().streams.remove(&self.id);
        self.inner.closed.notify_all();
    }
}

/// The running server. Dropping it (or [`StatusServer::shutdown`]) stops the threads and
/// removes the socket file.
pub struct StatusServer {
    path: PathBuf,
    inner: Arc<Inner>,
    /// The listening socket, kept to wake the blocking accept on shutdown.
    listener: UnixListener,
    thread: Option<JoinHandle<()>>,
}

impl StatusServer {
    /// Binds the socket and starts serving on a new thread.
    pub fn start(config: StatusServerConfig) -> Result<StatusServer, StatusServerError> {
        let path = config.socket_path.clone();
        let listener = bind_socket(&path)?;
        let waker =
            listener
                .try_clone()
                .map_err(|source| crate::socket_file::SocketFileError::Bind {
                    what: "status socket",
                    path: path.clone(),
                    source,
                })?;
        let inner = Arc::new(Inner {
            config,
            shutdown: AtomicBool::new(false),
            open: Mutex::new(Open::default()),
            closed: Condvar::new(),
        });
        let served = inner.clone();
        let thread = std::thread::Builder::new()
            .name("a1legd-status".into())
            .stack_size(crate::rt::STATUS_THREAD_STACK)
            .spawn(move || serve(listener, served))
            .map_err(StatusServerError::Thread)?;
        Ok(StatusServer {
            path,
            inner,
            listener: waker,
            thread: Some(thread),
        })
    }

    /// Connections being served now.
    pub fn open_connections(&self) -> usize {
        self.inner.open().streams.len()
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Stops serving and removes the socket file.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        if let Some(thread) = self.thread.take() {
            self.inner.shutdown.store(true, Ordering::Release);
            // Wake the blocking accept: shutting the listening socket down makes accept
            // fail at once (the socket file may already be gone, so connecting to it
            // would not do).
            // SAFETY: shutdown(2) on a descriptor this struct owns; no memory is involved.
            unsafe {
                libc::shutdown(self.listener.as_raw_fd(), libc::SHUT_RDWR);
            }
            let _ = thread.join();
            // End the connections still open (their reads and writes return at once), and
            // wait for their threads, so nothing is served after shutdown returns. The wait
            // is bounded in case a provider call hangs.
            let open = self.inner.open();
            for stream in open.streams.values() {
                let _ = stream.shutdown(Shutdown::Both);
            }
            let (open, _) = self
                .inner
                .closed
                .wait_timeout_while(open, 2 * IO_TIMEOUT, |o| !o.streams.is_empty())
                .unwrap_or_else(PoisonError::into_inner);
            if !open.streams.is_empty() {
                tracing::warn!(
                    open = open.streams.len(),
                    "status connections still open at shutdown"
                );
            }
            drop(open);
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

impl Drop for StatusServer {
    fn drop(&mut self) {
        self.stop();
    }
}

fn bind_socket(path: &Path) -> Result<UnixListener, StatusServerError> {
    // Anything that accepts a connection serves it.
    let serving = |p: &Path| Ok(UnixStream::connect(p).is_ok());
    Ok(crate::socket_file::bind(
        path,
        "status socket",
        serving,
        |p| UnixListener::bind(p),
    )?)
}

fn serve(listener: UnixListener, inner: Arc<Inner>) {
    for stream in listener.incoming() {
        if inner.shutdown.load(Ordering::Acquire) {
            break;
        }
        match stream {
            Ok(stream) => admit(stream, &inner),
            Err(e) => {
                // E.g. out of descriptors: back off instead of spinning.
                tracing::warn!(error = %e, "status socket accept failed");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

/// Hands a new connection to its own thread, or refuses it when too many are open.
fn admit(stream: UnixStream, inner: &Arc<Inner>) {
    let stream = Arc::new(stream);
    let id = {
        let mut open = inner.open();
        if open.streams.len() >= MAX_CLIENTS {
            None
        } else {
            let id = open.next_id;
            open.next_id += 1;
            open.streams.insert(id, stream.clone());
            Some(id)
        }
    };
    let Some(id) = id else {
        if !estop_beyond_the_limit(&stream, &inner.config) {
            tracing::warn!(
                limit = MAX_CLIENTS,
                "status connection refused: too many clients"
            );
            refuse(&stream, TOO_MANY_CLIENTS);
        }
        return;
    };
    let slot = Slot {
        inner: inner.clone(),
        id,
    };
    let conn = stream.clone();
    let spawned = std::thread::Builder::new()
        .name("a1legd-status-conn".into())
        .stack_size(crate::rt::STATUS_THREAD_STACK)
        .spawn(move || {
            if let Err(e) = serve_connection(&conn, &slot.inner.config) {
                tracing::debug!(error = %e, "status client");
            }
            drop(slot);
        });
    if let Err(e) = spawned {
        // The closure, and with it the slot, is gone: only the answer is left to give.
        tracing::warn!(error = %e, "cannot start a status connection thread");
        refuse(
            &stream,
            "the status server cannot take a connection now, try again",
        );
    }
}

/// Serves a connection beyond the limit whose first line, already received, is an e-stop:
/// clients holding every slot must not keep the leg running. Only what has arrived is read,
/// without waiting, so the listener is never held up; anything else is refused as usual
/// (and a client that has not written its e-stop yet sends it again).
fn estop_beyond_the_limit(stream: &UnixStream, config: &StatusServerConfig) -> bool {
    if stream.set_nonblocking(true).is_err() {
        return false;
    }
    let mut buf = [0u8; MAX_REQUEST_BYTES];
    let Ok(n) = (&*stream).read(&mut buf) else {
        return false;
    };
    let Some(end) = buf[..n].iter().position(|&b| b == b'\n') else {
        return false;
    };
    let Ok(Request::Estop { reason }) = parse_request(&buf[..=end]) else {
        return false;
    };
    let response = estop(reason, peer_credentials_or_log(stream), config);
    // A fresh connection's buffer is empty: the short line fits without waiting.
    let _ = (&*stream).write_all(&encode(&response));
    let _ = stream.shutdown(Shutdown::Write);
    true
}

/// Answers an error and closes, without ever blocking the listener.
fn refuse(stream: &UnixStream, error: &str) {
    // A fresh connection's buffer is empty, so the short line fits; non-blocking all the same.
    let _ = stream.set_nonblocking(true);
    let _ = (&*stream).write_all(&encode(&Response::error(error)));
    // The client reads the line, then the end; its request is never read.
    let _ = stream.shutdown(Shutdown::Write);
}

/// What the client sent before the connection's deadline.
enum Received {
    /// A line (with its newline), or everything sent before the client closed.
    Line(Vec<u8>),
    TooLong,
    TimedOut,
}

/// Reads one request line; the whole line must arrive by `deadline`.
fn read_request(mut stream: &UnixStream, deadline: Instant) -> std::io::Result<Received> {
    let mut line = Vec::new();
    let mut chunk = [0u8; 1024];
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(Received::TimedOut);
        }
        stream.set_read_timeout(Some(left))?;
        let n = match stream.read(&mut chunk) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(Received::TimedOut);
            }
            Err(e) => return Err(e),
        };
        if n == 0 {
            return Ok(Received::Line(line));
        }
        let got = &chunk[..n];
        if let Some(end) = got.iter().position(|&b| b == b'\n') {
            line.extend_from_slice(&got[..=end]);
            return Ok(if line.len() > MAX_REQUEST_BYTES {
                Received::TooLong
            } else {
                Received::Line(line)
            });
        }
        line.extend_from_slice(got);
        if line.len() > MAX_REQUEST_BYTES {
            return Ok(Received::TooLong);
        }
    }
}

fn serve_connection(stream: &UnixStream, config: &StatusServerConfig) -> std::io::Result<()> {
    let deadline = Instant::now() + IO_TIMEOUT;
    let peer = peer_credentials_or_log(stream);
    stream.set_write_timeout(Some(IO_TIMEOUT))?;
    let response = match read_request(stream, deadline)? {
        Received::Line(line) => answer(&line, peer, config),
        Received::TooLong => Response::error(format!(
            "request longer than {MAX_REQUEST_BYTES} bytes; expected one JSON line"
        )),
        Received::TimedOut => Response::error(format!(
            "no complete request line within {} s; expected one JSON line",
            IO_TIMEOUT.as_secs_f64()
        )),
    };
    let mut out = stream;
    out.write_all(&encode(&response))?;
    out.flush()
}

fn peer_credentials_or_log(stream: &UnixStream) -> Option<Peer> {
    match peer::peer_credentials(stream) {
        Ok(p) => Some(p),
        Err(e) => {
            tracing::warn!(error = %e, "cannot read the status client's credentials");
            None
        }
    }
}

fn encode(response: &Response) -> Vec<u8> {
    let mut text = serde_json::to_vec(response).unwrap_or_else(|e| {
        format!("{{\"ok\":false,\"error\":\"cannot encode the response: {e}\"}}").into_bytes()
    });
    text.push(b'\n');
    text
}

/// The response to one request line from `peer` (`None`: its credentials are unknown).
/// Commands take effect here: an e-stop is requested from the loop before anything else.
pub fn answer(line: &[u8], peer: Option<Peer>, config: &StatusServerConfig) -> Response {
    let request = match parse_request(line) {
        Ok(r) => r,
        Err(e) => return Response::error(e),
    };
    match request {
        Request::Status => {
            let mut response = Response {
                ok: true,
                status: Some((config.provider)()),
                ..Response::default()
            };
            for part in &config.parts {
                part.report(&mut response);
            }
            response
        }
        Request::Estop { reason } => estop(reason, peer, config),
        Request::Rearm => rearm(peer, config),
        Request::Source { source, leg } => switch_source(source, leg, peer, config),
    }
}

/// A source switch moves the leg like a re-arm does: the same clients may ask for it.
fn switch_source(
    source: leg_loop::names::PathSource,
    leg: Option<a1_proto::Leg>,
    peer: Option<Peer>,
    config: &StatusServerConfig,
) -> Response {
    let Some(p) = peer else {
        return Response::error("source refused: the client's credentials could not be read");
    };
    if let Err(refused) = config.rearm.authorize(&p, peer::user_groups) {
        tracing::warn!(
            uid = p.uid,
            gid = p.gid,
            pid = p.pid,
            "source switch: {refused}"
        );
        return Response::error(refused.to_string().replacen("re-arm", "source", 1));
    }
    if config.shared.finished() {
        return Response::error(
            "source refused: the control loop has ended (the daemon is shutting down)",
        );
    }
    if config
        .commands
        .try_send(Command::Source { source, leg, by: p })
        .is_err()
    {
        return Response::error("source refused: the control plane is not taking commands");
    }
    Response::accepted("source")
}

fn estop(reason: String, peer: Option<Peer>, config: &StatusServerConfig) -> Response {
    // First, before logging or answering: nothing may delay the stop.
    config.shared.request(OperatorRequest::Estop);
    let reason = if reason.trim().is_empty() {
        "operator e-stop".to_string()
    } else {
        reason
    };
    match peer {
        Some(p) => {
            tracing::warn!(uid = p.uid, gid = p.gid, pid = p.pid, %reason, "operator e-stop")
        }
        None => tracing::warn!(%reason, "operator e-stop from a client of unknown credentials"),
    }
    if config.shared.finished() {
        return Response::error(
            "estop refused: the control loop has ended (the daemon is shutting down)",
        );
    }
    notify(config, Command::Estop { reason, by: peer });
    Response::accepted("estop")
}

fn rearm(peer: Option<Peer>, config: &StatusServerConfig) -> Response {
    let Some(p) = peer else {
        tracing::warn!("operator re-arm refused: the client's credentials could not be read");
        return Response::error("re-arm refused: the client's credentials could not be read");
    };
    let grant = match config.rearm.authorize(&p, peer::user_groups) {
        Ok(g) => g,
        Err(refused) => {
            tracing::warn!(uid = p.uid, gid = p.gid, pid = p.pid, "operator {refused}");
            return Response::error(refused.to_string());
        }
    };
    if config.shared.finished() {
        return Response::error(
            "rearm refused: the control loop has ended (the daemon is shutting down)",
        );
    }
    config.shared.request(OperatorRequest::Rearm);
    tracing::info!(
        uid = p.uid,
        gid = p.gid,
        pid = p.pid,
        allowed = %grant.as_str(),
        "operator re-arm"
    );
    notify(config, Command::Rearm { by: p });
    Response::accepted("rearm")
}

fn notify(config: &StatusServerConfig, command: Command) {
    if let Err(e) = config.commands.try_send(command) {
        // Already applied; only the control plane's record of it is lost.
        tracing::debug!(error = %e, "control plane not told of an operator command");
    }
}
