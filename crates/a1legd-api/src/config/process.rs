//! How the daemon process runs: `[realtime]`, `[recording]`, `[telemetry]` and `[status]`
//! (all restart-only).

use super::context::{ConfigError, Cx, resolve};
use serde::Deserialize;
use std::ffi::CString;
use std::path::PathBuf;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawRealtime {
    period_us: u64,
    cpu: Option<usize>,
    priority: i32,
    require_rt: bool,
    lock_memory: bool,
    cpu_latency_us: i64,
    watchdog_ms: u64,
}

impl Default for RawRealtime {
    fn default() -> Self {
        Self {
            period_us: 1000,
            cpu: None,
            priority: 80,
            require_rt: false,
            lock_memory: true,
            cpu_latency_us: 0,
            watchdog_ms: 50,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RealtimeConfig {
    pub period_ns: u64,
    pub cpu: Option<usize>,
    pub priority: i32,
    pub require_rt: bool,
    pub lock_memory: bool,
    /// The PM QoS limit on the CPUs' wake-up latency the daemon holds while it runs, us
    /// (None: no request).
    pub cpu_latency_us: Option<u32>,
    /// The last-gasp watchdog fires when the loop's heartbeat has not changed for this long.
    pub watchdog_ns: u64,
}

impl RawRealtime {
    pub(super) fn build(self, cx: &Cx) -> Result<RealtimeConfig, ConfigError> {
        if !(250..=20_000).contains(&self.period_us) {
            return Err(cx.err(
                "realtime.period_us",
                self.period_us,
                "expected a period in [250, 20000] us (1000 = 1 kHz)",
            ));
        }
        if !(1..=99).contains(&self.priority) {
            return Err(cx.err(
                "realtime.priority",
                self.priority,
                "expected a SCHED_FIFO priority in [1, 99]",
            ));
        }
        if let Some(cpu) = self.cpu {
            let n = std::thread::available_parallelism().map_or(1, |n| n.get());
            if cpu >= n.max(1024) {
                return Err(cx.err("realtime.cpu", cpu, "expected a CPU index of this machine"));
            }
        }
        let cpu_latency_us = match self.cpu_latency_us {
            -1 => None,
            us => Some(
                u32::try_from(us)
                    .ok()
                    .filter(|us| *us <= 10_000)
                    .ok_or_else(|| {
                        cx.err(
                            "realtime.cpu_latency_us",
                            us,
                            "expected a wake-up latency in [0, 10000] us, or -1 for no request",
                        )
                    })?,
            ),
        };
        // Five periods at least: a late wake or one overrun tick must not pass for a dead loop.
        let min_watchdog_ms = (5 * self.period_us).div_ceil(1000).max(5);
        if !(min_watchdog_ms..=1000).contains(&self.watchdog_ms) {
            return Err(cx.err(
                "realtime.watchdog_ms",
                self.watchdog_ms,
                format!(
                    "expected a time in [5, 1000] ms and at least 5 loop periods \
                     ({min_watchdog_ms} ms here)"
                ),
            ));
        }
        Ok(RealtimeConfig {
            period_ns: self.period_us * 1000,
            cpu: self.cpu,
            priority: self.priority,
            require_rt: self.require_rt,
            lock_memory: self.lock_memory,
            cpu_latency_us,
            watchdog_ns: self.watchdog_ms * 1_000_000,
        })
    }
}

impl RealtimeConfig {
    /// The period in seconds, as the controller and the supervisor take it. Computed from the
    /// whole microseconds the file gives, so it is the nearest double to what was written.
    pub(super) fn period_s(&self) -> f64 {
        (self.period_ns / 1000) as f64 * 1e-6
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawRecording {
    enabled: bool,
    dir: PathBuf,
}

impl Default for RawRecording {
    fn default() -> Self {
        Self {
            enabled: false,
            dir: PathBuf::from("recordings"),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RecordingConfig {
    pub enabled: bool,
    pub dir: PathBuf,
}

impl RawRecording {
    pub(super) fn build(self, cx: &Cx) -> RecordingConfig {
        RecordingConfig {
            enabled: self.enabled,
            dir: resolve(cx.base, &self.dir),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawTelemetry {
    /// Live one-line status on stderr when it is a terminal.
    status_line: bool,
    /// Samples the RT ring holds (one per driven leg and tick).
    ring_capacity: usize,
}

impl Default for RawTelemetry {
    fn default() -> Self {
        Self {
            status_line: true,
            // 2 s of one leg, 0.5 s of four: the fan-out drains it every 5 ms, and each
            // sample is 656 B of locked memory (8192 were 5.1 MiB).
            ring_capacity: 2048,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TelemetryConfig {
    pub status_line: bool,
    pub ring_capacity: usize,
}

impl RawTelemetry {
    pub(super) fn build(self, cx: &Cx) -> Result<TelemetryConfig, ConfigError> {
        if !(64..=1 << 20).contains(&self.ring_capacity) {
            return Err(cx.err(
                "telemetry.ring_capacity",
                self.ring_capacity,
                "expected between 64 and 1048576 samples",
            ));
        }
        Ok(TelemetryConfig {
            status_line: self.status_line,
            ring_capacity: self.ring_capacity,
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawStatus {
    socket: PathBuf,
    /// Group whose members may re-arm over the status socket ("" = nobody beyond the
    /// daemon's own user and root).
    rearm_group: String,
}

impl Default for RawStatus {
    fn default() -> Self {
        Self {
            socket: PathBuf::from(crate::status::DEFAULT_SOCKET),
            rearm_group: String::new(),
        }
    }
}

/// A Unix group, resolved to its id when the configuration is loaded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnixGroup {
    pub name: String,
    pub gid: u32,
}

/// `[status]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct StatusConfig {
    pub(super) socket: PathBuf,
    pub(super) rearm_group: Option<UnixGroup>,
}

impl RawStatus {
    /// The status socket's path, resolved, and the re-arm group, looked up.
    pub(super) fn build(self, cx: &Cx) -> Result<StatusConfig, ConfigError> {
        let socket = resolve(cx.base, &self.socket);
        if socket.as_os_str().len() > 100 {
            return Err(cx.err(
                "status.socket",
                socket.display(),
                "Unix socket paths must be shorter than 108 bytes",
            ));
        }
        // The e-stop socket lives beside it, under a fixed name: it must fit too, and the
        // status socket must not take its name.
        let estop = crate::estop::socket_beside(&socket);
        if estop.as_os_str().len() > 100 {
            return Err(cx.err(
                "status.socket",
                socket.display(),
                format!(
                    "the e-stop socket beside it, {}, would be longer than 100 bytes \
                     (Unix socket paths must be shorter than 108 bytes)",
                    estop.display()
                ),
            ));
        }
        if estop == socket {
            return Err(cx.err(
                "status.socket",
                socket.display(),
                format!(
                    "{} is the name of the e-stop socket beside the status socket; \
                     name the status socket otherwise (e.g. status.sock)",
                    crate::estop::SOCKET_NAME
                ),
            ));
        }
        let rearm_group = if self.rearm_group.is_empty() {
            None
        } else {
            let key = "status.rearm_group";
            let value = format!("{:?}", self.rearm_group);
            let name = CString::new(self.rearm_group.as_str())
                .map_err(|_| cx.err(key, &value, "a group name cannot contain a NUL byte"))?;
            match crate::unix_users::group_id(&name) {
                Ok(Some(gid)) => Some(UnixGroup {
                    name: self.rearm_group,
                    gid,
                }),
                Ok(None) => {
                    return Err(cx.err(
                        key,
                        &value,
                        "no such group on this machine (expected a group name from the \
                         group database, e.g. /etc/group, or \"\" for only the daemon's user \
                         and root)",
                    ));
                }
                Err(e) => {
                    return Err(cx.err(key, &value, format!("cannot look the group up: {e}")));
                }
            }
        };
        Ok(StatusConfig {
            socket,
            rearm_group,
        })
    }
}
