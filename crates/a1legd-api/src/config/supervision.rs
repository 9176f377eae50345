//! The sections the supervisor runs on: `[limits]`, `[timeouts]`, `[ramp]`, `[stopping]` and
//! `[safety]`. Each checks its keys and converts times to ticks of the loop's period;
//! [`supervisor_params`] puts them together.

use super::{ConfigError, Cx, MAX_TORQUE, MAX_VELOCITY};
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

#[derive(Debug, Clone, PartialEq)]
pub struct LimitsConfig {
    pub torque: [f64; JOINTS],
}

/// `[limits]` checked: the torque limit applied after the controller and the trip levels.
pub(super) struct Limits {
    pub(super) config: LimitsConfig,
    pub(super) position_band: f64,
    velocity: f64,
    power: f64,
    power_ticks: u32,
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
        Ok(Limits {
            config: LimitsConfig { torque },
            position_band: self.position_band,
            velocity: self.velocity,
            power: self.power,
            power_ticks: self.power_ticks,
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawTimeouts {
    state_timeout_ms: f64,
}

impl Default for RawTimeouts {
    fn default() -> Self {
        Self {
            state_timeout_ms: 20.0,
        }
    }
}

impl RawTimeouts {
    /// The state timeout in ticks of `period` (s); at least 2 periods are asked for.
    pub(super) fn build(self, period: f64, cx: &Cx) -> Result<u32, ConfigError> {
        let timeout_ms = cx.in_range(
            "timeouts.state_timeout_ms",
            self.state_timeout_ms,
            2.0 * period * 1e3,
            1000.0,
            "ms",
        )?;
        Ok(((timeout_ms * 1e-3 / period).round() as u32).max(1))
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawRamp {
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

/// `[ramp]` checked, its duration in ticks.
pub(super) struct Ramp {
    max_velocity: f64,
    min_ticks: u32,
    kp: [f64; 3],
    kd: [f64; 3],
}

impl RawRamp {
    pub(super) fn build(self, period: f64, cx: &Cx) -> Result<Ramp, ConfigError> {
        cx.in_range("ramp.max_velocity", self.max_velocity, 0.01, 5.0, "rad/s")?;
        cx.in_range("ramp.min_duration_s", self.min_duration_s, 0.0, 60.0, "s")?;
        cx.gains("ramp.kp", self.kp, 200.0)?;
        cx.gains("ramp.kd", self.kd, 20.0)?;
        Ok(Ramp {
            max_velocity: self.max_velocity,
            min_ticks: (self.min_duration_s / period).round() as u32,
            kp: self.kp,
            kd: self.kd,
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
        Self {
            damping_s: 0.5,
            stop_commands: 20,
            damping_kd: [2.0; 3],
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
}

impl Default for RawSafety {
    fn default() -> Self {
        Self {
            estop_buttons: "L2+B".into(),
        }
    }
}

impl RawSafety {
    /// The e-stop chord as the remote's button mask; 0 disables it.
    pub(super) fn build(self, cx: &Cx) -> Result<u16, ConfigError> {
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

/// The supervisor's parameters from the checked sections.
pub(super) fn supervisor_params(
    joint_limits: [(f64, f64); JOINTS],
    period: f64,
    limits: &Limits,
    state_timeout_ticks: u32,
    ramp: Ramp,
    stopping: Stopping,
    estop_buttons: u16,
) -> SupervisorParams {
    SupervisorParams {
        joint_limits,
        position_band: limits.position_band,
        velocity_limit: limits.velocity,
        power_limit: limits.power,
        power_ticks: limits.power_ticks,
        state_timeout_ticks,
        ramp_max_velocity: ramp.max_velocity,
        ramp_min_ticks: ramp.min_ticks,
        ramp_kp: ramp.kp,
        ramp_kd: ramp.kd,
        damping_kd: stopping.damping_kd,
        stop_damping_ticks: stopping.damping_ticks,
        stop_command_ticks: stopping.stop_commands,
        estop_buttons,
        period,
    }
}
