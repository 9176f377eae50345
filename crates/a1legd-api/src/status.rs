//! The status socket as both ends see it: a Unix domain socket answering one JSON request
//! line with one JSON response line, and the status it reports.
//!
//! One request per connection: the client connects, writes one line (at most
//! [`MAX_REQUEST_BYTES`], within [`IO_TIMEOUT`] of connecting), reads one line, and the
//! daemon closes the connection. Requests:
//! - `{"cmd":"status"}` -> `{"ok":true,"status":{...},"recorder":{...}}`
//! - `{"cmd":"rearm"}` -> `{"ok":true,"accepted":"rearm"}`, or
//!   `{"ok":false,"error":"re-arm refused: uid N is not ..."}` for a client that may not
//! - `{"cmd":"estop","reason":"..."}` -> `{"ok":true,"accepted":"estop"}`
//! - `{"cmd":"source","source":"ros2","leg":"FR"}` (`leg` optional: every driven leg) ->
//!   `{"ok":true,"accepted":"source"}`; who may re-arm may switch the source. The control
//!   plane applies it if the configuration serves that source (the status then shows it), or
//!   records the refusal as `config_error`
//! - anything else -> `{"ok":false,"error":"..."}`
//!
//! At most [`MAX_CLIENTS`] connections are served at once; one more gets
//! `{"ok":false,"error":"too many clients"}` ([`TOO_MANY_CLIENTS`]) and is closed, having
//! done nothing, so the request may be sent again.
//!
//! "accepted" means requested from the loop, which applies it at its next tick; the next
//! status shows the effect.

use crate::recording::RecorderCounters;
use leg_loop::names::PathSource;
use leg_loop::telemetry::{JOINTS, TimingSummary};
use leg_loop::{ControllerMode, FaultReason, SupervisorState};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// Where the daemon serves its status socket unless configured otherwise (systemd's
/// RuntimeDirectory).
pub const DEFAULT_SOCKET: &str = "/run/a1legd/status.sock";
/// Mode of the socket file: read-write for the daemon's user and group.
pub const SOCKET_MODE: u32 = 0o660;
/// Longest request line accepted.
pub const MAX_REQUEST_BYTES: usize = 4096;
/// Read and write timeout per connection: the request line must arrive within it of
/// connecting, and the answer be taken within it.
pub const IO_TIMEOUT: Duration = Duration::from_secs(2);
/// Connections served at once.
pub const MAX_CLIENTS: usize = 32;
/// The error answered to a connection beyond [`MAX_CLIENTS`].
pub const TOO_MANY_CLIENTS: &str = "too many clients";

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
    /// What drives the path of `leg`, or of every driven leg.
    Source {
        source: PathSource,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        leg: Option<a1_proto::Leg>,
    },
}

/// The live view's counters as the status socket reports them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LiveCounters {
    /// `ws://host:port`.
    pub url: String,
    /// Clients connected now.
    pub clients: u64,
    /// Samples and events the live view missed because it fell behind.
    pub dropped: u64,
}

/// The ROS 2 interface's counters as the status socket reports them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Ros2Counters {
    pub domain_id: u16,
    /// Messages published, and refused by a writer whose window was full.
    pub published: u64,
    pub write_refused: u64,
    /// Setpoint messages accepted (validated and handed on) and refused, and why the last
    /// refused one was.
    pub setpoints_accepted: u64,
    pub setpoints_refused: u64,
    /// The refused ones by reason (reasons never seen left out).
    #[serde(default)]
    pub setpoint_refusals: std::collections::BTreeMap<String, u64>,
    /// Points of accepted messages the loop's ring had no room for (the message was dropped
    /// whole).
    #[serde(default)]
    pub setpoints_ring_full: u64,
    pub last_refusal: Option<String>,
    /// Items the interface missed because it fell behind the fan-out.
    pub dropped: u64,
}

/// The local setpoint socket's counters (`setpoints.sock`), as the status socket reports
/// them. `received` is `accepted + refused + ring_full` (once the datagram being handled is
/// done).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SetpointSocketCounters {
    /// Datagrams read.
    pub received: u64,
    /// Of those: handed to the loop's ring.
    pub accepted: u64,
    /// Refused, unreadable or beyond the limits; by reason in `by_reason`.
    pub refused: u64,
    /// Refusals by reason (reasons never seen left out).
    pub by_reason: std::collections::BTreeMap<String, u64>,
    /// Datagrams whose sequence did not follow the one before (lost, reordered, or a client
    /// that restarted); they are used all the same.
    pub sequence_gaps: u64,
    /// Valid points the loop's ring had no room for.
    pub ring_full: u64,
    /// Receive calls that failed (no datagram).
    pub receive_errors: u64,
    /// What was wrong with the last refused datagram.
    pub last_refusal: Option<String>,
}

