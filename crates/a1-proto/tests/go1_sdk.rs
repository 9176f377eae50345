//! Against the official Unitree Go1 SDK (PyPI unitree-legged-sdk==3.8.20231105, in the
//! project venv): the SDK's UDP client sends commands to our RobotEndpoint on 127.0.0.1 and
//! we decode what it set; we answer with states that the SDK accepts and decodes to what we
//! set. Acceptance is judged by the decoded values (the SDK's error counters also count its
//! empty polls).
//!
//! Needs the venv: A1_VENV, or <workspace>/.venv (created by scripts/setup-venv).

use a1_proto::udp::RobotEndpoint;
use a1_proto::{
    BmsState, Imu, LowCmd, LowState, MODE_SERVO, MODE_STOP, MotorState, Robot, quantize_kd,
    quantize_kp, quantize_tau,
};
use serde_json::{Value, json};
use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const EXPECT_TICK: u32 = 987_654;
const PEER_TIMEOUT_S: u64 = 30;

fn venv_python() -> PathBuf {
    let venv = std::env::var_os("A1_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv"));
    // The venv directory canonical (but not its bin/python symlink): Python looks for
    // pyvenv.cfg next to the path it was started by.
    let venv = std::fs::canonicalize(&venv).unwrap_or_else(|e| {
        panic!(
            "Python venv not found at {} ({e}): set A1_VENV or run scripts/setup-venv; this test \
             needs the official Go1 SDK (unitree-legged-sdk) installed there",
            venv.display()
        )
    });
    let python = venv.join("bin/python");
    assert!(
        python.exists(),
        "no {} (set A1_VENV or run scripts/setup-venv)",
        python.display()
    );
    python
}

/// A UDP port that was free a moment ago, for the SDK's own local socket.
fn free_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind probe socket");
    s.local_addr().expect("probe addr").port()
}

struct MotorSpec {
    index: usize,
    mode: u8,
    q: f32,
    dq: f32,
    tau: f32,
    kp: f32,
    kd: f32,
    reserve: [u32; 3],
}

fn motor_specs() -> Vec<MotorSpec> {
    vec![
        MotorSpec {
            index: 0,
            mode: MODE_SERVO,
            q: 1.0,
            dq: -2.0,
            tau: 1.5,
            kp: 20.5,
            kd: 0.7,
            reserve: [0; 3],
        },
        MotorSpec {
            index: 1,
            mode: MODE_STOP,
            q: -0.5,
            dq: 0.25,
            tau: -3.25,
            kp: 1023.9,
            kd: 2.0,
            reserve: [0; 3],
        },
        MotorSpec {
            index: 4,
            mode: MODE_SERVO,
            q: 0.333,
            dq: 7.77,
            tau: -12.3456,
            kp: 55.55,
            kd: 3.3,
            reserve: [7, 8, 9],
        },
        MotorSpec {
            index: 11,
            mode: MODE_SERVO,
            q: -1.9,
            dq: 0.0,
            tau: 33.49,
            kp: 0.01,
            kd: 2047.0,
            reserve: [0xDEAD_BEEF, 0, 1],
        },
    ]
}

fn wireless_remote() -> [u8; 40] {
    std::array::from_fn(|k| (200 - 3 * k) as u8)
}

fn spec_json() -> Value {
    let motors: Vec<Value> = motor_specs()
        .iter()
        .map(|m| {
            json!({"index": m.index, "mode": m.mode, "q": m.q, "dq": m.dq, "tau": m.tau,
                   "kp": m.kp, "kd": m.kd, "reserve": m.reserve})
        })
        .collect();
    json!({
        "motors": motors,
        "sn": [0x0102_0304u32, 0x0506_0708u32],
        "version": [11, 22],
        "band_width": 0x3A5Cu16,
        "bms_off": 0x5Au8,
        "wireless_remote": wireless_remote().to_vec(),
        "reserve": 0x7766_5544u32,
        "expect_tick": EXPECT_TICK,
        "timeout_s": PEER_TIMEOUT_S,
    })
}

