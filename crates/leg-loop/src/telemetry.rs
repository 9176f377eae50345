//! Telemetry handed from the loop to the rest of the daemon.
//!
//! The RT loop pushes one [`Sample`] per tick and occasional [`Event`]s into wait-free SPSC
//! rings (rtrb); when a ring is full the item is dropped and counted, the loop never waits.
//! Non-RT threads (control plane) send their events through a crossbeam channel. The recorder
//! owns a [`TelemetryConsumer`] and drains both.

pub use crate::names::{ControllerMode, FaultReason, SupervisorState};
use crate::names::{Implausible, PathSource};
pub use crate::stream::SetpointRecord;
use a1_proto::Leg;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

pub use crate::names::JOINTS;
/// Leading estimates carried in every sample (parameter vectors longer than this are cut):
/// the tuned preset's 39 fit, so the live view and the recorder see every estimate and can
/// tell how far they are from the truth when it is known.
pub const ESTIMATES_IN_SAMPLE: usize = 40;
/// Bytes of text an [`Event`] carries (longer messages are cut at a char boundary).
pub const EVENT_MESSAGE_BYTES: usize = 160;

/// One tick of one driven leg of the RT loop (a tick pushes one per driven leg, in leg order,
/// with the same `tick`). Fixed size, `Copy`: pushing it never allocates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Tick index since the loop started.
    pub tick: u64,
    /// The leg this sample is of (recordings made before there were several have FR's
    /// field missing: their one leg).
    #[serde(default = "first_leg")]
    pub leg: Leg,
    /// CLOCK_MONOTONIC at the tick's deadline, ns.
    pub time_ns: u64,
    /// Generation of the configuration the tick ran with.
    pub config_generation: u64,
    pub state: SupervisorState,
    pub mode: ControllerMode,
    /// What drove the desired path.
    #[serde(default)]
    pub source: PathSource,
    /// Whether a new valid state datagram arrived during this tick.
    pub fresh_state: bool,
    /// Why this tick's state was not used (`none`: it was, or none came): the sample's q,
    /// dq, tau_est and temperature are then the last plausible state's.
    #[serde(default)]
    pub implausible: Implausible,
    /// The newest state's age by the robot's clock, relative to the least late seen, ns.
    #[serde(default)]
    pub state_age_ns: u64,
    /// Measured joint positions (rad) and velocities (rad/s).
    pub q: [f64; JOINTS],
    pub dq: [f64; JOINTS],
    /// The estimated joint velocities the controller used, rad/s (`[estimation]`).
    #[serde(default)]
    pub dq_est: [f64; JOINTS],
    /// Desired (reference-model output) positions and velocities.
    pub q_d: [f64; JOINTS],
    pub dq_d: [f64; JOINTS],
    /// Raw reference trajectory positions.
    pub q_r: [f64; JOINTS],
    /// Torque the controller asked for, N m.
    pub tau_raw: [f64; JOINTS],
    /// Torque commanded on the wire after the limits, N m (feed-forward part).
    pub tau_cmd: [f64; JOINTS],
    /// PD gains commanded on the wire (nonzero only in ramp, hold and damping).
    pub kp_cmd: [f64; JOINTS],
    pub kd_cmd: [f64; JOINTS],
    /// Torque estimated by the motors, N m.
    pub tau_est: [f64; JOINTS],
    /// Motor winding temperatures, deg C.
    #[serde(default)]
    pub temperature: [f64; JOINTS],
    /// Joints whose torque the limiter clipped this tick.
    pub limited: [bool; JOINTS],
    pub fault: FaultReason,
    /// Time woken past the deadline, ns.
    pub wake_latency_ns: u64,
    /// Time from wake-up to command sent, ns.
    pub compute_ns: u64,
    /// Leading parameter estimates; `estimates_len` of them are meaningful.
    #[serde(with = "estimates_serde")]
    pub estimates: [f64; ESTIMATES_IN_SAMPLE],
    pub estimates_len: u8,
    /// Norm of the momentum-filter prediction error (0 when the mode has none).
    pub prediction_error_norm: f64,
    /// Smallest singular value of the extended regressor (0 when not computed).
    pub sigma_min: f64,
}

fn first_leg() -> Leg {
    Leg::FR
}

impl Default for Sample {
    fn default() -> Self {
        Self {
            tick: 0,
            leg: Leg::FR,
            time_ns: 0,
            config_generation: 0,
            state: SupervisorState::Connecting,
            mode: ControllerMode::Damping,
            source: PathSource::File,
            fresh_state: false,
            implausible: Implausible::None,
            state_age_ns: 0,
            q: [0.0; JOINTS],
            dq: [0.0; JOINTS],
            dq_est: [0.0; JOINTS],
            q_d: [0.0; JOINTS],
            dq_d: [0.0; JOINTS],
            q_r: [0.0; JOINTS],
            tau_raw: [0.0; JOINTS],
            tau_cmd: [0.0; JOINTS],
            kp_cmd: [0.0; JOINTS],
            kd_cmd: [0.0; JOINTS],
            tau_est: [0.0; JOINTS],
            temperature: [0.0; JOINTS],
            limited: [false; JOINTS],
            fault: FaultReason::None,
            wake_latency_ns: 0,
            compute_ns: 0,
            estimates: [0.0; ESTIMATES_IN_SAMPLE],
            estimates_len: 0,
            prediction_error_norm: 0.0,
            sigma_min: 0.0,
        }
    }
}

