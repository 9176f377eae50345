//! Reads a recording back into typed messages (for `a1leg plot` and tests).

use super::channels::{
    COMMAND_TOPIC, CommandMessage, ESTIMATES_TOPIC, EVENTS_TOPIC, EstimatesMessage,
    MESSAGE_ENCODING, ROBOT_DESCRIPTION_TOPIC, SETPOINTS_TOPIC, STATE_TOPIC, SetpointMessage,
    StateMessage, TF_TOPIC, TIMING_TOPIC, TimingMessage,
};
use leg_loop::telemetry::{Event, SetpointRecord};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingReadError {
    #[error("cannot read the recording {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a valid MCAP file: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error(
        "{path}: message {sequence} on {topic} is not a valid {topic} message ({source}); \
         found {snippet}"
    )]
    Message {
        path: PathBuf,
        topic: String,
        sequence: u32,
        snippet: String,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: channel {topic} has message encoding {found:?}, expected {expected:?}")]
    Encoding {
        path: PathBuf,
        topic: String,
        found: String,
        expected: &'static str,
    },
}

/// A recording's messages, each topic in log-time order.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    pub states: Vec<StateMessage>,
    pub commands: Vec<CommandMessage>,
    pub estimates: Vec<EstimatesMessage>,
    pub timing: Vec<TimingMessage>,
    pub events: Vec<Event>,
    /// The streamed points the legs took, in arrival order (empty in recordings made before
    /// they were recorded, or of runs without a stream).
    pub setpoints: Vec<SetpointRecord>,
    /// The `a1legd` metadata record (empty if absent).
    pub metadata: BTreeMap<String, String>,
    /// Whether the file has a summary section (it was finished cleanly).
    pub has_summary: bool,
    /// Messages on topics this reader does not know (kept as a count).
    pub unknown_messages: u64,
    /// Why reading stopped before the end of the file, if it did: a recording cut short (a
    /// full disk, a power cut) keeps every message of the chunks that reached the disk.
    pub truncated: Option<String>,
}

impl Recording {
    /// The legs the recording has states of, in leg order.
    pub fn legs(&self) -> Vec<a1_proto::Leg> {
        let mut seen = [false; 4];
        for s in &self.states {
            seen[s.leg.index()] = true;
        }
        a1_proto::Leg::ALL
            .into_iter()
            .filter(|l| seen[l.index()])
            .collect()
    }

    /// The recording of one leg: its states, commands, estimates and setpoints, the events
    /// of that leg and of the robot as a whole, and the timing. `None` picks the first recorded leg. An
    /// error names the legs the recording has.
    pub fn of_leg(&self, leg: Option<a1_proto::Leg>) -> Result<Recording, String> {
        let legs = self.legs();
        let leg = match leg {
            Some(l) if legs.contains(&l) => l,
            Some(l) => {
                let names: Vec<&str> = legs.iter().map(|l| l.name()).collect();
                return Err(format!(
                    "the recording has no leg {l} (it has: {})",
                    if names.is_empty() {
                        "none".to_string()
                    } else {
                        names.join(", ")
                    }
                ));
            }
            None => match legs.first() {
                Some(&l) => l,
                None => return Ok(self.clone()),
            },
        };
        Ok(Recording {
            states: self
                .states
                .iter()
                .filter(|m| m.leg == leg)
                .cloned()
                .collect(),
            commands: self
                .commands
                .iter()
                .filter(|m| m.leg == leg)
                .cloned()
                .collect(),
            estimates: self
                .estimates
                .iter()
                .filter(|m| m.leg == leg)
                .cloned()
                .collect(),
            events: self
                .events
                .iter()
                .filter(|e| e.leg.is_none_or(|l| l == leg))
                .copied()
                .collect(),
            setpoints: self
                .setpoints
                .iter()
                .filter(|r| r.leg == leg)
                .copied()
                .collect(),
            // The rest as it is (not `..self.clone()`, which would copy every message first).
            timing: self.timing.clone(),
            metadata: self.metadata.clone(),
            has_summary: self.has_summary,
            unknown_messages: self.unknown_messages,
            truncated: self.truncated.clone(),
        })
    }
}

/// Reads the whole recording at `path`.
pub fn read_recording(path: &Path) -> Result<Recording, RecordingReadError> {
    let bytes = std::fs::read(path).map_err(|source| RecordingReadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_recording(path, &bytes)
}

/// Parses a recording already read from `path` (the path only names it in errors).
pub fn parse_recording(path: &Path, bytes: &[u8]) -> Result<Recording, RecordingReadError> {
    let mcap_err = |source| RecordingReadError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    // Only a file that begins as MCAP may be read as one cut short.
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(mcap_err(mcap::McapError::BadMagic));
    }
    let mut recording = Recording::default();
    recording.read_summary(bytes).map_err(mcap_err)?;
    for message in mcap::MessageStream::new(bytes).map_err(mcap_err)? {
        match message {
            Ok(m) => recording.add_message(path, &m)?,
            Err(e) => {
                recording.truncated = Some(e.to_string());
                break;
            }
        }
    }
    recording.sort_by_time();
    Ok(recording)
}

