//! The emulated "true" A1 leg, shared by the UDP emulator (mock-motor) and the offline
//! experiment: rigid-body dynamics of the true leg (from leg-dynamics), armature, viscous and
//! dry friction, hard stops at the joint limits, the A1 motor law with its torque and speed
//! limits, and the robot's sensors (quantized encoder, noisy velocity, torque estimate,
//! temperature). Deterministic for a seed. No networking, no clocks, no threads.

mod motor;
mod plant;
mod truth;

pub use leg_dynamics::Leg;
pub use motor::{MODE_BRAKE, MODE_SERVO, MotorCommand, POS_STOP_F, VEL_STOP_F};
pub use plant::{Plant, PlantError, Sensors, Vec3};
pub use truth::{
    HardStops, Integrator, IntegratorKind, MotorTruth, RigidBody, SensorTruth, Truth, TruthError,
};
