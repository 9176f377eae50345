//! The emulator library over loopback: exchanges, every fault mode as the client sees it,
//! malformed datagrams, the watchdog and the clocks.

mod common;

use std::time::Duration;

use a1_proto::{Buttons, LowCmd, MotorCmd, Remote, Robot};
use common::{ANSWER, Client, SILENCE, leg_command};
use mock_motor::{
    EmulatorClock, FaultSpec, Leg, LegSet, MockMotorConfig, MockMotorHandle, STANDING_POSE, Stats,
    Truth,
};

fn config(robot: Robot, clock: EmulatorClock, faults: &str) -> MockMotorConfig {
    MockMotorConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        robot,
        clock,
        legs: LegSet::of(&[Leg::FR]),
        truth: Truth::a1_2022(),
        faults: faults.parse::<FaultSpec>().unwrap(),
        seed: 11,
        watchdog: None,
        period: Duration::from_millis(1),
        initial_q: None,
    }
}

fn start(robot: Robot, clock: EmulatorClock, faults: &str) -> (MockMotorHandle, Client) {
    let handle = mock_motor::spawn(config(robot, clock, faults)).unwrap();
    let client = Client::new(handle.local_addr(), robot);
    (handle, client)
}

/// PD towards (0, 1.0, -1.2) on FR.
fn pd(robot: Robot) -> LowCmd {
    leg_command(
        robot,
        0,
        [
            MotorCmd::pd(0.0, 0.0, 40.0, 1.0, 0.0),
            MotorCmd::pd(1.0, 0.0, 40.0, 1.0, 0.0),
            MotorCmd::pd(-1.2, 0.0, 40.0, 1.0, 0.0),
        ],
    )
}

#[test]
fn lockstep_answers_every_command_with_one_state_of_the_moving_leg() {
    for robot in Robot::ALL {
        let (handle, mut client) = start(robot, EmulatorClock::Lockstep, "");
        let cmd = pd(robot);
        let mut last = None;
        for k in 1..=500u32 {
            let state = client.exchange(&cmd);
            assert_eq!(state.tick, k, "{robot}: one period per command");
            last = Some(state);
        }
        let state = last.unwrap();
        // The simulated leg went to the PD target (gravity sag aside) ...
        let fr = &state.motor_state[0..3];
        assert!((fr[1].q - 1.0).abs() < 0.1, "{robot}: thigh at {}", fr[1].q);
        assert!((fr[2].q + 1.2).abs() < 0.1, "{robot}: calf at {}", fr[2].q);
        assert!(fr.iter().all(|m| m.mode == 0x0A && m.temperature >= 30));
        assert!(fr[1].tau_est != 0.0, "{robot}: the thigh holds gravity");
        // ... the other nine hold the standing pose, slots 12..19 are zero.
        for slot in 3..12 {
            let m = &state.motor_state[slot];
            assert_eq!(m.q, STANDING_POSE[slot % 3] as f32, "slot {slot}");
            assert_eq!((m.dq, m.tau_est), (0.0, 0.0));
        }
        for slot in 12..20 {
            assert_eq!(state.motor_state[slot], Default::default(), "slot {slot}");
        }
        assert_eq!(state.imu.quaternion, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(state.imu.accelerometer, [0.0, 0.0, 9.81]);
        assert_eq!(state.wireless_remote, [0; 40]);
        assert!(client.drain().is_empty(), "{robot}: no extra states");
        let stats = handle.stop();
        assert_eq!(stats.commands_received, 500);
        assert_eq!(stats.states_sent, 500);
        assert!((stats.time_simulated_s - 0.5).abs() < 1e-9);
    }
}

#[test]
fn lockstep_is_deterministic_for_a_seed() {
    let run = |seed: u64| {
        let mut c = config(Robot::A1, EmulatorClock::Lockstep, "drop=0.2,duplicate=0.2");
        c.seed = seed;
        let handle = mock_motor::spawn(c).unwrap();
        let mut client = Client::new(handle.local_addr(), Robot::A1);
        let mut seen = Vec::new();
        let mut record = |s: a1_proto::LowState| {
            seen.push((s.tick, s.motor_state[0].dq, s.motor_state[2].q));
        };
        for _ in 0..100 {
            client.send(&pd(Robot::A1));
            // States only come in answer to commands; a drop shows as silence (a late state
            // is simply picked up in the next round).
            while let Some(s) = client.recv(Duration::from_millis(10)) {
                record(s);
            }
        }
        client.drain().into_iter().for_each(&mut record);
        (seen, handle.stop())
    };
    let (a, stats) = run(4);
    let (b, _) = run(4);
    assert_eq!(a, b);
    assert_eq!(stats.states_sent as usize, a.len());
    assert!(
        stats.dropped_by_fault > 10 && stats.duplicated > 10,
        "{stats:?}"
    );
    let (c, _) = run(5);
    assert_ne!(a, c);
}

#[test]
fn drop_all_sends_nothing() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Lockstep, "drop=1.0");
    for _ in 0..20 {
        client.send(&pd(Robot::A1));
    }
    assert!(client.drain().is_empty());
    let stats = wait_for_commands(&handle, 20);
    assert_eq!(stats.dropped_by_fault, 20);
    assert_eq!(stats.states_sent, 0);
}

