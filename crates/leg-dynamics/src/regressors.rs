//! Regressors linear in the inertial parameters: energy, momentum, Phi_h, the controller's Y_c
//! and the torque regressor.
//!
//! Every regressor entry is a sum of terms `coef * Q(u, w)` for body-frame motion vectors `u`,
//! `w` of body i, where `Q(u, w)` is the parameter gradient of `u^T I_i w` (I_i the spatial
//! inertia). The same term generators therefore evaluate either a regressor (`Q`) or, with the
//! model's parameters contracted in, the physical quantity (`u^T I_i w`).
//!
//! With `S_ij` the axis of joint j in frame i and `X_lk = S_il x S_ik` (l < k), the derivative of
//! the body twist `V_i(w) = sum_j S_ij w_j` is `dV_i(w)/dq_k = sum_{l<k} w_l X_lk`. Then, row j:
//! - `Phi_p(q, w)`: `Q(V_i(w), S_ij)` (the gradient of K with respect to dq_j)
//! - `Phi_h(q, dq)`: `Q(V_i, dV_i/dq_j) - Q(G_i, S_ij)` (dL/dq_j; G_i gravity as an upward
//!   acceleration in frame i)
//! - `Y_c(q, dq, v, a)`: from `C v = 1/2 [Mdot v + d(M dq)/dq v - (d(M v)/dq)^T dq]`
//!   (Christoffel symbols), with M w = Phi_p(q, w) theta.

use crate::kinematics::{Kinematics, pair};
use crate::model::LegModel;
use crate::params::paper7_from_full10;
use crate::spatial::{SpatialInertia, Twist, q_form_full10, q_form_paper7};
use crate::{N_FULL10, N_PAPER7, Regressor, ThetaFull10, ThetaPaper7, Vec3};
use nalgebra::{SMatrix, SVector};
use std::marker::PhantomData;

/// Receives the terms `coef * Q(u, w)` of row `row` from body `body`.
pub(crate) trait Sink {
    fn add(&mut self, row: usize, body: usize, coef: f64, u: &Twist, w: &Twist);
}

/// One body's parameter gradient of `u^T I w` in a parameter set with `B` per body.
pub(crate) trait BodyForm<const B: usize> {
    fn q_form(u: &Twist, w: &Twist) -> [f64; B];
}

/// The paper's set (7 per body).
pub(crate) struct Paper7Form;
/// The full set (10 per body, Pinocchio's order).
pub(crate) struct Full10Form;

impl BodyForm<7> for Paper7Form {
    #[inline(always)]
    fn q_form(u: &Twist, w: &Twist) -> [f64; 7] {
        q_form_paper7(u, w)
    }
}

impl BodyForm<10> for Full10Form {
    #[inline(always)]
    fn q_form(u: &Twist, w: &Twist) -> [f64; 10] {
        q_form_full10(u, w)
    }
}

/// Accumulates terms into a regressor with `B` parameters per body. Kept transposed while
/// terms arrive (a term's `B` entries are then consecutive) and turned once at the end.
pub(crate) struct RegressorSink<const L: usize, const B: usize, F> {
    transposed: SMatrix<f64, L, 3>,
    form: PhantomData<F>,
}

impl<const L: usize, const B: usize, F: BodyForm<B>> RegressorSink<L, B, F> {
    #[inline(always)]
    fn new() -> Self {
        RegressorSink {
            transposed: SMatrix::zeros(),
            form: PhantomData,
        }
    }

    #[inline(always)]
    fn finish(self) -> Regressor<L> {
        self.transposed.transpose()
    }
}

impl<const L: usize, const B: usize, F: BodyForm<B>> Sink for RegressorSink<L, B, F> {
    #[inline(always)]
    fn add(&mut self, row: usize, body: usize, coef: f64, u: &Twist, w: &Twist) {
        let q = F::q_form(u, w);
        for (k, qk) in q.iter().enumerate() {
            self.transposed[(body * B + k, row)] += coef * qk;
        }
    }
}

/// Contracts terms with the model's inertias: evaluates the quantity itself.
pub(crate) struct ValueSink<'a> {
    pub inertia: &'a [SpatialInertia; 3],
    pub out: Vec3,
}

impl Sink for ValueSink<'_> {
    #[inline(always)]
    fn add(&mut self, row: usize, body: usize, coef: f64, u: &Twist, w: &Twist) {
        self.out[row] += coef * self.inertia[body].bilinear(u, w);
    }
}

