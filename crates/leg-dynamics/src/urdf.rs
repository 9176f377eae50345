//! Selecting one leg's chain from a URDF and merging fixed links into their moving parents.

use crate::model::{BodyInertia, JointModel, LegModel};
use crate::spatial::SpatialInertia;
use crate::{Leg, Mat3, ModelError, Vec3};

/// URDF rpy (fixed axes x, y, z) to a rotation matrix child -> parent.
pub(crate) fn rpy_to_matrix(rpy: [f64; 3]) -> Mat3 {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    Mat3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

fn finite3(v: [f64; 3], what: impl Fn() -> String) -> Result<Vec3, ModelError> {
    for x in v {
        if !x.is_finite() {
            return Err(ModelError::InvalidValue {
                what: what(),
                value: x,
                expected: "a finite number".into(),
            });
        }
    }
    Ok(Vec3::from(v))
}

fn joint_type_name(t: &urdf_rs::JointType) -> &'static str {
    match t {
        urdf_rs::JointType::Revolute => "revolute",
        urdf_rs::JointType::Continuous => "continuous",
        urdf_rs::JointType::Prismatic => "prismatic",
        urdf_rs::JointType::Fixed => "fixed",
        urdf_rs::JointType::Floating => "floating",
        urdf_rs::JointType::Planar => "planar",
        urdf_rs::JointType::Spherical => "spherical",
    }
}

/// A link's own inertial in origin form, expressed in a frame where the link frame has
/// orientation `rot` and origin `pos`. Validates mass and inertia.
fn link_inertia(
    link: &urdf_rs::Link,
    rot: &Mat3,
    pos: &Vec3,
) -> Result<SpatialInertia, ModelError> {
    let inertial = &link.inertial;
    let mass = inertial.mass.value;
    let zero = SpatialInertia {
        mass: 0.0,
        first_moment: Vec3::zeros(),
        inertia_origin: Mat3::zeros(),
    };
    if mass == 0.0 {
        // Massless helper links (collision shoulders, sensor frames) carry no dynamics.
        return Ok(zero);
    }
    let i = &inertial.inertia;
    let body = BodyInertia {
        name: link.name.clone(),
        mass,
        com: finite3(inertial.origin.xyz.0, || {
            format!("COM of link `{}`", link.name)
        })?,
        inertia_com: Mat3::new(
            i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
        ),
    };
    body.check()?;
    let r_in = rot * rpy_to_matrix(inertial.origin.rpy.0);
    let c = pos + rot * body.com;
    let ic = r_in * body.inertia_com * r_in.transpose();
    let parallel = (Mat3::identity() * c.norm_squared() - c * c.transpose()) * mass;
    Ok(SpatialInertia {
        mass,
        first_moment: c * mass,
        inertia_origin: ic + parallel,
    })
}

fn add(a: &mut SpatialInertia, b: &SpatialInertia) {
    a.mass += b.mass;
    a.first_moment += b.first_moment;
    a.inertia_origin += b.inertia_origin;
}

/// Poses of the links merged into one body, in that body's frame.
type MergedPoses = Vec<(String, Mat3, Vec3)>;
/// A leg model from a URDF (the rest of the model is in [`crate::model`]).
impl LegModel {
    /// Loads `leg` from a URDF file (our assets or Unitree's full A1 description).
    pub fn from_urdf_path(path: impl AsRef<std::path::Path>, leg: Leg) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::UrdfParse {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        load(&text, &path.display().to_string(), leg)
    }

    /// Loads `leg` from URDF text.
    pub fn from_urdf_str(urdf: &str, leg: Leg) -> Result<Self, ModelError> {
        load(urdf, "<string>", leg)
    }
}

/// Sums the inertia of `link` and of every link hanging off it through fixed joints, in the
/// frame of `link`; records the pose of each merged link (for the foot point).
fn merged_body(
    robot: &urdf_rs::Robot,
    link_name: &str,
    poses: &mut MergedPoses,
) -> Result<SpatialInertia, ModelError> {
    let mut total = SpatialInertia {
        mass: 0.0,
        first_moment: Vec3::zeros(),
        inertia_origin: Mat3::zeros(),
    };
    let mut stack = vec![(link_name.to_string(), Mat3::identity(), Vec3::zeros())];
    while let Some((name, rot, pos)) = stack.pop() {
        let link = robot
            .links
            .iter()
            .find(|l| l.name == name)
            .ok_or_else(|| ModelError::MissingLink(name.clone()))?;
        add(&mut total, &link_inertia(link, &rot, &pos)?);
        for j in robot.joints.iter().filter(|j| j.parent.link == name) {
            if j.joint_type == urdf_rs::JointType::Fixed {
                let xyz = finite3(j.origin.xyz.0, || format!("origin of joint `{}`", j.name))?;
                let r = rot * rpy_to_matrix(j.origin.rpy.0);
                stack.push((j.child.link.clone(), r, pos + rot * xyz));
            }
        }
        poses.push((name, rot, pos));
    }
    Ok(total)
}

