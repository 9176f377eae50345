//! Byte offsets of every block in the four datagrams, checked at compile time against the
//! documented lengths and offsets.

use crate::{A1_LOWCMD_LEN, A1_LOWSTATE_LEN, GO1_LOWCMD_LEN, GO1_LOWSTATE_LEN, NUM_MOTORS};

/// Motor command record: mode u8, q f32, dq f32, tau i16, Kp i16, Kd i16, reserve u32[3].
pub const MOTOR_CMD_LEN: usize = 1 + 4 + 4 + 2 + 2 + 2 + 3 * 4;
/// Motor state record: mode u8, q f32, dq f32, ddq i16, tauEst i16, q_raw f32, dq_raw f32,
/// ddq_raw i16, temperature i8, reserve u32[2].
pub const MOTOR_STATE_LEN: usize = 1 + 4 + 4 + 2 + 2 + 4 + 4 + 2 + 1 + 2 * 4;
/// IMU: quaternion f32[4], gyroscope f32[3], accelerometer f32[3], rpy f32[3], temperature i8.
pub const IMU_LEN: usize = 4 * 4 + 3 * 4 + 3 * 4 + 3 * 4 + 1;
/// A1 header: levelFlag u8, commVersion u16, robotID u16, SN u32, bandWidth u8.
pub const A1_HEADER_LEN: usize = 1 + 2 + 2 + 4 + 1;
/// Go1 header: head u8[2], levelFlag u8, frameReserve u8, SN u32[2], version u32[2],
/// bandWidth u16.
pub const GO1_HEADER_LEN: usize = 2 + 1 + 1 + 2 * 4 + 2 * 4 + 2;
pub const LED_LEN: usize = 4 * 3;
pub const BMS_CMD_LEN: usize = 1 + 3;
/// version_h, version_l, bms_status, SOC u8; current i32; cycle u16; BQ_NTC i8[2];
/// MCU_NTC i8[2]; cell_vol u8[10].
pub const BMS_STATE_LEN: usize = 4 + 4 + 2 + 2 + 2 + 10;
pub const REMOTE_LEN: usize = 40;
pub const FOOT_LEN: usize = 4 * 2;

/// Where the blocks of a command datagram start.
#[derive(Clone, Copy, Debug)]
pub struct CmdLayout {
    pub len: usize,
    pub motors: usize,
    pub led: Option<usize>,
    pub bms: Option<usize>,
    pub remote: usize,
    pub reserve: usize,
    pub crc: usize,
}

/// Where the blocks of a state datagram start.
#[derive(Clone, Copy, Debug)]
pub struct StateLayout {
    pub len: usize,
    pub imu: usize,
    pub motors: usize,
    pub bms: Option<usize>,
    pub foot_force: usize,
    pub foot_force_est: usize,
    pub tick: usize,
    pub remote: usize,
    pub reserve: usize,
    pub crc: usize,
}

const fn after(offset: usize, len: usize) -> usize {
    offset + len
}

pub const A1_CMD: CmdLayout = {
    let motors = A1_HEADER_LEN;
    let led = after(motors, NUM_MOTORS * MOTOR_CMD_LEN);
    let remote = after(led, LED_LEN);
    let reserve = after(remote, REMOTE_LEN);
    let crc = after(reserve, 4);
    CmdLayout {
        len: after(crc, 4),
        motors,
        led: Some(led),
        bms: None,
        remote,
        reserve,
        crc,
    }
};

pub const GO1_CMD: CmdLayout = {
    let motors = GO1_HEADER_LEN;
    let bms = after(motors, NUM_MOTORS * MOTOR_CMD_LEN);
    let remote = after(bms, BMS_CMD_LEN);
    let reserve = after(remote, REMOTE_LEN);
    let crc = after(reserve, 4);
    CmdLayout {
        len: after(crc, 4),
        motors,
        led: None,
        bms: Some(bms),
        remote,
        reserve,
        crc,
    }
};

const fn state_layout(header: usize, bms_len: Option<usize>) -> StateLayout {
    let imu = header;
    let motors = after(imu, IMU_LEN);
    let end_motors = after(motors, NUM_MOTORS * MOTOR_STATE_LEN);
    let (bms, foot_force) = match bms_len {
        Some(n) => (Some(end_motors), after(end_motors, n)),
        None => (None, end_motors),
    };
    let foot_force_est = after(foot_force, FOOT_LEN);
    let tick = after(foot_force_est, FOOT_LEN);
    let remote = after(tick, 4);
    let reserve = after(remote, REMOTE_LEN);
    let crc = after(reserve, 4);
    StateLayout {
        len: after(crc, 4),
        imu,
        motors,
        bms,
        foot_force,
        foot_force_est,
        tick,
        remote,
        reserve,
        crc,
    }
}

pub const A1_STATE: StateLayout = state_layout(A1_HEADER_LEN, None);
pub const GO1_STATE: StateLayout = state_layout(GO1_HEADER_LEN, Some(BMS_STATE_LEN));

// The sizes and offsets of a1-wire-format.md, pinned.
const _: () = {
    assert!(MOTOR_CMD_LEN == 27);
    assert!(MOTOR_STATE_LEN == 32);
    assert!(IMU_LEN == 53);
    assert!(BMS_STATE_LEN == 24);
    assert!(A1_HEADER_LEN == 10);
    assert!(GO1_HEADER_LEN == 22);

    assert!(A1_CMD.len == A1_LOWCMD_LEN);
    assert!(matches!(A1_CMD.led, Some(550)));
    assert!(A1_CMD.remote == 562 && A1_CMD.reserve == 602 && A1_CMD.crc == 606);

    assert!(GO1_CMD.len == GO1_LOWCMD_LEN);
    assert!(matches!(GO1_CMD.bms, Some(562)));
    assert!(GO1_CMD.remote == 566 && GO1_CMD.reserve == 606 && GO1_CMD.crc == 610);

    assert!(A1_STATE.len == A1_LOWSTATE_LEN);
    assert!(A1_STATE.imu == 10 && A1_STATE.motors == 63 && A1_STATE.foot_force == 703);
    assert!(A1_STATE.foot_force_est == 711 && A1_STATE.tick == 719);
    assert!(A1_STATE.remote == 723 && A1_STATE.reserve == 763 && A1_STATE.crc == 767);

    assert!(GO1_STATE.len == GO1_LOWSTATE_LEN);
    assert!(GO1_STATE.imu == 22 && GO1_STATE.motors == 75);
    assert!(matches!(GO1_STATE.bms, Some(715)));
    assert!(GO1_STATE.foot_force == 739 && GO1_STATE.foot_force_est == 747);
    assert!(GO1_STATE.tick == 755 && GO1_STATE.remote == 759);
    assert!(GO1_STATE.reserve == 799 && GO1_STATE.crc == 803);

    // The CRC word is the last whole word of each datagram.
    assert!(crate::crc::crc_coverage(A1_LOWCMD_LEN) == 151 * 4);
    assert!(crate::crc::crc_coverage(A1_LOWSTATE_LEN) == 191 * 4);
    assert!(crate::crc::crc_coverage(GO1_LOWCMD_LEN) == 152 * 4);
    assert!(crate::crc::crc_coverage(GO1_LOWSTATE_LEN) == 200 * 4);
};
