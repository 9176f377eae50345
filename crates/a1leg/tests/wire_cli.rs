//! `a1leg wire decode|encode` end to end, on the SDK fixtures of a1-proto.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../a1-proto/tests/data")
        .join(name)
}

fn a1leg(args: &[&str], stdin: Option<&[u8]>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_a1leg"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("a1leg starts");
    {
        let mut pipe = child.stdin.take().expect("stdin piped");
        if let Some(data) = stdin {
            pipe.write_all(data).expect("write stdin");
        }
    }
    child.wait_with_output().expect("a1leg finishes")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(
        o.status.success(),
        "status {:?}, stderr {}",
        o.status,
        stderr(o)
    );
    serde_json::from_slice(&o.stdout).expect("stdout is JSON")
}

fn temp_file(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("a1leg-wire-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("write temp file");
    path
}

#[test]
fn decodes_the_a1_state_fixture() {
    let path = fixture("a1_state.bin");
    let v = json(&a1leg(
        &["wire", "decode", path.to_str().expect("utf-8 path")],
        None,
    ));
    assert_eq!(v["tick"], 123_456);
    assert_eq!(v["level_flag"], 255);
    assert_eq!(v["sn"][0], 0x0506_0708);
    assert_eq!(v["motor_state"][19]["temperature"], 59);
    assert_eq!(v["motor_state"][1]["tau_est"], 2.0);
    assert_eq!(v["foot_force"], serde_json::json!([10, 20, 30, 40]));
    assert_eq!(v["reserve"], 0xCAFE_BABEu32);
}

#[test]
fn decodes_a_command_from_stdin_and_go1_hex() {
    let init = std::fs::read(fixture("a1_lowcmd_init.bin")).expect("fixture");
    let v = json(&a1leg(&["wire", "decode", "-"], Some(&init)));
    assert_eq!(v["motor_cmd"][5]["mode"], 10);
    assert_eq!(v["crc"], 0x1359_692F);

    let captures: serde_json::Value =
        serde_json::from_slice(&std::fs::read(fixture("go1_lowcmd_sdk.json")).expect("fixture"))
            .expect("fixture JSON");
    let hex = captures["values"].as_str().expect("hex");
    let v = json(&a1leg(
        &["wire", "decode", "--robot", "go1", "-"],
        Some(hex.as_bytes()),
    ));
    assert_eq!(v["head"], serde_json::json!([0xFE, 0xEF]));
    assert_eq!(v["motor_cmd"][0]["kd"], 0.6875);
    assert_eq!(v["reserve"], 0x1122_3344);

    let scrambled = captures["values_scrambled_crc"].as_str().expect("hex");
    let o = a1leg(
        &["wire", "decode", "--robot", "go1", "-"],
        Some(scrambled.as_bytes()),
    );
    assert_eq!(o.status.code(), Some(2));
    let o = a1leg(
        &[
            "wire",
            "decode",
            "--robot",
            "go1",
            "--crc",
            "scrambled",
            "-",
        ],
        Some(scrambled.as_bytes()),
    );
    assert_eq!(json(&o)["reserve"], 0x1122_3344);
}

#[test]
fn bad_datagrams_exit_2_naming_what_is_wrong() {
    let mut state = std::fs::read(fixture("a1_state.bin")).expect("fixture");
    state[763] ^= 0x01;
    let o = a1leg(&["wire", "decode", "-"], Some(&state));
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("bad CRC") && e.contains("stored 0x") && e.contains("computed 0x"),
        "{e}"
    );

    let o = a1leg(&["wire", "decode", "-"], Some(&state[..700]));
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("found 700 bytes") && e.contains("610") && e.contains("771"),
        "{e}"
    );

    let o = a1leg(&["wire", "decode", "/nonexistent/datagram.bin"], None);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/datagram.bin"));
}

#[test]
fn encode_reproduces_the_init_fixture_from_decoded_json() {
    let init = std::fs::read(fixture("a1_lowcmd_init.bin")).expect("fixture");
    let decoded = a1leg(&["wire", "decode", "-"], Some(&init));
    assert!(decoded.status.success(), "{}", stderr(&decoded));
    let encoded = a1leg(&["wire", "encode", "-"], Some(&decoded.stdout));
    assert!(encoded.status.success(), "{}", stderr(&encoded));
    assert_eq!(encoded.stdout, init);
    assert!(stderr(&encoded).is_empty(), "{}", stderr(&encoded));

    let state = std::fs::read(fixture("a1_state.bin")).expect("fixture");
    let decoded = a1leg(&["wire", "decode", "-"], Some(&state));
    let path = temp_file("state.json", &decoded.stdout);
    let hex = a1leg(
        &["wire", "encode", "--hex", path.to_str().expect("utf-8")],
        None,
    );
    assert!(hex.status.success(), "{}", stderr(&hex));
    let want: String = state.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(String::from_utf8_lossy(&hex.stdout).trim(), want);
}

#[test]
fn encode_reports_limited_values_and_rejects_bad_json() {
    let init = std::fs::read(fixture("a1_lowcmd_init.bin")).expect("fixture");
    let mut v = json(&a1leg(&["wire", "decode", "-"], Some(&init)));
    v["motor_cmd"][2]["tau"] = 200.0.into();
    v["motor_cmd"][2]["kd"] = (-1.0).into();
    let text = v.to_string();
    let o = a1leg(&["wire", "encode", "--hex", &text], None);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("motor 2 tau: requested 200, sent 127.99"), "{e}");
    assert!(e.contains("motor 2 kd: requested -1, sent 0"), "{e}");
    // The limited torque is on the wire as 7FFF (not the SDK's wrapped 00C8).
    let hex = String::from_utf8_lossy(&o.stdout).into_owned();
    let at = 2 * (10 + 27 * 2 + 9);
    assert_eq!(&hex[at..at + 4], "ff7f");

    v["motor_cmd"][0]["kp"] = "high".into();
    let o = a1leg(&["wire", "encode", "-"], Some(v.to_string().as_bytes()));
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("motor_cmd[0].kp"), "{}", stderr(&o));

    let o = a1leg(&["wire", "encode", "-"], Some(b"{\"tick\": 1}"));
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("neither motor_cmd"), "{}", stderr(&o));
}