#[test]
fn corrupted_states_fail_the_clients_crc_check() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Lockstep, "corrupt=1.0");
    for _ in 0..10 {
        client.send(&pd(Robot::A1));
        assert!(client.recv(SILENCE).is_none());
    }
    assert_eq!(client.bad_crc, 10);
    assert_eq!(handle.stop().corrupted, 10);
}

#[test]
fn truncated_states_have_the_wrong_length() {
    for robot in Robot::ALL {
        let (handle, mut client) = start(robot, EmulatorClock::Lockstep, "truncate=1.0");
        for _ in 0..10 {
            client.send(&pd(robot));
            assert!(client.recv(SILENCE).is_none());
        }
        assert_eq!(client.wrong_length, 10, "{robot}");
        assert_eq!(handle.stop().truncated, 10);
    }
}

#[test]
fn duplicates_give_two_states_for_one_command() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Lockstep, "duplicate=1.0");
    for k in 1..=5u32 {
        client.send(&pd(Robot::A1));
        let a = client.recv(ANSWER).unwrap();
        let b = client.recv(ANSWER).unwrap();
        assert_eq!((a.tick, b.tick), (k, k));
        assert_eq!(a, b);
    }
    let stats = handle.stop();
    assert_eq!((stats.duplicated, stats.states_sent), (5, 10));
}

#[test]
fn reordering_swaps_a_state_with_the_next() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Lockstep, "reorder=1.0");
    let mut ticks = Vec::new();
    for _ in 0..6 {
        client.send(&pd(Robot::A1));
        if let Some(s) = client.recv(SILENCE) {
            ticks.push(s.tick);
            while let Some(s) = client.recv(SILENCE) {
                ticks.push(s.tick);
            }
        }
    }
    assert_eq!(ticks, vec![2, 1, 4, 3, 6, 5]);
    assert_eq!(handle.stop().reordered, 3);
}

#[test]
fn lockstep_delay_is_counted_in_periods() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Lockstep, "delay=3ms");
    let mut received = Vec::new();
    for k in 1..=10u32 {
        client.send(&pd(Robot::A1));
        if k > 3 {
            let s = client.recv(ANSWER).unwrap();
            received.push((k, s.tick));
        }
    }
    assert!(client.drain().is_empty());
    // The state of command k goes out with the answer to command k + 3.
    assert_eq!(received, (4..=10).map(|k| (k, k - 3)).collect::<Vec<_>>());
    let stats = handle.stop();
    assert_eq!((stats.delayed, stats.states_sent), (10, 7));
}

