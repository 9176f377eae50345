//! One pass of the fan-out over the loop's rings: a batch of samples and setpoint records and
//! every pending event, handed to the sinks merged in log-time order.

use super::sink::{Drops, Sink};
use leg_loop::telemetry::{Event, Sample, SetpointRecord, TelemetryConsumer};
use std::sync::atomic::Ordering;

/// Samples drained at most at once.
const SAMPLE_BATCH: usize = 1024;
/// Setpoint records drained at most at once (four legs at 1 kHz for a quarter second).
const SETPOINT_BATCH: usize = 1024;

/// Which kind of item the merge hands on next; on a tie in time, in this order: an event,
/// then a point (it arrived before the tick that took it), then a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Next {
    Event,
    Setpoint,
    Sample,
}

/// The rings and what a pass drained from them (the buffers are reused).
pub(super) struct Drain {
    telemetry: TelemetryConsumer,
    samples: Vec<Sample>,
    events: Vec<Event>,
    /// Setpoint records drained and not handed on yet (those of a tick that may still be
    /// pushing its records stay here until a later tick shows).
    setpoints: Vec<SetpointRecord>,
    /// The records a pass hands on.
    released: Vec<SetpointRecord>,
    /// The newest tick a sample was drained of.
    newest_sample_tick: Option<u64>,
    /// The last passes: every record held back is handed on.
    pub flushing: bool,
}

impl Drain {
    pub fn new(telemetry: TelemetryConsumer) -> Drain {
        Drain {
            telemetry,
            samples: Vec::with_capacity(SAMPLE_BATCH),
            events: Vec::with_capacity(64),
            setpoints: Vec::with_capacity(SETPOINT_BATCH),
            released: Vec::with_capacity(SETPOINT_BATCH),
            newest_sample_tick: None,
            flushing: false,
        }
    }

    /// Drains at most one batch of samples and of setpoint records and all pending events,
    /// hands them to `sinks` in log-time order; returns how many items were drained.
    pub fn pass(&mut self, sinks: &mut [Box<dyn Sink>]) -> usize {
        let held = self.setpoints.len();
        let drained = self.collect();
        if drained == 0 && !(self.flushing && held > 0) {
            return 0;
        }
        if let Some(tick) = self.samples.iter().map(|s| s.tick).max() {
            self.newest_sample_tick = self.newest_sample_tick.max(Some(tick));
        }
        self.release_setpoints();
        // Events from the control plane may be older than the newest sample; merge by time
        // so streaming readers see log times in order.
        self.events.sort_by_key(|e| e.time_ns);
        self.hand_on(sinks);
        self.samples.clear();
        self.events.clear();
        self.released.clear();
        drained
    }

    /// Pops into the buffers; returns how many items were popped.
    fn collect(&mut self) -> usize {
        let before = self.samples.len() + self.events.len() + self.setpoints.len();
        while self.samples.len() < SAMPLE_BATCH {
            match self.telemetry.samples.pop() {
                Ok(s) => self.samples.push(s),
                Err(_) => break,
            }
        }
        while let Ok(e) = self.telemetry.rt_events.pop() {
            self.events.push(e);
        }
        while let Ok(e) = self.telemetry.events.try_recv() {
            self.events.push(e);
        }
        let limit = self.setpoints.len() + SETPOINT_BATCH;
        while self.setpoints.len() < limit {
            match self.telemetry.setpoints.pop() {
                Ok(r) => self.setpoints.push(r),
                Err(_) => break,
            }
        }
        self.samples.len() + self.events.len() + self.setpoints.len() - before
    }

    /// Every sink gets every item of the pass, the earliest first.
    fn hand_on(&self, sinks: &mut [Box<dyn Sink>]) {
        let drops = Drops {
            samples: self.telemetry.dropped.samples.load(Ordering::Relaxed),
            events: self.telemetry.dropped.events.load(Ordering::Relaxed),
        };
        let (events, points, samples) = (&self.events, &self.released, &self.samples);
        let (mut ei, mut pi, mut si) = (0, 0, 0);
        loop {
            let next = [
                (events.get(ei).map(|e| e.time_ns), Next::Event),
                (points.get(pi).map(|p| p.arrival_ns), Next::Setpoint),
                (samples.get(si).map(|s| s.time_ns), Next::Sample),
            ]
            .into_iter()
            .filter_map(|(t, next)| Some((t?, next)))
            .min();
            let Some((_, next)) = next else {
                break;
            };
            for sink in sinks.iter_mut() {
                match next {
                    Next::Event => sink.event(&events[ei]),
                    Next::Setpoint => sink.setpoint(&points[pi]),
                    Next::Sample => sink.sample(&samples[si], drops),
                }
            }
            match next {
                Next::Event => ei += 1,
                Next::Setpoint => pi += 1,
                Next::Sample => si += 1,
            }
        }
    }

