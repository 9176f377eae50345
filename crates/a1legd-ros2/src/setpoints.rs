//! Setpoints from ROS 2, untrusted: a `JointTrajectory` or a `Float64MultiArray` of positions
//! becomes a path ([`SplinePath`], held at its end) only if it names the driven joints, its
//! times increase and the whole path stays inside the joint limits less the protection band
//! and under the velocity and acceleration limits. Anything else is refused with the reason.
//!
//! The path starts at its first point: the loop's ramp brings the leg there from wherever it
//! is (the bounded transition of every path change), then the path runs on its own clock.
//! Velocities and accelerations in the message are not used: the spline through the points
//! defines them, and that is what is checked.

use crate::messages::{Float64MultiArray, JointTrajectory};
use adaptive::spline::{PathEnd, SplineError, SplinePath};

/// What a setpoint may ask of the leg.
#[derive(Clone, Debug, PartialEq)]
pub struct SetpointLimits {
    /// URDF names of the driven joints, hip first.
    pub joint_names: [String; 3],
    /// Joint limits (lower, upper), rad.
    pub joint_limits: [(f64, f64); 3],
    /// Kept clear of each limit, rad.
    pub band: f64,
    /// Largest joint speed along the path, rad/s.
    pub velocity: f64,
    /// Largest joint acceleration along the path, rad/s^2.
    pub acceleration: f64,
}

/// Why a setpoint was refused. [`Refusal::kind`] groups them for logging once per reason.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    #[error("joint_names {found:?}: expected each of {expected:?} exactly once")]
    JointNames {
        found: Vec<String>,
        expected: [String; 3],
    },
    #[error("the trajectory has no points")]
    NoPoints,
    #[error("point {point}: {found} positions for {expected} joints")]
    PositionCount {
        point: usize,
        found: usize,
        expected: usize,
    },
    #[error("point {point}: time_from_start {seconds} s is not after the previous point's")]
    TimeNotIncreasing { point: usize, seconds: f64 },
    #[error("{0}")]
    Path(#[from] SplineError),
    #[error("commands: {found} values for the 3 driven joints (hip, thigh, calf)")]
    CommandCount { found: usize },
}

impl Refusal {
    /// A short name of the reason (what is logged once and counted).
    pub fn kind(&self) -> &'static str {
        match self {
            Refusal::JointNames { .. } => "joint_names",
            Refusal::NoPoints => "no_points",
            Refusal::PositionCount { .. } => "position_count",
            Refusal::TimeNotIncreasing { .. } => "time_not_increasing",
            Refusal::Path(SplineError::Position { .. }) => "position_limit",
            Refusal::Path(SplineError::Velocity { .. }) => "velocity_limit",
            Refusal::Path(SplineError::Acceleration { .. }) => "acceleration_limit",
            Refusal::Path(_) => "bad_points",
            Refusal::CommandCount { .. } => "command_count",
        }
    }
}

/// Seconds a single point (or a position command) is held as a path of two equal points.
const HOLD_S: f64 = 1.0;

/// The trajectory as a path, or why not.
pub fn path_from_trajectory(
    msg: &JointTrajectory,
    limits: &SetpointLimits,
) -> Result<SplinePath, Refusal> {
    let order = joint_order(&msg.joint_names, &limits.joint_names)?;
    if msg.points.is_empty() {
        return Err(Refusal::NoPoints);
    }
    let mut times = Vec::with_capacity(msg.points.len() + 1);
    let mut positions = Vec::with_capacity(msg.points.len() + 1);
    for (i, p) in msg.points.iter().enumerate() {
        if p.positions.len() != msg.joint_names.len() {
            return Err(Refusal::PositionCount {
                point: i + 1,
                found: p.positions.len(),
                expected: msg.joint_names.len(),
            });
        }
        let t = p.time_from_start.to_nanos() as f64 * 1e-9;
        if let Some(&last) = times.last()
            && t <= last
        {
            return Err(Refusal::TimeNotIncreasing {
                point: i + 1,
                seconds: t,
            });
        }
        times.push(t);
        positions.push(order.map(|k| p.positions[k]));
    }
    if times.len() == 1 {
        times.push(times[0] + HOLD_S);
        positions.push(positions[0]);
    }
    let start = times[0];
    times.iter_mut().for_each(|t| *t -= start);
    checked(
        SplinePath::from_points(&times, &positions, PathEnd::Hold)?,
        limits,
    )
}

/// Positions of the driven joints (hip, thigh, calf) as a path that holds them, or why not.
pub fn path_from_positions(
    msg: &Float64MultiArray,
    limits: &SetpointLimits,
) -> Result<SplinePath, Refusal> {
    let [hip, thigh, calf] = msg.data[..] else {
        return Err(Refusal::CommandCount {
            found: msg.data.len(),
        });
    };
    let q = [hip, thigh, calf];
    checked(
        SplinePath::from_points(&[0.0, HOLD_S], &[q, q], PathEnd::Hold)?,
        limits,
    )
}

fn checked(path: SplinePath, limits: &SetpointLimits) -> Result<SplinePath, Refusal> {
    path.check_limits(
        limits.joint_limits.map(|l| l.0),
        limits.joint_limits.map(|l| l.1),
        limits.band,
        [limits.velocity; 3],
        [limits.acceleration; 3],
    )?;
    Ok(path)
}

