//! What a 3D viewer needs to draw the leg: its links' transforms at a joint state, as
//! Foxglove's well-known `foxglove.FrameTransforms`, and a URDF with visual geometry.
//!
//! The transform tree has one edge per URDF joint (`trunk -> FR_hip -> FR_thigh -> FR_calf ->
//! FR_foot`), named as the URDF names the links, so a URDF display places each link on its
//! frame. The URDF the daemon loads for its model has inertia only; [`display_urdf`] adds
//! boxes, cylinders and a sphere sized from the joint origins, and keeps only the driven
//! leg: the other legs' joint angles are not in the telemetry, and a leg drawn at a made-up
//! pose would mislead.

use foxglove::Encode;
use foxglove::messages::{FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3};
use leg_dynamics::{Leg, LegModel, Mat3, Vec3};
use nalgebra::{Rotation3, UnitQuaternion};

/// The frame every leg hangs from (the URDF's root link).
pub const BASE_FRAME: &str = "trunk";

/// Why a display URDF could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RobotViewError {
    #[error("the URDF does not parse: {0}")]
    Parse(String),
    #[error("the URDF has no link {0:?}")]
    MissingLink(String),
    #[error("the display URDF cannot be written: {0}")]
    Write(String),
    #[error("the transforms cannot be encoded: {0}")]
    Encode(#[from] prost::EncodeError),
}

/// The driven legs as a viewer draws them: the models their transforms come from and the
/// display URDF. Built once before the run (parses and allocates); cheap to clone.
#[derive(Clone, Debug)]
pub struct RobotView {
    models: [Option<std::sync::Arc<LegModel>>; 4],
    urdf: std::sync::Arc<str>,
}

impl RobotView {
    /// The view of `model`'s leg, drawn from `urdf` (the text the model was loaded from).
    pub fn new(model: LegModel, urdf: &str) -> Result<Self, RobotViewError> {
        Self::of_legs(vec![model], urdf)
    }

    /// The view of every model's leg (one model per leg), drawn from `urdf`.
    pub fn of_legs(models: Vec<LegModel>, urdf: &str) -> Result<Self, RobotViewError> {
        let legs: Vec<Leg> = models.iter().map(LegModel::leg).collect();
        let display = display_urdf_of(urdf, &legs)?;
        let mut by_leg: [Option<std::sync::Arc<LegModel>>; 4] = Default::default();
        for m in models {
            let i = m.leg().index();
            by_leg[i] = Some(std::sync::Arc::new(m));
        }
        Ok(RobotView {
            models: by_leg,
            urdf: display.into(),
        })
    }

    /// The first drawn leg's model.
    pub fn model(&self) -> &LegModel {
        self.models
            .iter()
            .flatten()
            .next()
            .expect("a view draws at least one leg")
    }

    /// Whether leg `leg` is drawn.
    pub fn draws(&self, leg: Leg) -> bool {
        self.models[leg.index()].is_some()
    }

    /// The display URDF (trunk and the drawn legs, with visuals).
    pub fn urdf(&self) -> &str {
        &self.urdf
    }

    /// Encodes the first drawn leg's transforms at `q` into `out` (see
    /// [`RobotView::encode_leg_transforms`]).
    pub fn encode_transforms(
        &self,
        q: &[f64; 3],
        unix_ns: u64,
        out: &mut Vec<u8>,
    ) -> Result<bool, RobotViewError> {
        self.encode_leg_transforms(self.model().leg(), q, unix_ns, out)
    }

    /// Encodes leg `leg`'s transforms at `q` into `out`; false (and nothing encoded) when the
    /// leg is not drawn or `q` is not finite, as after a glitched state: no pose is better
    /// than a broken one.
    pub fn encode_leg_transforms(
        &self,
        leg: Leg,
        q: &[f64; 3],
        unix_ns: u64,
        out: &mut Vec<u8>,
    ) -> Result<bool, RobotViewError> {
        let Some(model) = &self.models[leg.index()] else {
            out.clear();
            return Ok(false);
        };
        if !q.iter().all(|v| v.is_finite()) {
            out.clear();
            return Ok(false);
        }
        encode_frame_transforms(model, q, unix_ns, out)?;
        Ok(true)
    }
}

/// Frame names of one leg, root first: trunk, hip, thigh, calf, foot.
pub fn frame_names(leg: Leg) -> [String; 5] {
    [
        BASE_FRAME.to_string(),
        format!("{leg}_hip"),
        format!("{leg}_thigh"),
        format!("{leg}_calf"),
        format!("{leg}_foot"),
    ]
}

/// The leg's four transforms (parent to child, one per URDF joint) at joint positions `q`,
/// stamped `unix_ns`.
pub fn frame_transforms(model: &LegModel, q: &[f64; 3], unix_ns: u64) -> FrameTransforms {
    let names = frame_names(model.leg());
    let stamp = Timestamp::new(
        u32::try_from(unix_ns / 1_000_000_000).unwrap_or(u32::MAX),
        (unix_ns % 1_000_000_000) as u32,
    );
    let edges = model.link_transforms(&Vec3::from(*q));
    FrameTransforms {
        transforms: edges
            .iter()
            .enumerate()
            .map(|(i, pose)| FrameTransform {
                timestamp: Some(stamp),
                parent_frame_id: names[i].clone(),
                child_frame_id: names[i + 1].clone(),
                translation: Some(Vector3 {
                    x: pose.translation.x,
                    y: pose.translation.y,
                    z: pose.translation.z,
                }),
                rotation: Some(quaternion(&pose.rotation)),
            })
            .collect(),
    }
}

