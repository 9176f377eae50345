//! The emulator's counters (what the binary writes as JSON on exit).

use a1_proto::DecodeError;
use serde::Serialize;

/// Datagrams received that were not a valid command, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Malformed {
    pub total: u64,
    pub wrong_length: u64,
    pub bad_head: u64,
    pub bad_crc: u64,
    pub bad_level_flag: u64,
}

impl Malformed {
    pub(crate) fn count(&mut self, error: &DecodeError) {
        self.total += 1;
        match error {
            DecodeError::WrongLength { .. } => self.wrong_length += 1,
            DecodeError::BadHead { .. } => self.bad_head += 1,
            DecodeError::BadCrc { .. } => self.bad_crc += 1,
            DecodeError::BadLevelFlag { .. } => self.bad_level_flag += 1,
        }
    }
}

/// Counters of one emulator run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Stats {
    /// Valid commands received.
    pub commands_received: u64,
    /// State datagrams put on the wire (a duplicate counts twice; corrupted and truncated
    /// ones count too).
    pub states_sent: u64,
    pub malformed: Malformed,
    /// States not sent because of a drop, a burst or the blackout window.
    pub dropped_by_fault: u64,
    /// Of `dropped_by_fault`, those in the blackout window.
    pub blacked_out: u64,
    pub duplicated: u64,
    pub delayed: u64,
    pub reordered: u64,
    pub corrupted: u64,
    pub truncated: u64,
    /// Physics time advanced, s.
    pub time_simulated_s: f64,
    /// Times the robot-side watchdog put the motors in brake.
    pub watchdog_trips: u64,
    /// Realtime periods skipped because the server fell more than 100 periods behind.
    pub overruns: u64,
    /// Sends the operating system refused.
    pub send_errors: u64,
    /// The run ended because of an `exit` fault.
    pub exited_by_fault: bool,
}
