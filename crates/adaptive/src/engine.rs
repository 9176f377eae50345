//! The control laws for a parameter vector of fixed size `L`: one step is allocation-free.

use leg_dynamics::{LegModel, Mat3, MomentumTick, Vec3};
use nalgebra::{SMatrix, SVector};

use crate::config::{
    ConfigError, ControllerConfig, FeedbackGain, GainRule, MAX_FILTER_ORDER, Mode, Update, invalid,
};
use crate::filters::MomentumFilters;
use crate::gram::Gram;
use crate::identifiable::{IdentifiableSubspace, identifiable_subspace};
use crate::layout::{Layout, smooth_sign};
use crate::monitor::SigmaMonitor;
use crate::reference::{Tracking, TrajectoryPoint};
use crate::{ControlError, ControlInput, ControlOutput, Diagnostics};

/// Number of generic states stacked to find the identifiable subspace.
const IDENTIFIABILITY_SAMPLES: usize = 400;

/// Gains and settings derived from a config (everything a switch may change).
#[derive(Debug, Clone)]
struct Law {
    mode: Mode,
    period: f64,
    lambda: f64,
    gamma_c: f64,
    gamma_p: f64,
    k: Mat3,
    update: Update,
    box_halfwidth: Option<f64>,
    physical: bool,
    ff_viscous: Vec3,
    ff_coulomb: Vec3,
    hold_kp: Vec3,
    hold_kd: Vec3,
    damping_kd: Vec3,
}

#[derive(Debug, Clone)]
pub(crate) struct Engine<const L: usize> {
    model: LegModel,
    layout: Layout<L>,
    law: Law,
    config: ControllerConfig,
    filters: MomentumFilters<L>,
    subspace: IdentifiableSubspace<L>,
    lower: SVector<f64, L>,
    upper: SVector<f64, L>,
    rho0: SVector<f64, L>,
    rho: SVector<f64, L>,
    /// The first step after a reset initialises the filters at its own sample.
    needs_init: bool,
    last_q: Vec3,
    last_dq: Vec3,
    q_hold: Vec3,
    last_tau: Vec3,
    ticks: u64,
    monitor: SigmaMonitor<L>,
    /// Gram matrix of the extended regressor (full, for the reference step).
    gram: SMatrix<f64, L, L>,
    /// The Gram matrix on the regressors' zero structure and the semi-implicit solve.
    fast: Gram<L>,
    /// This tick's regressors, written in place every step.
    tick: MomentumTick<L>,
}

impl Law {
    /// The semi-implicit composite update solves with the Gram matrix of the extended
    /// regressor.
    fn solves_with_gram(&self) -> bool {
        self.mode.adapts() && self.gamma_p > 0.0 && self.update == Update::SemiImplicit
    }
}

fn law_of(config: &ControllerConfig, model: &LegModel) -> Result<Law, ConfigError> {
    let g = &config.gains;
    let k = match &g.k {
        FeedbackGain::Diagonal(d) => Mat3::from_diagonal(&Vec3::from(*d)),
        FeedbackGain::Matrix(m) => Mat3::from_fn(|i, j| m[i][j]),
        FeedbackGain::Rule(GainRule::LambdaMeanInertia) => {
            // K = lambda * mean nominal M along the reference path (10 s at 100 Hz), with the
            // initial armature guess when actuator parameters are modelled.
            let n = 1000;
            let mut sum = Mat3::zeros();
            for i in 0..n {
                let p = config.reference.at(i as f64 * 0.01);
                sum += model.mass_matrix(&p.q);
            }
            let mut mean = sum / n as f64;
            if config.parameters.actuator {
                for j in 0..3 {
                    mean[(j, j)] += config.parameters.initial_armature[j];
                }
            }
            g.lambda * mean
        }
    };
    let (box_halfwidth, physical) = (config.bounds.relative_box, config.bounds.physical);
    Ok(Law {
        mode: config.mode,
        period: config.period,
        lambda: g.lambda,
        gamma_c: g.gamma_c,
        gamma_p: if config.mode == Mode::Conventional {
            0.0
        } else {
            g.gamma_p
        },
        k,
        update: config.update,
        box_halfwidth,
        physical,
        ff_viscous: Vec3::from(config.friction.viscous),
        ff_coulomb: Vec3::from(config.friction.coulomb),
        hold_kp: Vec3::from(config.hold.kp),
        hold_kd: Vec3::from(config.hold.kd),
        damping_kd: Vec3::from(config.damping_kd),
    })
}

