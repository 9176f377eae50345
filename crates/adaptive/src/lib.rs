//! Adaptive control of one A1 leg: the momentum-enhanced composite adaptive controller of
//! Nedelchev et al. and the laws it is compared with, behind one interface.
//!
//! - [`reference`]: harmonic reference, critically damped reference model, tracking variables.
//! - [`spline`]: a C2 cubic spline through given points (CSV files, joint trajectories).
//! - [`filters`]: the momentum filter bank (Psi form, exact discretization).
//! - [`Controller`]: damping, PD hold, conventional (eq. 2.6-2.7), composite (eq. 2.12) and
//!   proposed (eq. 3.9-3.10) laws, relative parameters, bounded estimates, switching.
//!
//! Pure computation: no I/O, no clocks, no threads. [`Controller::new`] allocates; every
//! [`Controller::step`] works on fixed-size storage (the parameter count is a const generic,
//! one instantiation per parameterization).

pub mod config;
mod engine;
pub mod filters;
mod gram;
pub mod identifiable;
pub mod layout;
mod monitor;
mod point;
pub mod reference;
pub mod spline;
pub mod support;
mod wide;

pub use config::{ConfigError, ControllerConfig, Mode};
pub use identifiable::IdentifiableSubspace;
pub use layout::Layout;

use engine::Engine;
use leg_dynamics::{LegModel, Mat3, Vec3};
use nalgebra::DVector;

/// What the controller is given every tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInput {
    /// Measured joint position, rad.
    pub q: Vec3,
    /// Measured joint velocity, rad/s.
    pub dq: Vec3,
    /// Desired position, velocity, acceleration.
    pub q_d: Vec3,
    pub dq_d: Vec3,
    pub ddq_d: Vec3,
    /// The joint torque that really acted over the previous period (after safety limits and
    /// wire quantisation; the controller subtracts its own friction estimate), N m.
    pub applied_tau: Vec3,
}

/// Fixed-size per-tick diagnostics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostics {
    pub mode: Mode,
    /// Sliding variable s = dq~ + lambda q~.
    pub s: Vec3,
    /// q - q_d.
    pub q_err: Vec3,
    /// ||Y_e theta^ - y_e|| over the whole filter bank, N m s.
    pub prediction_error_norm: f64,
    /// ||y_e||, to put the prediction error in relation, N m s.
    pub prediction_norm: f64,
    /// Smallest singular value of the extended regressor (relative coordinates) on the
    /// identifiable subspace, from a capture at most every `diagnostics.sigma_min_every`
    /// ticks, computed a slice per tick (NaN before the first estimate).
    pub sigma_min: f64,
    /// Ticks since the capture `sigma_min` comes from.
    pub sigma_min_age_ticks: u32,
    /// Estimated body masses (hip, thigh, calf + foot), kg.
    pub masses: [f64; 3],
    /// ||rho^ - rho_nominal|| in relative coordinates.
    pub estimate_change_norm: f64,
}

/// The controller's output for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Joint torque to command (friction feed-forward included), N m.
    pub tau: Vec3,
    pub diagnostics: Diagnostics,
}

/// A step that cannot produce a torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ControlError {
    #[error("non-finite value in {what}: no torque computed")]
    NonFinite { what: &'static str },
}

#[derive(Debug, Clone)]
enum Instance {
    P21(Box<Engine<21>>),
    P30(Box<Engine<30>>),
    P39(Box<Engine<39>>),
}

macro_rules! each {
    ($self:expr, $e:ident => $body:expr) => {
        match $self {
            Instance::P21($e) => $body,
            Instance::P30($e) => $body,
            Instance::P39($e) => $body,
        }
    };
}

/// Builds one engine (141 KiB with 39 parameters) into a box allocated first. Not inlined:
/// inlined into [`Controller::new`], the three sizes' engines and their moves took one 594 KiB
/// stack frame, stack that the daemon's main thread (which builds controllers) then holds
/// locked for good.
#[inline(never)]
fn boxed_engine<const L: usize>(
    config: &ControllerConfig,
    nominal: &LegModel,
) -> Result<Box<Engine<L>>, ConfigError> {
    let boxed = Box::<Engine<L>>::new_uninit();
    Ok(Box::write(boxed, Engine::new(config, nominal)?))
}

/// One of the five control laws with its estimates and filter bank.
#[derive(Debug, Clone)]
pub struct Controller {
    inner: Instance,
}

impl Controller {
    /// Builds a controller starting from the nominal model's parameters. Call
    /// [`Controller::reset`] before the first step.
    pub fn new(config: &ControllerConfig, nominal: &LegModel) -> Result<Controller, ConfigError> {
        config.validate()?;
        let inner = match config.parameter_count() {
            21 => Instance::P21(boxed_engine(config, nominal)?),
            30 => Instance::P30(boxed_engine(config, nominal)?),
            39 => Instance::P39(boxed_engine(config, nominal)?),
            n => {
                return Err(config::invalid(
                    "parameters",
                    format!("{n} parameters is not a supported set"),
                ));
            }
        };
        Ok(Controller { inner })
    }

    /// Starts at the measured state: the filter bank is initialised at the first step's sample
    /// (Psi_i = -beta_i Phi_p, y_i = 0), the hold pose is q.
    pub fn reset(&mut self, q: &Vec3, dq: &Vec3) {
        each!(&mut self.inner, e => e.reset(q, dq))
    }

