//! The loop's parameters and the hand-over of a new configuration.
//!
//! The control plane builds a complete [`Handover`] (validated parameters and a fresh
//! controller) off the RT thread and pushes it into an rtrb ring that the loop polls at the
//! start of every tick, so a switch takes effect on the next tick. The retired controller
//! goes back through a second ring so that it is dropped (deallocated) on the control
//! plane's thread, never in the loop.

use crate::names::ControllerMode;
use crate::supervisor::SupervisorParams;
use crate::telemetry::JOINTS;
use a1_proto::{MotorCmd, Robot};
use adaptive::Controller;
use adaptive::reference::PathReference;

/// Everything the loop needs from a configuration. Fixed size but for a path of points, which
/// is shared ([`PathReference::Points`]): the loop swaps parameters and sends the old ones
/// back with the retired handover, so a path is never freed on the RT thread.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopParams {
    pub generation: u64,
    pub mode: ControllerMode,
    pub period_ns: u64,
    pub robot: Robot,
    pub motors: [usize; JOINTS],
    /// What the motors the loop does not drive are sent every tick (passive or brake).
    pub other_motors: MotorCmd,
    pub torque_limit: [f64; JOINTS],
    pub supervisor: SupervisorParams,
    pub trajectory: PathReference,
    /// The trajectory's clock eases in over this long at every start of Run, s (0: off).
    pub fade_in_s: f64,
    pub omega: f64,
    /// Blend after a switch: ticks and largest torque change per tick, N m.
    pub switch_ticks: u32,
    pub switch_max_step: f64,
}

/// A new configuration, ready to run.
pub struct Handover {
    pub params: LoopParams,
    pub controller: Box<Controller>,
    /// The loop's heartbeat when the control plane pushed it.
    pub pushed_at_tick: u64,
}

/// The control plane's side of the handover.
pub struct HandoverSender {
    pub tx: rtrb::Producer<Box<Handover>>,
    /// Retired controllers and handovers come back here to be dropped off the RT thread.
    pub retired: rtrb::Consumer<Box<Handover>>,
}

/// The loop's side.
pub struct HandoverReceiver {
    pub(crate) rx: rtrb::Consumer<Box<Handover>>,
    pub(crate) retired: rtrb::Producer<Box<Handover>>,
}

pub fn handover_channel() -> (HandoverSender, HandoverReceiver) {
    let (tx, rx) = rtrb::RingBuffer::new(2);
    // Room for every handover that can be in flight plus the one being retired, so the loop
    // never has to drop one itself.
    let (rtx, rrx) = rtrb::RingBuffer::new(4);
    (
        HandoverSender { tx, retired: rrx },
        HandoverReceiver { rx, retired: rtx },
    )
}

impl HandoverSender {
    /// Drops what the loop sent back. Call from the control plane.
    pub fn collect_retired(&mut self) -> usize {
        let mut n = 0;
        while self.retired.pop().is_ok() {
            n += 1;
        }
        n
    }
}
