//! The recorder thread: drains the RT loop's telemetry rings into an MCAP recording.
//!
//! The RT loop pushes samples and events into wait-free SPSC rings and never waits; when the
//! recorder falls behind, the rings fill and the loop drops and counts (see
//! [`leg_loop::telemetry`]). This thread polls the rings every few milliseconds, writes each
//! sample to four JSON channels, each event to `/events` and each streamed point a leg took to
//! `/setpoints` ([`a1legd_api::recording::channels`]), closes a chunk
//! every `flush_interval` so the file on disk is never far behind, and on stop drains what
//! is left and writes the summary and footer ([`a1legd_api::recording::writer`]). A write error (disk full) ends
//! the recording, not the daemon: the thread keeps draining so the RT loop's rings never
//! stay full, and the error shows in the status. When the loop is dead and the orderly stop
//! never comes, the last-gasp watchdog ends the recording the same way through a
//! [`FinishHandle`], with a bounded wait.
//!
//! The recorder is also the telemetry fan-out: every sample and event it drains is offered,
//! in the same time order, to each consumer's ring ([`crate::fanout::Feed`]: the live view,
//! the ROS 2 interface), which drops
//! and counts when the live view falls behind. The RT loop pushes once, whatever listens.
//! Setpoint records only go to the file: the feeds have no use for them.
//!
//! Each run writes one file, `<dir>/<prefix>-YYYYMMDDTHHMMSSZ.mcap`. Besides the tick data it
//! holds the leg's frame transforms (`/tf`, every [`TRANSFORMS_EVERY`] ticks) and the display
//! URDF (`/robot_description`, once), so a recording opens in Foxglove as the live view does.

use crate::fanout::Feed;
use a1legd_api::recording::estimate_error::LegTruths;
use a1legd_api::recording::robot_view::RobotView;
use a1legd_api::recording::writer;
pub use a1legd_api::recording::{
    McapRecording, RecorderCounters, RecordingError, RecordingSummary, TimeBase,
};

use leg_loop::telemetry::{DropCounters, Event, Sample, SetpointRecord, TelemetryConsumer};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How the recorder runs.
#[derive(Debug)]
pub struct RecorderConfig {
    /// Directory for the recordings (created if missing); `None` drains the rings without
    /// recording (the latest sample and the counters stay available).
    pub dir: Option<PathBuf>,
    /// File name prefix.
    pub prefix: String,
    /// Close a chunk and hand it to the OS at least this often.
    pub flush_interval: Duration,
    /// Sleep between drains when the rings are empty. With 4096 samples of ring at 1 kHz,
    /// anything well below 4 s keeps up.
    pub poll_interval: Duration,
    /// Written into the file's `a1legd` metadata record (config path, mode, host, ...).
    pub metadata: BTreeMap<String, String>,
    /// The leg's transforms and URDF go into the recording when set.
    pub view: Option<RobotView>,
    /// Where every drained sample and event is offered next (the live view, ROS 2).
    pub feeds: Vec<Feed>,
    /// The truth `/estimates` takes the estimates' error against, when known.
    pub truth: LegTruths,
}

/// Setpoint records drained at most at once (four legs at 1 kHz for a quarter second).
const SETPOINT_BATCH: usize = 1024;

/// Which kind of item the merge of a drain writes next.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Next {
    Event,
    Setpoint,
    Sample,
}

/// Ticks between two `/tf` messages in a recording (100 Hz at 1 kHz: a 3D view needs no
/// more, the joint plots have every tick).
pub const TRANSFORMS_EVERY: u64 = 10;

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            dir: None,
            prefix: "a1legd".to_string(),
            flush_interval: Duration::from_secs(1),
            poll_interval: Duration::from_millis(5),
            metadata: BTreeMap::new(),
            view: None,
            feeds: Vec::new(),
            truth: Default::default(),
        }
    }
}

/// Counters shared between the recorder thread and status readers.
#[derive(Debug)]
pub struct RecorderStats {
    samples_written: AtomicU64,
    events_written: AtomicU64,
    setpoints_written: AtomicU64,
    samples_not_recorded: AtomicU64,
    bytes: Mutex<Option<Arc<AtomicU64>>>,
    dropped: Arc<DropCounters>,
    info: Mutex<FileInfo>,
    latest: Mutex<Option<Sample>>,
}

