//! What the loop shares with other threads: its inputs (operator requests, the stop flag),
//! its heartbeat and timing histograms (atomics), and one published status sample per tick
//! (a triple buffer: wait-free for the loop, the newest sample for readers).

use crate::handover::{LEGS, PerLeg};
use crate::names::Implausible;

/// Number of [`Implausible`] values, `None` included.
pub const IMPLAUSIBLE_REASONS: usize = Implausible::ALL.len();
use crate::histogram::Histogram;
use crate::names::{ControllerMode, FaultReason, SupervisorState};
use crate::seam::LinkCounters;
use crate::supervisor::OperatorRequest;
use crate::telemetry::{ESTIMATES_IN_SAMPLE, Sample, TimingSummary};
use a1_proto::Leg;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

/// Loop timing, recorded by the loop every tick.
#[derive(Default)]
pub struct LoopTiming {
    /// How late the loop woke after each deadline.
    pub wake_latency: Histogram,
    /// Wake-up to command sent.
    pub compute: Histogram,
    /// A fresh state in hand (the link's read returned it) to the command sent; only ticks
    /// with a fresh state.
    pub state_to_command: Histogram,
    /// A streamed setpoint's arrival (its producer's clock reading) to the command of the
    /// tick that took it.
    pub setpoint_to_command: Histogram,
    /// Deadlines passed without a tick (never caught up in a burst).
    pub skipped_deadlines: AtomicU64,
    /// Ticks whose work ended after the next deadline.
    pub deadline_misses: AtomicU64,
}

impl LoopTiming {
    pub fn summary(&self) -> TimingSummary {
        TimingSummary {
            wake_latency: self.wake_latency.percentiles(),
            compute: self.compute.percentiles(),
            state_to_command: self.state_to_command.percentiles(),
            setpoint_to_command: self.setpoint_to_command.percentiles(),
            skipped_deadlines: self.skipped_deadlines.load(Ordering::Relaxed),
            deadline_misses: self.deadline_misses.load(Ordering::Relaxed),
        }
    }
}

const NO_REQUEST: u8 = 0;
const REARM: u8 = 1;
const ESTOP: u8 = 2;

/// The loop's atomics: what it is told and its pulse.
#[derive(Default)]
pub struct LoopShared {
    pub timing: LoopTiming,
    /// Increments every tick: the last-gasp watchdog and the systemd pings watch it.
    heartbeat: AtomicU64,
    operator: AtomicU8,
    stop: AtomicBool,
    finished: AtomicBool,
}

impl LoopShared {
    pub fn new() -> LoopShared {
        LoopShared::default()
    }

    /// Asks the loop for a re-arm or an e-stop at its next tick. An e-stop is never
    /// overwritten by a later re-arm before the loop saw it.
    pub fn request(&self, r: OperatorRequest) {
        match r {
            OperatorRequest::None => {}
            OperatorRequest::Rearm => {
                let _ = self.operator.compare_exchange(
                    NO_REQUEST,
                    REARM,
                    Ordering::AcqRel,
                    Ordering::Relaxed,
                );
            }
            OperatorRequest::Estop => self.operator.store(ESTOP, Ordering::Release),
        }
    }

    /// The pending request, cleared. Called by the loop once per tick.
    pub fn take_request(&self) -> OperatorRequest {
        match self.operator.swap(NO_REQUEST, Ordering::AcqRel) {
            REARM => OperatorRequest::Rearm,
            ESTOP => OperatorRequest::Estop,
            _ => OperatorRequest::None,
        }
    }

    /// SIGTERM / SIGINT / end of a bounded run: the loop damps, stops the motors and ends.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::Release);
    }

    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    pub fn set_finished(&self) {
        self.finished.store(true, Ordering::Release);
    }

    /// The loop has ended.
    pub fn finished(&self) -> bool {
        self.finished.load(Ordering::Acquire)
    }

    pub fn beat(&self) {
        self.heartbeat.fetch_add(1, Ordering::Release);
    }

    /// Ticks run so far.
    pub fn heartbeat(&self) -> u64 {
        self.heartbeat.load(Ordering::Acquire)
    }
}

/// The loop's counters, grouped by the stage that counts them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopCounts {
    /// Read: ticks without a fresh state.
    pub stale_ticks: u64,
    /// Read: states whose robot tick had not advanced (repeats, a frozen robot).
    pub duplicate_states: u64,
    /// Read: states whose robot tick went back (late, out of order).
    pub reordered_states: u64,
    /// Read: states new by the robot's tick but older than the state age allows.
    pub late_states: u64,
    /// Read: states whose robot tick leapt ahead of the wall clock (not used).
    pub tick_jumps: u64,
    /// Read: the last new state's age by the robot's clock, relative to the least late
    /// state seen (which is slowly forgotten), ns.
    pub state_age_ns: u64,
    /// Plausibility: states not used, by [`crate::names::Implausible`] reason (index: the
    /// reason's position in `Implausible::ALL`).
    pub implausible_states: [u64; IMPLAUSIBLE_REASONS],
    /// Command: ticks whose torque the limiter clipped on at least one joint.
    pub limited_ticks: u64,
    /// Handover: ticks between the control plane's push of the last configuration and the
    /// loop running it.
    pub switch_latency_ticks: u64,
    /// Command: largest torque change between consecutive ticks in the blend after the last
    /// switch, N m.
    pub switch_max_torque_step: f64,
    /// Setpoints: points taken (per leg), and those refused in the loop by
    /// [`crate::names::SetpointRefusal`] reason (index: its position in `ALL`).
    pub setpoints_taken: u64,
    pub setpoint_refusals: [u64; crate::stream::SETPOINT_REFUSALS],
    /// Setpoints: points that left the path (the leg ramped to them).
    pub setpoint_jumps: u64,
    /// Setpoints: times a leg's stream went silent for longer than its timeout.
    pub setpoint_timeouts: u64,
    /// Control: times a leg's controller and its filters started afresh at the start of Run
    /// (after a ramp, a fault or a path that moved).
    pub controller_restarts: u64,
}

