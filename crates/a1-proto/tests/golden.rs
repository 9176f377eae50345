//! Golden tests against datagrams produced or accepted by the real Unitree SDK libraries
//! (tests/data, copied from the project's shared fixtures; see tests/data/README.md).

use a1_proto::{
    CrcAccept, CrcWrite, DecodeError, DecodeOptions, EncodeOptions, Field, Led, LowCmd, LowState,
    MODE_SERVO, MODE_STOP, MotorCmd, POS_STOP_F, Robot, VEL_STOP_F, crc32_words, decode_cmd,
    decode_cmd_with, decode_state, encode_cmd, encode_cmd_with, encode_state, go1_scramble_crc,
};

const A1_INIT: &[u8] = include_bytes!("data/a1_lowcmd_init.bin");
const A1_VALUES: &[u8] = include_bytes!("data/a1_lowcmd_values.bin");
const A1_STATE: &[u8] = include_bytes!("data/a1_state.bin");
const GO1_JSON: &str = include_str!("data/go1_lowcmd_sdk.json");

fn go1_capture(name: &str) -> Vec<u8> {
    let v: serde_json::Value = serde_json::from_str(GO1_JSON).expect("fixture is JSON");
    let hex = v[name].as_str().expect("fixture entry is a hex string");
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("fixture hex"))
        .collect()
}

fn stored_crc(bytes: &[u8]) -> u32 {
    let n = bytes.len();
    u32::from_le_bytes([bytes[n - 4], bytes[n - 3], bytes[n - 2], bytes[n - 1]])
}

fn encode_a1(cmd: &LowCmd) -> (Vec<u8>, a1_proto::EncodeReport) {
    let mut out = vec![0u8; 610];
    let report = encode_cmd(cmd, Robot::A1, &mut out).expect("encodes");
    (out, report)
}

/// Motors 0 and 1 of the `values` fixtures (A1 and Go1 alike).
fn values_motors_0_1(cmd: &mut LowCmd, reserve0: [u32; 3]) {
    cmd.motor_cmd[0] = MotorCmd {
        mode: MODE_SERVO,
        q: 1.0,
        dq: -2.0,
        tau: 1.5,
        kp: 20.5,
        kd: 0.7,
        reserve: reserve0,
    };
    cmd.motor_cmd[1] = MotorCmd {
        mode: MODE_STOP,
        q: -0.5,
        dq: 0.25,
        tau: -3.25,
        kp: 1023.9,
        kd: 2.0,
        reserve: [0; 3],
    };
}

fn a1_values_cmd() -> LowCmd {
    let mut cmd = LowCmd::init(Robot::A1);
    cmd.comm_version = 0x0102;
    cmd.robot_id = 0x0304;
    cmd.sn = [0x0506_0708, 0];
    cmd.band_width = 9;
    values_motors_0_1(&mut cmd, [0x1111_1111, 0x2222_2222, 0x3333_3333]);
    cmd.motor_cmd[2].tau = 200.0;
    cmd.motor_cmd[2].kp = 2000.0;
    cmd.motor_cmd[2].kd = -1.0;
    cmd.led = std::array::from_fn(|i| Led {
        r: 0xA0 + i as u8,
        g: 0xB0 + i as u8,
        b: 0xC0 + i as u8,
    });
    cmd.wireless_remote = std::array::from_fn(|k| k as u8);
    cmd.reserve = 0xDDCC_BBAA;
    cmd
}

#[test]
fn a1_init_command_is_byte_exact() {
    let (out, report) = encode_a1(&LowCmd::init(Robot::A1));
    assert_eq!(out, A1_INIT);
    assert!(report.is_clean());
    assert_eq!(stored_crc(&out), 0x1359_692F);
}