#[derive(Debug, Default, Clone)]
struct FileInfo {
    path: Option<PathBuf>,
    recording: bool,
    finished: bool,
    error: Option<String>,
}

impl RecorderStats {
    fn new(dropped: Arc<DropCounters>) -> Self {
        RecorderStats {
            samples_written: AtomicU64::new(0),
            events_written: AtomicU64::new(0),
            setpoints_written: AtomicU64::new(0),
            samples_not_recorded: AtomicU64::new(0),
            bytes: Mutex::new(None),
            dropped,
            info: Mutex::new(FileInfo::default()),
            latest: Mutex::new(None),
        }
    }

    /// A snapshot of the counters.
    pub fn counters(&self) -> RecorderCounters {
        let info = self
            .info
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        let bytes = self
            .bytes
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .as_ref()
            .map_or(0, |b| b.load(Ordering::Relaxed));
        RecorderCounters {
            recording: info.recording,
            path: info.path.map(|p| p.display().to_string()),
            finished: info.finished,
            samples_written: self.samples_written.load(Ordering::Relaxed),
            events_written: self.events_written.load(Ordering::Relaxed),
            setpoints_written: self.setpoints_written.load(Ordering::Relaxed),
            bytes_written: bytes,
            samples_dropped: self.dropped.samples.load(Ordering::Relaxed),
            events_dropped: self.dropped.events.load(Ordering::Relaxed),
            setpoints_dropped: self.dropped.setpoints.load(Ordering::Relaxed),
            samples_not_recorded: self.samples_not_recorded.load(Ordering::Relaxed),
            error: info.error,
        }
    }

    /// The newest sample the recorder has drained (for status lines and the status
    /// socket; at most one poll interval old while the loop runs).
    pub fn latest_sample(&self) -> Option<Sample> {
        *self.latest.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn set_info(&self, f: impl FnOnce(&mut FileInfo)) {
        f(&mut self.info.lock().unwrap_or_else(PoisonError::into_inner));
    }
}

/// How the recorder thread ended, as [`FinishHandle::finish_within`] reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FinishOutcome {
    /// The rings were drained and the summary and footer written (and synced).
    Finished(RecordingSummary),
    /// Recording is disabled: the thread only drained the rings.
    NotRecording,
    /// The file could not be finished, or recording had already stopped on an error.
    Failed(String),
    /// The thread was still draining or writing when the wait ended.
    TimedOut,
}

/// Where the recorder thread leaves its [`FinishOutcome`].
#[derive(Debug, Default)]
struct Ended {
    outcome: Mutex<Option<FinishOutcome>>,
    changed: Condvar,
}

/// Lets a thread other than the [`Recorder`]'s owner end the recording: the last-gasp
/// watchdog, when the loop is dead and the orderly [`Recorder::stop`] will never run.
#[derive(Debug, Clone)]
pub struct FinishHandle {
    stop: Arc<AtomicBool>,
    ended: Arc<Ended>,
}

impl FinishHandle {
    /// Asks the recorder thread to drain the rings and finish the file, and waits at most
    /// `timeout` for it. Samples the RT loop pushes after the request may be left out.
    pub fn finish_within(&self, timeout: Duration) -> FinishOutcome {
        self.stop.store(true, Ordering::Release);
        let outcome = self
            .ended
            .outcome
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        let (outcome, _) = self
            .ended
            .changed
            .wait_timeout_while(outcome, timeout, |o| o.is_none())
            .unwrap_or_else(PoisonError::into_inner);
        outcome.clone().unwrap_or(FinishOutcome::TimedOut)
    }
}

/// The running recorder thread.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    ended: Arc<Ended>,
    stats: Arc<RecorderStats>,
    path: Option<PathBuf>,
    thread: Option<JoinHandle<Result<Option<RecordingSummary>, RecordingError>>>,
}

impl Recorder {
    /// Creates the recording file (errors surface here, before the loop starts) and starts
    /// the thread draining `telemetry`.
    pub fn start(
        config: RecorderConfig,
        telemetry: TelemetryConsumer,
    ) -> Result<Recorder, RecordingError> {
        Self::start_with_time_base(config, telemetry, TimeBase::from_system_clocks())
    }

