//! The JSON form of commands and states: SDK field names in snake_case, lossless round trip,
//! strict about unknown fields and array lengths.

use a1_proto::{LowCmd, LowState, Robot, decode_cmd, decode_state};
use serde_json::Value;

const A1_VALUES: &[u8] = include_bytes!("data/a1_lowcmd_values.bin");
const A1_STATE: &[u8] = include_bytes!("data/a1_state.bin");

/// The object's keys, sorted (serde_json's `Value` does not keep the order).
fn keys(v: &Value) -> Vec<&str> {
    v.as_object()
        .expect("object")
        .keys()
        .map(String::as_str)
        .collect()
}

fn sorted<const N: usize>(mut k: [&str; N]) -> Vec<&str> {
    k.sort_unstable();
    k.to_vec()
}

#[test]
fn state_json_has_the_sdk_names_and_round_trips() {
    let s = decode_state(Robot::A1, A1_STATE).expect("decodes");
    let v = serde_json::to_value(s).expect("serializes");
    assert_eq!(
        keys(&v),
        sorted([
            "head",
            "level_flag",
            "frame_reserve",
            "comm_version",
            "robot_id",
            "sn",
            "version",
            "band_width",
            "imu",
            "motor_state",
            "bms",
            "foot_force",
            "foot_force_est",
            "tick",
            "wireless_remote",
            "reserve",
            "crc"
        ])
    );
    assert_eq!(
        keys(&v["imu"]),
        sorted([
            "quaternion",
            "gyroscope",
            "accelerometer",
            "rpy",
            "temperature"
        ])
    );
    assert_eq!(
        keys(&v["motor_state"][0]),
        sorted([
            "mode",
            "q",
            "dq",
            "ddq",
            "tau_est",
            "q_raw",
            "dq_raw",
            "ddq_raw",
            "temperature",
            "reserve"
        ])
    );
    assert_eq!(v["level_flag"], 255);
    assert_eq!(v["comm_version"], 0x0102);
    assert_eq!(v["tick"], 123_456);
    assert_eq!(v["motor_state"][3]["tau_est"], 4.0);
    assert_eq!(v["wireless_remote"].as_array().map(Vec::len), Some(40));
    assert_eq!(
        v["crc"],
        u32::from_le_bytes([A1_STATE[767], A1_STATE[768], A1_STATE[769], A1_STATE[770]])
    );

    let text = serde_json::to_string(&s).expect("serializes");
    // f32 values print in their shortest f32 form, not as widened f64.
    assert!(text.contains(r#""quaternion":[0.1,0.2,0.3,0.4]"#), "{text}");
    let back: LowState = serde_json::from_str(&text).expect("parses");
    assert_eq!(back, s);
}

#[test]
fn cmd_json_has_the_sdk_names_and_round_trips() {
    let c = decode_cmd(Robot::A1, A1_VALUES).expect("decodes");
    let v = serde_json::to_value(c).expect("serializes");
    for k in [
        "level_flag",
        "comm_version",
        "robot_id",
        "sn",
        "band_width",
        "motor_cmd",
        "led",
        "wireless_remote",
        "reserve",
        "crc",
        "head",
        "bms",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(
        keys(&v["motor_cmd"][0]),
        sorted(["mode", "q", "dq", "tau", "kp", "kd", "reserve"])
    );
    assert_eq!(v["motor_cmd"][0]["kd"], 0.6875);
    assert_eq!(
        v["led"][1],
        serde_json::json!({"r": 0xA1, "g": 0xB1, "b": 0xC1})
    );
    let back: LowCmd = serde_json::from_value(v).expect("parses");
    assert_eq!(back, c);
}

#[test]
fn optional_fields_default_and_unknown_fields_are_rejected() {
    let mut v = serde_json::to_value(LowCmd::init(Robot::A1)).expect("serializes");
    let obj = v.as_object_mut().expect("object");
    for k in [
        "crc",
        "head",
        "frame_reserve",
        "version",
        "bms",
        "led",
        "comm_version",
        "robot_id",
    ] {
        obj.remove(k);
    }
    let c: LowCmd = serde_json::from_value(v.clone()).expect("optional fields may be omitted");
    assert_eq!(c, LowCmd::init(Robot::A1));

    let mut typo = v.clone();
    typo["levelflag"] = 1.into();
    let err = serde_json::from_value::<LowCmd>(typo)
        .unwrap_err()
        .to_string();
    assert!(err.contains("levelflag"), "{err}");

    let mut short = v.clone();
    short["wireless_remote"] = serde_json::json!([0, 1, 2]);
    let err = serde_json::from_value::<LowCmd>(short)
        .unwrap_err()
        .to_string();
    assert!(err.contains("40"), "{err}");

    let mut long = v;
    long["wireless_remote"] = serde_json::json!(vec![0u8; 41]);
    assert!(serde_json::from_value::<LowCmd>(long).is_err());
}
