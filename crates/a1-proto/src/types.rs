//! The user-side command and state: every field of both wire variants, in Rust-native types
//! (f32 where the wire has fixed point). JSON names are the SDK's field names in snake_case.

use crate::{
    GO1_HEAD, LOWLEVEL, MODE_SERVO, MODE_STOP, NUM_MOTORS, POS_STOP_F, Robot, VEL_STOP_F,
    serde_array,
};
use serde::{Deserialize, Serialize};

/// One motor's command (27 bytes on the wire: tau, kp, kd as fixed point, see [`crate::fixed`]).
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorCmd {
    /// [`MODE_SERVO`] or [`MODE_STOP`].
    pub mode: u8,
    /// Desired position, rad (joint side); [`POS_STOP_F`] disables the position loop.
    pub q: f32,
    /// Desired velocity, rad/s; [`VEL_STOP_F`] disables the velocity loop.
    pub dq: f32,
    /// Feed-forward torque, N m (wire: x256).
    pub tau: f32,
    /// Position gain (wire: x32).
    pub kp: f32,
    /// Velocity gain (wire: x16).
    pub kd: f32,
    /// Passed through unchanged.
    pub reserve: [u32; 3],
}

impl MotorCmd {
    /// Pure torque: servo mode, no position or velocity loop, zero gains.
    pub const fn torque(tau: f32) -> Self {
        MotorCmd {
            mode: MODE_SERVO,
            q: POS_STOP_F,
            dq: VEL_STOP_F,
            tau,
            kp: 0.0,
            kd: 0.0,
            reserve: [0; 3],
        }
    }

    /// PD with feed-forward: the motor applies `tau_ff + kp (q - q_meas) + kd (dq - dq_meas)`.
    pub const fn pd(q: f32, dq: f32, kp: f32, kd: f32, tau_ff: f32) -> Self {
        MotorCmd {
            mode: MODE_SERVO,
            q,
            dq,
            tau: tau_ff,
            kp,
            kd,
            reserve: [0; 3],
        }
    }

    /// Damping: servo mode, no position loop, velocity target 0 with gain `kd`.
    pub const fn damping(kd: f32) -> Self {
        MotorCmd {
            mode: MODE_SERVO,
            q: POS_STOP_F,
            dq: 0.0,
            tau: 0.0,
            kp: 0.0,
            kd,
            reserve: [0; 3],
        }
    }

    /// Stop: mode 0, all targets and gains zero.
    pub const fn stop() -> Self {
        MotorCmd {
            mode: MODE_STOP,
            q: 0.0,
            dq: 0.0,
            tau: 0.0,
            kp: 0.0,
            kd: 0.0,
            reserve: [0; 3],
        }
    }

    /// The SDK's `InitCmdData` values: servo mode, q = PosStopF, dq = VelStopF, zero tau and
    /// gains (the same as `torque(0.0)`).
    pub const fn init() -> Self {
        Self::torque(0.0)
    }
}

/// One RGB LED (A1 command only).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Led {
    pub r: u8,
    pub g: u8,
    pub b: u8,
}

/// Go1 battery command (4 bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BmsCmd {
    /// 0xA5 switches the battery off.
    pub off: u8,
    pub reserve: [u8; 3],
}

