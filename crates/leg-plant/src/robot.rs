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

/// One simulated leg: its plant and the commands it runs.
#[derive(Debug, Clone)]
struct EmulatedLeg {
    leg: Leg,
    plant: Plant,
    /// The leg's current motor commands (what the plant runs).
    command: [MotorCommand; 3],
}

/// Simulated legs (any of the four, each its own plant and truth) behind the wire records of
/// a whole robot; the motors of the legs not simulated hold the standing pose.
#[derive(Debug, Clone)]
pub struct EmulatedRobot {
    legs: [Option<EmulatedLeg>; 4],
    period: Duration,
    /// A robot-side watchdog has put the legs in brake.
    braked: bool,
    /// The latest state (motor records, tick, remote), ready to encode.
    state: LowState,
    /// Physics periods advanced.
    ticks: u64,
}

/// The seed of leg `leg`'s noise: the robot's seed for FR, so a one-leg FR robot keeps the
/// noise it always had, and a different stream for each other leg.
fn leg_seed(seed: u64, leg: Leg) -> u64 {
    seed ^ (leg.index() as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

impl EmulatedRobot {
    /// The legs `legs` at rest at `q0` (every other motor at the standing pose), brakes on
    /// until the first command. A leg named twice is simulated once.
    pub fn new(
        truth: &Truth,
        legs: &[Leg],
        robot: Robot,
        q0: Vec3,
        seed: u64,
        period: Duration,
    ) -> Result<EmulatedRobot, PlantError> {
        if legs.is_empty() {
            return Err(PlantError::NoLeg);
        }
        let mut simulated: [Option<EmulatedLeg>; 4] = Default::default();
        for &leg in legs {
            simulated[leg.index()] = Some(EmulatedLeg {
                leg,
                plant: Plant::new(truth, leg, q0, leg_seed(seed, leg))?,
                command: [MotorCommand::BRAKE; 3],
            });
        }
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
            legs: simulated,
            period,
            braked: false,
            state,
            ticks: 0,
        };
        robot.refresh_state([0; 40]);
        Ok(robot)
    }

    /// Takes the simulated legs' motor records from a valid command; the other slots only
    /// echo their mode.
    pub fn accept(&mut self, cmd: &LowCmd) {
        for slot in (0..NUM_LEG_MOTORS).filter(|s| self.legs[s / 3].is_none()) {
            self.state.motor_state[slot].mode = cmd.motor_cmd[slot].mode;
        }
        for l in self.legs.iter_mut().flatten() {
            let base = 3 * l.leg.index();
            for (j, c) in l.command.iter_mut().enumerate() {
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
        }
    }

    /// One physics period of every simulated leg with its current commands (the brake while
    /// braked).
    pub fn advance(&mut self) {
        let dt = self.period.as_secs_f64();
        for l in self.legs.iter_mut().flatten() {
            let commands = if self.braked {
                [MotorCommand::BRAKE; 3]
            } else {
                l.command
            };
            l.plant.step(&commands, dt);
        }
        self.ticks += 1;
    }

    /// Writes the plants' sensors, the robot's tick and the remote's 40 bytes into the state.
    pub fn refresh_state(&mut self, wireless_remote: [u8; 40]) {
        for l in self.legs.iter().flatten() {
            let sensors = l.plant.sensors();
            let base = 3 * l.leg.index();
            for j in 0..3 {
                let m = &mut self.state.motor_state[base + j];
                m.mode = if self.braked {
                    MODE_BRAKE
                } else {
                    l.command[j].mode
                };
                m.q = sensors.q[j] as f32;
                m.dq = sensors.dq[j] as f32;
                m.q_raw = m.q;
                m.dq_raw = m.dq;
                m.tau_est = sensors.tau_est[j] as f32;
                m.temperature = sensors.temperature[j];
            }
        }
        // The robot's tick counts milliseconds of its own clock.
        let period_ns = self.period.as_nanos() as u64;
        self.state.tick = (self.ticks * period_ns / 1_000_000) as u32;
        self.state.wireless_remote = wireless_remote;
    }

    /// Makes leg `leg`'s three motors report `celsius` until the next refresh (an injected
    /// fault: the plant's own thermal model is left as it is).
    pub fn report_temperature(&mut self, leg: Leg, celsius: i8) {
        for m in leg.motors() {
            self.state.motor_state[m].temperature = celsius;
        }
    }

    /// Puts the legs in brake (a robot-side watchdog) or releases them.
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

    /// The simulated legs, in leg order.
    pub fn legs(&self) -> impl Iterator<Item = Leg> + '_ {
        self.legs.iter().flatten().map(|l| l.leg)
    }

    /// Leg `leg`'s plant, if it is simulated.
    pub fn leg_plant(&self, leg: Leg) -> Option<&Plant> {
        self.legs[leg.index()].as_ref().map(|l| &l.plant)
    }

    /// The first simulated leg's plant (the one leg of a one-leg robot).
    pub fn plant(&self) -> &Plant {
        &self
            .legs
            .iter()
            .flatten()
            .next()
            .expect("an emulated robot simulates at least one leg")
            .plant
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
            &[Leg::RL],
            Robot::A1,
            Vec3::new(0.0, 0.9, -1.8),
            3,
            Duration::from_millis(1),
        )
        .expect("robot")
    }

    #[test]
    fn four_legs_each_run_their_own_plant_from_their_own_slots() {
        let mut r = EmulatedRobot::new(
            &Truth::a1_2022(),
            &Leg::ALL,
            Robot::A1,
            Vec3::new(0.0, 0.9, -1.8),
            3,
            Duration::from_millis(1),
        )
        .expect("robot");
        assert_eq!(r.legs().count(), 4);
        // A torque on one joint of each leg, of a different sign per leg: each leg moves its
        // own way and no leg sees another's command.
        let mut cmd = LowCmd::init(Robot::A1);
        for leg in Leg::ALL {
            let sign = if leg.index() % 2 == 0 { 1.0 } else { -1.0 };
            cmd.motor_cmd[3 * leg.index() + 1] = MotorCmd::torque(sign * 4.0);
        }
        for _ in 0..100 {
            r.accept(&cmd);
            r.advance();
            r.refresh_state([0; 40]);
        }
        for leg in Leg::ALL {
            let q = r.state().motor_state[3 * leg.index() + 1].q;
            let moved = f64::from(q) - 0.9;
            let sign = if leg.index() % 2 == 0 { 1.0 } else { -1.0 };
            assert!(moved * sign > 1e-3, "{leg:?} thigh moved {moved}");
            let (q_true, _) = r.leg_plant(leg).expect("simulated").true_state();
            assert!(
                (q_true[1] - f64::from(q)).abs() < 1e-3,
                "{leg:?}: slot is its plant's"
            );
        }
        // Different noise streams: the legs' velocity readings differ at rest-free joints.
        let hips: Vec<f32> = Leg::ALL
            .iter()
            .map(|l| r.state().motor_state[3 * l.index()].dq)
            .collect();
        assert!(hips.windows(2).any(|w| w[0] != w[1]), "{hips:?}");
    }

    #[test]
    fn a_robot_without_a_simulated_leg_is_refused() {
        let e = EmulatedRobot::new(
            &Truth::a1_2022(),
            &[],
            Robot::A1,
            Vec3::new(0.0, 0.9, -1.8),
            3,
            Duration::from_millis(1),
        );
        assert!(matches!(e, Err(PlantError::NoLeg)));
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
