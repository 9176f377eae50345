//! Physics alone: one 1 ms step of the true leg under a PD command (4 substeps of forward
//! dynamics, motor law, limits, sensors). Simulated seconds per wall second = 1 ms / time.

use criterion::{Criterion, criterion_group, criterion_main};
use leg_plant::{Leg, MotorCommand, Plant, Truth, Vec3};
use std::hint::black_box;

fn step_1ms(c: &mut Criterion) {
    let truth = Truth::a1_2022();
    let mut plant = match Plant::new(&truth, Leg::FR, Vec3::new(0.0, 0.8, -1.5), 1) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    let mut k = 0u64;
    c.bench_function("plant_step_1ms_pd", |b| {
        b.iter(|| {
            // A moving set point keeps the leg in motion (friction, limits all active).
            let phase = (k % 2000) as f64 * 1e-3 * std::f64::consts::TAU;
            k += 1;
            let target = Vec3::new(0.2 * phase.sin(), 0.8 + 0.4 * phase.cos(), -1.5);
            let cmd = [0, 1, 2].map(|i| MotorCommand::servo(target[i], 0.0, 40.0, 1.0, 0.0));
            plant.step(black_box(&cmd), 1e-3);
            black_box(plant.sensors())
        })
    });
}

criterion_group!(benches, step_1ms);
criterion_main!(benches);
