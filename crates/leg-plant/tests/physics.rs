//! The plant against leg-dynamics, and the motor law's closed-loop behaviour.

use leg_dynamics::{JointExtras, LegModel};
use leg_plant::{IntegratorKind, Leg, MotorCommand, Plant, Truth, Vec3};

const PERIOD: f64 = 0.001;

/// Away from every joint limit, leg bent.
fn q0() -> Vec3 {
    Vec3::new(0.1, 0.7, -1.6)
}

/// The truth with sensor effects, friction and hard stops off, armature kept.
fn ideal_truth(kind: IntegratorKind, dt: f64) -> Truth {
    let mut t = Truth::a1_2022();
    t.viscous = [0.0; 3];
    t.coulomb = [0.0; 3];
    t.limits.enabled = false;
    t.sensors.encoder_resolution = 0.0;
    t.sensors.velocity_noise_std = 0.0;
    t.sensors.velocity_lag = 0.0;
    t.sensors.torque_noise_std = 0.0;
    t.integrator.kind = kind;
    t.integrator.dt = dt;
    t
}

fn extras(t: &Truth) -> JointExtras {
    JointExtras {
        armature: Vec3::from(t.armature),
        viscous: Vec3::from(t.viscous),
        coulomb: Vec3::from(t.coulomb),
        coulomb_smoothing: t.coulomb_smoothing,
    }
}

fn torque_commands(tau: Vec3) -> [MotorCommand; 3] {
    [0, 1, 2].map(|i| MotorCommand::torque(tau[i]))
}

/// A torque profile that varies in time, within the torque limit.
fn tau_at(k: usize) -> Vec3 {
    let t = k as f64 * PERIOD;
    Vec3::new(
        0.5 * (7.0 * t).sin(),
        1.5 + 2.0 * (5.0 * t).cos(),
        -0.5 + (11.0 * t).sin(),
    )
}

#[test]
fn open_loop_matches_an_independent_rk4_integration_of_leg_dynamics() {
    let dt = 1e-5;
    let truth = ideal_truth(IntegratorKind::SemiImplicitEuler, dt);
    let mut plant = Plant::new(&truth, Leg::FR, q0(), 1).unwrap();
    let model = LegModel::a1_true_2022(Leg::FR);
    let ex = extras(&truth);
    let (mut q, mut dq) = (q0(), Vec3::zeros());
    let steps = 300;
    let sub = (PERIOD / dt).round() as usize;
    // Around the gravity torque of the start pose, so the leg swings rather than flips over.
    let tau_at = |k| model.gravity(&q0()) + 0.3 * tau_at(k);
    for k in 0..steps {
        let tau = tau_at(k);
        plant.step(&torque_commands(tau), PERIOD);
        let h = PERIOD / sub as f64;
        for _ in 0..sub {
            let f = |q: &Vec3, dq: &Vec3| model.forward_dynamics(q, dq, &tau, &ex);
            let a1 = f(&q, &dq);
            let (q2, v2) = (q + 0.5 * h * dq, dq + 0.5 * h * a1);
            let a2 = f(&q2, &v2);
            let (q3, v3) = (q + 0.5 * h * v2, dq + 0.5 * h * a2);
            let a3 = f(&q3, &v3);
            let (q4, v4) = (q + h * v3, dq + h * a3);
            let a4 = f(&q4, &v4);
            q += h / 6.0 * (dq + 2.0 * v2 + 2.0 * v3 + v4);
            dq += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        }
    }
    let (pq, pdq) = plant.true_state();
    // The leg really moved (the comparison is not between two resting legs) ...
    assert!((q - q0()).norm() > 0.1, "moved only {}", (q - q0()).norm());
    // ... and first-order semi-implicit Euler at 10 us stays close to RK4.
    assert!((pq - q).norm() < 1e-4, "q {pq} vs {q}");
    assert!((pdq - dq).norm() < 1e-3, "dq {pdq} vs {dq}");
    assert_eq!(plant.applied_torque(), tau_at(steps - 1));
    assert!((plant.time() - steps as f64 * PERIOD).abs() < 1e-12);
}