/// `dV_i(w)/dq_j = sum_{l<j} w_l X_lj` (zero for j = 0).
#[inline(always)]
fn twist_derivative(kin: &Kinematics, i: usize, j: usize, w: &Vec3) -> Twist {
    let mut t = Twist::ZERO;
    for l in 0..j {
        t += kin.cross[i][pair(l, j)] * w[l];
    }
    t
}

/// `sum_k w_k dS_ij/dq_k = sum_{j<k<=i} w_k X_jk` (the rate of change of joint j's axis in
/// frame i along w).
#[inline(always)]
fn axis_rate(kin: &Kinematics, i: usize, j: usize, w: &Vec3) -> Twist {
    let mut t = Twist::ZERO;
    for k in (j + 1)..=i {
        t += kin.cross[i][pair(j, k)] * w[k];
    }
    t
}

/// Terms of `M(q) w` (Phi_p(q, w)).
#[inline(always)]
pub(crate) fn momentum_terms<S: Sink>(kin: &Kinematics, w: &Vec3, sink: &mut S) {
    for i in 0..3 {
        let vw = kin.twist(i, w);
        for j in 0..=i {
            sink.add(j, i, 1.0, &vw, &kin.s[i][j]);
        }
    }
}

/// Terms of `dL/dq` (Phi_h(q, dq)).
#[inline(always)]
pub(crate) fn lagrangian_gradient_terms<S: Sink>(kin: &Kinematics, dq: &Vec3, sink: &mut S) {
    for i in 0..3 {
        let v = kin.twist(i, dq);
        for j in 0..=i {
            sink.add(j, i, -1.0, &kin.gravity[i], &kin.s[i][j]);
            if j > 0 {
                let d = twist_derivative(kin, i, j, dq);
                sink.add(j, i, 1.0, &v, &d);
            }
        }
    }
}

/// Terms of `M a + C(q, dq) v + g` (Y_c); gravity only if `with_gravity`.
#[inline(always)]
pub(crate) fn controller_terms<S: Sink>(
    kin: &Kinematics,
    dq: &Vec3,
    v: &Vec3,
    a: &Vec3,
    with_gravity: bool,
    sink: &mut S,
) {
    for i in 0..3 {
        let vq = kin.twist(i, dq);
        let vv = kin.twist(i, v);
        // Everything paired with S_ij: M a, g and the symmetric half of Mdot v + d(M dq)/dq v
        // that comes from the twists' rates.
        let mut acc = kin.twist(i, a);
        if with_gravity {
            acc += kin.gravity[i];
        }
        for k in 1..=i {
            for l in 0..k {
                acc += kin.cross[i][pair(l, k)] * (0.5 * (dq[k] * v[l] + v[k] * dq[l]));
            }
        }
        for j in 0..=i {
            sink.add(j, i, 1.0, &acc, &kin.s[i][j]);
            if j < i {
                let s_rate_dq = axis_rate(kin, i, j, dq);
                let s_rate_v = axis_rate(kin, i, j, v);
                sink.add(j, i, 0.5, &vv, &s_rate_dq);
                sink.add(j, i, 0.5, &vq, &s_rate_v);
            }
            if j > 0 {
                let d_dq = twist_derivative(kin, i, j, dq);
                let d_v = twist_derivative(kin, i, j, v);
                sink.add(j, i, -0.5, &d_dq, &vv);
                sink.add(j, i, -0.5, &vq, &d_v);
            }
        }
    }
}

/// Terms of inverse dynamics `M ddq + C dq + g`: `controller_terms` with v = dq, where the
/// Christoffel halves pair up (fewer terms).
#[inline(always)]
pub(crate) fn torque_terms<S: Sink>(kin: &Kinematics, dq: &Vec3, ddq: &Vec3, sink: &mut S) {
    for i in 0..3 {
        let vq = kin.twist(i, dq);
        let mut acc = kin.twist(i, ddq) + kin.gravity[i];
        for k in 1..=i {
            for l in 0..k {
                acc += kin.cross[i][pair(l, k)] * (dq[k] * dq[l]);
            }
        }
        for j in 0..=i {
            sink.add(j, i, 1.0, &acc, &kin.s[i][j]);
            if j < i {
                let s_rate = axis_rate(kin, i, j, dq);
                sink.add(j, i, 1.0, &vq, &s_rate);
            }
            if j > 0 {
                let d = twist_derivative(kin, i, j, dq);
                sink.add(j, i, -1.0, &d, &vq);
            }
        }
    }
}

