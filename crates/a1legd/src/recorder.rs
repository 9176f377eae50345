//! The recorder thread: drains the RT loop's telemetry rings into an MCAP recording.
//!
//! The RT loop pushes samples and events into wait-free SPSC rings and never waits; when the
//! recorder falls behind, the rings fill and the loop drops and counts (see
//! [`leg_loop::telemetry`]). This thread polls the rings every few milliseconds, writes each
//! sample to four JSON channels and each event to `/events` ([`a1legd_api::recording::channels`]), closes a chunk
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

use leg_loop::telemetry::{DropCounters, Event, Sample, TelemetryConsumer};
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
            bytes_written: bytes,
            samples_dropped: self.dropped.samples.load(Ordering::Relaxed),
            events_dropped: self.dropped.events.load(Ordering::Relaxed),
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
            && self.telemetry.samples.is_empty()
            && self.telemetry.rt_events.is_empty())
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

    /// Drains at most one batch of samples and all pending events, writes them in time
    /// order; returns how many items were drained.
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
        let drained = self.samples.len() + self.events.len();
        if drained == 0 {
            return 0;
        }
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
        let dropped_samples = self.telemetry.dropped.samples.load(Ordering::Relaxed);
        let dropped_events = self.telemetry.dropped.events.load(Ordering::Relaxed);
        let (mut si, mut ei) = (0, 0);
        while si < samples.len() || ei < events.len() {
            let take_event = ei < events.len()
                && (si >= samples.len() || events[ei].time_ns <= samples[si].time_ns);
            if take_event {
                let e = events[ei];
                ei += 1;
                for feed in &mut self.feeds {
                    feed.offer_event(&e);
                }
                if self.with_recording(|r| r.write_event(&e)) {
                    self.stats.events_written.fetch_add(1, Ordering::Relaxed);
                }
            } else {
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
        self.samples = samples;
        self.events = events;
        self.samples.clear();
        self.events.clear();
        drained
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
