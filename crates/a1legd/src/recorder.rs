//! The recording: the fan-out's sink ([`crate::fanout`]) that writes the RT loop's telemetry
//! into an MCAP file.
//!
//! Each sample goes to four JSON channels, each event to `/events` and each streamed point a
//! leg took to `/setpoints` ([`a1legd_api::recording::channels`]); a chunk is closed every
//! `flush_interval` so the file on disk is never far behind, and at the end of the run the
//! summary and footer are written ([`a1legd_api::recording::writer`]). A write error (disk
//! full) ends the recording, not the daemon: the fan-out keeps draining so the RT loop's
//! rings never stay full, and the error shows in the status. When the loop is dead and the
//! orderly stop never comes, the last-gasp watchdog ends the recording the same way through a
//! [`FinishHandle`], with a bounded wait.
//!
//! Each run writes one file, `<dir>/<prefix>-YYYYMMDDTHHMMSSZ.mcap`. Besides the tick data it
//! holds the leg's frame transforms (`/tf`, every [`TRANSFORMS_EVERY`] ticks) and the display
//! URDF (`/robot_description`, once), so a recording opens in Foxglove as the live view does.

use crate::fanout::{Drops, FanOut, Sink};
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
use std::time::{Duration, Instant};

/// How the recording is made.
#[derive(Debug)]
pub struct RecorderConfig {
    /// Directory for the recordings (created if missing); `None` records nothing (the latest
    /// sample and the counters stay available).
    pub dir: Option<PathBuf>,
    /// File name prefix.
    pub prefix: String,
    /// Close a chunk and hand it to the OS at least this often.
    pub flush_interval: Duration,
    /// Written into the file's `a1legd` metadata record (config path, mode, host, ...).
    pub metadata: BTreeMap<String, String>,
    /// The leg's transforms and URDF go into the recording when set.
    pub view: Option<RobotView>,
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
            metadata: BTreeMap::new(),
            view: None,
            truth: Default::default(),
        }
    }
}

/// Counters shared between the recording (on the fan-out's thread) and status readers.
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

impl crate::status::StatusPart for RecorderStats {
    fn report(&self, response: &mut a1legd_api::status::Response) {
        response.recorder = Some(self.counters());
    }
}

/// How the recording ended, as [`FinishHandle::finish_within`] reports it.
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

/// Where the recording leaves its [`FinishOutcome`].
#[derive(Debug, Default)]
struct Ended {
    outcome: Mutex<Option<FinishOutcome>>,
    changed: Condvar,
    /// Why the file could not be finished, for [`Recorder::stop`].
    error: Mutex<Option<RecordingError>>,
}

impl Ended {
    fn set(&self, outcome: FinishOutcome) {
        *self.outcome.lock().unwrap_or_else(PoisonError::into_inner) = Some(outcome);
        self.changed.notify_all();
    }
}

/// Lets a thread other than the fan-out's owner end the recording: the last-gasp watchdog,
/// when the loop is dead and the orderly stop will never run.
#[derive(Debug, Clone)]
pub struct FinishHandle {
    stop: Arc<AtomicBool>,
    ended: Arc<Ended>,
}

impl FinishHandle {
    /// Asks the fan-out to drain the rings and finish the file, and waits at most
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

/// What the owner of a recording keeps while the fan-out writes it: its counters, its file
/// and how it ended.
#[derive(Debug, Clone)]
pub struct RecordingHandle {
    stats: Arc<RecorderStats>,
    ended: Arc<Ended>,
    path: Option<PathBuf>,
}

impl RecordingHandle {
    /// Shared counters, for the status socket.
    pub fn stats(&self) -> Arc<RecorderStats> {
        self.stats.clone()
    }

    /// The recording file, when recording is enabled.
    pub fn path(&self) -> Option<&std::path::Path> {
        self.path.as_deref()
    }

    /// A handle that ends the recording from another thread by stopping `fanout`.
    pub fn finish_handle(&self, fanout: &FanOut) -> FinishHandle {
        FinishHandle {
            stop: fanout.stop_flag(),
            ended: self.ended.clone(),
        }
    }

    /// Stops `fanout`, which finishes the recording, and returns how it ended.
    pub fn finish(&self, fanout: FanOut) -> Result<Option<RecordingSummary>, RecordingError> {
        if !fanout.stop() {
            return Err(RecordingError::ThreadPanicked);
        }
        self.result()
    }

    /// How the recording ended, once the fan-out finished it: the summary (`None` when not
    /// recording, or when a write error had already ended it: the status says which).
    pub fn result(&self) -> Result<Option<RecordingSummary>, RecordingError> {
        if let Some(e) = self
            .ended
            .error
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()
        {
            return Err(e);
        }
        match &*self
            .ended
            .outcome
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
        {
            Some(FinishOutcome::Finished(summary)) => Ok(Some(summary.clone())),
            _ => Ok(None),
        }
    }
}

/// A recording on a fan-out of its own (offline tools, tests; the daemon's fan-out also
/// feeds the live view and ROS 2).
pub struct Recorder {
    fanout: FanOut,
    handle: RecordingHandle,
}

impl Recorder {
    /// Creates the recording file (errors surface here, before the loop starts) and starts
    /// the fan-out draining `telemetry` into it.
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
        let (recording, handle) = Recording::create(config, telemetry.dropped.clone(), time_base)?;
        let fanout = FanOut::start(telemetry, vec![Box::new(recording)]).map_err(|source| {
            RecordingError::CreateFile {
                path: handle.path.clone().unwrap_or_default(),
                source,
            }
        })?;
        Ok(Recorder { fanout, handle })
    }