    /// [`Self::start`] with an explicit time base (tests, offline tools).
    pub fn start_with_time_base(
        config: RecorderConfig,
        telemetry: TelemetryConsumer,
        time_base: TimeBase,
    ) -> Result<Recorder, RecordingError> {
        let stats = Arc::new(RecorderStats::new(telemetry.dropped.clone()));
        let mut recording = match &config.dir {
            Some(dir) => Some(writer::create_in_dir(
                dir,
                &config.prefix,
                time_base,
                &config.metadata,
            )?),
            None => None,
        };
        if let Some(r) = recording.as_mut() {
            r.set_estimate_truth(config.truth.clone());
        }
        let path = recording.as_ref().map(|r| r.path().to_path_buf());
        if let Some(r) = &recording {
            *stats.bytes.lock().unwrap_or_else(PoisonError::into_inner) = Some(r.bytes_counter());
            stats.set_info(|i| {
                i.path = Some(r.path().to_path_buf());
                i.recording = true;
            });
        }
        let stop = Arc::new(AtomicBool::new(false));
        let ended = Arc::new(Ended::default());
        let worker = Worker {
            telemetry,
            recording,
            stats: stats.clone(),
            stop: stop.clone(),
            ended: ended.clone(),
            flush_interval: config.flush_interval,
            poll_interval: config.poll_interval,
            samples: Vec::with_capacity(1024),
            events: Vec::with_capacity(64),
            setpoints: Vec::with_capacity(SETPOINT_BATCH),
            released: Vec::with_capacity(SETPOINT_BATCH),
            newest_sample_tick: None,
            flushing: false,
            view: config.view,
            described: false,
            feeds: config.feeds,
        };
        let thread = std::thread::Builder::new()
            .name("a1legd-recorder".into())
            .stack_size(crate::rt::SERVICE_THREAD_STACK)
            .spawn(move || worker.run())
            .map_err(|source| RecordingError::CreateFile {
                path: path.clone().unwrap_or_default(),
                source,
            })?;
        Ok(Recorder {
            stop,
            ended,
            stats,
            path,
            thread: Some(thread),
        })
    }

    /// Shared counters, for the status socket.
    pub fn stats(&self) -> Arc<RecorderStats> {
        self.stats.clone()
    }

    /// A handle that can finish the recording from another thread.
    pub fn finish_handle(&self) -> FinishHandle {
        FinishHandle {
            stop: self.stop.clone(),
            ended: self.ended.clone(),
        }
    }

    /// The recording file, when recording is enabled.
    pub fn path(&self) -> Option<&std::path::Path> {
        self.path.as_deref()
    }

    /// Drains what is left in the rings, finishes the file and joins the thread. Call it
    /// after the RT loop has pushed its last sample.
    pub fn stop(mut self) -> Result<Option<RecordingSummary>, RecordingError> {
        self.stop.store(true, Ordering::Release);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| RecordingError::ThreadPanicked)?,
            None => Ok(None),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Worker {
    telemetry: TelemetryConsumer,
    recording: Option<McapRecording>,
    stats: Arc<RecorderStats>,
    stop: Arc<AtomicBool>,
    ended: Arc<Ended>,
    flush_interval: Duration,
    poll_interval: Duration,
    samples: Vec<Sample>,
    events: Vec<Event>,
    /// Setpoint records drained and not written yet (those of a tick that may still be
    /// pushing its records stay here until a later tick shows).
    setpoints: Vec<SetpointRecord>,
    /// The records a drain writes (reused).
    released: Vec<SetpointRecord>,
    /// The newest tick a sample was drained of.
    newest_sample_tick: Option<u64>,
    /// The last drains: every record held back is written.
    flushing: bool,
    view: Option<RobotView>,
    /// Whether `/robot_description` was written.
    described: bool,
    feeds: Vec<Feed>,
}

impl Worker {
    fn run(mut self) -> Result<Option<RecordingSummary>, RecordingError> {
        let mut last_flush = Instant::now();
        loop {
            // Read the flag before draining: whatever was pushed before stop() was called
            // is then drained by this pass.
            let stopping = self.stop.load(Ordering::Acquire);
            let drained = self.drain_once();
            if last_flush.elapsed() >= self.flush_interval {
                self.with_recording(|r| r.flush());
                last_flush = Instant::now();
            }
            if stopping || self.producers_gone() {
                // Loop until the rings are empty (a large backlog takes several batches).
                self.flushing = true;
                while self.drain_once() > 0 {}
                break;
            }
            if drained == 0 {
                std::thread::sleep(self.poll_interval);
            }
        }
        self.stats.set_info(|i| i.recording = false);
        let result = match self.recording.take() {
            Some(r) => r.finish().map(Some),
            None => Ok(None),
        };
        let outcome = match &result {
            Ok(Some(summary)) => {
                self.stats.set_info(|i| i.finished = true);
                FinishOutcome::Finished(summary.clone())
            }
            Ok(None) => match self.stats.counters().error {
                Some(text) => FinishOutcome::Failed(text),
                None => FinishOutcome::NotRecording,
            },
            Err(e) => {
                let text = e.to_string();
                self.stats.set_info(|i| i.error = Some(text.clone()));
                FinishOutcome::Failed(text)
            }
        };
        *self
            .ended
            .outcome
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = Some(outcome);
        self.ended.changed.notify_all();
        result
    }