/// The four regressors of one control tick of the proposed controller, computed from one
/// kinematics pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRegressors<const L: usize> {
    /// Phi_p(q, dq): Phi_p theta = M dq = p (generalized momentum).
    pub phi_p_dq: Regressor<L>,
    /// Phi_p(q, s): Phi_p theta = M s.
    pub phi_p_s: Regressor<L>,
    /// Phi_h(q, dq): Phi_h theta = dL/dq.
    pub phi_h: Regressor<L>,
    /// Y_c(q, dq, v, a): Y_c theta = M a + C(q, dq) v + g.
    pub y_c: Regressor<L>,
}

/// What one tick of a momentum-based law needs when it folds `-lambda M s` into Y_c's
/// acceleration argument (`Y_c(q, dq, v, a) - lambda Phi_p(q, s) = Y_c(q, dq, v, a - lambda s)`,
/// since both are linear in the acceleration): one regressor fewer than [`TickRegressors`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MomentumTick<const L: usize> {
    /// Phi_p(q, dq): Phi_p theta = M dq = p.
    pub phi_p_dq: Regressor<L>,
    /// Phi_h(q, dq): Phi_h theta = dL/dq.
    pub phi_h: Regressor<L>,
    /// Y_c(q, dq, v, a).
    pub y_c: Regressor<L>,
}

/// [`MomentumTick`] with each regressor transposed (L x 3, a row of the regressor
/// contiguous): how the regressors are accumulated, for callers that re-lay or scale the
/// columns anyway and can fold the transpose into that pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MomentumTickTransposed<const L: usize> {
    pub phi_p_dq: SMatrix<f64, L, 3>,
    pub phi_h: SMatrix<f64, L, 3>,
    pub y_c: SMatrix<f64, L, 3>,
}

/// Phi_p(q, dq), Phi_h(q, dq) and Y_c(q, dq, v, a), transposed, from one kinematics pass.
#[inline(always)]
fn momentum_tick_terms<const L: usize, const B: usize, F: BodyForm<B>>(
    kin: &Kinematics,
    dq: &Vec3,
    v: &Vec3,
    a: &Vec3,
) -> MomentumTickTransposed<L> {
    let mut p_dq = RegressorSink::<L, B, F>::new();
    momentum_terms(kin, dq, &mut p_dq);
    let mut h = RegressorSink::<L, B, F>::new();
    lagrangian_gradient_terms(kin, dq, &mut h);
    let mut y = RegressorSink::<L, B, F>::new();
    controller_terms(kin, dq, v, a, true, &mut y);
    MomentumTickTransposed {
        phi_p_dq: p_dq.transposed,
        phi_h: h.transposed,
        y_c: y.transposed,
    }
}

macro_rules! regressor_set {
    ($l:expr, $b:expr, $form:ty, $phi_p:ident, $phi_h:ident, $y_c:ident, $torque:ident,
     $tick:ident, $mtick:ident, $mtick_t:ident, $set:literal) => {
        #[doc = concat!("Momentum regressor Phi_p(q, w) in the ", $set, " set: `Phi_p theta = M(q) w` for any w.")]
        pub fn $phi_p(&self, q: &Vec3, w: &Vec3) -> Regressor<$l> {
            let kin = Kinematics::new(self, q);
            let mut sink = RegressorSink::<$l, $b, $form>::new();
            momentum_terms(&kin, w, &mut sink);
            sink.finish()
        }

        #[doc = concat!("Phi_h(q, dq) in the ", $set, " set: `Phi_h theta = dL/dq`, so `pdot = Phi_h theta + u`.")]
        pub fn $phi_h(&self, q: &Vec3, dq: &Vec3) -> Regressor<$l> {
            let kin = Kinematics::new(self, q);
            let mut sink = RegressorSink::<$l, $b, $form>::new();
            lagrangian_gradient_terms(&kin, dq, &mut sink);
            sink.finish()
        }

        #[doc = concat!("Controller regressor Y_c(q, dq, v, a) in the ", $set, " set: `Y_c theta = M a + C(q, dq) v + g` with C from Christoffel symbols.")]
        pub fn $y_c(&self, q: &Vec3, dq: &Vec3, v: &Vec3, a: &Vec3) -> Regressor<$l> {
            let kin = Kinematics::new(self, q);
            let mut sink = RegressorSink::<$l, $b, $form>::new();
            controller_terms(&kin, dq, v, a, true, &mut sink);
            sink.finish()
        }

        #[doc = concat!("Torque regressor in the ", $set, " set: `Y theta = inverse dynamics(q, dq, ddq)` (= Y_c(q, dq, dq, ddq)).")]
        pub fn $torque(&self, q: &Vec3, dq: &Vec3, ddq: &Vec3) -> Regressor<$l> {
            let kin = Kinematics::new(self, q);
            let mut sink = RegressorSink::<$l, $b, $form>::new();
            torque_terms(&kin, dq, ddq, &mut sink);
            sink.finish()
        }

        #[doc = concat!("The proposed controller's per-tick regressors in the ", $set, " set: Phi_p(q, dq), Phi_p(q, s), Phi_h(q, dq), Y_c(q, dq, v, a), sharing one kinematics pass.")]
        pub fn $tick(&self, q: &Vec3, dq: &Vec3, s: &Vec3, v: &Vec3, a: &Vec3) -> TickRegressors<$l> {
            let kin = Kinematics::new(self, q);
            let mut p_s = RegressorSink::<$l, $b, $form>::new();
            momentum_terms(&kin, s, &mut p_s);
            let m = momentum_tick_terms::<$l, $b, $form>(&kin, dq, v, a);
            TickRegressors {
                phi_p_dq: m.phi_p_dq.transpose(),
                phi_p_s: p_s.finish(),
                phi_h: m.phi_h.transpose(),
                y_c: m.y_c.transpose(),
            }
        }

        #[doc = concat!("Phi_p(q, dq), Phi_h(q, dq) and Y_c(q, dq, v, a) in the ", $set, " set from one kinematics pass ([`MomentumTick`]).")]
        pub fn $mtick(&self, q: &Vec3, dq: &Vec3, v: &Vec3, a: &Vec3) -> MomentumTick<$l> {
            let t = self.$mtick_t(q, dq, v, a);
            MomentumTick {
                phi_p_dq: t.phi_p_dq.transpose(),
                phi_h: t.phi_h.transpose(),
                y_c: t.y_c.transpose(),
            }
        }

        #[doc = concat!("[`Self::", stringify!($mtick), "`] with the regressors transposed ([`MomentumTickTransposed`]).")]
        pub fn $mtick_t(&self, q: &Vec3, dq: &Vec3, v: &Vec3, a: &Vec3) -> MomentumTickTransposed<$l> {
            momentum_tick_terms::<$l, $b, $form>(&Kinematics::new(self, q), dq, v, a)
        }
    };
}

