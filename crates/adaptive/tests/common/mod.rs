//! A rigid-body leg integrated with RK4 under a held torque: the exact-model plant of the
//! tests (no friction, no sensor effects).

#![allow(dead_code)]

use adaptive::reference::{HarmonicReference, ReferenceModel};
use adaptive::{ControlInput, Controller};
use leg_dynamics::{JointExtras, LegModel, Vec3};

pub struct RigidPlant {
    pub model: LegModel,
    pub extras: JointExtras,
    pub q: Vec3,
    pub dq: Vec3,
}

impl RigidPlant {
    pub fn new(model: LegModel, q: Vec3) -> Self {
        RigidPlant {
            model,
            extras: JointExtras::NONE,
            q,
            dq: Vec3::zeros(),
        }
    }

    /// Advances by `period` in `substeps` RK4 steps with `tau` held.
    pub fn step(&mut self, tau: &Vec3, period: f64, substeps: usize) {
        let h = period / substeps as f64;
        for _ in 0..substeps {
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
    }
}

/// Initial pose at rest, away from the reference's start.
pub fn start_pose() -> Vec3 {
    Vec3::new(0.0, 0.9, -1.8)
}

/// Runs `controller` in closed loop on `plant` for `ticks` periods; `each` sees every tick's
/// input, output and the plant before it is advanced.
pub fn closed_loop(
    controller: &mut Controller,
    plant: &mut RigidPlant,
    ticks: usize,
    substeps: usize,
    mut each: impl FnMut(usize, &ControlInput, &adaptive::ControlOutput, &RigidPlant, &Controller),
) {
    let period = controller.config().period;
    let reference = HarmonicReference::paper();
    let mut model = ReferenceModel::new(8.0, period);
    model.reset(&plant.q, &plant.dq, &reference.at(0.0));
    controller.reset(&plant.q, &plant.dq);
    let mut applied = Vec3::zeros();
    for k in 0..ticks {
        let d = model.desired(&reference.at(k as f64 * period));
        let input = ControlInput {
            q: plant.q,
            dq: plant.dq,
            q_d: d.q,
            dq_d: d.dq,
            ddq_d: d.ddq,
            applied_tau: applied,
        };
        let out = controller.step(&input).expect("finite closed loop");
        each(k, &input, &out, plant, controller);
        plant.step(&out.tau, period, substeps);
        applied = out.tau;
        model.advance();
    }
}
