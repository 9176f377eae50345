//! The UDP endpoints on loopback: lockstep exchanges, newest-state draining, filtering and
//! counting of foreign and invalid datagrams (by the kernel's source filter, and by the source
//! check behind it, tested on endpoints bound without the filter).

use a1_proto::udp::{Counters, PcEndpoint, RobotEndpoint};
use a1_proto::{LowCmd, LowState, MotorCmd, Robot, encode_state};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

const WAIT: Duration = Duration::from_secs(10);

fn any_port() -> SocketAddr {
    "127.0.0.1:0".parse().expect("literal address")
}

fn pair(robot: Robot) -> (PcEndpoint, RobotEndpoint) {
    let r = RobotEndpoint::bind(any_port(), robot).expect("bind robot side");
    let pc = PcEndpoint::bind(any_port(), r.local_addr().expect("robot addr"), robot)
        .expect("bind PC side");
    assert!(pc.kernel_filter(), "the source filter was not attached");
    (pc, r)
}

/// A pair whose PC side has no kernel source filter: foreign datagrams reach the socket.
fn unfiltered_pair(robot: Robot) -> (PcEndpoint, RobotEndpoint) {
    let r = RobotEndpoint::bind(any_port(), robot).expect("bind robot side");
    let pc =
        PcEndpoint::bind_without_kernel_filter(any_port(), r.local_addr().expect("addr"), robot)
            .expect("bind PC side");
    assert!(!pc.kernel_filter());
    (pc, r)
}

