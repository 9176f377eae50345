//! The ROS 2 thread: a current-thread tokio runtime that runs the node's DDS spinner and,
//! between its steps, drains this thread's ring of the telemetry fan-out and publishes
//! ([`a1legd_ros2`]). Joint states at `ros2.rate_hz`; diagnostics at 10 Hz and whenever the
//! supervisor state, the mode or the fault changes. The RT loop never waits on DDS: the
//! recorder offers to the ring without waiting, and the writers fail at once when full.
//!
//! Setpoints (when accepted) are taken without waiting, validated, and the newest valid one
//! is handed to the control plane at most every [`SETPOINT_INTERVAL`], which applies it like a
//! reload that moves the path: the loop ramps to its start, then follows it. A refused one is
//! counted and logged once per reason; it never reaches the loop.

use crate::control_plane::PlaneInfo;
use crate::fanout::{ConsumerThread, FEED_CAPACITY, Feed, FeedItem};
use crate::status::Command;
use a1legd_api::recording::TimeBase;
use a1legd_api::status::Ros2Counters as Ros2Status;
use a1legd_ros2::setpoints::{Refusal, SetpointLimits, path_from_positions, path_from_trajectory};
use a1legd_ros2::{Ros2Counters, Ros2Error, Ros2Node, Ros2Options, Setpoint};
use adaptive::reference::PathReference;
use adaptive::spline::SplinePath;
use leg_loop::telemetry::Sample;
use std::collections::HashSet;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// The path source the status and the diagnostics name while ROS 2 setpoints drive the leg.
pub const SOURCE: &str = "ros2";

/// Sleep between two drains of the ring.
const POLL_INTERVAL: Duration = Duration::from_millis(2);
/// Ticks between two diagnostics when nothing changes (10 Hz at 1 kHz).
const DIAGNOSTICS_EVERY: u64 = 100;
/// Least time between two setpoints handed on (a stream is thinned to its newest).
pub const SETPOINT_INTERVAL: Duration = Duration::from_millis(100);

/// How the ROS 2 side runs.
#[derive(Clone, Debug)]
pub struct Ros2BridgeOptions {
    pub node: Ros2Options,
    /// Ticks between two joint states.
    pub every: u64,
    /// How many legs are driven: a tick's joint states go out once all of them arrived.
    pub legs: usize,
    /// The recorder's: stamps match the recording's log times.
    pub time_base: TimeBase,
    /// What setpoints may ask for; `None`: none are accepted.
    pub setpoints: Option<SetpointLimits>,
    /// Where accepted setpoints go.
    pub commands: crossbeam_channel::Sender<Command>,
    /// What drives the path (the control plane keeps it), for the diagnostics.
    pub info: Arc<Mutex<PlaneInfo>>,
}

/// Setpoints seen by the ROS 2 side.
#[derive(Debug, Default)]
struct SetpointCounts {
    accepted: AtomicU64,
    refused: AtomicU64,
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
    writes: Arc<Ros2Counters>,
    setpoints: Arc<SetpointCounts>,
    dropped: Arc<AtomicU64>,
}

impl Ros2Stats {
    pub fn counters(&self) -> Ros2Status {
        Ros2Status {
            domain_id: self.domain_id,
            published: self.writes.published.load(Ordering::Relaxed),
            write_refused: self.writes.refused.load(Ordering::Relaxed),
            setpoints_accepted: self.setpoints.accepted.load(Ordering::Relaxed),
            setpoints_refused: self.setpoints.refused.load(Ordering::Acquire)
                + self.writes.undecodable.load(Ordering::Relaxed),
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
            limits: options.setpoints,
            commands: options.commands,
            info: options.info,
            counts: setpoints.clone(),
            pending: None,
            last_handed: None,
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
    legs: usize,
    /// The samples of the tick being gathered, in leg order.
    tick: Vec<Sample>,
    time_base: TimeBase,
    /// The last tick whose diagnostics went out (its legs' samples).
    last: Vec<Sample>,
    limits: Option<SetpointLimits>,
    commands: crossbeam_channel::Sender<Command>,
    info: Arc<Mutex<PlaneInfo>>,
    counts: Arc<SetpointCounts>,
    /// The newest valid setpoint not yet handed on.
    pending: Option<SplinePath>,
    last_handed: Option<Instant>,
    /// Refusal reasons already logged.
    logged: HashSet<&'static str>,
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

    fn take_setpoints(&mut self) {
        let Some(limits) = &self.limits else {
            return;
        };
        while let Some(setpoint) = self.node.take_setpoint() {
            let path = match &setpoint {
                Setpoint::Trajectory(m) => path_from_trajectory(m, limits),
                Setpoint::Positions(m) => path_from_positions(m, limits),
            };
            match path {
                Ok(p) => self.pending = Some(p),
                Err(refusal) => refuse(&self.counts, &mut self.logged, &refusal),
            }
        }
        let due = self
            .last_handed
            .is_none_or(|t| t.elapsed() >= SETPOINT_INTERVAL);
        if due && let Some(path) = self.pending.take() {
            let command = Command::Setpoints {
                path: PathReference::Points(Arc::new(path)),
                source: SOURCE,
            };
            if self.commands.send(command).is_ok() {
                self.counts.accepted.fetch_add(1, Ordering::Relaxed);
                self.last_handed = Some(Instant::now());
            }
        }
    }

    fn path_source(&self) -> String {
        let info = self.info.lock().unwrap_or_else(PoisonError::into_inner);
        if info.path_source.is_empty() {
            "config".to_string()
        } else {
            info.path_source.clone()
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
        let key = |s: &Sample| (s.leg, s.state, s.mode, s.fault);
        let changed = !self.last.iter().map(key).eq(legs.iter().map(key));
        if changed || first.tick.is_multiple_of(DIAGNOSTICS_EVERY) {
            let source = self.path_source();
            self.node.publish_diagnostics(legs, unix_ns, &source);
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
fn refuse(counts: &SetpointCounts, logged: &mut HashSet<&'static str>, refusal: &Refusal) {
    let text = refusal.to_string();
    if logged.insert(refusal.kind()) {
        tracing::warn!(
            reason = refusal.kind(),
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
