//! The per-tick paths do not allocate: PcEndpoint::send and recv_latest (with and without
//! data queued), RobotEndpoint::recv_cmd and send_state, and the codec itself.
//!
//! A counting global allocator (allocation-counter) counts allocations made by the measuring
//! thread only, so other test threads do not disturb it.

use a1_proto::udp::{PcEndpoint, RobotEndpoint};
use a1_proto::{LowCmd, LowState, MotorCmd, Robot, decode_state, encode_cmd, encode_state};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// Allocations made by `f` on this thread.
fn allocations<R>(f: impl FnOnce() -> R) -> (u64, R) {
    let mut out = None;
    let info = allocation_counter::measure(|| out = Some(f()));
    match out {
        Some(r) => (info.count_total, r),
        None => unreachable!("measure runs the closure"),
    }
}

#[test]
fn counting_allocator_sees_allocations() {
    let (n, v) = allocations(|| vec![1u8; 10]);
    assert_eq!(v.len(), 10);
    assert!(n >= 1, "the counter must notice a Vec allocation");
}

#[test]
fn send_and_receive_paths_do_not_allocate() {
    let any: SocketAddr = "127.0.0.1:0".parse().expect("literal");
    for robot in Robot::ALL {
        let mut r = RobotEndpoint::bind(any, robot).expect("bind robot");
        let mut pc = PcEndpoint::bind(any, r.local_addr().expect("addr"), robot).expect("bind pc");
        let mut cmd = LowCmd::init(robot);
        cmd.motor_cmd[1] = MotorCmd::pd(0.1, 0.0, 2000.0, 1.0, 0.0); // limited: report path too
        let state = LowState::default_for(robot);

        // Warm up once (lazy OS and runtime initialisation is not per-tick).
        pc.send(&cmd).expect("send");
        let (_, from) = r
            .recv_cmd(Some(Duration::from_secs(10)))
            .expect("recv")
            .expect("cmd");
        r.send_state(&state, from).expect("send state");
        let _ = pc.recv_latest();

        for _ in 0..20 {
            let (n, res) = allocations(|| pc.send(&cmd));
            res.expect("send");
            assert_eq!(n, 0, "PcEndpoint::send allocated ({robot})");

            let (n, got) = allocations(|| r.recv_cmd(Some(Duration::from_secs(10))));
            assert!(got.expect("recv").is_some());
            assert_eq!(n, 0, "RobotEndpoint::recv_cmd allocated ({robot})");

            let (n, res) = allocations(|| r.send_state(&state, from));
            res.expect("send state");
            assert_eq!(n, 0, "RobotEndpoint::send_state allocated ({robot})");

            // Poll until the state is in (each poll measured, with and without data queued).
            let start = Instant::now();
            loop {
                let (n, got) = allocations(|| pc.recv_latest());
                assert_eq!(n, 0, "PcEndpoint::recv_latest allocated ({robot})");
                if got.is_some() || start.elapsed() > Duration::from_secs(10) {
                    break;
                }
            }
            // The kernel's drop counter is read in each call.
            let (n, _) = allocations(|| pc.counters());
            assert_eq!(n, 0, "PcEndpoint::counters allocated ({robot})");
        }

        let mut buf = [0u8; a1_proto::MAX_DATAGRAM_LEN];
        let (n, _) = allocations(|| {
            encode_cmd(&cmd, robot, &mut buf).expect("encode");
            encode_state(&state, robot, &mut buf).expect("encode");
            decode_state(robot, &buf[..robot.state_len()]).expect("decode")
        });
        assert_eq!(n, 0, "codec allocated ({robot})");
        assert!(pc.counters().received >= 20);
    }
}
