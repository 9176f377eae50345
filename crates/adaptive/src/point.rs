//! What a reference gives the laws at one instant.

use nalgebra::Vector3;

/// Position, velocity and acceleration of a trajectory at one instant (per joint).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryPoint {
    pub q: Vector3<f64>,
    pub dq: Vector3<f64>,
    pub ddq: Vector3<f64>,
}