impl Sample {
    /// The meaningful estimates.
    pub fn estimates(&self) -> &[f64] {
        &self.estimates[..usize::from(self.estimates_len).min(ESTIMATES_IN_SAMPLE)]
    }
}

/// Serializes the estimate array as a plain JSON array of numbers (serde's built-in array
/// support would also work; this keeps the representation explicit and independent of it).
mod estimates_serde {
    use super::ESTIMATES_IN_SAMPLE;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(
        v: &[f64; ESTIMATES_IN_SAMPLE],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<[f64; ESTIMATES_IN_SAMPLE], D::Error> {
        let v: Vec<f64> = Vec::deserialize(d)?;
        let mut out = [0.0; ESTIMATES_IN_SAMPLE];
        for (o, x) in out.iter_mut().zip(v) {
            *o = x;
        }
        Ok(out)
    }
}

/// Short text carried by an event, inline (no heap).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct EventMessage {
    len: u8,
    bytes: [u8; EVENT_MESSAGE_BYTES],
}

impl EventMessage {
    pub const EMPTY: Self = Self {
        len: 0,
        bytes: [0; EVENT_MESSAGE_BYTES],
    };

    /// Copies `text`, cut at a char boundary to fit.
    pub fn new(text: &str) -> Self {
        let mut end = text.len().min(EVENT_MESSAGE_BYTES);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0; EVENT_MESSAGE_BYTES];
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self {
            len: end as u8,
            bytes,
        }
    }

    pub fn as_str(&self) -> &str {
        // Only ever filled from a &str cut at a char boundary.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }
}

impl Default for EventMessage {
    fn default() -> Self {
        Self::EMPTY
    }
}

impl std::fmt::Debug for EventMessage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Debug::fmt(self.as_str(), f)
    }
}

impl std::fmt::Display for EventMessage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for EventMessage {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for EventMessage {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Ok(Self::new(&s))
    }
}

/// What happened.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    /// The loop started (RT status in the message).
    Started,
    /// A new configuration was validated and handed to the loop.
    ConfigReloaded { generation: u64 },
    /// The loop switched to the configuration of this generation (tick of the switch in the
    /// event's `tick`).
    ConfigApplied {
        generation: u64,
        mode: ControllerMode,
    },
    /// A configuration file was refused; the running one stays (reason in the message).
    ConfigRefused,
    /// The supervisor changed state.
    StateChange {
        from: SupervisorState,
        to: SupervisorState,
    },
    /// A safety trip latched a fault.
    Fault { reason: FaultReason },
    /// The operator re-armed after a fault.
    Rearm,
    /// An e-stop was requested (operator or remote button).
    Estop { reason: FaultReason },
    /// Shutdown began (signal or end of a bounded run).
    Stopping,
    /// A motor's temperature passed the warning threshold (the torque limit derates above
    /// the derating threshold).
    TemperatureWarning { joint: u8, celsius: f64 },
    /// The loop died (stalled or its thread ended) and the last-gasp watchdog damped and
    /// stopped the leg from its own socket (what it sent in the message); the recording ends
    /// here and the daemon exits.
    LastGasp,
}

/// An event with its time and text.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Tick of the RT loop when it happened (last tick seen, for non-RT events).
    pub tick: u64,
    /// CLOCK_MONOTONIC, ns.
    pub time_ns: u64,
    #[serde(flatten)]
    pub kind: EventKind,
    pub message: EventMessage,
    /// The leg it happened to; `None` for the robot or the daemon as a whole.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub leg: Option<Leg>,
}

impl Event {
    pub fn new(tick: u64, time_ns: u64, kind: EventKind, message: &str) -> Self {
        Self {
            tick,
            time_ns,
            kind,
            message: EventMessage::new(message),
            leg: None,
        }
    }

    /// The same event, of leg `leg`.
    pub fn on_leg(self, leg: Leg) -> Self {
        Self {
            leg: Some(leg),
            ..self
        }
    }
}

/// Counters of items dropped because a ring was full.
#[derive(Debug, Default)]
pub struct DropCounters {
    pub samples: AtomicU64,
    pub events: AtomicU64,
    pub setpoints: AtomicU64,
}

/// The RT loop's side: wait-free pushes, drops counted.
pub struct RtTelemetry {
    samples: rtrb::Producer<Sample>,
    events: rtrb::Producer<Event>,
    setpoints: rtrb::Producer<SetpointRecord>,
    dropped: Arc<DropCounters>,
}

