//! The two inertial parameter sets and conversions between them and the model.

use crate::model::{BodyInertia, LegModel};
use crate::spatial::SpatialInertia;
use crate::{Mat3, ModelError, N_FULL10, N_PAPER7, ThetaFull10, ThetaPaper7, Vec3};

/// Column of each paper parameter within the same body's full-set block.
pub(crate) const PAPER7_IN_FULL10: [usize; 7] = [1, 2, 3, 0, 4, 6, 9];

const PAPER7_NAMES: [&str; N_PAPER7] = [
    "hip.m_cx",
    "hip.m_cy",
    "hip.m_cz",
    "hip.m",
    "hip.Ixx",
    "hip.Iyy",
    "hip.Izz",
    "thigh.m_cx",
    "thigh.m_cy",
    "thigh.m_cz",
    "thigh.m",
    "thigh.Ixx",
    "thigh.Iyy",
    "thigh.Izz",
    "calf.m_cx",
    "calf.m_cy",
    "calf.m_cz",
    "calf.m",
    "calf.Ixx",
    "calf.Iyy",
    "calf.Izz",
];

const FULL10_NAMES: [&str; N_FULL10] = [
    "hip.m",
    "hip.m_cx",
    "hip.m_cy",
    "hip.m_cz",
    "hip.Ixx",
    "hip.Ixy",
    "hip.Iyy",
    "hip.Ixz",
    "hip.Iyz",
    "hip.Izz",
    "thigh.m",
    "thigh.m_cx",
    "thigh.m_cy",
    "thigh.m_cz",
    "thigh.Ixx",
    "thigh.Ixy",
    "thigh.Iyy",
    "thigh.Ixz",
    "thigh.Iyz",
    "thigh.Izz",
    "calf.m",
    "calf.m_cx",
    "calf.m_cy",
    "calf.m_cz",
    "calf.Ixx",
    "calf.Ixy",
    "calf.Iyy",
    "calf.Ixz",
    "calf.Iyz",
    "calf.Izz",
];

/// Drops the products of inertia of a full parameter vector (the paper's set is a subset).
pub fn paper7_from_full10(theta: &ThetaFull10) -> ThetaPaper7 {
    ThetaPaper7::from_fn(|k, _| theta[(k / 7) * 10 + PAPER7_IN_FULL10[k % 7]])
}

/// The full vector of a paper vector, with zero products of inertia.
pub fn full10_from_paper7(theta: &ThetaPaper7) -> ThetaFull10 {
    let mut out = ThetaFull10::zeros();
    for k in 0..N_PAPER7 {
        out[(k / 7) * 10 + PAPER7_IN_FULL10[k % 7]] = theta[k];
    }
    out
}

fn spatial_from_full10(theta: &ThetaFull10, body: usize) -> SpatialInertia {
    let p = |k: usize| theta[body * 10 + k];
    SpatialInertia {
        mass: p(0),
        first_moment: Vec3::new(p(1), p(2), p(3)),
        inertia_origin: Mat3::new(p(4), p(5), p(7), p(5), p(6), p(8), p(7), p(8), p(9)),
    }
}

impl LegModel {
    /// The paper's 21 parameters: per body `[m xc, m yc, m zc, m, Ixx, Iyy, Izz]`, inertia about
    /// the body frame's origin, off-diagonal terms dropped.
    pub fn params_paper7(&self) -> ThetaPaper7 {
        paper7_from_full10(&self.params_full10())
    }

    /// The full 30 parameters in Pinocchio's order: per body `[m, m cx, m cy, m cz, Ixx, Ixy,
    /// Iyy, Ixz, Iyz, Izz]`, inertia about the body frame's origin.
    pub fn params_full10(&self) -> ThetaFull10 {
        let mut out = ThetaFull10::zeros();
        for (i, s) in self.spatial.iter().enumerate() {
            let io = &s.inertia_origin;
            let block = [
                s.mass,
                s.first_moment.x,
                s.first_moment.y,
                s.first_moment.z,
                io[(0, 0)],
                io[(0, 1)],
                io[(1, 1)],
                io[(0, 2)],
                io[(1, 2)],
                io[(2, 2)],
            ];
            for (k, v) in block.into_iter().enumerate() {
                out[i * 10 + k] = v;
            }
        }
        out
    }

    /// Names of the paper's parameters, e.g. "thigh.m_cx", "calf.Izz".
    pub fn paper7_names() -> [&'static str; N_PAPER7] {
        PAPER7_NAMES
    }

    /// Names of the full parameters, e.g. "thigh.m_cx", "calf.Ixz".
    pub fn full10_names() -> [&'static str; N_FULL10] {
        FULL10_NAMES
    }

    /// The same kinematics with the given full parameters. Fails if a body's mass is not
    /// positive or its inertia about the COM is not positive definite.
    pub fn with_params_full10(&self, theta: &ThetaFull10) -> Result<Self, ModelError> {
        let mut out = self.clone();
        for i in 0..3 {
            let s = spatial_from_full10(theta, i);
            out.bodies[i] = BodyInertia::from_spatial(self.bodies[i].name.clone(), &s)?;
            out.spatial[i] = s;
        }
        Ok(out)
    }

    /// The same kinematics with the paper's parameters (inertia about each origin diagonal).
    pub fn with_params_paper7(&self, theta: &ThetaPaper7) -> Result<Self, ModelError> {
        self.with_params_full10(&full10_from_paper7(theta))
    }

    /// This model with the products of inertia about each body origin dropped: the model the
    /// paper's parameter set describes exactly.
    pub fn diagonalized(&self) -> Result<Self, ModelError> {
        self.with_params_paper7(&self.params_paper7())
    }
}