    /// Moves the held setpoint records that are complete to `released`, in arrival order.
    /// The loop pushes a tick's records after its samples, one by one: once a record or a
    /// sample of a later tick is seen, that tick's records are all in, and the points a later
    /// tick takes arrived later. Handing a tick's records on only then keeps `/setpoints` in
    /// log-time order across passes.
    fn release_setpoints(&mut self) {
        let later = self
            .setpoints
            .iter()
            .map(|r| r.tick)
            .max()
            .max(self.newest_sample_tick);
        let all = self.flushing;
        let released = &mut self.released;
        self.setpoints.retain(|r| {
            let complete = all || later.is_some_and(|t| r.tick < t);
            if complete {
                released.push(*r);
            }
            !complete
        });
        // Stable: a message's points (one arrival) keep the loop's leg order.
        self.released.sort_by_key(|r| r.arrival_ns);
    }

    /// Whether every producer is gone and nothing is left (then the run is over).
    pub fn producers_gone(&mut self) -> bool {
        let t = &self.telemetry;
        if !(t.samples.is_abandoned()
            && t.rt_events.is_abandoned()
            && t.setpoints.is_abandoned()
            && t.samples.is_empty()
            && t.rt_events.is_empty()
            && t.setpoints.is_empty())
        {
            return false;
        }
        match self.telemetry.events.try_recv() {
            Err(crossbeam_channel::TryRecvError::Disconnected) => true,
            Err(crossbeam_channel::TryRecvError::Empty) => false,
            Ok(e) => {
                // Keep it for the next pass.
                self.events.push(e);
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use a1_proto::Leg;
    use leg_loop::names::PathSource;
    use leg_loop::telemetry;

    /// Tick `k`'s points, one per leg, RL's arriving before FR's though the loop records FR
    /// first.
    fn points(k: u64) -> Vec<SetpointRecord> {
        [Leg::FR, Leg::RL]
            .into_iter()
            .enumerate()
            .map(|(i, leg)| SetpointRecord {
                tick: k,
                leg,
                source: PathSource::Local,
                arrival_ns: k * 1_000_000 + 100_000 * (1 - i as u64),
                due_ns: k * 1_000_000,
                q: [0.0, 0.6, -1.3],
                dq: None,
                ddq: None,
                jump: false,
                latency_ns: 0,
            })
            .collect()
    }

    #[test]
    fn a_tick_whose_records_may_still_come_is_held_until_a_later_tick_shows() {
        let (_rt, consumer, _events_tx) = telemetry::channel(8, 4);
        let mut w = Drain::new(consumer);
        let (a, b) = (points(100), points(102));
        // Tick 100's two records and the first of tick 102's: the loop may be pushing the
        // second.
        w.setpoints = vec![a[0], a[1], b[0]];
        w.release_setpoints();
        // Tick 100's, in arrival order (RL's came first); tick 102's kept.
        assert_eq!(w.released, [a[1], a[0]]);
        assert_eq!(w.setpoints, [b[0]]);
        w.released.clear();
        // Nothing new: still held.
        w.release_setpoints();
        assert!(w.released.is_empty());
        // A sample of a later tick: tick 102's records are all in.
        w.newest_sample_tick = Some(103);
        w.setpoints.push(b[1]);
        w.release_setpoints();
        assert_eq!(w.released, [b[1], b[0]]);
        assert!(w.setpoints.is_empty());
        w.released.clear();
        // The last passes hand on whatever is held.
        let c = points(104);
        w.setpoints = c.clone();
        w.flushing = true;
        w.release_setpoints();
        assert_eq!(w.released, [c[1], c[0]]);
        assert!(w.setpoints.is_empty());
    }
}
