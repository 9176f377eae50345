//! The status socket: a Unix domain socket answering one JSON request line with one JSON
//! response line.
//!
//! Requests (one line each):
//! - `{"cmd":"status"}` -> `{"ok":true,"status":{...},"recorder":{...}}`
//! - `{"cmd":"rearm"}` -> `{"ok":true,"accepted":"rearm"}`
//! - `{"cmd":"estop","reason":"..."}` -> `{"ok":true,"accepted":"estop"}`
//! - anything else -> `{"ok":false,"error":"..."}`
//!
//! Commands are forwarded on a channel to the daemon, which applies them on the RT loop;
//! "accepted" means forwarded, and the next status shows the effect.
//!
//! The server runs on its own thread with a blocking std `UnixListener`, independent of the
//! control plane's runtime: a status query must work even when the control plane is busy
//! reloading a configuration, and the server's work (one snapshot, one line) is too small
//! for async to help. Connections are served one at a time with short I/O timeouts, so a
//! stuck client delays others by at most the timeout.
//!
//! The socket is created with mode 0660 (owner and group: the operators' group), a stale
//! socket file from a crashed run is removed at start, and a live one (another daemon
//! serving it) is refused.

use crate::recorder::{RecorderCounters, RecorderStats};
use leg_loop::telemetry::{StatusProvider, StatusSnapshot};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Mode of the socket file: read-write for the daemon's user and group.
pub const SOCKET_MODE: u32 = 0o660;
/// Longest request line accepted.
pub const MAX_REQUEST_BYTES: usize = 4096;
/// Read and write timeout per connection.
pub const IO_TIMEOUT: Duration = Duration::from_secs(2);

/// A command for the daemon, forwarded from the socket.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Command {
    /// Leave a latched fault (the supervisor ramps back to the trajectory).
    Rearm,
    /// Latch a fault now (damping), with the operator's reason.
    Estop { reason: String },
}

/// A request line.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    Status,
    Rearm,
    Estop {
        #[serde(default)]
        reason: String,
    },
}

/// A response line.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Response {
    pub ok: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<StatusSnapshot>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recorder: Option<RecorderCounters>,
    /// The command that was forwarded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accepted: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl Response {
    fn error(text: impl Into<String>) -> Self {
        Response {
            ok: false,
            error: Some(text.into()),
            ..Response::default()
        }
    }

    fn accepted(what: &str) -> Self {
        Response {
            ok: true,
            accepted: Some(what.to_string()),
            ..Response::default()
        }
    }
}