#[test]
fn a1_values_command_matches_except_the_limited_motor() {
    let (out, report) = encode_a1(&a1_values_cmd());
    // Motor 2's tau, Kp, Kd occupy bytes 10 + 27 * 2 + 9 .. + 15; the CRC covers them.
    let m2 = 10 + 27 * 2;
    let limited_bytes = m2 + 9..m2 + 15;
    for (i, (&ours, &sdk)) in out.iter().zip(A1_VALUES).enumerate() {
        if !limited_bytes.contains(&i) && i < 606 {
            assert_eq!(ours, sdk, "byte {i}");
        }
    }
    // Limited instead of wrapped: tau 127.996 (7FFF), Kp 1023.97 (7FFF), Kd 0.
    assert_eq!(
        &out[limited_bytes.clone()],
        &[0xFF, 0x7F, 0xFF, 0x7F, 0x00, 0x00]
    );
    // The SDK's wrapped bytes, for contrast: tau 00 C8 = -56 N m.
    assert_eq!(&A1_VALUES[m2 + 9..m2 + 11], &[0x00, 0xC8]);

    let limited: Vec<_> = report.iter().collect();
    assert_eq!(limited.len(), 3, "{report}");
    let find = |f: Field| {
        limited
            .iter()
            .find(|(m, field, _)| *m == 2 && *field == f)
            .map(|(_, _, v)| *v)
            .unwrap_or_else(|| panic!("motor 2 {f} not reported: {report}"))
    };
    assert_eq!(find(Field::Tau).requested, 200.0);
    assert_eq!(find(Field::Tau).sent, 32767.0 / 256.0);
    assert_eq!(find(Field::Kp).requested, 2000.0);
    assert_eq!(find(Field::Kp).sent, 32767.0 / 32.0);
    assert_eq!(find(Field::Kd).requested, -1.0);
    assert_eq!(find(Field::Kd).sent, 0.0);

    // With motor 2 of the SDK's datagram replaced by our limited bytes, the CRC is the one
    // the word-wise algorithm gives over that content (and differs from the SDK's).
    let mut patched = A1_VALUES.to_vec();
    patched[limited_bytes.clone()].copy_from_slice(&out[limited_bytes]);
    assert_eq!(&patched[..606], &out[..606]);
    assert_eq!(stored_crc(&out), crc32_words(&patched[..604]));
    assert_ne!(stored_crc(&out), 0x297D_9CA7);
}

#[test]
fn a1_values_command_decodes_to_the_documented_values() {
    let cmd = decode_cmd(Robot::A1, A1_VALUES).expect("SDK datagram decodes");
    assert_eq!(cmd.level_flag, 0xFF);
    assert_eq!(cmd.comm_version, 0x0102);
    assert_eq!(cmd.robot_id, 0x0304);
    assert_eq!(cmd.sn, [0x0506_0708, 0]);
    assert_eq!(cmd.band_width, 9);
    let m0 = cmd.motor_cmd[0];
    assert_eq!(
        (m0.mode, m0.q, m0.dq, m0.tau, m0.kp, m0.kd),
        (0x0A, 1.0, -2.0, 1.5, 20.5, 0.6875)
    );
    assert_eq!(m0.reserve, [0x1111_1111, 0x2222_2222, 0x3333_3333]);
    let m1 = cmd.motor_cmd[1];
    assert_eq!(
        (m1.mode, m1.q, m1.dq, m1.tau, m1.kd),
        (0, -0.5, 0.25, -3.25, 2.0)
    );
    assert_eq!(m1.kp, 32764.0 / 32.0);
    // The SDK's wrapped values decode as what the robot would apply.
    let m2 = cmd.motor_cmd[2];
    assert_eq!((m2.tau, m2.kp, m2.kd), (-56.0, -48.0, -1.0));
    for m in &cmd.motor_cmd[3..] {
        assert_eq!(*m, MotorCmd::init());
    }
    assert_eq!(
        cmd.led[3],
        Led {
            r: 0xA3,
            g: 0xB3,
            b: 0xC3
        }
    );
    assert_eq!(cmd.wireless_remote[39], 39);
    assert_eq!(cmd.reserve, 0xDDCC_BBAA);
    assert_eq!(cmd.crc, 0x297D_9CA7);
}

#[test]
fn a1_state_decodes_to_the_documented_values() {
    let s = decode_state(Robot::A1, A1_STATE).expect("SDK-accepted state decodes");
    assert_eq!(s.level_flag, 0xFF);
    assert_eq!(
        (s.comm_version, s.robot_id, s.sn[0], s.band_width),
        (0x0102, 0x0304, 0x0506_0708, 9)
    );
    assert_eq!(s.imu.quaternion, [0.1, 0.2, 0.3, 0.4]);
    assert_eq!(s.imu.gyroscope, [0.5, 0.6, 0.7]);
    assert_eq!(s.imu.accelerometer, [0.8, 0.9, 1.0]);
    assert_eq!(s.imu.rpy, [1.1, 1.2, 1.3]);
    assert_eq!(s.imu.temperature, 33);
    for (i, m) in s.motor_state.iter().enumerate() {
        let f = i as f32;
        assert_eq!(m.mode, 0x0A, "motor {i}");
        assert_eq!(m.q, 0.5 + f, "motor {i}");
        assert_eq!(m.dq, -1.0 - f, "motor {i}");
        assert_eq!(m.ddq, 100 + i as i16, "motor {i}");
        assert_eq!(m.tau_est, f + 1.0, "motor {i}");
        assert_eq!(m.q_raw, 2.0 + f, "motor {i}");
        assert_eq!(m.dq_raw, 3.0 + f, "motor {i}");
        assert_eq!(m.ddq_raw, -7 - i as i16, "motor {i}");
        assert_eq!(m.temperature, 40 + i as i8, "motor {i}");
        assert_eq!(m.reserve, [0xA000_0000 + i as u32, 0xB000_0000 + i as u32]);
    }
    assert_eq!(s.foot_force, [10, 20, 30, 40]);
    assert_eq!(s.foot_force_est, [-1, -2, -3, -4]);
    assert_eq!(s.tick, 123_456);
    for (k, &b) in s.wireless_remote.iter().enumerate() {
        assert_eq!(b, 100 + k as u8);
    }
    assert_eq!(s.reserve, 0xCAFE_BABE);
}

