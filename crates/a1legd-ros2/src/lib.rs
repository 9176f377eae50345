//! The daemon's ROS 2 interface, over DDS in pure Rust (ros2-client on RustDDS): buildable and
//! testable on a machine without ROS. Out: `sensor_msgs/JointState` of the driven joints on
//! `joint_states` (position, velocity, effort = the motors' torque estimate), the desired
//! trajectory the same way on `joint_states_desired`, and supervisor state, mode and fault as
//! `diagnostic_msgs/DiagnosticArray` on `diagnostics`. QoS as ROS expects: reliable, volatile,
//! keep-last 10.
//!
//! In, when `accept_setpoints`: `trajectory_msgs/JointTrajectory` on `joint_trajectory` and
//! `std_msgs/Float64MultiArray` (the twelve joints' positions, or positions and velocities) on
//! `commands`, taken without waiting and validated by [`setpoints`] into points of the
//! setpoint stream before anything uses them.
//!
//! Never on the RT thread: the daemon runs a [`Ros2Node`] on a thread of its own, fed from
//! the telemetry fan-out. A reliable writer whose window is full would wait; these writers
//! are set to fail at once instead ([`WhenFull::Fail`]), and the failure is counted.

pub mod messages;
pub mod setpoints;

use leg_loop::telemetry::{Sample, SupervisorState};
use messages::{
    DiagnosticArray, DiagnosticStatus, Float64MultiArray, Header, JointState, JointTrajectory,
    KeyValue,
};
use ros2_client::builtin_interfaces::Time;
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile, Spinner,
    Subscription,
};
use std::net::IpAddr;
use std::sync::atomic::{AtomicU64, Ordering};

pub const JOINT_STATES_TOPIC: &str = "joint_states";
pub const DESIRED_TOPIC: &str = "joint_states_desired";
pub const DIAGNOSTICS_TOPIC: &str = "diagnostics";
pub const TRAJECTORY_TOPIC: &str = "joint_trajectory";
pub const COMMANDS_TOPIC: &str = "commands";

/// A setpoint message as it arrived (validated by [`setpoints`]).
#[derive(Clone, Debug)]
pub enum Setpoint {
    Trajectory(messages::JointTrajectory),
    Positions(messages::Float64MultiArray),
}

/// Why the ROS 2 interface did not start.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    #[error("ros2: cannot join DDS domain {domain}: {reason}")]
    Participant { domain: u16, reason: String },
    #[error("ros2.namespace {namespace:?} / node {node:?}: {reason}")]
    Name {
        namespace: String,
        node: String,
        reason: String,
    },
    #[error("ros2: cannot create {what}: {reason}")]
    Create { what: String, reason: String },
}

/// How the node joins ROS 2.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ros2Options {
    pub domain_id: u16,
    /// ROS namespace of the node and its topics, e.g. "/" or "/a1".
    pub namespace: String,
    pub node_name: String,
    /// The only networks DDS uses (discovery and data); empty: every interface.
    pub networks: Vec<IpAddr>,
    /// URDF names of the driven joints: hip, thigh, calf of each driven leg, in leg order.
    pub joint_names: Vec<String>,
    /// `header.frame_id` of every message.
    pub frame_id: String,
    /// Subscribe to `joint_trajectory` and `commands`.
    pub accept_setpoints: bool,
}

/// Publishes counted: what went out and what a full writer refused.
#[derive(Debug, Default)]
pub struct WriterCounters {
    pub published: AtomicU64,
    pub refused: AtomicU64,
    /// Setpoint messages that did not decode.
    pub undecodable: AtomicU64,
}

/// The node and its writers. Its [`Spinner`] (DDS discovery and graph bookkeeping) must be
/// run by the caller, on the same thread or another.
pub struct Ros2Node {
    // Kept alive: dropping the node ends its spinner.
    _node: Node,
    joint_states: Publisher<JointState>,
    desired: Publisher<JointState>,
    diagnostics: Publisher<DiagnosticArray>,
    setpoints: Option<(
        Subscription<JointTrajectory>,
        Subscription<Float64MultiArray>,
    )>,
    options: Ros2Options,
    counters: std::sync::Arc<WriterCounters>,
}