/// One tick's prediction errors of the filter bank, as the update and the diagnostics use them.
struct Prediction<const L: usize> {
    /// sum_i Y_i^T e_i.
    grad_p: SVector<f64, L>,
    /// sum_i ||e_i||^2.
    err_sq: f64,
    /// sum_i ||y_i||^2.
    out_sq: f64,
}

#[inline]
fn check_input(input: &ControlInput) -> Result<(), ControlError> {
    check3(&input.q, "q")?;
    check3(&input.dq, "dq")?;
    check3(&input.q_d, "q_d")?;
    check3(&input.dq_d, "dq_d")?;
    check3(&input.ddq_d, "ddq_d")?;
    check3(&input.applied_tau, "applied_tau")
}

fn check3(v: &Vec3, what: &'static str) -> Result<(), ControlError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ControlError::NonFinite { what })
    }
}

impl<const L: usize> Engine<L> {
    pub(crate) fn new(config: &ControllerConfig, nominal: &LegModel) -> Result<Self, ConfigError> {
        config.validate()?;
        let layout = Layout::<L>::new(config, nominal)?;
        let law = law_of(config, nominal)?;
        let support = layout.row_support(nominal);
        let filters = MomentumFilters::with_support(&config.filters, config.period, support)?;
        let subspace = identifiable_subspace(&layout, nominal, IDENTIFIABILITY_SAMPLES);
        let monitor = SigmaMonitor::new(
            &subspace.basis,
            subspace.rank,
            config.diagnostics.sigma_min_every,
        );
        let rho0 = layout.to_relative(&layout.nominal);
        let fast = Gram::new(filters.support());
        let (lower, upper) = bounds_of(&layout, &law, &rho0);
        if rho0.iter().zip(lower.iter()).any(|(r, l)| r < l) {
            return Err(invalid(
                "bounds.physical",
                "the nominal parameters violate the physical bounds",
            ));
        }
        Ok(Engine {
            model: nominal.clone(),
            layout,
            law,
            config: config.clone(),
            filters,
            subspace,
            lower,
            upper,
            rho0,
            rho: rho0,
            needs_init: true,
            last_q: Vec3::zeros(),
            last_dq: Vec3::zeros(),
            q_hold: Vec3::zeros(),
            last_tau: Vec3::zeros(),
            ticks: 0,
            monitor,
            gram: SMatrix::zeros(),
            fast,
            tick: MomentumTick {
                phi_p_dq: SMatrix::zeros(),
                phi_h: SMatrix::zeros(),
                y_c: SMatrix::zeros(),
            },
        })
    }

    pub(crate) fn config(&self) -> &ControllerConfig {
        &self.config
    }

    pub(crate) fn layout(&self) -> &Layout<L> {
        &self.layout
    }

    pub(crate) fn subspace(&self) -> &IdentifiableSubspace<L> {
        &self.subspace
    }

    pub(crate) fn rho(&self) -> &SVector<f64, L> {
        &self.rho
    }

    pub(crate) fn rho0(&self) -> &SVector<f64, L> {
        &self.rho0
    }

    pub(crate) fn set_rho(&mut self, rho: &SVector<f64, L>) {
        self.rho = rho.sup(&self.lower).inf(&self.upper);
    }

    pub(crate) fn reset(&mut self, q: &Vec3, dq: &Vec3) {
        self.last_q = *q;
        self.last_dq = *dq;
        self.q_hold = *q;
        self.last_tau = Vec3::zeros();
        self.needs_init = true;
    }

    /// The friction the feed-forward expects at velocity v (zero when friction is adapted).
    fn friction_model(&self, v: &Vec3) -> Vec3 {
        if self.layout.actuator {
            return Vec3::zeros();
        }
        Vec3::from_fn(|j, _| {
            self.law.ff_viscous[j] * v[j]
                + self.law.ff_coulomb[j] * smooth_sign(v[j], self.layout.smoothing)
        })
    }

