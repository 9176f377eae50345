//! An MCAP file of one run: the channels of [`recording_channel_specs`], written sample by sample and
//! finished with the summary section and footer so that readers (Foxglove, PlotJuggler, the
//! `mcap` tools) see a complete, indexed file.

use super::channels::{
    COMMAND_TOPIC, CommandMessage, ESTIMATES_TOPIC, EVENTS_TOPIC, EstimatesMessage,
    ROBOT_DESCRIPTION_TOPIC, RobotDescriptionMessage, SETPOINTS_TOPIC, STATE_TOPIC,
    SetpointMessage, StateMessage, TIMING_TOPIC, TimingMessage, event_json,
    recording_channel_specs, slot,
};
use super::estimate_error::LegTruths;
use super::robot_view::{RobotView, RobotViewError};
use leg_loop::telemetry::{Event, Sample, SetpointRecord};
use mcap::records::{MessageHeader, Metadata};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Uncompressed bytes of one MCAP chunk (about a quarter second of one leg's messages).
const CHUNK_BYTES: u64 = 256 * 1024;

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("cannot create the recording directory {dir}: {source}")]
    CreateDir {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot create the recording file {path}: {source}")]
    CreateFile {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("writing the recording {path} failed: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error("encoding a {topic} message as JSON failed: {source}")]
    Encode {
        topic: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("encoding the frame transforms failed: {0}")]
    Transforms(#[source] RobotViewError),
    #[error("the telemetry fan-out thread panicked")]
    ThreadPanicked,
}

/// Maps the RT loop's CLOCK_MONOTONIC timestamps to MCAP log times. MCAP viewers show log
/// times as nanoseconds since the Unix epoch, so the offset between CLOCK_REALTIME and
/// CLOCK_MONOTONIC is taken once when the recording starts (wall-clock steps during a run
/// then do not reorder messages).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TimeBase {
    /// Added to a monotonic time to get the log time, ns.
    pub monotonic_to_unix_ns: i128,
}

impl TimeBase {
    /// The current offset between the system's realtime and monotonic clocks.
    pub fn from_system_clocks() -> Self {
        let realtime = clock_ns(libc::CLOCK_REALTIME);
        let monotonic = clock_ns(libc::CLOCK_MONOTONIC);
        TimeBase {
            monotonic_to_unix_ns: realtime - monotonic,
        }
    }

    /// Log time = monotonic time (for tests and offline tools).
    pub fn identity() -> Self {
        TimeBase {
            monotonic_to_unix_ns: 0,
        }
    }

    /// The log time of a monotonic timestamp (clamped to the representable range).
    pub fn log_time(&self, monotonic_ns: u64) -> u64 {
        let t = i128::from(monotonic_ns) + self.monotonic_to_unix_ns;
        t.clamp(0, i128::from(u64::MAX)) as u64
    }
}

fn clock_ns(clock: libc::clockid_t) -> i128 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer; the clocks used
    // here always exist on Linux.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    if rc != 0 {
        return 0;
    }
    i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec)
}

/// A file whose size (bytes handed to the OS) is published to a shared counter.
struct CountingFile {
    file: File,
    position: u64,
    length: u64,
    bytes: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.position += n as u64;
        if self.position > self.length {
            self.length = self.position;
            self.bytes.store(self.length, Ordering::Relaxed);
        }
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.position = self.file.seek(pos)?;
        Ok(self.position)
    }
}

/// What was written to a finished recording.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordingSummary {
    pub path: PathBuf,
    pub samples: u64,
    pub events: u64,
    pub setpoints: u64,
    pub bytes: u64,
}

/// One MCAP recording being written.
pub struct McapRecording {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<CountingFile>>>,
    channels: [u16; slot::RECORDING_COUNT],
    sequences: [u32; slot::RECORDING_COUNT],
    /// Reused encoding buffer of the `/tf` messages.
    scratch: Vec<u8>,
    /// The truth the estimates' error is taken against, when it is known.
    estimate_truth: LegTruths,
    /// The tick whose `/timing` message was written last (one per tick, not per leg).
    timing_tick: Option<u64>,
    time_base: TimeBase,
    samples: u64,
    events: u64,
    setpoints: u64,
    bytes: Arc<AtomicU64>,
}

