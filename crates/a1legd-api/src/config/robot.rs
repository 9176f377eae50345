//! `[robot]` (the robot's endpoint) and `[model]` (the nominal model).

use super::context::{ConfigError, Cx};
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRobot {
    #[serde(default = "default_variant")]
    variant: String,
    /// One driven leg (the form of one-leg configurations).
    leg: Option<String>,
    /// The driven legs: "all", "FR,RL" or ["FR", "RL"].
    legs: Option<toml::Value>,
    fault_scope: Option<String>,
    #[serde(default = "default_local")]
    local: String,
    #[serde(default = "default_robot_address")]
    address: String,
}

fn default_variant() -> String {
    "a1".into()
}
fn default_local() -> String {
    "0.0.0.0:8080".into()
}
fn default_robot_address() -> String {
    "192.168.123.10:8007".into()
}

#[derive(Debug, Clone, PartialEq)]
pub struct RobotConfig {
    pub variant: a1_proto::Robot,
    /// The driven legs (at least one).
    pub legs: a1_proto::LegSet,
    /// What a fault on one leg damps: the whole robot or that leg.
    pub fault_scope: leg_loop::FaultScope,
    pub local: SocketAddr,
    /// The robot's address (ignored when the embedded emulator runs: it gets the emulator's).
    pub address: SocketAddr,
}

impl RawRobot {
    pub(super) fn build(self, cx: &Cx) -> Result<RobotConfig, ConfigError> {
        let variant: a1_proto::Robot = self.variant.parse().map_err(|_| {
            cx.err(
                "robot.variant",
                format!("{:?}", self.variant),
                "expected \"a1\" or \"go1\"",
            )
        })?;
        let legs = driven_legs(self.leg.as_deref(), self.legs.as_ref(), cx)?;
        let fault_scope = match self.fault_scope.as_deref() {
            None => leg_loop::FaultScope::Robot,
            Some(text) => leg_loop::FaultScope::from_name(text).ok_or_else(|| {
                cx.err(
                    "robot.fault_scope",
                    format!("{text:?}"),
                    "expected \"robot\" (a fault on any leg damps every leg) or \"leg\" (only that leg)",
                )
            })?,
        };
        let local = cx.addr("robot.local", &self.local)?;
        let address = cx.addr("robot.address", &self.address)?;
        if address.port() == 0 {
            return Err(cx.err(
                "robot.address",
                &self.address,
                "the robot's port cannot be 0",
            ));
        }
        if address.ip().is_unspecified() {
            return Err(cx.err(
                "robot.address",
                &self.address,
                "expected the robot's own address, not an unspecified one",
            ));
        }
        // An IPv6 socket would see an IPv4 robot's datagrams from a mapped address and take
        // each of them for a foreign one: the daemon would never connect.
        if local.is_ipv4() != address.is_ipv4() {
            return Err(cx.err(
                "robot.local",
                &self.local,
                format!(
                    "expected the same IP version as robot.address ({address}): an IPv{} \
                     socket cannot talk to an IPv{} robot here",
                    if local.is_ipv4() { 4 } else { 6 },
                    if address.is_ipv4() { 4 } else { 6 },
                ),
            ));
        }
        Ok(RobotConfig {
            variant,
            legs,
            fault_scope,
            local,
            address,
        })
    }
}

/// `robot.leg` (one leg) or `robot.legs` (a set); neither is FR alone.
fn driven_legs(
    leg: Option<&str>,
    legs: Option<&toml::Value>,
    cx: &Cx,
) -> Result<a1_proto::LegSet, ConfigError> {
    const EXPECTED: &str =
        "expected \"all\" or leg names (FR, FL, RR, RL), as \"FR,RL\" or [\"FR\", \"RL\"]";
    let set = match (leg, legs) {
        (Some(_), Some(v)) => {
            return Err(cx.err(
                "robot.legs",
                v,
                "give robot.leg (one leg) or robot.legs, not both",
            ));
        }
        (Some(one), None) => one
            .parse::<a1_proto::Leg>()
            .map(|l| a1_proto::LegSet::of(&[l]))
            .map_err(|_| {
                cx.err(
                    "robot.leg",
                    format!("{one:?}"),
                    "expected one of FR, FL, RR, RL",
                )
            })?,
        (None, None) => a1_proto::LegSet::of(&[a1_proto::Leg::FR]),
        (None, Some(toml::Value::String(text))) => text
            .parse::<a1_proto::LegSet>()
            .map_err(|_| cx.err("robot.legs", format!("{text:?}"), EXPECTED))?,
        (None, Some(toml::Value::Array(names))) => {
            let mut legs = Vec::new();
            for n in names {
                let leg = n
                    .as_str()
                    .and_then(|t| t.parse::<a1_proto::Leg>().ok())
                    .ok_or_else(|| cx.err("robot.legs", n, EXPECTED))?;
                legs.push(leg);
            }
            a1_proto::LegSet::of(&legs)
        }
        (None, Some(other)) => return Err(cx.err("robot.legs", other, EXPECTED)),
    };
    if set.is_empty() {
        return Err(cx.err("robot.legs", "[]", "expected at least one leg"));
    }
    Ok(set)
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawModel {
    /// Nominal URDF (default: the built-in nominal A1 set).
    urdf: Option<PathBuf>,
}

impl RawModel {
    /// The nominal URDF, `None` for the built-in set.
    pub(super) fn build(self, cx: &Cx) -> Result<Option<PathBuf>, ConfigError> {
        self.urdf
            .map(|p| cx.existing_file("model.urdf", &p))
            .transpose()
    }
}
