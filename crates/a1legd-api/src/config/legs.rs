//! `[legs.<leg>]`: what one driven leg does differently from the robot-wide sections. Each
//! leg table may hold `controller`, `trajectory` and `limits` tables, merged key by key over
//! the robot-wide ones and then checked exactly as those are; an error names the leg's key
//! (`legs.FL.limits.torque`). A leg without a table runs the robot-wide settings.

use super::controller::controller_config;
use super::supervision::{Common, RawLimits, supervisor_params};

/// What a leg without its own section runs, and what its own sections are built with.
pub(super) struct LegDefaults {
    pub(super) supervision: Common,
    pub(super) trajectory: TrajectoryConfig,
    pub(super) position_band: f64,
    pub(super) velocity: f64,
}
use super::context::{ConfigError, Cx};
use super::supervision::LimitsConfig;
use super::trajectory::RawTrajectory;
use super::trajectory::TrajectoryConfig;
use a1_proto::{Leg, LegSet};
use adaptive::ControllerConfig;
use leg_loop::supervisor::SupervisorParams;
use serde::Deserialize;

/// The sections a leg table may override.
const LEG_SECTIONS: [&str; 3] = ["controller", "trajectory", "limits"];

/// A leg's own settings; `None` where it runs the robot-wide section.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LegOverrides {
    /// Resolved when the leg overrides `controller` or `trajectory` (the controller is
    /// designed along the leg's path).
    pub controller: Option<ControllerConfig>,
    pub trajectory: Option<TrajectoryConfig>,
    pub limits: Option<LimitsConfig>,
    /// Resolved when the leg overrides `limits`.
    pub supervisor: Option<SupervisorParams>,
}

/// The robot-wide sections as written, for merging under a leg's.
pub(super) struct RobotWide<'a> {
    pub(super) controller: &'a toml::Table,
    pub(super) trajectory: Option<&'a toml::Table>,
    pub(super) limits: Option<&'a toml::Table>,
}

/// Every leg table checked: a driven leg's name, known sections only, each merged and built.
pub(super) fn build_legs(
    tables: &toml::Table,
    driven: LegSet,
    wide: &RobotWide<'_>,
    common: &LegDefaults,
    cx: &Cx,
) -> Result<[Option<LegOverrides>; 4], ConfigError> {
    let mut out: [Option<LegOverrides>; 4] = Default::default();
    for (name, value) in tables {
        let key = format!("legs.{name}");
        let leg: Leg = name
            .parse()
            .map_err(|_| cx.err(&key, name, "expected one of FR, FL, RR, RL"))?;
        if !driven.contains(leg) {
            return Err(cx.err(
                &key,
                name,
                format!("{leg} is not driven (robot.legs = \"{driven}\")"),
            ));
        }
        let toml::Value::Table(table) = value else {
            return Err(cx.err(&key, value, "expected a table"));
        };
        out[leg.index()] = Some(build_leg(leg, table, wide, common, cx)?);
    }
    Ok(out)
}

fn build_leg(
    leg: Leg,
    table: &toml::Table,
    wide: &RobotWide<'_>,
    common: &LegDefaults,
    cx: &Cx,
) -> Result<LegOverrides, ConfigError> {
    for (section, value) in table {
        if !LEG_SECTIONS.contains(&section.as_str()) {
            return Err(cx.err(
                &format!("legs.{leg}.{section}"),
                value,
                format!("expected one of {}", LEG_SECTIONS.join(", ")),
            ));
        }
    }
    let own = |section: &str| match table.get(section) {
        Some(toml::Value::Table(t)) => Ok(Some(t)),
        Some(other) => Err(cx.err(&format!("legs.{leg}.{section}"), other, "expected a table")),
        None => Ok(None),
    };
    let (own_controller, own_trajectory, own_limits) =
        (own("controller")?, own("trajectory")?, own("limits")?);
    let on_leg = |e: ConfigError| on_leg(e, leg);
    let mut out = LegOverrides::default();
    let trajectory = match own_trajectory {
        Some(t) => {
            let merged = merged(wide.trajectory, t);
            let raw: RawTrajectory = typed(merged, &format!("legs.{leg}.trajectory"), cx)?;
            Some(raw.build(cx).map_err(on_leg)?)
        }
        None => None,
    };
    let limits = match own_limits {
        Some(t) => {
            let raw: RawLimits = typed(merged(wide.limits, t), &format!("legs.{leg}.limits"), cx)?;
            Some(raw.build(cx).map_err(on_leg)?)
        }
        None => None,
    };
    let path = trajectory.as_ref().unwrap_or(&common.trajectory);
    let (band, velocity) = limits
        .as_ref()
        .map_or((common.position_band, common.velocity), |l| {
            (l.position_band, l.velocity)
        });
    if trajectory.is_some() || limits.is_some() {
        path.check_inside_band(&common.supervision.joint_limits, band, velocity, cx)
            .map_err(on_leg)?;
    }
    if own_controller.is_some() || trajectory.is_some() {
        let table = merged(
            Some(wide.controller),
            own_controller.unwrap_or(&toml::Table::new()),
        );
        let c = controller_config(&table, &path.reference, common.supervision.period, cx)
            .map_err(on_leg)?;
        out.controller = Some(c);
    }
    if let Some(l) = limits {
        out.supervisor = Some(supervisor_params(&common.supervision, &l));
        out.limits = Some(l.config);
    }
    out.trajectory = trajectory;
    Ok(out)
}

/// `over` merged key by key into `base` (tables recursively; anything else replaced).
fn merged(base: Option<&toml::Table>, over: &toml::Table) -> toml::Table {
    let mut out = base.cloned().unwrap_or_default();
    for (k, v) in over {
        match (out.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => {
                *b = merged(Some(b), o);
            }
            _ => {
                out.insert(k.clone(), v.clone());
            }
        }
    }
    out
}

/// A merged table read as its section's type (unknown keys refused).
fn typed<T: for<'de> Deserialize<'de>>(
    table: toml::Table,
    key: &str,
    cx: &Cx,
) -> Result<T, ConfigError> {
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| cx.err(key, "(table)", e.message().trim()))
}

/// An error of a leg's merged section, keyed under the leg's table.
fn on_leg(e: ConfigError, leg: Leg) -> ConfigError {
    match e {
        ConfigError::Invalid {
            file,
            key,
            value,
            reason,
        } => ConfigError::Invalid {
            file,
            key: format!("legs.{leg}.{key}"),
            value,
            reason,
        },
        other => other,
    }
}
