//! `[setpoints]`: what drives the legs' desired path (the configuration's trajectory, or a
//! stream of setpoints over ROS 2 or the local socket) and how a stream is followed. The
//! source and the stream's bounds are live-reloadable; whether the local socket exists is
//! restart-only. Points are checked against `trajectory.max_velocity` and
//! `trajectory.max_acceleration`, which also bound the generated path.

use super::context::{ConfigError, Cx};
use leg_loop::names::{PathSource, StreamTimeout};
use leg_loop::stream::StreamParams;
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawSetpoints {
    source: PathSource,
    local: bool,
    delay_ms: f64,
    timeout_ms: f64,
    on_timeout: StreamTimeout,
    jump_position: f64,
    jump_velocity: f64,
    max_jerk: f64,
    bandwidth: f64,
}

impl Default for RawSetpoints {
    fn default() -> Self {
        let d = StreamParams::default();
        Self {
            source: PathSource::File,
            local: false,
            delay_ms: d.delay_ns as f64 * 1e-6,
            timeout_ms: d.timeout_ns as f64 * 1e-6,
            on_timeout: d.on_timeout,
            jump_position: d.jump_position,
            jump_velocity: d.jump_velocity,
            max_jerk: d.max_jerk,
            bandwidth: d.bandwidth,
        }
    }
}

/// `[setpoints]`, validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointsConfig {
    /// What drives every driven leg's path (`a1leg source` switches it while running).
    pub source: PathSource,
    /// Whether the local datagram socket (`setpoints.sock` beside the status socket) is
    /// served (restart-only).
    pub local: bool,
    pub stream: StreamParams,
}

/// What the other sections say about the sources and the bounds.
pub(super) struct SetpointContext {
    pub(super) ros2_setpoints: bool,
    pub(super) max_velocity: f64,
    pub(super) max_acceleration: f64,
}

impl RawSetpoints {
    pub(super) fn build(
        self,
        context: &SetpointContext,
        cx: &Cx,
    ) -> Result<SetpointsConfig, ConfigError> {
        cx.in_range("setpoints.delay_ms", self.delay_ms, 0.0, 1000.0, "ms")?;
        cx.in_range(
            "setpoints.timeout_ms",
            self.timeout_ms,
            self.delay_ms.max(1.0),
            60_000.0,
            "ms (not shorter than the delay)",
        )?;
        cx.in_range(
            "setpoints.jump_position",
            self.jump_position,
            0.0,
            1.0,
            "rad",
        )?;
        cx.in_range(
            "setpoints.jump_velocity",
            self.jump_velocity,
            0.0,
            20.0,
            "rad/s",
        )?;
        cx.in_range("setpoints.max_jerk", self.max_jerk, 1.0, 1e5, "rad/s^3")?;
        cx.in_range("setpoints.bandwidth", self.bandwidth, 1.0, 100.0, "rad/s")?;
        match self.source {
            PathSource::Ros2 if !context.ros2_setpoints => {
                return Err(cx.err(
                    "setpoints.source",
                    self.source,
                    "ROS 2 setpoints need ros2.enabled = true and ros2.accept_setpoints = true",
                ));
            }
            PathSource::Local if !self.local => {
                return Err(cx.err(
                    "setpoints.source",
                    self.source,
                    "the local stream needs setpoints.local = true (the socket)",
                ));
            }
            _ => {}
        }
        Ok(SetpointsConfig {
            source: self.source,
            local: self.local,
            stream: StreamParams {
                delay_ns: (self.delay_ms * 1e6).round() as u64,
                timeout_ns: (self.timeout_ms * 1e6).round() as u64,
                on_timeout: self.on_timeout,
                jump_position: self.jump_position,
                jump_velocity: self.jump_velocity,
                max_velocity: context.max_velocity,
                max_acceleration: context.max_acceleration,
                max_jerk: self.max_jerk,
                bandwidth: self.bandwidth,
            },
        })
    }
}

impl SetpointsConfig {
    /// Whether `source` can drive the legs under this configuration, and why not.
    pub fn allows(&self, source: PathSource, ros2_setpoints: bool) -> Result<(), String> {
        match source {
            PathSource::Ros2 if !ros2_setpoints => {
                Err("ROS 2 setpoints are off (ros2.enabled and ros2.accept_setpoints)".to_string())
            }
            PathSource::Local if !self.local => {
                Err("the local stream is off (setpoints.local)".to_string())
            }
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::config::Config;
    use leg_loop::names::{PathSource, StreamTimeout};
    use std::path::Path;

    const MINIMAL: &str = "[robot]\nlocal = \"127.0.0.1:0\"\naddress = \"127.0.0.1:8007\"\n";

    fn parse(extra: &str) -> Result<Config, crate::config::ConfigError> {
        Config::parse(
            &format!("{MINIMAL}{extra}"),
            Path::new("/etc/a1legd/test.toml"),
        )
    }

    #[test]
    fn the_file_drives_by_default_and_every_key_is_checked() {
        let c = parse("").unwrap();
        assert_eq!(c.setpoints.source, PathSource::File);
        assert!(!c.setpoints.local);
        assert_eq!(c.setpoints.stream.delay_ns, 20_000_000);
        let c = parse(
            "[setpoints]\nlocal = true\nsource = \"local\"\ndelay_ms = 2\ntimeout_ms = 50\n\
             on_timeout = \"damp\"\n[trajectory]\nmax_velocity = 4.0\n",
        )
        .unwrap();
        let p = c.loop_params(1);
        let leg = p.first().unwrap();
        assert_eq!(leg.source, PathSource::Local);
        assert_eq!(leg.stream.delay_ns, 2_000_000);
        assert_eq!(leg.stream.timeout_ns, 50_000_000);
        assert_eq!(leg.stream.on_timeout, StreamTimeout::Damp);
        assert_eq!(leg.stream.max_velocity, 4.0);
        let e = parse("[setpoints]\nsource = \"local\"\n").unwrap_err();
        assert_eq!(e.key(), Some("setpoints.source"));
        assert!(e.to_string().contains("setpoints.local = true"), "{e}");
        let e = parse("[setpoints]\nsource = \"ros2\"\n").unwrap_err();
        assert!(e.to_string().contains("ros2.accept_setpoints"), "{e}");
        let e = parse("[setpoints]\nsource = \"planner\"\n").unwrap_err();
        assert!(e.to_string().contains("file, ros2, local"), "{e}");
        let e = parse("[setpoints]\ntimeout_ms = 5\n").unwrap_err();
        assert_eq!(e.key(), Some("setpoints.timeout_ms"));
        let e = parse("[setpoints]\nbandwidth = 0\n").unwrap_err();
        assert_eq!(e.key(), Some("setpoints.bandwidth"));
    }

    #[test]
    fn the_source_reloads_live_and_the_socket_needs_a_restart() {
        let running = parse("[setpoints]\nlocal = true\n").unwrap();
        let edited = parse("[setpoints]\nlocal = true\nsource = \"local\"\n").unwrap();
        assert!(running.restart_only_differences(&edited).is_empty());
        let closed = parse("").unwrap();
        assert_eq!(
            running.restart_only_differences(&closed),
            ["setpoints.local"]
        );
    }
}
