//! Speed of the per-tick computations. Compare with Pinocchio's C++ core:
//! `crates/leg-dynamics/benches/pinocchio-cpp/run.sh`.

use criterion::{Bencher, Criterion, criterion_group, criterion_main};
use leg_dynamics::{JointExtras, Leg, LegModel, Vec3};
use std::hint::black_box;

/// Runs `f` once per iteration and keeps its result with std's black_box: criterion 0.5 reads
/// a routine's return value back byte by byte with volatile loads, which for a 3 x 30
/// regressor costs as much as computing it.
fn measure<T>(b: &mut Bencher, mut f: impl FnMut() -> T) {
    b.iter(|| {
        black_box(f());
    });
}

fn bench(c: &mut Criterion) {
    let model = LegModel::a1_nominal(Leg::FR);
    let q = Vec3::new(0.1, 0.8, -1.5);
    let dq = Vec3::new(0.7, -1.3, 2.1);
    let ddq = Vec3::new(3.0, -2.0, 5.0);
    let s = Vec3::new(0.05, -0.02, 0.03);
    let tau = Vec3::new(1.0, -2.0, 3.0);
    let extras = JointExtras {
        armature: Vec3::from_element(0.01),
        viscous: Vec3::from_element(0.05),
        coulomb: Vec3::from_element(0.2),
        coulomb_smoothing: 0.01,
    };
    c.bench_function("inverse_dynamics", |b| {
        measure(b, || {
            model.inverse_dynamics(black_box(&q), black_box(&dq), black_box(&ddq))
        })
    });
    c.bench_function("mass_matrix", |b| {
        measure(b, || model.mass_matrix(black_box(&q)))
    });
    c.bench_function("forward_dynamics", |b| {
        measure(b, || {
            model.forward_dynamics(
                black_box(&q),
                black_box(&dq),
                black_box(&tau),
                &JointExtras::NONE,
            )
        })
    });
    c.bench_function("forward_dynamics_with_extras", |b| {
        measure(b, || {
            model.forward_dynamics(black_box(&q), black_box(&dq), black_box(&tau), &extras)
        })
    });
    c.bench_function("torque_regressor_full10", |b| {
        measure(b, || {
            model.torque_regressor_full10(black_box(&q), black_box(&dq), black_box(&ddq))
        })
    });
    c.bench_function("torque_regressor_paper7", |b| {
        measure(b, || {
            model.torque_regressor_paper7(black_box(&q), black_box(&dq), black_box(&ddq))
        })
    });
    c.bench_function("phi_k_full10", |b| {
        measure(b, || model.phi_k_full10(black_box(&q), black_box(&dq)))
    });
    c.bench_function("phi_u_full10", |b| {
        measure(b, || model.phi_u_full10(black_box(&q)))
    });
    c.bench_function("tick_regressors_paper7", |b| {
        measure(b, || {
            model.tick_regressors_paper7(
                black_box(&q),
                black_box(&dq),
                black_box(&s),
                black_box(&dq),
                black_box(&ddq),
            )
        })
    });
    c.bench_function("tick_regressors_full10", |b| {
        measure(b, || {
            model.tick_regressors_full10(
                black_box(&q),
                black_box(&dq),
                black_box(&s),
                black_box(&dq),
                black_box(&ddq),
            )
        })
    });
    c.bench_function("coriolis_matrix", |b| {
        measure(b, || model.coriolis_matrix(black_box(&q), black_box(&dq)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
