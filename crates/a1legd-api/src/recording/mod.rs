//! The daemon's recordings: MCAP files with one JSON channel per kind of tick data and one for
//! events ([`channels`]), how they are written ([`writer`]) and read back ([`reader`]).

pub mod channels;
pub mod estimate_error;
pub mod reader;
pub mod robot_view;
pub mod writer;

pub use reader::{Recording, RecordingReadError, parse_recording, read_recording};
pub use writer::{McapRecording, RecordingError, RecordingSummary, TimeBase};

use serde::{Deserialize, Serialize};

/// Recorder counters as the status socket reports them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RecorderCounters {
    /// Whether samples are being written to a file now.
    pub recording: bool,
    /// The current (or last) recording file.
    pub path: Option<String>,
    /// Whether the file was finished (summary and footer written).
    pub finished: bool,
    pub samples_written: u64,
    pub events_written: u64,
    /// Streamed points the legs took, written to `/setpoints` (absent from older daemons).
    #[serde(default)]
    pub setpoints_written: u64,
    /// Bytes of the file on disk so far.
    pub bytes_written: u64,
    /// Samples the RT loop dropped because its ring was full (the recorder fell behind).
    pub samples_dropped: u64,
    pub events_dropped: u64,
    /// Setpoint records the RT loop dropped because their ring was full.
    #[serde(default)]
    pub setpoints_dropped: u64,
    /// Samples drained but not written (recording disabled or stopped by an error).
    pub samples_not_recorded: u64,
    /// The error that stopped the recording, if any.
    pub error: Option<String>,
}
