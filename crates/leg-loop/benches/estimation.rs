//! One leg's velocity estimate per state: the Kalman filter (the default) and the low-pass.

use criterion::{Criterion, criterion_group, criterion_main};
use leg_loop::estimation::{EstimationParams, LegEstimator};
use leg_loop::names::VelocityEstimator;
use std::hint::black_box;

fn bench_estimator(c: &mut Criterion, name: &str, velocity: VelocityEstimator) {
    let params = EstimationParams {
        velocity,
        ..EstimationParams::default()
    };
    // States along a smooth path, synthesised before timing.
    let states: Vec<([f64; 3], [f64; 3])> = (0..1000)
        .map(|k| {
            let t = k as f64 * 1e-3;
            ([t.sin(), 0.7 + t.cos(), -1.5], [t.cos(), -t.sin(), 0.0])
        })
        .collect();
    let mut est = LegEstimator::default();
    let mut k: u64 = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            let (q, dq) = &states[(k % 1000) as usize];
            // A steadily advancing robot clock (1 ms per state), never a restart.
            est.update(black_box(q), black_box(dq), k as f64 * 1e-3, &params);
            k += 1;
            black_box(est.velocity());
        })
    });
}

fn estimators(c: &mut Criterion) {
    bench_estimator(
        c,
        "velocity estimate, kalman, one leg",
        VelocityEstimator::Kalman,
    );
    bench_estimator(
        c,
        "velocity estimate, lowpass, one leg",
        VelocityEstimator::LowPass,
    );
}

criterion_group!(benches, estimators);
criterion_main!(benches);