fn our_state() -> LowState {
    let mut s = LowState::default_for(Robot::Go1);
    s.frame_reserve = 0x42;
    s.sn = [0xA1B2_C3D4, 0x1122_3344];
    s.version = [0x0003_0008, 0x2023_1105];
    s.band_width = 0xBEEF;
    s.imu = Imu {
        quaternion: [0.9, -0.1, 0.2, -0.3],
        gyroscope: [0.01, -0.02, 0.03],
        accelerometer: [0.1, 0.2, 9.81],
        rpy: [0.05, -0.06, 1.57],
        temperature: -12,
    };
    for (i, m) in s.motor_state.iter_mut().enumerate() {
        let f = i as f32;
        *m = MotorState {
            mode: if i % 2 == 0 { MODE_SERVO } else { MODE_STOP },
            q: 0.1 + 0.37 * f,
            dq: -1.5 + 0.11 * f,
            ddq: -300 + 29 * i as i16,
            tau_est: -9.87 + 1.01 * f,
            q_raw: 2.5 - f,
            dq_raw: 0.125 * f,
            ddq_raw: 17 * i as i16 - 100,
            temperature: 25 + i as i8,
            reserve: [0x1000 + i as u32, 0xF000_0000 | i as u32],
        };
    }
    s.bms = BmsState {
        version_h: 1,
        version_l: 2,
        bms_status: 3,
        soc: 77,
        current: -4321,
        cycle: 123,
        bq_ntc: [-5, 41],
        mcu_ntc: [39, -1],
        cell_vol: std::array::from_fn(|k| 120 + k as u8),
    };
    s.foot_force = [10, -20, 300, -4000];
    s.foot_force_est = [-1, 2, -3, 4];
    s.tick = EXPECT_TICK;
    s.wireless_remote = std::array::from_fn(|k| k as u8 ^ 0x5A);
    s.reserve = 0x0BAD_F00D;
    s
}

fn f(v: &Value) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("expected a number, got {v}"))
}

fn u(v: &Value) -> i64 {
    v.as_i64()
        .unwrap_or_else(|| panic!("expected an integer, got {v}"))
}

fn ints(v: &Value) -> Vec<i64> {
    v.as_array()
        .unwrap_or_else(|| panic!("expected an array, got {v}"))
        .iter()
        .map(u)
        .collect()
}

/// JSON number to f32: Python printed the f64 widening of an f32; rounding back to f32 is
/// exact even if the JSON parser is one f64 ulp off.
fn f32_of(v: &Value) -> f32 {
    f(v) as f32
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap_or_else(|| panic!("expected an array, got {v}"))
        .iter()
        .map(f32_of)
        .collect()
}

fn check_command_from_sdk(cmd: &LowCmd) {
    assert_eq!(cmd.head, [0xFE, 0xEF]);
    assert_eq!(cmd.level_flag, 0xFF);
    assert_eq!(cmd.sn, [0x0102_0304, 0x0506_0708]);
    assert_eq!(cmd.version, [11, 22]);
    assert_eq!(cmd.band_width, 0x3A5C);
    assert_eq!(cmd.bms.off, 0x5A);
    assert_eq!(cmd.wireless_remote, wireless_remote());
    assert_eq!(cmd.reserve, 0x7766_5544);
    let specs = motor_specs();
    for (i, m) in cmd.motor_cmd.iter().enumerate() {
        match specs.iter().find(|s| s.index == i) {
            Some(s) => {
                assert_eq!(
                    (m.mode, m.q, m.dq, m.reserve),
                    (s.mode, s.q, s.dq, s.reserve),
                    "motor {i}"
                );
                // The SDK's own truncation agrees with ours.
                assert_eq!(m.tau, quantize_tau(s.tau), "motor {i} tau");
                assert_eq!(m.kp, quantize_kp(s.kp), "motor {i} kp");
                assert_eq!(m.kd, quantize_kd(s.kd), "motor {i} kd");
            }
            None => assert_eq!(
                *m,
                a1_proto::MotorCmd::init(),
                "motor {i} keeps InitCmdData"
            ),
        }
    }
}

