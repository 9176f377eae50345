//! Setpoints from ROS 2, untrusted: a `JointTrajectory` or a `Float64MultiArray` becomes
//! points of the setpoint stream ([`SetpointSample`]) only if every check passes; anything
//! else is refused whole, with the reason ([`Refusal`]).
//!
//! - `joint_trajectory` names any of the twelve joints (`FR_hip_joint` .. `RL_calf_joint`),
//!   each leg it names with all three of its joints, in any order; its points' times increase;
//!   velocities and accelerations are used when every point gives them. Each point is due
//!   `time_from_start` after the message arrived (the generator then runs one delay behind).
//! - `commands` holds the twelve positions in the robot's order (FR, FL, RR, RL; hip, thigh,
//!   calf each), or 24 values: the positions, then the velocities. It drives every driven leg;
//!   the values of legs not driven are not read.
//!
//! Every point is checked against the joint limits less the band and the velocity and
//! acceleration limits ([`SetpointLimits::check`]), and so is the speed between two points.

use crate::messages::{Float64MultiArray, JointTrajectory, JointTrajectoryPoint};
use leg_loop::names::{PathSource, SetpointRefusal};
use leg_loop::stream::{ROBOT_JOINTS, STREAM_POINTS, SetpointLimits, SetpointSample};

/// The twelve joints' URDF names in the robot's order.
pub fn robot_joint_names() -> [String; ROBOT_JOINTS] {
    let legs = ["FR", "FL", "RR", "RL"];
    let joints = ["hip", "thigh", "calf"];
    std::array::from_fn(|i| format!("{}_{}_joint", legs[i / 3], joints[i % 3]))
}

/// Why a setpoint message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{text}")]
pub struct Refusal {
    /// The reason, as counted.
    pub kind: SetpointRefusal,
    /// What was wrong, for the log and the status.
    pub text: String,
}

fn refuse(kind: SetpointRefusal, text: impl Into<String>) -> Refusal {
    Refusal {
        kind,
        text: text.into(),
    }
}

/// The trajectory's points, arrived at `arrival_ns`, or why not.
pub fn samples_from_trajectory(
    msg: &JointTrajectory,
    limits: &SetpointLimits,
    arrival_ns: u64,
) -> Result<Vec<SetpointSample>, Refusal> {
    let (slots, legs) = joint_slots(&msg.joint_names)?;
    check_point_count(msg.points.len())?;
    let n = msg.joint_names.len();
    let all_velocities = msg.points.iter().all(|p| !p.velocities.is_empty());
    let all_accelerations =
        all_velocities && msg.points.iter().all(|p| !p.accelerations.is_empty());
    let mut out: Vec<SetpointSample> = Vec::with_capacity(msg.points.len());
    for (i, p) in msg.points.iter().enumerate() {
        let point = i + 1;
        check_value_counts(p, n, point)?;
        let after_ns = point_after_ns(p, out.last(), point)?;
        let place = |values: &[f64]| in_robot_order(&slots, values);
        let sample = SetpointSample {
            source: PathSource::Ros2,
            arrival_ns,
            after_ns,
            legs,
            q: place(&p.positions),
            dq: all_velocities.then(|| place(&p.velocities)),
            ddq: all_accelerations.then(|| place(&p.accelerations)),
        };
        checked(&sample, limits, point)?;
        if let Some(last) = out.last() {
            between(last, &sample, limits, point)?;
        }
        out.push(sample);
    }
    Ok(out)
}

/// One trajectory takes at least one point and leaves the stream room for the point it
/// starts from.
fn check_point_count(points: usize) -> Result<(), Refusal> {
    if points == 0 {
        return Err(refuse(
            SetpointRefusal::NoPoints,
            "the trajectory has no points",
        ));
    }
    if points > STREAM_POINTS - 1 {
        return Err(refuse(
            SetpointRefusal::TooManyPoints,
            format!(
                "{} points: at most {} in one trajectory",
                points,
                STREAM_POINTS - 1
            ),
        ));
    }
    Ok(())
}

/// A point gives a position for each of the `n` joints named, and velocities and
/// accelerations either for each of them or not at all.
fn check_value_counts(p: &JointTrajectoryPoint, n: usize, point: usize) -> Result<(), Refusal> {
    let count = |what: &str, found: usize| {
        refuse(
            SetpointRefusal::ValueCount,
            format!("point {point}: {found} {what} for {n} joints"),
        )
    };
    if p.positions.len() != n {
        return Err(count("positions", p.positions.len()));
    }
    if !p.velocities.is_empty() && p.velocities.len() != n {
        return Err(count("velocities", p.velocities.len()));
    }
    if !p.accelerations.is_empty() && p.accelerations.len() != n {
        return Err(count("accelerations", p.accelerations.len()));
    }
    Ok(())
}