/// Why the status server could not start.
#[derive(Debug, thiserror::Error)]
pub enum StatusServerError {
    #[error(
        "the status socket directory {dir} does not exist (create it, or under systemd \
         set RuntimeDirectory=a1legd)"
    )]
    MissingDirectory { dir: PathBuf },
    #[error("{path} exists and is not a socket; refusing to replace it")]
    NotASocket { path: PathBuf },
    #[error("another process is serving the status socket {path} (is a1legd already running?)")]
    InUse { path: PathBuf },
    #[error("cannot remove the stale status socket {path}: {source}")]
    RemoveStale {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot bind the status socket {path}: {source}")]
    Bind {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot set mode {mode:o} on the status socket {path}: {source}")]
    Permissions {
        path: PathBuf,
        mode: u32,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot start the status server thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// What the server needs from the daemon.
#[derive(Clone)]
pub struct StatusServerConfig {
    pub socket_path: PathBuf,
    /// Builds the snapshot for a status request (called on the server's thread).
    pub provider: StatusProvider,
    /// Where re-arm and e-stop commands go.
    pub commands: crossbeam_channel::Sender<Command>,
    /// The recorder's counters, reported next to the snapshot.
    pub recorder: Option<Arc<RecorderStats>>,
}

/// The running server. Dropping it (or [`StatusServer::shutdown`]) stops the thread and
/// removes the socket file.
pub struct StatusServer {
    path: PathBuf,
    shutdown: Arc<AtomicBool>,
    /// The listening socket, kept to wake the blocking accept on shutdown.
    listener: UnixListener,
    thread: Option<JoinHandle<()>>,
}

impl StatusServer {
    /// Binds the socket and starts serving on a new thread.
    pub fn start(config: StatusServerConfig) -> Result<StatusServer, StatusServerError> {
        let path = config.socket_path.clone();
        let listener = bind_socket(&path)?;
        let waker = listener
            .try_clone()
            .map_err(|source| StatusServerError::Bind {
                path: path.clone(),
                source,
            })?;
        let shutdown = Arc::new(AtomicBool::new(false));
        let flag = shutdown.clone();
        let thread = std::thread::Builder::new()
            .name("a1legd-status".into())
            .spawn(move || serve(listener, config, flag))
            .map_err(StatusServerError::Thread)?;
        Ok(StatusServer {
            path,
            shutdown,
            listener: waker,
            thread: Some(thread),
        })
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
            self.shutdown.store(true, Ordering::Release);
            // Wake the blocking accept: shutting the listening socket down makes accept
            // fail at once (the socket file may already be gone, so connecting to it
            // would not do).
            // SAFETY: shutdown(2) on a descriptor this struct owns; no memory is involved.
            unsafe {
                libc::shutdown(self.listener.as_raw_fd(), libc::SHUT_RDWR);
            }
            let _ = thread.join();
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
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(StatusServerError::MissingDirectory { dir });
    }
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_socket() => {
            if UnixStream::connect(path).is_ok() {
                return Err(StatusServerError::InUse {
                    path: path.to_path_buf(),
                });
            }
            std::fs::remove_file(path).map_err(|source| StatusServerError::RemoveStale {
                path: path.to_path_buf(),
                source,
            })?;
        }
        Ok(_) => {
            return Err(StatusServerError::NotASocket {
                path: path.to_path_buf(),
            });
        }
        Err(_) => {}
    }
    let listener = UnixListener::bind(path).map_err(|source| StatusServerError::Bind {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(SOCKET_MODE)).map_err(
        |source| StatusServerError::Permissions {
            path: path.to_path_buf(),
            mode: SOCKET_MODE,
            source,
        },
    )?;
    Ok(listener)
}

fn serve(listener: UnixListener, config: StatusServerConfig, shutdown: Arc<AtomicBool>) {
    for stream in listener.incoming() {
        if shutdown.load(Ordering::Acquire) {
            break;
        }
        match stream {
            Ok(stream) => {
                if let Err(e) = handle_connection(stream, &config) {
                    tracing::debug!(error = %e, "status client");
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "status socket accept failed");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

fn handle_connection(stream: UnixStream, config: &StatusServerConfig) -> std::io::Result<()> {
    stream.set_read_timeout(Some(IO_TIMEOUT))?;
    stream.set_write_timeout(Some(IO_TIMEOUT))?;
    let mut line = Vec::new();
    let mut reader = BufReader::new((&stream).take(MAX_REQUEST_BYTES as u64 + 1));
    reader.read_until(b'\n', &mut line)?;
    let response = if line.len() > MAX_REQUEST_BYTES {
        Response::error(format!(
            "request longer than {MAX_REQUEST_BYTES} bytes; expected one JSON line"
        ))
    } else {
        answer(&line, config)
    };
    let mut text = serde_json::to_vec(&response).unwrap_or_else(|e| {
        format!("{{\"ok\":false,\"error\":\"cannot encode the response: {e}\"}}").into_bytes()
    });
    text.push(b'\n');
    (&stream).write_all(&text)?;
    (&stream).flush()
}

/// The response to one request line.
pub fn answer(line: &[u8], config: &StatusServerConfig) -> Response {
    let request = match parse_request(line) {
        Ok(r) => r,
        Err(e) => return Response::error(e),
    };
    match request {
        Request::Status => Response {
            ok: true,
            status: Some((config.provider)()),
            recorder: config.recorder.as_ref().map(|r| r.counters()),
            ..Response::default()
        },
        Request::Rearm => forward(config, Command::Rearm, "rearm"),
        Request::Estop { reason } => {
            let reason = if reason.trim().is_empty() {
                "operator e-stop".to_string()
            } else {
                reason
            };
            forward(config, Command::Estop { reason }, "estop")
        }
    }
}

fn forward(config: &StatusServerConfig, command: Command, name: &str) -> Response {
    match config.commands.try_send(command) {
        Ok(()) => Response::accepted(name),
        Err(crossbeam_channel::TrySendError::Full(_)) => Response::error(format!(
            "{name} refused: too many commands pending, try again"
        )),
        Err(crossbeam_channel::TrySendError::Disconnected(_)) => {
            Response::error(format!("{name} refused: the daemon is shutting down"))
        }
    }
}

/// Parses a request line, with an error that names what was found and what is expected.
pub fn parse_request(line: &[u8]) -> Result<Request, String> {
    const EXPECTED: &str =
        r#"expected one of {"cmd":"status"}, {"cmd":"rearm"}, {"cmd":"estop","reason":"..."}"#;
    let text = match std::str::from_utf8(line) {
        Ok(t) => t.trim(),
        Err(_) => return Err(format!("request is not UTF-8; {EXPECTED}")),
    };
    if text.is_empty() {
        return Err(format!("empty request; {EXPECTED}"));
    }
    let value: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| format!("request {text:?} is not JSON ({e}); {EXPECTED}"))?;
    let allowed: &[&str] = match value.get("cmd").and_then(|c| c.as_str()) {
        Some("status" | "rearm") => &["cmd"],
        Some("estop") => &["cmd", "reason"],
        Some(other) => return Err(format!("unknown command {other:?}; {EXPECTED}")),
        None => return Err(format!("request {text} has no string \"cmd\"; {EXPECTED}")),
    };
    if let Some(fields) = value.as_object()
        && let Some(extra) = fields.keys().find(|k| !allowed.contains(&k.as_str()))
    {
        return Err(format!(
            "request {text} has an unknown field {extra:?}; {EXPECTED}"
        ));
    }
    serde_json::from_value(value)
        .map_err(|e| format!("request {text} is invalid ({e}); {EXPECTED}"))
}

/// Why a client request failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("the daemon is not running: nothing is serving the status socket {path} ({source})")]
    NotRunning {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("talking to the daemon over {path} failed: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the daemon's answer on {path} is not a valid response ({source}): {text}")]
    BadResponse {
        path: PathBuf,
        text: String,
        #[source]
        source: serde_json::Error,
    },
}

/// Sends one request and returns the daemon's response (client side, `a1leg status`).
pub fn request(path: &Path, request: &Request) -> Result<Response, ClientError> {
    let text = request_raw(path, request)?;
    serde_json::from_str(&text).map_err(|source| ClientError::BadResponse {
        path: path.to_path_buf(),
        text: text.trim_end().to_string(),
        source,
    })
}

/// Sends one request and returns the raw response line.
pub fn request_raw(path: &Path, request: &Request) -> Result<String, ClientError> {
    let stream = UnixStream::connect(path).map_err(|source| ClientError::NotRunning {
        path: path.to_path_buf(),
        source,
    })?;
    let io = |source| ClientError::Io {
        path: path.to_path_buf(),
        source,
    };
    stream.set_read_timeout(Some(IO_TIMEOUT * 2)).map_err(io)?;
    stream.set_write_timeout(Some(IO_TIMEOUT)).map_err(io)?;
    let mut line = serde_json::to_vec(request).map_err(|e| io(std::io::Error::other(e)))?;
    line.push(b'\n');
    (&stream).write_all(&line).map_err(io)?;
    let mut response = String::new();
    BufReader::new(&stream)
        .take(64 * 1024 * 1024)
        .read_line(&mut response)
        .map_err(io)?;
    if response.is_empty() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            "the daemon closed the connection without answering",
        )));
    }
    Ok(response)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_requests() {
        assert_eq!(parse_request(br#"{"cmd":"status"}"#), Ok(Request::Status));
        assert_eq!(parse_request(b"{\"cmd\":\"rearm\"}\n"), Ok(Request::Rearm));
        assert_eq!(
            parse_request(br#"{"cmd":"estop","reason":"hand in the way"}"#),
            Ok(Request::Estop {
                reason: "hand in the way".into()
            })
        );
        assert_eq!(
            parse_request(br#"{"cmd":"estop"}"#),
            Ok(Request::Estop {
                reason: String::new()
            })
        );
    }

    #[test]
    fn bad_requests_name_what_was_wrong() {
        let e = parse_request(br#"{"cmd":"launch"}"#).unwrap_err();
        assert!(e.contains("unknown command \"launch\""), "{e}");
        assert!(e.contains("rearm"), "{e}");
        let e = parse_request(b"status").unwrap_err();
        assert!(e.contains("not JSON"), "{e}");
        let e = parse_request(br#"{"command":"status"}"#).unwrap_err();
        assert!(e.contains("no string \"cmd\""), "{e}");
        let e = parse_request(br#"{"cmd":"status","extra":1}"#).unwrap_err();
        assert!(e.contains("extra"), "{e}");
        let e = parse_request(b"  \n").unwrap_err();
        assert!(e.contains("empty request"), "{e}");
    }

    #[test]
    fn request_serializes_as_the_wire_form() {
        assert_eq!(
            serde_json::to_string(&Request::Estop { reason: "x".into() }).unwrap(),
            r#"{"cmd":"estop","reason":"x"}"#
        );
        assert_eq!(
            serde_json::to_string(&Request::Status).unwrap(),
            r#"{"cmd":"status"}"#
        );
    }
}
