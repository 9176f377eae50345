//! Parameter vector layout: rigid-body set (paper 7 or full 10 per body), optional actuator
//! parameters per joint (armature, viscous, dry friction), the scale of every column, and
//! the regressors in relative (scaled) coordinates.

pub use leg_dynamics::smooth_sign;
use leg_dynamics::{LegModel, MomentumTick, Regressor, Vec3};
use nalgebra::{SMatrix, SVector};

use crate::config::{ConfigError, ControllerConfig, RigidSet, Scaling, invalid};
use crate::support::RowSupport;

/// Generic states sampled to find which entries of each regressor row can be non-zero.
const SUPPORT_SAMPLES: usize = 64;

const ACTUATOR_NAMES: [&str; 9] = [
    "hip.armature",
    "thigh.armature",
    "calf.armature",
    "hip.viscous",
    "thigh.viscous",
    "calf.viscous",
    "hip.coulomb",
    "thigh.coulomb",
    "calf.coulomb",
];

/// Characteristic length of each body for physical scaling, m: the hip's offset to the thigh
/// joint, the thigh and calf lengths.
const BODY_LENGTH: [f64; 3] = [0.0838, 0.2, 0.2];
/// Expected magnitudes of the actuator parameters (scales, not estimates): armature
/// kg m^2, viscous N m s / rad, dry friction N m.
const ARMATURE_SCALE: f64 = 0.01;
const VISCOUS_SCALE: f64 = 0.1;
const COULOMB_SCALE: f64 = 0.2;

/// The physical parameters of `model` stacked as a layout of `rigid` (and, with `actuator`,
/// each joint's armature, viscous and dry friction from `[armature, viscous, coulomb]`).
fn stacked_params<const L: usize>(
    rigid: RigidSet,
    actuator: bool,
    model: &LegModel,
    [armature, viscous, coulomb]: [&[f64; 3]; 3],
) -> SVector<f64, L> {
    let mut out = SVector::<f64, L>::zeros();
    match rigid {
        RigidSet::Paper7 => out
            .fixed_rows_mut::<{ leg_dynamics::N_PAPER7 }>(0)
            .copy_from(&model.params_paper7()),
        RigidSet::Full10 => out
            .fixed_rows_mut::<{ leg_dynamics::N_FULL10 }>(0)
            .copy_from(&model.params_full10()),
    }
    if actuator {
        let n = Layout::<L>::rigid_len(rigid);
        for j in 0..3 {
            out[n + j] = armature[j];
            out[n + 3 + j] = viscous[j];
            out[n + 6 + j] = coulomb[j];
        }
    }
    out
}

/// Which columns exist and how they are scaled.
#[derive(Debug, Clone)]
pub struct Layout<const L: usize> {
    pub rigid: RigidSet,
    pub actuator: bool,
    /// theta = scale .* rho.
    pub scale: SVector<f64, L>,
    /// Nominal (initial) physical parameters.
    pub nominal: SVector<f64, L>,
    pub smoothing: f64,
}

impl<const L: usize> Layout<L> {
    pub fn rigid_len(rigid: RigidSet) -> usize {
        match rigid {
            RigidSet::Paper7 => leg_dynamics::N_PAPER7,
            RigidSet::Full10 => leg_dynamics::N_FULL10,
        }
    }

