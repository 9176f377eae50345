//! `a1leg model eval` and `a1leg model params` end to end, checked against Pinocchio's
//! committed reference values and the leg-dynamics library.

use serde_json::Value;
use std::process::{Command, Output};

mod common;
use common::repo_root;

fn a1leg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .args(args)
        .output()
        .expect("run a1leg")
}

fn ok_json(args: &[&str]) -> Value {
    let out = a1leg(args);
    assert!(
        out.status.success(),
        "a1leg {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("a1leg prints JSON")
}

fn fails_with(args: &[&str], needle: &str) {
    let out = a1leg(args);
    assert_eq!(out.status.code(), Some(2), "a1leg {args:?} should exit 2");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(needle),
        "a1leg {args:?}: stderr `{err}` lacks `{needle}`"
    );
}

fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Number(n) => vec![n.as_f64().unwrap()],
        Value::Array(a) => a.iter().flat_map(flat).collect(),
        other => panic!("expected numbers, found {other}"),
    }
}

fn assert_close(what: &str, ours: &Value, reference: &Value) {
    let (a, b) = (flat(ours), flat(reference));
    assert_eq!(a.len(), b.len(), "{what}: shape");
    let scale = b.iter().fold(1e-300_f64, |m, x| m.max(x.abs()));
    for (x, y) in a.iter().zip(&b) {
        assert!(
            (x - y).abs() <= 1e-9 * scale,
            "{what}: {a:?} vs reference {b:?}"
        );
    }
}

fn csv(v: &Value) -> String {
    flat(v)
        .iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(",")
}

#[test]
fn eval_matches_pinocchio_reference_for_every_leg() {
    let text = std::fs::read_to_string(
        repo_root().join("crates/leg-dynamics/oracle/pinocchio_reference.json"),
    )
    .expect("committed Pinocchio reference");
    let doc: Value = serde_json::from_str(&text).unwrap();
    let urdf = repo_root().join("assets/urdf/a1_nominal.urdf");
    let urdf = urdf.to_str().unwrap();
    let mut checked = 0;
    for m in doc["models"].as_array().unwrap() {
        if m["urdf"] != "assets/urdf/a1_nominal.urdf" {
            continue;
        }
        let leg = m["leg"].as_str().unwrap().to_lowercase();
        let s = &m["states"][3];
        let (q, dq, ddq) = (csv(&s["q"]), csv(&s["dq"]), csv(&s["ddq"]));
        let out = ok_json(&[
            "model", "eval", "--urdf", urdf, "--leg", &leg, "--q", &q, "--dq", &dq, "--ddq", &ddq,
        ]);
        for key in [
            "mass_matrix",
            "gravity",
            "coriolis",
            "inverse_dynamics",
            "forward_dynamics",
            "kinetic_energy",
            "potential_energy",
            "momentum",
            "foot_position",
        ] {
            assert_close(&format!("{leg} {key}"), &out[key], &s[key]);
        }
        assert_eq!(out["leg"], leg.to_uppercase());
        // The regressors come in the paper's set: 3 rows of 21.
        for key in ["phi_p", "phi_h", "y_c"] {
            let rows = out[key].as_array().unwrap();
            assert_eq!(rows.len(), 3, "{key}");
            assert!(
                rows.iter().all(|r| r.as_array().unwrap().len() == 21),
                "{key}"
            );
        }
        assert_eq!(out["theta"].as_array().unwrap().len(), 21);
        checked += 1;
    }
    assert_eq!(checked, 4);
}

#[test]
fn eval_accepts_negative_values_and_defaults() {
    let out = ok_json(&["model", "eval", "--q", "-0.2,0.9,-1.6"]);
    assert_eq!(flat(&out["q"]), vec![-0.2, 0.9, -1.6]);
    assert_eq!(flat(&out["dq"]), vec![0.0; 3]);
    // At rest: no Coriolis torque, zero kinetic energy, inverse dynamics = gravity.
    assert_eq!(flat(&out["coriolis"]), vec![0.0; 3]);
    assert_eq!(out["kinetic_energy"].as_f64(), Some(0.0));
    assert_close("rest", &out["inverse_dynamics"], &out["gravity"]);
}

