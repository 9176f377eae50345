//! A link that replays a list of states, one per tick, and records every command sent.

use crate::seam::{LinkCounters, RobotLink};
use a1_proto::{LowCmd, LowState, Robot};
use std::collections::VecDeque;

/// Replays states (or silence) tick by tick and keeps the commands. For tests and for
/// replaying a recording through the loop; it allocates as it records, so it is not for the
/// real-time thread.
#[derive(Debug, Clone, Default)]
pub struct ScriptedLink {
    script: VecDeque<Option<LowState>>,
    sent: Vec<LowCmd>,
    counters: LinkCounters,
}

impl ScriptedLink {
    pub fn new() -> ScriptedLink {
        ScriptedLink::default()
    }

    /// The next tick receives `state`.
    pub fn push_state(&mut self, state: LowState) {
        self.script.push_back(Some(state));
    }

    /// The next `ticks` ticks receive nothing.
    pub fn push_silence(&mut self, ticks: usize) {
        self.script.extend(std::iter::repeat_n(None, ticks));
    }

    /// Ticks left in the script (after it ends, every tick receives nothing).
    pub fn remaining(&self) -> usize {
        self.script.len()
    }

    /// Every command sent, in order.
    pub fn sent(&self) -> &[LowCmd] {
        &self.sent
    }

    pub fn last_sent(&self) -> Option<&LowCmd> {
        self.sent.last()
    }
}

impl RobotLink for ScriptedLink {
    fn recv_latest(&mut self) -> Option<LowState> {
        let next = self.script.pop_front().flatten();
        if next.is_some() {
            self.counters.received_valid += 1;
        }
        next
    }

    fn send(&mut self, cmd: &LowCmd) -> bool {
        self.sent.push(*cmd);
        self.counters.sent += 1;
        true
    }

    fn counters(&self) -> LinkCounters {
        self.counters
    }
}

/// A robot state whose leg motors `motors` read `q`, `dq` and `tau_est` (every other field as
/// a freshly initialised state has it).
pub fn leg_state(
    robot: Robot,
    motors: [usize; 3],
    q: [f64; 3],
    dq: [f64; 3],
    tau_est: [f64; 3],
) -> LowState {
    let mut s = LowState::default_for(robot);
    for (j, &m) in motors.iter().enumerate() {
        s.motor_state[m].q = q[j] as f32;
        s.motor_state[m].dq = dq[j] as f32;
        s.motor_state[m].tau_est = tau_est[j] as f32;
    }
    s
}