#[test]
fn blackout_silences_a_window_of_simulated_time() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Lockstep, "blackout=10ms+10ms");
    let mut ticks = Vec::new();
    for _ in 0..30 {
        client.send(&pd(Robot::A1));
        if let Some(s) = client.recv(SILENCE) {
            ticks.push(s.tick);
        }
    }
    let expected: Vec<u32> = (1..10).chain(20..=30).collect();
    assert_eq!(ticks, expected);
    let stats = handle.stop();
    assert_eq!((stats.commands_received, stats.blacked_out), (30, 10));
    assert_eq!(stats.dropped_by_fault, 10);
}

#[test]
fn exit_ends_the_server_as_if_the_robot_died() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Lockstep, "exit=5ms");
    for k in 1..=4u32 {
        assert_eq!(client.exchange(&pd(Robot::A1)).tick, k);
    }
    client.send(&pd(Robot::A1));
    assert!(client.recv(SILENCE).is_none());
    let deadline = std::time::Instant::now() + ANSWER;
    while !handle.is_finished() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(handle.is_finished());
    client.send(&pd(Robot::A1));
    assert!(client.recv(SILENCE).is_none());
    let stats = handle.stop();
    assert!(stats.exited_by_fault);
    assert_eq!(stats.states_sent, 4);
}

#[test]
fn estop_sets_the_remote_button_from_its_time_on() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Lockstep, "estop_at=3ms");
    for k in 1..=6u32 {
        let s = client.exchange(&pd(Robot::A1));
        let buttons = Remote::decode(&s.wireless_remote).buttons;
        if k < 3 {
            assert_eq!(buttons, Buttons::NONE, "tick {k}");
        } else {
            assert_eq!(buttons, Buttons::L2 | Buttons::B, "tick {k}");
        }
    }
    handle.stop();
}

#[test]
fn malformed_datagrams_are_counted_and_unanswered() {
    for robot in Robot::ALL {
        let (handle, mut client) = start(robot, EmulatorClock::Lockstep, "");
        let mut good = [0u8; a1_proto::MAX_DATAGRAM_LEN];
        a1_proto::encode_cmd(&pd(robot), robot, &mut good).unwrap();
        let good = &good[..robot.cmd_len()];
        client.send_raw(&[0u8; 100]); // wrong length
        client.send_raw(&good[..good.len() - 1]); // wrong length
        let mut bad_crc = good.to_vec();
        bad_crc[20] ^= 1;
        client.send_raw(&bad_crc);
        assert!(client.recv(SILENCE).is_none(), "{robot}: no answer");
        let stats = wait_for_malformed(&handle, 3);
        assert_eq!(stats.malformed.wrong_length, 2, "{robot}");
        assert_eq!(stats.malformed.bad_crc, 1, "{robot}");
        assert_eq!(stats.commands_received, 0);
        // Still serving.
        assert_eq!(client.exchange(&pd(robot)).tick, 1);
        handle.stop();
    }
}

#[test]
fn realtime_physics_follows_the_wall_clock() {
    let (handle, mut client) = start(Robot::A1, EmulatorClock::Realtime, "");
    let first = client.exchange(&pd(Robot::A1)).tick;
    std::thread::sleep(Duration::from_millis(300));
    let second = client.exchange(&pd(Robot::A1)).tick;
    let advanced = second - first;
    assert!(
        (50..=5000).contains(&advanced),
        "{advanced} periods in 300 ms"
    );
    let stats = handle.stop();
    assert_eq!(stats.commands_received, 2);
    assert!(stats.time_simulated_s >= 0.05);
}