/// Polls `recv_latest` until `received` reaches `want` or the generous deadline passes;
/// returns the ticks of the states returned, in order.
fn poll_until_received(pc: &mut PcEndpoint, want: u64) -> Vec<u32> {
    let start = Instant::now();
    let mut ticks = Vec::new();
    while pc.counters().received < want && start.elapsed() < WAIT {
        if let Some(s) = pc.recv_latest() {
            ticks.push(s.tick);
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    ticks
}

fn state_with_tick(robot: Robot, tick: u32) -> LowState {
    let mut s = LowState::default_for(robot);
    s.tick = tick;
    s.motor_state[0].q = tick as f32 * 0.5;
    s
}

#[test]
fn command_and_state_travel_both_ways() {
    for robot in Robot::ALL {
        let (mut pc, mut r) = pair(robot);
        let mut cmd = LowCmd::init(robot);
        cmd.motor_cmd[2] = MotorCmd::pd(0.25, -0.5, 30.0, 1.5, 2.0);
        let report = pc.send(&cmd).expect("send");
        assert!(report.is_clean());

        let (got, from) = r.recv_cmd(Some(WAIT)).expect("recv").expect("a command");
        assert_eq!(from, pc.local_addr().expect("pc addr"));
        assert_eq!(got.motor_cmd[2], cmd.motor_cmd[2]);

        r.send_state(&state_with_tick(robot, 7), from)
            .expect("send state");
        let ticks = poll_until_received(&mut pc, 1);
        assert_eq!(ticks, [7], "{robot}");
        let c = pc.counters();
        assert_eq!((c.sent, c.received), (1, 1));
        assert_eq!(r.counters().received, 1);
        assert_eq!(r.counters().sent, 1);
    }
}

#[test]
fn recv_latest_never_goes_back_in_time_and_counts_misses() {
    let robot = Robot::A1;
    let (mut pc, mut r) = pair(robot);
    let pc_addr = pc.local_addr().expect("pc addr");
    for tick in 1..=5 {
        r.send_state(&state_with_tick(robot, tick), pc_addr)
            .expect("send");
    }
    // Give loopback time to queue all five, so one drain normally sees them all.
    std::thread::sleep(Duration::from_millis(100));
    let ticks = poll_until_received(&mut pc, 5);
    assert_eq!(ticks.last(), Some(&5), "{ticks:?}");
    assert!(ticks.windows(2).all(|w| w[0] < w[1]), "{ticks:?}");
    assert_eq!(pc.counters().received, 5);
    let missed = pc.counters().missed_states;
    assert!(pc.recv_latest().is_none());
    assert_eq!(pc.counters().missed_states, missed + 1);
}

#[test]
fn a_late_state_read_after_a_newer_one_does_not_hide_it() {
    let robot = Robot::A1;
    let (mut pc, mut r) = pair(robot);
    let pc_addr = pc.local_addr().expect("pc addr");
    // 7, then a late 5 and a replayed 3: the newest by the robot's clock is 7.
    for tick in [7, 5, 3] {
        r.send_state(&state_with_tick(robot, tick), pc_addr)
            .expect("send");
    }
    std::thread::sleep(Duration::from_millis(100));
    let ticks = poll_until_received(&mut pc, 3);
    assert_eq!(ticks, [7], "one poll reads all three on an idle loopback");
    assert_eq!(pc.counters().superseded, 2);
    // Wrap-aware: u32::MAX then 0 (which came after it), and a late u32::MAX - 1 after 0 ...
    for tick in [u32::MAX, 0, u32::MAX - 1] {
        r.send_state(&state_with_tick(robot, tick), pc_addr)
            .expect("send");
    }
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(poll_until_received(&mut pc, 6), [0]);
    // ... and a robot that never fills its tick: the later arrival wins.
    for q in [0.5f32, 0.75] {
        let mut s = state_with_tick(robot, 0);
        s.motor_state[0].q = q;
        r.send_state(&s, pc_addr).expect("send");
    }
    std::thread::sleep(Duration::from_millis(100));
    let start = Instant::now();
    let got = loop {
        if let Some(s) = pc.recv_latest() {
            break s;
        }
        assert!(start.elapsed() < WAIT);
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(got.motor_state[0].q, 0.75);
}

#[test]
fn foreign_and_invalid_datagrams_are_counted_and_dropped() {
    let robot = Robot::Go1;
    let (mut pc, mut r) = unfiltered_pair(robot);
    let pc_addr = pc.local_addr().expect("pc addr");
    let mut valid = vec![0u8; robot.state_len()];
    encode_state(&state_with_tick(robot, 99), robot, &mut valid).expect("encode");

    // A valid state from another address than the robot's.
    let stranger = UdpSocket::bind(any_port()).expect("bind stranger");
    stranger.send_to(&valid, pc_addr).expect("stranger send");

    let mut bad_crc = valid.clone();
    bad_crc[100] ^= 0xFF;
    let mut bad_head = valid.clone();
    bad_head[0] = 0x00;
    r.send_raw(&bad_crc, pc_addr).expect("send");
    r.send_raw(&bad_head, pc_addr).expect("send");
    r.send_raw(&valid[..500], pc_addr).expect("send");
    r.send_raw(&[0u8; 1500], pc_addr).expect("send");
    let mut high = state_with_tick(robot, 1);
    high.level_flag = 0xEE;
    let mut high_bytes = vec![0u8; robot.state_len()];
    encode_state(&high, robot, &mut high_bytes).expect("encode");
    r.send_raw(&high_bytes, pc_addr).expect("send");
    // The one valid state, last.
    r.send_raw(&valid, pc_addr).expect("send");

    let ticks = poll_until_received(&mut pc, 1);
    assert_eq!(ticks, [99]);
    // Everything was sent before the valid one; wait until the stranger's has been seen too.
    let start = Instant::now();
    while pc.counters().foreign_source < 1 && start.elapsed() < WAIT {
        let _ = pc.recv_latest();
        std::thread::sleep(Duration::from_millis(1));
    }
    let c = pc.counters();
    assert_eq!(
        (
            c.foreign_source,
            c.bad_crc,
            c.bad_head,
            c.wrong_length,
            c.bad_flag,
            c.received
        ),
        (1, 1, 1, 2, 1, 1),
        "{c:?}"
    );
}

#[test]
fn robot_side_skips_invalid_commands_and_can_filter_its_peer() {
    let robot = Robot::A1;
    let (mut pc, mut r) = pair(robot);
    let r_addr = r.local_addr().expect("robot addr");
    let stranger = UdpSocket::bind(any_port()).expect("bind stranger");
    stranger.send_to(&[1, 2, 3], r_addr).expect("send junk");
    pc.send(&LowCmd::init(robot)).expect("send");
    let (_, from) = r
        .recv_cmd(Some(WAIT))
        .expect("recv")
        .expect("the valid command");
    assert_eq!(from, pc.local_addr().expect("pc addr"));
    assert_eq!(r.counters().wrong_length, 1);

    r.set_peer_filter(Some(from));
    let mut valid = vec![0u8; robot.cmd_len()];
    a1_proto::encode_cmd(&LowCmd::init(robot), robot, &mut valid).expect("encode");
    stranger.send_to(&valid, r_addr).expect("stranger send");
    pc.send(&LowCmd::init(robot)).expect("send");
    let (_, from2) = r
        .recv_cmd(Some(WAIT))
        .expect("recv")
        .expect("the peer's command");
    assert_eq!(from2, from);
    assert_eq!(r.counters().foreign_source, 1);
}

#[test]
fn recv_cmd_times_out_and_polls() {
    let (_pc, mut r) = pair(Robot::A1);
    assert!(r.recv_cmd(None).expect("poll").is_none());
    let start = Instant::now();
    assert!(
        r.recv_cmd(Some(Duration::from_millis(50)))
            .expect("wait")
            .is_none()
    );
    assert!(start.elapsed() >= Duration::from_millis(50));
    assert_eq!(r.counters(), Counters::default());
}

#[test]
fn recv_cmd_wakes_when_a_command_arrives_during_its_wait() {
    let (mut pc, mut r) = pair(Robot::A1);
    let sender = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(30));
        pc.send(&LowCmd::init(Robot::A1)).expect("send");
    });
    let start = Instant::now();
    let got = r.recv_cmd(Some(WAIT)).expect("wait");
    // Woken by the datagram, not by the end of the wait.
    assert!(
        got.is_some() && start.elapsed() < WAIT,
        "{:?}",
        start.elapsed()
    );
    sender.join().expect("sender");
}