#[test]
fn a1_state_reencodes_byte_exact() {
    let s = decode_state(Robot::A1, A1_STATE).expect("decodes");
    let mut out = vec![0u8; 771];
    let report = encode_state(&s, Robot::A1, &mut out).expect("encodes");
    assert!(report.is_clean());
    assert_eq!(out, A1_STATE);
}

#[test]
fn a1_state_crc_coverage_matches_the_sdk() {
    let mut bad = A1_STATE.to_vec();
    bad[763] ^= 0x01;
    let err = decode_state(Robot::A1, &bad).unwrap_err();
    match err {
        DecodeError::BadCrc { stored, computed } => {
            assert_eq!(stored, stored_crc(A1_STATE));
            assert_ne!(stored, computed);
        }
        other => panic!("expected BadCrc, got {other:?}"),
    }
    assert!(err.to_string().contains("stored 0x"), "{err}");

    let mut unprotected = A1_STATE.to_vec();
    unprotected[765] ^= 0x01;
    let s = decode_state(Robot::A1, &unprotected).expect("byte 765 is outside the CRC");
    assert_eq!(s.reserve, 0xCAFE_BABE ^ (1 << 16));
}

#[test]
fn wrong_length_and_level_flag_are_named() {
    let err = decode_state(Robot::A1, &A1_STATE[..770]).unwrap_err();
    assert_eq!(
        err,
        DecodeError::WrongLength {
            found: 770,
            expected: 771
        }
    );
    assert_eq!(
        err.to_string(),
        "wrong length: found 770 bytes, expected 771"
    );
    assert_eq!(
        decode_cmd(Robot::A1, A1_STATE).unwrap_err(),
        DecodeError::WrongLength {
            found: 771,
            expected: 610
        }
    );

    // A high-level datagram with a valid CRC.
    let mut high = LowCmd::init(Robot::A1);
    high.level_flag = 0x00;
    let (out, _) = encode_a1(&high);
    assert_eq!(
        decode_cmd(Robot::A1, &out).unwrap_err(),
        DecodeError::BadLevelFlag {
            found: 0x00,
            expected: 0xFF
        }
    );
}

#[test]
fn go1_init_command_is_byte_exact() {
    let sdk = go1_capture("init");
    let mut out = vec![0u8; 614];
    let report = encode_cmd(&LowCmd::init(Robot::Go1), Robot::Go1, &mut out).expect("encodes");
    assert!(report.is_clean());
    assert_eq!(out, sdk);
    assert_eq!(stored_crc(&out), 0x347F_F0E2);
}

fn go1_values_cmd() -> LowCmd {
    let mut cmd = LowCmd::init(Robot::Go1);
    values_motors_0_1(&mut cmd, [0; 3]);
    cmd.wireless_remote = std::array::from_fn(|k| k as u8);
    cmd.reserve = 0x1122_3344;
    cmd
}

#[test]
fn go1_values_command_is_byte_exact_in_both_crc_conventions() {
    let plain = go1_capture("values");
    let scrambled = go1_capture("values_scrambled_crc");
    let mut out = vec![0u8; 614];
    encode_cmd(&go1_values_cmd(), Robot::Go1, &mut out).expect("encodes");
    assert_eq!(out, plain);
    let opts = EncodeOptions {
        crc: CrcWrite::ComputeScrambled,
    };
    encode_cmd_with(&go1_values_cmd(), Robot::Go1, &mut out, &opts).expect("encodes");
    assert_eq!(out, scrambled);
    assert_eq!(stored_crc(&scrambled), go1_scramble_crc(stored_crc(&plain)));
}

