//! The ROS 2 thread: a current-thread tokio runtime that runs the node's DDS spinner and,
//! between its steps, drains this thread's ring of the telemetry fan-out and publishes
//! ([`a1legd_ros2`]). Joint states at `ros2.rate_hz`; diagnostics at 10 Hz and whenever the
//! supervisor state, the mode or the fault changes. The RT loop never waits on DDS: the
//! recorder offers to the ring without waiting, and the writers fail at once when full.
//!
//! Setpoints (when accepted) are taken as they arrive, stamped with their arrival on the
//! loop's clock, validated into points of the setpoint stream and offered to the loop's ring
//! without waiting: the loop follows them when ROS 2 is a leg's source. A refused message is
//! counted by reason and logged once per reason; it never reaches the loop.

use crate::fanout::{ConsumerThread, FEED_CAPACITY, Feed, FeedItem};
use a1legd_api::recording::TimeBase;
use a1legd_api::status::Ros2Counters;
use a1legd_ros2::setpoints::{Refusal, sample_from_commands, samples_from_trajectory};
use a1legd_ros2::{Ros2Error, Ros2Node, Ros2Options, Setpoint, WriterCounters};
use leg_loop::names::SetpointRefusal;
use leg_loop::stream::{SETPOINT_REFUSALS, SetpointLimits, SetpointSender};
use leg_loop::telemetry::Sample;
use std::collections::HashSet;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

/// Wait between two drains of the ring and the setpoint readers when nothing arrives.
const POLL_INTERVAL: Duration = Duration::from_millis(2);
/// Setpoint readers are polled this often: a message is stamped as arrived when it is read,
/// at most this long after DDS delivered it (the latency figures leave this out).
const SETPOINT_POLL: Duration = Duration::from_micros(500);
/// Ticks between two diagnostics when nothing changes (10 Hz at 1 kHz).
const DIAGNOSTICS_EVERY: u64 = 100;

/// How the ROS 2 side runs.
pub struct Ros2BridgeOptions {
    pub node: Ros2Options,
    /// Ticks between two joint states.
    pub every: u64,
    /// How many legs are driven: a tick's joint states go out once all of them arrived.
    pub legs: usize,
    /// The recorder's: stamps match the recording's log times.
    pub time_base: TimeBase,
    /// What setpoints may ask for and the loop's ring for them; `None`: none are accepted.
    pub setpoints: Option<(SetpointLimits, SetpointSender)>,
}

/// Setpoints seen by the ROS 2 side.
#[derive(Debug, Default)]
struct SetpointCounts {
    /// Messages whose points were all offered to the loop.
    accepted: AtomicU64,
    refused: AtomicU64,
    by_reason: [AtomicU64; SETPOINT_REFUSALS],
    /// Points the loop's ring had no room for.
    ring_full: AtomicU64,
    last_refusal: Mutex<Option<String>>,
}

/// The running ROS 2 side.
pub struct Ros2Bridge {
    stats: Arc<Ros2Stats>,
    thread: ConsumerThread,
}

/// The ROS 2 side's counters, for the status socket.
#[derive(Debug)]
pub struct Ros2Stats {
    domain_id: u16,
    writes: Arc<WriterCounters>,
    setpoints: Arc<SetpointCounts>,
    dropped: Arc<AtomicU64>,
}

impl Ros2Stats {
    pub fn counters(&self) -> Ros2Counters {
        Ros2Counters {
            domain_id: self.domain_id,
            published: self.writes.published.load(Ordering::Relaxed),
            write_refused: self.writes.refused.load(Ordering::Relaxed),
            setpoints_accepted: self.setpoints.accepted.load(Ordering::Relaxed),
            setpoints_refused: self.setpoints.refused.load(Ordering::Acquire)
                + self.writes.undecodable.load(Ordering::Relaxed),
            setpoint_refusals: SetpointRefusal::ALL
                .iter()
                .zip(&self.setpoints.by_reason)
                .map(|(r, n)| (r.as_str().to_string(), n.load(Ordering::Relaxed)))
                .filter(|(_, n)| *n > 0)
                .collect(),
            setpoints_ring_full: self.setpoints.ring_full.load(Ordering::Relaxed),
            last_refusal: self
                .setpoints
                .last_refusal
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .clone(),
            dropped: self.dropped.load(Ordering::Relaxed),
        }
    }
}

impl crate::status::StatusPart for Ros2Stats {
    fn report(&self, response: &mut a1legd_api::status::Response) {
        response.ros2 = Some(self.counters());
    }
}

impl Ros2Bridge {
    /// Joins the DDS domain (errors surface here) and starts the thread; returns the feed the
    /// recorder offers every drained item to.
    pub fn start(options: Ros2BridgeOptions) -> Result<(Ros2Bridge, Feed), Ros2Error> {
        let (feed, consumer, dropped) = Feed::ring(FEED_CAPACITY);
        let (node, spinner) = Ros2Node::new(options.node.clone())?;
        let counters = node.counters();
        let setpoints = Arc::new(SetpointCounts::default());
        let domain_id = options.node.domain_id;
        let publisher = Publisher {
            node,
            every: options.every.max(1),
            legs: options.legs.max(1),
            tick: Vec::with_capacity(4),
            time_base: options.time_base,
            last: Vec::with_capacity(4),
            setpoints: options.setpoints,
            counts: setpoints.clone(),
            logged: HashSet::new(),
        };
        let thread = ConsumerThread::spawn("a1legd-ros2", move |stop| {
            run(publisher, spinner, consumer, stop)
        })
        .map_err(|e| Ros2Error::Create {
            what: "the ROS 2 thread".into(),
            reason: e.to_string(),
        })?;
        let bridge = Ros2Bridge {
            stats: Arc::new(Ros2Stats {
                domain_id,
                writes: counters,
                setpoints,
                dropped,
            }),
            thread,
        };
        Ok((bridge, feed))
    }

