//! The leg model: three revolute joints and three rigid bodies, loaded from URDF.

use crate::spatial::SpatialInertia;
use crate::{GRAVITY, Leg, Mat3, ModelError, Vec3};

/// Our nominal A1 description (Unitree's committed URDF numbers), all four legs.
pub const A1_NOMINAL_URDF: &str = include_str!("../../../assets/urdf/a1_nominal.urdf");
/// Unitree's 2022 inertial set ("true robot" of the emulator), all four legs.
pub const A1_2022_URDF: &str = include_str!("../../../assets/urdf/a1_2022.urdf");

/// One revolute joint of the leg.
#[derive(Debug, Clone, PartialEq)]
pub struct JointModel {
    /// URDF joint name, e.g. "FR_thigh_joint".
    pub name: String,
    /// Origin of the child frame in the parent frame, m.
    pub origin_xyz: Vec3,
    /// Orientation of the child frame at q = 0 (child -> parent), from the origin's rpy.
    pub origin_rotation: Mat3,
    /// Unit rotation axis in the child frame.
    pub axis: Vec3,
    /// Lower position limit, rad.
    pub lower: f64,
    /// Upper position limit, rad.
    pub upper: f64,
    /// Velocity limit, rad/s.
    pub velocity_limit: f64,
    /// Effort limit (joint side), N m.
    pub effort_limit: f64,
}

/// Inertial data of one moving body (fixed children already merged), in its joint frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyInertia {
    /// Name of the link that moves with the joint, e.g. "FR_calf".
    pub name: String,
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the body frame, m.
    pub com: Vec3,
    /// Rotational inertia about the COM, body-frame axes, kg m^2.
    pub inertia_com: Mat3,
}

impl BodyInertia {
    pub(crate) fn to_spatial(&self) -> SpatialInertia {
        let c = self.com;
        let parallel = (Mat3::identity() * c.norm_squared() - c * c.transpose()) * self.mass;
        SpatialInertia {
            mass: self.mass,
            first_moment: c * self.mass,
            inertia_origin: self.inertia_com + parallel,
        }
    }

    pub(crate) fn from_spatial(name: String, s: &SpatialInertia) -> Result<Self, ModelError> {
        if !(s.mass.is_finite() && s.mass > 0.0) {
            return Err(ModelError::NonPositiveMass {
                link: name,
                mass: s.mass,
            });
        }
        let c = s.first_moment / s.mass;
        let parallel = (Mat3::identity() * c.norm_squared() - c * c.transpose()) * s.mass;
        let body = BodyInertia {
            name,
            mass: s.mass,
            com: c,
            inertia_com: s.inertia_origin - parallel,
        };
        body.check()?;
        Ok(body)
    }

    /// Checks mass > 0 and a symmetric positive definite inertia about the COM.
    pub(crate) fn check(&self) -> Result<(), ModelError> {
        if !(self.mass.is_finite() && self.mass > 0.0) {
            return Err(ModelError::NonPositiveMass {
                link: self.name.clone(),
                mass: self.mass,
            });
        }
        let min_eigenvalue = min_symmetric_eigenvalue(&self.inertia_com);
        if min_eigenvalue.is_nan()
            || min_eigenvalue <= 0.0
            || !self.com.iter().all(|x| x.is_finite())
        {
            return Err(ModelError::InertiaNotPositiveDefinite {
                link: self.name.clone(),
                min_eigenvalue,
            });
        }
        Ok(())
    }
}

/// Smallest eigenvalue of the symmetric part of `m` (NaN if `m` is not finite).
pub(crate) fn min_symmetric_eigenvalue(m: &Mat3) -> f64 {
    if !m.iter().all(|x| x.is_finite()) {
        return f64::NAN;
    }
    let sym = (m + m.transpose()) * 0.5;
    sym.symmetric_eigenvalues().min()
}

/// A fixed-base 3-DoF A1 leg: hip (abduction), thigh and calf joints, and the hip, thigh and
/// calf bodies (the foot merged into the calf).
#[derive(Debug, Clone, PartialEq)]
pub struct LegModel {
    pub(crate) leg: Leg,
    pub(crate) joints: [JointModel; 3],
    pub(crate) bodies: [BodyInertia; 3],
    pub(crate) spatial: [SpatialInertia; 3],
    pub(crate) foot_offset: Vec3,
    pub(crate) foot_rotation: Mat3,
    pub(crate) gravity: f64,
}

