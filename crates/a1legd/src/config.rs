//! The daemon's configuration: TOML with unknown keys refused, checked beyond types (ranges,
//! the 33.5 N m torque ceiling, addresses, files that must exist). Every error names the file,
//! the key, the value found and why it is wrong.
//!
//! `[controller]` is an `adaptive::ControllerConfig` written as overrides of a preset
//! (`preset = "tuned"` by default, or `"paper"`): only the keys that differ need writing, and
//! each is still checked against the controller's schema.

use adaptive::ControllerConfig;
use adaptive::reference::HarmonicReference;
use leg_loop::supervisor::SupervisorParams;
use leg_loop::telemetry::{ControllerMode, JOINTS};
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The A1 actuator's peak torque, N m: no configuration may command more.
pub const MAX_TORQUE: f64 = 33.5;
/// The A1 actuator's top speed, rad/s.
pub const MAX_VELOCITY: f64 = 21.0;

/// A configuration that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {reason}")]
    Read { file: PathBuf, reason: String },
    #[error("{file}: `{key}` = {value}: {reason}")]
    Invalid {
        file: PathBuf,
        key: String,
        value: String,
        reason: String,
    },
}

impl ConfigError {
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Read { .. } => None,
            ConfigError::Invalid { key, .. } => Some(key),
        }
    }
}

// ---- the file as written ----

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    robot: RawRobot,
    #[serde(default)]
    model: RawModel,
    #[serde(default)]
    controller: toml::Table,
    #[serde(default)]
    trajectory: RawTrajectory,
    #[serde(default)]
    ramp: RawRamp,
    #[serde(default)]
    limits: RawLimits,
    #[serde(default)]
    timeouts: RawTimeouts,
    #[serde(default)]
    stopping: RawStopping,
    #[serde(default)]
    safety: RawSafety,
    #[serde(default)]
    realtime: RawRealtime,
    #[serde(default)]
    recording: RawRecording,
    #[serde(default)]
    telemetry: RawTelemetry,
    #[serde(default)]
    status: RawStatus,
    #[serde(default)]
    emulator: RawEmulator,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    #[serde(default = "default_variant")]
    variant: String,
    #[serde(default = "default_leg")]
    leg: String,
    #[serde(default = "default_local")]
    local: String,
    #[serde(default = "default_robot_address")]
    address: String,
}