impl SetpointSocketCounters {
    /// Refusals for `reason`.
    pub fn refused_for(&self, reason: leg_loop::names::SetpointRefusal) -> u64 {
        self.by_reason.get(reason.as_str()).copied().unwrap_or(0)
    }
}

/// A response line.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Response {
    pub ok: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<StatusSnapshot>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recorder: Option<RecorderCounters>,
    /// The live view, when it runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub live: Option<LiveCounters>,
    /// The ROS 2 interface, when it runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros2: Option<Ros2Counters>,
    /// The local setpoint socket, when it is served.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub local_setpoints: Option<SetpointSocketCounters>,
    /// The command that was forwarded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accepted: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// On the e-stop socket: the id the sender put in its datagram, so it can tell the
    /// daemon's answer from anyone else's ([`crate::estop`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
}

impl Response {
    pub fn error(text: impl Into<String>) -> Self {
        Response {
            ok: false,
            error: Some(text.into()),
            ..Response::default()
        }
    }

    pub fn accepted(what: &str) -> Self {
        Response {
            ok: true,
            accepted: Some(what.to_string()),
            ..Response::default()
        }
    }
}

/// Real-time status of the loop thread.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RtStatus {
    /// SCHED_FIFO, pinned and memory locked as configured.
    pub realtime: bool,
    pub sched_fifo: bool,
    pub priority: i32,
    pub cpu: Option<usize>,
    pub pinned: bool,
    pub memory_locked: bool,
    /// Timer slack set to 1 ns (the fallback when SCHED_FIFO is refused).
    pub timer_slack_1ns: bool,
    /// Human-readable reasons for each missing piece ("" when fully real-time).
    pub degraded_reasons: Vec<String>,
    /// Page faults (minor + major) the RT thread took since its loop started: with the memory
    /// locked none is expected. None when unknown (no /proc).
    #[serde(default)]
    pub page_faults: Option<u64>,
}

/// Loop counters.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopCounters {
    pub ticks: u64,
    /// Ticks without a fresh state.
    pub stale_ticks: u64,
    /// States not used because the robot's tick had not advanced (repeats, a frozen robot).
    #[serde(default)]
    pub duplicate_states: u64,
    /// States not used because the robot's tick went back (late, out of order).
    #[serde(default)]
    pub reordered_states: u64,
    /// States new by the robot's tick but older than `timeouts.max_state_age_ms` (not used).
    #[serde(default)]
    pub late_states: u64,
    /// States whose robot tick leapt ahead of the wall clock (not used).
    #[serde(default)]
    pub tick_jumps: u64,
    /// The last new state's age by the robot's clock, relative to the least late seen, ms.
    #[serde(default)]
    pub state_age_ms: f64,
    /// States not used as implausible (what a motor cannot have done), by reason; reasons
    /// never seen are left out.
    #[serde(default)]
    pub implausible_states: std::collections::BTreeMap<String, u64>,
    pub samples_dropped: u64,
    pub events_dropped: u64,
    /// Ticks whose torque the limiter clipped on at least one joint.
    pub limited_ticks: u64,
    /// Ticks between the hand-over of the last reloaded configuration and the loop running it.
    #[serde(default)]
    pub config_switch_latency_ticks: u64,
    /// Largest torque change between consecutive ticks during the blend after that switch, N m.
    #[serde(default)]
    pub config_switch_max_torque_step: f64,
    /// Largest joint tracking error |q - q_d| of the last controlled tick, rad.
    #[serde(default)]
    pub tracking_error: f64,
    /// Streamed setpoints: points the legs took, jumps, silences, and the refused by reason.
    #[serde(default)]
    pub setpoints: SetpointCounters,
}

/// What the loop made of streamed setpoints (the sources count their own refusals).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SetpointCounters {
    /// Points taken, per leg they drive.
    pub taken: u64,
    /// Points that left the path: the leg ramped to them.
    pub jumps: u64,
    /// Times a leg's stream fell silent for longer than `setpoints.timeout_ms`.
    pub timeouts: u64,
    /// Points not used in the loop, by reason (e.g. `not_the_source`).
    pub refused: std::collections::BTreeMap<String, u64>,
    /// Controller restarts (each start of Run): a followed stream adds none.
    pub controller_restarts: u64,
}

/// Parameter estimates, summarized.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EstimatesSummary {
    /// Number of estimated parameters.
    pub count: usize,
    /// Leading estimates (at most [`ESTIMATES_IN_SAMPLE`]).
    pub leading: Vec<f64>,
    pub prediction_error_norm: f64,
    pub sigma_min: f64,
}

