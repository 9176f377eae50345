//! `[ros2]`: the ROS 2 interface over DDS (restart-only).

use super::context::{ConfigError, Cx};
use serde::Deserialize;
use std::net::IpAddr;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawRos2 {
    enabled: bool,
    domain_id: Option<u16>,
    namespace: String,
    node_name: String,
    rate_hz: f64,
    networks: Vec<String>,
    accept_setpoints: bool,
}

impl Default for RawRos2 {
    fn default() -> Self {
        Self {
            enabled: false,
            domain_id: None,
            namespace: "/".to_string(),
            node_name: "a1legd".to_string(),
            rate_hz: 500.0,
            networks: Vec::new(),
            accept_setpoints: false,
        }
    }
}

/// `[ros2]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Config {
    pub enabled: bool,
    /// `ros2.domain_id`, else the `ROS_DOMAIN_ID` of the daemon's environment, else 0.
    pub domain_id: u16,
    pub namespace: String,
    pub node_name: String,
    /// Joint states and desired states per second (the loop's rate divides by it).
    pub rate_hz: f64,
    /// The only networks DDS uses; empty: every interface.
    pub networks: Vec<IpAddr>,
    /// Whether trajectories and positions from ROS 2 may drive the leg (within
    /// `trajectory.max_velocity` and `trajectory.max_acceleration`).
    pub accept_setpoints: bool,
}

/// The fastest loop (250 us): more joint states than ticks cannot be sent.
const MAX_RATE_HZ: f64 = 4000.0;

/// DDS domain ids ROS 2 can use (the RTPS port formula runs out above 232).
const MAX_DOMAIN_ID: u16 = 232;

impl RawRos2 {
    pub(super) fn build(self, cx: &Cx) -> Result<Ros2Config, ConfigError> {
        let domain_id = match self.domain_id {
            Some(d) => d,
            None => domain_from_env(cx)?,
        };
        if domain_id > MAX_DOMAIN_ID {
            return Err(cx.err(
                "ros2.domain_id",
                domain_id,
                format!("expected a DDS domain id in [0, {MAX_DOMAIN_ID}]"),
            ));
        }
        if !(self.namespace.starts_with('/')
            && self
                .namespace
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
            && !self.namespace.contains("//"))
        {
            return Err(cx.err(
                "ros2.namespace",
                &self.namespace,
                "expected a ROS namespace: \"/\" or \"/name\" (letters, digits, _ and /)",
            ));
        }
        if self.node_name.is_empty()
            || !self
                .node_name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
            || self.node_name.starts_with(|c: char| c.is_ascii_digit())
        {
            return Err(cx.err(
                "ros2.node_name",
                &self.node_name,
                "expected a ROS node name (letters, digits and _, not starting with a digit)",
            ));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz >= 1.0 && self.rate_hz <= MAX_RATE_HZ) {
            return Err(cx.err(
                "ros2.rate_hz",
                self.rate_hz,
                format!(
                    "expected a rate in [1, {MAX_RATE_HZ}] Hz (above the loop's rate: every tick)"
                ),
            ));
        }
        let networks = self
            .networks
            .iter()
            .map(|n| {
                n.parse().map_err(|_| {
                    cx.err(
                        "ros2.networks",
                        n,
                        "expected IP addresses, e.g. [\"127.0.0.1\"]",
                    )
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Ros2Config {
            enabled: self.enabled,
            domain_id,
            namespace: self.namespace,
            node_name: self.node_name,
            rate_hz: self.rate_hz,
            networks,
            accept_setpoints: self.accept_setpoints,
        })
    }
}

fn domain_from_env(cx: &Cx) -> Result<u16, ConfigError> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(v) if v.trim().is_empty() => Ok(0),
        Ok(v) => v.trim().parse().map_err(|_| {
            cx.err(
                "ros2.domain_id",
                format!("ROS_DOMAIN_ID={v}"),
                "ros2.domain_id is not set and the environment's ROS_DOMAIN_ID is not a domain id",
            )
        }),
    }
}