/// The command datagram, PC -> robot, for either robot.
///
/// Header fields and where they are on the wire:
///
/// | field | A1 | Go1 |
/// |---|---|---|
/// | `head` | not sent | u8[2] @0; the encoder always writes FE EF |
/// | `level_flag` | u8 @0 | u8 @2 |
/// | `frame_reserve` | not sent | u8 @3 |
/// | `comm_version` | u16 @1 | not sent |
/// | `robot_id` | u16 @3 | not sent |
/// | `sn` | `sn[0]` as u32 @5 (`sn[1]` not sent) | u32[2] @4 |
/// | `version` | not sent | u32[2] @12 |
/// | `band_width` | u8 @9 (more than 255 is an encode error) | u16 @20 |
/// | `led` | 4 x rgb @550 | not sent |
/// | `bms` | not sent | @562 |
///
/// Fields a robot does not send decode as zero. `crc`: decoding stores the CRC word as read
/// from the datagram (little-endian u32 of the last four bytes, scrambled if the sender
/// scrambled it); encoding ignores it and writes the computed CRC unless
/// [`crate::CrcWrite::Keep`] is asked for. In JSON, `crc` and the fields one of the robots
/// does not send may be omitted (they default to zero); unknown fields are rejected.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LowCmd {
    #[serde(default)]
    pub head: [u8; 2],
    pub level_flag: u8,
    #[serde(default)]
    pub frame_reserve: u8,
    #[serde(default)]
    pub comm_version: u16,
    #[serde(default)]
    pub robot_id: u16,
    pub sn: [u32; 2],
    #[serde(default)]
    pub version: [u32; 2],
    pub band_width: u16,
    pub motor_cmd: [MotorCmd; NUM_MOTORS],
    #[serde(default)]
    pub led: [Led; 4],
    #[serde(default)]
    pub bms: BmsCmd,
    #[serde(with = "serde_array")]
    pub wireless_remote: [u8; 40],
    pub reserve: u32,
    #[serde(default)]
    pub crc: u32,
}

impl LowCmd {
    /// The SDK's initial command (`InitCmdData`) with levelFlag 0xFF (and the Go1 head): every
    /// motor [`MotorCmd::init`], everything else zero.
    pub const fn init(robot: Robot) -> Self {
        LowCmd {
            head: match robot {
                Robot::A1 => [0; 2],
                Robot::Go1 => GO1_HEAD,
            },
            level_flag: LOWLEVEL,
            frame_reserve: 0,
            comm_version: 0,
            robot_id: 0,
            sn: [0; 2],
            version: [0; 2],
            band_width: 0,
            motor_cmd: [MotorCmd::init(); NUM_MOTORS],
            led: [Led { r: 0, g: 0, b: 0 }; 4],
            bms: BmsCmd {
                off: 0,
                reserve: [0; 3],
            },
            wireless_remote: [0; 40],
            reserve: 0,
            crc: 0,
        }
    }

    /// Sets all 20 motor records to `motor` (e.g. [`MotorCmd::stop`]), the rest unchanged.
    pub fn set_all(&mut self, motor: MotorCmd) {
        self.motor_cmd = [motor; NUM_MOTORS];
    }
}

/// One motor's state (32 bytes on the wire; tau_est is fixed point x256).
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorState {
    pub mode: u8,
    /// Position, rad (joint side).
    pub q: f32,
    /// Velocity, rad/s.
    pub dq: f32,
    /// Acceleration, raw i16 (no scaling on the wire).
    pub ddq: i16,
    /// Estimated torque, N m (wire: x256).
    pub tau_est: f32,
    pub q_raw: f32,
    pub dq_raw: f32,
    pub ddq_raw: i16,
    /// deg C.
    pub temperature: i8,
    pub reserve: [u32; 2],
}

/// The IMU block (53 bytes on the wire, both robots).
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Imu {
    /// w, x, y, z.
    pub quaternion: [f32; 4],
    /// rad/s.
    pub gyroscope: [f32; 3],
    /// m/s^2.
    pub accelerometer: [f32; 3],
    /// rad.
    pub rpy: [f32; 3],
    /// deg C.
    pub temperature: i8,
}

/// Go1 battery state (24 bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BmsState {
    pub version_h: u8,
    pub version_l: u8,
    pub bms_status: u8,
    /// State of charge, percent.
    pub soc: u8,
    /// mA.
    pub current: i32,
    pub cycle: u16,
    pub bq_ntc: [i8; 2],
    pub mcu_ntc: [i8; 2],
    /// Cell voltages, raw (x 32 mV each).
    pub cell_vol: [u8; 10],
}

