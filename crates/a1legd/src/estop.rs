//! The e-stop socket's service (the protocol is [`a1legd_api::estop`]): a Unix datagram
//! socket beside the status socket on which every datagram, whatever it holds, latches the
//! operator e-stop.
//!
//! It shares nothing with the status server: no connections, no slots, no listener; its own
//! plain thread blocks in `recvmsg` and, for each datagram, first requests the e-stop from
//! the loop's wait-free [`LoopShared`], then answers the sender without waiting, from a
//! socket of the answer's own (a sender that does not read gets no answer and takes no room
//! from the others' answers; the thread never blocks on it), then logs and tells
//! the control plane. Whatever other local clients do (hold the status socket, reconnect,
//! flood either socket, send garbage), the operator's datagram is read as soon as the ones
//! queued before it, and each of those stopped the robot too.
//!
//! A flood must not turn into a flood of log lines and control-plane messages: both are
//! limited to [`LOG_BURST`] at once and [`LOG_RATE`] per second; the rest are counted
//! ([`EstopCounters::unlogged`]) and the next logged line says how many were not.
//!
//! The sender's credentials come from the kernel (SO_PASSCRED: each datagram carries its
//! sender's pid, uid and gid); file descriptors a sender attaches are never kept.
//!
//! The socket is created with mode 0660 like the status socket (whoever may use that may
//! e-stop here), a stale socket file from a crashed run is replaced, a live one is refused,
//! and a file that is not a socket is left alone and refused.

use crate::status::{Command, Peer};
use a1legd_api::estop::{MAX_REASON_BYTES, split_id, truncate_reason};
use a1legd_api::status::Response;
use leg_loop::LoopShared;
use leg_loop::supervisor::OperatorRequest;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// E-stops logged (and told to the control plane) at once before the rate limit applies.
pub const LOG_BURST: f64 = 20.0;
/// E-stops logged per second in a flood.
pub const LOG_RATE: f64 = 20.0;
/// Receive buffer: longer datagrams are cut (and counted as oversized); they stop the robot
/// all the same.
const RECEIVE_BYTES: usize = 2048;