#[test]
fn go1_captures_decode_and_scrambled_crc_needs_the_option() {
    let plain = go1_capture("values");
    let scrambled = go1_capture("values_scrambled_crc");
    let cmd = decode_cmd(Robot::Go1, &plain).expect("decodes");
    assert_eq!(cmd.head, [0xFE, 0xEF]);
    assert_eq!(cmd.motor_cmd[0].kd, 0.6875);
    assert_eq!(cmd.motor_cmd[1].tau, -3.25);
    assert_eq!(cmd.reserve, 0x1122_3344);
    assert_eq!(cmd.wireless_remote[7], 7);

    assert!(matches!(
        decode_cmd(Robot::Go1, &scrambled),
        Err(DecodeError::BadCrc { .. })
    ));
    for accept in [CrcAccept::Scrambled, CrcAccept::Either] {
        let d = decode_cmd_with(Robot::Go1, &scrambled, &DecodeOptions { crc: accept })
            .expect("scrambled CRC accepted with the option");
        assert_eq!(d.motor_cmd, cmd.motor_cmd);
        assert_eq!(d.crc, stored_crc(&scrambled));
    }
    assert!(matches!(
        decode_cmd_with(
            Robot::Go1,
            &plain,
            &DecodeOptions {
                crc: CrcAccept::Scrambled
            }
        ),
        Err(DecodeError::BadCrc { .. })
    ));

    let init = decode_cmd(Robot::Go1, &go1_capture("init")).expect("decodes");
    assert_eq!(
        init,
        LowCmd {
            crc: 0x347F_F0E2,
            ..LowCmd::init(Robot::Go1)
        }
    );
}

#[test]
fn go1_head_is_checked() {
    let mut bad = go1_capture("init");
    bad[1] = 0x00;
    assert_eq!(
        decode_cmd(Robot::Go1, &bad).unwrap_err(),
        DecodeError::BadHead {
            found: [0xFE, 0x00],
            expected: [0xFE, 0xEF]
        }
    );
}

#[test]
fn go1_state_round_trips_with_bms() {
    let mut s = LowState::default_for(Robot::Go1);
    s.sn = [1, 2];
    s.version = [3, 4];
    s.band_width = 0x1234;
    s.bms.soc = 87;
    s.bms.current = -1500;
    s.bms.bq_ntc = [-5, 30];
    s.bms.cell_vol = std::array::from_fn(|k| 100 + k as u8);
    s.motor_state[3].tau_est = -2.5;
    s.foot_force_est = [1, -2, 3, -4];
    s.tick = 42;
    let mut out = vec![0u8; 807];
    encode_state(&s, Robot::Go1, &mut out).expect("encodes");
    assert_eq!(&out[0..3], &[0xFE, 0xEF, 0xFF]);
    assert_eq!(out[715 + 3], 87, "SOC at the documented offset");
    assert_eq!(
        &out[755..759],
        &42u32.to_le_bytes(),
        "tick at the documented offset"
    );
    let d = decode_state(Robot::Go1, &out).expect("decodes");
    assert_eq!(
        d,
        LowState {
            crc: stored_crc(&out),
            ..s
        }
    );
}

#[test]
fn encode_rejects_short_buffers_and_a1_band_width_over_255() {
    let mut short = [0u8; 609];
    assert!(matches!(
        encode_cmd(&LowCmd::init(Robot::A1), Robot::A1, &mut short),
        Err(a1_proto::EncodeError::BufferTooSmall {
            found: 609,
            expected: 610
        })
    ));
    let mut cmd = LowCmd::init(Robot::A1);
    cmd.band_width = 256;
    let mut out = [0u8; 610];
    let err = encode_cmd(&cmd, Robot::A1, &mut out).unwrap_err();
    assert!(err.to_string().contains("band_width = 256"), "{err}");
    let mut go1 = [0u8; 614];
    cmd.head = [0xFE, 0xEF];
    assert!(encode_cmd(&cmd, Robot::Go1, &mut go1).is_ok());
}

#[test]
fn non_finite_targets_are_replaced_and_reported() {
    let mut cmd = LowCmd::init(Robot::A1);
    cmd.motor_cmd[4] = MotorCmd::pd(f32::NAN, f32::INFINITY, f32::NAN, 1.0, f32::NAN);
    let (out, report) = encode_a1(&cmd);
    let d = decode_cmd(Robot::A1, &out).expect("decodes");
    let m = d.motor_cmd[4];
    assert_eq!(
        (m.q, m.dq, m.tau, m.kp, m.kd),
        (POS_STOP_F, VEL_STOP_F, 0.0, 0.0, 1.0)
    );
    let fields: Vec<_> = report.iter().map(|(i, f, _)| (i, f)).collect();
    assert_eq!(
        fields,
        [
            (4, Field::Q),
            (4, Field::Dq),
            (4, Field::Tau),
            (4, Field::Kp)
        ]
    );
}

#[test]
fn keep_crc_writes_the_given_word() {
    let cmd = LowCmd {
        crc: 0xDEAD_BEEF,
        ..LowCmd::init(Robot::A1)
    };
    let mut out = [0u8; 610];
    encode_cmd_with(
        &cmd,
        Robot::A1,
        &mut out,
        &EncodeOptions {
            crc: CrcWrite::Keep,
        },
    )
    .expect("encodes");
    assert_eq!(stored_crc(&out), 0xDEAD_BEEF);
    assert_eq!(
        decode_cmd(Robot::A1, &out).unwrap_err(),
        DecodeError::BadCrc {
            stored: 0xDEAD_BEEF,
            computed: 0x1359_692F
        }
    );
}
