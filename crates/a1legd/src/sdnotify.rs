//! Minimal systemd notification protocol (`sd_notify`) over `$NOTIFY_SOCKET`.
//!
//! The daemon tells systemd when it is ready (after the first valid robot state), what it is
//! doing (`STATUS=`), that it is alive (`WATCHDOG=1`, only while the real-time loop's
//! heartbeat advances) and that it is stopping. Without `$NOTIFY_SOCKET` (not started by
//! systemd) every call is a no-op, so the same code runs from a terminal.
//!
//! Implemented directly on a Unix datagram socket rather than through libsystemd: the
//! protocol is one `KEY=VALUE\n` datagram, and abstract sockets (`@name`) are supported.

use std::ffi::OsStr;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::{Duration, Instant};

/// Why a notification could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    #[error("NOTIFY_SOCKET {socket:?} is not a usable socket address: {reason}")]
    BadAddress { socket: String, reason: String },
    #[error("cannot create the notification socket: {0}")]
    Socket(#[source] std::io::Error),
    #[error("sending {message:?} to NOTIFY_SOCKET {socket:?} failed: {source}")]
    Send {
        message: String,
        socket: String,
        #[source]
        source: std::io::Error,
    },
    #[error("STATUS text must not contain a newline, found {0:?}")]
    NewlineInStatus(String),
}

/// One assignment of the notification protocol.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NotifyState<'a> {
    /// `READY=1`: start-up finished (for `Type=notify`).
    Ready,
    /// `RELOADING=1`: a configuration reload began; send `Ready` when it ends.
    Reloading,
    /// `STOPPING=1`: shutdown began.
    Stopping,
    /// `WATCHDOG=1`: keep-alive ping for `WatchdogSec=`.
    Watchdog,
    /// `STATUS=...`: one line of free text shown by `systemctl status`.
    Status(&'a str),
}

impl NotifyState<'_> {
    fn append_to(&self, out: &mut String) -> Result<(), NotifyError> {
        match self {
            NotifyState::Ready => out.push_str("READY=1\n"),
            NotifyState::Reloading => out.push_str("RELOADING=1\n"),
            NotifyState::Stopping => out.push_str("STOPPING=1\n"),
            NotifyState::Watchdog => out.push_str("WATCHDOG=1\n"),
            NotifyState::Status(text) => {
                if text.contains('\n') {
                    return Err(NotifyError::NewlineInStatus((*text).to_string()));
                }
                out.push_str("STATUS=");
                out.push_str(text);
                out.push('\n');
            }
        }
        Ok(())
    }
}

/// Sender of notifications; disabled (every call succeeds and does nothing) when the
/// process was not started by systemd with a notification socket.
#[derive(Debug)]
pub struct Notifier {
    target: Option<Target>,
}

#[derive(Debug)]
struct Target {
    socket: UnixDatagram,
    address: SocketAddr,
    display: String,
}

impl Notifier {
    /// A notifier that sends nothing.
    pub fn disabled() -> Self {
        Notifier { target: None }
    }

    /// The notifier for `$NOTIFY_SOCKET`, disabled when the variable is unset or empty.
    pub fn from_env() -> Result<Self, NotifyError> {
        match std::env::var_os("NOTIFY_SOCKET") {
            Some(socket) if !socket.is_empty() => Self::for_socket(&socket),
            _ => Ok(Self::disabled()),
        }
    }

    /// The notifier for an explicit socket: a filesystem path, or `@name` for an abstract
    /// socket (the convention of `$NOTIFY_SOCKET`).
    pub fn for_socket(socket: &OsStr) -> Result<Self, NotifyError> {
        let display = socket.to_string_lossy().into_owned();
        let bytes = socket.as_bytes();
        let address = if let Some(name) = bytes.strip_prefix(b"@") {
            abstract_address(name).map_err(|reason| NotifyError::BadAddress {
                socket: display.clone(),
                reason,
            })?
        } else if bytes.first() == Some(&b'/') {
            SocketAddr::from_pathname(std::path::Path::new(socket)).map_err(|e| {
                NotifyError::BadAddress {
                    socket: display.clone(),
                    reason: e.to_string(),
                }
            })?
        } else {
            return Err(NotifyError::BadAddress {
                socket: display,
                reason: "expected an absolute path or an abstract name starting with '@'"
                    .to_string(),
            });
        };
        let socket = UnixDatagram::unbound().map_err(NotifyError::Socket)?;
        Ok(Notifier {
            target: Some(Target {
                socket,
                address,
                display,
            }),
        })
    }

    /// Whether notifications go anywhere.
    pub fn is_enabled(&self) -> bool {
        self.target.is_some()
    }

