//! A counting global allocator (allocation-counter, this thread only) proves that
//! `Controller::step` allocates nothing.

use adaptive::{ControlInput, Controller, ControllerConfig, Mode};
use leg_dynamics::{Leg, LegModel, Vec3};

#[test]
fn step_does_not_allocate() {
    let nominal = LegModel::a1_nominal(Leg::FR);
    let mut configs = Vec::new();
    for base in [ControllerConfig::paper(), ControllerConfig::tuned()] {
        for mode in [
            Mode::Proposed,
            Mode::Conventional,
            Mode::Composite,
            Mode::Hold,
            Mode::Damping,
        ] {
            let mut c = base.clone();
            c.mode = mode;
            // sigma_min (the Jacobi sweeps) runs within the measured window too.
            c.diagnostics.sigma_min_every = 7;
            configs.push(c);
        }
    }
    let mut paper_full = ControllerConfig::paper();
    paper_full.parameters.rigid = adaptive::config::RigidSet::Full10;
    configs.push(paper_full);
    let mut switch_target = ControllerConfig::tuned();
    switch_target.mode = Mode::Hold;
    for config in configs {
        let mut ctrl = Controller::new(&config, &nominal).unwrap();
        let q = Vec3::new(-0.1, 0.8, -1.6);
        ctrl.reset(&q, &Vec3::zeros());
        let info = allocation_counter::measure(|| {
            for k in 0..200 {
                let t = k as f64 * 1e-3;
                let input = ControlInput {
                    q: q + Vec3::new(0.01 * t, -0.02 * t, 0.03 * t),
                    dq: Vec3::new(0.3, -0.2, 0.5),
                    q_d: q,
                    dq_d: Vec3::new(0.1, 0.2, -0.1),
                    ddq_d: Vec3::new(1.0, -2.0, 0.5),
                    applied_tau: Vec3::new(0.5, 2.0, -1.0),
                };
                ctrl.step(&input).unwrap();
            }
        });
        assert_eq!(
            (info.count_total, info.count_current),
            (0, 0),
            "{:?} {:?}: step allocated",
            config.mode,
            config.parameters.rigid
        );
    }
}
