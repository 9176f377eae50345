//! The recording's channels: one message type and one JSON schema per topic.
//!
//! A [`Sample`] of the RT loop is split over four topics (`/state`, `/command`,
//! `/estimates`, `/timing`) so that viewers can plot each group on its own; [`Event`]s go
//! to `/events`; the streamed points the legs took ([`SetpointRecord`]) to `/setpoints`.
//! Every message carries the loop's `tick` and, but for `/setpoints` (logged at the point's
//! `arrival_ns`), its CLOCK_MONOTONIC `time_ns`, so messages of the same tick can be joined
//! again. Non-finite numbers (which trip the
//! safety supervisor) are written as JSON `null`, the schemas allow it, and the readers
//! here turn them back into NaN.

use super::estimate_error::EstimateTruth;
use a1_proto::Leg;
use leg_loop::names::{Implausible, PathSource};
use leg_loop::telemetry::{
    ControllerMode, Event, FaultReason, JOINTS, Sample, SetpointRecord, SupervisorState,
};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// Message encoding of every channel (MCAP well-known encoding).
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every channel (MCAP well-known encoding).
pub const SCHEMA_ENCODING: &str = "jsonschema";

pub const STATE_TOPIC: &str = "/state";
pub const COMMAND_TOPIC: &str = "/command";
pub const ESTIMATES_TOPIC: &str = "/estimates";
pub const TIMING_TOPIC: &str = "/timing";
pub const EVENTS_TOPIC: &str = "/events";
/// The streamed points the legs took ([`SetpointMessage`]); recordings only.
pub const SETPOINTS_TOPIC: &str = "/setpoints";
/// The leg's links as a transform tree (`foxglove.FrameTransforms`, protobuf).
pub const TF_TOPIC: &str = "/tf";
pub const TF_SCHEMA_NAME: &str = "foxglove.FrameTransforms";
/// The URDF a 3D panel draws the leg from ([`RobotDescriptionMessage`]).
pub const ROBOT_DESCRIPTION_TOPIC: &str = "/robot_description";
/// The ROS message name Foxglove's URDF layer looks for on a topic source.
pub const ROBOT_DESCRIPTION_SCHEMA_NAME: &str = "std_msgs/String";

/// Measured state of the leg and the supervisor at one tick.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateMessage {
    pub tick: u64,
    pub time_ns: u64,
    /// The leg (recordings made before there were several have it missing: FR, their one
    /// leg).
    #[serde(default = "first_leg")]
    pub leg: Leg,
    pub config_generation: u64,
    pub state: SupervisorState,
    pub mode: ControllerMode,
    /// What drove the leg's desired path (absent in older recordings: the file's, the only
    /// source there was).
    #[serde(default)]
    pub source: PathSource,
    pub fresh_state: bool,
    pub fault: FaultReason,
    #[serde(with = "nullable_array")]
    pub q: [f64; JOINTS],
    #[serde(with = "nullable_array")]
    pub dq: [f64; JOINTS],
    /// The estimated joint velocity the controller used, rad/s (`[estimation]`; absent in
    /// older recordings).
    #[serde(default, with = "nullable_array")]
    pub dq_est: [f64; JOINTS],
    #[serde(with = "nullable_array")]
    pub tau_est: [f64; JOINTS],
    /// Motor winding temperatures, deg C (absent in recordings made before it was recorded).
    #[serde(default)]
    pub temperature: [f64; JOINTS],
    /// Why this tick's state was not used (`none`: it was, or none came); q, dq, tau_est and
    /// temperature are then the last plausible state's (absent in older recordings).
    #[serde(default)]
    pub implausible: Implausible,
    /// The newest state's age by the robot's clock, relative to the least late seen, ms
    /// (absent in older recordings).
    #[serde(default)]
    pub state_age_ms: f64,
}

/// References and commands at one tick.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandMessage {
    pub tick: u64,
    pub time_ns: u64,
    /// The leg (recordings made before there were several have it missing: FR, their one
    /// leg).
    #[serde(default = "first_leg")]
    pub leg: Leg,
    #[serde(with = "nullable_array")]
    pub q_d: [f64; JOINTS],
    #[serde(with = "nullable_array")]
    pub dq_d: [f64; JOINTS],
    #[serde(with = "nullable_array")]
    pub q_r: [f64; JOINTS],
    #[serde(with = "nullable_array")]
    pub tau_raw: [f64; JOINTS],
    #[serde(with = "nullable_array")]
    pub tau_cmd: [f64; JOINTS],
    #[serde(with = "nullable_array")]
    pub kp_cmd: [f64; JOINTS],
    #[serde(with = "nullable_array")]
    pub kd_cmd: [f64; JOINTS],
    pub limited: [bool; JOINTS],
}

