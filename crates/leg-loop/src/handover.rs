//! The loop's parameters and the hand-over of a new configuration.
//!
//! The control plane builds a complete [`Handover`] (validated parameters and a fresh
//! controller) off the RT thread and pushes it into an rtrb ring that the loop polls at the
//! start of every tick, so a switch takes effect on the next tick. The retired controller
//! goes back through a second ring so that it is dropped (deallocated) on the control
//! plane's thread, never in the loop.

use crate::estimation::EstimationParams;
use crate::names::JOINTS;
use crate::names::{ControllerMode, FaultScope, PathSource};
use crate::stream::StreamParams;
use crate::supervisor::SupervisorParams;
use a1_proto::{Leg, MotorCmd, NUM_LEG_MOTORS, Robot};
use adaptive::Controller;
use adaptive::reference::PathReference;

/// The legs of a robot, indexed by [`Leg::index`]: `None` for a leg the loop does not drive.
pub type PerLeg<T> = [Option<T>; LEGS];

pub use crate::names::LEGS;

/// Everything the loop needs from a configuration. Fixed size but for a path of points, which
/// is shared ([`PathReference::Points`]): the loop swaps parameters and sends the old ones
/// back with the retired handover, so a path is never freed on the RT thread.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopParams {
    pub generation: u64,
    pub period_ns: u64,
    pub robot: Robot,
    /// What the motors the loop does not drive are sent every tick (passive or brake).
    pub other_motors: MotorCmd,
    /// What a fault on one leg damps.
    pub fault_scope: FaultScope,
    /// Each driven leg's parameters, at its leg's index.
    pub legs: PerLeg<LegParams>,
}

/// One driven leg's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct LegParams {
    pub leg: Leg,
    pub mode: ControllerMode,
    pub torque_limit: [f64; JOINTS],
    pub supervisor: SupervisorParams,
    pub trajectory: PathReference,
    /// The trajectory's clock eases in over this long at every start of Run, s (0: off).
    pub fade_in_s: f64,
    pub omega: f64,
    /// Blend after a switch: ticks and largest torque change per tick, N m.
    pub switch_ticks: u32,
    pub switch_max_step: f64,
    /// Where the controller's joint velocity comes from.
    pub estimation: EstimationParams,
    /// What drives the desired path: `trajectory`, or a setpoint stream.
    pub source: PathSource,
    /// How a stream is followed.
    pub stream: StreamParams,
}

impl LegParams {
    /// The leg's motor slots: hip, thigh, calf.
    pub fn motors(&self) -> [usize; JOINTS] {
        self.leg.motors()
    }
}

impl LoopParams {
    /// The parameters of the driven legs, in leg order.
    pub fn driven(&self) -> impl Iterator<Item = &LegParams> {
        self.legs.iter().flatten()
    }

    /// The driven leg `leg`'s parameters.
    pub fn leg(&self, leg: Leg) -> Option<&LegParams> {
        self.legs[leg.index()].as_ref()
    }

    /// The first driven leg's parameters (a loop drives at least one).
    pub fn first(&self) -> Option<&LegParams> {
        self.driven().next()
    }

    /// The motor slots of the driven legs (what freshness is judged on and what the last
    /// gasp damps).
    pub fn driven_motors(&self) -> [bool; NUM_LEG_MOTORS] {
        let mut driven = [false; NUM_LEG_MOTORS];
        for l in self.driven() {
            for m in l.motors() {
                driven[m] = true;
            }
        }
        driven
    }

    /// Whether both drive the same legs.
    pub fn same_legs(&self, other: &LoopParams) -> bool {
        (0..LEGS).all(|i| self.legs[i].is_some() == other.legs[i].is_some())
    }

    /// Robot-wide parameters with the legs `legs`, each at its own index.
    pub fn with_legs(mut self, legs: impl IntoIterator<Item = LegParams>) -> LoopParams {
        self.legs = Default::default();
        for l in legs {
            let i = l.leg.index();
            self.legs[i] = Some(l);
        }
        self
    }
}

/// A new configuration, ready to run.
pub struct Handover {
    pub params: LoopParams,
    /// A fresh controller for each leg whose controller or parameters changed; `None` keeps
    /// the leg's running controller (a switch on one leg leaves the others undisturbed).
    pub controllers: PerLeg<Box<Controller>>,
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
