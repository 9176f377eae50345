//! Property tests: round trips within the fixed-point resolution, limiting instead of
//! wrapping, and decoders that never panic on arbitrary bytes.

use a1_proto::fixed::{KD_MAX, KP_MAX, TAU_MAX, TAU_MIN};
use a1_proto::{
    CrcAccept, CrcWrite, DecodeError, DecodeOptions, EncodeOptions, Field, Kind, LowCmd, LowState,
    MAX_DATAGRAM_LEN, MotorCmd, MotorState, Robot, crc_coverage, crc32_words, decode_cmd,
    decode_cmd_with, decode_state, decode_state_with, encode_cmd, encode_cmd_with, encode_state,
    encode_state_with, go1_scramble_crc,
};
use proptest::prelude::*;

fn robot() -> impl Strategy<Value = Robot> {
    prop_oneof![Just(Robot::A1), Just(Robot::Go1)]
}

fn finite() -> impl Strategy<Value = f32> {
    prop_oneof![
        -1e6f32..1e6f32,
        any::<f32>().prop_filter("finite", |v| v.is_finite())
    ]
}

fn motor_cmd_in_range() -> impl Strategy<Value = MotorCmd> {
    (
        any::<u8>(),
        finite(),
        finite(),
        TAU_MIN..=TAU_MAX,
        0.0f32..=KP_MAX,
        0.0f32..=KD_MAX,
        any::<[u32; 3]>(),
    )
        .prop_map(|(mode, q, dq, tau, kp, kd, reserve)| MotorCmd {
            mode,
            q,
            dq,
            tau,
            kp,
            kd,
            reserve,
        })
}

fn bytes40() -> impl Strategy<Value = [u8; 40]> {
    prop::collection::vec(any::<u8>(), 40).prop_map(|v| {
        let mut a = [0u8; 40];
        a.copy_from_slice(&v);
        a
    })
}

fn low_cmd(robot: Robot) -> impl Strategy<Value = LowCmd> {
    (
        prop::array::uniform20(motor_cmd_in_range()),
        bytes40(),
        any::<u32>(),
        any::<(u16, u16, u32, u32, u8)>(),
    )
        .prop_map(move |(motors, remote, reserve, (cv, id, sn0, sn1, bw))| {
            let mut c = LowCmd::init(robot);
            c.motor_cmd = motors;
            c.wireless_remote = remote;
            c.reserve = reserve;
            c.sn[0] = sn0;
            match robot {
                Robot::A1 => {
                    c.comm_version = cv;
                    c.robot_id = id;
                    c.band_width = bw as u16;
                }
                Robot::Go1 => {
                    c.sn[1] = sn1;
                    c.version = [cv as u32, id as u32];
                    c.band_width = cv;
                    c.bms.off = bw;
                }
            }
            c
        })
}

fn within(decoded: f32, requested: f32, resolution: f32) -> bool {
    // Truncation toward zero: the decoded value is at most one step closer to zero.
    decoded.abs() <= requested.abs() && (requested - decoded).abs() < resolution
}

