//! The e-stop socket as both ends see it: a Unix datagram socket beside the status socket
//! ([`socket_beside`]), on which **every datagram is an e-stop**, whatever it holds.
//!
//! It exists so that nothing another local client does can delay an operator's e-stop: a
//! datagram socket has no connections to hold and no slots to fill, the daemon's thread
//! latches the stop before it looks at the payload, and a flood of datagrams is a flood of
//! e-stops, so it cannot hide one.
//!
//! - The payload is the reason, as UTF-8 text (the daemon keeps at most
//!   [`MAX_REASON_BYTES`] of it; anything else still stops the robot, with a reason saying
//!   what came). It may end with a line `id=TOKEN` ([`ID_LINE`]; up to [`MAX_ID_BYTES`]
//!   letters and digits), which is not part of the reason.
//! - The daemon answers each datagram whose sender has an address with one datagram holding
//!   a status response line: `{"ok":true,"accepted":"estop","id":"TOKEN"}` (the sender's
//!   id, if it gave one), or `{"ok":false,"error":...}` once the loop has ended (see
//!   [`crate::status::Response`]). Each answer goes out on a socket of its own without
//!   waiting: a sender that does not read gets none, and takes no room from the others.
//! - Who may send: whoever may write the socket file (mode 0660, like the status socket:
//!   the daemon's user and group).
//!
//! [`send`] is the client: it sends the reason with a random id, and sends it again every
//! [`RESEND_INTERVAL`] until an answer with its id comes or [`ANSWER_TIMEOUT`] has passed.
//! Anything else that arrives on its socket (another process can send to it too) is ignored.

use crate::status::Response;
use std::io::ErrorKind;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The e-stop socket's file name, in the status socket's directory.
pub const SOCKET_NAME: &str = "estop.sock";
/// Longest reason the daemon keeps (longer ones are cut at a character boundary).
pub const MAX_REASON_BYTES: usize = 256;
/// How long the client waits for an answer before it sends the e-stop again.
pub const RESEND_INTERVAL: Duration = Duration::from_millis(20);
/// How long the client tries in all before it reports that nothing answered.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(1);
/// How the payload's last line starts when it carries the sender's id.
pub const ID_LINE: &str = "id=";
/// Longest id the daemon echoes.
pub const MAX_ID_BYTES: usize = 64;

/// Where the daemon serving `status_socket` serves its e-stop socket: [`SOCKET_NAME`] in the
/// same directory (so a client needs only the status socket's path).
pub fn socket_beside(status_socket: &Path) -> PathBuf {
    match status_socket.parent() {
        Some(dir) => dir.join(SOCKET_NAME),
        None => PathBuf::from(SOCKET_NAME),
    }
}

/// Why an e-stop sent with [`send`] was not answered.
#[derive(Debug, thiserror::Error)]
pub enum EstopError {
    #[error("there is no e-stop socket {path} (is the daemon running, and is this its socket?)")]
    Missing { path: PathBuf },
    #[error(
        "not allowed to send to the e-stop socket {path} ({source}); it is open to the \
         daemon's user and group"
    )]
    NotAllowed {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("nothing is serving the e-stop socket {path} (a stale file: is the daemon running?)")]
    NotRunning {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "the daemon did not answer the e-stop on {path} within {} s (sent {sent} times)",
        waited.as_secs_f64()
    )]
    NoAnswer {
        path: PathBuf,
        waited: Duration,
        sent: u32,
    },
    #[error("sending the e-stop to {path} failed: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// What the daemon answered, and how many datagrams it took.
#[derive(Clone, Debug, PartialEq)]
pub struct Answer {
    pub response: Response,
    /// Datagrams sent until the answer came (1 unless one went unanswered in time).
    pub sent: u32,
}

/// `reason` cut to at most `max` bytes, at a character boundary.
pub fn truncate_reason(reason: &str, max: usize) -> &str {
    if reason.len() <= max {
        return reason;
    }
    let mut end = max;
    while !reason.is_char_boundary(end) {
        end -= 1;
    }
    &reason[..end]
}

/// The payload's reason and its id, if its last line is a valid [`ID_LINE`].
pub fn split_id(payload: &str) -> (&str, Option<&str>) {
    let (reason, line) = match payload.rfind('\n') {
        Some(at) => (&payload[..at], &payload[at + 1..]),
        None => ("", payload),
    };
    match line.strip_prefix(ID_LINE) {
        Some(id)
            if !id.is_empty()
                && id.len() <= MAX_ID_BYTES
                && id.bytes().all(|b| b.is_ascii_alphanumeric()) =>
        {
            (reason, Some(id))
        }
        _ => (payload, None),
    }
}