#[test]
fn open_loop_equals_the_same_integrator_step_by_step() {
    for kind in [IntegratorKind::SemiImplicitEuler, IntegratorKind::Rk4] {
        let truth = ideal_truth(kind, 0.00025);
        let mut plant = Plant::new(&truth, Leg::RL, q0(), 3).unwrap();
        let model = LegModel::a1_true_2022(Leg::RL);
        let ex = extras(&truth);
        let (mut q, mut dq) = (q0(), Vec3::zeros());
        let h = PERIOD / 4.0;
        for k in 0..200 {
            let tau = tau_at(k);
            plant.step(&torque_commands(tau), PERIOD);
            for _ in 0..4 {
                let f = |q: &Vec3, dq: &Vec3| model.forward_dynamics(q, dq, &tau, &ex);
                match kind {
                    IntegratorKind::SemiImplicitEuler => {
                        dq += h * f(&q, &dq);
                        q += h * dq;
                    }
                    IntegratorKind::Rk4 => {
                        let a1 = f(&q, &dq);
                        let (q2, v2) = (q + 0.5 * h * dq, dq + 0.5 * h * a1);
                        let a2 = f(&q2, &v2);
                        let (q3, v3) = (q + 0.5 * h * v2, dq + 0.5 * h * a2);
                        let a3 = f(&q3, &v3);
                        let (q4, v4) = (q + h * v3, dq + h * a3);
                        let a4 = f(&q4, &v4);
                        q += h / 6.0 * (dq + 2.0 * v2 + 2.0 * v3 + v4);
                        dq += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
                    }
                }
            }
            assert_eq!(plant.true_state(), (q, dq), "{kind:?} step {k}");
        }
    }
}

#[test]
fn torque_step_accelerates_as_the_mass_matrix_says_and_is_clamped() {
    let truth = ideal_truth(IntegratorKind::SemiImplicitEuler, 0.00025);
    let model = LegModel::a1_true_2022(Leg::FR);
    let m =
        model.mass_matrix(&q0()) + nalgebra::Matrix3::from_diagonal(&Vec3::from(truth.armature));
    let g = model.gravity(&q0());
    // Gravity compensated, plus a 1 N m step on the calf.
    let step = Vec3::new(0.0, 0.0, 1.0);
    let mut plant = Plant::new(&truth, Leg::FR, q0(), 0).unwrap();
    let commands = torque_commands(g + step);
    let t = 0.005;
    for _ in 0..5 {
        plant.step(&commands, PERIOD);
    }
    let (_, dq) = plant.true_state();
    let expected = m.try_inverse().unwrap() * step * t;
    assert!(dq[2] > 0.0, "calf accelerates along the torque");
    assert!(
        (dq - expected).norm() < 0.05 * expected.norm(),
        "dq {dq} vs M^-1 step t {expected}"
    );

    // Beyond the peak torque the applied torque is the limit.
    let mut plant = Plant::new(&truth, Leg::FR, q0(), 0).unwrap();
    plant.step(&torque_commands(Vec3::new(100.0, -100.0, 10.0)), PERIOD);
    assert_eq!(plant.applied_torque(), Vec3::new(33.5, -33.5, 10.0));
}

#[test]
fn pd_hold_converges_with_the_gravity_sag_g_over_kp() {
    let mut truth = Truth::a1_2022();
    truth.coulomb = [0.0; 3]; // dry friction would leave a dead band around the equilibrium
    truth.sensors.torque_noise_std = 0.0; // tauEst compared with gravity below
    let (kp, kd) = (60.0, 2.0);
    let target = Vec3::new(0.0, 0.9, -1.8);
    let commands = [0, 1, 2].map(|i| MotorCommand::servo(target[i], 0.0, kp, kd, 0.0));
    let mut plant = Plant::new(&truth, Leg::FR, q0(), 9).unwrap();
    for _ in 0..3000 {
        plant.step(&commands, PERIOD);
    }
    let (q, dq) = plant.true_state();
    assert!(dq.norm() < 1e-6, "still moving: {dq}");
    let g = LegModel::a1_true_2022(Leg::FR).gravity(&q);
    let sag = target - q;
    assert!(
        sag.norm() > 0.01,
        "gravity should make the leg sag, sag {sag}"
    );
    for i in 0..3 {
        assert!(
            (sag[i] - g[i] / kp).abs() < 1e-6,
            "joint {i}: sag {} vs g/Kp {}",
            sag[i],
            g[i] / kp
        );
    }
    // The reported torque is the motor's, holding gravity.
    let s = plant.sensors();
    assert!(
        (s.tau_est - g).norm() < 0.01,
        "tau_est {} vs g {g}",
        s.tau_est
    );
}

