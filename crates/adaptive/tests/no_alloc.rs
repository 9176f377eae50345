//! A counting global allocator proves that `Controller::step` allocates nothing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use adaptive::{ControlInput, Controller, ControllerConfig, Mode};
use leg_dynamics::{Leg, LegModel, Vec3};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
        let before = ALLOCATIONS.load(Ordering::SeqCst);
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
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        assert_eq!(
            after - before,
            0,
            "{:?} {:?}: step allocated",
            config.mode,
            config.parameters.rigid
        );
    }
}