/// A datagram of `len` arbitrary bytes with a valid head, level flag and CRC.
fn make_valid(robot: Robot, mut bytes: Vec<u8>) -> Vec<u8> {
    match robot {
        Robot::A1 => bytes[0] = 0xFF,
        Robot::Go1 => bytes[..3].copy_from_slice(&[0xFE, 0xEF, 0xFF]),
    }
    let n = bytes.len();
    let crc = crc32_words(&bytes[..crc_coverage(n)]);
    bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
    bytes
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn cmd_round_trips_within_resolution(
        (robot, cmd) in robot().prop_flat_map(|r| (Just(r), low_cmd(r)))
    ) {
        let mut out = [0u8; MAX_DATAGRAM_LEN];
        let report = encode_cmd(&cmd, robot, &mut out).unwrap();
        prop_assert!(report.is_clean(), "{report}");
        let d = decode_cmd(robot, &out[..robot.cmd_len()]).unwrap();
        for (a, b) in cmd.motor_cmd.iter().zip(&d.motor_cmd) {
            prop_assert_eq!(a.mode, b.mode);
            prop_assert_eq!(a.q.to_bits(), b.q.to_bits());
            prop_assert_eq!(a.dq.to_bits(), b.dq.to_bits());
            prop_assert!(within(b.tau, a.tau, 1.0 / 256.0), "tau {} -> {}", a.tau, b.tau);
            prop_assert!(within(b.kp, a.kp, 1.0 / 32.0), "kp {} -> {}", a.kp, b.kp);
            prop_assert!(within(b.kd, a.kd, 1.0 / 16.0), "kd {} -> {}", a.kd, b.kd);
            prop_assert_eq!(a.reserve, b.reserve);
        }
        prop_assert_eq!(cmd.wireless_remote, d.wireless_remote);
        prop_assert_eq!(cmd.reserve, d.reserve);
        prop_assert_eq!(cmd.sn[0], d.sn[0]);
        prop_assert_eq!(cmd.band_width, d.band_width);
        match robot {
            Robot::A1 => {
                prop_assert_eq!((cmd.comm_version, cmd.robot_id, cmd.led), (d.comm_version, d.robot_id, d.led));
            }
            Robot::Go1 => {
                prop_assert_eq!((cmd.sn, cmd.version, cmd.bms), (d.sn, d.version, d.bms));
            }
        }
    }

    #[test]
    fn out_of_range_values_are_limited_never_wrapped(
        robot in robot(),
        tau in any::<f32>(),
        kp in any::<f32>(),
        kd in any::<f32>(),
        slot in 0usize..20,
    ) {
        let mut cmd = LowCmd::init(robot);
        cmd.motor_cmd[slot] = MotorCmd::pd(0.0, 0.0, kp, kd, tau);
        let mut out = [0u8; MAX_DATAGRAM_LEN];
        let report = encode_cmd(&cmd, robot, &mut out).unwrap();
        let m = decode_cmd(robot, &out[..robot.cmd_len()]).unwrap().motor_cmd[slot];
        // Representable after truncation toward zero (one step past each end still truncates
        // into range; NaN compares false).
        let tau_in = tau > -128.0 - 1.0 / 256.0 && tau < 128.0;
        let kp_in = kp > -1.0 / 32.0 && kp < 1024.0;
        let kd_in = kd > -1.0 / 16.0 && kd < 2048.0;
        prop_assert_eq!(report.get(slot, Field::Tau).is_some(), !tau_in);
        prop_assert_eq!(report.get(slot, Field::Kp).is_some(), !kp_in);
        prop_assert_eq!(report.get(slot, Field::Kd).is_some(), !kd_in);
        if tau_in {
            prop_assert!(within(m.tau, tau, 1.0 / 256.0));
        } else if tau.is_nan() {
            prop_assert_eq!(m.tau, 0.0);
        } else {
            // Limited to the end on the same side: never a sign flip.
            prop_assert_eq!(m.tau, if tau > 0.0 { TAU_MAX } else { TAU_MIN });
        }
        prop_assert!((0.0..=KP_MAX).contains(&m.kp));
        prop_assert!((0.0..=KD_MAX).contains(&m.kd));
        if kp > KP_MAX { prop_assert_eq!(m.kp, KP_MAX); }
        if kd > KD_MAX { prop_assert_eq!(m.kd, KD_MAX); }
        // Only the one motor is reported.
        prop_assert!(report.iter().all(|(i, _, _)| i == slot));
    }

    #[test]
    fn valid_state_datagrams_decode_and_reencode_byte_exact(
        (robot, raw) in robot().prop_flat_map(|r| (Just(r), prop::collection::vec(any::<u8>(), r.state_len())))
    ) {
        let bytes = make_valid(robot, raw);
        let s = decode_state(robot, &bytes).unwrap();
        let mut out = vec![0u8; bytes.len()];
        let report = encode_state_with(&s, robot, &mut out, &EncodeOptions { crc: CrcWrite::Compute }).unwrap();
        prop_assert!(report.is_clean());
        prop_assert_eq!(out, bytes);
    }

    #[test]
    fn valid_cmd_datagrams_decode_and_reencode_byte_exact_when_gains_are_sane(
        (robot, raw) in robot().prop_flat_map(|r| (Just(r), prop::collection::vec(any::<u8>(), r.cmd_len())))
    ) {
        let bytes = make_valid(robot, raw);
        let c = decode_cmd(robot, &bytes).unwrap();
        let sane = c.motor_cmd.iter().all(|m| m.kp >= 0.0 && m.kd >= 0.0 && m.q.is_finite() && m.dq.is_finite());
        let mut out = vec![0u8; bytes.len()];
        let report = encode_cmd_with(&c, robot, &mut out, &EncodeOptions { crc: CrcWrite::Compute }).unwrap();
        prop_assert_eq!(report.is_clean(), sane);
        if sane {
            prop_assert_eq!(out, bytes);
        } else {
            let d = decode_cmd(robot, &out).unwrap();
            prop_assert!(d.motor_cmd.iter().all(|m| m.kp >= 0.0 && m.kd >= 0.0 && m.q.is_finite() && m.dq.is_finite()));
        }
    }

    #[test]
    fn state_round_trips_tau_est_within_resolution(
        robot in robot(),
        tau in TAU_MIN..=TAU_MAX,
        q in finite(),
        ddq in any::<i16>(),
        temp in any::<i8>(),
        slot in 0usize..20,
    ) {
        let mut s = LowState::default_for(robot);
        s.motor_state[slot] = MotorState { mode: 0x0A, q, dq: -q, ddq, tau_est: tau, q_raw: q, dq_raw: q, ddq_raw: ddq, temperature: temp, reserve: [1, 2] };
        let mut out = [0u8; MAX_DATAGRAM_LEN];
        let report = encode_state(&s, robot, &mut out).unwrap();
        prop_assert!(report.is_clean());
        prop_assert_eq!(report.kind, Kind::State);
        let d = decode_state(robot, &out[..robot.state_len()]).unwrap();
        let m = d.motor_state[slot];
        prop_assert!(within(m.tau_est, tau, 1.0 / 256.0));
        prop_assert_eq!((m.q, m.ddq, m.temperature, m.reserve), (q, ddq, temp, [1, 2]));
    }

    #[test]
    fn arbitrary_bytes_never_panic(
        robot in robot(),
        bytes in prop::collection::vec(any::<u8>(), 0..1200),
    ) {
        for accept in [CrcAccept::Plain, CrcAccept::Scrambled, CrcAccept::Either] {
            let opts = DecodeOptions { crc: accept };
            let _ = decode_cmd_with(robot, &bytes, &opts);
            let _ = decode_state_with(robot, &bytes, &opts);
        }
        // Lengths other than the robot's are always a WrongLength naming both.
        if bytes.len() != robot.cmd_len() {
            prop_assert_eq!(decode_cmd(robot, &bytes).unwrap_err(), DecodeError::WrongLength { found: bytes.len(), expected: robot.cmd_len() });
        }
    }

    #[test]
    fn arbitrary_bytes_of_the_right_length_never_panic(
        (robot, bytes, scramble) in robot().prop_flat_map(|r| {
            let len = prop_oneof![Just(r.cmd_len()), Just(r.state_len()), r.cmd_len()..=r.state_len()];
            (Just(r), len.prop_flat_map(|n| prop::collection::vec(any::<u8>(), n)), any::<bool>())
        })
    ) {
        // Exercise field decoding too: datagrams of a valid length get a valid frame.
        let mut bytes = bytes;
        if bytes.len() == robot.cmd_len() || bytes.len() == robot.state_len() {
            bytes = make_valid(robot, bytes);
            if scramble {
                let n = bytes.len();
                let crc = go1_scramble_crc(crc32_words(&bytes[..crc_coverage(n)]));
                bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
            }
        }
        let opts = DecodeOptions { crc: CrcAccept::Either };
        let _ = decode_cmd_with(robot, &bytes, &opts);
        let _ = decode_state_with(robot, &bytes, &opts);
    }
}
