//! The live view: a Foxglove WebSocket server (the official SDK, subprotocol
//! `foxglove.sdk.v1`) on its own thread, publishing the channels a recording has
//! ([`a1legd_api::recording::channels`]), with the same schemas and log times.
//!
//! It is fed by the recorder's fan-out through a wait-free ring ([`LiveFeed`]): the recorder
//! never waits on it, and when this thread falls behind the ring drops and counts. Each
//! client gets the SDK's bounded backlog ([`BACKLOG_MESSAGES`]); a client that stops reading
//! loses its oldest messages, and nothing grows without bound. Nothing a client sends can
//! reach the loop: the server advertises no client publishing, services or parameters.

pub mod server;

pub use server::{LiveError, LiveOptions, LiveStats, LiveView};

use leg_loop::telemetry::{Event, Sample};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Items the feed ring holds: one second of samples at 1 kHz, while the live thread drains
/// every [`server::POLL_INTERVAL`].
pub const FEED_CAPACITY: usize = 1024;
/// Messages the SDK queues per client before it drops the oldest.
pub const BACKLOG_MESSAGES: usize = 1024;

/// What the recorder hands on: a drained sample (with the drop counters of the moment, as
/// `/timing` carries them) or an event.
// Items live by value in the preallocated ring: boxing the sample would allocate per item.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
pub(crate) enum LiveItem {
    Sample {
        sample: Sample,
        samples_dropped: u64,
        events_dropped: u64,
    },
    Event(Event),
}

/// The recorder's side of the live view's ring.
pub struct LiveFeed {
    items: rtrb::Producer<LiveItem>,
    dropped: Arc<AtomicU64>,
}

impl std::fmt::Debug for LiveFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveFeed")
            .field("free", &self.items.slots())
            .field("dropped", &self.dropped.load(Ordering::Relaxed))
            .finish()
    }
}

impl LiveFeed {
    pub(crate) fn ring(capacity: usize) -> (LiveFeed, rtrb::Consumer<LiveItem>, Arc<AtomicU64>) {
        let (items, consumer) = rtrb::RingBuffer::new(capacity.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        let feed = LiveFeed {
            items,
            dropped: dropped.clone(),
        };
        (feed, consumer, dropped)
    }

    pub fn offer_sample(&mut self, sample: &Sample, samples_dropped: u64, events_dropped: u64) {
        self.offer(LiveItem::Sample {
            sample: *sample,
            samples_dropped,
            events_dropped,
        });
    }

    pub fn offer_event(&mut self, event: &Event) {
        self.offer(LiveItem::Event(*event));
    }

    fn offer(&mut self, item: LiveItem) {
        if self.items.push(item).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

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
    fn a_full_feed_drops_and_counts_without_waiting() {
        let (mut feed, mut consumer, dropped) = LiveFeed::ring(2);
        for tick in 0..5 {
            feed.offer_sample(
                &Sample {
                    tick,
                    ..Sample::default()
                },
                0,
                0,
            );
        }
        assert_eq!(dropped.load(Ordering::Relaxed), 3);
        // The two oldest stay, in order: the live view shows a gap, never a reordering.
        let ticks: Vec<u64> = std::iter::from_fn(|| consumer.pop().ok())
            .map(|i| match i {
                LiveItem::Sample { sample, .. } => sample.tick,
                LiveItem::Event(e) => e.tick,
            })
            .collect();
        assert_eq!(ticks, [0, 1]);
    }

    #[test]
    fn rates_pick_every_nth_tick() {
        let due: Vec<u64> = (0..25).filter(|&t| LiveRates::due(10, t)).collect();
        assert_eq!(due, [0, 10, 20]);
        assert!((0..5).all(|t| LiveRates::due(1, t)));
        // A zero (refused by the config) never divides by zero here.
        assert!(LiveRates::due(0, 7));
    }
}
