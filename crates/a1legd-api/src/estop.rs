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
//!   what came).
//! - The daemon answers each datagram whose sender has an address with one datagram holding
//!   a status response line (`{"ok":true,"accepted":"estop"}`, or `{"ok":false,"error":..}`
//!   once the loop has ended; see [`crate::status::Response`]). The answer is sent without
//!   waiting: a sender that does not read simply gets none.
//! - Who may send: whoever may write the socket file (mode 0660, like the status socket:
//!   the daemon's user and group).
//!
//! [`send`] is the client: it sends the reason, and sends it again every
//! [`RESEND_INTERVAL`] until the daemon answers or [`ANSWER_TIMEOUT`] has passed.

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
        "not allowed to send to the e-stop socket {path} ({source}); it is open to the daemon's user and group"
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
    #[error("the daemon's answer on {path} is not a valid response ({source}): {text}")]
    BadAnswer {
        path: PathBuf,
        text: String,
        #[source]
        source: serde_json::Error,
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

/// Sends an e-stop with `reason` to the e-stop socket `path` and waits for the daemon's
/// answer, sending again every [`RESEND_INTERVAL`] for up to [`ANSWER_TIMEOUT`]. Every
/// datagram that arrives stops the robot, so sending again is always safe.
pub fn send(path: &Path, reason: &str) -> Result<Answer, EstopError> {
    let io = |source| EstopError::Io {
        path: path.to_path_buf(),
        source,
    };
    let socket = UnixDatagram::unbound().map_err(io)?;
    autobind(&socket).map_err(io)?;
    // Connected: the kernel refuses datagrams to this socket from anyone but the daemon's
    // socket, so no other local process can answer in its name.
    socket.connect(path).map_err(|source| match source.kind() {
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
    })?;
    // A daemon whose queue is full (others flooding it) takes the datagram once it has read
    // one: wait for that no longer than a resend interval, then try again.
    socket
        .set_write_timeout(Some(RESEND_INTERVAL))
        .map_err(io)?;
    let payload = truncate_reason(reason, MAX_REASON_BYTES).as_bytes();
    let started = Instant::now();
    let mut sent = 0u32;
    let mut answer = [0u8; 4096];
    loop {
        match socket.send(payload) {
            Ok(_) => sent += 1,
            Err(e) if is_timeout(&e) || e.kind() == ErrorKind::Interrupted => {}
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => {
                return Err(EstopError::NotRunning {
                    path: path.to_path_buf(),
                    source: e,
                });
            }
            Err(e) => return Err(io(e)),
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
                    let text = String::from_utf8_lossy(&answer[..n]);
                    let response = serde_json::from_str::<Response>(&text).map_err(|source| {
                        EstopError::BadAnswer {
                            path: path.to_path_buf(),
                            text: text.trim_end().to_string(),
                            source,
                        }
                    })?;
                    return Ok(Answer { response, sent });
                }
                Err(e) if is_timeout(&e) => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                // The daemon's socket went away (a restart): the next send says so.
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => break,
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
    fn a_missing_socket_is_named() {
        let dir = std::env::temp_dir().join(format!("a1legd-estop-missing-{}", std::process::id()));
        let path = dir.join(SOCKET_NAME);
        let err = send(&path, "x").unwrap_err();
        assert!(matches!(err, EstopError::Missing { .. }), "{err}");
        assert!(err.to_string().contains(&*path.to_string_lossy()), "{err}");
    }
}