pub(crate) fn load(text: &str, path: &str, leg: Leg) -> Result<LegModel, ModelError> {
    let robot = urdf_rs::read_from_string(text).map_err(|e| ModelError::UrdfParse {
        path: path.to_string(),
        message: e.to_string(),
    })?;
    let urdf_joints = chain_joints(&robot, leg)?;
    let mut joints = Vec::with_capacity(3);
    for j in &urdf_joints {
        joints.push(joint_model(j)?);
    }
    let (bodies, calf_poses) = chain_bodies(&robot, &urdf_joints)?;
    let foot_name = format!("{}_foot", leg.name());
    let (foot_rotation, foot_offset) = calf_poses
        .iter()
        .find(|(n, _, _)| *n == foot_name)
        .map(|(_, rot, pos)| (*rot, *pos))
        .ok_or(ModelError::MissingLink(foot_name))?;
    let joints: [JointModel; 3] = [joints[0].clone(), joints[1].clone(), joints[2].clone()];
    let bodies: [BodyInertia; 3] = [bodies[0].clone(), bodies[1].clone(), bodies[2].clone()];
    LegModel::from_parts(leg, joints, bodies, foot_offset, foot_rotation)
}

/// The leg's hip, thigh and calf joints, in that order: each present and revolute, each
/// hanging off the link the one before moves.
fn chain_joints(robot: &urdf_rs::Robot, leg: Leg) -> Result<Vec<&urdf_rs::Joint>, ModelError> {
    let p = leg.name();
    let names = [
        format!("{p}_hip_joint"),
        format!("{p}_thigh_joint"),
        format!("{p}_calf_joint"),
    ];
    let mut urdf_joints = Vec::with_capacity(3);
    for name in &names {
        let j = robot
            .joints
            .iter()
            .find(|j| &j.name == name)
            .ok_or_else(|| ModelError::MissingJoint {
                name: name.clone(),
                leg,
            })?;
        if j.joint_type != urdf_rs::JointType::Revolute {
            return Err(ModelError::NotRevolute {
                name: name.clone(),
                found: joint_type_name(&j.joint_type).into(),
            });
        }
        urdf_joints.push(j);
    }
    for k in 1..3 {
        if urdf_joints[k].parent.link != urdf_joints[k - 1].child.link {
            return Err(ModelError::BrokenChain {
                joint: urdf_joints[k].name.clone(),
                expected: urdf_joints[k - 1].child.link.clone(),
                found: urdf_joints[k].parent.link.clone(),
            });
        }
    }
    Ok(urdf_joints)
}

/// One revolute joint's origin, unit axis and limits, each checked finite.
fn joint_model(j: &urdf_rs::Joint) -> Result<JointModel, ModelError> {
    let axis_raw = j.axis.xyz.0;
    let axis = Vec3::from(axis_raw);
    let norm = axis.norm();
    if !(norm.is_finite() && norm > 1e-12) {
        return Err(ModelError::InvalidAxis {
            name: j.name.clone(),
            axis: axis_raw,
        });
    }
    let lim = &j.limit;
    let checks = [
        ("lower limit", lim.lower),
        ("upper limit", lim.upper),
        ("velocity limit", lim.velocity),
        ("effort limit", lim.effort),
    ];
    for (what, v) in checks {
        if !v.is_finite() {
            return Err(ModelError::InvalidValue {
                what: format!("{what} of joint `{}`", j.name),
                value: v,
                expected: "a finite number".into(),
            });
        }
    }
    if lim.lower >= lim.upper {
        return Err(ModelError::InvalidValue {
            what: format!("upper limit of joint `{}`", j.name),
            value: lim.upper,
            expected: format!("a value above the lower limit {}", lim.lower),
        });
    }
    Ok(JointModel {
        name: j.name.clone(),
        origin_xyz: finite3(j.origin.xyz.0, || format!("origin of joint `{}`", j.name))?,
        origin_rotation: rpy_to_matrix(j.origin.rpy.0),
        axis: axis / norm,
        lower: lim.lower,
        upper: lim.upper,
        velocity_limit: lim.velocity,
        effort_limit: lim.effort,
    })
}

/// The body each chain joint moves (its child link with the fixed links under it merged in),
/// and the merged poses of the last (calf) body, where the foot is.
fn chain_bodies(
    robot: &urdf_rs::Robot,
    urdf_joints: &[&urdf_rs::Joint],
) -> Result<(Vec<BodyInertia>, MergedPoses), ModelError> {
    let mut bodies = Vec::with_capacity(3);
    let mut calf_poses = Vec::new();
    for (k, j) in urdf_joints.iter().enumerate() {
        let mut poses = Vec::new();
        let s = merged_body(robot, &j.child.link, &mut poses)?;
        bodies.push(BodyInertia::from_spatial(j.child.link.clone(), &s)?);
        if k == 2 {
            calf_poses = poses;
        }
    }
    Ok((bodies, calf_poses))
}