fn check_state_decoded_by_sdk(got: &Value, sent: &LowState) {
    assert_eq!(ints(&got["head"]), [0xFE, 0xEF]);
    assert_eq!(u(&got["levelFlag"]), 0xFF);
    assert_eq!(u(&got["frameReserve"]), sent.frame_reserve as i64);
    assert_eq!(ints(&got["SN"]), sent.sn.map(i64::from));
    assert_eq!(ints(&got["version"]), sent.version.map(i64::from));
    assert_eq!(u(&got["bandWidth"]), sent.band_width as i64);
    let imu = &got["imu"];
    assert_eq!(floats(&imu["quaternion"]), sent.imu.quaternion);
    assert_eq!(floats(&imu["gyroscope"]), sent.imu.gyroscope);
    assert_eq!(floats(&imu["accelerometer"]), sent.imu.accelerometer);
    assert_eq!(floats(&imu["rpy"]), sent.imu.rpy);
    assert_eq!(u(&imu["temperature"]), sent.imu.temperature as i64);
    let motors = got["motorState"].as_array().expect("motorState array");
    assert_eq!(motors.len(), 20);
    for (i, (g, s)) in motors.iter().zip(&sent.motor_state).enumerate() {
        assert_eq!(u(&g["mode"]), s.mode as i64, "motor {i}");
        assert_eq!(f32_of(&g["q"]), s.q, "motor {i} q");
        assert_eq!(f32_of(&g["dq"]), s.dq, "motor {i} dq");
        // The SDK's Python binding gives ddq and ddq_raw as floats.
        assert_eq!(f32_of(&g["ddq"]), s.ddq as f32, "motor {i} ddq");
        assert_eq!(
            f32_of(&g["tauEst"]),
            quantize_tau(s.tau_est),
            "motor {i} tauEst"
        );
        assert_eq!(f32_of(&g["q_raw"]), s.q_raw, "motor {i} q_raw");
        assert_eq!(f32_of(&g["dq_raw"]), s.dq_raw, "motor {i} dq_raw");
        assert_eq!(f32_of(&g["ddq_raw"]), s.ddq_raw as f32, "motor {i} ddq_raw");
        assert_eq!(
            u(&g["temperature"]),
            s.temperature as i64,
            "motor {i} temperature"
        );
        assert_eq!(
            ints(&g["reserve"]),
            s.reserve.map(i64::from),
            "motor {i} reserve"
        );
    }
    let b = &got["bms"];
    assert_eq!(
        [
            u(&b["version_h"]),
            u(&b["version_l"]),
            u(&b["bms_status"]),
            u(&b["SOC"])
        ],
        [1, 2, 3, 77]
    );
    assert_eq!(u(&b["current"]), -4321);
    assert_eq!(u(&b["cycle"]), 123);
    assert_eq!(ints(&b["BQ_NTC"]), [-5, 41]);
    assert_eq!(ints(&b["MCU_NTC"]), [39, -1]);
    // The SDK scales the raw cell voltages to mV (x 32).
    assert_eq!(
        ints(&b["cell_vol"]),
        sent.bms.cell_vol.map(|v| 32 * i64::from(v))
    );
    assert_eq!(ints(&got["footForce"]), sent.foot_force.map(i64::from));
    assert_eq!(
        ints(&got["footForceEst"]),
        sent.foot_force_est.map(i64::from)
    );
    assert_eq!(u(&got["tick"]), EXPECT_TICK as i64);
    assert_eq!(
        ints(&got["wirelessRemote"]),
        sent.wireless_remote.map(i64::from)
    );
    assert_eq!(u(&got["reserve"]), sent.reserve as i64);
}

#[test]
fn official_go1_sdk_talks_to_our_endpoint() {
    let python = venv_python();
    let listen: SocketAddr = "127.0.0.1:0".parse().expect("literal");
    let mut robot = RobotEndpoint::bind(listen, Robot::Go1).expect("bind robot endpoint");
    let robot_port = robot.local_addr().expect("robot addr").port();
    let sdk_port = free_port();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/go1_sdk_peer.py");

    let mut child = Command::new(&python)
        .arg(&script)
        .args([
            "--local-port",
            &sdk_port.to_string(),
            "--robot-port",
            &robot_port.to_string(),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", python.display()));
    {
        let mut stdin = child.stdin.take().expect("stdin piped");
        stdin
            .write_all(spec_json().to_string().as_bytes())
            .expect("write spec");
    }

    let state = our_state();
    let mut first_cmd = None;
    let deadline = Instant::now() + Duration::from_secs(PEER_TIMEOUT_S + 10);
    let status = loop {
        if let Some(status) = child.try_wait().expect("poll peer") {
            break status;
        }
        assert!(Instant::now() < deadline, "SDK peer did not finish");
        if let Some((cmd, from)) = robot
            .recv_cmd(Some(Duration::from_millis(50)))
            .expect("recv")
        {
            assert_eq!(
                from.port(),
                sdk_port,
                "the SDK sends from the port it was given"
            );
            first_cmd.get_or_insert(cmd);
            robot.send_state(&state, from).expect("send state");
        }
    };
    let out = child.wait_with_output().expect("peer output");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(status.success(), "SDK peer failed ({status}): {stderr}");

    let cmd = first_cmd.expect("received at least one valid command from the SDK");
    check_command_from_sdk(&cmd);
    let c = robot.counters();
    assert_eq!(
        (c.bad_crc, c.wrong_length, c.bad_head, c.bad_flag),
        (0, 0, 0, 0),
        "{c:?}"
    );

    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("STATE_JSON "))
        .unwrap_or_else(|| panic!("no STATE_JSON line from the SDK peer: {stdout}"));
    let got: Value = serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("peer state is not JSON ({e}): {line}"));
    check_state_decoded_by_sdk(&got, &state);
}