impl McapRecording {
    /// Creates `path` (which must not exist yet) with the channels and schemas registered
    /// and a `a1legd` metadata record holding `metadata` plus the time base.
    pub fn create(
        path: &Path,
        time_base: TimeBase,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, RecordingError> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| RecordingError::CreateFile {
                path: path.to_path_buf(),
                source,
            })?;
        Self::from_file(path, file, time_base, metadata)
    }

    fn from_file(
        path: &Path,
        file: File,
        time_base: TimeBase,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, RecordingError> {
        let bytes = Arc::new(AtomicU64::new(0));
        let counting = CountingFile {
            file,
            position: 0,
            length: 0,
            bytes: bytes.clone(),
        };
        let mcap_err = |source| RecordingError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        // zstd on the calling thread only: the RT loop owns a core of a two-core PC. What the
        // writer holds is locked memory of the daemon: level 1 (a 512 KiB window where the
        // default level 3 has 2 MiB), 256 KiB chunks (each a zstd frame: only that much of
        // the window is touched), a 64 KiB write buffer.
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .compression_threads(0)
            .chunk_size(Some(CHUNK_BYTES))
            .library(format!("a1legd {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(64 * 1024, counting))
            .map_err(mcap_err)?;
        let mut ids = [0u16; slot::RECORDING_COUNT];
        for (id, spec) in ids.iter_mut().zip(recording_channel_specs()) {
            let schema_id = writer
                .add_schema(
                    spec.schema_name,
                    spec.schema_encoding(),
                    &spec.schema_bytes(),
                )
                .map_err(mcap_err)?;
            *id = writer
                .add_channel(
                    schema_id,
                    spec.topic,
                    spec.message_encoding(),
                    &BTreeMap::new(),
                )
                .map_err(mcap_err)?;
        }
        let mut all_metadata = metadata.clone();
        all_metadata.insert("clock".into(), "CLOCK_MONOTONIC".into());
        all_metadata.insert(
            "monotonic_to_unix_ns".into(),
            time_base.monotonic_to_unix_ns.to_string(),
        );
        all_metadata
            .entry("version".into())
            .or_insert_with(|| env!("CARGO_PKG_VERSION").to_string());
        writer
            .write_metadata(&Metadata {
                name: "a1legd".into(),
                metadata: all_metadata,
            })
            .map_err(mcap_err)?;
        Ok(McapRecording {
            path: path.to_path_buf(),
            writer: Some(writer),
            channels: ids,
            sequences: [0; slot::RECORDING_COUNT],
            scratch: Vec::with_capacity(512),
            estimate_truth: Default::default(),
            timing_tick: None,
            time_base,
            samples: 0,
            events: 0,
            setpoints: 0,
            bytes,
        })
    }

    /// From now on, `/estimates` carries the estimates' error against `truth`.
    pub fn set_estimate_truth(&mut self, truth: LegTruths) {
        self.estimate_truth = truth;
    }

    /// Path of the file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Samples written so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Events written so far.
    pub fn events(&self) -> u64 {
        self.events
    }

    /// Setpoint records written so far.
    pub fn setpoints(&self) -> u64 {
        self.setpoints
    }

    /// Bytes handed to the file so far (grows chunk by chunk).
    pub fn bytes(&self) -> u64 {
        self.bytes.load(Ordering::Relaxed)
    }

    /// Shared counter of [`Self::bytes`], for status readers on other threads.
    pub fn bytes_counter(&self) -> Arc<AtomicU64> {
        self.bytes.clone()
    }

    fn put(&mut self, slot: usize, time_ns: u64, data: &[u8]) -> Result<(), RecordingError> {
        let log_time = self.time_base.log_time(time_ns);
        let channel_id = self.channels[slot];
        let sequence = self.sequences[slot];
        self.sequences[slot] = sequence.wrapping_add(1);
        let Some(writer) = self.writer.as_mut() else {
            return Ok(());
        };
        writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence,
                    log_time,
                    publish_time: log_time,
                },
                data,
            )
            .map_err(|source| RecordingError::Mcap {
                path: self.path.clone(),
                source,
            })
    }

    /// Writes one sample to `/state`, `/command` and `/estimates` and, for the first of its
    /// tick's legs, to `/timing`, with the drop counters current when it is written.
    pub fn write_sample(
        &mut self,
        sample: &Sample,
        samples_dropped: u64,
        events_dropped: u64,
    ) -> Result<(), RecordingError> {
        let encode = |topic, r: Result<Vec<u8>, serde_json::Error>| {
            r.map_err(|source| RecordingError::Encode { topic, source })
        };
        let state = encode(
            STATE_TOPIC,
            serde_json::to_vec(&StateMessage::from_sample(sample)),
        )?;
        let command = encode(
            COMMAND_TOPIC,
            serde_json::to_vec(&CommandMessage::from_sample(sample)),
        )?;
        let estimates = encode(
            ESTIMATES_TOPIC,
            serde_json::to_vec(&EstimatesMessage::from_sample_and_truth(
                sample,
                self.estimate_truth[sample.leg.index()].as_ref(),
            )),
        )?;
        let timing = encode(
            TIMING_TOPIC,
            serde_json::to_vec(&TimingMessage::from_sample(
                sample,
                samples_dropped,
                events_dropped,
            )),
        )?;
        self.put(slot::STATE, sample.time_ns, &state)?;
        self.put(slot::COMMAND, sample.time_ns, &command)?;
        self.put(slot::ESTIMATES, sample.time_ns, &estimates)?;
        if self.timing_tick != Some(sample.tick) {
            self.put(slot::TIMING, sample.time_ns, &timing)?;
            self.timing_tick = Some(sample.tick);
        }
        self.samples += 1;
        Ok(())
    }

    /// Writes one event to `/events`.
    pub fn write_event(&mut self, event: &Event) -> Result<(), RecordingError> {
        let data = event_json(event).map_err(|source| RecordingError::Encode {
            topic: EVENTS_TOPIC,
            source,
        })?;
        self.put(slot::EVENTS, event.time_ns, &data)?;
        self.events += 1;
        Ok(())
    }

    /// Writes one point a leg took to `/setpoints`, logged at its arrival.
    pub fn write_setpoint(&mut self, record: &SetpointRecord) -> Result<(), RecordingError> {
        let data = serde_json::to_vec(&SetpointMessage::from(record)).map_err(|source| {
            RecordingError::Encode {
                topic: SETPOINTS_TOPIC,
                source,
            }
        })?;
        self.put(slot::SETPOINTS, record.arrival_ns, &data)?;
        self.setpoints += 1;
        Ok(())
    }

    /// Writes leg `leg`'s `foxglove.FrameTransforms` at joint positions `q` to `/tf`,
    /// stamped with the log time of `time_ns` (nothing when `q` is not finite or the view
    /// does not draw the leg).
    pub fn write_transforms(
        &mut self,
        view: &RobotView,
        leg: a1_proto::Leg,
        time_ns: u64,
        q: &[f64; 3],
    ) -> Result<(), RecordingError> {
        let unix_ns = self.time_base.log_time(time_ns);
        let mut encoded = std::mem::take(&mut self.scratch);
        let result = match view.encode_leg_transforms(leg, q, unix_ns, &mut encoded) {
            Ok(true) => self.put(slot::TF, time_ns, &encoded),
            Ok(false) => Ok(()),
            Err(e) => Err(RecordingError::Transforms(e)),
        };
        self.scratch = encoded;
        result
    }

    /// Writes the URDF to `/robot_description` (once, at the start of a recording).
    pub fn write_robot_description(
        &mut self,
        time_ns: u64,
        urdf: &str,
    ) -> Result<(), RecordingError> {
        let message = RobotDescriptionMessage {
            data: urdf.to_string(),
        };
        let data = serde_json::to_vec(&message).map_err(|source| RecordingError::Encode {
            topic: ROBOT_DESCRIPTION_TOPIC,
            source,
        })?;
        self.put(slot::ROBOT_DESCRIPTION, time_ns, &data)
    }

    /// Closes the current chunk and hands it to the OS, so that a reader (or a recovery
    /// tool after a crash) sees everything written so far.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        if let Some(writer) = self.writer.as_mut() {
            writer.flush().map_err(|source| RecordingError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        }
        Ok(())
    }

    /// Writes the summary section and footer and closes the file.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordingError> {
        self.finish_in_place()
    }

    fn finish_in_place(&mut self) -> Result<RecordingSummary, RecordingError> {
        if let Some(mut writer) = self.writer.take() {
            let mcap_err = |source| RecordingError::Mcap {
                path: self.path.clone(),
                source,
            };
            writer.finish().map_err(mcap_err)?;
            let mut buffered = writer.into_inner();
            buffered
                .flush()
                .map_err(|e| mcap_err(mcap::McapError::Io(e)))?;
            let counting = buffered
                .into_inner()
                .map_err(|e| mcap_err(mcap::McapError::Io(e.into_error())))?;
            counting
                .file
                .sync_all()
                .map_err(|e| mcap_err(mcap::McapError::Io(e)))?;
        }
        Ok(RecordingSummary {
            path: self.path.clone(),
            samples: self.samples,
            events: self.events,
            setpoints: self.setpoints,
            bytes: self.bytes(),
        })
    }
}