/// For each driven joint (hip, thigh, calf), its index in the message's `names`.
fn joint_order(names: &[String], expected: &[String; 3]) -> Result<[usize; 3], Refusal> {
    let refuse = || Refusal::JointNames {
        found: names.to_vec(),
        expected: expected.clone(),
    };
    if names.len() != 3 {
        return Err(refuse());
    }
    let mut order = [0; 3];
    for (slot, name) in order.iter_mut().zip(expected) {
        let mut found = names.iter().enumerate().filter(|(_, n)| *n == name);
        *slot = match (found.next(), found.next()) {
            (Some((i, _)), None) => i,
            _ => return Err(refuse()),
        };
    }
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{Header, JointTrajectoryPoint, MultiArrayLayout};
    use ros2_client::builtin_interfaces::{Duration, Time};

    fn limits() -> SetpointLimits {
        SetpointLimits {
            joint_names: ["FR_hip_joint", "FR_thigh_joint", "FR_calf_joint"].map(String::from),
            joint_limits: [(-0.802, 0.802), (-1.047, 4.189), (-2.697, -0.916)],
            band: 0.087,
            velocity: 6.0,
            acceleration: 60.0,
        }
    }

    fn trajectory(names: [&str; 3], points: &[(f64, [f64; 3])]) -> JointTrajectory {
        JointTrajectory {
            header: Header {
                stamp: Time::ZERO,
                frame_id: String::new(),
            },
            joint_names: names.map(String::from).to_vec(),
            points: points
                .iter()
                .map(|(t, q)| JointTrajectoryPoint {
                    positions: q.to_vec(),
                    velocities: vec![],
                    accelerations: vec![],
                    effort: vec![],
                    time_from_start: Duration::from(std::time::Duration::from_secs_f64(*t)),
                })
                .collect(),
        }
    }

    const NAMES: [&str; 3] = ["FR_hip_joint", "FR_thigh_joint", "FR_calf_joint"];

    #[test]
    fn a_trajectory_in_any_joint_order_becomes_the_path_from_its_first_point() {
        let msg = trajectory(
            ["FR_calf_joint", "FR_hip_joint", "FR_thigh_joint"],
            &[(0.5, [-1.5, 0.0, 0.7]), (2.5, [-1.8, 0.1, 0.9])],
        );
        let path = path_from_trajectory(&msg, &limits()).unwrap();
        let start = path.at(0.0);
        assert_eq!(
            [start.q[0], start.q[1], start.q[2]],
            [0.0, 0.7, -1.5],
            "reordered to hip, thigh, calf"
        );
        let end = path.at(2.0);
        assert!((end.q[2] + 1.8).abs() < 1e-12 && end.dq.norm() < 1e-12);
        // Held at the end.
        assert!((path.at(10.0).q - end.q).amax() < 1e-15);
    }

    #[test]
    fn refusals_name_what_was_wrong() {
        let l = limits();
        let bad_names = trajectory(["hip", "thigh", "calf"], &[(0.0, [0.0, 0.7, -1.5])]);
        let e = path_from_trajectory(&bad_names, &l).unwrap_err();
        assert_eq!(e.kind(), "joint_names");
        assert!(e.to_string().contains("FR_hip_joint"), "{e}");
        let twice = trajectory(
            ["FR_hip_joint", "FR_hip_joint", "FR_calf_joint"],
            &[(0.0, [0.0, 0.7, -1.5])],
        );
        assert_eq!(
            path_from_trajectory(&twice, &l).unwrap_err().kind(),
            "joint_names"
        );
        let backwards = trajectory(NAMES, &[(1.0, [0.0, 0.7, -1.5]), (1.0, [0.0, 0.8, -1.5])]);
        let e = path_from_trajectory(&backwards, &l).unwrap_err();
        assert!(e.to_string().contains("point 2"), "{e}");
        // Outside the band: the calf's upper limit less the band is -1.003 rad.
        let outside = trajectory(NAMES, &[(0.0, [0.0, 0.7, -1.5]), (1.0, [0.0, 0.7, -0.95])]);
        let e = path_from_trajectory(&outside, &l).unwrap_err();
        assert_eq!(e.kind(), "position_limit");
        assert!(e.to_string().contains("calf"), "{e}");
        // Too fast: 1.5 rad in 0.1 s.
        let fast = trajectory(NAMES, &[(0.0, [0.0, 0.0, -1.5]), (0.1, [0.0, 1.5, -1.5])]);
        let kind = path_from_trajectory(&fast, &l).unwrap_err().kind();
        assert!(
            kind == "velocity_limit" || kind == "acceleration_limit",
            "{kind}"
        );
        let empty = trajectory(NAMES, &[]);
        assert_eq!(
            path_from_trajectory(&empty, &l).unwrap_err().kind(),
            "no_points"
        );
    }

    #[test]
    fn positions_hold_or_are_refused() {
        let msg = |data: Vec<f64>| Float64MultiArray {
            layout: MultiArrayLayout {
                dim: vec![],
                data_offset: 0,
            },
            data,
        };
        let path = path_from_positions(&msg(vec![0.1, 0.8, -1.6]), &limits()).unwrap();
        assert!((path.at(0.0).q - path.at(5.0).q).amax() < 1e-15);
        assert!((path.at(0.5).q - nalgebra::Vector3::new(0.1, 0.8, -1.6)).amax() < 1e-15);
        let e = path_from_positions(&msg(vec![0.1, 0.8]), &limits()).unwrap_err();
        assert_eq!(e.kind(), "command_count");
        let e = path_from_positions(&msg(vec![0.1, 0.8, f64::NAN]), &limits()).unwrap_err();
        assert_eq!(e.kind(), "bad_points");
        let e = path_from_positions(&msg(vec![0.9, 0.8, -1.6]), &limits()).unwrap_err();
        assert_eq!(e.kind(), "position_limit");
    }
}