#[test]
fn watchdog_brakes_until_commands_resume() {
    let mut c = config(Robot::A1, EmulatorClock::Realtime, "");
    c.watchdog = Some(Duration::from_millis(250));
    let handle = mock_motor::spawn(c).unwrap();
    let mut client = Client::new(handle.local_addr(), Robot::A1);
    let cmd = pd(Robot::A1);
    for _ in 0..20 {
        client.exchange(&cmd);
        std::thread::sleep(Duration::from_millis(2));
    }
    let before = client.exchange(&cmd);
    assert!(before.motor_state[0..3].iter().all(|m| m.mode == 0x0A));
    std::thread::sleep(Duration::from_millis(1500));
    // The first answer after the silence is the braked state; the command releases it.
    let braked = client.exchange(&cmd);
    assert!(braked.motor_state[0..3].iter().all(|m| m.mode == 0x00));
    assert_eq!(handle.stats().watchdog_trips, 1);
    std::thread::sleep(Duration::from_millis(10));
    let resumed = client.exchange(&cmd);
    assert!(resumed.motor_state[0..3].iter().all(|m| m.mode == 0x0A));
    // Without the watchdog the same silence changes nothing.
    let (handle2, mut client2) = start(Robot::A1, EmulatorClock::Realtime, "");
    client2.exchange(&cmd);
    std::thread::sleep(Duration::from_millis(300));
    let kept = client2.exchange(&cmd);
    assert!(kept.motor_state[0..3].iter().all(|m| m.mode == 0x0A));
    assert_eq!(handle2.stop().watchdog_trips, 0);
    handle.stop();
}

#[test]
fn the_simulated_leg_is_a_setting() {
    let mut c = config(Robot::A1, EmulatorClock::Lockstep, "");
    c.legs = LegSet::of(&[Leg::RL]);
    let handle = mock_motor::spawn(c).unwrap();
    let mut client = Client::new(handle.local_addr(), Robot::A1);
    let torque = leg_command(Robot::A1, 9, [MotorCmd::torque(3.0); 3]);
    let mut state = client.exchange(&torque);
    for _ in 0..50 {
        state = client.exchange(&torque);
    }
    let moved = |slot: usize| (state.motor_state[slot].q - STANDING_POSE[slot % 3] as f32).abs();
    assert!((9..12).all(|s| moved(s) > 0.01), "RL moves");
    assert!((0..9).all(|s| moved(s) == 0.0), "the others hold the pose");
    handle.stop();
}

#[test]
fn four_legs_answer_in_one_state_each_from_its_own_commands() {
    let mut c = config(Robot::A1, EmulatorClock::Lockstep, "");
    c.legs = LegSet::ALL;
    let handle = mock_motor::spawn(c).unwrap();
    let mut client = Client::new(handle.local_addr(), Robot::A1);
    // Each leg's thigh gets its own torque: +3, -3, +3, -3 N m (FR, FL, RR, RL).
    let mut cmd = LowCmd::init(Robot::A1);
    for leg in Leg::ALL {
        let sign = if leg.index() % 2 == 0 { 1.0 } else { -1.0 };
        for j in 0..3 {
            cmd.motor_cmd[3 * leg.index() + j] = MotorCmd::torque(0.0);
        }
        cmd.motor_cmd[3 * leg.index() + 1] = MotorCmd::torque(sign * 3.0);
    }
    let mut state = client.exchange(&cmd);
    for _ in 0..80 {
        state = client.exchange(&cmd);
    }
    for leg in Leg::ALL {
        let sign = if leg.index() % 2 == 0 { 1.0 } else { -1.0 };
        let thigh = state.motor_state[3 * leg.index() + 1].q - STANDING_POSE[1] as f32;
        assert!(
            f64::from(thigh) * sign > 0.01,
            "{leg:?} thigh moved {thigh}"
        );
    }
    assert_eq!(handle.stop().commands_received, 81);
}

fn wait_for(handle: &MockMotorHandle, done: impl Fn(&Stats) -> bool) -> Stats {
    let deadline = std::time::Instant::now() + ANSWER;
    loop {
        let stats = handle.stats();
        if done(&stats) || std::time::Instant::now() > deadline {
            return stats;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn wait_for_commands(handle: &MockMotorHandle, n: u64) -> Stats {
    wait_for(handle, |s| s.commands_received >= n)
}

fn wait_for_malformed(handle: &MockMotorHandle, n: u64) -> Stats {
    wait_for(handle, |s| s.malformed.total >= n)
}