/// The loop's state after a tick: one `Copy` sample, published every tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopStatus {
    /// Ticks run (the tick that published this is `ticks - 1`).
    pub ticks: u64,
    /// The robot's state: the gravest of its legs' (see [`robot_state`]).
    pub state: SupervisorState,
    /// The first driven leg's fault, in leg order (`None` if no leg faulted).
    pub fault: FaultReason,
    /// Generation of the configuration the loop runs with.
    pub generation: u64,
    /// Whether a valid state has ever arrived.
    pub connected: bool,
    pub counts: LoopCounts,
    pub link: LinkCounters,
    /// Each driven leg, at its leg's index.
    pub legs: PerLeg<LegStatus>,
}

/// One driven leg after a tick: its sample, and what the supervisor and the controller know
/// of it besides.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegStatus {
    /// The tick's sample of the leg (state, mode, source, joints, commands, estimates).
    pub sample: Sample,
    /// Joint that tripped the fault, if one did.
    pub fault_joint: Option<usize>,
    /// Share of the torque limit left by hot motors (1: none derated).
    pub torque_derating: f64,
    /// The controller's count of estimates (the sample carries the leading ones).
    pub estimates_count: usize,
    /// Largest |q - q_d| of the last controlled tick, rad.
    pub tracking_error: f64,
}

impl Default for LoopStatus {
    fn default() -> LoopStatus {
        LoopStatus {
            ticks: 0,
            state: SupervisorState::Connecting,
            fault: FaultReason::None,
            generation: 0,
            connected: false,
            counts: LoopCounts::default(),
            link: LinkCounters::default(),
            legs: [None; LEGS],
        }
    }
}

impl LegStatus {
    /// A leg before its first tick.
    pub fn new(leg: Leg, mode: ControllerMode) -> LegStatus {
        LegStatus {
            sample: Sample {
                leg,
                mode,
                ..Sample::default()
            },
            fault_joint: None,
            torque_derating: 1.0,
            estimates_count: 0,
            tracking_error: 0.0,
        }
    }

    /// The meaningful leading estimates.
    pub fn leading_estimates(&self) -> &[f64] {
        &self.sample.estimates[..self.estimates_count.min(ESTIMATES_IN_SAMPLE)]
    }
}

impl LoopStatus {
    /// The driven legs, in leg order.
    pub fn driven(&self) -> impl Iterator<Item = &LegStatus> {
        self.legs.iter().flatten()
    }

    /// Leg `leg`, if driven.
    pub fn leg(&self, leg: Leg) -> Option<&LegStatus> {
        self.legs[leg.index()].as_ref()
    }

    /// The first driven leg (the one leg of a one-leg setup).
    pub fn first(&self) -> Option<&LegStatus> {
        self.driven().next()
    }
}

/// The robot's state from its legs': stopping and stopped first, then a fault, then the
/// least advanced of connecting, ramp and run (the robot runs when every leg does).
pub fn robot_state(legs: impl IntoIterator<Item = SupervisorState>) -> SupervisorState {
    use SupervisorState::*;
    let gravity = |s: SupervisorState| match s {
        Stopped => 5,
        Stopping => 4,
        Fault => 3,
        Connecting => 2,
        Ramp => 1,
        Run => 0,
    };
    legs.into_iter()
        .max_by_key(|s| gravity(*s))
        .unwrap_or(Connecting)
}

/// The loop's end: writes a sample without waiting or allocating.
pub struct StatusPublisher(triple_buffer::Input<LoopStatus>);

impl StatusPublisher {
    pub fn publish(&mut self, status: LoopStatus) {
        self.0.write(status);
    }
}

/// The readers' end: the newest published sample. Cloned freely; readers serialise among
/// themselves (never with the loop).
#[derive(Clone)]
pub struct StatusReader(Arc<Mutex<triple_buffer::Output<LoopStatus>>>);

impl StatusReader {
    pub fn latest(&self) -> LoopStatus {
        *self.0.lock().unwrap_or_else(PoisonError::into_inner).read()
    }
}

pub fn status_channel() -> (StatusPublisher, StatusReader) {
    let (input, output) = triple_buffer::triple_buffer(&LoopStatus::default());
    (
        StatusPublisher(input),
        StatusReader(Arc::new(Mutex::new(output))),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operator_estop_is_not_overwritten_by_rearm() {
        let s = LoopShared::new();
        s.request(OperatorRequest::Estop);
        s.request(OperatorRequest::Rearm);
        assert_eq!(s.take_request(), OperatorRequest::Estop);
        assert_eq!(s.take_request(), OperatorRequest::None);
        s.request(OperatorRequest::Rearm);
        assert_eq!(s.take_request(), OperatorRequest::Rearm);
    }

    #[test]
    fn readers_see_the_newest_published_status() {
        let (mut tx, rx) = status_channel();
        let other = rx.clone();
        assert_eq!(rx.latest().ticks, 0);
        for t in 1..=3 {
            tx.publish(LoopStatus {
                ticks: t,
                ..LoopStatus::default()
            });
        }
        assert_eq!(rx.latest().ticks, 3);
        assert_eq!(other.latest().ticks, 3);
    }
}
