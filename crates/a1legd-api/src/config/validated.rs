//! The validated configuration, and each leg's settings in it.

use super::emulator::EmulatorConfig;
use super::legs::LegOverrides;
use super::live::LiveConfig;
use super::process::{RealtimeConfig, RecordingConfig, TelemetryConfig, UnixGroup};
use super::robot::RobotConfig;
use super::ros2::Ros2Config;
use super::setpoints::SetpointsConfig;
use super::supervision::{LimitsConfig, OtherMotors};
use super::trajectory::TrajectoryConfig;
use adaptive::ControllerConfig;
use leg_loop::estimation::EstimationParams;
use leg_loop::supervisor::SupervisorParams;
use leg_loop::telemetry::{ControllerMode, JOINTS};
use std::path::PathBuf;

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
    /// Where the controllers' joint velocity comes from (every leg).
    pub estimation: EstimationParams,
    /// What the motors the loop does not drive are sent.
    pub other_motors: OtherMotors,
    pub realtime: RealtimeConfig,
    pub recording: RecordingConfig,
    pub telemetry: TelemetryConfig,
    pub live: LiveConfig,
    pub ros2: Ros2Config,
    /// What drives the legs' path, and how a setpoint stream is followed.
    pub setpoints: SetpointsConfig,
    pub status_socket: PathBuf,
    /// Members of this group may re-arm over the status socket (besides the daemon's own
    /// user and root); `None`: nobody else.
    pub status_rearm_group: Option<UnixGroup>,
    pub emulator: EmulatorConfig,
    /// Each driven leg's own settings (`[legs.<leg>]`), at its leg's index; `None` and the
    /// `None` fields run the robot-wide sections above.
    pub legs: [Option<LegOverrides>; 4],
}

/// One driven leg's settings: its own where it has them, else the robot-wide ones.
#[derive(Debug, Clone, Copy)]
pub struct LegSettings<'a> {
    pub leg: a1_proto::Leg,
    pub controller: &'a ControllerConfig,
    pub trajectory: &'a TrajectoryConfig,
    pub limits: &'a LimitsConfig,
    pub supervisor: &'a SupervisorParams,
}

impl Config {
    /// The driven legs, in leg order.
    pub fn driven_legs(&self) -> impl Iterator<Item = a1_proto::Leg> + use<> {
        self.robot.legs.legs()
    }

    /// Leg `leg`'s resolved settings (driven or not: a leg not driven has the robot-wide).
    pub fn leg(&self, leg: a1_proto::Leg) -> LegSettings<'_> {
        let own = self.legs[leg.index()].as_ref();
        LegSettings {
            leg,
            controller: own
                .and_then(|o| o.controller.as_ref())
                .unwrap_or(&self.controller),
            trajectory: own
                .and_then(|o| o.trajectory.as_ref())
                .unwrap_or(&self.trajectory),
            limits: own.and_then(|o| o.limits.as_ref()).unwrap_or(&self.limits),
            supervisor: own
                .and_then(|o| o.supervisor.as_ref())
                .unwrap_or(&self.supervisor),
        }
    }

    /// The first driven leg (the one leg of a one-leg configuration).
    pub fn first_leg(&self) -> a1_proto::Leg {
        self.driven_legs().next().unwrap_or(a1_proto::Leg::FR)
    }

    pub fn mode(&self) -> ControllerMode {
        self.controller.mode
    }

    /// Start of the trajectory (the ramp's target).
    pub fn trajectory_start(&self) -> [f64; JOINTS] {
        let p = self.trajectory.path().at(0.0);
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
        if self.live != other.live {
            out.push("live");
        }
        if self.ros2 != other.ros2 {
            out.push("ros2");
        }
        if self.setpoints.local != other.setpoints.local {
            out.push("setpoints.local");
        }
        if self.status_socket != other.status_socket {
            out.push("status.socket");
        }
        if self.status_rearm_group != other.status_rearm_group {
            out.push("status.rearm_group");
        }
        if self.emulator != other.emulator {
            out.push("emulator");
        }
        for leg in self.driven_legs() {
            let (a, b) = (self.leg(leg).controller, other.leg(leg).controller);
            if a.parameters != b.parameters {
                out.push("controller.parameters");
            }
            if a.period != b.period {
                out.push("controller.period");
            }
        }
        out.dedup();
        out
    }
}