#[test]
fn wait_readable_reports_a_queued_datagram_and_an_empty_wait() {
    use a1_proto::udp::wait_readable;
    let socket = UdpSocket::bind(any_port()).expect("bind");
    let start = Instant::now();
    assert!(!wait_readable(&socket, Duration::from_millis(2)).expect("wait"));
    assert!(start.elapsed() >= Duration::from_millis(2));
    let peer = UdpSocket::bind(any_port()).expect("bind");
    peer.send_to(b"x", socket.local_addr().expect("addr"))
        .expect("send");
    assert!(wait_readable(&socket, WAIT).expect("wait"));
}

#[test]
fn limited_sends_are_reported_and_counted() {
    let (mut pc, mut r) = pair(Robot::A1);
    let mut cmd = LowCmd::init(Robot::A1);
    cmd.motor_cmd[0] = MotorCmd::torque(500.0);
    let report = pc.send(&cmd).expect("send");
    assert_eq!(report.count(), 1);
    assert_eq!(pc.counters().limited_sends, 1);
    let (got, _) = r.recv_cmd(Some(WAIT)).expect("recv").expect("command");
    assert_eq!(got.motor_cmd[0].tau, a1_proto::fixed::TAU_MAX);
}

#[test]
fn port_is_not_shared() {
    let r = RobotEndpoint::bind(any_port(), Robot::A1).expect("bind");
    let taken = r.local_addr().expect("addr");
    let err = RobotEndpoint::bind(taken, Robot::A1).expect_err("second bind must fail");
    assert_eq!(err.kind(), std::io::ErrorKind::AddrInUse);
}

#[test]
fn counters_serialize_with_their_names() {
    let (mut pc, _r) = pair(Robot::A1);
    pc.send(&LowCmd::init(Robot::A1)).expect("send");
    let json = serde_json::to_value(pc.counters()).expect("serialize");
    assert_eq!(json["sent"], 1);
    for key in [
        "received",
        "wrong_length",
        "bad_crc",
        "bad_flag",
        "bad_head",
        "foreign_source",
        "send_errors",
        "missed_states",
    ] {
        assert_eq!(json[key], 0, "{key}");
    }
}

#[test]
fn a_flood_is_read_in_bounded_portions_and_the_robots_newest_state_still_arrives() {
    let robot = Robot::A1;
    let (mut pc, mut r) = unfiltered_pair(robot);
    let pc_addr = pc.local_addr().expect("pc addr");
    let stranger = UdpSocket::bind(any_port()).expect("bind stranger");
    let flood = 300;
    for _ in 0..flood {
        stranger
            .send_to(&[0xAB; 900], pc_addr)
            .expect("stranger send");
    }
    let state = state_with_tick(robot, 4242);
    let mut bytes = vec![0u8; robot.state_len()];
    encode_state(&state, robot, &mut bytes).expect("encode");
    r.send_raw(&bytes, pc_addr).expect("send");

    // Each call reads at most the bound; the robot's state comes through after the flood.
    let start = Instant::now();
    let mut got = None;
    let mut calls = 0;
    while got.is_none() && start.elapsed() < WAIT {
        let before = pc.counters();
        got = pc.recv_latest();
        let after = pc.counters();
        let read =
            (after.foreign_source - before.foreign_source) + (after.received - before.received);
        assert!(
            read as usize <= a1_proto::udp::MAX_DATAGRAMS_PER_POLL,
            "{read} in one call"
        );
        calls += 1;
    }
    assert_eq!(got.map(|s| s.tick), Some(4242));
    let c = pc.counters();
    assert_eq!(c.foreign_source, flood);
    assert!(c.recv_bound_hits >= 1, "{c:?}");
    assert!(
        calls as u64 > flood / a1_proto::udp::MAX_DATAGRAMS_PER_POLL as u64,
        "{calls} calls"
    );
}