impl Recording {
    /// The summary's `a1legd` metadata, when the file has a summary.
    fn read_summary(&mut self, bytes: &[u8]) -> Result<(), mcap::McapError> {
        // A file cut short has no footer to find its summary by: read it as unfinished.
        if let Ok(Some(summary)) = mcap::Summary::read(bytes) {
            self.has_summary = true;
            for index in &summary.metadata_indexes {
                if index.name == "a1legd" {
                    self.metadata = mcap::read::metadata(bytes, index)?.metadata;
                }
            }
        }
        Ok(())
    }

    /// Files one message under its topic, or counts it as unknown.
    fn add_message(
        &mut self,
        path: &Path,
        message: &mcap::Message<'_>,
    ) -> Result<(), RecordingReadError> {
        let topic = message.channel.topic.as_str();
        let known = [
            STATE_TOPIC,
            COMMAND_TOPIC,
            ESTIMATES_TOPIC,
            TIMING_TOPIC,
            EVENTS_TOPIC,
            SETPOINTS_TOPIC,
        ];
        // The viewer's channels (transforms, URDF) carry nothing the tools read.
        if [TF_TOPIC, ROBOT_DESCRIPTION_TOPIC].contains(&topic) {
            return Ok(());
        }
        if !known.contains(&topic) {
            self.unknown_messages += 1;
            return Ok(());
        }
        if message.channel.message_encoding != MESSAGE_ENCODING {
            return Err(RecordingReadError::Encoding {
                path: path.to_path_buf(),
                topic: topic.to_string(),
                found: message.channel.message_encoding.clone(),
                expected: MESSAGE_ENCODING,
            });
        }
        let data: &[u8] = &message.data;
        self.decode(topic, data)
            .map_err(|source| RecordingReadError::Message {
                path: path.to_path_buf(),
                topic: topic.to_string(),
                sequence: message.sequence,
                snippet: String::from_utf8_lossy(&data[..data.len().min(120)]).into_owned(),
                source,
            })
    }

    /// Decodes one message of a known topic onto its list.
    fn decode(&mut self, topic: &str, data: &[u8]) -> Result<(), serde_json::Error> {
        match topic {
            STATE_TOPIC => self.states.push(serde_json::from_slice(data)?),
            COMMAND_TOPIC => self.commands.push(serde_json::from_slice(data)?),
            ESTIMATES_TOPIC => self.estimates.push(serde_json::from_slice(data)?),
            TIMING_TOPIC => self.timing.push(serde_json::from_slice(data)?),
            SETPOINTS_TOPIC => self
                .setpoints
                .push(serde_json::from_slice::<SetpointMessage>(data)?.into()),
            _ => self.events.push(serde_json::from_slice(data)?),
        }
        Ok(())
    }

    fn sort_by_time(&mut self) {
        // Chunks are written in time order, but sort anyway: a recording merged by other tools
        // may not be.
        self.states.sort_by_key(|m| m.time_ns);
        self.commands.sort_by_key(|m| m.time_ns);
        self.estimates.sort_by_key(|m| m.time_ns);
        self.timing.sort_by_key(|m| m.time_ns);
        self.events.sort_by_key(|m| m.time_ns);
        // Stable: the points of one message (one arrival) keep their order.
        self.setpoints.sort_by_key(|r| r.arrival_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    /// A recording as the daemon wrote them before the live view: five JSON channels, and
    /// `/estimates` without `estimate_error`.
    fn five_channel_recording() -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        let mut w = mcap::Writer::new(&mut out).unwrap();
        let messages = [
            (
                STATE_TOPIC,
                r#"{"tick":1,"time_ns":10,"config_generation":1,"state":"run","mode":"proposed","fresh_state":true,"fault":"none","q":[0.1,0.2,-1.5],"dq":[0,0,0],"tau_est":[0,0,0]}"#,
            ),
            (
                COMMAND_TOPIC,
                r#"{"tick":1,"time_ns":10,"q_d":[0,0,0],"dq_d":[0,0,0],"q_r":[0,0,0],"tau_raw":[0,0,0],"tau_cmd":[0,0,0],"kp_cmd":[0,0,0],"kd_cmd":[0,0,0],"limited":[false,false,false]}"#,
            ),
            (
                ESTIMATES_TOPIC,
                r#"{"tick":1,"time_ns":10,"mode":"proposed","estimates":[1.0,0.9],"prediction_error_norm":0.0,"sigma_min":0.0}"#,
            ),
            (
                TIMING_TOPIC,
                r#"{"tick":1,"time_ns":10,"wake_latency_ns":5,"compute_ns":7,"samples_dropped":0,"events_dropped":0}"#,
            ),
        ];
        for (topic, body) in messages {
            let schema = w.add_schema("a1legd.X", "jsonschema", b"{}").unwrap();
            let channel = w
                .add_channel(schema, topic, MESSAGE_ENCODING, &BTreeMap::new())
                .unwrap();
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: 0,
                log_time: 10,
                publish_time: 10,
            };
            w.write_to_known_channel(&header, body.as_bytes()).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        out.into_inner()
    }

    /// An MCAP file of `(topic, log time, JSON)` messages, one channel per topic.
    fn recording_of(messages: &[(&str, u64, &str)]) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        let mut w = mcap::Writer::new(&mut out).unwrap();
        let mut channels = BTreeMap::new();
        for (sequence, &(topic, log_time, body)) in messages.iter().enumerate() {
            let channel = *channels.entry(topic).or_insert_with(|| {
                let schema = w.add_schema("a1legd.X", "jsonschema", b"{}").unwrap();
                w.add_channel(schema, topic, MESSAGE_ENCODING, &BTreeMap::new())
                    .unwrap()
            });
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: sequence as u32,
                log_time,
                publish_time: log_time,
            };
            w.write_to_known_channel(&header, body.as_bytes()).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        out.into_inner()
    }

