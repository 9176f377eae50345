//! The emulated "true" A1 leg, shared by the UDP emulator (mock-motor) and the offline
//! experiment: rigid-body dynamics of the true leg (from leg-dynamics), armature, viscous and
//! dry friction, hard stops at the joint limits, the A1 motor law with its torque and speed
//! limits, and the robot's sensors (quantized encoder, noisy velocity, torque estimate,
//! temperature). Deterministic for a seed. No networking, no clocks, no threads.
//!
//! Models, per [`Plant::step`] of one command period:
//! - the period is split into ceil(period / `integrator.dt`) equal substeps (4 at 1 ms with
//!   the default 0.25 ms); at the start of each substep the motor law is evaluated (the
//!   driver's fast inner loop) and held over it;
//! - mode 0x0A: `tau = tau_ff + Kp (q_des - q) + Kd (dq_des - dq)`, the Kp term off when
//!   |q_des| >= PosStopF (2.146e9), the Kd term off when |dq_des| >= VelStopF (16000);
//!   mode 0x00 (and any other mode): the brake, `tau = -brake_damping * dq` (shorted
//!   windings); a non-finite law result also brakes;
//! - limits: clamped to +-`torque_limit`; torque that would drive the joint faster fades
//!   linearly to zero over the last 1 rad/s below `velocity_limit` (braking torque always
//!   available, gravity can still carry the joint past it);
//! - hard stops beyond the URDF joint limits: `stiffness * penetration`, plus `damping * dq`
//!   only while moving further in;
//! - rigid body + armature + viscous and tanh-smoothed dry friction: leg-dynamics'
//!   `forward_dynamics` with the truth's `JointExtras`, integrated by semi-implicit Euler or RK4;
//! - sensors, sampled at the end of the step: q rounded to `encoder_resolution`; dq the
//!   motor's own estimate, the joint velocity through a first-order lag (`velocity_lag`) plus
//!   seeded Gaussian noise (`velocity_noise_std`); tauEst = the last substep's motor torque
//!   plus seeded Gaussian noise (`torque_noise_std`) truncated to the wire's 1/256 N m;
//!   winding temperature from a first-order thermal model (30 deg C ambient, +0.02 deg C per
//!   (N m)^2, 120 s time constant).
//!
//! [`EmulatedRobot`] puts the plant behind the robot's low-level records (commands in, states
//! out), as the UDP emulator and the in-process link of the control loop both run it;
//! [`PlantLink`] (feature `loop-link`) is that link, the control loop's `RobotLink`.
//!
//! [`MotorCommand::wire_rounded`] applies the command's wire quantization for in-process users.

#[cfg(feature = "loop-link")]
mod link;
mod motor;
mod plant;
mod robot;
mod truth;

pub use leg_dynamics::Leg;
#[cfg(feature = "loop-link")]
pub use link::PlantLink;
pub use motor::{MODE_BRAKE, MODE_SERVO, MotorCommand, POS_STOP_F, VEL_STOP_F};
pub use plant::{Plant, PlantError, Sensors, Vec3};
pub use robot::{EmulatedRobot, STANDING_POSE};
pub use truth::{
    HardStops, Integrator, IntegratorKind, MotorTruth, RigidBody, SensorTruth, Truth, TruthError,
};