#[test]
fn foreign_datagrams_are_dropped_before_decoding_whatever_they_hold() {
    let robot = Robot::A1;
    let (mut pc, mut r) = unfiltered_pair(robot);
    let pc_addr = pc.local_addr().expect("pc addr");
    // Same address as the robot, another port: still foreign.
    let stranger = UdpSocket::bind(any_port()).expect("bind stranger");
    let mut valid = vec![0u8; robot.state_len()];
    encode_state(&state_with_tick(robot, 5), robot, &mut valid).expect("encode");
    let mut bad_crc = valid.clone();
    bad_crc[200] ^= 0x5A;
    let foreign: [&[u8]; 5] = [&[7], &valid[..300], &bad_crc, &valid, &[0xCD; 1400]];
    for d in foreign {
        stranger.send_to(d, pc_addr).expect("stranger send");
    }
    let state = state_with_tick(robot, 6);
    r.send_state(&state, pc_addr).expect("send");
    let start = Instant::now();
    let mut got = Vec::new();
    while (pc.counters().foreign_source < foreign.len() as u64 || got.is_empty())
        && start.elapsed() < WAIT
    {
        match pc.recv_latest() {
            Some(s) => got.push(s.tick),
            None => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    // Only the robot's state was decoded: the stranger's valid state (tick 5) never shows,
    // and none of the stranger's malformed datagrams reached a decode counter.
    assert_eq!(got, [6]);
    let c = pc.counters();
    assert_eq!(
        (
            c.foreign_source,
            c.received,
            c.wrong_length,
            c.bad_crc,
            c.bad_flag,
            c.bad_head
        ),
        (foreign.len() as u64, 1, 0, 0, 0, 0),
        "{c:?}"
    );
}

#[test]
fn the_kernel_refuses_foreign_datagrams_before_they_take_room_in_the_queue() {
    for robot in Robot::ALL {
        let (mut pc, mut r) = pair(robot);
        let pc_addr = pc.local_addr().expect("pc addr");
        let stranger = UdpSocket::bind(any_port()).expect("bind stranger");
        let mut valid = vec![0u8; robot.state_len()];
        encode_state(&state_with_tick(robot, 5), robot, &mut valid).expect("encode");
        // More than the receive queue holds: unfiltered, the robot's state would be dropped.
        let flood = 5000u64;
        for i in 0..flood {
            let d: &[u8] = if i % 2 == 0 { &valid } else { &[0xEE; 1400] };
            stranger.send_to(d, pc_addr).expect("stranger send");
        }
        r.send_state(&state_with_tick(robot, 6), pc_addr)
            .expect("send");
        let ticks = poll_until_received(&mut pc, 1);
        // The first read finds the robot's state: nothing foreign was queued before it.
        assert_eq!(ticks, [6], "{robot}");
        let c = pc.counters();
        assert_eq!(
            (c.received, c.foreign_source, c.wrong_length, c.bad_crc),
            (1, 0, 0, 0),
            "{robot}: {c:?}"
        );
        assert_eq!(c.kernel_drops, flood, "{robot}: {c:?}");
        assert_eq!(c.recv_bound_hits, 0, "{robot}: {c:?}");
    }
}

#[test]
fn the_source_filter_checks_address_and_port() {
    use a1_proto::udp::source_filter;
    let v4 = source_filter("192.168.123.10:8007".parse().expect("literal")).expect("v4");
    // Load the source address, compare, load the source port, compare, accept, refuse.
    assert_eq!(v4.len(), 6);
    assert_eq!(v4[1].k, 0xC0A8_7B0A);
    assert_eq!((v4[1].jt, v4[1].jf), (0, 3));
    assert_eq!(v4[3].k, 8007);
    assert_eq!((v4[4].k, v4[5].k), (u32::MAX, 0));
    let v6 = source_filter("[fd00::1:2]:8007".parse().expect("literal")).expect("v6");
    assert_eq!(v6.len(), 12);
    // Every comparison jumps to the last instruction, the refusal, when it fails.
    for (i, op) in v6.iter().enumerate().filter(|(i, _)| i % 2 == 1 && *i < 10) {
        assert_eq!(i + 1 + usize::from(op.jf), 11, "instruction {i}");
    }
    assert!(source_filter("[::ffff:10.0.0.1]:1".parse().expect("literal")).is_none());
}