    /// Sends the assignments as one datagram (systemd applies them together).
    pub fn notify(&self, states: &[NotifyState<'_>]) -> Result<(), NotifyError> {
        let Some(target) = &self.target else {
            return Ok(());
        };
        let mut message = String::new();
        for state in states {
            state.append_to(&mut message)?;
        }
        if message.is_empty() {
            return Ok(());
        }
        target
            .socket
            .send_to_addr(message.as_bytes(), &target.address)
            .map_err(|source| NotifyError::Send {
                message,
                socket: target.display.clone(),
                source,
            })?;
        Ok(())
    }

    /// `READY=1` together with a status line.
    pub fn ready(&self, status: &str) -> Result<(), NotifyError> {
        self.notify(&[NotifyState::Ready, NotifyState::Status(status)])
    }

    /// `STATUS=...`.
    pub fn status(&self, status: &str) -> Result<(), NotifyError> {
        self.notify(&[NotifyState::Status(status)])
    }

    /// `WATCHDOG=1`.
    pub fn watchdog(&self) -> Result<(), NotifyError> {
        self.notify(&[NotifyState::Watchdog])
    }

    /// `STOPPING=1` together with a status line.
    pub fn stopping(&self, status: &str) -> Result<(), NotifyError> {
        self.notify(&[NotifyState::Stopping, NotifyState::Status(status)])
    }
}

#[cfg(any(target_os = "linux", target_os = "android"))]
fn abstract_address(name: &[u8]) -> Result<SocketAddr, String> {
    #[cfg(target_os = "android")]
    use std::os::android::net::SocketAddrExt;
    #[cfg(target_os = "linux")]
    use std::os::linux::net::SocketAddrExt;
    SocketAddr::from_abstract_name(name).map_err(|e| e.to_string())
}

#[cfg(not(any(target_os = "linux", target_os = "android")))]
fn abstract_address(_name: &[u8]) -> Result<SocketAddr, String> {
    Err("abstract sockets exist only on Linux".to_string())
}

/// The watchdog interval systemd expects pings within, from `$WATCHDOG_USEC` (and
/// `$WATCHDOG_PID`, which must name this process when set); `None` when there is no
/// watchdog for this process.
pub fn watchdog_interval() -> Option<Duration> {
    let usec = std::env::var("WATCHDOG_USEC").ok();
    let pid = std::env::var("WATCHDOG_PID").ok();
    parse_watchdog_interval(usec.as_deref(), pid.as_deref(), std::process::id())
}

/// Pure part of [`watchdog_interval`]: the values of `WATCHDOG_USEC` and `WATCHDOG_PID`
/// and this process's id.
pub fn parse_watchdog_interval(
    usec: Option<&str>,
    pid: Option<&str>,
    own_pid: u32,
) -> Option<Duration> {
    if let Some(pid) = pid
        && pid.trim().parse::<u32>().ok()? != own_pid
    {
        return None;
    }
    let usec: u64 = usec?.trim().parse().ok()?;
    (usec > 0).then(|| Duration::from_micros(usec))
}

/// Decides when to send `WATCHDOG=1`: at most every `ping_every` (half the watchdog
/// interval, as systemd recommends) and only if the real-time loop's heartbeat counter
/// advanced since the previous ping. A stalled loop therefore stops the pings and systemd
/// restarts the service.
#[derive(Debug, Clone)]
pub struct HeartbeatWatchdog {
    ping_every: Duration,
    last_ping: Option<Instant>,
    last_heartbeat: Option<u64>,
}

impl HeartbeatWatchdog {
    /// A watchdog helper for systemd's `interval` (pings at half of it).
    pub fn for_interval(interval: Duration) -> Self {
        HeartbeatWatchdog {
            ping_every: interval / 2,
            last_ping: None,
            last_heartbeat: None,
        }
    }

    /// How often [`Self::poll`] should be called at least (the ping period).
    pub fn ping_every(&self) -> Duration {
        self.ping_every
    }

    /// Whether to ping now, given the current heartbeat counter and time. Records the ping
    /// when it returns `true`.
    pub fn should_ping(&mut self, heartbeat: u64, now: Instant) -> bool {
        let advanced = self.last_heartbeat.is_none_or(|last| heartbeat != last);
        let due = self
            .last_ping
            .is_none_or(|last| now.saturating_duration_since(last) >= self.ping_every);
        if advanced && due {
            self.last_ping = Some(now);
            self.last_heartbeat = Some(heartbeat);
            true
        } else {
            false
        }
    }

