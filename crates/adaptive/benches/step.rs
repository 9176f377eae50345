//! One controller step, regressors and filter bank included.

use adaptive::{ControlInput, Controller, ControllerConfig};
use criterion::{Criterion, criterion_group, criterion_main};
use leg_dynamics::{Leg, LegModel, Vec3};
use std::hint::black_box;

fn bench_config(c: &mut Criterion, name: &str, config: ControllerConfig) {
    let nominal = LegModel::a1_nominal(Leg::FR);
    let mut ctrl = Controller::new(&config, &nominal).expect("valid preset");
    let q = Vec3::new(-0.1, 0.7, -1.5);
    ctrl.reset(&q, &Vec3::zeros());
    // Inputs along a smooth path, synthesised before timing so the benchmark measures the
    // step, not sin and cos.
    let inputs: Vec<ControlInput> = (0..1000)
        .map(|k| {
            let t = k as f64 * 1e-3;
            ControlInput {
                q: q + Vec3::new(0.01 * t.sin(), 0.02 * t.cos(), 0.01),
                dq: Vec3::new(0.3 * t.cos(), -0.2, 0.5 * t.sin()),
                q_d: q,
                dq_d: Vec3::new(0.1, 0.2, -0.1),
                ddq_d: Vec3::new(1.0, -2.0, 0.5),
                applied_tau: Vec3::new(0.5, 2.0, -1.0),
            }
        })
        .collect();
    let mut path = inputs.iter().cycle();
    c.bench_function(name, |b| {
        b.iter(|| {
            let input = path.next().expect("cycle never ends");
            // std's black_box, not criterion's (which re-reads the output byte by byte).
            black_box(ctrl.step(black_box(input)).expect("finite"));
        })
    });
}

fn steps(c: &mut Criterion) {
    let mut paper = ControllerConfig::paper();
    // The benchmark measures the law itself; sigma_min is a separate periodic diagnostic.
    paper.diagnostics.sigma_min_every = 0;
    bench_config(
        c,
        "proposed step, paper preset (r = 8, 21 parameters, explicit)",
        paper,
    );
    let mut tuned = ControllerConfig::tuned();
    tuned.diagnostics.sigma_min_every = 0;
    bench_config(
        c,
        "proposed step, tuned preset (r = 16, 39 parameters, semi-implicit)",
        tuned,
    );
    let mut sigma = ControllerConfig::tuned();
    sigma.diagnostics.sigma_min_every = 1;
    bench_config(
        c,
        "proposed step, tuned preset with sigma_min every tick",
        sigma,
    );
}

criterion_group!(benches, steps);
criterion_main!(benches);