/// Reliable, volatile, keep-last 10; a full window fails at once instead of waiting.
pub fn qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Fail,
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// Readers: reliable (a best-effort reader never matches ROS's reliable writers' intent),
/// volatile, keep-last 10.
pub fn reader_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Fail,
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

impl Ros2Node {
    pub fn new(options: Ros2Options) -> Result<(Ros2Node, Spinner), Ros2Error> {
        let mut participant = DomainParticipantBuilder::new(options.domain_id);
        if !options.networks.is_empty() {
            participant = participant.with_only_networks(options.networks.iter().copied());
        }
        let participant = participant.build().map_err(|e| Ros2Error::Participant {
            domain: options.domain_id,
            reason: e.to_string(),
        })?;

        let context =
            Context::from_domain_participant(participant).map_err(creation_error("context"))?;
        let name_err = |e: ros2_client::names::NameError| Ros2Error::Name {
            namespace: options.namespace.clone(),
            node: options.node_name.clone(),
            reason: format!("{e:?}"),
        };
        let node_name = NodeName::new(&options.namespace, &options.node_name).map_err(name_err)?;
        let mut node = context
            .new_node(node_name, NodeOptions::new().enable_rosout(false))
            .map_err(creation_error("node"))?;
        let qos = qos();
        let topic = |topic: &str, package: &str, type_name: &str| {
            let name = Name::new(&options.namespace, topic).map_err(name_err)?;
            node.create_topic(&name, MessageTypeName::new(package, type_name), &qos)
                .map_err(creation_error(topic))
        };
        let joint_states_topic = topic(JOINT_STATES_TOPIC, "sensor_msgs", "JointState")?;
        let desired_topic = topic(DESIRED_TOPIC, "sensor_msgs", "JointState")?;
        let diagnostics_topic = topic(DIAGNOSTICS_TOPIC, "diagnostic_msgs", "DiagnosticArray")?;
        let setpoint_topics = if options.accept_setpoints {
            Some((
                topic(TRAJECTORY_TOPIC, "trajectory_msgs", "JointTrajectory")?,
                topic(COMMANDS_TOPIC, "std_msgs", "Float64MultiArray")?,
            ))
        } else {
            None
        };
        let joint_states = node
            .create_publisher(&joint_states_topic, Some(qos.clone()))
            .map_err(creation_error(JOINT_STATES_TOPIC))?;
        let desired = node
            .create_publisher(&desired_topic, Some(qos.clone()))
            .map_err(creation_error(DESIRED_TOPIC))?;
        let diagnostics = node
            .create_publisher(&diagnostics_topic, Some(qos.clone()))
            .map_err(creation_error(DIAGNOSTICS_TOPIC))?;
        let setpoints = match setpoint_topics {
            Some((trajectory_topic, commands_topic)) => Some((
                node.create_subscription(&trajectory_topic, Some(reader_qos()))
                    .map_err(creation_error(TRAJECTORY_TOPIC))?,
                node.create_subscription(&commands_topic, Some(reader_qos()))
                    .map_err(creation_error(COMMANDS_TOPIC))?,
            )),
            None => None,
        };
        let spinner = node.spinner().map_err(creation_error("spinner"))?;
        let ros = Ros2Node {
            _node: node,
            joint_states,
            desired,
            diagnostics,
            setpoints,
            options,
            counters: Default::default(),
        };
        Ok((ros, spinner))
    }