    pub fn stats(&self) -> Arc<RecorderStats> {
        self.handle.stats()
    }

    /// A handle that can finish the recording from another thread.
    pub fn finish_handle(&self) -> FinishHandle {
        self.handle.finish_handle(&self.fanout)
    }

    pub fn path(&self) -> Option<&std::path::Path> {
        self.handle.path()
    }

    /// Drains what is left in the rings, finishes the file and joins the thread. Call it
    /// after the RT loop has pushed its last sample.
    pub fn stop(self) -> Result<Option<RecordingSummary>, RecordingError> {
        self.handle.finish(self.fanout)
    }
}

/// The sink that writes the file.
pub struct Recording {
    recording: Option<McapRecording>,
    stats: Arc<RecorderStats>,
    ended: Arc<Ended>,
    view: Option<RobotView>,
    /// Whether `/robot_description` was written.
    described: bool,
    flush_interval: Duration,
    last_flush: Instant,
    /// The newest sample handed on, published after each pass.
    latest: Option<Sample>,
}

impl Recording {
    /// Creates the file (none when `config.dir` is `None`); returns the sink for the fan-out
    /// and the handle for its owner.
    pub fn create(
        config: RecorderConfig,
        dropped: Arc<DropCounters>,
        time_base: TimeBase,
    ) -> Result<(Recording, RecordingHandle), RecordingError> {
        let stats = Arc::new(RecorderStats::new(dropped));
        let recording = match &config.dir {
            Some(dir) => {
                let mut r =
                    writer::create_in_dir(dir, &config.prefix, time_base, &config.metadata)?;
                r.set_estimate_truth(config.truth.clone());
                *stats.bytes.lock().unwrap_or_else(PoisonError::into_inner) =
                    Some(r.bytes_counter());
                stats.set_info(|i| {
                    i.path = Some(r.path().to_path_buf());
                    i.recording = true;
                });
                Some(r)
            }
            None => None,
        };
        let ended = Arc::new(Ended::default());
        let handle = RecordingHandle {
            stats: stats.clone(),
            ended: ended.clone(),
            path: recording.as_ref().map(|r| r.path().to_path_buf()),
        };
        let sink = Recording {
            recording,
            stats,
            ended,
            view: config.view,
            described: false,
            flush_interval: config.flush_interval,
            last_flush: Instant::now(),
            latest: None,
        };
        Ok((sink, handle))
    }

    fn publish_latest(&self) {
        if self.latest.is_some() {
            *self
                .stats
                .latest
                .lock()
                .unwrap_or_else(PoisonError::into_inner) = self.latest;
        }
    }

    /// Writes a sample's four messages and, every [`TRANSFORMS_EVERY`] ticks, the leg's
    /// transforms (the URDF before the first). Returns whether the sample was written.
    fn write_sample(&mut self, s: &Sample, drops: Drops) -> bool {
        let Some(view) = self.view.take() else {
            return self.with_recording(|r| r.write_sample(s, drops.samples, drops.events));
        };
        if !self.described {
            self.described =
                self.with_recording(|r| r.write_robot_description(s.time_ns, view.urdf()));
        }
        let written = self.with_recording(|r| {
            r.write_sample(s, drops.samples, drops.events)?;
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

    /// Writes the summary and footer; what the run's end was.
    fn finish_file(&mut self) -> FinishOutcome {
        let Some(recording) = self.recording.take() else {
            return match self.stats.counters().error {
                Some(text) => FinishOutcome::Failed(text),
                None => FinishOutcome::NotRecording,
            };
        };
        match recording.finish() {
            Ok(summary) => {
                self.stats.set_info(|i| i.finished = true);
                FinishOutcome::Finished(summary)
            }
            Err(e) => {
                let text = e.to_string();
                self.stats.set_info(|i| i.error = Some(text.clone()));
                *self
                    .ended
                    .error
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner) = Some(e);
                FinishOutcome::Failed(text)
            }
        }
    }
}

impl Sink for Recording {
    fn sample(&mut self, sample: &Sample, drops: Drops) {
        self.latest = Some(*sample);
        let counter = if self.write_sample(sample, drops) {
            &self.stats.samples_written
        } else {
            &self.stats.samples_not_recorded
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    fn event(&mut self, event: &Event) {
        if self.with_recording(|r| r.write_event(event)) {
            self.stats.events_written.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn setpoint(&mut self, record: &SetpointRecord) {
        if self.with_recording(|r| r.write_setpoint(record)) {
            self.stats.setpoints_written.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn after_drain(&mut self) {
        self.publish_latest();
        if self.last_flush.elapsed() >= self.flush_interval {
            self.with_recording(|r| r.flush());
            self.last_flush = Instant::now();
        }
    }

    fn finish(&mut self) {
        self.publish_latest();
        self.stats.set_info(|i| i.recording = false);
        let outcome = self.finish_file();
        self.ended.set(outcome);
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
