//! Re-runs the Pinocchio oracle script with the project venv and checks that it reproduces the
//! committed reference (to rounding: other machines may differ in the last bits).

mod common;

use serde_json::Value;
use std::process::Command;

fn compare(path: &str, a: &Value, b: &Value) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                "{path}: {x} vs committed {y}"
            );
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}: length");
            for (k, (xa, ya)) in x.iter().zip(y).enumerate() {
                compare(&format!("{path}[{k}]"), xa, ya);
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(x.len(), y.len(), "{path}: keys");
            for (k, xv) in x {
                let yv = y
                    .get(k)
                    .unwrap_or_else(|| panic!("{path}.{k} not in committed JSON"));
                compare(&format!("{path}.{k}"), xv, yv);
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

#[test]
fn oracle_script_reproduces_committed_reference() {
    let python = common::venv().join("bin/python");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/oracle/pinocchio_oracle.py");
    let out = std::env::temp_dir().join(format!("pinocchio-reference-{}.json", std::process::id()));
    let status = Command::new(&python)
        .arg(script)
        .arg(&out)
        .status()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
    assert!(status.success(), "oracle script failed: {status}");
    let fresh: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    std::fs::remove_file(&out).unwrap();
    let committed: Value =
        serde_json::from_str(include_str!("../oracle/pinocchio_reference.json")).unwrap();
    compare("$", &fresh, &committed);
}