    /// The next setpoint message that arrived, if any (never waits). A message that does not
    /// decode is skipped and counted as refused.
    pub fn take_setpoint(&self) -> Option<Setpoint> {
        let (trajectory, commands) = self.setpoints.as_ref()?;
        loop {
            match trajectory.take() {
                Ok(Some((m, _))) => return Some(Setpoint::Trajectory(m)),
                Ok(None) => break,
                Err(_) => {
                    self.counters.undecodable.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        loop {
            match commands.take() {
                Ok(Some((m, _))) => return Some(Setpoint::Positions(m)),
                Ok(None) => return None,
                Err(_) => {
                    self.counters.undecodable.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    pub fn counters(&self) -> std::sync::Arc<WriterCounters> {
        self.counters.clone()
    }

    fn header(&self, unix_ns: u64) -> Header {
        Header {
            stamp: Time::from_nanos(i64::try_from(unix_ns).unwrap_or(i64::MAX)),
            frame_id: self.options.frame_id.clone(),
        }
    }

    /// One message of every leg's joints (`legs` in leg order, as the names are).
    fn joint_state(
        &self,
        unix_ns: u64,
        legs: &[Sample],
        values: impl Fn(&Sample) -> [&[f64; 3]; 3],
    ) -> JointState {
        let mut m = JointState {
            header: self.header(unix_ns),
            name: self.options.joint_names.clone(),
            position: Vec::with_capacity(3 * legs.len()),
            velocity: Vec::with_capacity(3 * legs.len()),
            effort: Vec::with_capacity(3 * legs.len()),
        };
        for s in legs {
            let [q, dq, effort] = values(s);
            m.position.extend_from_slice(q);
            m.velocity.extend_from_slice(dq);
            m.effort.extend_from_slice(effort);
        }
        m
    }

    fn count<M>(&self, result: Result<(), ros2_client::WriteError<M>>) {
        let counter = match result {
            Ok(()) => &self.counters.published,
            Err(_) => &self.counters.refused,
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// One tick of every driven leg (`legs`: one sample each, in leg order): the measured
    /// joints on `joint_states` (effort: the motors' torque estimate) and the reference
    /// model's desired joints on `joint_states_desired` (effort: the torque sent).
    pub fn publish_sample(&self, legs: &[Sample], unix_ns: u64) {
        let measured = self.joint_state(unix_ns, legs, |s| [&s.q, &s.dq, &s.tau_est]);
        self.count(self.joint_states.publish(measured));
        let desired = self.joint_state(unix_ns, legs, |s| [&s.q_d, &s.dq_d, &s.tau_cmd]);
        self.count(self.desired.publish(desired));
    }

    /// Each leg's supervisor state, controller mode, fault and path source on
    /// `diagnostics`, one status per leg.
    pub fn publish_diagnostics(&self, legs: &[Sample], unix_ns: u64) {
        let array = DiagnosticArray {
            header: self.header(unix_ns),
            status: legs.iter().map(|s| self.leg_status(s)).collect(),
        };
        self.count(self.diagnostics.publish(array));
    }

    fn leg_status(&self, s: &Sample) -> DiagnosticStatus {
        let level = match s.state {
            SupervisorState::Run => 0,
            SupervisorState::Fault => 2,
            _ => 1,
        };
        let kv = |key: &str, value: String| KeyValue {
            key: key.to_string(),
            value,
        };
        DiagnosticStatus {
            level,
            name: format!("{}: {} leg", self.options.node_name, s.leg),
            message: format!("{}, mode {}, fault {}", s.state, s.mode.name(), s.fault),
            hardware_id: "unitree-a1".to_string(),
            values: vec![
                kv("state", s.state.to_string()),
                kv("mode", s.mode.name().to_string()),
                kv("fault", s.fault.to_string()),
                kv("config_generation", s.config_generation.to_string()),
                kv("tick", s.tick.to_string()),
                kv("setpoint_source", s.source.to_string()),
            ],
        }
    }
}

/// A creation error of `what`, whatever ros2-client's error type for it.
fn creation_error<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> Ros2Error {
    let what = what.to_string();
    move |e| Ros2Error::Create {
        what,
        reason: format!("{e:?}"),
    }
}