#[test]
fn pd_hold_with_full_truth_lands_within_the_friction_band() {
    let truth = Truth::a1_2022();
    let (kp, kd) = (60.0, 2.0);
    let target = Vec3::new(-0.2, 1.0, -1.4);
    let commands = [0, 1, 2].map(|i| MotorCommand::servo(target[i], 0.0, kp, kd, 0.0));
    let mut plant = Plant::new(&truth, Leg::FL, q0(), 9).unwrap();
    for _ in 0..3000 {
        plant.step(&commands, PERIOD);
    }
    let (q, _) = plant.true_state();
    let g = LegModel::a1_true_2022(Leg::FL).gravity(&q);
    for i in 0..3 {
        let residual = (target[i] - q[i]) - g[i] / kp;
        assert!(
            residual.abs() <= truth.coulomb[i] / kp + 1e-4,
            "joint {i}: residual {residual}"
        );
    }
}

#[test]
fn hard_stop_holds_the_joint_near_its_limit() {
    let truth = Truth::a1_2022();
    let mut plant = Plant::new(&truth, Leg::FR, q0(), 0).unwrap();
    let (_, upper) = plant.joint_limits();
    let g = LegModel::a1_true_2022(Leg::FR).gravity(&q0());
    // Push the calf up into its upper limit (-0.916) with 5 N m beyond gravity.
    let commands = torque_commands(Vec3::new(g[0], g[1], 5.0));
    for _ in 0..2000 {
        plant.step(&commands, PERIOD);
    }
    let (q, dq) = plant.true_state();
    let penetration = q[2] - upper[2];
    assert!(penetration > 0.0, "the stop is a spring: some penetration");
    assert!(penetration < 0.01, "penetration {penetration} rad");
    assert!(dq[2].abs() < 1e-3, "calf at rest on the stop, dq {}", dq[2]);
}

#[test]
fn the_motor_cannot_drive_past_the_velocity_limit() {
    let mut truth = Truth::a1_2022();
    truth.limits.enabled = false;
    let mut plant = Plant::new(&truth, Leg::FR, q0(), 0).unwrap();
    let mut fastest: f64 = 0.0;
    for _ in 0..300 {
        plant.step(&torque_commands(Vec3::new(33.5, 0.0, 0.0)), PERIOD);
        let dq = plant.true_state().1[0];
        fastest = fastest.max(dq.abs());
        // Gravity may carry the joint past the limit, but the motor never pushes it there
        // (a substep's change of speed is well below 0.2 rad/s).
        if dq.abs() > 21.2 {
            assert!(
                plant.applied_torque()[0] * dq <= 0.0,
                "driving at {dq} rad/s"
            );
        }
    }
    assert!(
        fastest > 20.5,
        "full torque should reach the limit, got {fastest}"
    );
}

#[test]
fn brake_mode_damps_the_motion() {
    let truth = Truth::a1_2022();
    let mut plant = Plant::new(&truth, Leg::FR, Vec3::new(0.0, 0.0, -1.6), 0).unwrap();
    // Spin the hip up, then brake.
    for _ in 0..50 {
        plant.step(&torque_commands(Vec3::new(5.0, 0.0, 0.0)), PERIOD);
    }
    let spinning = plant.true_state().1[0];
    assert!(spinning > 3.0, "{spinning}");
    plant.step(&[MotorCommand::BRAKE; 3], PERIOD);
    let dq = plant.true_state().1;
    // The brake torque is evaluated at the start of the last substep, a quarter period ago.
    let applied = plant.applied_torque();
    assert!(applied[0] < 0.0);
    assert!(
        (applied[0] + truth.motor.brake_damping * dq[0]).abs() < 0.03 * applied[0].abs(),
        "applied {applied} dq {dq}"
    );
    for _ in 0..500 {
        plant.step(&[MotorCommand::BRAKE; 3], PERIOD);
    }
    assert!(plant.true_state().1[0].abs() < 0.5 * spinning);
}

/// Runs 200 periods of the open-loop torque profile: (sensors, true state, applied torque).
fn sensed_run(truth: &Truth, seed: u64) -> Vec<(leg_plant::Sensors, (Vec3, Vec3), Vec3)> {
    let mut plant = Plant::new(truth, Leg::FR, q0(), seed).unwrap();
    (0..200)
        .map(|k| {
            plant.step(&torque_commands(tau_at(k)), PERIOD);
            (plant.sensors(), plant.true_state(), plant.applied_torque())
        })
        .collect()
}