/// The point's time after arrival: not negative, and after the previous point's.
fn point_after_ns(
    p: &JointTrajectoryPoint,
    previous: Option<&SetpointSample>,
    point: usize,
) -> Result<u64, Refusal> {
    let after_ns = u64::try_from(p.time_from_start.to_nanos()).map_err(|_| {
        refuse(
            SetpointRefusal::TimeNotIncreasing,
            format!("point {point}: time_from_start is negative"),
        )
    })?;
    if previous.is_some_and(|last| after_ns <= last.after_ns) {
        return Err(refuse(
            SetpointRefusal::TimeNotIncreasing,
            format!(
                "point {point}: time_from_start {} s is not after the previous point's",
                after_ns as f64 * 1e-9
            ),
        ));
    }
    Ok(after_ns)
}

/// The message's values (one for each of its joints) at their slots in the robot's order;
/// joints it does not name are zero.
fn in_robot_order(slots: &[usize], values: &[f64]) -> [f64; ROBOT_JOINTS] {
    let mut all = [0.0; ROBOT_JOINTS];
    for (k, &slot) in slots.iter().enumerate() {
        all[slot] = values[k];
    }
    all
}

/// The command's positions (and velocities) for every driven leg, arrived at `arrival_ns`,
/// or why not.
pub fn sample_from_commands(
    msg: &Float64MultiArray,
    limits: &SetpointLimits,
    arrival_ns: u64,
) -> Result<SetpointSample, Refusal> {
    let (q, dq) = match msg.data.len() {
        ROBOT_JOINTS => (&msg.data[..], None),
        n if n == 2 * ROBOT_JOINTS => (&msg.data[..ROBOT_JOINTS], Some(&msg.data[ROBOT_JOINTS..])),
        n => {
            return Err(refuse(
                SetpointRefusal::ValueCount,
                format!(
                    "commands: {n} values: expected {ROBOT_JOINTS} positions (FR, FL, RR, RL; \
                     hip, thigh, calf), or {} with the velocities after them",
                    2 * ROBOT_JOINTS
                ),
            ));
        }
    };
    let array = |v: &[f64]| std::array::from_fn(|i| v[i]);
    let sample = SetpointSample {
        source: PathSource::Ros2,
        arrival_ns,
        after_ns: 0,
        legs: limits.driven,
        q: array(q),
        dq: dq.map(array),
        ddq: None,
    };
    checked(&sample, limits, 1)?;
    Ok(sample)
}

fn checked(s: &SetpointSample, limits: &SetpointLimits, point: usize) -> Result<(), Refusal> {
    limits.check(s).map_err(|kind| {
        let joints = robot_joint_names();
        let leg = (0..4).find(|&l| s.legs[l] && !limits.driven[l]);
        let text = match (kind, leg) {
            (SetpointRefusal::NotDriven, Some(l)) => {
                format!("point {point}: {} is not a driven joint", joints[3 * l])
            }
            _ => format!("point {point}: {}", describe(kind)),
        };
        refuse(kind, text)
    })
}

