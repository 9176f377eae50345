//! The control loop of the daemon, as a library: one tick, read -> plausibility -> estimate ->
//! supervise -> control -> command -> publish, with the safety supervisor and the torque limits, generic over the
//! robot ([`RobotLink`]) and time ([`Clock`]). No sockets, threads, files or clocks of its own:
//! the daemon runs it over UDP on CLOCK_MONOTONIC, the offline experiment and the tests run
//! the very same tick against the in-process plant (leg-plant's `PlantLink`) or a script
//! ([`links::ScriptedLink`]) on a [`ManualClock`].

pub mod estimation;
pub mod handover;
pub mod histogram;
pub mod limits;
pub mod links;
pub mod names;
pub mod plausibility;
pub mod seam;
pub mod shared;
pub mod stream;
pub mod supervisor;
pub mod telemetry;
pub mod tick;

pub use handover::{
    Handover, HandoverReceiver, HandoverSender, LEGS, LegParams, LoopParams, PerLeg,
    handover_channel,
};
pub use names::{ControllerMode, FaultReason, FaultScope, SupervisorState};
pub use seam::{Clock, LinkCounters, ManualClock, RobotLink};
pub use shared::{
    LegStatus, LoopShared, LoopStatus, StatusPublisher, StatusReader, robot_state, status_channel,
};
pub use tick::{ControlLoop, LegOutcome, TickOutcome};