    pub fn new(config: &ControllerConfig, model: &LegModel) -> Result<Self, ConfigError> {
        let p = &config.parameters;
        let n_rigid = Self::rigid_len(p.rigid);
        let expected = n_rigid + if p.actuator { 9 } else { 0 };
        if expected != L {
            return Err(invalid(
                "parameters",
                format!("layout of {expected} parameters built with storage for {L}"),
            ));
        }
        let mut physical = SVector::<f64, L>::zeros();
        let full = model.params_full10();
        let per_body = n_rigid / 3;
        for body in 0..3 {
            let m = full[body * 10];
            let l = BODY_LENGTH[body];
            for k in 0..per_body {
                let idx = body * per_body + k;
                // Kind of entry: 0 mass, 1 first moment, 2 inertia.
                let kind = match p.rigid {
                    RigidSet::Paper7 => [1, 1, 1, 0, 2, 2, 2][k],
                    RigidSet::Full10 => [0, 1, 1, 1, 2, 2, 2, 2, 2, 2][k],
                };
                physical[idx] = match kind {
                    0 => m,
                    1 => m * l,
                    _ => m * l * l,
                };
            }
        }
        let friction = &config.friction;
        let actuator = [&p.initial_armature, &friction.viscous, &friction.coulomb];
        let nominal = stacked_params(p.rigid, p.actuator, model, actuator);
        if p.actuator {
            for j in 0..3 {
                physical[n_rigid + j] = ARMATURE_SCALE;
                physical[n_rigid + 3 + j] = VISCOUS_SCALE;
                physical[n_rigid + 6 + j] = COULOMB_SCALE;
            }
        }
        let scale = match p.scaling {
            Scaling::Physical => physical,
            // |nominal|, falling back to the physical magnitude where the nominal entry is
            // zero (there the relative parameter would be undefined).
            Scaling::Nominal => SVector::from_fn(|i, _| {
                if nominal[i].abs() > 1e-12 {
                    nominal[i].abs()
                } else {
                    physical[i]
                }
            }),
        };
        Ok(Layout {
            rigid: p.rigid,
            actuator: p.actuator,
            scale,
            nominal,
            smoothing: config.friction.smoothing,
        })
    }

    pub fn n_rigid(&self) -> usize {
        Self::rigid_len(self.rigid)
    }

