//! The true leg: state, integration, actuator limits, hard stops and sensors.

use leg_dynamics::{JointExtras, Leg, LegModel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::motor::{MotorCommand, limit_torque};
use crate::truth::{IntegratorKind, Truth, TruthError};

pub type Vec3 = nalgebra::Vector3<f64>;

/// Ambient (and initial) motor temperature, deg C.
const AMBIENT_TEMPERATURE: f64 = 30.0;
/// Steady-state winding temperature rise per squared joint torque, deg C / (N m)^2
/// (continuous peak torque would heat a motor by about 22 deg C).
const TEMPERATURE_RISE_PER_TAU_SQ: f64 = 0.02;
/// Thermal time constant of a motor, s.
const THERMAL_TIME_CONSTANT: f64 = 120.0;

#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    #[error(transparent)]
    Truth(#[from] TruthError),
    #[error("cannot build the true leg model: {0}")]
    Model(String),
    #[error("initial joint position {found:?} is not finite")]
    InitialState { found: [f64; 3] },
    #[error("an emulated robot needs at least one simulated leg")]
    NoLeg,
}

/// What the robot reports for the leg's three motors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensors {
    /// Encoder position, rounded to the encoder resolution, rad.
    pub q: Vec3,
    /// The motor's velocity estimate: the joint velocity through the sensor's lag, with
    /// Gaussian noise, rad/s.
    pub dq: Vec3,
    /// The applied motor torque (at the last substep) with Gaussian noise, rounded toward
    /// zero to the wire's 1/256 N m, as tauEst arrives at the PC.
    pub tau_est: Vec3,
    /// Winding temperature per motor, deg C.
    pub temperature: [i8; 3],
}

/// The emulated true leg.
#[derive(Debug, Clone)]
pub struct Plant {
    model: LegModel,
    extras: JointExtras,
    truth: Truth,
    lower: Vec3,
    upper: Vec3,
    q: Vec3,
    dq: Vec3,
    applied: Vec3,
    temperature: Vec3,
    time: f64,
    rng: ChaCha8Rng,
    /// The motor's lagged velocity estimate, before noise.
    lagged_dq: Vec3,
    measured: Sensors,
}

impl Plant {
    /// The leg at rest at `q0`; `seed` drives the sensor noise.
    pub fn new(truth: &Truth, leg: Leg, q0: Vec3, seed: u64) -> Result<Plant, PlantError> {
        truth.validate("truth")?;
        if !q0.iter().all(|v| v.is_finite()) {
            return Err(PlantError::InitialState {
                found: [q0[0], q0[1], q0[2]],
            });
        }
        let model = truth.leg_model(leg).map_err(PlantError::Model)?;
        let limits = model.joint_limits();
        let lower = Vec3::new(limits[0].0, limits[1].0, limits[2].0);
        let upper = Vec3::new(limits[0].1, limits[1].1, limits[2].1);
        let extras = JointExtras {
            armature: Vec3::from(truth.armature),
            viscous: Vec3::from(truth.viscous),
            coulomb: Vec3::from(truth.coulomb),
            coulomb_smoothing: truth.coulomb_smoothing,
        };
        let mut plant = Plant {
            model,
            extras,
            truth: truth.clone(),
            lower,
            upper,
            q: q0,
            dq: Vec3::zeros(),
            applied: Vec3::zeros(),
            temperature: Vec3::repeat(AMBIENT_TEMPERATURE),
            time: 0.0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            lagged_dq: Vec3::zeros(),
            measured: Sensors {
                q: q0,
                dq: Vec3::zeros(),
                tau_est: Vec3::zeros(),
                temperature: [AMBIENT_TEMPERATURE as i8; 3],
            },
        };
        plant.measure(0.0);
        Ok(plant)
    }

    /// Advances by `period_s` in ceil(period / dt) equal substeps; the motor law, the
    /// actuator limits and the hard stops are evaluated at the start of every substep and
    /// held over it. A non-positive or non-finite period does nothing.
    pub fn step(&mut self, commands: &[MotorCommand; 3], period_s: f64) {
        if !(period_s.is_finite() && period_s > 0.0) {
            return;
        }
        let substeps = (period_s / self.truth.integrator.dt - 1e-9).ceil().max(1.0);
        let h = period_s / substeps;
        for _ in 0..substeps as usize {
            let motor = self.motor_torque(commands);
            let total = motor + self.hard_stop_torque();
            match self.truth.integrator.kind {
                IntegratorKind::SemiImplicitEuler => {
                    let ddq = self
                        .model
                        .forward_dynamics(&self.q, &self.dq, &total, &self.extras);
                    self.dq += h * ddq;
                    self.q += h * self.dq;
                }
                IntegratorKind::Rk4 => self.rk4_substep(&total, h),
            }
            self.applied = motor;
        }
        self.time += period_s;
        self.heat(period_s);
        self.measure(period_s);
    }