    /// One control period.
    pub fn step(&mut self, input: &ControlInput) -> Result<ControlOutput, ControlError> {
        each!(&mut self.inner, e => e.step(input))
    }

    /// Changes law or gains, keeping the estimates. The output is the new law's from the next
    /// step on: the control loop's command stage blends the commanded torque after a switch
    /// (`switching.*`), one blend in one place. The parameterization (rigid set, actuator
    /// parameters, scaling) must not change.
    pub fn switch_to(&mut self, config: &ControllerConfig) -> Result<(), ConfigError> {
        each!(&mut self.inner, e => e.switch_to(config))
    }

    pub fn config(&self) -> &ControllerConfig {
        each!(&self.inner, e => e.config())
    }

    pub fn mode(&self) -> Mode {
        self.config().mode
    }

    /// Number of adapted parameters.
    pub fn parameter_count(&self) -> usize {
        each!(&self.inner, e => e.rho().len())
    }

    /// The current estimates in relative coordinates (1 = nominal for nominal scaling).
    pub fn estimates(&self) -> &[f64] {
        each!(&self.inner, e => e.rho().as_slice())
    }

    /// Scale of each relative parameter: theta = scale * rho.
    pub fn scales(&self) -> &[f64] {
        each!(&self.inner, e => e.layout().scale.as_slice())
    }

    /// Name of parameter `i` (e.g. "thigh.m", "calf.coulomb").
    pub fn parameter_name(&self, i: usize) -> &'static str {
        each!(&self.inner, e => e.layout().name(i))
    }

    /// Estimate of parameter `i` in physical units.
    pub fn physical_estimate(&self, i: usize) -> f64 {
        each!(&self.inner, e => e.rho()[i] * e.layout().scale[i])
    }

    /// Physical estimates (allocates: not for the real-time loop).
    pub fn physical_estimates(&self) -> Vec<f64> {
        each!(&self.inner, e => e.theta().as_slice().to_vec())
    }

    /// The nominal relative parameters (where the estimates started).
    pub fn nominal_estimates(&self) -> &[f64] {
        each!(&self.inner, e => e.rho0().as_slice())
    }

    /// Overwrites the estimates (relative coordinates), clamped to the bounds; e.g. to
    /// resume from identified values. `rho` must have `parameter_count()` entries.
    pub fn set_estimates(&mut self, rho: &[f64]) -> Result<(), ConfigError> {
        if rho.len() != self.parameter_count() || !rho.iter().all(|v| v.is_finite()) {
            return Err(config::invalid(
                "estimates",
                format!(
                    "got {} values, expected {} finite values",
                    rho.len(),
                    self.parameter_count()
                ),
            ));
        }
        each!(&mut self.inner, e => {
            let v = nalgebra::SVector::from_column_slice(rho);
            e.set_rho(&v)
        });
        Ok(())
    }

    /// Relative parameter vector of a given model (and actuator values) in this
    /// controller's layout: the "truth" for evaluation (allocates).
    pub fn relative_of(
        &self,
        model: &LegModel,
        armature: &[f64; 3],
        viscous: &[f64; 3],
        coulomb: &[f64; 3],
    ) -> Vec<f64> {
        each!(&self.inner, e => {
            let th = e.layout().physical_of(model, armature, viscous, coulomb);
            e.layout().to_relative(&th).as_slice().to_vec()
        })
    }

    /// Orthogonal projector onto the identifiable subspace (relative coordinates) and its
    /// dimension (allocates).
    pub fn identifiable_projector(&self) -> (nalgebra::DMatrix<f64>, usize) {
        each!(&self.inner, e => {
            let p = &e.subspace().projector;
            (nalgebra::DMatrix::from_column_slice(p.nrows(), p.ncols(), p.as_slice()), e.subspace().rank)
        })
    }

    /// Scaled torque regressor Phi(q, dq, ddq) of this layout (allocates; for evaluation and
    /// identification).
    pub fn torque_regressor(
        &self,
        model: &LegModel,
        q: &Vec3,
        dq: &Vec3,
        ddq: &Vec3,
    ) -> nalgebra::DMatrix<f64> {
        each!(&self.inner, e => {
            let y = e.layout().torque(model, q, dq, ddq);
            nalgebra::DMatrix::from_column_slice(3, y.ncols(), y.as_slice())
        })
    }

    /// Lyapunov function of eq. 2.8 (relative coordinates) given the true inertia matrix and
    /// true relative parameters (for tests and offline evaluation).
    pub fn lyapunov(&self, m_true: &Mat3, s: &Vec3, rho_true: &[f64]) -> f64 {
        each!(&self.inner, e => {
            let v = nalgebra::SVector::from_column_slice(rho_true);
            e.lyapunov(m_true, s, &v)
        })
    }

    /// Relative error on the identifiable subspace: ||P (rho^ - rho*)|| / ||P rho*||
    /// (allocates).
    pub fn identifiable_error(&self, rho_true: &[f64]) -> f64 {
        let (p, _) = self.identifiable_projector();
        let est = DVector::from_column_slice(self.estimates());
        let truth = DVector::from_column_slice(rho_true);
        (&p * (est - &truth)).norm() / (&p * truth).norm()
    }
}
