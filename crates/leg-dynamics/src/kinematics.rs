//! Forward kinematics: joint motion axes in body frames, frame poses, the foot point.

use crate::model::LegModel;
use crate::spatial::Twist;
use crate::{Mat3, Vec3};

/// A frame's pose in the trunk frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Orientation (frame -> trunk).
    pub rotation: Mat3,
    /// Origin in the trunk frame, m.
    pub translation: Vec3,
}

/// Rotation by `angle` about the unit `axis` (Rodrigues).
#[inline(always)]
pub(crate) fn axis_rotation(axis: &Vec3, angle: f64) -> Mat3 {
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    Mat3::new(
        c + t * x * x,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        c + t * y * y,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        c + t * z * z,
    )
}

/// Index of the joint pair (l, k), l < k, in [`Kinematics::cross`].
#[inline(always)]
pub(crate) const fn pair(l: usize, k: usize) -> usize {
    l + k - 1
}

/// Everything the dynamics and regressors need from the joint positions alone.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Kinematics {
    /// `s[i][j]`: motion axis of joint j expressed in body frame i (valid for j <= i). The
    /// body-frame twist of body i is `sum_j s[i][j] dq_j`.
    pub s: [[Twist; 3]; 3],
    /// `cross[i][pair(l, k)] = s[i][l] x s[i][k]` for l < k <= i: the derivative of `s[i][l]`
    /// with respect to `q_k`.
    pub cross: [[Twist; 3]; 3],
    /// Gravity compensation as a spatial acceleration of each body frame: (R_i^T (0,0,g), 0).
    pub gravity: [Twist; 3],
}

/// Rotation of each body frame into its parent's at joint positions `q` (the trigonometry
/// of a state, computed once and shared by the kinematics and the dynamics).
#[inline(always)]
pub(crate) fn joint_rotations(model: &LegModel, q: &Vec3) -> [Mat3; 3] {
    std::array::from_fn(|i| {
        let jm = &model.joints[i];
        jm.origin_rotation * axis_rotation(&jm.axis, q[i])
    })
}

impl Kinematics {
    #[inline(always)]
    pub fn new(model: &LegModel, q: &Vec3) -> Self {
        Self::from_rotations(model, &joint_rotations(model, q))
    }

    #[inline(always)]
    pub fn from_rotations(model: &LegModel, rotations: &[Mat3; 3]) -> Self {
        let mut s = [[Twist::ZERO; 3]; 3];
        let mut gravity = [Twist::ZERO; 3];
        let mut g = Vec3::new(0.0, 0.0, model.gravity);
        for i in 0..3 {
            let jm = &model.joints[i];
            let r = rotations[i];
            let (done, rest) = s.split_at_mut(i);
            if let Some(prev) = done.last() {
                for (dst, src) in rest[0].iter_mut().zip(&prev[..i]) {
                    *dst = src.in_child(&r, &jm.origin_xyz);
                }
            }
            s[i][i] = Twist::new(Vec3::zeros(), jm.axis);
            g = r.tr_mul(&g);
            gravity[i] = Twist::new(g, Vec3::zeros());
        }
        let mut cross = [[Twist::ZERO; 3]; 3];
        cross[1][pair(0, 1)] = s[1][0].cross(&s[1][1]);
        cross[2][pair(0, 1)] = s[2][0].cross(&s[2][1]);
        cross[2][pair(0, 2)] = s[2][0].cross(&s[2][2]);
        cross[2][pair(1, 2)] = s[2][1].cross(&s[2][2]);
        Kinematics { s, cross, gravity }
    }

    /// Body-frame twist of body i for joint velocities `w`.
    #[inline(always)]
    pub fn twist(&self, i: usize, w: &Vec3) -> Twist {
        let mut t = self.s[i][0] * w[0];
        for j in 1..=i {
            t += self.s[i][j] * w[j];
        }
        t
    }
}

impl LegModel {
    /// Poses in the trunk frame of the hip, thigh and calf frames and of the foot frame.
    pub fn frame_poses(&self, q: &Vec3) -> [Pose; 4] {
        let mut out = [Pose {
            rotation: Mat3::identity(),
            translation: Vec3::zeros(),
        }; 4];
        let mut rot = Mat3::identity();
        let mut pos = Vec3::zeros();
        for i in 0..3 {
            let jm = &self.joints[i];
            pos += rot * jm.origin_xyz;
            rot *= jm.origin_rotation * axis_rotation(&jm.axis, q[i]);
            out[i] = Pose {
                rotation: rot,
                translation: pos,
            };
        }
        out[3] = Pose {
            rotation: rot * self.foot_rotation,
            translation: pos + rot * self.foot_offset,
        };
        out
    }

    /// Pose of each frame in its parent's (hip in trunk, thigh in hip, calf in thigh, foot in
    /// calf): what a transform tree carries, one edge per URDF joint. Composed in order they
    /// give [`Self::frame_poses`].
    pub fn link_transforms(&self, q: &Vec3) -> [Pose; 4] {
        let joint = |i: usize| {
            let jm = &self.joints[i];
            Pose {
                rotation: jm.origin_rotation * axis_rotation(&jm.axis, q[i]),
                translation: jm.origin_xyz,
            }
        };
        [
            joint(0),
            joint(1),
            joint(2),
            Pose {
                rotation: self.foot_rotation,
                translation: self.foot_offset,
            },
        ]
    }

    /// Foot point in the trunk frame, m.
    pub fn foot_position(&self, q: &Vec3) -> Vec3 {
        self.frame_poses(q)[3].translation
    }

    /// Jacobian of the foot point in the trunk frame: foot velocity = J dq.
    pub fn foot_jacobian(&self, q: &Vec3) -> Mat3 {
        let kin = Kinematics::new(self, q);
        let calf_rot = self.frame_poses(q)[2].rotation;
        let r = self.foot_offset;
        Mat3::from_fn(|row, j| {
            let s = &kin.s[2][j];
            (calf_rot * (s.linear + s.angular.cross(&r)))[row]
        })
    }

    /// Body-frame twists (linear velocity of the frame origin, angular velocity) of the hip,
    /// thigh and calf.
    pub fn body_twists(&self, q: &Vec3, dq: &Vec3) -> [Twist; 3] {
        let kin = Kinematics::new(self, q);
        [0, 1, 2].map(|i| kin.twist(i, dq))
    }
}
