//! Codec speed: encoding a command and decoding (with CRC check) a state, per robot.
//! Goal: at most 0.5 us median each.

use a1_proto::{
    LowCmd, LowState, MAX_DATAGRAM_LEN, MotorCmd, Robot, crc32_words, decode_state, encode_cmd,
    encode_state,
};
use criterion::{Criterion, criterion_group, criterion_main};
// std's black_box keeps the result in memory; criterion 0.5's own one (and the one it applies
// to a routine's return value) reads the value back byte by byte with volatile loads, which
// for a 900-byte LowState costs more than decoding it.
use std::hint::black_box;

fn sample_cmd(robot: Robot) -> LowCmd {
    let mut cmd = LowCmd::init(robot);
    for (i, m) in cmd.motor_cmd.iter_mut().take(12).enumerate() {
        *m = MotorCmd::pd(0.1 * i as f32, -0.2, 30.0, 1.2, 0.5 * i as f32);
    }
    cmd
}

fn sample_state(robot: Robot) -> Vec<u8> {
    let mut state = LowState::default_for(robot);
    for (i, m) in state.motor_state.iter_mut().enumerate() {
        m.q = 0.5 + i as f32;
        m.dq = -1.0 - i as f32;
        m.tau_est = 0.25 * i as f32;
    }
    state.tick = 123_456;
    let mut buf = vec![0u8; robot.state_len()];
    encode_state(&state, robot, &mut buf).expect("sample state encodes");
    buf
}

fn bench(c: &mut Criterion) {
    for robot in Robot::ALL {
        let cmd = sample_cmd(robot);
        let mut out = [0u8; MAX_DATAGRAM_LEN];
        c.bench_function(&format!("encode_cmd/{robot}"), |b| {
            b.iter(|| {
                let _ = black_box(encode_cmd(black_box(&cmd), robot, black_box(&mut out)));
            })
        });
        let bytes = sample_state(robot);
        c.bench_function(&format!("decode_state/{robot}"), |b| {
            b.iter(|| {
                let _ = black_box(decode_state(robot, black_box(&bytes)));
            })
        });
        c.bench_function(&format!("crc32_words/{robot}_state"), |b| {
            b.iter(|| {
                black_box(crc32_words(black_box(&bytes[..bytes.len() - 4])));
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