/// [`frame_transforms`], protobuf-encoded (the `/tf` channel's message).
pub fn encode_frame_transforms(
    model: &LegModel,
    q: &[f64; 3],
    unix_ns: u64,
    out: &mut Vec<u8>,
) -> Result<(), RobotViewError> {
    out.clear();
    frame_transforms(model, q, unix_ns).encode(out)?;
    Ok(())
}

fn quaternion(rotation: &Mat3) -> Quaternion {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation));
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// `urdf` reduced to the trunk and `leg`, with visual geometry on every link.
pub fn display_urdf(urdf: &str, leg: Leg) -> Result<String, RobotViewError> {
    display_urdf_of(urdf, &[leg])
}

/// `urdf` reduced to the trunk and `legs`, with visual geometry on every link.
pub fn display_urdf_of(urdf: &str, legs: &[Leg]) -> Result<String, RobotViewError> {
    let mut robot =
        urdf_rs::read_from_string(urdf).map_err(|e| RobotViewError::Parse(e.to_string()))?;
    let prefixes: Vec<String> = legs.iter().map(|l| format!("{l}_")).collect();
    let keep =
        |name: &str| name == BASE_FRAME || prefixes.iter().any(|p| name.starts_with(p.as_str()));
    robot.links.retain(|l| keep(&l.name));
    robot
        .joints
        .retain(|j| keep(&j.parent.link) && keep(&j.child.link));
    let mut feet = Vec::new();
    for &leg in legs {
        let names = frame_names(leg);
        for name in &names {
            if !robot.links.iter().any(|l| &l.name == name) {
                return Err(RobotViewError::MissingLink(name.clone()));
            }
        }
        feet.push(names[4].clone());
    }
    robot.materials = vec![
        material("trunk_grey", [0.35, 0.35, 0.4, 1.0]),
        material("leg_orange", [0.95, 0.55, 0.15, 1.0]),
    ];
    for link in &mut robot.links {
        // The origin of the joint that carries this link's child, in this link's frame.
        let child_origin = robot
            .joints
            .iter()
            .find(|j| j.parent.link == link.name)
            .map(|j| Vec3::from(j.origin.xyz.0));
        link.visual = if link.name == BASE_FRAME {
            vec![visual(
                urdf_rs::Geometry::Box {
                    size: urdf_rs::Vec3([0.267, 0.194, 0.114]),
                },
                [0.0; 3],
                [0.0; 3],
                "trunk_grey",
            )]
        } else if feet.contains(&link.name) {
            vec![visual(
                urdf_rs::Geometry::Sphere { radius: 0.02 },
                [0.0; 3],
                [0.0; 3],
                "leg_orange",
            )]
        } else {
            child_origin.map_or_else(Vec::new, |o| vec![segment(&o)])
        };
    }
    urdf_rs::write_to_string(&robot).map_err(|e| RobotViewError::Write(e.to_string()))
}

fn material(name: &str, rgba: [f64; 4]) -> urdf_rs::Material {
    urdf_rs::Material {
        name: name.to_string(),
        color: Some(urdf_rs::Color {
            rgba: urdf_rs::Vec4(rgba),
        }),
        texture: None,
    }
}

fn visual(geometry: urdf_rs::Geometry, xyz: [f64; 3], rpy: [f64; 3], mat: &str) -> urdf_rs::Visual {
    urdf_rs::Visual {
        name: None,
        origin: urdf_rs::Pose {
            xyz: urdf_rs::Vec3(xyz),
            rpy: urdf_rs::Vec3(rpy),
        },
        geometry,
        material: Some(urdf_rs::Material {
            name: mat.to_string(),
            color: None,
            texture: None,
        }),
    }
}