impl Drop for McapRecording {
    /// A recording dropped without [`McapRecording::finish`] (e.g. on an error path) is
    /// still finished, so the file stays readable.
    fn drop(&mut self) {
        let _ = self.finish_in_place();
    }
}

/// `<prefix>-YYYYMMDDTHHMMSSZ.mcap` for the UTC time `unix_s`.
pub fn recording_file_name(prefix: &str, unix_s: u64) -> String {
    let (y, mo, d, h, mi, s) = utc_from_unix(unix_s);
    format!("{prefix}-{y:04}{mo:02}{d:02}T{h:02}{mi:02}{s:02}Z.mcap")
}

/// Civil UTC date and time of a Unix timestamp (H. Hinnant's days-to-civil algorithm).
fn utc_from_unix(unix_s: u64) -> (i64, u32, u32, u32, u32, u32) {
    let days = (unix_s / 86_400) as i64;
    let secs = (unix_s % 86_400) as u32;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d, secs / 3600, secs / 60 % 60, secs % 60)
}

/// Creates a new recording file in `dir` (created if missing) named after the current UTC
/// time; a second run in the same second gets a `-1`, `-2`, ... suffix.
pub fn create_in_dir(
    dir: &Path,
    prefix: &str,
    time_base: TimeBase,
    metadata: &BTreeMap<String, String>,
) -> Result<McapRecording, RecordingError> {
    std::fs::create_dir_all(dir).map_err(|source| RecordingError::CreateDir {
        dir: dir.to_path_buf(),
        source,
    })?;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let base = recording_file_name(prefix, now);
    let stem = base.trim_end_matches(".mcap").to_string();
    for attempt in 0u32..1000 {
        let name = if attempt == 0 {
            base.clone()
        } else {
            format!("{stem}-{attempt}.mcap")
        };
        let path = dir.join(name);
        match File::options().write(true).create_new(true).open(&path) {
            Ok(file) => return McapRecording::from_file(&path, file, time_base, metadata),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(source) => return Err(RecordingError::CreateFile { path, source }),
        }
    }
    Err(RecordingError::CreateFile {
        path: dir.join(base),
        source: std::io::Error::new(
            std::io::ErrorKind::AlreadyExists,
            "1000 recordings with this name already exist",
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_names_use_utc_civil_time() {
        // 2024-02-29T23:59:59Z (a leap day).
        assert_eq!(
            recording_file_name("a1legd", 1_709_251_199),
            "a1legd-20240229T235959Z.mcap"
        );
        assert_eq!(recording_file_name("run", 0), "run-19700101T000000Z.mcap");
        // 2026-12-13T14:20:00Z
        assert_eq!(
            recording_file_name("a1legd", 1_797_171_600),
            "a1legd-20261213T142000Z.mcap"
        );
    }

    #[test]
    fn setpoints_are_logged_at_their_arrival_through_the_time_base() {
        let path = std::env::temp_dir().join(format!(
            "a1legd-setpoints-{}-{}.mcap",
            std::process::id(),
            clock_ns(libc::CLOCK_MONOTONIC)
        ));
        let base = TimeBase {
            monotonic_to_unix_ns: 1_000_000,
        };
        let mut r = McapRecording::create(&path, base, &BTreeMap::new()).unwrap();
        let record = SetpointRecord {
            tick: 9,
            leg: a1_proto::Leg::FL,
            source: leg_loop::names::PathSource::Ros2,
            arrival_ns: 8_600_000,
            due_ns: 10_600_000,
            q: [0.0, 0.8, -1.5],
            dq: None,
            ddq: None,
            jump: false,
            latency_ns: 450_000,
        };
        r.write_sample(
            &Sample {
                tick: 9,
                time_ns: 9_000_000,
                ..Sample::default()
            },
            0,
            0,
        )
        .unwrap();
        r.write_setpoint(&record).unwrap();
        let summary = r.finish().unwrap();
        assert_eq!((summary.samples, summary.setpoints), (1, 1));
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        let logged: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == SETPOINTS_TOPIC)
            .collect();
        assert_eq!(logged.len(), 1);
        let m = &logged[0];
        assert_eq!((m.log_time, m.publish_time), (9_600_000, 9_600_000));
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("a1legd.Setpoint", "jsonschema")
        );
        let back: SetpointMessage = serde_json::from_slice(&m.data).unwrap();
        assert_eq!(SetpointRecord::from(back), record);
    }

    #[test]
    fn time_base_maps_monotonic_to_unix_time() {
        let base = TimeBase::from_system_clocks();
        let now_unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as i128;
        let log = i128::from(base.log_time(clock_ns(libc::CLOCK_MONOTONIC) as u64));
        assert!(
            (log - now_unix).abs() < 5_000_000_000,
            "{log} vs {now_unix}"
        );
        assert_eq!(TimeBase::identity().log_time(42), 42);
        let negative = TimeBase {
            monotonic_to_unix_ns: -100,
        };
        assert_eq!(negative.log_time(42), 0);
    }
}
