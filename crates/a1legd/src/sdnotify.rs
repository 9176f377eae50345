//! systemd notifications (`sd_notify`) through the `sd-notify` crate, and the policy of when
//! to ping the watchdog.
//!
//! The daemon tells systemd when it is ready (after the first valid robot state), what it is
//! doing (`STATUS=`), that it is alive (`WATCHDOG=1`, only while the real-time loop keeps
//! at least 90 % of its ticks) and that it is stopping. Without `$NOTIFY_SOCKET` (not started by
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
/// interval, as systemd recommends) and only while the real-time loop keeps its rate: since
/// the previous ping its heartbeat must have advanced by at least 90 % of the ticks the
/// elapsed time holds. A stalled loop, or one that ticks far too slowly, therefore
/// stops the pings and systemd restarts the service.
#[derive(Debug, Clone)]
pub struct HeartbeatWatchdog {
    ping_every: Duration,
    period: Duration,
    /// Time and heartbeat of the last ping (the first poll only sets this reference).
    last: Option<(Instant, u64)>,
}

impl HeartbeatWatchdog {
    /// A watchdog helper for systemd's `interval` (pings at half of it) and a loop ticking
    /// every `period`.
    pub fn for_interval(interval: Duration, period: Duration) -> Self {
        HeartbeatWatchdog {
            ping_every: interval / 2,
            period,
            last: None,
        }
    }

    /// How often [`Self::poll`] should be called at least (the ping period).
    pub fn ping_every(&self) -> Duration {
        self.ping_every
    }

    /// Whether to ping now, given the current heartbeat counter and time. Records the ping
    /// when it returns `true`. The first call only takes the reference: a ping needs ticks
    /// seen over a known time.
    pub fn should_ping(&mut self, heartbeat: u64, now: Instant) -> bool {
        let Some((last_ping, last_heartbeat)) = self.last else {
            self.last = Some((now, heartbeat));
            return false;
        };
        let elapsed = now.saturating_duration_since(last_ping);
        if elapsed < self.ping_every {
            return false;
        }
        // advanced >= 0.9 elapsed / period, in integers: exact at the threshold.
        let advanced = u128::from(heartbeat.saturating_sub(last_heartbeat));
        let period_ns = self.period.as_nanos().max(1);
        if advanced > 0 && advanced * period_ns * 10 >= elapsed.as_nanos() * 9 {
            self.last = Some((now, heartbeat));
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

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn pings_only_while_the_loop_keeps_its_rate() {
        let mut dog = HeartbeatWatchdog::for_interval(Duration::from_secs(2), MS);
        assert_eq!(dog.ping_every(), Duration::from_secs(1));
        let t0 = Instant::now();
        assert!(
            !dog.should_ping(10, t0),
            "the first poll takes the reference"
        );
        // Not due yet, even though the loop ticks at full rate.
        assert!(!dog.should_ping(510, t0 + 500 * MS));
        // Due, full rate.
        assert!(dog.should_ping(1010, t0 + 1000 * MS));
        // Due but the loop is stalled: no ping, however long it waits.
        assert!(!dog.should_ping(1010, t0 + 2500 * MS));
        assert!(!dog.should_ping(1010, t0 + Duration::from_secs(60)));
        // One tick after the stall is far from 90 % of the time since the last ping.
        assert!(!dog.should_ping(1011, t0 + Duration::from_secs(61)));
    }

    #[test]
    fn a_loop_at_one_hertz_gets_no_ping_and_one_at_full_rate_always_does() {
        let t0 = Instant::now();
        let mut slow = HeartbeatWatchdog::for_interval(Duration::from_secs(2), MS);
        let mut fast = HeartbeatWatchdog::for_interval(Duration::from_secs(2), MS);
        assert!(!slow.should_ping(0, t0));
        assert!(!fast.should_ping(0, t0));
        for s in 1..=30u64 {
            let now = t0 + Duration::from_secs(s);
            assert!(!slow.should_ping(s, now), "1 Hz loop pinged at {s} s");
            // Full rate less one tick per second of jitter.
            assert!(
                fast.should_ping(s * 1000 - 1, now),
                "1 kHz loop not pinged at {s} s"
            );
        }
    }

    #[test]
    fn the_rate_threshold_is_ninety_percent_of_the_elapsed_ticks() {
        let t0 = Instant::now();
        // 4 ms period: 1 s holds 250 ticks, 225 of them must have run.
        let mut dog = HeartbeatWatchdog::for_interval(Duration::from_secs(2), 4 * MS);
        assert!(!dog.should_ping(1000, t0));
        assert!(!dog.should_ping(1224, t0 + Duration::from_secs(1)));
        assert!(dog.should_ping(1225, t0 + Duration::from_secs(1)));
        // The window runs from the last ping: a slow second after it is not hidden by it.
        assert!(!dog.should_ping(1325, t0 + Duration::from_secs(2)));
        // Full rate again: after 2 s since the last ping, 450 of 500 ticks are needed.
        assert!(dog.should_ping(1675, t0 + Duration::from_secs(3)));
    }
}
