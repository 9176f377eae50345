//! The live view: a Foxglove WebSocket server (the official SDK, subprotocol
//! `foxglove.sdk.v1`) on its own thread, publishing the channels a recording has
//! ([`a1legd_api::recording::channels`]), with the same schemas and log times.
//!
//! It is fed by the recorder's fan-out through a wait-free ring ([`crate::fanout::Feed`]): the recorder
//! never waits on it, and when this thread falls behind the ring drops and counts. Each
//! client gets the SDK's bounded backlog ([`BACKLOG_MESSAGES`]); a client that stops reading
//! loses its oldest messages, and nothing grows without bound. Nothing a client sends can
//! reach the loop: the server advertises no client publishing, services or parameters.

pub mod server;

pub use server::{LiveError, LiveOptions, LiveStats, LiveView};

/// Messages the SDK queues per client before it drops the oldest.
pub const BACKLOG_MESSAGES: usize = 1024;

/// How often each kind of message is published, in ticks (1 = every tick).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LiveRates {
    /// `/state`, `/command` and `/timing`.
    pub state_every: u64,
    /// `/estimates`.
    pub estimates_every: u64,
    /// `/tf`.
    pub transforms_every: u64,
}

impl LiveRates {
    fn due(every: u64, tick: u64) -> bool {
        tick.is_multiple_of(every.max(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_pick_every_nth_tick() {
        let due: Vec<u64> = (0..25).filter(|&t| LiveRates::due(10, t)).collect();
        assert_eq!(due, [0, 10, 20]);
        assert!((0..5).all(|t| LiveRates::due(1, t)));
        // A zero (refused by the config) never divides by zero here.
        assert!(LiveRates::due(0, 7));
    }
}