    /// Whether every producer is gone and nothing is left (then the run is over).
    fn producers_gone(&mut self) -> bool {
        if !(self.telemetry.samples.is_abandoned()
            && self.telemetry.rt_events.is_abandoned()
            && self.telemetry.setpoints.is_abandoned()
            && self.telemetry.samples.is_empty()
            && self.telemetry.rt_events.is_empty()
            && self.telemetry.setpoints.is_empty())
        {
            return false;
        }
        match self.telemetry.events.try_recv() {
            Err(crossbeam_channel::TryRecvError::Disconnected) => true,
            Err(crossbeam_channel::TryRecvError::Empty) => false,
            Ok(e) => {
                // Keep it for the next drain.
                self.events.push(e);
                false
            }
        }
    }

    /// Drains at most one batch of samples and of setpoint records and all pending events,
    /// writes them in log-time order; returns how many items were drained.
    fn drain_once(&mut self) -> usize {
        const BATCH: usize = 1024;
        while self.samples.len() < BATCH {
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
        let held = self.setpoints.len();
        while self.setpoints.len() < held + SETPOINT_BATCH {
            match self.telemetry.setpoints.pop() {
                Ok(r) => self.setpoints.push(r),
                Err(_) => break,
            }
        }
        let drained = self.samples.len() + self.events.len() + self.setpoints.len() - held;
        if drained == 0 && !(self.flushing && held > 0) {
            return 0;
        }
        if let Some(tick) = self.samples.iter().map(|s| s.tick).max() {
            self.newest_sample_tick = self.newest_sample_tick.max(Some(tick));
        }
        self.release_setpoints();
        if let Some(last) = self.samples.last() {
            *self
                .stats
                .latest
                .lock()
                .unwrap_or_else(PoisonError::into_inner) = Some(*last);
        }
        // Events from the control plane may be older than the newest sample; merge by time
        // so streaming readers see log times in order.
        self.events.sort_by_key(|e| e.time_ns);
        let samples = std::mem::take(&mut self.samples);
        let events = std::mem::take(&mut self.events);
        let points = std::mem::take(&mut self.released);
        let dropped_samples = self.telemetry.dropped.samples.load(Ordering::Relaxed);
        let dropped_events = self.telemetry.dropped.events.load(Ordering::Relaxed);
        let (mut si, mut ei, mut pi) = (0, 0, 0);
        loop {
            // The earliest next item; on a tie an event, then a point (it arrived before the
            // tick that took it), then a sample.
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
            match next {
                Next::Setpoint => {
                    let p = points[pi];
                    pi += 1;
                    if self.with_recording(|r| r.write_setpoint(&p)) {
                        self.stats.setpoints_written.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Next::Event => {
                    let e = events[ei];
                    ei += 1;
                    for feed in &mut self.feeds {
                        feed.offer_event(&e);
                    }
                    if self.with_recording(|r| r.write_event(&e)) {
                        self.stats.events_written.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Next::Sample => {
                    let s = samples[si];
                    si += 1;
                    for feed in &mut self.feeds {
                        feed.offer_sample(&s, dropped_samples, dropped_events);
                    }
                    if self.write_sample(&s, dropped_samples, dropped_events) {
                        self.stats.samples_written.fetch_add(1, Ordering::Relaxed);
                    } else {
                        self.stats
                            .samples_not_recorded
                            .fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
        self.samples = samples;
        self.events = events;
        self.released = points;
        self.samples.clear();
        self.events.clear();
        self.released.clear();
        drained
    }

    /// Moves the held setpoint records that are complete to `released`, in arrival order.
    /// The loop pushes a tick's records after its samples, one by one: once a record or a
    /// sample of a later tick is seen, that tick's records are all in, and the points a later
    /// tick takes arrived later. Writing a tick's records only then keeps `/setpoints` in
    /// log-time order across drains.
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

    /// Writes a sample's four messages and, every [`TRANSFORMS_EVERY`] ticks, the leg's
    /// transforms (the URDF before the first). Returns whether the sample was written.
    fn write_sample(&mut self, s: &Sample, dropped_samples: u64, dropped_events: u64) -> bool {
        let Some(view) = self.view.take() else {
            return self.with_recording(|r| r.write_sample(s, dropped_samples, dropped_events));
        };
        if !self.described {
            self.described =
                self.with_recording(|r| r.write_robot_description(s.time_ns, view.urdf()));
        }
        let written = self.with_recording(|r| {
            r.write_sample(s, dropped_samples, dropped_events)?;
            if s.tick.is_multiple_of(TRANSFORMS_EVERY) {
                r.write_transforms(&view, s.leg, s.time_ns, &s.q)?;
            }
            Ok(())
        });
        self.view = Some(view);
        written
    }

    /// Runs `f` on the recording; on error stops recording (keeping what was written) and
    /// records the error. Returns whether `f` ran and succeeded.
    fn with_recording(
        &mut self,
        f: impl FnOnce(&mut McapRecording) -> Result<(), RecordingError>,
    ) -> bool {
        let Some(recording) = self.recording.as_mut() else {
            return false;
        };
        match f(recording) {
            Ok(()) => true,
            Err(e) => {
                let text = with_causes(&e);
                tracing::error!(error = %text, "recording stopped");
                if let Some(r) = self.recording.take() {
                    // Best effort: a summary makes whatever reached the disk readable.
                    let _ = r.finish();
                }
                self.stats.set_info(|i| {
                    i.recording = false;
                    i.error = Some(text);
                });
                false
            }
        }
    }
}

/// An error and its causes, outermost first: the OS's reason (no space left, file too large)
/// is what the operator needs, and the MCAP writer's own message does not carry it.
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let more = c.to_string();
        if !text.contains(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        cause = c.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use a1_proto::Leg;
    use a1legd_api::recording::read_recording;
    use leg_loop::names::PathSource;
    use leg_loop::telemetry::{self, EventKind, SupervisorState};

    const T0_NS: u64 = 7_000_000_000;
    const TICK_NS: u64 = 1_000_000;
    /// Ticks of the runs; the stream drives the legs from STREAM_FROM on.
    const TICKS: u64 = 400;
    const STREAM_FROM: u64 = 100;
    const LEGS: [Leg; 2] = [Leg::FR, Leg::RL];

    fn sample(k: u64, leg: Leg) -> Sample {
        Sample {
            tick: k,
            leg,
            time_ns: T0_NS + k * TICK_NS,
            state: SupervisorState::Run,
            source: if k >= STREAM_FROM {
                PathSource::Local
            } else {
                PathSource::File
            },
            q: [0.01 * k as f64, -0.5, 1.0],
            ..Sample::default()
        }
    }

    /// The points tick `k` takes: every other tick (a 500 Hz stream), one per leg, RL's
    /// message arriving before FR's though the loop records FR first.
    fn points(k: u64) -> Vec<SetpointRecord> {
        if k < STREAM_FROM || !k.is_multiple_of(2) {
            return Vec::new();
        }
        LEGS.iter()
            .enumerate()
            .map(|(i, &leg)| {
                let arrival_ns = T0_NS + k * TICK_NS - 400_000 + 100_000 * (1 - i as u64);
                let x = (k as f64 * 0.37 + i as f64).sin();
                SetpointRecord {
                    tick: k,
                    leg,
                    source: PathSource::Local,
                    arrival_ns,
                    due_ns: arrival_ns + 2_000_000,
                    q: [x, 0.6 + 0.1 * x, -1.3 - 0.2 * x],
                    // Every combination of given and absent derivatives.
                    dq: k.is_multiple_of(4).then_some([0.1 * x, -x, 1.0 / 3.0]),
                    ddq: k.is_multiple_of(6).then_some([x, 2.0 * x, -x]),
                    jump: k == STREAM_FROM,
                    latency_ns: T0_NS + k * TICK_NS + 30_000 - arrival_ns,
                }
            })
            .collect()
    }

    fn config(dir: &std::path::Path) -> RecorderConfig {
        RecorderConfig {
            dir: Some(dir.to_path_buf()),
            ..RecorderConfig::default()
        }
    }

    /// Pushes TICKS ticks as the loop does (each leg's sample, then the points the tick
    /// took) with an event at the switch, through a running recorder; the file and the
    /// points pushed, in arrival order.
    fn record(dir: &std::path::Path, streamed: bool) -> (PathBuf, Vec<SetpointRecord>) {
        let (mut rt, consumer, _events_tx) = telemetry::channel(4096, 16);
        let recorder =
            Recorder::start_with_time_base(config(dir), consumer, TimeBase::identity()).unwrap();
        let mut pushed = Vec::new();
        for k in 0..TICKS {
            if k == STREAM_FROM {
                assert!(rt.push_event(Event::new(
                    k,
                    T0_NS + k * TICK_NS,
                    EventKind::Rearm,
                    "switch to the local stream",
                )));
            }
            for leg in LEGS {
                assert!(rt.push_sample(sample(k, leg)));
            }
            for p in points(k).into_iter().filter(|_| streamed) {
                assert!(rt.push_setpoint(p));
                pushed.push(p);
            }
            if k.is_multiple_of(50) {
                // Let the recorder drain mid-run, so the run spans several drains.
                std::thread::sleep(Duration::from_millis(8));
            }
        }
        let stats = recorder.stats();
        let summary = recorder.stop().unwrap().expect("recording enabled");
        let counters = stats.counters();
        assert_eq!(summary.setpoints, pushed.len() as u64);
        assert_eq!(counters.setpoints_written, pushed.len() as u64);
        assert_eq!(counters.setpoints_dropped, 0);
        assert_eq!(counters.samples_written, TICKS * LEGS.len() as u64);
        assert_eq!(counters.events_written, 1);
        assert_eq!(counters.error, None);
        pushed.sort_by_key(|p| p.arrival_ns);
        (summary.path, pushed)
    }

    #[test]
    fn setpoint_records_round_trip_through_the_recorder() {
        let dir = tempfile::tempdir().unwrap();
        let (path, pushed) = record(dir.path(), true);
        assert_eq!(pushed.len() as u64, (TICKS - STREAM_FROM) / 2 * 2);
        let rec = read_recording(&path).unwrap();
        assert!(rec.has_summary);
        assert_eq!(rec.unknown_messages, 0);
        // Every field, exactly (the JSON numbers round trip), absent derivatives as absent.
        assert_eq!(rec.setpoints, pushed);
        assert!(rec.setpoints.iter().any(|p| p.dq.is_none()));
        assert!(
            rec.setpoints
                .iter()
                .any(|p| p.dq.is_some() && p.ddq.is_some())
        );
        assert!(
            rec.setpoints
                .iter()
                .any(|p| p.dq.is_some() && p.ddq.is_none())
        );
        assert_eq!(rec.setpoints.iter().filter(|p| p.jump).count(), 2);
        for leg in LEGS {
            let of_leg = rec.of_leg(Some(leg)).unwrap();
            let want: Vec<_> = pushed.iter().filter(|p| p.leg == leg).copied().collect();
            assert_eq!(of_leg.setpoints, want, "{leg}");
            for s in &of_leg.states {
                assert_eq!(
                    s.source,
                    sample(s.tick, leg).source,
                    "{leg} tick {}",
                    s.tick
                );
            }
        }
        assert_eq!(rec.states.len() as u64, TICKS * LEGS.len() as u64);
        assert_eq!(rec.events.len(), 1);
    }

    #[test]
    fn a_recording_without_setpoints_reads_with_none() {
        let dir = tempfile::tempdir().unwrap();
        let (path, pushed) = record(dir.path(), false);
        assert!(pushed.is_empty());
        let rec = read_recording(&path).unwrap();
        assert!(rec.setpoints.is_empty());
        assert_eq!(rec.states.len() as u64, TICKS * LEGS.len() as u64);
        assert_eq!(rec.unknown_messages, 0);
    }

    #[test]
    fn setpoints_dropped_by_a_full_ring_are_counted_and_the_rest_written() {
        let dir = tempfile::tempdir().unwrap();
        // The points' ring is as long as the samples': 8, filled before anything drains.
        let (mut rt, consumer, _events_tx) = telemetry::channel(8, 4);
        let all: Vec<_> = (STREAM_FROM..STREAM_FROM + 20).flat_map(points).collect();
        let accepted = all.iter().filter(|&&p| rt.push_setpoint(p)).count();
        assert_eq!(accepted, 8);
        let recorder =
            Recorder::start_with_time_base(config(dir.path()), consumer, TimeBase::identity())
                .unwrap();
        let stats = recorder.stats();
        let summary = recorder.stop().unwrap().unwrap();
        let counters = stats.counters();
        assert_eq!(counters.setpoints_dropped, all.len() as u64 - 8);
        assert_eq!((counters.setpoints_written, summary.setpoints), (8, 8));
        let mut kept = all[..8].to_vec();
        kept.sort_by_key(|p| p.arrival_ns);
        assert_eq!(read_recording(&summary.path).unwrap().setpoints, kept);
    }

    /// A worker of no file on `consumer` (its drains are driven by the test).
    fn worker(consumer: TelemetryConsumer) -> Worker {
        Worker {
            stats: Arc::new(RecorderStats::new(consumer.dropped.clone())),
            telemetry: consumer,
            recording: None,
            stop: Arc::new(AtomicBool::new(false)),
            ended: Arc::new(Ended::default()),
            flush_interval: Duration::from_secs(1),
            poll_interval: Duration::from_millis(5),
            samples: Vec::new(),
            events: Vec::new(),
            setpoints: Vec::new(),
            released: Vec::new(),
            newest_sample_tick: None,
            flushing: false,
            view: None,
            described: false,
            feeds: Vec::new(),
        }
    }

    #[test]
    fn a_tick_whose_records_may_still_come_is_held_until_a_later_tick_shows() {
        let (_rt, consumer, _events_tx) = telemetry::channel(8, 4);
        let mut w = worker(consumer);
        let (a, b) = (points(STREAM_FROM), points(STREAM_FROM + 2));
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
        w.newest_sample_tick = Some(STREAM_FROM + 3);
        w.setpoints.push(b[1]);
        w.release_setpoints();
        assert_eq!(w.released, [b[1], b[0]]);
        assert!(w.setpoints.is_empty());
        w.released.clear();
        // The last drains write whatever is held.
        let c = points(STREAM_FROM + 4);
        w.setpoints = c.clone();
        w.flushing = true;
        w.release_setpoints();
        assert_eq!(w.released, [c[1], c[0]]);
        assert!(w.setpoints.is_empty());
    }

    #[test]
    fn disabled_recording_drains_setpoints_without_counting_them() {
        let (mut rt, consumer, _events_tx) = telemetry::channel(8, 4);
        let recorder = Recorder::start(RecorderConfig::default(), consumer).unwrap();
        let stats = recorder.stats();
        // More than the ring holds: only possible if the recorder drains it. A push that
        // finds the ring full counts as dropped, and is tried again.
        let (mut pushed, mut refused) = (0, 0);
        let deadline = Instant::now() + Duration::from_secs(60);
        for p in (STREAM_FROM..STREAM_FROM + 40).flat_map(points) {
            while !rt.push_setpoint(p) {
                refused += 1;
                assert!(Instant::now() < deadline, "the recorder does not drain");
                std::thread::sleep(Duration::from_millis(1));
            }
            pushed += 1;
        }
        assert!(pushed > 8);
        assert!(recorder.stop().unwrap().is_none());
        let counters = stats.counters();
        assert_eq!(
            (counters.setpoints_written, counters.setpoints_dropped),
            (0, refused)
        );
    }
}