    pub(crate) fn switch_to(&mut self, config: &ControllerConfig) -> Result<(), ConfigError> {
        config.validate()?;
        let (a, b) = (&self.config.parameters, &config.parameters);
        if a.rigid != b.rigid {
            return Err(ConfigError::Incompatible {
                key: "parameters.rigid",
                reason: format!("{:?} -> {:?}", a.rigid, b.rigid),
            });
        }
        if a.actuator != b.actuator {
            return Err(ConfigError::Incompatible {
                key: "parameters.actuator",
                reason: format!("{} -> {}", a.actuator, b.actuator),
            });
        }
        if a.scaling != b.scaling {
            return Err(ConfigError::Incompatible {
                key: "parameters.scaling",
                reason: format!("{:?} -> {:?}", a.scaling, b.scaling),
            });
        }
        let law = law_of(config, &self.model)?;
        let refilter = config.filters != self.config.filters || config.period != self.config.period;
        if refilter {
            let support = self.filters.support().clone();
            self.filters = MomentumFilters::with_support(&config.filters, config.period, support)?;
            // Re-initialised at the next sample.
            self.needs_init = true;
        }
        let (lower, upper) = bounds_of(&self.layout, &law, &self.rho0);
        if law.mode == Mode::Hold && self.law.mode != Mode::Hold {
            self.q_hold = self.last_q;
        }
        self.law = law;
        self.monitor.set_every(config.diagnostics.sigma_min_every);
        self.lower = lower;
        self.upper = upper;
        self.rho = self.rho.sup(&self.lower).inf(&self.upper);
        self.config = config.clone();
        Ok(())
    }

    pub(crate) fn step(&mut self, input: &ControlInput) -> Result<ControlOutput, ControlError> {
        self.step_impl(input, false)
    }

    /// The step computed the straightforward way: the Gram matrix of the extended regressor
    /// rebuilt from the dense regressors and solved with nalgebra's Cholesky. The fast path
    /// is checked against it.
    #[cfg(test)]
    pub(crate) fn step_reference(
        &mut self,
        input: &ControlInput,
    ) -> Result<ControlOutput, ControlError> {
        self.step_impl(input, true)
    }

    fn step_impl(
        &mut self,
        input: &ControlInput,
        reference: bool,
    ) -> Result<ControlOutput, ControlError> {
        check_input(input)?;
        let (q, dq) = (&input.q, &input.dq);
        let desired = TrajectoryPoint {
            q: input.q_d,
            dq: input.dq_d,
            ddq: input.ddq_d,
        };
        let tr = Tracking::new(q, dq, &desired, self.law.lambda);
        self.fill_regressors(q, dq, &tr);
        let psi_rho = self.advance_filters(&input.applied_tau, dq);
        let prediction = self.prediction(&psi_rho);
        let sigma_capture = self.monitor.wants_capture();
        let b_p = if self.law.solves_with_gram() || sigma_capture {
            self.build_gram(reference, sigma_capture)
        } else {
            SVector::zeros()
        };
        let tau = self.law_torque(q, dq, &tr);
        check3(&tau, "torque")?;
        if self.law.mode.adapts() {
            self.update_parameters(&tr, &prediction.grad_p, &b_p, reference)?;
        }
        // sigma_min of the extended regressor on the identifiable subspace: a bounded slice
        // of its computation every tick.
        self.monitor.tick();
        self.last_q = *q;
        self.last_dq = *dq;
        self.last_tau = tau;
        self.ticks += 1;
        let diagnostics = self.diagnostics(&tr, &prediction);
        Ok(ControlOutput { tau, diagnostics })
    }

    /// This tick's regressors, each mode's own, into `self.tick`.
    #[inline]
    fn fill_regressors(&mut self, q: &Vec3, dq: &Vec3, tr: &Tracking) {
        let (lay, model, tick) = (&self.layout, &self.model, &mut self.tick);
        match self.law.mode {
            // Y = Y_c - lambda Phi_p(q, s) = Y_c(q, dq, dq_s, ddq_s - lambda s).
            Mode::Proposed => {
                let a = tr.ddq_s - self.law.lambda * tr.s;
                lay.tick_into(model, q, dq, &tr.dq_s, &a, tick)
            }
            Mode::Conventional | Mode::Composite => {
                lay.tick_into(model, q, dq, &tr.dq_s, &tr.ddq_s, tick)
            }
            // Hold needs the gravity term only: Y_c(q, dq, 0, 0) theta = g(q).
            Mode::Hold | Mode::Damping => {
                let zero = Vec3::zeros();
                lay.tick_into(model, q, dq, &zero, &zero, tick)
            }
        }
    }

