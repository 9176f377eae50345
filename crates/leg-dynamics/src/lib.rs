//! The Unitree A1 leg as a fixed-base 3-DoF serial chain (trunk -> hip -> thigh -> calf, foot
//! merged into the calf): loading from URDF, inertial parameter sets, kinematics, rigid-body
//! dynamics and the regressors of the momentum-based adaptive controller.
//!
//! Conventions (see `docs/a1-leg-model.md` and `docs/method.md`):
//! - Body frames are the URDF joint (child link) frames; twists are expressed in the body frame
//!   as (linear velocity of the frame origin, angular velocity).
//! - Gravity is (0, 0, -9.81) m/s^2 in the trunk frame.
//! - Paper set, 7 per body: `[m xc, m yc, m zc, m, Ixx, Iyy, Izz]` with the inertia about the
//!   body frame's origin, off-diagonal terms neglected ([`LegModel::params_paper7`]).
//! - Full set, 10 per body, in Pinocchio's order: `[m, m cx, m cy, m cz, Ixx, Ixy, Iyy, Ixz,
//!   Iyz, Izz]`, inertia about the body frame's origin ([`LegModel::params_full10`]).
//! - Every regressor `Y` here satisfies `Y theta = quantity` for the parameter vector of its set;
//!   the regressors depend only on kinematics.
//!
//! All per-tick computations use fixed-size nalgebra types and do not allocate.

mod dynamics;
mod kinematics;
mod model;
mod params;
mod regressors;
mod spatial;
mod urdf;

/// The leg a model describes: the protocol's leg type, so one value names the leg everywhere.
pub use a1_proto::{Leg, ParseLegError};
pub use dynamics::{JointExtras, smooth_sign};
pub use kinematics::Pose;
pub use model::{A1_2022_URDF, A1_NOMINAL_URDF, BodyInertia, JointModel, LegModel};
pub use params::{full10_from_paper7, paper7_from_full10};
pub use regressors::{MomentumTick, MomentumTickTransposed, TickRegressors};
pub use spatial::Twist;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// A 3-vector (joint-space or Cartesian).
pub type Vec3 = Vector3<f64>;
/// A 3x3 matrix (joint-space or Cartesian).
pub type Mat3 = Matrix3<f64>;

/// Number of parameters of the paper's set (7 per body, 3 bodies).
pub const N_PAPER7: usize = 21;
/// Number of parameters of the full set (10 per body, 3 bodies).
pub const N_FULL10: usize = 30;

/// The paper's parameter vector (see [`LegModel::params_paper7`]).
pub type ThetaPaper7 = SVector<f64, N_PAPER7>;
/// The full parameter vector in Pinocchio's order (see [`LegModel::params_full10`]).
pub type ThetaFull10 = SVector<f64, N_FULL10>;
/// A joint-space regressor with `L` parameter columns: one row per joint.
pub type Regressor<const L: usize> = SMatrix<f64, 3, L>;

/// Magnitude of gravity, m/s^2 (the value the reference tools use).
pub const GRAVITY: f64 = 9.81;

/// Errors while building a leg model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// The URDF text could not be read or parsed.
    #[error("cannot read URDF {path}: {message}")]
    UrdfParse {
        /// File path, or "<string>" for in-memory text.
        path: String,
        /// What the parser reported.
        message: String,
    },
    /// A link the leg needs is not in the URDF.
    #[error("URDF has no link named `{0}`")]
    MissingLink(String),
    /// A joint the leg needs is not in the URDF.
    #[error("URDF has no joint named `{name}` (needed for leg {leg})")]
    MissingJoint {
        /// The joint looked for, e.g. "FR_thigh_joint".
        name: String,
        /// The leg being loaded.
        leg: Leg,
    },
    /// A leg joint is not revolute.
    #[error("joint `{name}` is {found}, expected revolute")]
    NotRevolute {
        /// Joint name.
        name: String,
        /// The URDF type found, e.g. "prismatic".
        found: String,
    },
    /// The joints do not form the chain trunk -> hip -> thigh -> calf.
    #[error("joint `{joint}` has parent link `{found}`, expected `{expected}`")]
    BrokenChain {
        /// Joint name.
        joint: String,
        /// The parent link it should have (the previous joint's child).
        expected: String,
        /// The parent link it has.
        found: String,
    },
    /// A joint axis is zero or not finite.
    #[error("joint `{name}` has an invalid axis {axis:?}, expected a non-zero finite vector")]
    InvalidAxis {
        /// Joint name.
        name: String,
        /// The axis as written.
        axis: [f64; 3],
    },
    /// A body mass is zero, negative or not finite.
    #[error("link `{link}` has mass {mass} kg, expected a positive finite mass")]
    NonPositiveMass {
        /// Link (or merged body) name.
        link: String,
        /// The mass found.
        mass: f64,
    },
    /// A rotational inertia (about the COM) is not symmetric positive definite.
    #[error(
        "link `{link}` has an inertia about its COM that is not positive definite \
         (smallest eigenvalue {min_eigenvalue:e} kg m^2)"
    )]
    InertiaNotPositiveDefinite {
        /// Link (or merged body) name.
        link: String,
        /// Smallest eigenvalue found.
        min_eigenvalue: f64,
    },
    /// A numeric value (limit, origin, payload, parameter) is not finite or out of range.
    #[error("invalid value for {what}: {value}, expected {expected}")]
    InvalidValue {
        /// What the value is.
        what: String,
        /// The value found.
        value: f64,
        /// What was expected.
        expected: String,
    },
}