    #[test]
    fn setpoints_read_in_arrival_order_and_by_leg() {
        let state = |leg: &str| {
            format!(
                r#"{{"tick":3,"time_ns":30,"leg":"{leg}","config_generation":1,"state":"run","mode":"proposed","source":"local","fresh_state":true,"fault":"none","q":[0,0,0],"dq":[0,0,0],"tau_est":[0,0,0]}}"#
            )
        };
        let (fr, rl) = (state("FR"), state("RL"));
        let bytes = recording_of(&[
            (STATE_TOPIC, 30, &fr),
            (STATE_TOPIC, 30, &rl),
            (
                SETPOINTS_TOPIC,
                25,
                r#"{"tick":3,"leg":"RL","source":"local","arrival_ns":25,"due_ns":27,"q":[0.1,0.6,-1.3],"dq":[0.5,null,0.0],"ddq":null,"jump":false,"latency_ns":9}"#,
            ),
            (
                SETPOINTS_TOPIC,
                21,
                r#"{"tick":3,"leg":"FR","source":"local","arrival_ns":21,"due_ns":23,"q":[0.0,0.7,-1.4],"dq":null,"ddq":[1.0,2.0,3.0],"jump":true,"latency_ns":13}"#,
            ),
        ]);
        let r = parse_recording(Path::new("streamed.mcap"), &bytes).unwrap();
        assert_eq!(r.unknown_messages, 0);
        assert_eq!(r.states[0].source, leg_loop::names::PathSource::Local);
        let arrivals: Vec<u64> = r.setpoints.iter().map(|p| p.arrival_ns).collect();
        assert_eq!(arrivals, [21, 25]);
        let first = r.setpoints[0];
        assert_eq!(first.leg, a1_proto::Leg::FR);
        assert_eq!((first.dq, first.ddq), (None, Some([1.0, 2.0, 3.0])));
        assert!(first.jump);
        let dq = r.setpoints[1].dq.expect("given");
        assert_eq!((dq[0], dq[2]), (0.5, 0.0));
        assert!(dq[1].is_nan(), "null reads as NaN");
        let rl = r.of_leg(Some(a1_proto::Leg::RL)).unwrap();
        assert_eq!(rl.setpoints.len(), 1);
        assert_eq!(rl.setpoints[0].leg, a1_proto::Leg::RL);
        assert_eq!(r.of_leg(None).unwrap().setpoints, [first]);
    }

    #[test]
    fn a_bad_setpoint_message_names_its_topic() {
        let bytes = recording_of(&[(SETPOINTS_TOPIC, 1, r#"{"tick":1,"leg":"FR"}"#)]);
        let err = parse_recording(Path::new("bad.mcap"), &bytes).unwrap_err();
        assert!(
            matches!(&err, RecordingReadError::Message { topic, .. } if topic == SETPOINTS_TOPIC),
            "{err}"
        );
    }

    #[test]
    fn recordings_from_before_the_live_view_still_read() {
        let r = parse_recording(Path::new("old.mcap"), &five_channel_recording()).unwrap();
        assert_eq!(r.states.len(), 1);
        assert_eq!(r.states[0].q, [0.1, 0.2, -1.5]);
        assert_eq!(r.estimates[0].estimates, [1.0, 0.9]);
        assert_eq!(r.estimates[0].estimate_error, None);
        assert_eq!((r.unknown_messages, r.has_summary), (0, true));
        // Before streamed setpoints: the file's path, and none of them.
        assert_eq!(r.states[0].source, leg_loop::names::PathSource::File);
        assert!(r.setpoints.is_empty());
        assert!(r.of_leg(None).unwrap().setpoints.is_empty());
    }
}
