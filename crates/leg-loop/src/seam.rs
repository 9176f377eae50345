//! The seam between the tick and the world: what the tick needs of the robot
//! ([`RobotLink`]) and of time ([`Clock`]). The daemon plugs in the UDP endpoint and
//! CLOCK_MONOTONIC; the offline experiment and the tests plug in the in-process plant or a
//! script, and a [`ManualClock`].

use a1_proto::{LowCmd, LowState};

/// A link's counters, as the status shows them (its `protocol`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LinkCounters {
    /// Commands handed to the robot.
    pub sent: u64,
    /// Commands that could not be encoded or sent.
    pub send_errors: u64,
    /// Valid states received.
    pub received_valid: u64,
    /// Datagrams refused (bad length, head, flag or CRC).
    pub received_invalid: u64,
    /// Datagrams from an address other than the robot's, dropped unread (those a kernel
    /// source filter refused are in `kernel_drops`).
    pub foreign_source: u64,
    /// Reads that stopped at the per-tick bound with more possibly queued (a flood).
    pub recv_bound_hits: u64,
    /// Valid states not used because a newer one came in the same tick.
    pub superseded: u64,
    /// Datagrams the kernel dropped before the link saw them (a source filter's refusals, a
    /// full receive queue).
    pub kernel_drops: u64,
}

/// What the tick needs of the robot. Implementations must not block, allocate or lock in
/// either call: the tick runs them on the real-time thread.
pub trait RobotLink {
    /// The newest valid state that arrived since the last call, or `None` if none did.
    fn recv_latest(&mut self) -> Option<LowState>;
    /// Hands one command to the robot. A failure is counted in [`RobotLink::counters`] and
    /// returned as `false`; the tick never retries (the next tick sends a newer command).
    fn send(&mut self, cmd: &LowCmd) -> bool;
    fn counters(&self) -> LinkCounters;
}

/// What the loop needs of time.
///
/// Invariants: `now_ns` never decreases; after `sleep_until_ns(d)` returns, `now_ns() >= d`.
pub trait Clock {
    /// Monotonic time, ns.
    fn now_ns(&self) -> u64;
    /// Returns at or after `deadline_ns` (at once if it has passed).
    fn sleep_until_ns(&mut self, deadline_ns: u64);
}

/// A boxed clock is a clock (a test binary's wrapper around the daemon's).
impl<C: Clock + ?Sized> Clock for Box<C> {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        (**self).sleep_until_ns(deadline_ns)
    }
}

/// Time that moves only when told: sleeping jumps to the deadline. For lockstep runs and
/// tick-level tests, where a tick takes no time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ManualClock {
    now_ns: u64,
}

impl ManualClock {
    pub fn new(now_ns: u64) -> ManualClock {
        ManualClock { now_ns }
    }

    /// Moves time forward by `ns`.
    pub fn advance(&mut self, ns: u64) {
        self.now_ns = self.now_ns.saturating_add(ns);
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> u64 {
        self.now_ns
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        self.now_ns = self.now_ns.max(deadline_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_manual_clock_keeps_the_clock_invariants() {
        let mut c = ManualClock::new(10);
        c.sleep_until_ns(5);
        assert_eq!(c.now_ns(), 10, "never backwards");
        c.sleep_until_ns(1_000);
        assert_eq!(c.now_ns(), 1_000);
        c.advance(250);
        assert_eq!(c.now_ns(), 1_250);
    }
}