    /// Advances the momentum filter bank over the period that just ended (or starts it at
    /// this sample after a reset); returns Psi_i rho for every filter.
    #[inline]
    fn advance_filters(&mut self, applied_tau: &Vec3, dq: &Vec3) -> [Vec3; MAX_FILTER_ORDER] {
        let known = -self.friction_model(dq);
        let tick = &self.tick;
        if self.needs_init || !self.filters.is_initialized() {
            self.filters.reset(&tick.phi_p_dq, &tick.phi_h, &known);
            self.needs_init = false;
            self.filters.psi_times(&self.rho)
        } else {
            self.filters
                .advance(applied_tau, &tick.phi_p_dq, &tick.phi_h, &known, &self.rho)
        }
    }

    /// The filters' prediction errors: their gradient and the sizes the diagnostics report.
    #[inline]
    fn prediction(&self, psi_rho: &[Vec3; MAX_FILTER_ORDER]) -> Prediction<L> {
        let phi_p = &self.tick.phi_p_dq;
        // With Y_i = Psi_i + beta_i Phi_p: Y_i rho = Psi_i rho + beta_i (Phi_p rho), and
        // sum_i Y_i^T e_i = sum_i Psi_i^T e_i + Phi_p^T sum_i beta_i e_i, so Y_i itself is
        // only formed when the Gram matrix is needed.
        let phi_rho = phi_p * self.rho;
        let mut pred_err = [Vec3::zeros(); MAX_FILTER_ORDER];
        let mut beta_err = Vec3::zeros();
        let mut err_sq = 0.0;
        let mut out_sq = 0.0;
        for i in 0..self.filters.order() {
            let beta = self.filters.beta()[i];
            let out = self.filters.output(i);
            let e = psi_rho[i] + beta * phi_rho - out;
            err_sq += e.norm_squared();
            out_sq += out.norm_squared();
            beta_err += beta * e;
            pred_err[i] = e;
        }
        let grad_p = self.filters.psi_tr_times_sum(&pred_err) + phi_p.tr_mul(&beta_err);
        Prediction {
            grad_p,
            err_sq,
            out_sq,
        }
    }

    /// The Gram matrix of the extended regressor (in `self.fast`, or densely in `self.gram`
    /// for the reference step), handed to the sigma_min monitor when it asks; returns
    /// sum_i Y_i^T y_i.
    #[inline]
    fn build_gram(&mut self, reference: bool, sigma_capture: bool) -> SVector<f64, L> {
        if !reference {
            let b_p = self.fast.build(&self.filters);
            if sigma_capture {
                let fast = &self.fast;
                self.monitor.capture(|g| fast.copy_to(g));
            }
            return b_p;
        }
        let mut b_p = SVector::<f64, L>::zeros();
        self.gram.fill(0.0);
        for i in 0..self.filters.order() {
            let yi = self.filters.regressor(i, &self.tick.phi_p_dq);
            b_p += yi.tr_mul(&self.filters.output(i));
            self.gram += yi.tr_mul(&yi);
        }
        if sigma_capture {
            let gram = &self.gram;
            self.monitor.capture(|g| *g = *gram);
        }
        b_p
    }

    /// The control law's torque.
    #[inline]
    fn law_torque(&self, q: &Vec3, dq: &Vec3, tr: &Tracking) -> Vec3 {
        let (law, tick) = (&self.law, &self.tick);
        match law.mode {
            Mode::Damping => -law.damping_kd.component_mul(dq),
            Mode::Hold => {
                let gravity = tick.y_c * self.rho;
                law.hold_kp.component_mul(&(self.q_hold - q)) - law.hold_kd.component_mul(dq)
                    + gravity
            }
            Mode::Conventional | Mode::Composite => {
                tick.y_c * self.rho - law.k * tr.s + self.friction_model(&tr.dq_s)
            }
            // tick.y_c already holds Y_c - lambda Phi_p(q, s).
            Mode::Proposed => tick.y_c * self.rho + self.friction_model(&tr.dq_s),
        }
    }

