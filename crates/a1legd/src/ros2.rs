//! The ROS 2 thread: a current-thread tokio runtime that runs the node's DDS spinner and,
//! between its steps, drains this thread's ring of the telemetry fan-out and publishes
//! ([`a1legd_ros2`]). Joint states at `ros2.rate_hz`; diagnostics at 10 Hz and whenever the
//! supervisor state, the mode or the fault changes. The RT loop never waits on DDS: the
//! recorder offers to the ring without waiting, and the writers fail at once when full.

use crate::fanout::{FEED_CAPACITY, Feed, FeedItem};
use a1legd_api::recording::TimeBase;
use a1legd_ros2::{Ros2Counters, Ros2Error, Ros2Node, Ros2Options};
use leg_loop::telemetry::Sample;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Sleep between two drains of the ring.
const POLL_INTERVAL: Duration = Duration::from_millis(2);
/// Ticks between two diagnostics when nothing changes (10 Hz at 1 kHz).
const DIAGNOSTICS_EVERY: u64 = 100;

/// How the ROS 2 side runs.
#[derive(Clone, Debug)]
pub struct Ros2BridgeOptions {
    pub node: Ros2Options,
    /// Ticks between two joint states.
    pub every: u64,
    /// The recorder's: stamps match the recording's log times.
    pub time_base: TimeBase,
}

/// The running ROS 2 side.
pub struct Ros2Bridge {
    stop: Arc<AtomicBool>,
    counters: Arc<Ros2Counters>,
    dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl Ros2Bridge {
    /// Joins the DDS domain (errors surface here) and starts the thread; returns the feed the
    /// recorder offers every drained item to.
    pub fn start(options: Ros2BridgeOptions) -> Result<(Ros2Bridge, Feed), Ros2Error> {
        let (feed, consumer, dropped) = Feed::ring(FEED_CAPACITY);
        let (node, spinner) = Ros2Node::new(options.node.clone())?;
        let counters = node.counters();
        let stop = Arc::new(AtomicBool::new(false));
        let publisher = Publisher {
            node,
            every: options.every.max(1),
            time_base: options.time_base,
            last: None,
        };
        let thread = std::thread::Builder::new()
            .name("a1legd-ros2".into())
            .stack_size(crate::rt::SERVICE_THREAD_STACK)
            .spawn({
                let stop = stop.clone();
                move || run(publisher, spinner, consumer, stop)
            })
            .map_err(|e| Ros2Error::Create {
                what: "the ROS 2 thread".into(),
                reason: e.to_string(),
            })?;
        let bridge = Ros2Bridge {
            stop,
            counters,
            dropped,
            thread: Some(thread),
        };
        Ok((bridge, feed))
    }

    /// Messages published and refused by a full writer, and items the ring dropped.
    pub fn counts(&self) -> (u64, u64, u64) {
        (
            self.counters.published.load(Ordering::Relaxed),
            self.counters.refused.load(Ordering::Relaxed),
            self.dropped.load(Ordering::Relaxed),
        )
    }

    /// Leaves the domain and joins the thread.
    pub fn stop(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Ros2Bridge {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

fn run(
    mut publisher: Publisher,
    spinner: ros2_client::Spinner,
    mut consumer: rtrb::Consumer<FeedItem>,
    stop: Arc<AtomicBool>,
) {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            tracing::error!(error = %e, "ROS 2 interface stopped: no runtime");
            return;
        }
    };
    runtime.block_on(async move {
        let spin = spinner.spin();
        tokio::pin!(spin);
        let mut interval = tokio::time::interval(POLL_INTERVAL);
        interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        while !stop.load(Ordering::Acquire) {
            tokio::select! {
                result = &mut spin => {
                    if let Err(e) = result {
                        tracing::error!(error = ?e, "ROS 2 spinner ended");
                    }
                    return;
                }
                _ = interval.tick() => publisher.drain(&mut consumer),
            }
        }
    });
}

struct Publisher {
    node: Ros2Node,
    every: u64,
    time_base: TimeBase,
    /// The last sample whose diagnostics went out.
    last: Option<Sample>,
}

impl Publisher {
    fn drain(&mut self, consumer: &mut rtrb::Consumer<FeedItem>) {
        while let Ok(item) = consumer.pop() {
            if let FeedItem::Sample { sample, .. } = item {
                self.publish(&sample);
            }
        }
    }

    fn publish(&mut self, s: &Sample) {
        let unix_ns = self.time_base.log_time(s.time_ns);
        if s.tick.is_multiple_of(self.every) {
            self.node.publish_sample(s, unix_ns);
        }
        let changed = self
            .last
            .is_none_or(|l| (l.state, l.mode, l.fault) != (s.state, s.mode, s.fault));
        if changed || s.tick.is_multiple_of(DIAGNOSTICS_EVERY) {
            self.node.publish_diagnostics(s, unix_ns, "config");
            self.last = Some(*s);
        }
    }
}