    /// Counters, shareable with the status server.
    pub fn stats(&self) -> Arc<Ros2Stats> {
        self.stats.clone()
    }

    /// Leaves the domain and joins the thread.
    pub fn stop(self) {
        self.thread.stop();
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
        let poll = if publisher.setpoints.is_some() {
            SETPOINT_POLL
        } else {
            POLL_INTERVAL
        };
        let mut interval = tokio::time::interval(poll);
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
    legs: usize,
    /// The samples of the tick being gathered, in leg order.
    tick: Vec<Sample>,
    time_base: TimeBase,
    /// The last tick whose diagnostics went out (its legs' samples).
    last: Vec<Sample>,
    setpoints: Option<(SetpointLimits, SetpointSender)>,
    counts: Arc<SetpointCounts>,
    /// Refusal reasons already logged.
    logged: HashSet<SetpointRefusal>,
}

impl Publisher {
    fn drain(&mut self, consumer: &mut rtrb::Consumer<FeedItem>) {
        while let Ok(item) = consumer.pop() {
            if let FeedItem::Sample { sample, .. } = item {
                self.gather(sample);
            }
        }
        self.take_setpoints();
    }

    /// Every setpoint message that arrived, checked and offered to the loop as it comes.
    fn take_setpoints(&mut self) {
        let Some((limits, sender)) = self.setpoints.as_mut() else {
            return;
        };
        while let Some(setpoint) = self.node.take_setpoint() {
            // The arrival, first: the generator runs the points from it.
            let arrival_ns = crate::rt::monotonic_ns();
            let samples = match &setpoint {
                Setpoint::Trajectory(m) => samples_from_trajectory(m, limits, arrival_ns),
                Setpoint::Positions(m) => {
                    sample_from_commands(m, limits, arrival_ns).map(|s| vec![s])
                }
            };
            let samples = match samples {
                Ok(s) => s,
                Err(refusal) => {
                    refuse(&self.counts, &mut self.logged, &refusal);
                    continue;
                }
            };
            if sender.room() < samples.len() {
                // All of a trajectory or none of it: half a path is not the one sent.
                self.counts
                    .ring_full
                    .fetch_add(samples.len() as u64, Ordering::Relaxed);
                continue;
            }
            for s in samples {
                sender.offer(s);
            }
            self.counts.accepted.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn gather(&mut self, sample: Sample) {
        if gather(&mut self.tick, self.legs, sample) {
            let legs = std::mem::take(&mut self.tick);
            self.publish(&legs);
            self.tick = legs;
            self.tick.clear();
        }
    }

    fn publish(&mut self, legs: &[Sample]) {
        let Some(first) = legs.first() else {
            return;
        };
        let unix_ns = self.time_base.log_time(first.time_ns);
        if first.tick.is_multiple_of(self.every) {
            self.node.publish_sample(legs, unix_ns);
        }
        let key = |s: &Sample| (s.leg, s.state, s.mode, s.fault, s.source);
        let changed = !self.last.iter().map(key).eq(legs.iter().map(key));
        if changed || first.tick.is_multiple_of(DIAGNOSTICS_EVERY) {
            self.node.publish_diagnostics(legs, unix_ns);
            self.last.clear();
            self.last.extend_from_slice(legs);
        }
    }
}

/// Collects one tick's legs into `tick`; true once all `legs` driven legs' samples of the
/// tick are in. A tick the fan-out lost a leg of is dropped when the next one begins: its
/// names and values would not match.
fn gather(tick: &mut Vec<Sample>, legs: usize, sample: Sample) -> bool {
    if tick.first().is_some_and(|s| s.tick != sample.tick) {
        tick.clear();
    }
    tick.push(sample);
    tick.len() == legs
}

/// Counts a refused setpoint and logs its reason the first time it is seen.
fn refuse(counts: &SetpointCounts, logged: &mut HashSet<SetpointRefusal>, refusal: &Refusal) {
    let text = refusal.to_string();
    counts.by_reason[refusal.kind as usize].fetch_add(1, Ordering::Relaxed);
    if logged.insert(refusal.kind) {
        tracing::warn!(
            reason = refusal.kind.as_str(),
            "ROS 2 setpoint refused: {text} (logged once per reason; counted in the status)"
        );
    }
    // The reason first, then the count: a status that shows this refusal counted names it.
    *counts
        .last_refusal
        .lock()
        .unwrap_or_else(PoisonError::into_inner) = Some(text);
    counts.refused.fetch_add(1, Ordering::Release);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tick_goes_out_once_every_leg_is_in_and_a_torn_tick_is_dropped() {
        let sample = |tick, leg| Sample {
            tick,
            leg,
            ..Sample::default()
        };
        let mut tick = Vec::new();
        use a1_proto::Leg::*;
        assert!(!gather(&mut tick, 2, sample(1, FR)));
        assert!(gather(&mut tick, 2, sample(1, RL)));
        tick.clear();
        // Tick 2 lost RL in the fan-out: tick 3 starts afresh.
        assert!(!gather(&mut tick, 2, sample(2, FR)));
        assert!(!gather(&mut tick, 2, sample(3, FR)));
        assert!(gather(&mut tick, 2, sample(3, RL)));
        assert_eq!(
            tick.iter().map(|s| (s.tick, s.leg)).collect::<Vec<_>>(),
            [(3, FR), (3, RL)]
        );
    }
}