    /// Name of parameter `i`.
    pub fn name(&self, i: usize) -> &'static str {
        let n = self.n_rigid();
        if i < n {
            match self.rigid {
                RigidSet::Paper7 => LegModel::paper7_names()[i],
                RigidSet::Full10 => LegModel::full10_names()[i],
            }
        } else {
            ACTUATOR_NAMES[i - n]
        }
    }

    /// Index of each body's mass.
    pub fn mass_indices(&self) -> [usize; 3] {
        match self.rigid {
            RigidSet::Paper7 => [3, 10, 17],
            RigidSet::Full10 => [0, 10, 20],
        }
    }

    fn scale_columns(&self, y: &mut SMatrix<f64, 3, L>) {
        self.scale_columns_from(y, 0);
    }

    /// Scales columns `first..L` only.
    fn scale_columns_from(&self, y: &mut SMatrix<f64, 3, L>, first: usize) {
        for c in first..L {
            let s = self.scale[c];
            for r in 0..3 {
                y[(r, c)] *= s;
            }
        }
    }

    /// A regressor in relative coordinates: the rigid bodies' columns from `rigid`, then,
    /// with the actuator parameters, joint j's armature, viscous and dry columns from
    /// `actuator(j)`.
    #[inline(always)]
    fn regressor(
        &self,
        rigid: impl FnOnce(RigidSet) -> Rigid,
        actuator: impl Fn(usize) -> [f64; 3],
    ) -> SMatrix<f64, 3, L> {
        let mut y = SMatrix::<f64, 3, L>::zeros();
        self.put_rigid(&mut y, rigid);
        if self.actuator {
            let n = self.n_rigid();
            for j in 0..3 {
                let [armature, viscous, dry] = actuator(j);
                y[(j, n + j)] = armature;
                y[(j, n + 3 + j)] = viscous;
                y[(j, n + 6 + j)] = dry;
            }
        }
        self.scale_columns(&mut y);
        y
    }

    /// Momentum regressor Phi_p(q, w) in relative coordinates: Phi_p theta = M(q) w.
    pub fn phi_p(&self, model: &LegModel, q: &Vec3, w: &Vec3) -> SMatrix<f64, 3, L> {
        self.regressor(
            |set| match set {
                RigidSet::Paper7 => Rigid::P7(model.phi_p_paper7(q, w)),
                RigidSet::Full10 => Rigid::F10(model.phi_p_full10(q, w)),
            },
            |j| [w[j], 0.0, 0.0],
        )
    }

    /// Phi_h(q, dq) in relative coordinates: Phi_h theta = dL/dq minus the friction torques
    /// (friction enters the momentum balance as a non-conservative force).
    pub fn phi_h(&self, model: &LegModel, q: &Vec3, dq: &Vec3) -> SMatrix<f64, 3, L> {
        self.regressor(
            |set| match set {
                RigidSet::Paper7 => Rigid::P7(model.phi_h_paper7(q, dq)),
                RigidSet::Full10 => Rigid::F10(model.phi_h_full10(q, dq)),
            },
            |j| [0.0, -dq[j], -smooth_sign(dq[j], self.smoothing)],
        )
    }

    /// Controller regressor Y_c(q, dq, v, a) in relative coordinates:
    /// Y_c theta = M a + C(q, dq) v + g (+ armature a + viscous v + dry sgn(v)).
    pub fn y_c(
        &self,
        model: &LegModel,
        q: &Vec3,
        dq: &Vec3,
        v: &Vec3,
        a: &Vec3,
    ) -> SMatrix<f64, 3, L> {
        self.regressor(
            |set| match set {
                RigidSet::Paper7 => Rigid::P7(model.y_c_paper7(q, dq, v, a)),
                RigidSet::Full10 => Rigid::F10(model.y_c_full10(q, dq, v, a)),
            },
            |j| [a[j], v[j], smooth_sign(v[j], self.smoothing)],
        )
    }

    /// Which entries of each regressor row (of Phi_p and Phi_h, and so of the filters'
    /// Psi_i) are non-zero at some state, from generic states (a deterministic sequence
    /// covering the joint space and both velocity signs).
    pub fn row_support(&self, model: &LegModel) -> RowSupport<L> {
        let mut tick = MomentumTick {
            phi_p_dq: SMatrix::zeros(),
            phi_h: SMatrix::zeros(),
            y_c: SMatrix::zeros(),
        };
        let mut used = [[false; L]; 3];
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut unit = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..SUPPORT_SAMPLES {
            let q = Vec3::new(
                -0.8 + 1.6 * unit(),
                -1.0 + 4.0 * unit(),
                -2.6 + 1.8 * unit(),
            );
            let dq = Vec3::from_fn(|_, _| 10.0 * (unit() - 0.5));
            let v = Vec3::from_fn(|_, _| 10.0 * (unit() - 0.5));
            let acc = Vec3::from_fn(|_, _| 50.0 * (unit() - 0.5));
            self.tick_into(model, &q, &dq, &v, &acc, &mut tick);
            for (r, row) in used.iter_mut().enumerate() {
                for (c, u) in row.iter_mut().enumerate() {
                    *u |= tick.phi_p_dq[(r, c)] != 0.0 || tick.phi_h[(r, c)] != 0.0;
                }
            }
        }
        RowSupport::from_mask(&used)
    }

    /// The regressors of one tick from one kinematics pass, written into `t`: Phi_p(q, dq),
    /// Phi_h(q, dq), Y_c(q, dq, v, a), all in relative coordinates with actuator columns.
    /// (The proposed law needs Y_c - lambda Phi_p(q, s), which is Y_c with `a - lambda s`.)
    pub fn tick_into(
        &self,
        model: &LegModel,
        q: &Vec3,
        dq: &Vec3,
        v: &Vec3,
        a: &Vec3,
        t: &mut MomentumTick<L>,
    ) {
        // The rigid-body columns are turned, copied and scaled in one pass.
        macro_rules! fill {
            ($n:expr, $r:expr) => {{
                let r = $r;
                for (dst, src) in [
                    (&mut t.phi_p_dq, &r.phi_p_dq),
                    (&mut t.phi_h, &r.phi_h),
                    (&mut t.y_c, &r.y_c),
                ] {
                    for c in 0..$n {
                        let k = self.scale[c];
                        for row in 0..3 {
                            dst[(row, c)] = src[(c, row)] * k;
                        }
                    }
                }
            }};
        }
        match self.rigid {
            RigidSet::Paper7 => fill!(
                leg_dynamics::N_PAPER7,
                model.momentum_tick_paper7_transposed(q, dq, v, a)
            ),
            RigidSet::Full10 => fill!(
                leg_dynamics::N_FULL10,
                model.momentum_tick_full10_transposed(q, dq, v, a)
            ),
        }
        if self.actuator {
            let n = self.n_rigid();
            for m in [&mut t.phi_p_dq, &mut t.phi_h, &mut t.y_c] {
                m.columns_mut(n, L - n).fill(0.0);
            }
            for j in 0..3 {
                t.phi_p_dq[(j, n + j)] = dq[j];
                t.phi_h[(j, n + 3 + j)] = -dq[j];
                t.phi_h[(j, n + 6 + j)] = -smooth_sign(dq[j], self.smoothing);
                t.y_c[(j, n + j)] = a[j];
                t.y_c[(j, n + 3 + j)] = v[j];
                t.y_c[(j, n + 6 + j)] = smooth_sign(v[j], self.smoothing);
            }
            for m in [&mut t.phi_p_dq, &mut t.phi_h, &mut t.y_c] {
                self.scale_columns_from(m, n);
            }
        }
    }

    /// Torque regressor Phi(q, dq, ddq) = Y_c(q, dq, dq, ddq) in relative coordinates.
    pub fn torque(&self, model: &LegModel, q: &Vec3, dq: &Vec3, ddq: &Vec3) -> SMatrix<f64, 3, L> {
        self.y_c(model, q, dq, dq, ddq)
    }

    fn put_rigid(&self, y: &mut SMatrix<f64, 3, L>, eval: impl FnOnce(RigidSet) -> Rigid) {
        match eval(self.rigid) {
            Rigid::P7(r) => y
                .fixed_view_mut::<3, { leg_dynamics::N_PAPER7 }>(0, 0)
                .copy_from(&r),
            Rigid::F10(r) => y
                .fixed_view_mut::<3, { leg_dynamics::N_FULL10 }>(0, 0)
                .copy_from(&r),
        }
    }

    /// Relative parameters of a physical vector.
    pub fn to_relative(&self, theta: &SVector<f64, L>) -> SVector<f64, L> {
        theta.component_div(&self.scale)
    }

    /// Physical parameters of a relative vector.
    pub fn to_physical(&self, rho: &SVector<f64, L>) -> SVector<f64, L> {
        rho.component_mul(&self.scale)
    }

    /// The physical parameter vector of a model in this layout (actuator entries given).
    pub fn physical_of(
        &self,
        model: &LegModel,
        armature: &[f64; 3],
        viscous: &[f64; 3],
        coulomb: &[f64; 3],
    ) -> SVector<f64, L> {
        stacked_params(
            self.rigid,
            self.actuator,
            model,
            [armature, viscous, coulomb],
        )
    }

    /// Lower bounds of the physically meaningful entries (masses, diagonal inertias,
    /// actuator parameters), in relative units; -inf elsewhere.
    pub fn physical_lower_bounds(&self) -> SVector<f64, L> {
        let mut lo = SVector::<f64, L>::repeat(f64::NEG_INFINITY);
        let per_body = self.n_rigid() / 3;
        for body in 0..3 {
            let (mass, diag): (usize, &[usize]) = match self.rigid {
                RigidSet::Paper7 => (3, &[4, 5, 6]),
                RigidSet::Full10 => (0, &[4, 6, 9]),
            };
            let base = body * per_body;
            // A body keeps at least 5 % of its nominal mass.
            lo[base + mass] = 0.05 * self.nominal[base + mass] / self.scale[base + mass];
            for &d in diag {
                lo[base + d] = 0.0;
            }
        }
        if self.actuator {
            for i in self.n_rigid()..L {
                lo[i] = 0.0;
            }
        }
        lo
    }
}

// A transient stack value: the size difference does not matter.
#[allow(clippy::large_enum_variant)]
enum Rigid {
    P7(Regressor<{ leg_dynamics::N_PAPER7 }>),
    F10(Regressor<{ leg_dynamics::N_FULL10 }>),
}
