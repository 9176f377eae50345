//! The emulated leg as the robot's low-level records show it: commands are taken from a
//! [`LowCmd`], the plant advances one period, and the sensors are written into a [`LowState`].
//! The UDP emulator (mock-motor) and the in-process lockstep link of the control loop both run
//! this, so a state produced offline is the state the emulator would have sent.

use a1_proto::{LowCmd, LowState, NUM_LEG_MOTORS, Robot};
use std::time::Duration;

use crate::motor::{MODE_BRAKE, MotorCommand};
use crate::plant::{Plant, PlantError, Vec3};
use crate::truth::Truth;
use leg_dynamics::Leg;

/// The standing pose the nine motors that are not simulated report: (hip, thigh, calf), rad.
pub const STANDING_POSE: [f64; 3] = [0.0, 0.8, -1.5];
const AMBIENT_TEMPERATURE: i8 = 30;
const GRAVITY: f32 = 9.81;

/// One simulated leg behind the wire records of a whole robot.
#[derive(Debug, Clone)]
pub struct EmulatedRobot {
    plant: Plant,
    leg: Leg,
    period: Duration,
    /// The leg's current motor commands (what the plant runs).
    command: [MotorCommand; 3],
    /// A robot-side watchdog has put the leg in brake.
    braked: bool,
    /// The latest state (motor records, tick, remote), ready to encode.
    state: LowState,
    /// Physics periods advanced.
    ticks: u64,
}

impl EmulatedRobot {
    /// The leg at rest at `q0` (the other legs' motors at the standing pose), brakes on until
    /// the first command.
    pub fn new(
        truth: &Truth,
        leg: Leg,
        robot: Robot,
        q0: Vec3,
        seed: u64,
        period: Duration,
    ) -> Result<EmulatedRobot, PlantError> {
        let plant = Plant::new(truth, leg, q0, seed)?;
        let mut state = LowState::default_for(robot);
        state.imu.accelerometer = [0.0, 0.0, GRAVITY];
        state.imu.temperature = AMBIENT_TEMPERATURE;
        for slot in 0..NUM_LEG_MOTORS {
            let m = &mut state.motor_state[slot];
            let pose = STANDING_POSE[slot % 3] as f32;
            m.mode = MODE_BRAKE;
            m.q = pose;
            m.q_raw = pose;
            m.temperature = AMBIENT_TEMPERATURE;
        }
        let mut robot = EmulatedRobot {
            plant,
            leg,
            period,
            command: [MotorCommand::BRAKE; 3],
            braked: false,
            state,
            ticks: 0,
        };
        robot.refresh_state([0; 40]);
        Ok(robot)
    }

    /// Takes the leg's three motor records from a valid command; the other slots only echo
    /// their mode.
    pub fn accept(&mut self, cmd: &LowCmd) {
        let base = 3 * self.leg.index();
        for (j, c) in self.command.iter_mut().enumerate() {
            let m = &cmd.motor_cmd[base + j];
            *c = MotorCommand {
                mode: m.mode,
                q: f64::from(m.q),
                dq: f64::from(m.dq),
                tau: f64::from(m.tau),
                kp: f64::from(m.kp),
                kd: f64::from(m.kd),
            };
        }
        for slot in 0..NUM_LEG_MOTORS {
            if slot / 3 != self.leg.index() {
                self.state.motor_state[slot].mode = cmd.motor_cmd[slot].mode;
            }
        }
    }

    /// One physics period with the current commands (the brake while braked).
    pub fn advance(&mut self) {
        let commands = if self.braked {
            [MotorCommand::BRAKE; 3]
        } else {
            self.command
        };
        self.plant.step(&commands, self.period.as_secs_f64());
        self.ticks += 1;
    }

    /// Writes the plant's sensors, the robot's tick and the remote's 40 bytes into the state.
    pub fn refresh_state(&mut self, wireless_remote: [u8; 40]) {
        let sensors = self.plant.sensors();
        let base = 3 * self.leg.index();
        for j in 0..3 {
            let m = &mut self.state.motor_state[base + j];
            m.mode = if self.braked {
                MODE_BRAKE
            } else {
                self.command[j].mode
            };
            m.q = sensors.q[j] as f32;
            m.dq = sensors.dq[j] as f32;
            m.q_raw = m.q;
            m.dq_raw = m.dq;
            m.tau_est = sensors.tau_est[j] as f32;
            m.temperature = sensors.temperature[j];
        }
        // The robot's tick counts milliseconds of its own clock.
        let period_ns = self.period.as_nanos() as u64;
        self.state.tick = (self.ticks * period_ns / 1_000_000) as u32;
        self.state.wireless_remote = wireless_remote;
    }

    /// Puts the leg in brake (a robot-side watchdog) or releases it.
    pub fn set_braked(&mut self, braked: bool) {
        self.braked = braked;
    }

    pub fn braked(&self) -> bool {
        self.braked
    }

    /// The latest state, as the robot would send it.
    pub fn state(&self) -> &LowState {
        &self.state
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Physics periods advanced since the start.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    pub fn period(&self) -> Duration {
        self.period
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use a1_proto::MotorCmd;

    fn robot() -> EmulatedRobot {
        EmulatedRobot::new(
            &Truth::a1_2022(),
            Leg::RL,
            Robot::A1,
            Vec3::new(0.0, 0.9, -1.8),
            3,
            Duration::from_millis(1),
        )
        .expect("robot")
    }

    #[test]
    fn the_simulated_leg_fills_its_own_slots_and_the_others_stand() {
        let r = robot();
        let base = 3 * Leg::RL.index();
        assert!((f64::from(r.state().motor_state[base + 1].q) - 0.9).abs() < 1e-3);
        assert!((f64::from(r.state().motor_state[base + 2].q) + 1.8).abs() < 1e-3);
        let fr = &r.state().motor_state[0..3];
        for (j, m) in fr.iter().enumerate() {
            assert_eq!(m.q, STANDING_POSE[j] as f32);
            assert_eq!(m.mode, MODE_BRAKE);
        }
    }

    #[test]
    fn a_torque_command_moves_the_leg_and_the_tick_counts_milliseconds() {
        let mut r = robot();
        let mut cmd = LowCmd::init(Robot::A1);
        let base = 3 * Leg::RL.index();
        cmd.motor_cmd[base + 1] = MotorCmd::torque(5.0);
        let q0 = r.state().motor_state[base + 1].q;
        for _ in 0..50 {
            r.accept(&cmd);
            r.advance();
            r.refresh_state([0; 40]);
        }
        assert_eq!(r.state().tick, 50);
        assert_ne!(r.state().motor_state[base + 1].q, q0);
        assert_eq!(r.state().motor_state[base + 1].mode, a1_proto::MODE_SERVO);
        // Braked, the mode shows the brake whatever was commanded.
        r.set_braked(true);
        r.refresh_state([0; 40]);
        assert_eq!(r.state().motor_state[base + 1].mode, MODE_BRAKE);
    }
}
