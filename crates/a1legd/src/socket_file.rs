//! The socket files the daemon serves (the status socket, the e-stop socket and the setpoint
//! socket): bound in a directory that exists, with the operators' mode ([`SOCKET_MODE`]); a
//! crashed run's file is replaced, a live socket or a file of another kind never.

use a1legd_api::status::SOCKET_MODE;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};

/// Ends a socket's serving thread: `wake` makes it return from its blocking receive, then it
/// is joined and the socket file removed. False when no thread was serving.
pub fn end_serving(
    thread: Option<std::thread::JoinHandle<()>>,
    path: &Path,
    wake: impl FnOnce(),
) -> bool {
    let Some(thread) = thread else {
        return false;
    };
    wake();
    let _ = thread.join();
    let _ = std::fs::remove_file(path);
    true
}

/// Why a socket file could not be made; `what` names the socket ("status socket").
#[derive(Debug, thiserror::Error)]
pub enum SocketFileError {
    #[error(
        "the {what} directory {dir} does not exist (create it, or under systemd set \
         RuntimeDirectory=a1legd)"
    )]
    MissingDirectory { what: &'static str, dir: PathBuf },
    #[error("{path} exists and is not a socket; refusing to replace it with the {what}")]
    NotASocket { what: &'static str, path: PathBuf },
    #[error("another process is serving the {what} {path} (is a1legd already running?)")]
    InUse { what: &'static str, path: PathBuf },
    #[error("cannot tell whether the {what} {path} is in use: {source}")]
    Probe {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot remove the stale {what} {path}: {source}")]
    RemoveStale {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot bind the {what} {path}: {source}")]
    Bind {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot set mode {mode:o} on the {what} {path}: {source}")]
    Permissions {
        what: &'static str,
        path: PathBuf,
        mode: u32,
        #[source]
        source: std::io::Error,
    },
}

/// Binds the socket `what` at `path` with `bind`, after clearing the way: `serving` tells
/// whether a live process holds an existing socket file there (an error: it cannot tell,
/// and the file is left alone).
pub fn bind<S>(
    path: &Path,
    what: &'static str,
    serving: impl Fn(&Path) -> std::io::Result<bool>,
    bind: impl FnOnce(&Path) -> std::io::Result<S>,
) -> Result<S, SocketFileError> {
    let at = || path.to_path_buf();
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(SocketFileError::MissingDirectory { what, dir });
    }
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_socket() => {
            match serving(path) {
                Ok(true) => return Err(SocketFileError::InUse { what, path: at() }),
                Ok(false) => {}
                Err(source) => {
                    return Err(SocketFileError::Probe {
                        what,
                        path: at(),
                        source,
                    });
                }
            }
            match std::fs::remove_file(path) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(SocketFileError::RemoveStale {
                        what,
                        path: at(),
                        source: e,
                    });
                }
                _ => {}
            }
        }
        Ok(_) => return Err(SocketFileError::NotASocket { what, path: at() }),
        Err(_) => {}
    }
    let socket = bind(path).map_err(|source| SocketFileError::Bind {
        what,
        path: at(),
        source,
    })?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(SOCKET_MODE)).map_err(
        |source| SocketFileError::Permissions {
            what,
            path: at(),
            mode: SOCKET_MODE,
            source,
        },
    )?;
    Ok(socket)
}

/// Binds a datagram socket `what` at `path` (see [`bind`]; a live one is told by
/// [`datagram_serving`]).
pub fn bind_datagram(path: &Path, what: &'static str) -> Result<UnixDatagram, SocketFileError> {
    bind(path, what, datagram_serving, |p| UnixDatagram::bind(p))
}

/// Whether a live process serves the datagram socket at `path`: one bound to it takes a
/// connection; a crashed run's file refuses it. Anything else (a live socket of another
/// type) cannot be told, and is not ours to remove.
pub fn datagram_serving(path: &Path) -> std::io::Result<bool> {
    let probe = UnixDatagram::unbound()?;
    match probe.connect(path) {
        Ok(()) => Ok(true),
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::ConnectionRefused | std::io::ErrorKind::NotFound
            ) =>
        {
            Ok(false)
        }
        Err(e) => Err(e),
    }
}