impl RtTelemetry {
    /// Pushes one sample; returns false (and counts it) when the ring is full.
    pub fn push_sample(&mut self, sample: Sample) -> bool {
        match self.samples.push(sample) {
            Ok(()) => true,
            Err(_) => {
                self.dropped.samples.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Pushes one point a leg took; returns false (and counts it) when the ring is full.
    pub fn push_setpoint(&mut self, record: SetpointRecord) -> bool {
        match self.setpoints.push(record) {
            Ok(()) => true,
            Err(_) => {
                self.dropped.setpoints.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Pushes one event; returns false (and counts it) when the ring is full.
    pub fn push_event(&mut self, event: Event) -> bool {
        match self.events.push(event) {
            Ok(()) => true,
            Err(_) => {
                self.dropped.events.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }
}

/// Events from non-RT threads (control plane).
pub type EventSender = crossbeam_channel::Sender<Event>;

/// The recorder's side.
pub struct TelemetryConsumer {
    /// One sample per RT tick, in order.
    pub samples: rtrb::Consumer<Sample>,
    /// Events raised by the RT loop (state changes, faults, applied configs).
    pub rt_events: rtrb::Consumer<Event>,
    /// The streamed points the legs took.
    pub setpoints: rtrb::Consumer<SetpointRecord>,
    /// Events raised by other threads (config reloads and refusals, commands, stopping).
    pub events: crossbeam_channel::Receiver<Event>,
    /// Items the RT loop dropped because the rings were full.
    pub dropped: Arc<DropCounters>,
}

/// Telemetry plumbing: the RT producer, the fan-out's consumer and a sender for non-RT
/// events. `sample_capacity` samples fit in the ring (4096 = 4 s at 1 kHz).
pub fn channel(
    sample_capacity: usize,
    event_capacity: usize,
) -> (RtTelemetry, TelemetryConsumer, EventSender) {
    let (sp, sc) = rtrb::RingBuffer::new(sample_capacity.max(1));
    let (ep, ec) = rtrb::RingBuffer::new(event_capacity.max(1));
    // Every point of a tick's samples, for as long as the sample ring lasts at 500 Hz.
    let (pp, pc) = rtrb::RingBuffer::new(sample_capacity.max(1));
    let (tx, rx) = crossbeam_channel::bounded(event_capacity.max(1));
    let dropped = Arc::new(DropCounters::default());
    (
        RtTelemetry {
            samples: sp,
            events: ep,
            setpoints: pp,
            dropped: dropped.clone(),
        },
        TelemetryConsumer {
            samples: sc,
            rt_events: ec,
            setpoints: pc,
            events: rx,
            dropped,
        },
        tx,
    )
}

/// Latency percentiles from a histogram, ns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    pub count: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
}

/// Loop timing as seen from outside the RT thread.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingSummary {
    /// How late the loop woke after each deadline.
    pub wake_latency: Percentiles,
    /// Wake-up to command sent.
    pub compute: Percentiles,
    /// A fresh state in hand (the link's read returned it) to the command sent; only ticks
    /// with a fresh state.
    #[serde(default)]
    pub state_to_command: Percentiles,
    /// A streamed setpoint's arrival to the command of the tick that took it.
    #[serde(default)]
    pub setpoint_to_command: Percentiles,
    /// Deadlines passed without a tick (never caught up in a burst).
    pub skipped_deadlines: u64,
    /// Ticks whose work ended after the next deadline.
    pub deadline_misses: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_sample_ring_drops_and_counts_without_blocking() {
        let (mut rt, consumer, _tx) = channel(2, 2);
        assert!(rt.push_sample(Sample::default()));
        assert!(rt.push_sample(Sample::default()));
        assert!(!rt.push_sample(Sample::default()));
        assert_eq!(consumer.dropped.samples.load(Ordering::Relaxed), 1);
        assert_eq!(consumer.samples.slots(), 2);
    }

    #[test]
    fn event_message_is_cut_at_a_char_boundary() {
        let long = "é".repeat(EVENT_MESSAGE_BYTES);
        let m = EventMessage::new(&long);
        assert!(m.as_str().len() <= EVENT_MESSAGE_BYTES);
        assert!(m.as_str().chars().all(|c| c == 'é'));
        assert_eq!(EventMessage::new("fault: calf").as_str(), "fault: calf");
    }

    #[test]
    fn sample_round_trips_through_json() {
        let mut s = Sample {
            tick: 7,
            state: SupervisorState::Run,
            mode: ControllerMode::Composite,
            estimates_len: 2,
            ..Sample::default()
        };
        s.estimates[0] = 1.5;
        s.estimates[1] = -0.25;
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains("\"state\":\"run\""));
        let back: Sample = serde_json::from_str(&text).unwrap();
        assert_eq!(back, s);
        assert_eq!(back.estimates(), &[1.5, -0.25]);
    }

    #[test]
    fn event_serializes_kind_inline() {
        let e = Event::new(
            3,
            4,
            EventKind::Fault {
                reason: FaultReason::StateTimeout,
            },
            "no state for 25 ms",
        );
        let v: serde_json::Value = serde_json::to_value(e).unwrap();
        assert_eq!(v["kind"], "fault");
        assert_eq!(v["reason"], "state_timeout");
        assert_eq!(v["message"], "no state for 25 ms");
    }
}
