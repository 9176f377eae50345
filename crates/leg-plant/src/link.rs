//! The in-process robot behind the control loop's seam: the emulated legs advanced one period
//! per command, with both directions passed through the wire codec, exactly as the UDP
//! emulator does in lockstep. No sockets and no threads: what the offline experiment and fast
//! tests run. Here, with the emulator, so that the loop crate carries no simulator (feature
//! `loop-link`).

use crate::EmulatedRobot;
use a1_proto::{LowCmd, LowState, MAX_DATAGRAM_LEN, Robot};
use leg_loop::{LinkCounters, RobotLink};

/// Lockstep link to an [`EmulatedRobot`]: each command sent advances the plant one period,
/// and the state it answers with is received at the next tick.
#[derive(Debug, Clone)]
pub struct PlantLink {
    robot: EmulatedRobot,
    kind: Robot,
    answer: Option<LowState>,
    wire: [u8; MAX_DATAGRAM_LEN],
    counters: LinkCounters,
}

impl PlantLink {
    /// `kind` is the wire variant both directions are coded in.
    pub fn new(robot: EmulatedRobot, kind: Robot) -> PlantLink {
        PlantLink {
            robot,
            kind,
            answer: None,
            wire: [0; MAX_DATAGRAM_LEN],
            counters: LinkCounters::default(),
        }
    }

    /// The emulated robot (its plant holds the true state).
    pub fn robot(&self) -> &EmulatedRobot {
        &self.robot
    }

    /// The command as the robot decodes it from the wire.
    fn through_the_wire(&mut self, cmd: &LowCmd) -> Option<LowCmd> {
        a1_proto::encode_cmd(cmd, self.kind, &mut self.wire).ok()?;
        a1_proto::decode_cmd(self.kind, &self.wire[..self.kind.cmd_len()]).ok()
    }

    /// The robot's state as the PC decodes it from the wire.
    fn state_through_the_wire(&mut self) -> Option<LowState> {
        a1_proto::encode_state(self.robot.state(), self.kind, &mut self.wire).ok()?;
        a1_proto::decode_state(self.kind, &self.wire[..self.kind.state_len()]).ok()
    }
}

impl RobotLink for PlantLink {
    fn recv_latest(&mut self) -> Option<LowState> {
        let answer = self.answer.take();
        if answer.is_some() {
            self.counters.received_valid += 1;
        }
        answer
    }

    fn send(&mut self, cmd: &LowCmd) -> bool {
        let Some(received) = self.through_the_wire(cmd) else {
            self.counters.send_errors += 1;
            return false;
        };
        self.counters.sent += 1;
        self.robot.accept(&received);
        self.robot.advance();
        self.robot.refresh_state([0; 40]);
        self.answer = self.state_through_the_wire();
        true
    }

    fn counters(&self) -> LinkCounters {
        self.counters
    }
}
