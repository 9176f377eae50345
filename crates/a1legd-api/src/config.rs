//! The daemon's configuration: TOML with unknown keys refused, checked beyond types (ranges,
//! the 33.5 N m torque ceiling, addresses, files that must exist). Every error names the file,
//! the key, the value found and why it is wrong.
//!
//! `[controller]` is an `adaptive::ControllerConfig` written as overrides of a preset
//! (`preset = "tuned"` by default, or `"paper"`): only the keys that differ need writing, and
//! each is still checked against the controller's schema.

mod context;
mod controller;
mod derived;
mod emulator;
mod estimation;
mod legs;
mod live;
mod process;
mod robot;
mod ros2;
mod setpoints;
mod supervision;
mod trajectory;
mod validated;

use context::Cx;
pub use context::{ConfigError, MAX_TORQUE, MAX_VELOCITY};
pub use derived::ControllerBuildError;
pub use emulator::EmulatorConfig;
pub use legs::LegOverrides;
pub use live::LiveConfig;
pub use process::{RealtimeConfig, RecordingConfig, TelemetryConfig, UnixGroup};
pub use robot::RobotConfig;
pub use ros2::Ros2Config;
pub use supervision::{LimitsConfig, OtherMotors};
pub use trajectory::TrajectoryConfig;
pub use validated::{Config, LegSettings};

use controller::controller_config;
use emulator::RawEmulator;
use estimation::RawEstimation;
use live::RawLive;
use process::{RawRealtime, RawRecording, RawStatus, RawTelemetry};
use robot::{RawModel, RawRobot};
use ros2::RawRos2;
pub use setpoints::SetpointsConfig;
use setpoints::{RawSetpoints, SetpointContext};
use supervision::{
    Common, RawLimits, RawPlausibility, RawRamp, RawSafety, RawStopping, RawTimeouts,
    supervisor_params,
};
use trajectory::RawTrajectory;

use leg_loop::supervisor::SupervisorParams;
use serde::Deserialize;
use std::path::Path;

// ---- the file as written (each section's type lives in its module) ----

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
    plausibility: RawPlausibility,
    #[serde(default)]
    estimation: RawEstimation,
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
    live: RawLive,
    #[serde(default)]
    ros2: RawRos2,
    #[serde(default)]
    setpoints: RawSetpoints,
    #[serde(default)]
    status: RawStatus,
    #[serde(default)]
    emulator: RawEmulator,
    #[serde(default)]
    legs: toml::Table,
}

// ---- the validated configuration ----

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
        // The robot-wide sections as written, for the legs' own to merge over.
        let document: toml::Table = toml::from_str(text).map_err(|e| toml_error(path, text, &e))?;
        let cx = Cx {
            file: path,
            base: path.parent().unwrap_or(Path::new(".")),
        };
        build(raw, &document, &cx)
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