/// A cylinder from the link's origin to `end` (its child joint's origin).
fn segment(end: &Vec3) -> urdf_rs::Visual {
    let length = end.norm();
    let d = end / length.max(1e-9);
    // URDF rpy is R = Rz(yaw) Ry(pitch) Rx(roll); with yaw 0, R e_z =
    // (sin p cos r, -sin r, cos p cos r), which is the unit direction d.
    let roll = (-d.y).atan2((d.x * d.x + d.z * d.z).sqrt());
    let pitch = d.x.atan2(d.z);
    let mid = end / 2.0;
    visual(
        urdf_rs::Geometry::Cylinder {
            radius: 0.018,
            length,
        },
        [mid.x, mid.y, mid.z],
        [roll, pitch, 0.0],
        "leg_orange",
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;

    fn compose(t: &FrameTransforms) -> (Mat3, Vec3) {
        let mut rotation = Mat3::identity();
        let mut origin = Vec3::zeros();
        for edge in &t.transforms {
            let v = edge.translation.as_ref().unwrap();
            let r = edge.rotation.as_ref().unwrap();
            origin += rotation * Vec3::new(v.x, v.y, v.z);
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r.w, r.x, r.y, r.z));
            rotation *= q.to_rotation_matrix().into_inner();
        }
        (rotation, origin)
    }

    #[test]
    fn composed_transforms_put_the_foot_where_the_model_does() {
        for leg in Leg::ALL {
            let model = LegModel::a1_nominal(leg);
            let q = [0.2, 0.7, -1.6];
            let mut bytes = Vec::new();
            encode_frame_transforms(&model, &q, 1_700_000_000_123_456_789, &mut bytes).unwrap();
            let decoded = FrameTransforms::decode(bytes.as_slice()).unwrap();
            let names: Vec<_> = decoded
                .transforms
                .iter()
                .map(|t| (t.parent_frame_id.as_str(), t.child_frame_id.as_str()))
                .collect();
            let f = frame_names(leg);
            assert_eq!(
                names,
                (0..4)
                    .map(|i| (f[i].as_str(), f[i + 1].as_str()))
                    .collect::<Vec<_>>()
            );
            let stamp = decoded.transforms[0].timestamp.unwrap();
            assert_eq!((stamp.sec(), stamp.nsec()), (1_700_000_000, 123_456_789));
            let (_, foot) = compose(&decoded);
            let expected = model.foot_position(&Vec3::from(q));
            assert!(
                (foot - expected).amax() < 1e-12,
                "{leg}: {foot:?} vs {expected:?}"
            );
        }
    }

    #[test]
    fn display_urdf_keeps_the_driven_leg_with_visuals_and_the_same_kinematics() {
        let text = display_urdf(leg_dynamics::A1_NOMINAL_URDF, Leg::RL).unwrap();
        let robot = urdf_rs::read_from_string(&text).unwrap();
        let links: Vec<_> = robot.links.iter().map(|l| l.name.as_str()).collect();
        assert_eq!(links, ["trunk", "RL_hip", "RL_thigh", "RL_calf", "RL_foot"]);
        assert!(robot.links.iter().all(|l| l.visual.len() == 1), "{text}");
        // The model loaded from the display URDF has the same kinematics.
        let a = LegModel::a1_nominal(Leg::RL);
        let b = LegModel::from_urdf_str(&text, Leg::RL).unwrap();
        let q = Vec3::new(-0.3, 0.9, -1.2);
        assert!((a.foot_position(&q) - b.foot_position(&q)).amax() < 1e-15);
        // A cylinder along each link reaches the next joint: the thigh's runs down -z.
        let thigh = robot.links.iter().find(|l| l.name == "RL_thigh").unwrap();
        let v = &thigh.visual[0];
        assert!(
            matches!(v.geometry, urdf_rs::Geometry::Cylinder { length, .. } if (length - 0.2).abs() < 1e-12)
        );
        assert!((v.origin.xyz.0[2] + 0.1).abs() < 1e-12);
        let (roll, pitch) = (v.origin.rpy.0[0], v.origin.rpy.0[1]);
        assert!(roll.abs() < 1e-12 && (pitch.abs() - std::f64::consts::PI).abs() < 1e-12);
    }

    #[test]
    fn a_view_of_several_legs_draws_each_from_its_own_model() {
        let models = vec![LegModel::a1_nominal(Leg::FR), LegModel::a1_nominal(Leg::RL)];
        let view = RobotView::of_legs(models, leg_dynamics::A1_NOMINAL_URDF).unwrap();
        let robot = urdf_rs::read_from_string(view.urdf()).unwrap();
        let links: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
        assert!(
            links.contains(&"FR_foot") && links.contains(&"RL_foot"),
            "{links:?}"
        );
        assert!(!links.iter().any(|l| l.starts_with("FL_")), "{links:?}");
        assert!(view.draws(Leg::RL) && !view.draws(Leg::FL));
        let q = [0.1, 0.9, -1.7];
        let mut out = Vec::new();
        assert!(
            !view
                .encode_leg_transforms(Leg::FL, &q, 0, &mut out)
                .unwrap()
        );
        assert!(out.is_empty());
        assert!(
            view.encode_leg_transforms(Leg::RL, &q, 0, &mut out)
                .unwrap()
        );
        let t = FrameTransforms::decode(out.as_slice()).unwrap();
        assert_eq!(t.transforms[3].child_frame_id, "RL_foot");
        let (_, foot) = compose(&t);
        let expected = LegModel::a1_nominal(Leg::RL).foot_position(&Vec3::from(q));
        assert!((foot - expected).norm() < 1e-9, "{foot} vs {expected}");
    }

    #[test]
    fn a_urdf_without_the_leg_is_refused_by_name() {
        let text = "<robot name=\"r\"><link name=\"trunk\"/></robot>";
        let err = display_urdf(text, Leg::FR).unwrap_err();
        assert!(err.to_string().contains("FR_hip"), "{err}");
    }
}