/// Why the e-stop service could not start.
#[derive(Debug, thiserror::Error)]
pub enum EstopServiceError {
    #[error(transparent)]
    Socket(#[from] crate::socket_file::SocketFileError),
    #[error("cannot ask for the senders' credentials on the e-stop socket {path}: {source}")]
    Credentials {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot start the e-stop thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// What the service needs from the daemon.
#[derive(Clone)]
pub struct EstopServiceConfig {
    pub socket_path: PathBuf,
    /// The loop's atomics: every datagram requests the e-stop here.
    pub shared: Arc<LoopShared>,
    /// Told of logged e-stops (the control plane records them); a full or closed channel
    /// does not stop an e-stop.
    pub commands: crossbeam_channel::Sender<Command>,
}

/// What the service counted since it started.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EstopCounters {
    /// Datagrams received: each one requested the e-stop.
    pub received: u64,
    /// Of those: empty, not UTF-8, or longer than the receive buffer.
    pub empty: u64,
    pub not_text: u64,
    pub oversized: u64,
    /// Answers sent, and answers dropped (the sender's queue full, or gone).
    pub answered: u64,
    pub answers_dropped: u64,
    /// Datagrams from a sender without an address (nothing to answer to).
    pub unanswerable: u64,
    /// E-stops not logged one by one (a flood beyond the log's rate).
    pub unlogged: u64,
    /// Receive calls that failed (no datagram).
    pub receive_errors: u64,
}

#[derive(Default)]
struct Stats {
    received: AtomicU64,
    empty: AtomicU64,
    not_text: AtomicU64,
    oversized: AtomicU64,
    answered: AtomicU64,
    answers_dropped: AtomicU64,
    unanswerable: AtomicU64,
    unlogged: AtomicU64,
    receive_errors: AtomicU64,
}

impl Stats {
    fn counters(&self) -> EstopCounters {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        EstopCounters {
            received: get(&self.received),
            empty: get(&self.empty),
            not_text: get(&self.not_text),
            oversized: get(&self.oversized),
            answered: get(&self.answered),
            answers_dropped: get(&self.answers_dropped),
            unanswerable: get(&self.unanswerable),
            unlogged: get(&self.unlogged),
            receive_errors: get(&self.receive_errors),
        }
    }
}

fn count(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// The running service. Dropping it (or [`EstopService::shutdown`]) stops the thread and
/// removes the socket file.
pub struct EstopService {
    path: PathBuf,
    /// The service's socket, kept to wake the blocking receive on shutdown.
    socket: UnixDatagram,
    stop: Arc<AtomicBool>,
    stats: Arc<Stats>,
    thread: Option<JoinHandle<()>>,
}

impl EstopService {
    /// Binds the socket and starts serving on a new thread.
    pub fn start(config: EstopServiceConfig) -> Result<EstopService, EstopServiceError> {
        let path = config.socket_path.clone();
        let socket = bind_socket(&path)?;
        let waker =
            socket
                .try_clone()
                .map_err(|source| crate::socket_file::SocketFileError::Bind {
                    what: "e-stop socket",
                    path: path.clone(),
                    source,
                })?;
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Stats::default());
        let thread = {
            let (stop, stats) = (stop.clone(), stats.clone());
            std::thread::Builder::new()
                .name("a1legd-estop".into())
                .stack_size(crate::rt::STATUS_THREAD_STACK)
                .spawn(move || serve(&socket, &config, &stop, &stats))
                .map_err(|e| {
                    let _ = std::fs::remove_file(&path);
                    EstopServiceError::Thread(e)
                })?
        };
        Ok(EstopService {
            path,
            socket: waker,
            stop,
            stats,
            thread: Some(thread),
        })
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the service counted so far.
    pub fn counters(&self) -> EstopCounters {
        self.stats.counters()
    }

    /// Stops serving and removes the socket file.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        let (stop, socket) = (&self.stop, &self.socket);
        let wake = || {
            stop.store(true, Ordering::Release);
            // On a shut-down socket the blocking receive returns at once. (A datagram sent to
            // wake it would be an e-stop.)
            // SAFETY: shutdown(2) on a descriptor this struct owns; no memory is involved.
            unsafe {
                libc::shutdown(socket.as_raw_fd(), libc::SHUT_RDWR);
            }
        };
        if crate::socket_file::end_serving(self.thread.take(), &self.path, wake) {
            tracing::info!(counters = ?self.stats.counters(), "e-stop socket closed");
        }
    }
}

impl Drop for EstopService {
    fn drop(&mut self) {
        self.stop();
    }
}

fn bind_socket(path: &Path) -> Result<UnixDatagram, EstopServiceError> {
    let socket = crate::socket_file::bind_datagram(path, "e-stop socket")?;
    let on: libc::c_int = 1;
    // SAFETY: SO_PASSCRED takes an int; `on` lives for the call, and the descriptor is
    // owned by `socket`.
    let rc = unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PASSCRED,
            (&raw const on).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc != 0 {
        return Err(EstopServiceError::Credentials {
            path: path.to_path_buf(),
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(socket)
}

fn serve(socket: &UnixDatagram, config: &EstopServiceConfig, stop: &AtomicBool, stats: &Stats) {
    let mut buf = vec![0u8; RECEIVE_BYTES];
    let mut budget = LogBudget::new(Instant::now());
    loop {
        let received = receive(socket, &mut buf);
        if stop.load(Ordering::Acquire) {
            break;
        }
        let datagram = match received {
            Ok(d) => d,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => {
                // No datagram: nothing was asked. Back off instead of spinning.
                count(&stats.receive_errors);
                tracing::warn!(error = %e, "e-stop socket receive failed");
                std::thread::sleep(Duration::from_millis(10));
                continue;
            }
        };
        // First, before looking at it, answering or logging: nothing may delay the stop.
        config.shared.request(OperatorRequest::Estop);
        count(&stats.received);
        let finished = config.shared.finished();
        let (reason, id) = reason_and_id(&buf[..datagram.len], datagram.truncated, stats);
        let mut response = if finished {
            Response::error(
                "estop refused: the control loop has ended (the daemon is shutting down)",
            )
        } else {
            Response::accepted("estop")
        };
        response.id = id;
        // The sender waits for the answer, nobody for the log line: answer first.
        answer(&datagram, &response, stats);
        let unlogged_before = budget.unlogged;
        if !budget.allow(Instant::now()) {
            count(&stats.unlogged);
            continue;
        }
        log_estop(&reason, datagram.sender, unlogged_before);
        if !finished
            && let Err(e) = config.commands.try_send(Command::Estop {
                reason,
                by: datagram.sender,
            })
        {
            // Already applied; only the control plane's record of it is lost.
            tracing::debug!(error = %e, "control plane not told of an operator e-stop");
        }
    }
}

fn log_estop(reason: &str, sender: Option<Peer>, unlogged_before: u64) {
    match (sender, unlogged_before) {
        (Some(p), 0) => tracing::warn!(
            uid = p.uid,
            gid = p.gid,
            pid = p.pid,
            %reason,
            "operator e-stop (e-stop socket)"
        ),
        (Some(p), n) => tracing::warn!(
            uid = p.uid,
            gid = p.gid,
            pid = p.pid,
            %reason,
            unlogged_before = n,
            "operator e-stop (e-stop socket; a flood: e-stops before it not logged one by one)"
        ),
        (None, n) => tracing::warn!(
            %reason,
            unlogged_before = n,
            "operator e-stop (e-stop socket) from a sender of unknown credentials"
        ),
    }
}

/// Log lines allowed in a flood: a token bucket of [`LOG_BURST`] filled at [`LOG_RATE`].
struct LogBudget {
    tokens: f64,
    last: Instant,
    /// E-stops not logged since the last line.
    unlogged: u64,
}

impl LogBudget {
    fn new(now: Instant) -> LogBudget {
        LogBudget {
            tokens: LOG_BURST,
            last: now,
            unlogged: 0,
        }
    }

    fn allow(&mut self, now: Instant) -> bool {
        let elapsed = now.saturating_duration_since(self.last).as_secs_f64();
        self.tokens = (self.tokens + elapsed * LOG_RATE).min(LOG_BURST);
        self.last = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            self.unlogged = 0;
            true
        } else {
            self.unlogged += 1;
            false
        }
    }
}

/// The reason a datagram gives (its text, cleaned of control characters and cut to
/// [`MAX_REASON_BYTES`]; a description of it when it is not text) and the sender's id.
fn reason_and_id(payload: &[u8], truncated: bool, stats: &Stats) -> (String, Option<String>) {
    if truncated {
        count(&stats.oversized);
    }
    let text = match std::str::from_utf8(payload) {
        Ok(t) => t,
        // Cut by the receive buffer inside a character: the text before it.
        Err(e) if truncated && e.error_len().is_none() => {
            std::str::from_utf8(&payload[..e.valid_up_to()]).unwrap_or_default()
        }
        Err(_) => {
            count(&stats.not_text);
            let reason = format!(
                "operator e-stop (a datagram of {}{} bytes, not UTF-8 text)",
                if truncated { "more than " } else { "" },
                payload.len()
            );
            return (reason, None);
        }
    };
    let (reason, id) = split_id(text);
    // One log line per e-stop, whatever the sender put in it.
    let cleaned: String = truncate_reason(reason, MAX_REASON_BYTES)
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    let cleaned = cleaned.trim();
    let reason = if cleaned.is_empty() {
        if payload.is_empty() {
            count(&stats.empty);
        }
        "operator e-stop".to_string()
    } else {
        cleaned.to_string()
    };
    (reason, id.map(str::to_string))
}

/// One received datagram (its bytes are in the caller's buffer).
struct Datagram {
    len: usize,
    /// Longer than the buffer: the rest was discarded.
    truncated: bool,
    sender: Option<Peer>,
    from: libc::sockaddr_un,
    from_len: libc::socklen_t,
}

/// Control buffer for one SCM_CREDENTIALS message, aligned for `cmsghdr`. It leaves no room
/// for descriptors: the kernel closes any a sender attaches instead of handing them over.
#[repr(C)]
struct Control {
    _align: [libc::cmsghdr; 0],
    bytes: [u8; 64],
}

fn credentials_space() -> usize {
    // SAFETY: CMSG_SPACE only computes a size.
    unsafe { libc::CMSG_SPACE(std::mem::size_of::<libc::ucred>() as u32) as usize }
}

fn receive(socket: &UnixDatagram, buf: &mut [u8]) -> std::io::Result<Datagram> {
    // SAFETY: all-zero is a valid sockaddr_un and msghdr (integers and null pointers).
    let mut from: libc::sockaddr_un = unsafe { std::mem::zeroed() };
    let mut control = Control {
        _align: [],
        bytes: [0; 64],
    };
    let mut iov = libc::iovec {
        iov_base: buf.as_mut_ptr().cast(),
        iov_len: buf.len(),
    };
    // SAFETY: as above.
    let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
    msg.msg_name = (&raw mut from).cast();
    msg.msg_namelen = std::mem::size_of::<libc::sockaddr_un>() as libc::socklen_t;
    msg.msg_iov = &raw mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.bytes.as_mut_ptr().cast();
    msg.msg_controllen = credentials_space().min(control.bytes.len()) as _;
    // SAFETY: every pointer in `msg` points to a live buffer of the length given with it;
    // the descriptor is owned by `socket` for the duration of the call.
    let n = unsafe { libc::recvmsg(socket.as_raw_fd(), &raw mut msg, libc::MSG_CMSG_CLOEXEC) };
    if n < 0 {
        return Err(std::io::Error::last_os_error());
    }
    let mut sender = None;
    // SAFETY: recvmsg filled `msg`; the CMSG macros walk its control buffer within
    // msg_controllen, and each header's length is checked before its data is read.
    unsafe {
        let mut cmsg = libc::CMSG_FIRSTHDR(&msg);
        while !cmsg.is_null() {
            let header = &*cmsg;
            let data = libc::CMSG_DATA(cmsg);
            let data_len = (header.cmsg_len as usize).saturating_sub(libc::CMSG_LEN(0) as usize);
            if header.cmsg_level == libc::SOL_SOCKET {
                if header.cmsg_type == libc::SCM_CREDENTIALS
                    && data_len >= std::mem::size_of::<libc::ucred>()
                {
                    let cred: libc::ucred = std::ptr::read_unaligned(data.cast());
                    sender = Some(Peer {
                        uid: cred.uid,
                        gid: cred.gid,
                        pid: cred.pid,
                    });
                } else if header.cmsg_type == libc::SCM_RIGHTS {
                    // Never kept: a sender must not fill the daemon's descriptor table.
                    let fds = data_len / std::mem::size_of::<libc::c_int>();
                    for i in 0..fds {
                        let fd: libc::c_int =
                            std::ptr::read_unaligned(data.cast::<libc::c_int>().add(i));
                        libc::close(fd);
                    }
                }
            }
            cmsg = libc::CMSG_NXTHDR(&msg, cmsg);
        }
    }
    let len = usize::try_from(n).unwrap_or(0).min(buf.len());
    Ok(Datagram {
        len,
        truncated: msg.msg_flags & libc::MSG_TRUNC != 0,
        sender,
        from,
        from_len: msg.msg_namelen,
    })
}

/// Sends `response` to the datagram's sender without waiting; counts what became of it.
fn answer(datagram: &Datagram, response: &Response, stats: &Stats) {
    // An unbound sender (e.g. `socat UNIX-SENDTO`) has only the family, or nothing.
    if datagram.from_len as usize <= std::mem::size_of::<libc::sa_family_t>() {
        count(&stats.unanswerable);
        return;
    }
    // A socket of its own for each answer: the kernel charges a sent datagram to its
    // socket until it is read, so a sender that never reads its answers (and connected to
    // the e-stop socket, which lifts the receiver's queue limit) would otherwise use up
    // the send buffer every answer shares and silence all of them.
    let Ok(out) = UnixDatagram::unbound() else {
        count(&stats.answers_dropped);
        return;
    };
    let mut line = serde_json::to_vec(response).unwrap_or_else(|_| b"{\"ok\":false}".to_vec());
    line.push(b'\n');
    // SAFETY: `line` and the sender's address (as recvmsg wrote it, `from_len` bytes) live
    // for the call; the descriptor is owned by `out`.
    let rc = unsafe {
        libc::sendto(
            out.as_raw_fd(),
            line.as_ptr().cast(),
            line.len(),
            libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
            (&raw const datagram.from).cast(),
            datagram.from_len,
        )
    };
    if rc < 0 {
        count(&stats.answers_dropped);
    } else {
        count(&stats.answered);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_are_text_cleaned_and_cut_or_say_what_came() {
        let stats = Stats::default();
        let reason = |payload: &[u8], truncated| reason_and_id(payload, truncated, &stats).0;
        assert_eq!(reason(b"hand near the calf", false), "hand near the calf");
        assert_eq!(reason(b"two\nlines\x1b[31m", false), "two lines [31m");
        assert_eq!(reason(b"", false), "operator e-stop");
        assert_eq!(reason(b" \n", false), "operator e-stop");
        let long = "x".repeat(1000);
        assert_eq!(reason(long.as_bytes(), true).len(), MAX_REASON_BYTES);
        assert_eq!(
            reason(&[0xff, 0xfe, 0x00], false),
            "operator e-stop (a datagram of 3 bytes, not UTF-8 text)"
        );
        // Cut by the buffer inside a two-byte character: the text before it.
        assert_eq!(reason("abcé".as_bytes()[..4].as_ref(), true), "abc");
        let c = stats.counters();
        assert_eq!((c.empty, c.not_text, c.oversized), (1, 1, 2));
        // The sender's id is not part of the reason.
        assert_eq!(
            reason_and_id(b"hand\nid=f00d", false, &stats),
            ("hand".to_string(), Some("f00d".to_string()))
        );
        assert_eq!(
            reason_and_id(b"id=f00d", false, &stats),
            ("operator e-stop".to_string(), Some("f00d".to_string()))
        );
    }

    #[test]
    fn the_log_budget_allows_a_burst_then_its_rate() {
        let t0 = Instant::now();
        let mut b = LogBudget::new(t0);
        let burst = (0..100).filter(|_| b.allow(t0)).count();
        assert_eq!(burst, LOG_BURST as usize);
        assert_eq!(b.unlogged, 100 - LOG_BURST as u64);
        // One second later: one second's worth.
        let t1 = t0 + Duration::from_secs(1);
        let later = (0..100).filter(|_| b.allow(t1)).count();
        assert_eq!(later, LOG_RATE as usize);
    }
}