/// What the status socket answers. Built on demand (never on the RT thread).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StatusSnapshot {
    /// The robot's state and fault: the gravest leg's (each leg's own are in `legs`).
    pub state: SupervisorState,
    pub fault_reason: FaultReason,
    /// Generation of the configuration the loop runs with (1 = the one loaded at start).
    pub config_generation: u64,
    /// Path of the configuration file.
    pub config_path: String,
    /// Error of the last refused reload, if the last reload attempt failed.
    pub config_error: Option<String>,
    pub protocol: leg_loop::LinkCounters,
    pub loop_counters: LoopCounters,
    pub timing: TimingSummary,
    pub rt: RtStatus,
    /// Seconds since the daemon started.
    pub uptime_s: f64,
    /// Whether a valid state has ever been received (systemd READY).
    pub connected: bool,
    /// RT loop heartbeat: increments every tick (systemd WATCHDOG only while it advances).
    pub heartbeat: u64,
    /// Every driven leg, in leg order.
    #[serde(default)]
    pub legs: Vec<LegSnapshot>,
}

impl StatusSnapshot {
    /// The first driven leg (the one leg of a one-leg setup).
    pub fn first_leg(&self) -> Option<&LegSnapshot> {
        self.legs.first()
    }
}

/// One driven leg in the status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LegSnapshot {
    pub leg: a1_proto::Leg,
    pub state: SupervisorState,
    pub fault_reason: FaultReason,
    pub fault_detail: String,
    pub controller_mode: ControllerMode,
    /// What drives the leg's desired path.
    #[serde(default)]
    pub source: PathSource,
    pub q: [f64; JOINTS],
    pub q_d: [f64; JOINTS],
    pub tau_cmd: [f64; JOINTS],
    pub temperature: [f64; JOINTS],
    pub torque_derating: f64,
    /// Largest |q - q_d| of the leg's last controlled tick, rad.
    pub tracking_error: f64,
    pub estimates: EstimatesSummary,
}

impl LegSnapshot {
    /// The leg as the loop published it (the one conversion from the loop's status).
    pub fn of(l: &leg_loop::LegStatus) -> LegSnapshot {
        let s = &l.sample;
        let fault_detail = match (s.fault, l.fault_joint) {
            (FaultReason::None, _) => String::new(),
            (f, Some(j)) => format!("{} on joint {j}", f.as_str()),
            (f, None) => f.as_str().to_string(),
        };
        LegSnapshot {
            leg: s.leg,
            state: s.state,
            fault_reason: s.fault,
            fault_detail,
            controller_mode: s.mode,
            source: s.source,
            q: s.q,
            q_d: s.q_d,
            tau_cmd: s.tau_cmd,
            temperature: s.temperature,
            torque_derating: l.torque_derating,
            tracking_error: l.tracking_error,
            estimates: EstimatesSummary {
                count: l.estimates_count,
                leading: l.leading_estimates().to_vec(),
                prediction_error_norm: s.prediction_error_norm,
                sigma_min: s.sigma_min,
            },
        }
    }
}

/// Builds a status snapshot on demand (called from the status server's thread).
pub type StatusProvider = Arc<dyn Fn() -> StatusSnapshot + Send + Sync>;