/// Sends an e-stop with `reason` to the e-stop socket `path` and waits for the daemon's
/// answer, sending again every [`RESEND_INTERVAL`] for up to [`ANSWER_TIMEOUT`]. Every
/// datagram that arrives stops the robot, so sending again is always safe.
pub fn send(path: &Path, reason: &str) -> Result<Answer, EstopError> {
    let io = |source| EstopError::Io {
        path: path.to_path_buf(),
        source,
    };
    let refused = |source: std::io::Error| match source.kind() {
        ErrorKind::NotFound => EstopError::Missing {
            path: path.to_path_buf(),
        },
        ErrorKind::PermissionDenied => EstopError::NotAllowed {
            path: path.to_path_buf(),
            source,
        },
        ErrorKind::ConnectionRefused => EstopError::NotRunning {
            path: path.to_path_buf(),
            source,
        },
        _ => io(source),
    };
    let socket = UnixDatagram::unbound().map_err(io)?;
    autobind(&socket).map_err(io)?;
    // A daemon whose queue is full (others flooding it) takes the datagram once it has read
    // one: wait for that no longer than a resend interval, then send again.
    socket
        .set_write_timeout(Some(RESEND_INTERVAL))
        .map_err(io)?;
    let id = random_id();
    let payload = format!(
        "{}\n{ID_LINE}{id}",
        truncate_reason(reason, MAX_REASON_BYTES)
    );
    let started = Instant::now();
    let mut sent = 0u32;
    let mut answer = [0u8; 4096];
    loop {
        match socket.send_to(payload.as_bytes(), path) {
            Ok(_) => sent += 1,
            Err(e) if is_timeout(&e) || e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(refused(e)),
        }
        let resend_at = (Instant::now() + RESEND_INTERVAL).min(started + ANSWER_TIMEOUT);
        loop {
            let left = resend_at.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            socket.set_read_timeout(Some(left)).map_err(io)?;
            match socket.recv(&mut answer) {
                Ok(n) => {
                    // Only the daemon knows the id: anything else is someone else's.
                    if let Ok(response) = serde_json::from_slice::<Response>(&answer[..n])
                        && response.id.as_deref() == Some(id.as_str())
                    {
                        return Ok(Answer { response, sent });
                    }
                }
                Err(e) if is_timeout(&e) => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(io(e)),
            }
        }
        let waited = started.elapsed();
        if waited >= ANSWER_TIMEOUT {
            return Err(EstopError::NoAnswer {
                path: path.to_path_buf(),
                waited,
                sent,
            });
        }
    }
}

/// 128 random bits, in hex: an id nobody else can guess.
fn random_id() -> String {
    let mut bytes = [0u8; 16];
    // SAFETY: getrandom writes at most `bytes.len()` bytes into `bytes`.
    let n = unsafe { libc::getrandom(bytes.as_mut_ptr().cast(), bytes.len(), 0) };
    if usize::try_from(n).ok() != Some(bytes.len()) {
        // No kernel randomness (never on a supported kernel): unique, if guessable.
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        bytes[..8].copy_from_slice(&now.as_nanos().to_le_bytes()[..8]);
        bytes[8..12].copy_from_slice(&std::process::id().to_le_bytes());
    }
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

/// Gives `socket` an address the kernel picks (Linux's autobind: a unique name in the
/// abstract namespace), so the daemon can answer. No file is created, and the daemon's
/// private /tmp (systemd's PrivateTmp) does not matter.
fn autobind(socket: &UnixDatagram) -> std::io::Result<()> {
    // SAFETY: all-zero is a valid sockaddr_un; only its family is set.
    let mut address: libc::sockaddr_un = unsafe { std::mem::zeroed() };
    address.sun_family = libc::AF_UNIX as libc::sa_family_t;
    // An address of just the family asks for autobind (unix(7)).
    let length = std::mem::size_of::<libc::sa_family_t>() as libc::socklen_t;
    // SAFETY: `address` is a valid sockaddr_un at least `length` bytes long, and the
    // descriptor is owned by `socket` for the duration of the call.
    let rc = unsafe {
        libc::bind(
            socket.as_raw_fd(),
            (&raw const address).cast::<libc::sockaddr>(),
            length,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estop_socket_sits_beside_the_status_socket() {
        assert_eq!(
            socket_beside(Path::new(crate::status::DEFAULT_SOCKET)),
            Path::new("/run/a1legd/estop.sock")
        );
        assert_eq!(
            socket_beside(Path::new("target/a1legd-status.sock")),
            Path::new("target/estop.sock")
        );
        assert_eq!(
            socket_beside(Path::new("status.sock")),
            Path::new("estop.sock")
        );
    }

    #[test]
    fn reasons_are_cut_at_a_character_boundary() {
        assert_eq!(truncate_reason("short", 256), "short");
        assert_eq!(truncate_reason("abcdef", 3), "abc");
        // "é" is two bytes: a cut inside it keeps the character out.
        assert_eq!(truncate_reason("aé", 2), "a");
        assert_eq!(truncate_reason("aé", 3), "aé");
    }

    #[test]
    fn the_id_line_is_split_off_the_reason() {
        assert_eq!(split_id("hand\nid=abc123"), ("hand", Some("abc123")));
        assert_eq!(split_id("id=abc123"), ("", Some("abc123")));
        assert_eq!(split_id("two\nlines\nid=7"), ("two\nlines", Some("7")));
        // Not an id: it stays in the reason.
        assert_eq!(split_id("hand\nid="), ("hand\nid=", None));
        assert_eq!(split_id("hand\nid=a b"), ("hand\nid=a b", None));
        assert_eq!(split_id("hand id=abc"), ("hand id=abc", None));
        let long = format!("x\nid={}", "a".repeat(MAX_ID_BYTES + 1));
        assert_eq!(split_id(&long), (long.as_str(), None));
        assert_eq!(split_id(""), ("", None));
    }

    #[test]
    fn ids_are_random_hex() {
        let (a, b) = (random_id(), random_id());
        assert_eq!(a.len(), 32);
        assert!(a.bytes().all(|c| c.is_ascii_hexdigit()), "{a}");
        assert_ne!(a, b);
        assert_eq!(
            split_id(&format!("r\n{ID_LINE}{a}")),
            ("r", Some(a.as_str()))
        );
    }

    #[test]
    fn a_missing_socket_is_named() {
        let dir = std::env::temp_dir().join(format!("a1legd-estop-missing-{}", std::process::id()));
        let path = dir.join(SOCKET_NAME);
        let err = send(&path, "x").unwrap_err();
        assert!(matches!(err, EstopError::Missing { .. }), "{err}");
        assert!(err.to_string().contains(&*path.to_string_lossy()), "{err}");
    }
}
