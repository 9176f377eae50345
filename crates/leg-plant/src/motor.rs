//! The A1 motor driver's law, as it runs on the motor board.

use crate::truth::MotorTruth;

/// Servo (FOC closed loop).
pub const MODE_SERVO: u8 = 0x0A;
/// Stop / brake.
pub const MODE_BRAKE: u8 = 0x00;
/// The SDK's "no position loop" marker (q at or beyond it switches the Kp term off).
pub const POS_STOP_F: f64 = 2.146e9;
/// The SDK's "no velocity loop" marker (dq at or beyond it switches the Kd term off).
pub const VEL_STOP_F: f64 = 16000.0;

/// Width of the band below the velocity limit over which the torque that drives the joint
/// faster fades to zero (a back-EMF-like cutoff without a discontinuity).
const VELOCITY_LIMIT_BAND: f64 = 1.0;

/// One motor's command, joint side, as decoded from the wire (or built in-process).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorCommand {
    pub mode: u8,
    pub q: f64,
    pub dq: f64,
    pub tau: f64,
    pub kp: f64,
    pub kd: f64,
}

impl MotorCommand {
    /// The SDK's InitCmdData record: servo mode, both loops off, zero torque.
    pub const IDLE: MotorCommand = MotorCommand {
        mode: MODE_SERVO,
        q: POS_STOP_F,
        dq: VEL_STOP_F,
        tau: 0.0,
        kp: 0.0,
        kd: 0.0,
    };

    /// Brake (mode 0x00).
    pub const BRAKE: MotorCommand = MotorCommand {
        mode: MODE_BRAKE,
        ..MotorCommand::IDLE
    };

    /// Pure torque command.
    pub fn torque(tau: f64) -> MotorCommand {
        MotorCommand {
            tau,
            ..MotorCommand::IDLE
        }
    }

    /// Position/velocity servo with feed-forward.
    pub fn servo(q: f64, dq: f64, kp: f64, kd: f64, tau: f64) -> MotorCommand {
        MotorCommand {
            mode: MODE_SERVO,
            q,
            dq,
            tau,
            kp,
            kd,
        }
    }

    /// The values as the robot receives them through the A1 wire: q and dq rounded to f32,
    /// tau, Kp, Kd truncated toward zero to 1/256, 1/32, 1/16 (no wrapping: callers limit
    /// first). For in-process users (the offline experiment) that bypass the codec.
    pub fn wire_rounded(&self) -> MotorCommand {
        let fixed = |v: f64, scale: f32| {
            let raw = (v as f32 * scale)
                .trunc()
                .clamp(i16::MIN as f32, i16::MAX as f32);
            f64::from(raw / scale)
        };
        MotorCommand {
            mode: self.mode,
            q: f64::from(self.q as f32),
            dq: f64::from(self.dq as f32),
            tau: fixed(self.tau, 256.0),
            kp: fixed(self.kp, 32.0),
            kd: fixed(self.kd, 16.0),
        }
    }

    /// The torque the driver applies at joint state (q, dq), before the velocity and torque
    /// limits. Mode 0x00 and any mode other than 0x0A are the brake: the robot does not servo
    /// on modes it does not know.
    pub fn law(&self, q: f64, dq: f64, brake_damping: f64) -> f64 {
        if self.mode != MODE_SERVO {
            return -brake_damping * dq;
        }
        let position = if self.q.abs() >= POS_STOP_F {
            0.0
        } else {
            self.kp * (self.q - q)
        };
        let velocity = if self.dq.abs() >= VEL_STOP_F {
            0.0
        } else {
            self.kd * (self.dq - dq)
        };
        self.tau + position + velocity
    }
}

/// Applies the actuator limits to a desired torque at joint speed `dq`: clamped to the peak
/// torque, and the part that would drive the joint faster fades linearly to zero over the
/// last `VELOCITY_LIMIT_BAND` rad/s below the no-load speed (torque opposing the motion, i.e.
/// braking, is always available). Gravity can still carry the joint past the limit; the motor
/// just cannot push it there.
pub fn limit_torque(tau: f64, dq: f64, motor: &MotorTruth) -> f64 {
    let tau = tau.clamp(-motor.torque_limit, motor.torque_limit);
    if tau * dq > 0.0 {
        let headroom = ((motor.velocity_limit - dq.abs()) / VELOCITY_LIMIT_BAND).clamp(0.0, 1.0);
        tau * headroom
    } else {
        tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motor() -> MotorTruth {
        MotorTruth {
            torque_limit: 33.5,
            velocity_limit: 21.0,
            brake_damping: 1.0,
        }
    }

    #[test]
    fn stop_markers_switch_their_terms_off() {
        let pd = MotorCommand::servo(1.0, 2.0, 10.0, 3.0, 0.5);
        assert_eq!(pd.law(0.0, 0.0, 1.0), 0.5 + 10.0 + 6.0);
        let no_pos = MotorCommand {
            q: POS_STOP_F,
            ..pd
        };
        assert_eq!(no_pos.law(0.0, 0.0, 1.0), 0.5 + 6.0);
        let no_vel = MotorCommand {
            dq: -VEL_STOP_F,
            ..pd
        };
        assert_eq!(no_vel.law(0.0, 0.0, 1.0), 0.5 + 10.0);
        assert_eq!(MotorCommand::IDLE.law(0.3, 4.0, 1.0), 0.0);
    }

    #[test]
    fn brake_and_unknown_modes_damp() {
        assert_eq!(MotorCommand::BRAKE.law(0.1, 2.0, 1.5), -3.0);
        let odd = MotorCommand {
            mode: 0x07,
            ..MotorCommand::torque(5.0)
        };
        assert_eq!(odd.law(0.1, -2.0, 1.5), 3.0);
    }

    #[test]
    fn torque_is_clamped_and_cannot_drive_past_the_speed_limit() {
        let m = motor();
        assert_eq!(limit_torque(100.0, 0.0, &m), 33.5);
        assert_eq!(limit_torque(-100.0, 0.0, &m), -33.5);
        assert_eq!(limit_torque(10.0, 21.0, &m), 0.0);
        assert_eq!(limit_torque(10.0, 20.5, &m), 5.0);
        // Braking against the motion stays available at any speed.
        assert_eq!(limit_torque(-10.0, 25.0, &m), -10.0);
    }

    #[test]
    fn wire_rounding_truncates_toward_zero() {
        let c = MotorCommand::servo(0.1, 0.2, 0.7 * 32.0 + 0.01, 0.7, -1.0 / 512.0).wire_rounded();
        assert_eq!(c.kd, 0.6875);
        assert_eq!(c.kp, 22.40625);
        assert_eq!(c.tau, 0.0);
        assert_eq!(c.q, f64::from(0.1f32));
    }
}