/// Parameter estimates and adaptation health at one tick.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimatesMessage {
    pub tick: u64,
    pub time_ns: u64,
    /// The leg (recordings made before there were several have it missing: FR, their one
    /// leg).
    #[serde(default = "first_leg")]
    pub leg: Leg,
    pub mode: ControllerMode,
    #[serde(with = "nullable_vec")]
    pub estimates: Vec<f64>,
    #[serde(with = "nullable_scalar")]
    pub prediction_error_norm: f64,
    #[serde(with = "nullable_scalar")]
    pub sigma_min: f64,
    /// Relative error of the estimates' identifiable part when the truth is known (the
    /// embedded emulator), else null ([`super::estimate_error`]); absent in older recordings.
    #[serde(default)]
    pub estimate_error: Option<f64>,
}

/// Loop timing at one tick, and the drop counters when the tick was recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimingMessage {
    pub tick: u64,
    pub time_ns: u64,
    pub wake_latency_ns: u64,
    pub compute_ns: u64,
    /// Samples the RT loop dropped so far because the recorder fell behind.
    pub samples_dropped: u64,
    pub events_dropped: u64,
}

/// One streamed point a leg took: a [`SetpointRecord`] with the channels' null convention
/// for non-finite numbers (the producers refuse them, but a file must still read).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SetpointMessage {
    /// The tick that took it.
    pub tick: u64,
    pub leg: Leg,
    pub source: PathSource,
    /// When it arrived (its log time) and when it is due (before the delay), ns of
    /// CLOCK_MONOTONIC.
    pub arrival_ns: u64,
    pub due_ns: u64,
    #[serde(with = "nullable_array")]
    pub q: [f64; JOINTS],
    /// `null` when the stream gave none.
    #[serde(with = "nullable_option_array")]
    pub dq: Option<[f64; JOINTS]>,
    #[serde(with = "nullable_option_array")]
    pub ddq: Option<[f64; JOINTS]>,
    /// It left the path: the leg ramped to it.
    pub jump: bool,
    /// From its arrival to the command of the tick that took it, ns.
    pub latency_ns: u64,
}

impl From<&SetpointRecord> for SetpointMessage {
    fn from(r: &SetpointRecord) -> Self {
        SetpointMessage {
            tick: r.tick,
            leg: r.leg,
            source: r.source,
            arrival_ns: r.arrival_ns,
            due_ns: r.due_ns,
            q: r.q,
            dq: r.dq,
            ddq: r.ddq,
            jump: r.jump,
            latency_ns: r.latency_ns,
        }
    }
}

impl From<SetpointMessage> for SetpointRecord {
    fn from(m: SetpointMessage) -> Self {
        SetpointRecord {
            tick: m.tick,
            leg: m.leg,
            source: m.source,
            arrival_ns: m.arrival_ns,
            due_ns: m.due_ns,
            q: m.q,
            dq: m.dq,
            ddq: m.ddq,
            jump: m.jump,
            latency_ns: m.latency_ns,
        }
    }
}

fn first_leg() -> Leg {
    Leg::FR
}

impl StateMessage {
    pub fn from_sample(s: &Sample) -> Self {
        StateMessage {
            tick: s.tick,
            time_ns: s.time_ns,
            leg: s.leg,
            config_generation: s.config_generation,
            state: s.state,
            mode: s.mode,
            source: s.source,
            fresh_state: s.fresh_state,
            fault: s.fault,
            q: s.q,
            dq: s.dq,
            dq_est: s.dq_est,
            tau_est: s.tau_est,
            temperature: s.temperature,
            implausible: s.implausible,
            state_age_ms: s.state_age_ns as f64 * 1e-6,
        }
    }
}

impl CommandMessage {
    pub fn from_sample(s: &Sample) -> Self {
        CommandMessage {
            tick: s.tick,
            time_ns: s.time_ns,
            leg: s.leg,
            q_d: s.q_d,
            dq_d: s.dq_d,
            q_r: s.q_r,
            tau_raw: s.tau_raw,
            tau_cmd: s.tau_cmd,
            kp_cmd: s.kp_cmd,
            kd_cmd: s.kd_cmd,
            limited: s.limited,
        }
    }
}

