//! The status socket's server (the protocol is [`a1legd_api::status`]).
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

use crate::recorder::RecorderStats;
use a1legd_api::status::{
    IO_TIMEOUT, MAX_REQUEST_BYTES, Request, Response, SOCKET_MODE, StatusProvider, parse_request,
};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// A command for the daemon, forwarded from the socket.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Command {
    /// Leave a latched fault (the supervisor ramps back to the trajectory).
    Rearm,
    /// Latch a fault now (damping), with the operator's reason.
    Estop { reason: String },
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
