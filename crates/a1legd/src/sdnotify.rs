//! systemd notifications (`sd_notify`) through the `sd-notify` crate, and the policy of when
//! to ping the watchdog.
//!
//! The daemon tells systemd when it is ready (after the first valid robot state), what it is
//! doing (`STATUS=`), that it is alive (`WATCHDOG=1`, only while the real-time loop's
//! heartbeat advances) and that it is stopping. Without `$NOTIFY_SOCKET` (not started by
//! systemd) every call is a no-op, so the same code runs from a terminal.

use std::ffi::OsStr;
use std::path::Path;
use std::time::{Duration, Instant};

pub use sd_notify::NotifyState;

/// Why a notification could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    #[error("NOTIFY_SOCKET {socket:?} is not a usable socket address: {reason}")]
    BadAddress { socket: String, reason: String },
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

/// Sender of notifications; disabled (every call succeeds and does nothing) when the
/// process was not started by systemd with a notification socket.
#[derive(Debug)]
pub struct Notifier {
    /// `$NOTIFY_SOCKET` as found, for error messages; `None` when disabled.
    socket: Option<String>,
}

impl Notifier {
    /// A notifier that sends nothing.
    pub fn disabled() -> Self {
        Notifier { socket: None }
    }

    /// The notifier for `$NOTIFY_SOCKET`, disabled when the variable is unset or empty.
    pub fn from_env() -> Result<Self, NotifyError> {
        match std::env::var_os("NOTIFY_SOCKET") {
            Some(socket) if !socket.is_empty() => {
                check_socket(&socket)?;
                Ok(Notifier {
                    socket: Some(socket.to_string_lossy().into_owned()),
                })
            }
            _ => Ok(Self::disabled()),
        }
    }

    /// Whether notifications go anywhere.
    pub fn is_enabled(&self) -> bool {
        self.socket.is_some()
    }

    /// Sends the assignments as one datagram (systemd applies them together).
    pub fn notify(&self, states: &[NotifyState<'_>]) -> Result<(), NotifyError> {
        let Some(socket) = &self.socket else {
            return Ok(());
        };
        if states.is_empty() {
            return Ok(());
        }
        // A newline would end the assignment and start another one from the rest of the text.
        for state in states {
            if let NotifyState::Status(text) = state
                && text.contains('\n')
            {
                return Err(NotifyError::NewlineInStatus((*text).to_string()));
            }
        }
        sd_notify::notify(states).map_err(|source| NotifyError::Send {
            message: states.iter().map(|s| format!("{s}\n")).collect(),
            socket: socket.clone(),
            source,
        })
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

/// `sd-notify` sends to a filesystem path only: an abstract socket (`@name`), a relative
/// path or one too long for a socket address would fail on every send, so it is refused
/// once, at start.
fn check_socket(socket: &OsStr) -> Result<(), NotifyError> {
    let reason = match socket.as_encoded_bytes().first() {
        Some(b'/') => match std::os::unix::net::SocketAddr::from_pathname(Path::new(socket)) {
            Ok(_) => return Ok(()),
            Err(e) => e.to_string(),
        },
        Some(b'@') => "abstract sockets are not supported, expected an absolute path".into(),
        _ => "expected an absolute path".into(),
    };
    Err(NotifyError::BadAddress {
        socket: socket.to_string_lossy().into_owned(),
        reason,
    })
}

/// The watchdog interval systemd expects pings within (`$WATCHDOG_USEC`, when
/// `$WATCHDOG_PID` is unset or names this process); `None` when there is no watchdog.
pub fn watchdog_interval() -> Option<Duration> {
    // A zero interval would make every poll a ping; systemd never sets one.
    sd_notify::watchdog_enabled().filter(|d| !d.is_zero())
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

    // Sending is tested against a fake systemd in tests/sdnotify.rs: it needs $NOTIFY_SOCKET
    // set, which only a test binary of its own may do.

    #[test]
    fn only_absolute_socket_paths_are_usable() {
        check_socket(OsStr::new("/run/systemd/notify")).unwrap();
        let too_long = format!("/{}", "s".repeat(200));
        for socket in [
            "relative/notify.sock",
            "@/org/freedesktop/systemd1/notify",
            too_long.as_str(),
        ] {
            let err = check_socket(OsStr::new(socket)).unwrap_err();
            assert!(err.to_string().contains(socket), "{err}");
        }
    }

    #[test]
    fn refuses_a_multi_line_status_before_sending() {
        let notifier = Notifier {
            socket: Some("/nonexistent-a1legd/notify.sock".into()),
        };
        let err = notifier.status("two\nlines").unwrap_err();
        assert!(matches!(err, NotifyError::NewlineInStatus(_)), "{err}");
    }

    #[test]
    fn disabled_notifier_sends_nothing_and_succeeds() {
        let notifier = Notifier::disabled();
        assert!(!notifier.is_enabled());
        notifier.ready("x").unwrap();
        notifier.watchdog().unwrap();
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
}
