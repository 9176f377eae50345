//! Compares the model with Pinocchio 4.1.0 reference values committed in
//! `oracle/pinocchio_reference.json` (written by `oracle/pinocchio_oracle.py`). Runs without
//! Python. Tolerance: 1e-9 relative to the largest entry of each reference quantity.

use leg_dynamics::{JointExtras, Leg, LegModel, Mat3, ThetaFull10, Vec3, paper7_from_full10};
use serde_json::Value;

const REFERENCE: &str = include_str!("../oracle/pinocchio_reference.json");
const REL_TOL: f64 = 1e-9;

fn numbers(v: &Value) -> Vec<f64> {
    match v {
        Value::Number(n) => vec![n.as_f64().expect("reference numbers are f64")],
        Value::Array(a) => a.iter().flat_map(numbers).collect(),
        other => panic!("expected numbers in the reference, found {other}"),
    }
}

fn vec3(v: &Value) -> Vec3 {
    Vec3::from_column_slice(&numbers(v))
}

/// Asserts `ours` (row-major when a matrix) matches the reference within REL_TOL.
fn check(what: &str, ctx: &str, ours: &[f64], reference: &Value) {
    let r = numbers(reference);
    assert_eq!(
        ours.len(),
        r.len(),
        "{ctx}: {what} has {} entries, reference {}",
        ours.len(),
        r.len()
    );
    let scale = r.iter().fold(0.0_f64, |m, x| m.max(x.abs())).max(1e-300);
    for (k, (a, b)) in ours.iter().zip(&r).enumerate() {
        assert!(
            (a - b).abs() <= REL_TOL * scale,
            "{ctx}: {what}[{k}] = {a:e}, Pinocchio {b:e} (scale {scale:e})"
        );
    }
}

fn rows<const C: usize>(m: &nalgebra::SMatrix<f64, 3, C>) -> Vec<f64> {
    (0..3)
        .flat_map(|i| (0..C).map(move |j| m[(i, j)]))
        .collect()
}

fn model_for(urdf: &str, leg: Leg) -> LegModel {
    match urdf {
        "assets/urdf/a1_nominal.urdf" => LegModel::a1_nominal(leg),
        "assets/urdf/a1_2022.urdf" => LegModel::a1_true_2022(leg),
        // Unitree's own file carries the nominal numbers: Pinocchio's values for it must match
        // our nominal asset (loading that file in Rust is tested in `urdf_loading.rs`).
        "example-robot-data" => LegModel::a1_nominal(leg),
        other => panic!("unknown URDF source {other} in the reference"),
    }
}