    fn motor_torque(&self, commands: &[MotorCommand; 3]) -> Vec3 {
        let motor = &self.truth.motor;
        Vec3::from_fn(|i, _| {
            let mut tau = commands[i].law(self.q[i], self.dq[i], motor.brake_damping);
            if !tau.is_finite() {
                // A driver fed NaN or infinite set points refuses to servo: brake.
                tau = MotorCommand::BRAKE.law(self.q[i], self.dq[i], motor.brake_damping);
            }
            limit_torque(tau, self.dq[i], motor)
        })
    }

    /// Penalty spring-damper beyond a joint limit; the damper acts only while the joint moves
    /// further in, so the stop does not hold the joint when it leaves.
    fn hard_stop_torque(&self) -> Vec3 {
        let stops = &self.truth.limits;
        if !stops.enabled {
            return Vec3::zeros();
        }
        Vec3::from_fn(|i, _| {
            let (q, dq) = (self.q[i], self.dq[i]);
            if q < self.lower[i] {
                stops.stiffness * (self.lower[i] - q) - stops.damping * dq.min(0.0)
            } else if q > self.upper[i] {
                stops.stiffness * (self.upper[i] - q) - stops.damping * dq.max(0.0)
            } else {
                0.0
            }
        })
    }

    fn rk4_substep(&mut self, tau: &Vec3, h: f64) {
        let f = |q: &Vec3, dq: &Vec3| self.model.forward_dynamics(q, dq, tau, &self.extras);
        let (q, dq) = (self.q, self.dq);
        let a1 = f(&q, &dq);
        let (q2, dq2) = (q + 0.5 * h * dq, dq + 0.5 * h * a1);
        let a2 = f(&q2, &dq2);
        let (q3, dq3) = (q + 0.5 * h * dq2, dq + 0.5 * h * a2);
        let a3 = f(&q3, &dq3);
        let (q4, dq4) = (q + h * dq3, dq + h * a3);
        let a4 = f(&q4, &dq4);
        self.q = q + h / 6.0 * (dq + 2.0 * dq2 + 2.0 * dq3 + dq4);
        self.dq = dq + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
    }

    /// First-order winding temperature driven by the squared torque.
    fn heat(&mut self, period_s: f64) {
        let blend = 1.0 - (-period_s / THERMAL_TIME_CONSTANT).exp();
        for i in 0..3 {
            let target =
                AMBIENT_TEMPERATURE + TEMPERATURE_RISE_PER_TAU_SQ * self.applied[i].powi(2);
            self.temperature[i] += blend * (target - self.temperature[i]);
        }
    }

    /// Samples the sensors at the end of a step of `period_s` (0: at construction).
    fn measure(&mut self, period_s: f64) {
        let sensors = &self.truth.sensors;
        let resolution = sensors.encoder_resolution;
        let q = if resolution > 0.0 {
            self.q.map(|v| (v / resolution).round() * resolution)
        } else {
            self.q
        };
        if sensors.velocity_lag > 0.0 {
            let blend = 1.0 - (-period_s / sensors.velocity_lag).exp();
            self.lagged_dq += blend * (self.dq - self.lagged_dq);
        } else {
            self.lagged_dq = self.dq;
        }
        // Always draw, velocity noise then torque noise, so the noise sequence does not
        // depend on the configured levels.
        let velocity_noise = Vec3::from_fn(|_, _| standard_normal(&mut self.rng));
        let torque_noise = Vec3::from_fn(|_, _| standard_normal(&mut self.rng));
        let dq = self.lagged_dq + sensors.velocity_noise_std * velocity_noise;
        let tau = self.applied + sensors.torque_noise_std * torque_noise;
        self.measured = Sensors {
            q,
            dq,
            tau_est: tau.map(|t| (t * 256.0).trunc() / 256.0),
            temperature: [0, 1, 2].map(|i| self.temperature[i].round().clamp(-128.0, 127.0) as i8),
        };
    }

    /// The last measurement (taken at the end of the last step).
    pub fn sensors(&self) -> Sensors {
        self.measured
    }

    /// Exact joint position and velocity.
    pub fn true_state(&self) -> (Vec3, Vec3) {
        (self.q, self.dq)
    }

    /// The motor torque applied during the last substep, after the limits, N m.
    pub fn applied_torque(&self) -> Vec3 {
        self.applied
    }

    /// Simulated time since construction, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn truth(&self) -> &Truth {
        &self.truth
    }

    /// The true rigid-body model (payload included).
    pub fn model(&self) -> &LegModel {
        &self.model
    }

    /// Joint limits (lower, upper) of the true leg, rad.
    pub fn joint_limits(&self) -> (Vec3, Vec3) {
        (self.lower, self.upper)
    }
}

/// Box-Muller transform: one standard normal sample.
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.r#gen::<f64>(); // (0, 1]: ln stays finite
    let u2: f64 = rng.r#gen::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
