//! A sink for a consumer on its own thread (the live view, the ROS 2 interface): the fan-out
//! offers each item to the consumer's wait-free ring. An offer never waits: a full ring
//! drops the item and counts it, so a consumer that falls behind costs the fan-out nothing.

use super::sink::{Drops, Sink};
use leg_loop::telemetry::{Event, Sample};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

/// Items a consumer's ring holds: half a second of one leg's samples (an eighth of four
/// legs'); the consumers drain every few milliseconds, and each item is 672 B of locked
/// memory (1024 were 672 KiB).
pub const FEED_CAPACITY: usize = 512;

/// What a feed hands on: a drained sample (with the drop counters of the moment, as
/// `/timing` carries them) or an event.
// Items live by value in the preallocated ring: boxing the sample would allocate per item.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
pub enum FeedItem {
    Sample {
        sample: Sample,
        samples_dropped: u64,
        events_dropped: u64,
    },
    Event(Event),
}

/// The fan-out's side of one consumer's ring.
pub struct Feed {
    items: rtrb::Producer<FeedItem>,
    dropped: Arc<AtomicU64>,
}

impl std::fmt::Debug for Feed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Feed")
            .field("free", &self.items.slots())
            .field("dropped", &self.dropped.load(Ordering::Relaxed))
            .finish()
    }
}

impl Feed {
    pub fn ring(capacity: usize) -> (Feed, rtrb::Consumer<FeedItem>, Arc<AtomicU64>) {
        let (items, consumer) = rtrb::RingBuffer::new(capacity.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        let feed = Feed {
            items,
            dropped: dropped.clone(),
        };
        (feed, consumer, dropped)
    }

    fn offer(&mut self, item: FeedItem) {
        if self.items.push(item).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl Sink for Feed {
    fn sample(&mut self, sample: &Sample, drops: Drops) {
        self.offer(FeedItem::Sample {
            sample: *sample,
            samples_dropped: drops.samples,
            events_dropped: drops.events,
        });
    }

    fn event(&mut self, event: &Event) {
        self.offer(FeedItem::Event(*event));
    }
}

/// A consumer's thread: its body runs until the flag it is given is set, by [`Self::stop`]
/// or by dropping this, which then joins it.
pub struct ConsumerThread {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl ConsumerThread {
    pub fn spawn(
        name: &str,
        body: impl FnOnce(Arc<AtomicBool>) + Send + 'static,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let thread = std::thread::Builder::new()
            .name(name.into())
            .stack_size(crate::rt::SERVICE_THREAD_STACK)
            .spawn({
                let stop = stop.clone();
                move || body(stop)
            })?;
        Ok(ConsumerThread {
            stop,
            thread: Some(thread),
        })
    }

    /// The flag, to end the thread from elsewhere (the last gasp, which cannot own this).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    /// Sets the flag and joins the thread; `false` if the thread panicked.
    pub fn stop(mut self) -> bool {
        self.stop_and_join()
    }

    fn stop_and_join(&mut self) -> bool {
        self.stop.store(true, Ordering::Release);
        self.thread.take().is_none_or(|t| t.join().is_ok())
    }
}

impl Drop for ConsumerThread {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_feed_drops_and_counts_without_waiting() {
        let (mut feed, mut consumer, dropped) = Feed::ring(2);
        for tick in 0..5 {
            feed.sample(
                &Sample {
                    tick,
                    ..Sample::default()
                },
                Drops::default(),
            );
        }
        assert_eq!(dropped.load(Ordering::Relaxed), 3);
        // The two oldest stay, in order: the live view shows a gap, never a reordering.
        let ticks: Vec<u64> = std::iter::from_fn(|| consumer.pop().ok())
            .map(|i| match i {
                FeedItem::Sample { sample, .. } => sample.tick,
                FeedItem::Event(e) => e.tick,
            })
            .collect();
        assert_eq!(ticks, [0, 1]);
    }
}