impl LegModel {
    /// The nominal model (what the controller is told): Unitree's committed URDF numbers.
    pub fn a1_nominal(leg: Leg) -> Self {
        // The embedded asset is covered by tests for every leg.
        Self::from_urdf_str(A1_NOMINAL_URDF, leg).expect("embedded nominal URDF is valid")
    }

    /// The 2022 inertial set (the emulated "true robot").
    pub fn a1_true_2022(leg: Leg) -> Self {
        Self::from_urdf_str(A1_2022_URDF, leg).expect("embedded 2022 URDF is valid")
    }

    /// Builds a model directly from joints, bodies (about their COM) and the foot frame's pose
    /// in the calf frame; validates masses and inertias.
    pub fn from_parts(
        leg: Leg,
        joints: [JointModel; 3],
        bodies: [BodyInertia; 3],
        foot_offset: Vec3,
        foot_rotation: Mat3,
    ) -> Result<Self, ModelError> {
        for b in &bodies {
            b.check()?;
        }
        let spatial = [
            bodies[0].to_spatial(),
            bodies[1].to_spatial(),
            bodies[2].to_spatial(),
        ];
        Ok(LegModel {
            leg,
            joints,
            bodies,
            spatial,
            foot_offset,
            foot_rotation,
            gravity: GRAVITY,
        })
    }

    /// Adds a point mass at the foot to the calf body. A negative or non-finite mass is
    /// treated as zero (use [`LegModel::try_with_foot_payload`] to reject it).
    pub fn with_foot_payload(&self, mass_kg: f64) -> Self {
        let mass = if mass_kg.is_finite() && mass_kg > 0.0 {
            mass_kg
        } else {
            0.0
        };
        let mut out = self.clone();
        let p = self.foot_offset;
        let calf = &mut out.spatial[2];
        calf.mass += mass;
        calf.first_moment += p * mass;
        calf.inertia_origin += (Mat3::identity() * p.norm_squared() - p * p.transpose()) * mass;
        // Adding a point mass keeps the body physical, so this cannot fail.
        if let Ok(b) = BodyInertia::from_spatial(out.bodies[2].name.clone(), &out.spatial[2]) {
            out.bodies[2] = b;
        }
        out
    }

    /// Like [`LegModel::with_foot_payload`] but rejects a negative or non-finite mass.
    pub fn try_with_foot_payload(&self, mass_kg: f64) -> Result<Self, ModelError> {
        if !(mass_kg.is_finite() && mass_kg >= 0.0) {
            return Err(ModelError::InvalidValue {
                what: "foot payload mass (kg)".into(),
                value: mass_kg,
                expected: "a finite mass >= 0".into(),
            });
        }
        Ok(self.with_foot_payload(mass_kg))
    }

    /// The leg this model describes.
    pub fn leg(&self) -> Leg {
        self.leg
    }

    /// Joints (hip, thigh, calf).
    pub fn joints(&self) -> &[JointModel; 3] {
        &self.joints
    }

    /// Bodies (hip, thigh, calf with the foot merged).
    pub fn bodies(&self) -> &[BodyInertia; 3] {
        &self.bodies
    }

    /// The foot point (origin of the foot link) in the calf frame, m.
    pub fn foot_offset(&self) -> Vec3 {
        self.foot_offset
    }

    /// Magnitude of gravity, m/s^2 (acts along -z of the trunk frame).
    pub fn gravity_magnitude(&self) -> f64 {
        self.gravity
    }

    /// Position limits (lower, upper) per joint, rad.
    pub fn joint_limits(&self) -> [(f64, f64); 3] {
        [0, 1, 2].map(|i| (self.joints[i].lower, self.joints[i].upper))
    }

    /// Velocity limits per joint, rad/s.
    pub fn velocity_limits(&self) -> Vec3 {
        Vec3::from_fn(|i, _| self.joints[i].velocity_limit)
    }

    /// Effort limits per joint (joint side), N m.
    pub fn effort_limits(&self) -> Vec3 {
        Vec3::from_fn(|i, _| self.joints[i].effort_limit)
    }
}
