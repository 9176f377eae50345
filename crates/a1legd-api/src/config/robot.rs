//! `[robot]` (the robot's endpoint) and `[model]` (the nominal model).

use super::{ConfigError, Cx};
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRobot {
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

#[derive(Debug, Clone, PartialEq)]
pub struct RobotConfig {
    pub variant: a1_proto::Robot,
    pub leg: a1_proto::Leg,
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
        let leg: a1_proto::Leg = self.leg.parse().map_err(|_| {
            cx.err(
                "robot.leg",
                format!("{:?}", self.leg),
                "expected one of FR, FL, RR, RL",
            )
        })?;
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
            leg,
            local,
            address,
        })
    }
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