/// The state datagram, robot -> PC, for either robot.
///
/// Header fields apply as for [`LowCmd`] (A1: `level_flag`, `comm_version`, `robot_id`,
/// `sn[0]`, `band_width` as u8; Go1: `head`, `level_flag`, `frame_reserve`, `sn`, `version`,
/// `band_width`); `bms` is Go1 only. `foot_force_est` is the A1's bytes 711..718, which the
/// SDK never reads. `crc` is treated as for [`LowCmd`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LowState {
    #[serde(default)]
    pub head: [u8; 2],
    pub level_flag: u8,
    #[serde(default)]
    pub frame_reserve: u8,
    #[serde(default)]
    pub comm_version: u16,
    #[serde(default)]
    pub robot_id: u16,
    pub sn: [u32; 2],
    #[serde(default)]
    pub version: [u32; 2],
    pub band_width: u16,
    pub imu: Imu,
    pub motor_state: [MotorState; NUM_MOTORS],
    #[serde(default)]
    pub bms: BmsState,
    pub foot_force: [i16; 4],
    pub foot_force_est: [i16; 4],
    pub tick: u32,
    #[serde(with = "serde_array")]
    pub wireless_remote: [u8; 40],
    pub reserve: u32,
    #[serde(default)]
    pub crc: u32,
}

impl LowState {
    /// A neutral state: levelFlag 0xFF (and the Go1 head), identity IMU quaternion
    /// (w = 1), everything else zero.
    pub const fn default_for(robot: Robot) -> Self {
        const ZERO_MOTOR: MotorState = MotorState {
            mode: 0,
            q: 0.0,
            dq: 0.0,
            ddq: 0,
            tau_est: 0.0,
            q_raw: 0.0,
            dq_raw: 0.0,
            ddq_raw: 0,
            temperature: 0,
            reserve: [0; 2],
        };
        LowState {
            head: match robot {
                Robot::A1 => [0; 2],
                Robot::Go1 => GO1_HEAD,
            },
            level_flag: LOWLEVEL,
            frame_reserve: 0,
            comm_version: 0,
            robot_id: 0,
            sn: [0; 2],
            version: [0; 2],
            band_width: 0,
            imu: Imu {
                quaternion: [1.0, 0.0, 0.0, 0.0],
                gyroscope: [0.0; 3],
                accelerometer: [0.0; 3],
                rpy: [0.0; 3],
                temperature: 0,
            },
            motor_state: [ZERO_MOTOR; NUM_MOTORS],
            bms: BmsState {
                version_h: 0,
                version_l: 0,
                bms_status: 0,
                soc: 0,
                current: 0,
                cycle: 0,
                bq_ntc: [0; 2],
                mcu_ntc: [0; 2],
                cell_vol: [0; 10],
            },
            foot_force: [0; 4],
            foot_force_est: [0; 4],
            tick: 0,
            wireless_remote: [0; 40],
            reserve: 0,
            crc: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helpers_set_the_documented_fields() {
        let t = MotorCmd::torque(2.5);
        assert_eq!(
            (t.mode, t.q, t.dq, t.tau, t.kp, t.kd),
            (0x0A, 2.146e9, 16000.0, 2.5, 0.0, 0.0)
        );
        let d = MotorCmd::damping(3.0);
        assert_eq!(
            (d.mode, d.q, d.dq, d.kp, d.kd, d.tau),
            (0x0A, 2.146e9, 0.0, 0.0, 3.0, 0.0)
        );
        let s = MotorCmd::stop();
        assert_eq!((s.mode, s.kp, s.kd, s.tau), (0, 0.0, 0.0, 0.0));
        let p = MotorCmd::pd(0.3, -0.1, 40.0, 1.5, 0.7);
        assert_eq!(
            (p.mode, p.q, p.dq, p.kp, p.kd, p.tau),
            (0x0A, 0.3, -0.1, 40.0, 1.5, 0.7)
        );
        assert_eq!(POS_STOP_F.to_le_bytes(), [0xB9, 0xD2, 0xFF, 0x4E]);
        assert_eq!(VEL_STOP_F.to_le_bytes(), [0x00, 0x00, 0x7A, 0x46]);
    }

    #[test]
    fn init_has_the_low_level_flag_and_the_go1_head() {
        assert_eq!(LowCmd::init(Robot::A1).level_flag, 0xFF);
        assert_eq!(LowCmd::init(Robot::Go1).head, [0xFE, 0xEF]);
        assert_eq!(LowCmd::init(Robot::A1).head, [0, 0]);
        assert_eq!(LowState::default_for(Robot::Go1).head, [0xFE, 0xEF]);
        assert_eq!(
            LowState::default_for(Robot::A1).imu.quaternion,
            [1.0, 0.0, 0.0, 0.0]
        );
    }
}