/// Parses a request line, with an error that names what was found and what is expected.
pub fn parse_request(line: &[u8]) -> Result<Request, String> {
    const EXPECTED: &str = r#"expected one of {"cmd":"status"}, {"cmd":"rearm"}, {"cmd":"estop","reason":"..."}, {"cmd":"source","source":"file|ros2|local","leg":"FR"}"#;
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
        Some("source") => &["cmd", "source", "leg"],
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
    #[error(
        "the daemon is not running: nothing is serving the status socket {path} ({source}); \
         start it (systemctl start a1legd), or name its socket with --socket"
    )]
    NotRunning {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "not allowed to use the status socket {path}: {blocker} is {owner}, and you are \
         uid {uid}; ask to be added to that group (then log in again), or run as its owner"
    )]
    NotAllowed {
        path: PathBuf,
        /// What keeps the client out: the socket itself, or a directory above it.
        blocker: String,
        /// Its owner, group and mode, as `ls -l` would tell.
        owner: String,
        uid: u32,
    },
    #[error(
        "{path} is not a socket but a {kind}: the daemon's status socket is status.socket \
         in its config (default {DEFAULT_SOCKET}); name it with --socket"
    )]
    NotASocket { path: PathBuf, kind: &'static str },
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

/// Sends one request and returns the raw response line. A daemon at its connection limit
/// answers [`TOO_MANY_CLIENTS`] without reading the request, and frees a slot within
/// [`IO_TIMEOUT`]; the request is sent again until then (and a little longer), so an e-stop
/// gets through a crowd of idle clients.
pub fn request_raw(path: &Path, request: &Request) -> Result<String, ClientError> {
    let until = std::time::Instant::now() + IO_TIMEOUT + Duration::from_secs(1);
    loop {
        let line = request_once(path, request)?;
        let busy = serde_json::from_str::<Response>(&line)
            .is_ok_and(|r| !r.ok && r.error.as_deref() == Some(TOO_MANY_CLIENTS));
        if !busy || std::time::Instant::now() >= until {
            return Ok(line);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// One connection, one request line, one response line.
fn request_once(path: &Path, request: &Request) -> Result<String, ClientError> {
    let stream = UnixStream::connect(path).map_err(|source| connect_error(path, source))?;
    let io = |source| ClientError::Io {
        path: path.to_path_buf(),
        source,
    };
    stream.set_read_timeout(Some(IO_TIMEOUT * 2)).map_err(io)?;
    stream.set_write_timeout(Some(IO_TIMEOUT)).map_err(io)?;
    let mut line = serde_json::to_vec(request).map_err(|e| io(std::io::Error::other(e)))?;
    line.push(b'\n');
    // A daemon that answers without reading (too many clients, a request too long) may
    // close before the request is written: its answer is still there to read.
    let written = (&stream).write_all(&line);
    let mut response = String::new();
    let read = BufReader::new(&stream)
        .take(64 * 1024 * 1024)
        .read_line(&mut response);
    if response.is_empty() {
        written.map_err(io)?;
    }
    read.map_err(io)?;
    if response.is_empty() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            "the daemon closed the connection without answering",
        )));
    }
    Ok(response)
}

/// Why `path` could not be connected to: not a socket, not allowed (the socket's or a
/// directory's permissions), or nothing there serving it.
fn connect_error(path: &Path, source: std::io::Error) -> ClientError {
    use std::os::unix::fs::FileTypeExt;
    // SAFETY: getuid cannot fail and touches no memory.
    let uid = unsafe { libc::getuid() };
    let not_allowed = |blocker: String, m: &std::fs::Metadata| ClientError::NotAllowed {
        path: path.to_path_buf(),
        blocker,
        owner: describe_owner(m),
        uid,
    };
    match std::fs::metadata(path) {
        Ok(m) if !m.file_type().is_socket() => ClientError::NotASocket {
            path: path.to_path_buf(),
            kind: file_kind(&m.file_type()),
        },
        Ok(m) if source.kind() == std::io::ErrorKind::PermissionDenied => {
            not_allowed("the socket".into(), &m)
        }
        _ if source.kind() == std::io::ErrorKind::PermissionDenied => {
            // A directory on the way lets this user through no further.
            let closed = path
                .ancestors()
                .skip(1)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .find(|d| !may_enter(d));
            match closed.and_then(|d| std::fs::metadata(d).ok().map(|m| (d, m))) {
                Some((d, m)) => not_allowed(format!("the directory {}", d.display()), &m),
                None => ClientError::Io {
                    path: path.to_path_buf(),
                    source,
                },
            }
        }
        _ => ClientError::NotRunning {
            path: path.to_path_buf(),
            source,
        },
    }
}

/// Whether this process may pass through directory `dir`.
fn may_enter(dir: &Path) -> bool {
    use std::os::unix::ffi::OsStrExt;
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_bytes()) else {
        return false;
    };
    // SAFETY: `c` is a NUL-terminated path that lives for the call.
    unsafe { libc::access(c.as_ptr(), libc::X_OK) == 0 }
}

/// "owned by user NAME (uid N), group NAME (gid N), mode 0660".
fn describe_owner(m: &std::fs::Metadata) -> String {
    use std::os::unix::fs::MetadataExt;
    let name = |n: std::io::Result<Option<String>>| n.ok().flatten().unwrap_or_else(|| "?".into());
    format!(
        "owned by user {} (uid {}), group {} (gid {}), mode {:04o}",
        name(crate::unix_users::user_name(m.uid())),
        m.uid(),
        name(crate::unix_users::group_name(m.gid())),
        m.gid(),
        m.mode() & 0o7777
    )
}

fn file_kind(t: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "directory"
    } else if t.is_file() {
        "regular file"
    } else if t.is_fifo() {
        "named pipe"
    } else if t.is_char_device() || t.is_block_device() {
        "device"
    } else {
        "file of another kind"
    }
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