    /// One step of the adaptation law, kept within the bounds.
    #[inline]
    fn update_parameters(
        &mut self,
        tr: &Tracking,
        grad_p: &SVector<f64, L>,
        b_p: &SVector<f64, L>,
        reference: bool,
    ) -> Result<(), ControlError> {
        let law = &self.law;
        let t = law.period;
        // The adapted regressor is the law's own: Y_c (conventional, composite) or
        // Y_c - lambda Phi_p(q, s) (proposed), both in tick.y_c.
        let grad_c = self.tick.y_c.tr_mul(&tr.s);
        let next = match law.update {
            Update::Explicit => self.rho - t * (law.gamma_c * grad_c + law.gamma_p * *grad_p),
            Update::SemiImplicit if law.gamma_p > 0.0 => {
                let rhs = self.rho + t * (-law.gamma_c * grad_c + law.gamma_p * *b_p);
                solve_semi_implicit(&mut self.fast, &self.gram, t * law.gamma_p, &rhs, reference)
                    .ok_or(ControlError::NonFinite {
                        what: "parameter update",
                    })?
            }
            Update::SemiImplicit => self.rho - (t * law.gamma_c) * grad_c,
        };
        if !next.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite {
                what: "parameter estimate",
            });
        }
        self.rho = next.sup(&self.lower).inf(&self.upper);
        Ok(())
    }

    #[inline]
    fn diagnostics(&self, tr: &Tracking, prediction: &Prediction<L>) -> Diagnostics {
        let lay = &self.layout;
        let masses = lay.mass_indices().map(|i| self.rho[i] * lay.scale[i]);
        let (sigma_min, sigma_min_age_ticks) = self.monitor.sigma_min();
        Diagnostics {
            mode: self.law.mode,
            s: tr.s,
            q_err: tr.q_err,
            prediction_error_norm: prediction.err_sq.sqrt(),
            prediction_norm: prediction.out_sq.sqrt(),
            sigma_min,
            sigma_min_age_ticks,
            masses,
            estimate_change_norm: (self.rho - self.rho0).norm(),
        }
    }

    /// The current physical estimates.
    pub(crate) fn theta(&self) -> SVector<f64, L> {
        self.layout.to_physical(&self.rho)
    }

    /// Lyapunov function of eq. 2.8 in relative coordinates for a known true vector:
    /// V = 1/2 (s^T M s + rho~^T rho~ / gamma_c), M from the true model.
    pub(crate) fn lyapunov(&self, m_true: &Mat3, s: &Vec3, rho_true: &SVector<f64, L>) -> f64 {
        let e = self.rho - rho_true;
        0.5 * ((s.transpose() * m_true * s)[0] + e.norm_squared() / self.law.gamma_c)
    }
}

/// Solves (I + gain G) x = rhs with this tick's Gram matrix G: `fast`'s, or the dense
/// `gram` with nalgebra's Cholesky for the reference step.
#[inline]
fn solve_semi_implicit<const L: usize>(
    fast: &mut Gram<L>,
    gram: &SMatrix<f64, L, L>,
    gain: f64,
    rhs: &SVector<f64, L>,
    reference: bool,
) -> Option<SVector<f64, L>> {
    if reference {
        let a = SMatrix::<f64, L, L>::identity() + gain * gram;
        a.cholesky().map(|ch| ch.solve(rhs))
    } else {
        fast.solve(gain, rhs)
    }
}

fn bounds_of<const L: usize>(
    layout: &Layout<L>,
    law: &Law,
    rho0: &SVector<f64, L>,
) -> (SVector<f64, L>, SVector<f64, L>) {
    let mut lower = SVector::<f64, L>::repeat(f64::NEG_INFINITY);
    let mut upper = SVector::<f64, L>::repeat(f64::INFINITY);
    if let Some(w) = law.box_halfwidth {
        lower = rho0.add_scalar(-w);
        upper = rho0.add_scalar(w);
    }
    if law.physical {
        lower = lower.sup(&layout.physical_lower_bounds());
    }
    (lower, upper)
}

#[cfg(test)]
mod equality;