impl LegModel {
    regressor_set!(
        N_PAPER7,
        7,
        Paper7Form,
        phi_p_paper7,
        phi_h_paper7,
        y_c_paper7,
        torque_regressor_paper7,
        tick_regressors_paper7,
        momentum_tick_paper7,
        momentum_tick_paper7_transposed,
        "paper's (7 per body)"
    );
    regressor_set!(
        N_FULL10,
        10,
        Full10Form,
        phi_p_full10,
        phi_h_full10,
        y_c_full10,
        torque_regressor_full10,
        tick_regressors_full10,
        momentum_tick_full10,
        momentum_tick_full10_transposed,
        "full (10 per body)"
    );

    /// Kinetic-energy regressor in the full set: `K = phi_k^T theta`.
    pub fn phi_k_full10(&self, q: &Vec3, dq: &Vec3) -> ThetaFull10 {
        let kin = Kinematics::new(self, q);
        let mut out = SVector::<f64, N_FULL10>::zeros();
        for i in 0..3 {
            let v = kin.twist(i, dq);
            for (k, x) in q_form_full10(&v, &v).into_iter().enumerate() {
                out[i * 10 + k] = 0.5 * x;
            }
        }
        out
    }

    /// Potential-energy regressor in the full set: `U = phi_u^T theta` (zero at the trunk
    /// frame's origin height).
    pub fn phi_u_full10(&self, q: &Vec3) -> ThetaFull10 {
        let poses = self.frame_poses(q);
        let g0 = Vec3::new(0.0, 0.0, self.gravity);
        let mut out = SVector::<f64, N_FULL10>::zeros();
        for i in 0..3 {
            let g_body = poses[i].rotation.tr_mul(&g0);
            out[i * 10] = g0.dot(&poses[i].translation);
            out[i * 10 + 1] = g_body.x;
            out[i * 10 + 2] = g_body.y;
            out[i * 10 + 3] = g_body.z;
        }
        out
    }

    /// Kinetic-energy regressor in the paper's set: `K = phi_k^T theta` (for the model with
    /// diagonal inertia about each origin).
    pub fn phi_k_paper7(&self, q: &Vec3, dq: &Vec3) -> ThetaPaper7 {
        paper7_from_full10(&self.phi_k_full10(q, dq))
    }

    /// Potential-energy regressor in the paper's set: `U = phi_u^T theta`.
    pub fn phi_u_paper7(&self, q: &Vec3) -> ThetaPaper7 {
        paper7_from_full10(&self.phi_u_full10(q))
    }
}