fn std_of(values: &[f64]) -> f64 {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt()
}

#[test]
fn sensors_quantize_q_add_seeded_noise_and_round_tau_to_the_wire() {
    let mut truth = Truth::a1_2022();
    truth.sensors.velocity_lag = 0.0;
    let a = sensed_run(&truth, 5);
    assert_eq!(a, sensed_run(&truth, 5), "same seed, same run");
    let b = sensed_run(&truth, 6);
    assert_eq!(a[199].1, b[199].1, "the noise does not touch the physics");
    assert_ne!(a[199].0.dq, b[199].0.dq, "the noise depends on the seed");
    let res = truth.sensors.encoder_resolution;
    let (mut velocity_noise, mut torque_noise) = (Vec::new(), Vec::new());
    for (s, (q, dq), applied) in &a {
        for i in 0..3 {
            assert!((s.q[i] - q[i]).abs() <= 0.5 * res + 1e-15);
            let steps = s.q[i] / res;
            assert!((steps - steps.round()).abs() < 1e-6);
            velocity_noise.push(s.dq[i] - dq[i]);
            let wire = s.tau_est[i] * 256.0;
            assert_eq!(wire, wire.trunc());
            torque_noise.push(s.tau_est[i] - applied[i]);
        }
        assert!(s.temperature.iter().all(|&t| (30..=40).contains(&t)));
    }
    for (what, noise, expected) in [
        (
            "velocity",
            &velocity_noise,
            truth.sensors.velocity_noise_std,
        ),
        ("torque", &torque_noise, truth.sensors.torque_noise_std),
    ] {
        let std = std_of(noise);
        assert!(
            (std - expected).abs() < 0.15 * expected,
            "{what} noise std {std}"
        );
    }
}

#[test]
fn the_reported_velocity_lags_the_joint_by_the_sensor_time_constant() {
    let mut truth = Truth::a1_2022();
    truth.sensors.velocity_noise_std = 0.0;
    let lag = truth.sensors.velocity_lag;
    assert!(lag > 0.0);
    let run = sensed_run(&truth, 1);
    let blend = 1.0 - (-PERIOD / lag).exp();
    let mut expected = Vec3::zeros();
    let mut largest_gap: f64 = 0.0;
    for (s, (_, dq), _) in &run {
        expected += blend * (dq - expected);
        assert!((s.dq - expected).norm() < 1e-12, "{} vs {expected}", s.dq);
        largest_gap = largest_gap.max((s.dq - dq).norm());
    }
    assert!(largest_gap > 1e-3, "the lag shows: {largest_gap}");
    // The same noise sequence whatever the levels: the ideal run's physics is the same.
    truth.sensors.velocity_noise_std = 0.3;
    assert_eq!(sensed_run(&truth, 1)[199].1, run[199].1);
}

#[test]
fn nan_commands_brake_instead_of_poisoning_the_state() {
    let truth = Truth::a1_2022();
    let mut plant = Plant::new(&truth, Leg::FR, q0(), 0).unwrap();
    let nan = MotorCommand::servo(f64::NAN, 0.0, 20.0, 1.0, 0.0);
    for _ in 0..100 {
        plant.step(&[nan; 3], PERIOD);
    }
    let (q, dq) = plant.true_state();
    assert!(q.iter().chain(dq.iter()).all(|v| v.is_finite()));
}

#[test]
fn plant_from_the_repository_truth_file_loads_its_urdf() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/truth/a1-2022.toml"
    );
    let truth = Truth::from_path(path).unwrap();
    let from_file = Plant::new(&truth, Leg::FR, q0(), 0).unwrap();
    let builtin = Plant::new(&Truth::a1_2022(), Leg::FR, q0(), 0).unwrap();
    assert_eq!(from_file.model(), builtin.model());
}

#[test]
fn missing_urdf_is_a_clear_error() {
    let mut truth = Truth::a1_2022();
    truth.rigid_body = leg_plant::RigidBody::Urdf("/nonexistent/leg.urdf".into());
    let err = Plant::new(&truth, Leg::FR, q0(), 0).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/leg.urdf"), "{err}");
}
