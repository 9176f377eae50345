//! The sections the supervisor runs on: `[limits]`, `[timeouts]`, `[ramp]`, `[stopping]` and
//! `[safety]`. Each checks its keys; sequencing times become ticks of the loop's period,
//! timeouts stay wall time (ns);
//! [`supervisor_params`] puts them together.

use super::context::{ConfigError, Cx, MAX_TORQUE, MAX_VELOCITY};
use leg_loop::supervisor::SupervisorParams;
use leg_loop::telemetry::JOINTS;
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawLimits {
    torque: TorqueLimit,
    position_band: f64,
    velocity: f64,
    power: f64,
    power_ticks: u32,
    following_error: f64,
    following_ms: f64,
    temperature_warn: f64,
    temperature_derate: f64,
    temperature_fault: f64,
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
            following_error: 0.5,
            following_ms: 250.0,
            temperature_warn: 60.0,
            temperature_derate: 65.0,
            temperature_fault: 80.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct LimitsConfig {
    pub torque: [f64; JOINTS],
}

/// `[limits]` checked: the torque limit applied after the controller and the trip levels.
pub(super) struct Limits {
    pub(super) config: LimitsConfig,
    pub(super) position_band: f64,
    pub(super) velocity: f64,
    power: f64,
    power_ticks: u32,
    following_error: f64,
    following_ns: u64,
    temperature: [f64; 3],
}

impl RawLimits {
    pub(super) fn build(self, cx: &Cx) -> Result<Limits, ConfigError> {
        let torque = match self.torque {
            TorqueLimit::All(v) => [v; 3],
            TorqueLimit::PerJoint(v) => v,
        };
        for (j, v) in torque.iter().enumerate() {
            let key = match self.torque {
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
        cx.in_range("limits.position_band", self.position_band, 0.0, 0.5, "rad")?;
        cx.in_range("limits.velocity", self.velocity, 0.1, MAX_VELOCITY, "rad/s")?;
        cx.positive("limits.power", self.power)?;
        if self.power_ticks == 0 {
            return Err(cx.err("limits.power_ticks", 0, "expected at least 1 tick"));
        }
        cx.in_range(
            "limits.following_error",
            self.following_error,
            0.01,
            3.0,
            "rad",
        )?;
        cx.in_range(
            "limits.following_ms",
            self.following_ms,
            1.0,
            10_000.0,
            "ms",
        )?;
        cx.in_range(
            "limits.temperature_fault",
            self.temperature_fault,
            30.0,
            120.0,
            "deg C",
        )?;
        let below_fault = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 && v < self.temperature_fault {
                Ok(())
            } else {
                Err(cx.err(
                    key,
                    v,
                    format!(
                        "expected a temperature in [0, limits.temperature_fault = {}) deg C",
                        self.temperature_fault
                    ),
                ))
            }
        };
        below_fault("limits.temperature_warn", self.temperature_warn)?;
        below_fault("limits.temperature_derate", self.temperature_derate)?;
        Ok(Limits {
            config: LimitsConfig { torque },
            position_band: self.position_band,
            velocity: self.velocity,
            power: self.power,
            power_ticks: self.power_ticks,
            following_error: self.following_error,
            following_ns: ms_to_ns(self.following_ms),
            temperature: [
                self.temperature_warn,
                self.temperature_derate,
                self.temperature_fault,
            ],
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawTimeouts {
    state_timeout_ms: f64,
    frozen_ms: f64,
    /// Unset: 20 ms, or two periods if longer.
    max_state_age_ms: Option<f64>,
}

impl Default for RawTimeouts {
    fn default() -> Self {
        Self {
            state_timeout_ms: 20.0,
            frozen_ms: 50.0,
            max_state_age_ms: None,
        }
    }
}

/// `[timeouts]` checked, in wall time (ns): the loop measures them on its clock.
pub(super) struct Timeouts {
    state_timeout_ns: u64,
    frozen_ns: u64,
    max_state_age_ns: u64,
}

fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

impl RawTimeouts {
    /// At least 2 periods (s) are asked for each.
    pub(super) fn build(self, period: f64, cx: &Cx) -> Result<Timeouts, ConfigError> {
        let min_ms = 2.0 * period * 1e3;
        cx.in_range(
            "timeouts.state_timeout_ms",
            self.state_timeout_ms,
            min_ms,
            1000.0,
            "ms",
        )?;
        cx.in_range("timeouts.frozen_ms", self.frozen_ms, min_ms, 1000.0, "ms")?;
        let max_state_age_ms = self.max_state_age_ms.unwrap_or(min_ms.max(20.0));
        cx.in_range(
            "timeouts.max_state_age_ms",
            max_state_age_ms,
            min_ms,
            1000.0,
            "ms",
        )?;
        Ok(Timeouts {
            state_timeout_ns: ms_to_ns(self.state_timeout_ms),
            frozen_ns: ms_to_ns(self.frozen_ms),
            max_state_age_ns: ms_to_ns(max_state_age_ms),
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawPlausibility {
    max_velocity: f64,
    max_torque: f64,
    velocity_mismatch: f64,
    position_margin: f64,
    temperature_step: f64,
    /// Unset: 20 ms, or two periods if longer.
    fault_ms: Option<f64>,
}

impl Default for RawPlausibility {
    fn default() -> Self {
        let p = SupervisorParams::default();
        Self {
            max_velocity: p.plausible_velocity,
            max_torque: p.plausible_torque,
            velocity_mismatch: p.plausible_velocity_mismatch,
            position_margin: p.plausible_position_margin,
            temperature_step: p.plausible_temperature_step,
            fault_ms: None,
        }
    }
}

/// `[plausibility]` checked: what no motor can have reported, and how long implausible
/// states may last before they latch a fault.
pub(super) struct Plausibility {
    max_velocity: f64,
    max_torque: f64,
    velocity_mismatch: f64,
    position_margin: f64,
    temperature_step: f64,
    fault_ns: u64,
}

impl RawPlausibility {
    /// The speed bound must lie above the velocity trip (`limits.velocity`): a fast joint
    /// trips as too fast, it is not hidden as implausible.
    pub(super) fn build(
        self,
        velocity_trip: f64,
        period: f64,
        cx: &Cx,
    ) -> Result<Plausibility, ConfigError> {
        if !(self.max_velocity.is_finite()
            && self.max_velocity > velocity_trip
            && self.max_velocity <= 100.0)
        {
            return Err(cx.err(
                "plausibility.max_velocity",
                self.max_velocity,
                format!("expected a speed in (limits.velocity = {velocity_trip}, 100] rad/s"),
            ));
        }
        cx.in_range(
            "plausibility.max_torque",
            self.max_torque,
            MAX_TORQUE,
            200.0,
            "N m",
        )?;
        cx.in_range(
            "plausibility.velocity_mismatch",
            self.velocity_mismatch,
            0.5,
            100.0,
            "rad/s",
        )?;
        cx.in_range(
            "plausibility.position_margin",
            self.position_margin,
            0.0,
            0.5,
            "rad",
        )?;
        cx.in_range(
            "plausibility.temperature_step",
            self.temperature_step,
            1.0,
            100.0,
            "deg C",
        )?;
        let min_ms = 2.0 * period * 1e3;
        let default_ms = SupervisorParams::default().implausible_fault_ns as f64 * 1e-6;
        let fault_ms = self.fault_ms.unwrap_or(min_ms.max(default_ms));
        cx.in_range("plausibility.fault_ms", fault_ms, min_ms, 1000.0, "ms")?;
        Ok(Plausibility {
            max_velocity: self.max_velocity,
            max_torque: self.max_torque,
            velocity_mismatch: self.velocity_mismatch,
            position_margin: self.position_margin,
            temperature_step: self.temperature_step,
            fault_ns: ms_to_ns(fault_ms),
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawRamp {
    max_velocity: f64,
    min_duration_s: f64,
    kp: [f64; 3],
    kd: [f64; 3],
    torque_limit: f64,
    start_states: u32,
    start_spread: f64,
}

/// The loop's own defaults (`SupervisorParams::default()`, at its 1 kHz), stated once.
impl Default for RawRamp {
    fn default() -> Self {
        let d = SupervisorParams::default();
        Self {
            max_velocity: d.ramp_max_velocity,
            min_duration_s: f64::from(d.ramp_min_ticks) * d.period,
            kp: d.ramp_kp,
            kd: d.ramp_kd,
            torque_limit: d.pd_torque_limit,
            start_states: d.start_states,
            start_spread: d.start_spread,
        }
    }
}

/// `[ramp]` checked, its duration in ticks.
pub(super) struct Ramp {
    max_velocity: f64,
    min_ticks: u32,
    kp: [f64; 3],
    kd: [f64; 3],
    torque_limit: f64,
    start_states: u32,
    start_spread: f64,
}

impl RawRamp {
    pub(super) fn build(self, period: f64, cx: &Cx) -> Result<Ramp, ConfigError> {
        cx.in_range("ramp.max_velocity", self.max_velocity, 0.01, 5.0, "rad/s")?;
        cx.in_range("ramp.min_duration_s", self.min_duration_s, 0.0, 60.0, "s")?;
        cx.gains("ramp.kp", self.kp, 200.0)?;
        cx.gains("ramp.kd", self.kd, 20.0)?;
        cx.in_range(
            "ramp.torque_limit",
            self.torque_limit,
            0.1,
            MAX_TORQUE,
            "N m",
        )?;
        if !(1..=1000).contains(&self.start_states) {
            return Err(cx.err(
                "ramp.start_states",
                self.start_states,
                "expected 1 to 1000 states",
            ));
        }
        cx.in_range("ramp.start_spread", self.start_spread, 0.0, 0.5, "rad")?;
        Ok(Ramp {
            max_velocity: self.max_velocity,
            min_ticks: (self.min_duration_s / period).round() as u32,
            kp: self.kp,
            kd: self.kd,
            torque_limit: self.torque_limit,
            start_states: self.start_states,
            start_spread: self.start_spread,
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawStopping {
    damping_s: f64,
    stop_commands: u32,
    damping_kd: [f64; 3],
}

impl Default for RawStopping {
    fn default() -> Self {
        let d = SupervisorParams::default();
        Self {
            damping_s: f64::from(d.stop_damping_ticks) * d.period,
            stop_commands: d.stop_command_ticks,
            damping_kd: d.damping_kd,
        }
    }
}

/// `[stopping]` checked, its damping time in ticks.
pub(super) struct Stopping {
    damping_ticks: u32,
    stop_commands: u32,
    damping_kd: [f64; 3],
}

impl RawStopping {
    pub(super) fn build(self, period: f64, cx: &Cx) -> Result<Stopping, ConfigError> {
        cx.in_range("stopping.damping_s", self.damping_s, 0.0, 60.0, "s")?;
        if self.stop_commands == 0 {
            return Err(cx.err(
                "stopping.stop_commands",
                0,
                "expected at least 1 stop command",
            ));
        }
        cx.gains("stopping.damping_kd", self.damping_kd, 20.0)?;
        Ok(Stopping {
            damping_ticks: (self.damping_s / period).round() as u32,
            stop_commands: self.stop_commands,
            damping_kd: self.damping_kd,
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawSafety {
    /// Remote buttons that together trigger an e-stop ("" disables), e.g. "L2+B".
    estop_buttons: String,
    /// What the motors the loop does not drive are sent: "passive" or "brake".
    other_motors: String,
}

impl Default for RawSafety {
    fn default() -> Self {
        Self {
            estop_buttons: "L2+B".into(),
            other_motors: "passive".into(),
        }
    }
}

/// `[safety]` checked.
pub(super) struct Safety {
    /// The e-stop chord as the remote's button mask; 0 disables it.
    pub(super) estop_buttons: u16,
    pub(super) other_motors: OtherMotors,
}

/// The command of the motors the loop does not drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OtherMotors {
    /// Servo mode, no gains, zero torque: the joints move freely.
    Passive,
    /// Mode 0: the drivers short the windings, the joints resist motion.
    Brake,
}

impl OtherMotors {
    pub fn command(self) -> a1_proto::MotorCmd {
        match self {
            OtherMotors::Passive => a1_proto::MotorCmd::init(),
            OtherMotors::Brake => a1_proto::MotorCmd::stop(),
        }
    }
}

impl RawSafety {
    pub(super) fn build(self, cx: &Cx) -> Result<Safety, ConfigError> {
        let other_motors = match self.other_motors.as_str() {
            "passive" => OtherMotors::Passive,
            "brake" => OtherMotors::Brake,
            other => {
                return Err(cx.err(
                    "safety.other_motors",
                    format!("{other:?}"),
                    "expected \"passive\" (zero torque) or \"brake\"",
                ));
            }
        };
        Ok(Safety {
            estop_buttons: self.estop_chord(cx)?,
            other_motors,
        })
    }

    fn estop_chord(&self, cx: &Cx) -> Result<u16, ConfigError> {
        if self.estop_buttons.trim().is_empty() {
            return Ok(0);
        }
        let b: a1_proto::Buttons = self.estop_buttons.parse().map_err(|e| {
            cx.err(
                "safety.estop_buttons",
                format!("{:?}", self.estop_buttons),
                format!("{e}; expected button names joined by '+', e.g. \"L2+B\""),
            )
        })?;
        Ok(b.bits())
    }
}

/// The sections every leg shares: sequencing, timeouts and the e-stop.
pub(super) struct Common {
    pub(super) joint_limits: [(f64, f64); JOINTS],
    pub(super) period: f64,
    pub(super) timeouts: Timeouts,
    pub(super) ramp: Ramp,
    pub(super) stopping: Stopping,
    pub(super) plausibility: Plausibility,
    pub(super) estop_buttons: u16,
}

/// The supervisor's parameters from the checked sections.
pub(super) fn supervisor_params(common: &Common, limits: &Limits) -> SupervisorParams {
    let Common {
        joint_limits,
        period,
        timeouts,
        ramp,
        stopping,
        plausibility,
        estop_buttons,
    } = common;
    SupervisorParams {
        joint_limits: *joint_limits,
        position_band: limits.position_band,
        velocity_limit: limits.velocity,
        power_limit: limits.power,
        power_ticks: limits.power_ticks,
        state_timeout_ns: timeouts.state_timeout_ns,
        frozen_timeout_ns: timeouts.frozen_ns,
        start_states: ramp.start_states,
        start_spread: ramp.start_spread,
        pd_torque_limit: ramp.torque_limit,
        following_error: limits.following_error,
        following_ns: limits.following_ns,
        temperature_warn: limits.temperature[0],
        temperature_derate: limits.temperature[1],
        temperature_fault: limits.temperature[2],
        ramp_max_velocity: ramp.max_velocity,
        ramp_min_ticks: ramp.min_ticks,
        ramp_kp: ramp.kp,
        ramp_kd: ramp.kd,
        damping_kd: stopping.damping_kd,
        stop_damping_ticks: stopping.damping_ticks,
        stop_command_ticks: stopping.stop_commands,
        estop_buttons: *estop_buttons,
        plausible_velocity: plausibility.max_velocity,
        plausible_torque: plausibility.max_torque,
        plausible_velocity_mismatch: plausibility.velocity_mismatch,
        plausible_position_margin: plausibility.position_margin,
        plausible_temperature_step: plausibility.temperature_step,
        implausible_fault_ns: plausibility.fault_ns,
        max_state_age_ns: timeouts.max_state_age_ns,
        period: *period,
    }
}