impl EstimatesMessage {
    /// The sample's estimates, with their error against `truth` when it is known.
    pub fn from_sample_and_truth(s: &Sample, truth: Option<&EstimateTruth>) -> Self {
        let mut m = Self::from_sample(s);
        m.estimate_error = truth
            .and_then(|t| t.error(s.estimates()))
            .filter(|e| e.is_finite());
        m
    }

    pub fn from_sample(s: &Sample) -> Self {
        EstimatesMessage {
            tick: s.tick,
            time_ns: s.time_ns,
            leg: s.leg,
            mode: s.mode,
            estimates: s.estimates().to_vec(),
            prediction_error_norm: s.prediction_error_norm,
            sigma_min: s.sigma_min,
            estimate_error: None,
        }
    }
}

impl TimingMessage {
    pub fn from_sample(s: &Sample, samples_dropped: u64, events_dropped: u64) -> Self {
        TimingMessage {
            tick: s.tick,
            time_ns: s.time_ns,
            wake_latency_ns: s.wake_latency_ns,
            compute_ns: s.compute_ns,
            samples_dropped,
            events_dropped,
        }
    }
}

/// One channel of the recording and of the live view: topic, schema and encoding.
#[derive(Clone, Debug)]
pub struct ChannelSpec {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub schema: SchemaData,
}

/// A channel's schema: our JSON schemas, or a Foxglove well-known protobuf schema.
#[derive(Clone, Debug)]
pub enum SchemaData {
    Json(Value),
    /// A serialized protobuf `FileDescriptorSet`.
    Protobuf(std::borrow::Cow<'static, [u8]>),
}

impl ChannelSpec {
    /// MCAP / Foxglove message encoding ("json" or "protobuf").
    pub fn message_encoding(&self) -> &'static str {
        match self.schema {
            SchemaData::Json(_) => MESSAGE_ENCODING,
            SchemaData::Protobuf(_) => "protobuf",
        }
    }

    /// MCAP / Foxglove schema encoding ("jsonschema" or "protobuf").
    pub fn schema_encoding(&self) -> &'static str {
        match self.schema {
            SchemaData::Json(_) => SCHEMA_ENCODING,
            SchemaData::Protobuf(_) => "protobuf",
        }
    }

    /// The schema as written into a file or an advertisement.
    pub fn schema_bytes(&self) -> Vec<u8> {
        match &self.schema {
            // A Value always serializes (string keys, no custom types).
            SchemaData::Json(v) => serde_json::to_vec(v).unwrap_or_default(),
            SchemaData::Protobuf(bytes) => bytes.to_vec(),
        }
    }

    /// The JSON schema, for JSON channels.
    pub fn json_schema(&self) -> Option<&Value> {
        match &self.schema {
            SchemaData::Json(v) => Some(v),
            SchemaData::Protobuf(_) => None,
        }
    }
}

/// Index of each topic in [`channel_specs`] (the writer's and the live view's channel tables).
pub mod slot {
    pub const STATE: usize = 0;
    pub const COMMAND: usize = 1;
    pub const ESTIMATES: usize = 2;
    pub const TIMING: usize = 3;
    pub const EVENTS: usize = 4;
    pub const TF: usize = 5;
    pub const ROBOT_DESCRIPTION: usize = 6;
    /// Channels of [`super::channel_specs`] (the live view's and the recording's).
    pub const COUNT: usize = 7;
    /// `/setpoints`, the first of [`super::recording_channel_specs`]' own.
    pub const SETPOINTS: usize = 7;
    /// Channels of [`super::recording_channel_specs`].
    pub const RECORDING_COUNT: usize = 8;
}

/// The channels, in the order they are registered in a recording (the live view advertises
/// the same): the five of every tick and event, then the leg's frame transforms and the URDF
/// a 3D panel draws.
pub fn channel_specs() -> Vec<ChannelSpec> {
    let json = |topic, schema_name, schema| ChannelSpec {
        topic,
        schema_name,
        schema: SchemaData::Json(schema),
    };
    let transforms = <foxglove::messages::FrameTransforms as foxglove::Encode>::get_schema()
        .map_or(std::borrow::Cow::Borrowed(&[][..]), |s| s.data);
    vec![
        json(STATE_TOPIC, "a1legd.State", state_schema()),
        json(COMMAND_TOPIC, "a1legd.Command", command_schema()),
        json(ESTIMATES_TOPIC, "a1legd.Estimates", estimates_schema()),
        json(TIMING_TOPIC, "a1legd.Timing", timing_schema()),
        json(EVENTS_TOPIC, "a1legd.Event", event_schema()),
        ChannelSpec {
            topic: TF_TOPIC,
            schema_name: TF_SCHEMA_NAME,
            schema: SchemaData::Protobuf(transforms),
        },
        json(
            ROBOT_DESCRIPTION_TOPIC,
            ROBOT_DESCRIPTION_SCHEMA_NAME,
            robot_description_schema(),
        ),
    ]
}