/// The speed between two points of one message must stay under the limit.
fn between(
    a: &SetpointSample,
    b: &SetpointSample,
    limits: &SetpointLimits,
    point: usize,
) -> Result<(), Refusal> {
    let dt = (b.after_ns - a.after_ns) as f64 * 1e-9;
    let names = robot_joint_names();
    for leg in (0..4).filter(|&l| a.legs[l]) {
        for (j, name) in names.iter().enumerate().skip(3 * leg).take(3) {
            let speed = (b.q[j] - a.q[j]).abs() / dt;
            if speed > limits.max_velocity {
                return Err(refuse(
                    SetpointRefusal::VelocityLimit,
                    format!(
                        "point {point}: {} moves at {speed:.2} rad/s from the point before \
                         (limit {} rad/s)",
                        name, limits.max_velocity
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn describe(kind: SetpointRefusal) -> &'static str {
    match kind {
        SetpointRefusal::NonFinite => "a value is not finite",
        SetpointRefusal::PositionLimit => {
            "a position is outside the joint limits less the protection band"
        }
        SetpointRefusal::VelocityLimit => "a velocity is over trajectory.max_velocity",
        SetpointRefusal::AccelerationLimit => "an acceleration is over trajectory.max_acceleration",
        SetpointRefusal::TooFarAhead => "time_from_start is more than 60 s ahead",
        _ => kind.as_str(),
    }
}

/// For each name of the message, its slot in the robot's order, and the legs named; every leg
/// named must be named whole, each joint once.
fn joint_slots(names: &[String]) -> Result<(Vec<usize>, [bool; 4]), Refusal> {
    let known = robot_joint_names();
    let wrong = |why: &str| {
        refuse(
            SetpointRefusal::JointNames,
            format!(
                "joint_names {names:?}: {why} (expected whole legs of {} .. {})",
                known[0],
                known[ROBOT_JOINTS - 1]
            ),
        )
    };
    let mut slots = Vec::with_capacity(names.len());
    let mut seen = [false; ROBOT_JOINTS];
    for name in names {
        let slot = known
            .iter()
            .position(|k| k == name)
            .ok_or_else(|| wrong(&format!("{name:?} is not a joint of the robot")))?;
        if std::mem::replace(&mut seen[slot], true) {
            return Err(wrong(&format!("{name:?} is named twice")));
        }
        slots.push(slot);
    }
    let mut legs = [false; 4];
    for (leg, named) in legs.iter_mut().enumerate() {
        let count = seen[3 * leg..3 * leg + 3].iter().filter(|&&s| s).count();
        if count != 0 && count != 3 {
            return Err(wrong(&format!(
                "leg {} is named in part",
                ["FR", "FL", "RR", "RL"][leg]
            )));
        }
        *named = count == 3;
    }
    if !legs.iter().any(|&l| l) {
        return Err(wrong("no joint named"));
    }
    Ok((slots, legs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{Header, JointTrajectoryPoint, MultiArrayLayout};
    use ros2_client::builtin_interfaces::{Duration, Time};

    fn limits() -> SetpointLimits {
        SetpointLimits {
            driven: [true, false, false, true],
            joint_limits: [[(-0.802, 0.802), (-1.047, 4.189), (-2.697, -0.916)]; 4],
            band: 0.087,
            max_velocity: 6.0,
            max_acceleration: 60.0,
        }
    }

    fn point(t: f64, q: &[f64], dq: &[f64]) -> JointTrajectoryPoint {
        JointTrajectoryPoint {
            positions: q.to_vec(),
            velocities: dq.to_vec(),
            accelerations: vec![],
            effort: vec![],
            time_from_start: Duration::from(std::time::Duration::from_secs_f64(t)),
        }
    }

    fn trajectory(names: &[&str], points: Vec<JointTrajectoryPoint>) -> JointTrajectory {
        JointTrajectory {
            header: Header {
                stamp: Time::ZERO,
                frame_id: String::new(),
            },
            joint_names: names.iter().map(|n| n.to_string()).collect(),
            points,
        }
    }

    const RL_FR: [&str; 6] = [
        "RL_calf_joint",
        "RL_hip_joint",
        "RL_thigh_joint",
        "FR_thigh_joint",
        "FR_hip_joint",
        "FR_calf_joint",
    ];

    #[test]
    fn a_trajectory_of_two_legs_in_any_order_becomes_points_in_the_robots_order() {
        let msg = trajectory(
            &RL_FR,
            vec![
                point(0.1, &[-1.5, 0.1, 0.7, 0.8, -0.1, -1.6], &[0.0; 6]),
                point(0.3, &[-1.6, 0.1, 0.8, 0.9, -0.1, -1.7], &[0.5; 6]),
            ],
        );
        let s = samples_from_trajectory(&msg, &limits(), 1_000).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].legs, [true, false, false, true]);
        assert_eq!(&s[0].q[0..3], &[-0.1, 0.8, -1.6], "FR: hip, thigh, calf");
        assert_eq!(&s[0].q[9..12], &[0.1, 0.7, -1.5], "RL");
        assert_eq!(s[1].after_ns, 300_000_000);
        assert_eq!(s[1].arrival_ns, 1_000);
        assert_eq!(
            s[1].dq.unwrap()[9],
            0.5,
            "velocities given by every point are used"
        );
        assert!(s[0].ddq.is_none());
        assert!(s.iter().all(|p| p.source == PathSource::Ros2));
    }

    #[test]
    fn refusals_name_what_was_wrong() {
        let l = limits();
        let kind = |msg: &JointTrajectory| samples_from_trajectory(msg, &l, 0).unwrap_err();
        let fr = ["FR_hip_joint", "FR_thigh_joint", "FR_calf_joint"];
        let ok = [0.0, 0.7, -1.5];
        let e = kind(&trajectory(
            &["hip", "thigh", "calf"],
            vec![point(0.0, &ok, &[])],
        ));
        assert_eq!(e.kind, SetpointRefusal::JointNames);
        assert!(e.text.contains("\"hip\" is not a joint"), "{e}");
        let e = kind(&trajectory(&fr[..2], vec![point(0.0, &ok[..2], &[])]));
        assert!(e.text.contains("FR is named in part"), "{e}");
        let e = kind(&trajectory(
            &["FR_hip_joint", "FR_hip_joint", "FR_calf_joint"],
            vec![],
        ));
        assert!(e.text.contains("named twice"), "{e}");
        let fl = ["FL_hip_joint", "FL_thigh_joint", "FL_calf_joint"];
        let e = kind(&trajectory(&fl, vec![point(0.0, &ok, &[])]));
        assert_eq!(e.kind, SetpointRefusal::NotDriven);
        assert!(e.text.contains("FL_hip_joint"), "{e}");
        assert_eq!(
            kind(&trajectory(&fr, vec![])).kind,
            SetpointRefusal::NoPoints
        );
        let e = kind(&trajectory(
            &fr,
            vec![point(1.0, &ok, &[]), point(1.0, &ok, &[])],
        ));
        assert_eq!(e.kind, SetpointRefusal::TimeNotIncreasing);
        assert!(e.text.contains("point 2"), "{e}");
        let e = kind(&trajectory(&fr, vec![point(0.0, &ok[..2], &[])]));
        assert_eq!(e.kind, SetpointRefusal::ValueCount);
        // The calf's upper limit less the band is -1.003 rad.
        let e = kind(&trajectory(&fr, vec![point(0.0, &[0.0, 0.7, -0.95], &[])]));
        assert_eq!(e.kind, SetpointRefusal::PositionLimit);
        let e = kind(&trajectory(&fr, vec![point(0.0, &ok, &[7.0, 0.0, 0.0])]));
        assert_eq!(e.kind, SetpointRefusal::VelocityLimit);
        // 1.5 rad in 0.1 s between two points.
        let e = kind(&trajectory(
            &fr,
            vec![point(0.0, &ok, &[]), point(0.1, &[0.0, 2.2, -1.5], &[])],
        ));
        assert_eq!(e.kind, SetpointRefusal::VelocityLimit);
        assert!(e.text.contains("FR_thigh_joint"), "{e}");
        let many: Vec<_> = (0..STREAM_POINTS)
            .map(|k| point(k as f64, &ok, &[]))
            .collect();
        assert_eq!(
            kind(&trajectory(&fr, many)).kind,
            SetpointRefusal::TooManyPoints
        );
        let e = kind(&trajectory(
            &fr,
            vec![point(0.0, &[0.0, f64::NAN, -1.5], &[])],
        ));
        assert_eq!(e.kind, SetpointRefusal::NonFinite);
    }

    #[test]
    fn commands_carry_12_positions_or_24_with_velocities_for_the_driven_legs() {
        let msg = |data: Vec<f64>| Float64MultiArray {
            layout: MultiArrayLayout {
                dim: vec![],
                data_offset: 0,
            },
            data,
        };
        let mut q = vec![0.0; 12];
        for leg in 0..4 {
            q[3 * leg..3 * leg + 3].copy_from_slice(&[0.1, 0.8, -1.6]);
        }
        // The legs not driven are not read.
        q[4] = f64::NAN;
        let s = sample_from_commands(&msg(q.clone()), &limits(), 5).unwrap();
        assert_eq!(s.legs, limits().driven);
        assert!(s.dq.is_none());
        let mut with_dq = q.clone();
        with_dq.extend([0.25; 12]);
        let s = sample_from_commands(&msg(with_dq), &limits(), 5).unwrap();
        assert_eq!(s.dq.unwrap()[11], 0.25);
        let e = sample_from_commands(&msg(vec![0.1, 0.8, -1.6]), &limits(), 5).unwrap_err();
        assert_eq!(e.kind, SetpointRefusal::ValueCount);
        assert!(e.text.contains("expected 12 positions"), "{e}");
        let mut bad = q;
        bad[0] = 0.9;
        let e = sample_from_commands(&msg(bad), &limits(), 5).unwrap_err();
        assert_eq!(e.kind, SetpointRefusal::PositionLimit);
    }
}