/// Checks and builds the sections in the order they are listed here, so the first problem
/// found is the one reported; the later sections use what the earlier ones give (the period,
/// the protection band, the trajectory).
fn build(raw: RawConfig, document: &toml::Table, cx: &Cx) -> Result<Config, ConfigError> {
    let robot = raw.robot.build(cx)?;
    let urdf = raw.model.build(cx)?;
    let realtime = raw.realtime.build(cx)?;
    let period = realtime.period_s();
    let trajectory = raw.trajectory.build(cx)?;
    let limits = raw.limits.build(cx)?;
    let joint_limits = SupervisorParams::default().joint_limits;
    trajectory.check_inside_band(&joint_limits, limits.position_band, limits.velocity, cx)?;
    let timeouts = raw.timeouts.build(period, cx)?;
    let ramp = raw.ramp.build(period, cx)?;
    let stopping = raw.stopping.build(period, cx)?;
    let safety = raw.safety.build(cx)?;
    let plausibility = raw.plausibility.build(limits.velocity, period, cx)?;
    let supervision = Common {
        joint_limits,
        period,
        timeouts,
        ramp,
        stopping,
        plausibility,
        estop_buttons: safety.estop_buttons,
    };
    let supervisor = supervisor_params(&supervision, &limits);
    let estimation = raw.estimation.build(period, cx)?;
    let controller = controller_config(&raw.controller, &trajectory.reference, period, cx)?;
    let section = |name: &str| match document.get(name) {
        Some(toml::Value::Table(t)) => Some(t),
        _ => None,
    };
    let wide = legs::RobotWide {
        controller: &raw.controller,
        trajectory: section("trajectory"),
        limits: section("limits"),
    };
    let defaults = legs::LegDefaults {
        supervision,
        trajectory: trajectory.clone(),
        position_band: limits.position_band,
        velocity: limits.velocity,
    };
    let legs = legs::build_legs(&raw.legs, robot.legs, &wide, &defaults, cx)?;
    let recording = raw.recording.build(cx);
    let telemetry = raw.telemetry.build(cx)?;
    let live = raw.live.build(cx)?;
    let ros2 = raw.ros2.build(cx)?;
    let setpoints = raw.setpoints.build(
        &SetpointContext {
            ros2_setpoints: ros2.enabled && ros2.accept_setpoints,
            max_velocity: trajectory.max_velocity,
            max_acceleration: trajectory.max_acceleration,
        },
        cx,
    )?;
    let status = raw.status.build(cx)?;
    let emulator = raw.emulator.build(&joint_limits, cx)?;
    Ok(Config {
        path: cx.file.to_path_buf(),
        robot,
        urdf,
        controller,
        trajectory,
        limits: limits.config,
        supervisor,
        estimation,
        other_motors: safety.other_motors,
        realtime,
        recording,
        telemetry,
        live,
        ros2,
        setpoints,
        status_socket: status.socket,
        status_rearm_group: status.rearm_group,
        emulator,
        legs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use adaptive::ControllerConfig;
    use leg_loop::telemetry::ControllerMode;
    use std::path::PathBuf;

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
    fn legs_run_the_robot_wide_sections_with_their_own_merged_over() {
        let c = parse(&format!(
            "{MINIMAL}legs = \"all\"\nfault_scope = \"leg\"\n[limits]\ntorque = 25.0\nvelocity = 15.0\n\
             [legs.FL.controller]\nmode = \"composite\"\n\
             [legs.RL.limits]\ntorque = [10.0, 12.0, 14.0]\n\
             [legs.RR.trajectory]\noffset = [0.1, 0.7, -1.7]\n"
        ))
        .unwrap();
        assert_eq!(c.driven_legs().count(), 4);
        assert_eq!(c.robot.fault_scope, leg_loop::FaultScope::Leg);
        let p = c.loop_params(1);
        let leg = |l: a1_proto::Leg| p.leg(l).expect("driven");
        use a1_proto::Leg::*;
        assert_eq!(leg(FL).mode, ControllerMode::Composite);
        assert_eq!(leg(FR).mode, ControllerMode::Proposed);
        assert_eq!(leg(RL).torque_limit, [10.0, 12.0, 14.0]);
        assert_eq!(leg(FR).torque_limit, [25.0; 3]);
        // RL's limits table is the robot-wide one with its torque replaced.
        assert_eq!(leg(RL).supervisor.velocity_limit, 15.0);
        // RR's path moved, and its controller is designed along it; the rest kept theirs.
        assert_eq!(c.leg(RR).trajectory.reference.offset, [0.1, 0.7, -1.7]);
        assert_eq!(c.leg(RR).controller.reference.offset, [0.1, 0.7, -1.7]);
        assert_eq!(c.leg(FR).controller.reference, c.trajectory.reference);
        assert_eq!(
            c.leg(RR).trajectory.reference.amplitude,
            c.trajectory.reference.amplitude
        );
        let controllers = c.build_controllers().unwrap();
        assert_eq!(controllers.iter().flatten().count(), 4);
    }

    #[test]
    fn leg_tables_are_checked_and_named_in_their_errors() {
        let all = format!("{MINIMAL}legs = [\"FR\", \"RL\"]\n");
        let cases = [
            ("[legs.XX]\n", "legs.XX", "expected one of FR, FL, RR, RL"),
            ("[legs.FL.limits]\ntorque = 5.0\n", "legs.FL", "not driven"),
            (
                "[legs.RL.gains]\nx = 1\n",
                "legs.RL.gains",
                "expected one of controller",
            ),
            (
                "[legs.RL.limits]\ntorque = 99.0\n",
                "legs.RL.limits.torque",
                "33.5",
            ),
            (
                "[legs.RL.trajectory]\nofset = 1.0\n",
                "legs.RL.trajectory",
                "ofset",
            ),
            (
                "[legs.RL.trajectory]\noffset = [0.0, 0.64, -1.0]\n",
                "legs.RL.trajectory",
                "band",
            ),
        ];
        for (text, key, reason_part) in cases {
            let (k, _, reason) = invalid(&format!("{all}{text}"));
            assert!(k.starts_with(key), "{text}: key {k}");
            assert!(reason.contains(reason_part), "{text}: {reason}");
        }
        let (k, _, reason) = invalid(&format!("{MINIMAL}leg = \"FR\"\nlegs = \"all\"\n"));
        assert_eq!(k, "robot.legs");
        assert!(reason.contains("not both"), "{reason}");
        let (k, _, _) = invalid(&format!("{MINIMAL}legs = []\n"));
        assert_eq!(k, "robot.legs");
        let (k, _, reason) = invalid(&format!("{MINIMAL}fault_scope = \"some\"\n"));
        assert_eq!(k, "robot.fault_scope");
        assert!(reason.contains("\"leg\""), "{reason}");
        // The one-leg form stays valid.
        let c = parse(&format!("{MINIMAL}leg = \"RL\"\n")).unwrap();
        assert_eq!(c.driven_legs().collect::<Vec<_>>(), [a1_proto::Leg::RL]);
    }

    #[test]
    fn live_view_is_off_unless_asked_and_listens_on_loopback() {
        let c = parse(MINIMAL).unwrap();
        assert!(!c.live.enabled);
        assert!(c.live.listen.ip().is_loopback());
        let c = parse(&format!(
            "{MINIMAL}[live]\nenabled = true\nlisten = \"[::1]:0\"\nstate_every = 2\n"
        ))
        .unwrap();
        assert!(c.live.enabled);
        assert_eq!(c.live.listen, "[::1]:0".parse().unwrap());
        assert_eq!((c.live.state_every, c.live.estimates_every), (2, 10));
        let (key, value, reason) = invalid(&format!("{MINIMAL}[live]\nlisten = \"localhost\"\n"));
        assert_eq!((key.as_str(), value.as_str()), ("live.listen", "localhost"));
        assert!(reason.contains("IP address and port"), "{reason}");
        let (key, _, reason) = invalid(&format!("{MINIMAL}[live]\ntransforms_every = 0\n"));
        assert_eq!(key, "live.transforms_every");
        assert!(reason.contains("[1, 1000]"), "{reason}");
    }

    /// A CSV file of points in the system's temporary directory.
    fn csv_file(name: &str, text: &str) -> PathBuf {
        let path = std::env::temp_dir().join(format!("a1legd-{}-{name}.csv", std::process::id()));
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn a_csv_trajectory_is_the_loops_path_from_its_first_row() {
        let file = csv_file(
            "ok",
            "time,hip,thigh,calf\n0,0.0,0.8,-1.6\n1,0.1,1.0,-1.8\n2,0.0,0.8,-1.6\n",
        );
        let c = parse(&format!(
            "{MINIMAL}[trajectory]\nfile = \"{}\"\nend = \"loop\"\n",
            file.display()
        ))
        .unwrap();
        assert_eq!(c.trajectory_start(), [0.0, 0.8, -1.6]);
        let p = c
            .loop_params(1)
            .first()
            .expect("a driven leg")
            .trajectory
            .clone();
        assert!(p.is_points());
        // Looped: one period on, the same point.
        let (a, b) = (p.at(0.5), p.at(2.5));
        assert!((a.q - b.q).amax() < 1e-12);
    }

    #[test]
    fn a_csv_trajectory_that_leaves_the_band_or_is_malformed_is_refused_by_row() {
        // Rows 2-3 bulge past the calf's upper limit less the band (-1.003 rad) between the
        // points, though every point is inside it.
        let over = csv_file(
            "over",
            "0,0,0.8,-1.6\n0.3,0,0.8,-1.02\n0.6,0,0.8,-1.02\n0.9,0,0.8,-1.6\n",
        );
        let (key, _, reason) = invalid(&format!(
            "{MINIMAL}[trajectory]\nfile = \"{}\"\nmax_velocity = 19.0\nmax_acceleration = 900.0\n",
            over.display()
        ));
        assert_eq!(key, "trajectory.file");
        assert!(
            reason.contains("rows") && reason.contains("calf"),
            "{reason}"
        );
        let bad = csv_file("bad", "time,hip,thigh,calf\n0,0,0.8,-1.6\n1,0,oops,-1.6\n");
        let (key, value, reason) = invalid(&format!(
            "{MINIMAL}[trajectory]\nfile = \"{}\"\n",
            bad.display()
        ));
        assert_eq!(key, "trajectory.file");
        assert!(value.ends_with("bad.csv"), "{value}");
        assert!(reason.contains("line 3"), "{reason}");
        let (key, _, reason) = invalid(&format!("{MINIMAL}[trajectory]\nmax_velocity = 25.0\n"));
        assert_eq!(key, "trajectory.max_velocity");
        assert!(reason.contains("limits.velocity"), "{reason}");
    }

    #[test]
    fn ros2_is_off_by_default_and_checked_when_set() {
        let c = parse(MINIMAL).unwrap();
        assert!(!c.ros2.enabled && !c.ros2.accept_setpoints);
        assert_eq!((c.ros2.namespace.as_str(), c.ros2.rate_hz), ("/", 500.0));
        let c = parse(&format!(
            "{MINIMAL}[ros2]\nenabled = true\ndomain_id = 7\nnamespace = \"/a1\"\nnetworks = [\"127.0.0.1\"]\n"
        ))
        .unwrap();
        assert_eq!(c.ros2.domain_id, 7);
        assert_eq!(
            c.ros2.networks,
            ["127.0.0.1".parse::<std::net::IpAddr>().unwrap()]
        );
        for (text, key, says) in [
            ("domain_id = 300", "ros2.domain_id", "[0, 232]"),
            ("namespace = \"a1\"", "ros2.namespace", "ROS namespace"),
            ("node_name = \"1leg\"", "ros2.node_name", "node name"),
            ("rate_hz = 5000.0", "ros2.rate_hz", "[1, 4000]"),
            ("networks = [\"lo\"]", "ros2.networks", "IP addresses"),
        ] {
            let (k, _, reason) = invalid(&format!("{MINIMAL}[ros2]\n{text}\n"));
            assert_eq!(k, key, "{text}");
            assert!(reason.contains(says), "{text}: {reason}");
        }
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
    fn a_local_address_of_another_ip_version_than_the_robot_is_refused() {
        let (key, value, reason) =
            invalid("[robot]\nlocal = \"[::]:8080\"\naddress = \"192.168.123.10:8007\"\n");
        assert_eq!(key, "robot.local");
        assert!(value.contains("[::]"), "{value}");
        assert!(
            reason.contains("IPv6") && reason.contains("IPv4"),
            "{reason}"
        );
        assert!(parse("[robot]\nlocal = \"[::1]:0\"\naddress = \"[::1]:8007\"\n").is_ok());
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
    fn the_watchdog_time_is_bounded_and_spans_five_periods() {
        assert_eq!(parse(MINIMAL).unwrap().realtime.watchdog_ns, 50_000_000);
        let c = parse(&format!("{MINIMAL}[realtime]\nwatchdog_ms = 5\n")).unwrap();
        assert_eq!(c.realtime.watchdog_ns, 5_000_000);
        for ms in [4, 1001] {
            let (key, value, reason) =
                invalid(&format!("{MINIMAL}[realtime]\nwatchdog_ms = {ms}\n"));
            assert_eq!(key, "realtime.watchdog_ms");
            assert_eq!(value, ms.to_string());
            assert!(reason.contains("[5, 1000]"), "{reason}");
        }
        // 20 ms periods: 50 ms is two and a half periods, a late tick or two.
        let slow = format!("{MINIMAL}[timeouts]\nstate_timeout_ms = 100.0\nfrozen_ms = 100.0\n");
        let (key, _, reason) = invalid(&format!(
            "{slow}[realtime]\nperiod_us = 20000\nwatchdog_ms = 50\n"
        ));
        assert_eq!(key, "realtime.watchdog_ms");
        assert!(reason.contains("100 ms"), "{reason}");
        parse(&format!(
            "{slow}[realtime]\nperiod_us = 20000\nwatchdog_ms = 100\n"
        ))
        .unwrap();
    }

    #[test]
    fn the_cpu_latency_request_is_zero_by_default_bounded_and_can_be_off() {
        assert_eq!(parse(MINIMAL).unwrap().realtime.cpu_latency_us, Some(0));
        let c = parse(&format!("{MINIMAL}[realtime]\ncpu_latency_us = 50\n")).unwrap();
        assert_eq!(c.realtime.cpu_latency_us, Some(50));
        let c = parse(&format!("{MINIMAL}[realtime]\ncpu_latency_us = -1\n")).unwrap();
        assert_eq!(c.realtime.cpu_latency_us, None);
        for us in [-2, 10_001] {
            let (key, value, reason) =
                invalid(&format!("{MINIMAL}[realtime]\ncpu_latency_us = {us}\n"));
            assert_eq!(key, "realtime.cpu_latency_us");
            assert_eq!(value, us.to_string());
            assert!(reason.contains("[0, 10000]"), "{reason}");
        }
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
    fn rearm_group_is_resolved_at_load_and_a_missing_one_is_named() {
        assert_eq!(parse(MINIMAL).unwrap().status_rearm_group, None);
        let empty = parse(&format!("{MINIMAL}[status]\nrearm_group = \"\"\n")).unwrap();
        assert_eq!(empty.status_rearm_group, None);
        let root = parse(&format!("{MINIMAL}[status]\nrearm_group = \"root\"\n")).unwrap();
        assert_eq!(
            root.status_rearm_group,
            Some(UnixGroup {
                name: "root".into(),
                gid: 0
            })
        );
        let (key, value, reason) = invalid(&format!(
            "{MINIMAL}[status]\nrearm_group = \"no-such-group-a1legd\"\n"
        ));
        assert_eq!(key, "status.rearm_group");
        assert!(value.contains("no-such-group-a1legd"), "{value}");
        assert!(reason.contains("no such group"), "{reason}");
        // Who may re-arm is fixed for the daemon's life: the server reads it at start.
        assert_eq!(
            parse(MINIMAL).unwrap().restart_only_differences(&root),
            vec!["status.rearm_group"]
        );
    }

    #[test]
    fn the_status_socket_leaves_room_and_its_name_to_the_estop_socket_beside_it() {
        let dir = format!("/run/{}", "d".repeat(86));
        // A short name: the status socket fits (98 bytes), the e-stop socket beside it not.
        let (key, value, reason) =
            invalid(&format!("{MINIMAL}[status]\nsocket = \"{dir}/s.sock\"\n"));
        assert_eq!(key, "status.socket");
        assert!(value.ends_with("/s.sock"), "{value}");
        assert!(
            reason.contains(&format!("{dir}/estop.sock")) && reason.contains("100 bytes"),
            "{reason}"
        );
        let (key, _, reason) = invalid(&format!(
            "{MINIMAL}[status]\nsocket = \"/run/a1legd/estop.sock\"\n"
        ));
        assert_eq!(key, "status.socket");
        assert!(reason.contains("name of the e-stop socket"), "{reason}");
    }

    #[test]
    fn shipped_configs_are_valid() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        let d = Config::load(&root.join("default.toml")).unwrap();
        assert!(d.emulator.enabled);
        assert_eq!(d.mode(), ControllerMode::Proposed);
        // The whole robot, the left legs' hips mirrored.
        use a1_proto::Leg::*;
        assert_eq!(d.driven_legs().count(), 4);
        let e = Config::load(&root.join("experiment-legs.toml")).unwrap();
        for c in [&d, &e] {
            let (right, left) = (
                &c.leg(FR).trajectory.reference,
                &c.leg(FL).trajectory.reference,
            );
            assert_eq!(left.offset[0], -right.offset[0]);
            assert_eq!(left.amplitude[0], -right.amplitude[0]);
            assert_eq!(left.offset[1..], right.offset[1..]);
            assert_eq!(c.leg(RL).trajectory.reference, *left);
            assert_eq!(c.leg(RR).trajectory.reference, *right);
        }
        let r = Config::load(&root.join("robot.toml")).unwrap();
        assert!(!r.emulator.enabled);
        assert_eq!(r.robot.address, "192.168.123.10:8007".parse().unwrap());
        assert_eq!(r.robot.local, "0.0.0.0:8080".parse().unwrap());
    }
}