/// The channels of a recording, in [`slot`] order: [`channel_specs`], then `/setpoints`,
/// which the live view does not advertise (it is not fed setpoint records).
pub fn recording_channel_specs() -> Vec<ChannelSpec> {
    let mut specs = channel_specs();
    specs.push(ChannelSpec {
        topic: SETPOINTS_TOPIC,
        schema_name: "a1legd.Setpoint",
        schema: SchemaData::Json(setpoint_schema()),
    });
    specs
}

const JSON_SCHEMA_DIALECT: &str = "https://json-schema.org/draft/2020-12/schema";

fn object(title: &str, description: &str, properties: Value, required: &[&str]) -> Value {
    json!({
        "$schema": JSON_SCHEMA_DIALECT,
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

fn counter(description: &str) -> Value {
    json!({ "type": "integer", "minimum": 0, "description": description })
}

fn number(description: &str) -> Value {
    json!({ "type": ["number", "null"], "description": description })
}

fn per_joint(description: &str) -> Value {
    json!({
        "type": "array",
        "description": format!("{description}; hip, thigh, calf (null where not finite)"),
        "items": { "type": ["number", "null"] },
        "minItems": JOINTS,
        "maxItems": JOINTS,
    })
}

fn leg_property() -> Value {
    json!({ "type": "string", "enum": Leg::ALL.map(|l| l.name()),
            "description": "the leg: FR, FL, RR or RL (one message per driven leg and tick)" })
}

fn supervisor_state_enum() -> Vec<Value> {
    SupervisorState::names().map(Value::from).collect()
}

fn controller_mode_enum() -> Vec<Value> {
    ControllerMode::ALL
        .iter()
        .map(|m| Value::from(m.name()))
        .collect()
}

fn fault_reason_enum() -> Vec<Value> {
    FaultReason::names().map(Value::from).collect()
}

fn path_source_property(description: &str) -> Value {
    json!({ "type": "string", "enum": PathSource::names().map(Value::from).collect::<Vec<_>>(),
            "description": description })
}

/// Like [`per_joint`], or `null` when the stream gave none.
fn optional_per_joint(description: &str) -> Value {
    json!({
        "type": ["array", "null"],
        "description": format!("{description}; hip, thigh, calf (null: not given; entries null where not finite)"),
        "items": { "type": ["number", "null"] },
        "minItems": JOINTS,
        "maxItems": JOINTS,
    })
}

fn tick_and_time() -> [(&'static str, Value); 2] {
    [
        ("tick", counter("RT loop tick index since the loop started")),
        (
            "time_ns",
            counter("CLOCK_MONOTONIC at the tick's deadline, ns"),
        ),
    ]
}

fn with_tick_and_time(extra: Value) -> Value {
    let mut properties = serde_json::Map::new();
    for (k, v) in tick_and_time() {
        properties.insert(k.to_string(), v);
    }
    if let Value::Object(extra) = extra {
        properties.extend(extra);
    }
    Value::Object(properties)
}

pub fn state_schema() -> Value {
    object(
        "a1legd.State",
        "Measured joint state and supervisor state at one tick",
        with_tick_and_time(json!({
            "leg": leg_property(),
            "config_generation": counter("generation of the configuration the tick ran with"),
            "state": { "type": "string", "enum": supervisor_state_enum(),
                       "description": "safety supervisor state" },
            "mode": { "type": "string", "enum": controller_mode_enum(),
                      "description": "controller mode" },
            "source": path_source_property("what drove the leg's desired path: file (the configured trajectory), ros2 or local (streamed setpoints)"),
            "fresh_state": { "type": "boolean",
                             "description": "a new valid state datagram arrived this tick" },
            "fault": { "type": "string", "enum": fault_reason_enum(),
                       "description": "latched fault reason (none outside fault)" },
            "q": per_joint("measured joint position, rad"),
            "dq": per_joint("joint velocity as the motors report it, rad/s"),
            "dq_est": per_joint("estimated joint velocity the controller used, rad/s"),
            "tau_est": per_joint("torque estimated by the motors, N m"),
            "temperature": per_joint("motor winding temperature, deg C"),
            "implausible": { "type": "string",
                             "enum": Implausible::names().map(Value::from).collect::<Vec<_>>(),
                             "description": "why this tick's state was not used (none: it was, or none came); the measured values are then the last plausible state's" },
            "state_age_ms": { "type": "number",
                              "description": "the newest state's age by the robot's clock, relative to the least late seen, ms" },
        })),
        &[
            "tick",
            "time_ns",
            "leg",
            "config_generation",
            "state",
            "mode",
            "source",
            "fresh_state",
            "fault",
            "q",
            "dq",
            "dq_est",
            "tau_est",
            "temperature",
            "implausible",
            "state_age_ms",
        ],
    )
}

pub fn command_schema() -> Value {
    object(
        "a1legd.Command",
        "References and the command sent at one tick",
        with_tick_and_time(json!({
            "leg": leg_property(),
            "q_d": per_joint("desired position (reference model output), rad"),
            "dq_d": per_joint("desired velocity, rad/s"),
            "q_r": per_joint("raw reference trajectory position, rad"),
            "tau_raw": per_joint("torque the controller asked for, N m"),
            "tau_cmd": per_joint("feed-forward torque sent after the limits, N m"),
            "kp_cmd": per_joint("position gain sent, N m/rad"),
            "kd_cmd": per_joint("velocity gain sent, N m s/rad"),
            "limited": {
                "type": "array",
                "description": "joints whose torque the limiter clipped; hip, thigh, calf",
                "items": { "type": "boolean" },
                "minItems": JOINTS,
                "maxItems": JOINTS,
            },
        })),
        &[
            "tick", "time_ns", "leg", "q_d", "dq_d", "q_r", "tau_raw", "tau_cmd", "kp_cmd",
            "kd_cmd", "limited",
        ],
    )
}

pub fn estimates_schema() -> Value {
    object(
        "a1legd.Estimates",
        "Parameter estimates and adaptation health at one tick",
        with_tick_and_time(json!({
            "leg": leg_property(),
            "mode": { "type": "string", "enum": controller_mode_enum(),
                      "description": "controller mode" },
            "estimates": {
                "type": "array",
                "description": "leading parameter estimates of the controller (empty for non-adaptive modes)",
                "items": { "type": ["number", "null"] },
            },
            "prediction_error_norm": number("norm of the momentum-filter prediction error"),
            "sigma_min": number("smallest singular value of the extended regressor"),
            "estimate_error": {
                "type": ["number", "null"],
                "description": "relative error of the identifiable part of the estimates, |P (est - truth)| / |P truth|, when the truth is known (embedded emulator); null otherwise",
            },
        })),
        &[
            "tick",
            "time_ns",
            "leg",
            "mode",
            "estimates",
            "prediction_error_norm",
            "sigma_min",
            "estimate_error",
        ],
    )
}

pub fn timing_schema() -> Value {
    object(
        "a1legd.Timing",
        "RT loop timing at one tick",
        with_tick_and_time(json!({
            "wake_latency_ns": counter("time woken past the deadline, ns"),
            "compute_ns": counter("time from wake-up to command sent, ns"),
            "samples_dropped": counter("samples dropped so far because the recorder fell behind"),
            "events_dropped": counter("events dropped so far because the recorder fell behind"),
        })),
        &[
            "tick",
            "time_ns",
            "wake_latency_ns",
            "compute_ns",
            "samples_dropped",
            "events_dropped",
        ],
    )
}

pub fn setpoint_schema() -> Value {
    object(
        "a1legd.Setpoint",
        "A streamed point a leg took (logged at its arrival); enough to run the generator again",
        json!({
            "tick": counter("RT loop tick that took the point"),
            "leg": { "type": "string", "enum": Leg::ALL.map(|l| l.name()),
                     "description": "the leg that took it (a point for several legs is one message per leg)" },
            "source": path_source_property("the stream it came from: ros2 or local"),
            "arrival_ns": counter("CLOCK_MONOTONIC when the message arrived, ns (the log time)"),
            "due_ns": counter("CLOCK_MONOTONIC when the point is due, before the stream delay, ns"),
            "q": per_joint("position, rad"),
            "dq": optional_per_joint("velocity, rad/s"),
            "ddq": optional_per_joint("acceleration, rad/s^2"),
            "jump": { "type": "boolean",
                      "description": "the point left the path: the leg ramped to it" },
            "latency_ns": counter("from its arrival to the command of the tick that took it, ns"),
        }),
        &[
            "tick",
            "leg",
            "source",
            "arrival_ns",
            "due_ns",
            "q",
            "dq",
            "ddq",
            "jump",
            "latency_ns",
        ],
    )
}

pub fn event_schema() -> Value {
    let kinds = [
        "started",
        "config_reloaded",
        "config_applied",
        "config_refused",
        "state_change",
        "fault",
        "rearm",
        "estop",
        "stopping",
        "temperature_warning",
        "last_gasp",
    ];
    object(
        "a1legd.Event",
        "Something that happened: state changes, faults, configuration reloads, commands",
        with_tick_and_time(json!({
            "kind": { "type": "string", "enum": kinds, "description": "what happened" },
            "message": { "type": "string", "description": "human-readable detail" },
            "leg": { "type": "string", "enum": Leg::ALL.map(|l| l.name()),
                     "description": "the leg it happened to (absent: the robot or the daemon as a whole)" },
            "generation": counter("configuration generation (config_reloaded, config_applied)"),
            "mode": { "type": "string", "enum": controller_mode_enum(),
                      "description": "controller mode of the applied configuration (config_applied)" },
            "from": { "type": "string", "enum": supervisor_state_enum(),
                      "description": "previous supervisor state (state_change)" },
            "to": { "type": "string", "enum": supervisor_state_enum(),
                    "description": "new supervisor state (state_change)" },
            "reason": { "type": "string", "enum": fault_reason_enum(),
                        "description": "fault or e-stop reason (fault, estop)" },
            "joint": counter("joint index, 0 hip, 1 thigh, 2 calf (temperature_warning)"),
            "celsius": { "type": "number",
                         "description": "motor temperature, deg C (temperature_warning)" },
        })),
        &["tick", "time_ns", "kind", "message"],
    )
}

/// The robot's URDF, in the shape of ROS's `std_msgs/String`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotDescriptionMessage {
    pub data: String,
}

pub fn robot_description_schema() -> Value {
    object(
        "std_msgs/String",
        "The robot's URDF (trunk and driven legs, with visual geometry), for 3D panels",
        json!({ "data": { "type": "string", "description": "URDF XML" } }),
        &["data"],
    )
}

/// Serializes an event for `/events` (the telemetry type's own JSON form).
pub fn event_json(event: &Event) -> Result<Vec<u8>, serde_json::Error> {
    serde_json::to_vec(event)
}

/// `[f64; N]` whose non-finite entries are written as `null` and read back as NaN.
mod nullable_array {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer, const N: usize>(v: &[f64; N], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| x.is_finite().then_some(*x)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<[f64; N], D::Error> {
        let v: Vec<Option<f64>> = Vec::deserialize(d)?;
        if v.len() != N {
            return Err(serde::de::Error::invalid_length(
                v.len(),
                &format!("an array of {N} numbers").as_str(),
            ));
        }
        let mut out = [f64::NAN; N];
        for (o, x) in out.iter_mut().zip(v) {
            *o = x.unwrap_or(f64::NAN);
        }
        Ok(out)
    }
}

/// `Option<[f64; N]>`: `None` as `null`, else as [`nullable_array`].
mod nullable_option_array {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer, const N: usize>(
        v: &Option<[f64; N]>,
        s: S,
    ) -> Result<S::Ok, S::Error> {
        match v {
            Some(v) => super::nullable_array::serialize(v, s),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<Option<[f64; N]>, D::Error> {
        let Some(v) = Option::<Vec<Option<f64>>>::deserialize(d)? else {
            return Ok(None);
        };
        if v.len() != N {
            return Err(serde::de::Error::invalid_length(
                v.len(),
                &format!("an array of {N} numbers or null").as_str(),
            ));
        }
        let mut out = [f64::NAN; N];
        for (o, x) in out.iter_mut().zip(v) {
            *o = x.unwrap_or(f64::NAN);
        }
        Ok(Some(out))
    }
}

/// `Vec<f64>` with the same null convention.
mod nullable_vec {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| x.is_finite().then_some(*x)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let v: Vec<Option<f64>> = Vec::deserialize(d)?;
        Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
    }
}

/// `f64` with the same null convention.
mod nullable_scalar {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Sample {
        let mut s = Sample {
            tick: 12,
            time_ns: 34_000_000,
            config_generation: 2,
            state: SupervisorState::Run,
            mode: ControllerMode::Proposed,
            fresh_state: true,
            q: [0.1, f64::NAN, -1.2],
            estimates_len: 3,
            prediction_error_norm: f64::INFINITY,
            sigma_min: 0.5,
            ..Sample::default()
        };
        s.estimates[..3].copy_from_slice(&[1.0, 2.0, 3.0]);
        s
    }

    #[test]
    fn non_finite_values_become_null_and_read_back_as_nan() {
        let s = sample();
        let state = serde_json::to_value(StateMessage::from_sample(&s)).unwrap();
        assert_eq!(state["q"], json!([0.1, null, -1.2]));
        let back: StateMessage = serde_json::from_value(state).unwrap();
        assert_eq!(back.q[0], 0.1);
        assert!(back.q[1].is_nan());
        let est = serde_json::to_value(EstimatesMessage::from_sample(&s)).unwrap();
        assert_eq!(est["prediction_error_norm"], Value::Null);
        assert_eq!(est["estimates"], json!([1.0, 2.0, 3.0]));
        let back: EstimatesMessage = serde_json::from_value(est).unwrap();
        assert!(back.prediction_error_norm.is_nan());
        assert_eq!(back.sigma_min, 0.5);
    }

    #[test]
    fn wrong_joint_count_is_refused_on_read() {
        let mut v = serde_json::to_value(StateMessage::from_sample(&sample())).unwrap();
        v["dq"] = json!([1.0, 2.0]);
        let err = serde_json::from_value::<StateMessage>(v).unwrap_err();
        assert!(err.to_string().contains("3 numbers"), "{err}");
    }

    #[test]
    fn slots_name_the_channels_in_their_order() {
        let topics: Vec<_> = channel_specs().iter().map(|c| c.topic).collect();
        assert_eq!(topics.len(), slot::COUNT);
        for (slot, topic) in [
            (slot::STATE, STATE_TOPIC),
            (slot::COMMAND, COMMAND_TOPIC),
            (slot::ESTIMATES, ESTIMATES_TOPIC),
            (slot::TIMING, TIMING_TOPIC),
            (slot::EVENTS, EVENTS_TOPIC),
            (slot::TF, TF_TOPIC),
            (slot::ROBOT_DESCRIPTION, ROBOT_DESCRIPTION_TOPIC),
        ] {
            assert_eq!(topics[slot], topic);
        }
        // A recording has the same channels in the same slots, then its own.
        let recorded: Vec<_> = recording_channel_specs().iter().map(|c| c.topic).collect();
        assert_eq!(recorded.len(), slot::RECORDING_COUNT);
        assert_eq!(recorded[..slot::COUNT], topics[..]);
        assert_eq!(recorded[slot::SETPOINTS], SETPOINTS_TOPIC);
        let tf = &channel_specs()[slot::TF];
        assert_eq!(
            (tf.message_encoding(), tf.schema_encoding()),
            ("protobuf", "protobuf")
        );
        assert!(!tf.schema_bytes().is_empty());
    }

    fn setpoint_record(dq: Option<[f64; JOINTS]>) -> SetpointRecord {
        SetpointRecord {
            tick: 40,
            leg: Leg::RL,
            source: PathSource::Ros2,
            arrival_ns: 39_500_000,
            due_ns: 41_500_000,
            q: [0.0, 0.7, -1.4],
            dq,
            ddq: None,
            jump: true,
            latency_ns: 520_000,
        }
    }

    #[test]
    fn every_schema_requires_exactly_what_its_message_writes() {
        let s = sample();
        let specs = recording_channel_specs();
        let messages = [
            (
                slot::STATE,
                serde_json::to_value(StateMessage::from_sample(&s)).unwrap(),
            ),
            (
                slot::COMMAND,
                serde_json::to_value(CommandMessage::from_sample(&s)).unwrap(),
            ),
            (
                slot::ESTIMATES,
                serde_json::to_value(EstimatesMessage::from_sample(&s)).unwrap(),
            ),
            (
                slot::TIMING,
                serde_json::to_value(TimingMessage::from_sample(&s, 1, 2)).unwrap(),
            ),
            (
                slot::SETPOINTS,
                serde_json::to_value(SetpointMessage::from(&setpoint_record(None))).unwrap(),
            ),
            (
                slot::SETPOINTS,
                serde_json::to_value(SetpointMessage::from(&setpoint_record(Some([0.1; 3]))))
                    .unwrap(),
            ),
        ];
        for (slot, message) in messages {
            let spec = &specs[slot];
            let schema = spec.json_schema().unwrap();
            let required: Vec<&str> = schema["required"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_str().unwrap())
                .collect();
            let mut keys: Vec<&str> = message
                .as_object()
                .unwrap()
                .keys()
                .map(|k| k.as_str())
                .collect();
            keys.sort_unstable();
            let mut required_sorted = required.clone();
            required_sorted.sort_unstable();
            assert_eq!(keys, required_sorted, "{}", spec.topic);
            for key in required {
                assert!(
                    schema["properties"].get(key).is_some(),
                    "{} lacks a property for {key}",
                    spec.topic
                );
            }
        }
    }

    #[test]
    fn setpoint_messages_keep_absent_derivatives_apart_from_given_ones() {
        let none = serde_json::to_value(SetpointMessage::from(&setpoint_record(None))).unwrap();
        assert_eq!(none["dq"], Value::Null);
        assert_eq!(none["ddq"], Value::Null);
        assert_eq!(none["source"], "ros2");
        assert_eq!(none["leg"], "RL");
        let back: SetpointMessage = serde_json::from_value(none).unwrap();
        assert_eq!(SetpointRecord::from(back), setpoint_record(None));

        let given = setpoint_record(Some([0.5, f64::NAN, -0.25]));
        let v = serde_json::to_value(SetpointMessage::from(&given)).unwrap();
        assert_eq!(v["dq"], json!([0.5, null, -0.25]));
        let back = SetpointRecord::from(serde_json::from_value::<SetpointMessage>(v).unwrap());
        let dq = back.dq.expect("given");
        assert_eq!((dq[0], dq[2]), (0.5, -0.25));
        assert!(dq[1].is_nan());

        let mut short = serde_json::to_value(SetpointMessage::from(&given)).unwrap();
        short["ddq"] = json!([1.0]);
        let err = serde_json::from_value::<SetpointMessage>(short).unwrap_err();
        assert!(err.to_string().contains("3 numbers or null"), "{err}");
    }

    #[test]
    fn state_without_a_source_reads_as_the_file_path() {
        let mut v = serde_json::to_value(StateMessage::from_sample(&Sample {
            source: PathSource::Local,
            ..sample()
        }))
        .unwrap();
        assert_eq!(v["source"], "local");
        v.as_object_mut().unwrap().remove("source");
        let back: StateMessage = serde_json::from_value(v).unwrap();
        assert_eq!(back.source, PathSource::File);
    }

    #[test]
    fn schema_enums_name_every_path_source() {
        let names: Vec<Value> = PathSource::names().map(Value::from).collect();
        assert_eq!(
            state_schema()["properties"]["source"]["enum"],
            Value::from(names.clone())
        );
        assert_eq!(
            setpoint_schema()["properties"]["source"]["enum"],
            Value::from(names)
        );
    }

    #[test]
    fn event_schema_lists_every_event_kind() {
        use leg_loop::telemetry::EventKind;
        let kinds = [
            EventKind::Started,
            EventKind::ConfigReloaded { generation: 2 },
            EventKind::ConfigApplied {
                generation: 2,
                mode: ControllerMode::Hold,
            },
            EventKind::ConfigRefused,
            EventKind::StateChange {
                from: SupervisorState::Ramp,
                to: SupervisorState::Run,
            },
            EventKind::Fault {
                reason: FaultReason::Power,
            },
            EventKind::Rearm,
            EventKind::Estop {
                reason: FaultReason::OperatorEstop,
            },
            EventKind::Stopping,
            EventKind::TemperatureWarning {
                joint: 1,
                celsius: 61.0,
            },
            EventKind::LastGasp,
        ];
        let schema = event_schema();
        let allowed = schema["properties"]["kind"]["enum"].as_array().unwrap();
        for kind in kinds {
            let v: Value =
                serde_json::from_slice(&event_json(&Event::new(1, 2, kind, "m")).unwrap()).unwrap();
            assert!(allowed.contains(&v["kind"]), "{v}");
            for key in v.as_object().unwrap().keys() {
                assert!(schema["properties"].get(key).is_some(), "{key} of {v}");
            }
        }
    }

    #[test]
    fn enums_in_schemas_match_the_serialized_names() {
        let schema = state_schema();
        let states = schema["properties"]["state"]["enum"].as_array().unwrap();
        assert!(states.contains(&json!("run")));
        assert!(states.contains(&json!("fault")));
        assert!(!states.contains(&Value::Null));
        let reasons = schema["properties"]["fault"]["enum"].as_array().unwrap();
        assert!(reasons.contains(&json!("operator_estop")));
    }
}