#[test]
fn matches_pinocchio_at_reference_states() {
    let doc: Value = serde_json::from_str(REFERENCE).expect("reference JSON parses");
    assert_eq!(doc["pinocchio_version"], "4.1.0");
    let models = doc["models"].as_array().expect("models array");
    assert!(models.len() >= 6, "reference has {} models", models.len());
    let mut n_states = 0;
    for m in models {
        let urdf = m["urdf"].as_str().expect("urdf");
        let leg: Leg = m["leg"].as_str().expect("leg").parse().expect("leg name");
        let model = model_for(urdf, leg);
        let ctx0 = format!("{urdf} {leg}");
        assert_eq!(m["gravity"].as_f64(), Some(model.gravity_magnitude()));

        // Parameter mapping: our full set is Pinocchio's dynamic parameters, same order.
        let theta_pin = ThetaFull10::from_column_slice(&numbers(&m["params_full10"]));
        let theta = model.params_full10();
        check(
            "params_full10",
            &ctx0,
            theta.as_slice(),
            &m["params_full10"],
        );
        let limits = model.joint_limits();
        check(
            "lower limits",
            &ctx0,
            &limits.map(|l| l.0),
            &m["lower_limits"],
        );
        check(
            "upper limits",
            &ctx0,
            &limits.map(|l| l.1),
            &m["upper_limits"],
        );

        for (k, s) in m["states"].as_array().expect("states").iter().enumerate() {
            n_states += 1;
            let ctx = format!("{ctx0} state {k}");
            let (q, dq, ddq) = (vec3(&s["q"]), vec3(&s["dq"]), vec3(&s["ddq"]));
            let mm = model.mass_matrix(&q);
            check("M", &ctx, &rows(&mm), &s["mass_matrix"]);
            check("g", &ctx, model.gravity(&q).as_slice(), &s["gravity"]);
            let c: Mat3 = model.coriolis_matrix(&q, &dq);
            check("C", &ctx, &rows(&c), &s["coriolis_matrix"]);
            check("C dq", &ctx, (c * dq).as_slice(), &s["coriolis"]);
            check(
                "C dq (direct)",
                &ctx,
                model.coriolis_times(&q, &dq, &dq).as_slice(),
                &s["coriolis"],
            );
            let tau = model.inverse_dynamics(&q, &dq, &ddq);
            check(
                "inverse dynamics",
                &ctx,
                tau.as_slice(),
                &s["inverse_dynamics"],
            );
            let fd = model.forward_dynamics(&q, &dq, &Vec3::zeros(), &JointExtras::NONE);
            check(
                "forward dynamics",
                &ctx,
                fd.as_slice(),
                &s["forward_dynamics"],
            );
            check(
                "K",
                &ctx,
                &[model.kinetic_energy(&q, &dq)],
                &s["kinetic_energy"],
            );
            check(
                "U",
                &ctx,
                &[model.potential_energy(&q)],
                &s["potential_energy"],
            );
            check(
                "momentum",
                &ctx,
                model.momentum(&q, &dq).as_slice(),
                &s["momentum"],
            );
            check(
                "foot position",
                &ctx,
                model.foot_position(&q).as_slice(),
                &s["foot_position"],
            );
            check(
                "foot Jacobian",
                &ctx,
                &rows(&model.foot_jacobian(&q)),
                &s["foot_jacobian"],
            );

            // Regressors: ours equal Pinocchio's column by column, and with Pinocchio's
            // parameters they reproduce its torque.
            let y = model.torque_regressor_full10(&q, &dq, &ddq);
            check("torque regressor", &ctx, &rows(&y), &s["torque_regressor"]);
            check(
                "Y theta_pinocchio",
                &ctx,
                (y * theta_pin).as_slice(),
                &s["inverse_dynamics"],
            );
            let y_c = model.y_c_full10(&q, &dq, &dq, &ddq);
            check(
                "Y_c(q, dq, dq, ddq)",
                &ctx,
                &rows(&y_c),
                &s["torque_regressor"],
            );
            check(
                "phi_K",
                &ctx,
                model.phi_k_full10(&q, &dq).as_slice(),
                &s["kinetic_energy_regressor"],
            );
            check(
                "phi_U",
                &ctx,
                model.phi_u_full10(&q).as_slice(),
                &s["potential_energy_regressor"],
            );

            // The paper's regressor is Pinocchio's with the product-of-inertia columns dropped.
            let y7 = model.torque_regressor_paper7(&q, &dq, &ddq);
            let y_pin = numbers(&s["torque_regressor"]);
            let y_pin = nalgebra::SMatrix::<f64, 3, 30>::from_row_slice(&y_pin);
            let mut y7_pin = nalgebra::SMatrix::<f64, 3, 21>::zeros();
            for r in 0..3 {
                let row: nalgebra::SVector<f64, 30> = y_pin.row(r).transpose();
                y7_pin.set_row(r, &paper7_from_full10(&row).transpose());
            }
            let scale = y_pin.amax();
            assert!(
                (y7 - y7_pin).amax() <= REL_TOL * scale,
                "{ctx}: paper7 torque regressor differs from Pinocchio's columns by {:e}",
                (y7 - y7_pin).amax()
            );
        }
    }
    assert!(n_states >= 120, "only {n_states} reference states");
}