#[test]
fn params_round_trip_through_a_parameter_file() {
    let params = ok_json(&["model", "params", "--leg", "RL", "--set", "paper7"]);
    assert_eq!(params["set"], "paper7");
    assert_eq!(params["names"][3], "hip.m");
    assert_eq!(params["theta"][3].as_f64(), Some(0.696));
    let full = ok_json(&["model", "params", "--leg", "RL", "--set", "full10"]);
    assert_eq!(full["names"].as_array().unwrap().len(), 30);
    assert_eq!(full["names"][20], "calf.m");
    assert!((full["theta"][20].as_f64().unwrap() - 0.226).abs() < 1e-12);

    let dir = std::env::temp_dir().join(format!("a1leg-model-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("theta.json");
    std::fs::write(&file, serde_json::to_string(&full).unwrap()).unwrap();
    let args = [
        "model",
        "eval",
        "--leg",
        "RL",
        "--q",
        "0.1,1.0,-1.4",
        "--dq",
        "1,-2,3",
        "--ddq",
        "4,5,-6",
    ];
    let base = ok_json(&args);
    let mut with_file: Vec<&str> = args.to_vec();
    with_file.extend(["--params", file.to_str().unwrap()]);
    let same = ok_json(&with_file);
    assert_close(
        "full10 round trip",
        &same["inverse_dynamics"],
        &base["inverse_dynamics"],
    );

    // A heavier calf changes the torque the file's parameters predict.
    let mut heavier = full.clone();
    let m = heavier["theta"][20].as_f64().unwrap();
    heavier["theta"][20] = Value::from(m * 1.5);
    std::fs::write(&file, serde_json::to_string(&heavier).unwrap()).unwrap();
    let changed = ok_json(&with_file);
    assert_ne!(
        flat(&changed["inverse_dynamics"]),
        flat(&base["inverse_dynamics"])
    );

    std::fs::write(&file, r#"{"set": "paper7", "theta": [1, 2, 3]}"#).unwrap();
    fails_with(&with_file, "expected 21");
    std::fs::write(&file, r#"{"set": "paper9", "theta": []}"#).unwrap();
    fails_with(&with_file, "paper9");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_exits_2_with_a_clear_message() {
    fails_with(&["model", "eval", "--q", "0,x,1"], "`x` is not a number");
    fails_with(&["model", "eval", "--q", "0,1"], "expected 3");
    fails_with(
        &["model", "eval", "--q", "0,0,0", "--leg", "XX"],
        "unknown leg",
    );
    fails_with(
        &[
            "model",
            "eval",
            "--q",
            "0,0,0",
            "--urdf",
            "/nonexistent/a1.urdf",
        ],
        "/nonexistent/a1.urdf",
    );
    let dir = std::env::temp_dir().join(format!("a1leg-model-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let broken = dir.join("broken.urdf");
    std::fs::write(&broken, "<robot name=\"a1\"><link").unwrap();
    fails_with(
        &["model", "params", "--urdf", broken.to_str().unwrap()],
        "broken.urdf",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn display_urdf_draws_the_chosen_leg_with_the_models_kinematics() {
    let out = a1leg(&["model", "display-urdf", "--leg", "RL"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("<link name=\"RL_foot\">") && text.contains("<visual>"),
        "{text}"
    );
    assert!(!text.contains("FR_hip"), "only the chosen leg: {text}");
    // The model read back from it puts the foot where the built-in model does.
    let model = leg_dynamics::LegModel::from_urdf_str(&text, leg_dynamics::Leg::RL).unwrap();
    let q = leg_dynamics::Vec3::new(0.1, 0.7, -1.4);
    let nominal = leg_dynamics::LegModel::a1_nominal(leg_dynamics::Leg::RL);
    assert!((model.foot_position(&q) - nominal.foot_position(&q)).amax() < 1e-15);
    fails_with(
        &["model", "display-urdf", "--urdf", "/nonexistent.urdf"],
        "/nonexistent.urdf",
    );
}