    /// Sends `WATCHDOG=1` through `notifier` when [`Self::should_ping`] says so; returns
    /// whether a ping was sent.
    pub fn poll(
        &mut self,
        notifier: &Notifier,
        heartbeat: u64,
        now: Instant,
    ) -> Result<bool, NotifyError> {
        if self.should_ping(heartbeat, now) {
            notifier.watchdog()?;
            Ok(true)
        } else {
            Ok(false)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn temp_socket_path(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("a1legd-sdnotify-{}-{tag}.sock", std::process::id()))
    }

    fn receive(systemd: &UnixDatagram) -> String {
        let mut buf = [0u8; 4096];
        let n = systemd.recv(&mut buf).expect("datagram from the notifier");
        String::from_utf8(buf[..n].to_vec()).expect("utf-8 notification")
    }

    #[test]
    fn sends_ready_status_watchdog_stopping_to_a_path_socket() {
        let path = temp_socket_path("path");
        let _ = std::fs::remove_file(&path);
        let systemd = UnixDatagram::bind(&path).unwrap();
        systemd
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        let notifier = Notifier::for_socket(path.as_os_str()).unwrap();
        assert!(notifier.is_enabled());

        notifier.ready("tracking, proposed controller").unwrap();
        assert_eq!(
            receive(&systemd),
            "READY=1\nSTATUS=tracking, proposed controller\n"
        );
        notifier.watchdog().unwrap();
        assert_eq!(receive(&systemd), "WATCHDOG=1\n");
        notifier
            .notify(&[NotifyState::Reloading, NotifyState::Status("reloading")])
            .unwrap();
        assert_eq!(receive(&systemd), "RELOADING=1\nSTATUS=reloading\n");
        notifier.stopping("damping").unwrap();
        assert_eq!(receive(&systemd), "STOPPING=1\nSTATUS=damping\n");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn sends_to_an_abstract_socket() {
        let name = format!("a1legd-sdnotify-test-{}", std::process::id());
        let address = abstract_address(name.as_bytes()).unwrap();
        let systemd = UnixDatagram::bind_addr(&address).unwrap();
        systemd
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        let notifier = Notifier::for_socket(OsStr::new(&format!("@{name}"))).unwrap();
        notifier.status("connecting").unwrap();
        assert_eq!(receive(&systemd), "STATUS=connecting\n");
    }

    #[test]
    fn refuses_relative_socket_and_multi_line_status() {
        let err = Notifier::for_socket(OsStr::new("relative/notify.sock")).unwrap_err();
        assert!(err.to_string().contains("relative/notify.sock"), "{err}");
        let path = temp_socket_path("newline");
        let notifier = Notifier::for_socket(path.as_os_str()).unwrap();
        let err = notifier.status("two\nlines").unwrap_err();
        assert!(matches!(err, NotifyError::NewlineInStatus(_)), "{err}");
    }

    #[test]
    fn reports_a_missing_systemd_socket() {
        let path = temp_socket_path("absent");
        let _ = std::fs::remove_file(&path);
        let notifier = Notifier::for_socket(path.as_os_str()).unwrap();
        let err = notifier.watchdog().unwrap_err();
        assert!(err.to_string().contains(&*path.to_string_lossy()), "{err}");
    }

    #[test]
    fn disabled_notifier_sends_nothing_and_succeeds() {
        let notifier = Notifier::disabled();
        assert!(!notifier.is_enabled());
        notifier.ready("x").unwrap();
        notifier.watchdog().unwrap();
    }

    #[test]
    fn watchdog_interval_follows_systemd_variables() {
        assert_eq!(
            parse_watchdog_interval(Some("3000000"), None, 42),
            Some(Duration::from_secs(3))
        );
        assert_eq!(
            parse_watchdog_interval(Some("3000000"), Some("42"), 42),
            Some(Duration::from_secs(3))
        );
        assert_eq!(
            parse_watchdog_interval(Some("3000000"), Some("7"), 42),
            None
        );
        assert_eq!(parse_watchdog_interval(Some("0"), None, 42), None);
        assert_eq!(parse_watchdog_interval(Some("soon"), None, 42), None);
        assert_eq!(parse_watchdog_interval(None, None, 42), None);
    }

    #[test]
    fn pings_only_while_the_heartbeat_advances() {
        let mut dog = HeartbeatWatchdog::for_interval(Duration::from_secs(2));
        assert_eq!(dog.ping_every(), Duration::from_secs(1));
        let t0 = Instant::now();
        assert!(dog.should_ping(10, t0), "first ping");
        // Not due yet, even though the heartbeat advanced.
        assert!(!dog.should_ping(11, t0 + Duration::from_millis(500)));
        // Due and advanced.
        assert!(dog.should_ping(1200, t0 + Duration::from_millis(1000)));
        // Due but the loop is stalled: no ping, however long it waits.
        assert!(!dog.should_ping(1200, t0 + Duration::from_millis(2500)));
        assert!(!dog.should_ping(1200, t0 + Duration::from_secs(60)));
        // The loop resumes: pings again.
        assert!(dog.should_ping(1201, t0 + Duration::from_secs(61)));
    }

    #[test]
    fn poll_sends_watchdog_through_the_notifier() {
        let path = temp_socket_path("poll");
        let _ = std::fs::remove_file(&path);
        let systemd = UnixDatagram::bind(&path).unwrap();
        systemd
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        systemd.set_nonblocking(false).unwrap();
        let notifier = Notifier::for_socket(path.as_os_str()).unwrap();
        let mut dog = HeartbeatWatchdog::for_interval(Duration::from_millis(100));
        let t0 = Instant::now();
        assert!(dog.poll(&notifier, 1, t0).unwrap());
        assert_eq!(receive(&systemd), "WATCHDOG=1\n");
        assert!(!dog.poll(&notifier, 1, t0 + Duration::from_secs(1)).unwrap());
        systemd.set_nonblocking(true).unwrap();
        let mut buf = [0u8; 64];
        assert!(systemd.recv(&mut buf).is_err(), "no ping while stalled");
        std::fs::remove_file(&path).unwrap();
    }
}