fn default_variant() -> String {
    "a1".into()
}
fn default_leg() -> String {
    "FR".into()
}
fn default_local() -> String {
    "0.0.0.0:8080".into()
}
fn default_robot_address() -> String {
    "192.168.123.10:8007".into()
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawModel {
    /// Nominal URDF (default: the built-in nominal A1 set).
    urdf: Option<PathBuf>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawTrajectory {
    offset: [f64; 3],
    amplitude: [f64; 3],
    frequency_hz: [f64; 3],
    /// Natural frequency of the critically damped reference model, rad/s.
    omega: f64,
}

impl Default for RawTrajectory {
    fn default() -> Self {
        let h = HarmonicReference::paper();
        Self {
            // The calf centre sits 0.1 rad further from its upper limit than the paper's
            // moved centre (-1.6), so tracking errors do not reach the protection band.
            offset: [h.offset[0], h.offset[1], -1.7],
            amplitude: h.amplitude,
            frequency_hz: h.frequency_hz,
            omega: 8.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawRamp {
    max_velocity: f64,
    min_duration_s: f64,
    kp: [f64; 3],
    kd: [f64; 3],
}

impl Default for RawRamp {
    fn default() -> Self {
        Self {
            max_velocity: 0.5,
            min_duration_s: 0.5,
            kp: [40.0; 3],
            kd: [1.5; 3],
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawLimits {
    torque: TorqueLimit,
    position_band: f64,
    velocity: f64,
    power: f64,
    power_ticks: u32,
}

#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(untagged)]
enum TorqueLimit {
    All(f64),
    PerJoint([f64; 3]),
}

impl Default for RawLimits {
    fn default() -> Self {
        Self {
            torque: TorqueLimit::All(20.0),
            position_band: 0.087,
            velocity: 20.0,
            power: 300.0,
            power_ticks: 6,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawTimeouts {
    state_timeout_ms: f64,
}

impl Default for RawTimeouts {
    fn default() -> Self {
        Self {
            state_timeout_ms: 20.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawStopping {
    damping_s: f64,
    stop_commands: u32,
    damping_kd: [f64; 3],
}

impl Default for RawStopping {
    fn default() -> Self {
        Self {
            damping_s: 0.5,
            stop_commands: 20,
            damping_kd: [2.0; 3],
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawSafety {
    /// Remote buttons that together trigger an e-stop ("" disables), e.g. "L2+B".
    estop_buttons: String,
}

impl Default for RawSafety {
    fn default() -> Self {
        Self {
            estop_buttons: "L2+B".into(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawRealtime {
    period_us: u64,
    cpu: Option<usize>,
    priority: i32,
    require_rt: bool,
    lock_memory: bool,
}

impl Default for RawRealtime {
    fn default() -> Self {
        Self {
            period_us: 1000,
            cpu: None,
            priority: 80,
            require_rt: false,
            lock_memory: true,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawRecording {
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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawTelemetry {
    /// Live one-line status on stderr when it is a terminal.
    status_line: bool,
    /// Samples the RT ring holds (1 per tick).
    ring_capacity: usize,
}

impl Default for RawTelemetry {
    fn default() -> Self {
        Self {
            status_line: true,
            ring_capacity: 8192,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawStatus {
    socket: PathBuf,
}

impl Default for RawStatus {
    fn default() -> Self {
        Self {
            socket: PathBuf::from("/run/a1legd/status.sock"),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawEmulator {
    enabled: bool,
    clock: String,
    listen: String,
    faults: String,
    truth: Option<PathBuf>,
    seed: u64,
    initial_q: Option<[f64; 3]>,
}

impl Default for RawEmulator {
    fn default() -> Self {
        Self {
            enabled: false,
            clock: "realtime".into(),
            listen: "127.0.0.1:0".into(),
            faults: String::new(),
            truth: None,
            seed: 0,
            initial_q: None,
        }
    }
}

// ---- the validated configuration ----

#[derive(Debug, Clone, PartialEq)]
pub struct RobotConfig {
    pub variant: a1_proto::Robot,
    pub leg: a1_proto::Leg,
    pub local: SocketAddr,
    /// The robot's address (ignored when the embedded emulator runs: it gets the emulator's).
    pub address: SocketAddr,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryConfig {
    pub reference: HarmonicReference,
    pub omega: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct LimitsConfig {
    pub torque: [f64; JOINTS],
}

#[derive(Debug, Clone, PartialEq)]
pub struct RealtimeConfig {
    pub period_ns: u64,
    pub cpu: Option<usize>,
    pub priority: i32,
    pub require_rt: bool,
    pub lock_memory: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RecordingConfig {
    pub enabled: bool,
    pub dir: PathBuf,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TelemetryConfig {
    pub status_line: bool,
    pub ring_capacity: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    pub enabled: bool,
    pub clock: mock_motor::Clock,
    pub listen: SocketAddr,
    pub faults: mock_motor::FaultSpec,
    /// Truth file (None: the built-in 2022 set).
    pub truth: Option<PathBuf>,
    pub seed: u64,
    pub initial_q: Option<[f64; 3]>,
}

/// A validated configuration.
#[derive(Debug, Clone)]
pub struct Config {
    /// Where it was read from.
    pub path: PathBuf,
    pub robot: RobotConfig,
    /// Nominal URDF (None: built-in nominal A1 set).
    pub urdf: Option<PathBuf>,
    pub controller: ControllerConfig,
    pub trajectory: TrajectoryConfig,
    pub limits: LimitsConfig,
    pub supervisor: SupervisorParams,
    pub realtime: RealtimeConfig,
    pub recording: RecordingConfig,
    pub telemetry: TelemetryConfig,
    pub status_socket: PathBuf,
    pub emulator: EmulatorConfig,
}

impl Config {
    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            file: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Self::parse(&text, path)
    }

    /// Validates `text` as if read from `path` (relative paths are taken from its directory).
    pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| toml_error(path, text, &e))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let cx = Cx { file: path };
        build(raw, base, &cx)
    }

    pub fn mode(&self) -> ControllerMode {
        mode_of(self.controller.mode)
    }

    /// Start of the trajectory (the ramp's target).
    pub fn trajectory_start(&self) -> [f64; JOINTS] {
        let p = self.trajectory.reference.at(0.0);
        [p.q[0], p.q[1], p.q[2]]
    }

    /// Keys that cannot change while running (a reload that changes them is refused).
    pub fn restart_only_differences(&self, other: &Config) -> Vec<&'static str> {
        let mut out = Vec::new();
        if self.robot != other.robot {
            out.push("robot");
        }
        if self.urdf != other.urdf {
            out.push("model.urdf");
        }
        if self.realtime != other.realtime {
            out.push("realtime");
        }
        if self.recording != other.recording {
            out.push("recording");
        }
        if self.telemetry != other.telemetry {
            out.push("telemetry");
        }
        if self.status_socket != other.status_socket {
            out.push("status.socket");
        }
        if self.emulator != other.emulator {
            out.push("emulator");
        }
        let (a, b) = (&self.controller, &other.controller);
        if a.parameters != b.parameters {
            out.push("controller.parameters");
        }
        if a.period != b.period {
            out.push("controller.period");
        }
        out
    }
}

pub fn mode_of(mode: adaptive::Mode) -> ControllerMode {
    match mode {
        adaptive::Mode::Damping => ControllerMode::Damping,
        adaptive::Mode::Hold => ControllerMode::Hold,
        adaptive::Mode::Conventional => ControllerMode::Conventional,
        adaptive::Mode::Composite => ControllerMode::Composite,
        adaptive::Mode::Proposed => ControllerMode::Proposed,
    }
}

struct Cx<'a> {
    file: &'a Path,
}

impl Cx<'_> {
    fn err(
        &self,
        key: &str,
        value: impl std::fmt::Display,
        reason: impl Into<String>,
    ) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_path_buf(),
            key: key.to_string(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }

    fn addr(&self, key: &str, text: &str) -> Result<SocketAddr, ConfigError> {
        let a: SocketAddr = text.parse().map_err(|_| {
            self.err(
                key,
                format!("{text:?}"),
                "expected an IP address and port such as \"192.168.123.10:8007\"",
            )
        })?;
        Ok(a)
    }

    fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, v, "expected a positive finite number"))
        }
    }

    fn in_range(
        &self,
        key: &str,
        v: f64,
        lo: f64,
        hi: f64,
        unit: &str,
    ) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(self.err(key, v, format!("expected a value in [{lo}, {hi}] {unit}")))
        }
    }

    fn gains(&self, key: &str, v: [f64; 3], hi: f64) -> Result<[f64; 3], ConfigError> {
        for (j, g) in v.iter().enumerate() {
            if !(g.is_finite() && *g >= 0.0 && *g <= hi) {
                return Err(self.err(
                    &format!("{key}[{j}]"),
                    g,
                    format!("expected a gain in [0, {hi}]"),
                ));
            }
        }
        Ok(v)
    }

    fn existing_file(&self, key: &str, base: &Path, p: &Path) -> Result<PathBuf, ConfigError> {
        let full = resolve(base, p);
        if full.is_file() {
            Ok(full)
        } else {
            Err(self.err(
                key,
                format!("{:?}", p.display().to_string()),
                format!("no such file ({})", full.display()),
            ))
        }
    }
}

fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

/// A TOML or schema error, with the key and value found at its position.
fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> ConfigError {
    let (key, value) = match e.span() {
        Some(span) => {
            let start = span.start.min(text.len());
            let end = span.end.min(text.len()).max(start);
            let value = text.get(start..end).unwrap_or("").trim().to_string();
            let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
            let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
            let line = text[line_start..line_end].trim();
            let line_no = text[..start].matches('\n').count() + 1;
            let table = text[..line_start]
                .lines()
                .rev()
                .find_map(|l| {
                    let l = l.trim();
                    (l.starts_with('[') && l.ends_with(']'))
                        .then(|| l.trim_matches(['[', ']']).trim().to_string())
                })
                .unwrap_or_default();
            let name = line.split('=').next().unwrap_or(line).trim();
            let key = if line.starts_with('[') || table.is_empty() {
                format!("{name} (line {line_no})")
            } else {
                format!("{table}.{name} (line {line_no})")
            };
            (
                key,
                if value.is_empty() {
                    line.to_string()
                } else {
                    value
                },
            )
        }
        None => ("(file)".to_string(), String::new()),
    };
    ConfigError::Invalid {
        file: path.to_path_buf(),
        key,
        value,
        reason: e.message().trim().to_string(),
    }
}

fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

fn lookup<'a>(t: &'a toml::Table, dotted: &str) -> Option<&'a toml::Value> {
    let mut parts = dotted.split('.');
    let mut v = t.get(parts.next()?)?;
    for p in parts {
        v = v.as_table()?.get(p)?;
    }
    Some(v)
}

fn controller_config(
    user: &toml::Table,
    trajectory: &HarmonicReference,
    period: f64,
    cx: &Cx,
) -> Result<ControllerConfig, ConfigError> {
    let mut user = user.clone();
    let preset = match user.remove("preset") {
        None => ControllerConfig::tuned(),
        Some(toml::Value::String(s)) if s == "tuned" => ControllerConfig::tuned(),
        Some(toml::Value::String(s)) if s == "paper" => ControllerConfig::paper(),
        Some(v) => {
            return Err(cx.err("controller.preset", v, "expected \"tuned\" or \"paper\""));
        }
    };
    for (key, why) in [
        ("reference", "the reference path is [trajectory]"),
        ("period", "the period is realtime.period_us"),
    ] {
        if let Some(v) = user.get(key) {
            return Err(cx.err(
                &format!("controller.{key}"),
                v,
                format!("not settable here: {why}"),
            ));
        }
    }
    let mut merged = toml::Table::try_from(&preset).map_err(|e| {
        cx.err(
            "controller",
            "(preset)",
            format!("cannot represent the preset: {e}"),
        )
    })?;
    merge(&mut merged, &user);
    let mut cfg: ControllerConfig =
        serde_path_to_error::deserialize(toml::Value::Table(merged.clone())).map_err(|e| {
            let path = e.path().to_string();
            let value =
                lookup(&merged, &path).map_or_else(|| "(missing)".into(), |v| v.to_string());
            cx.err(&format!("controller.{path}"), value, e.inner().to_string())
        })?;
    cfg.reference = *trajectory;
    cfg.period = period;
    cfg.validate().map_err(|e| match &e {
        adaptive::ConfigError::Invalid { key, reason }
        | adaptive::ConfigError::Incompatible { key, reason } => {
            let value = lookup(&merged, key).map_or_else(|| "(derived)".into(), |v| v.to_string());
            cx.err(&format!("controller.{key}"), value, reason.clone())
        }
    })?;
    Ok(cfg)
}

fn build(raw: RawConfig, base: &Path, cx: &Cx) -> Result<Config, ConfigError> {
    let variant: a1_proto::Robot = raw.robot.variant.parse().map_err(|_| {
        cx.err(
            "robot.variant",
            format!("{:?}", raw.robot.variant),
            "expected \"a1\" or \"go1\"",
        )
    })?;
    let leg: a1_proto::Leg = raw.robot.leg.parse().map_err(|_| {
        cx.err(
            "robot.leg",
            format!("{:?}", raw.robot.leg),
            "expected one of FR, FL, RR, RL",
        )
    })?;
    let local = cx.addr("robot.local", &raw.robot.local)?;
    let address = cx.addr("robot.address", &raw.robot.address)?;
    if address.port() == 0 {
        return Err(cx.err(
            "robot.address",
            &raw.robot.address,
            "the robot's port cannot be 0",
        ));
    }
    if address.ip().is_unspecified() {
        return Err(cx.err(
            "robot.address",
            &raw.robot.address,
            "expected the robot's own address, not an unspecified one",
        ));
    }

    let urdf = match &raw.model.urdf {
        None => None,
        Some(p) => Some(cx.existing_file("model.urdf", base, p)?),
    };

    // Timing.
    let period_us = raw.realtime.period_us;
    if !(250..=20_000).contains(&period_us) {
        return Err(cx.err(
            "realtime.period_us",
            period_us,
            "expected a period in [250, 20000] us (1000 = 1 kHz)",
        ));
    }
    let period = period_us as f64 * 1e-6;
    if !(1..=99).contains(&raw.realtime.priority) {
        return Err(cx.err(
            "realtime.priority",
            raw.realtime.priority,
            "expected a SCHED_FIFO priority in [1, 99]",
        ));
    }
    if let Some(cpu) = raw.realtime.cpu {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cpu >= n.max(1024) {
            return Err(cx.err("realtime.cpu", cpu, "expected a CPU index of this machine"));
        }
    }

    // Trajectory.
    let t = &raw.trajectory;
    for j in 0..3 {
        cx.in_range(
            &format!("trajectory.frequency_hz[{j}]"),
            t.frequency_hz[j],
            0.0,
            5.0,
            "Hz",
        )?;
        cx.in_range(
            &format!("trajectory.amplitude[{j}]"),
            t.amplitude[j],
            -2.0,
            2.0,
            "rad",
        )?;
        cx.in_range(
            &format!("trajectory.offset[{j}]"),
            t.offset[j],
            -3.2,
            4.2,
            "rad",
        )?;
    }
    cx.in_range("trajectory.omega", t.omega, 0.1, 200.0, "rad/s")?;
    let reference = HarmonicReference {
        offset: t.offset,
        amplitude: t.amplitude,
        frequency_hz: t.frequency_hz,
    };

    // Limits.
    let l = &raw.limits;
    let torque = match l.torque {
        TorqueLimit::All(v) => [v; 3],
        TorqueLimit::PerJoint(v) => v,
    };
    for (j, v) in torque.iter().enumerate() {
        let key = match l.torque {
            TorqueLimit::All(_) => "limits.torque".to_string(),
            TorqueLimit::PerJoint(_) => format!("limits.torque[{j}]"),
        };
        if !(v.is_finite() && *v > 0.0 && *v <= MAX_TORQUE) {
            return Err(cx.err(
                &key,
                v,
                format!("expected a torque in (0, {MAX_TORQUE}] N m (the A1 actuator's peak)"),
            ));
        }
    }
    cx.in_range("limits.position_band", l.position_band, 0.0, 0.5, "rad")?;
    cx.in_range("limits.velocity", l.velocity, 0.1, MAX_VELOCITY, "rad/s")?;
    cx.positive("limits.power", l.power)?;
    if l.power_ticks == 0 {
        return Err(cx.err("limits.power_ticks", 0, "expected at least 1 tick"));
    }

    // The trajectory must stay inside the protection band.
    let model_limits = SupervisorParams::default().joint_limits;
    let band = l.position_band;
    for (j, (lo, hi)) in reference.range().iter().enumerate() {
        let (jl, jh) = model_limits[j];
        if *lo < jl + band || *hi > jh - band {
            return Err(cx.err(
                &format!("trajectory.offset[{j}]"),
                t.offset[j],
                format!(
                    "the path reaches [{lo:.3}, {hi:.3}] rad, outside the protection band \
                     [{:.3}, {:.3}] rad of joint {j}",
                    jl + band,
                    jh - band
                ),
            ));
        }
    }

    let timeout_ms = cx.in_range(
        "timeouts.state_timeout_ms",
        raw.timeouts.state_timeout_ms,
        2.0 * period * 1e3,
        1000.0,
        "ms",
    )?;
    let r = &raw.ramp;
    cx.in_range("ramp.max_velocity", r.max_velocity, 0.01, 5.0, "rad/s")?;
    cx.in_range("ramp.min_duration_s", r.min_duration_s, 0.0, 60.0, "s")?;
    cx.gains("ramp.kp", r.kp, 200.0)?;
    cx.gains("ramp.kd", r.kd, 20.0)?;
    let s = &raw.stopping;
    cx.in_range("stopping.damping_s", s.damping_s, 0.0, 60.0, "s")?;
    if s.stop_commands == 0 {
        return Err(cx.err(
            "stopping.stop_commands",
            0,
            "expected at least 1 stop command",
        ));
    }
    cx.gains("stopping.damping_kd", s.damping_kd, 20.0)?;
    let estop_buttons = if raw.safety.estop_buttons.trim().is_empty() {
        0
    } else {
        let b: a1_proto::Buttons = raw.safety.estop_buttons.parse().map_err(|e| {
            cx.err(
                "safety.estop_buttons",
                format!("{:?}", raw.safety.estop_buttons),
                format!("{e}; expected button names joined by '+', e.g. \"L2+B\""),
            )
        })?;
        b.bits()
    };

    let supervisor = SupervisorParams {
        joint_limits: model_limits,
        position_band: band,
        velocity_limit: l.velocity,
        power_limit: l.power,
        power_ticks: l.power_ticks,
        state_timeout_ticks: ((timeout_ms * 1e-3 / period).round() as u32).max(1),
        ramp_max_velocity: r.max_velocity,
        ramp_min_ticks: (r.min_duration_s / period).round() as u32,
        ramp_kp: r.kp,
        ramp_kd: r.kd,
        damping_kd: s.damping_kd,
        stop_damping_ticks: (s.damping_s / period).round() as u32,
        stop_command_ticks: s.stop_commands,
        estop_buttons,
        period,
    };

    let controller = controller_config(&raw.controller, &reference, period, cx)?;

    // Recording, telemetry, status.
    let recording = RecordingConfig {
        enabled: raw.recording.enabled,
        dir: resolve(base, &raw.recording.dir),
    };
    if !(64..=1 << 20).contains(&raw.telemetry.ring_capacity) {
        return Err(cx.err(
            "telemetry.ring_capacity",
            raw.telemetry.ring_capacity,
            "expected between 64 and 1048576 samples",
        ));
    }
    let status_socket = resolve(base, &raw.status.socket);
    if status_socket.as_os_str().len() > 100 {
        return Err(cx.err(
            "status.socket",
            status_socket.display(),
            "Unix socket paths must be shorter than 108 bytes",
        ));
    }

    // Emulator.
    let e = &raw.emulator;
    let clock: mock_motor::Clock = e.clock.parse().map_err(|_| {
        cx.err(
            "emulator.clock",
            format!("{:?}", e.clock),
            "expected \"realtime\" or \"lockstep\"",
        )
    })?;
    let listen = cx.addr("emulator.listen", &e.listen)?;
    if e.enabled && !listen.ip().is_loopback() {
        return Err(cx.err(
            "emulator.listen",
            &e.listen,
            "the embedded emulator serves on loopback only (127.0.0.1)",
        ));
    }
    let faults: mock_motor::FaultSpec = e.faults.parse().map_err(|err| {
        cx.err(
            "emulator.faults",
            format!("{:?}", e.faults),
            format!("{err}"),
        )
    })?;
    let truth = match &e.truth {
        None => None,
        Some(p) => Some(cx.existing_file("emulator.truth", base, p)?),
    };
    if let Some(q) = e.initial_q {
        for (j, v) in q.iter().enumerate() {
            let (lo, hi) = model_limits[j];
            cx.in_range(&format!("emulator.initial_q[{j}]"), *v, lo, hi, "rad")?;
        }
    }

    Ok(Config {
        path: cx.file.to_path_buf(),
        robot: RobotConfig {
            variant,
            leg,
            local,
            address,
        },
        urdf,
        controller,
        trajectory: TrajectoryConfig {
            reference,
            omega: t.omega,
        },
        limits: LimitsConfig { torque },
        supervisor,
        realtime: RealtimeConfig {
            period_ns: period_us * 1000,
            cpu: raw.realtime.cpu,
            priority: raw.realtime.priority,
            require_rt: raw.realtime.require_rt,
            lock_memory: raw.realtime.lock_memory,
        },
        recording,
        telemetry: TelemetryConfig {
            status_line: raw.telemetry.status_line,
            ring_capacity: raw.telemetry.ring_capacity,
        },
        status_socket,
        emulator: EmulatorConfig {
            enabled: e.enabled,
            clock,
            listen,
            faults,
            truth,
            seed: e.seed,
            initial_q: e.initial_q,
        },
    })
}

/// The leg of the dynamics model for a protocol leg.
pub fn model_leg(leg: a1_proto::Leg) -> leg_dynamics::Leg {
    match leg {
        a1_proto::Leg::FR => leg_dynamics::Leg::FR,
        a1_proto::Leg::FL => leg_dynamics::Leg::FL,
        a1_proto::Leg::RR => leg_dynamics::Leg::RR,
        a1_proto::Leg::RL => leg_dynamics::Leg::RL,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[robot]\nlocal = \"127.0.0.1:0\"\naddress = \"127.0.0.1:8007\"\n";

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("/etc/a1legd/test.toml"))
    }

    fn invalid(text: &str) -> (String, String, String) {
        match parse(text) {
            Err(ConfigError::Invalid {
                file,
                key,
                value,
                reason,
            }) => {
                assert_eq!(file, Path::new("/etc/a1legd/test.toml"));
                (key, value, reason)
            }
            other => panic!("expected an invalid-key error, got {other:?}"),
        }
    }

    #[test]
    fn minimal_config_gets_real_robot_defaults_elsewhere() {
        let c = parse("[robot]\n").unwrap();
        assert_eq!(c.robot.local, "0.0.0.0:8080".parse().unwrap());
        assert_eq!(c.robot.address, "192.168.123.10:8007".parse().unwrap());
        assert_eq!(c.controller, {
            let mut t = ControllerConfig::tuned();
            t.reference = c.trajectory.reference;
            t.period = 1e-3;
            t
        });
        assert_eq!(c.mode(), ControllerMode::Proposed);
        assert!(!c.emulator.enabled);
    }

    #[test]
    fn controller_overrides_apply_on_top_of_the_preset() {
        let c = parse(&format!(
            "{MINIMAL}[controller]\npreset = \"paper\"\nmode = \"conventional\"\ngains.lambda = 9.0\n"
        ))
        .unwrap();
        assert_eq!(c.controller.mode, adaptive::Mode::Conventional);
        assert_eq!(c.controller.gains.lambda, 9.0);
        assert_eq!(c.controller.filters, ControllerConfig::paper().filters);
    }

    #[test]
    fn unknown_top_level_key_is_named() {
        let (key, value, reason) = invalid(&format!("{MINIMAL}[limits]\ntorqe = 5.0\n"));
        assert!(key.starts_with("limits.torqe"), "{key}");
        assert!(value.contains("torqe"), "{value}");
        assert!(reason.contains("unknown field"), "{reason}");
    }

    #[test]
    fn unknown_controller_key_is_named_with_its_path() {
        let (key, _, reason) = invalid(&format!("{MINIMAL}[controller]\ngains.lambdaa = 3.0\n"));
        assert_eq!(key, "controller.gains.lambdaa");
        assert!(reason.contains("lambdaa"), "{reason}");
    }

    #[test]
    fn controller_validation_error_names_the_key_and_value() {
        let (key, value, reason) =
            invalid(&format!("{MINIMAL}[controller]\ngains.lambda = -1.0\n"));
        assert_eq!(key, "controller.gains.lambda");
        assert_eq!(value, "-1.0");
        assert!(!reason.is_empty());
    }

    #[test]
    fn torque_above_the_actuator_peak_is_refused() {
        let (key, value, reason) = invalid(&format!("{MINIMAL}[limits]\ntorque = 40.0\n"));
        assert_eq!(key, "limits.torque");
        assert_eq!(value, "40");
        assert!(reason.contains("33.5"), "{reason}");
        let (key, _, _) = invalid(&format!("{MINIMAL}[limits]\ntorque = [10.0, 33.6, 5.0]\n"));
        assert_eq!(key, "limits.torque[1]");
    }

    #[test]
    fn bad_addresses_and_types_are_explained() {
        let (key, value, _) = invalid("[robot]\naddress = \"192.168.123.10\"\n");
        assert_eq!(key, "robot.address");
        assert!(value.contains("192.168.123.10"));
        let (key, _, _) = invalid("[robot]\naddress = \"192.168.123.10:0\"\n");
        assert_eq!(key, "robot.address");
        let (key, _, reason) = invalid(&format!("{MINIMAL}[realtime]\npriority = \"high\"\n"));
        assert!(key.starts_with("realtime.priority"), "{key}");
        assert!(reason.contains("invalid type"), "{reason}");
        let (key, _, _) = invalid(&format!("{MINIMAL}[realtime]\npriority = 120\n"));
        assert_eq!(key, "realtime.priority");
    }

    #[test]
    fn missing_files_are_refused() {
        let (key, _, reason) = invalid(&format!("{MINIMAL}[model]\nurdf = \"nope/a1.urdf\"\n"));
        assert_eq!(key, "model.urdf");
        assert!(reason.contains("no such file"), "{reason}");
    }

    #[test]
    fn a_trajectory_leaving_the_band_is_refused() {
        let (key, _, reason) = invalid(&format!(
            "{MINIMAL}[trajectory]\noffset = [-0.1, 0.64, -1.0]\namplitude = [0.3, 1.0, -0.57]\nfrequency_hz = [0.95, 0.66, 1.05]\nomega = 8.0\n"
        ));
        assert_eq!(key, "trajectory.offset[2]");
        assert!(reason.contains("protection band"), "{reason}");
    }

    #[test]
    fn emulator_must_be_on_loopback_and_faults_must_parse() {
        let (key, _, _) = invalid(&format!(
            "{MINIMAL}[emulator]\nenabled = true\nlisten = \"0.0.0.0:8007\"\n"
        ));
        assert_eq!(key, "emulator.listen");
        let (key, _, _) = invalid(&format!("{MINIMAL}[emulator]\nfaults = \"dorp=0.1\"\n"));
        assert_eq!(key, "emulator.faults");
    }

    #[test]
    fn syntax_error_reports_line() {
        let (key, _, _) = invalid("[robot\n");
        assert!(key.contains("line 1"), "{key}");
    }

    #[test]
    fn reload_differences_list_restart_only_sections() {
        let a = parse(MINIMAL).unwrap();
        let b = parse(&format!("{MINIMAL}[controller]\nmode = \"composite\"\n")).unwrap();
        assert!(a.restart_only_differences(&b).is_empty());
        let c = parse(&format!(
            "{MINIMAL}[controller]\nparameters.rigid = \"paper7\"\n"
        ))
        .unwrap();
        assert_eq!(
            a.restart_only_differences(&c),
            vec!["controller.parameters"]
        );
    }

    #[test]
    fn shipped_configs_are_valid() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        let d = Config::load(&root.join("default.toml")).unwrap();
        assert!(d.emulator.enabled);
        assert_eq!(d.mode(), ControllerMode::Proposed);
        let r = Config::load(&root.join("robot.toml")).unwrap();
        assert!(!r.emulator.enabled);
        assert_eq!(r.robot.address, "192.168.123.10:8007".parse().unwrap());
        assert_eq!(r.robot.local, "0.0.0.0:8080".parse().unwrap());
    }
}
