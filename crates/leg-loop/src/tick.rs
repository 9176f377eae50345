//! The 1 kHz tick, in these stages:
//!
//! ```text
//! read       newest state from the link        -> Reading { fresh, late }  (robot tick, age)
//! plausible  per leg: what the motor can do    -> the state, or the last plausible one
//! estimate   per leg: velocity from the encoder -> the controller's dq (raw kept for safety)
//! setpoints  per leg: its source's stream points  -> taken by its generator, or a jump (ramp)
//! supervise  the safety state machine          -> Supervised { action, transition }
//! control    the controller, when told to run  -> Controlled { tau_raw, desired, report }
//! judge      the supervisors on control's report, then the fault scope -> the final action
//! command    limits and the switch blend, wire -> Commanded { tau, kp, kd, exit }  -> link.send
//! publish    one Copy sample: ring, status, histograms, heartbeat
//! ```
//!
//! Control decides nothing about safety: it reports what it found (a silent stream that is
//! to damp, a non-finite torque, the tracking error), and the judge stage turns that into
//! trips, in one place with the robot-wide fault scope.
//!
//! Generic over the [`RobotLink`] and the [`Clock`] (no dynamic dispatch). No allocation,
//! lock, log call or blocking call other than the clock's sleep and the link's non-blocking
//! calls (the workspace's `no_alloc` test proves the allocation part).

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::estimation::LegEstimator;
use crate::handover::{HandoverReceiver, LEGS, LegParams, LoopParams, PerLeg};
use crate::limits::{TorqueLimiter, damping_gain, pd_gain_scale};
use crate::names::{
    ControllerMode, FaultReason, FaultScope, Implausible, PathSource, SetpointRefusal,
    StreamTimeout, SupervisorState,
};
use crate::plausibility::PlausibilityFilter;
use crate::seam::{Clock, RobotLink};
use crate::shared::{LegStatus, LoopCounts, LoopShared, LoopStatus, StatusPublisher, robot_state};
use crate::stream::{JointState3, Offer, SetpointReceiver, SetpointRecord, StreamGenerator};
use crate::supervisor::{Action, Measured, OperatorRequest, Supervisor, TickInput, Transition};
use crate::telemetry::{
    ESTIMATES_IN_SAMPLE, Event, EventKind, EventMessage, JOINTS, RtTelemetry, Sample,
};
use a1_proto::{Leg, LowCmd, LowState, MotorCmd, NUM_LEG_MOTORS, NUM_MOTORS};
use adaptive::reference::ReferenceModel;
use adaptive::{ControlInput, Controller, Diagnostics};
use leg_dynamics::Vec3;
use std::sync::Arc;

/// Read: the newest valid state of this tick, if the robot's clock says it is new.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    pub fresh: Option<LowState>,
    /// A valid datagram arrived (fresh, duplicate, reordered, late or with a jumped tick).
    pub arrived: bool,
    /// It was new but older than the state age allows.
    pub late: bool,
    /// The robot fills its tick: the fresh state's tick, for the plausibility checks.
    pub robot_tick: Option<u32>,
    /// The state that arrived this tick, fresh or not (late, duplicate, reordered).
    pub newest: Option<LowState>,
}

/// How a valid state relates to the last one used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Arrival {
    Fresh,
    /// The robot's tick did not advance (a repeat or a frozen robot).
    Duplicate,
    /// The robot's tick went back (an older datagram arriving late).
    Reordered,
    /// The robot's tick advanced, but the state is older than the state age allows.
    Late,
    /// The robot's tick leapt ahead of the wall clock (a glitch, or a clock that was reset).
    Jumped,
}

/// A tick that leaps further ahead than the wall time since the last fresh state plus this
/// is a glitch, ns.
const TICK_JUMP_SLACK_NS: u64 = 100_000_000;
/// Consecutive states that agree on a jumped clock before it is believed (a reset clock).
const TICK_JUMP_ADOPT: u32 = 10;
/// How fast the state age forgets its best (least late) state: a lag that lasts is taken as
/// the new normal at this rate, ns per s. A path that keeps falling behind faster than this
/// is noticed; a one-off step (a loaded machine) fades out. The periods the loop skipped are
/// taken out first: an emulator in lockstep, or a robot that answers each command, is not
/// behind for the commands it was never sent.
const STATE_AGE_FORGET_PER_S: f64 = 2e6;

/// Freshness from the robot's own clock: a state is used only if its `tick` advanced
/// (wrap-aware), no further than the wall clock allows, and it is not older than the state
/// age allows. A robot that never fills `tick` (it stays 0) is judged by its motor records
/// instead: a state is fresh if the driven legs' records changed.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Freshness {
    /// The motor slots of the driven legs.
    driven: [bool; NUM_LEG_MOTORS],
    last_tick: Option<u32>,
    tick_filled: bool,
    last_record: [u32; 3 * NUM_LEG_MOTORS],
    /// When the last fresh (or late) state arrived, ns.
    last_at_ns: u64,
    /// The robot's clock since the first state, ms (unwrapped).
    robot_ms: u64,
    /// Wall time minus robot time of the least late state, creeping up (ns), and when it
    /// was last updated.
    best_offset_ns: Option<f64>,
    best_at_ns: u64,
    /// Age of the last new state, ns.
    age_ns: u64,
    /// Consecutive states with a jumped tick.
    jumped: u32,
    /// The clock before a jumped one was believed (its last tick and when it came): states
    /// that go on from it bring it back (the jump was a burst of glitches).
    before_jump: Option<(u32, u64)>,
}

impl Freshness {
    fn new(params: &LoopParams) -> Freshness {
        Freshness {
            driven: params.driven_motors(),
            last_tick: None,
            tick_filled: false,
            last_record: [0; 3 * NUM_LEG_MOTORS],
            last_at_ns: 0,
            robot_ms: 0,
            best_offset_ns: None,
            best_at_ns: 0,
            age_ns: 0,
            jumped: 0,
            before_jump: None,
        }
    }

    /// `skipped_ns`: the periods the loop skipped so far (it sent no command for them), ns.
    fn classify(&mut self, s: &LowState, now_ns: u64, skipped_ns: u64, max_age_ns: u64) -> Arrival {
        let mut record = [0u32; 3 * NUM_LEG_MOTORS];
        for m in (0..NUM_LEG_MOTORS).filter(|&m| self.driven[m]) {
            let r = &s.motor_state[m];
            record[3 * m] = r.q.to_bits();
            record[3 * m + 1] = r.dq.to_bits();
            record[3 * m + 2] = r.tau_est.to_bits();
        }
        self.tick_filled |= s.tick != 0;
        let arrival = match self.last_tick {
            None => Arrival::Fresh,
            Some(last) if self.tick_filled => {
                let ahead = s.tick.wrapping_sub(last) as i32;
                match ahead.signum() {
                    1 => self.judge_advance(ahead as u32, now_ns, skipped_ns, max_age_ns),
                    0 => Arrival::Duplicate,
                    _ if self.continues_the_clock_before_a_jump(s.tick, now_ns) => {
                        self.before_jump = None;
                        self.best_offset_ns = None;
                        Arrival::Fresh
                    }
                    _ => Arrival::Reordered,
                }
            }
            Some(_) if record != self.last_record => Arrival::Fresh,
            Some(_) => Arrival::Duplicate,
        };
        if matches!(arrival, Arrival::Fresh | Arrival::Late) {
            self.last_tick = Some(s.tick);
            self.last_record = record;
            self.last_at_ns = now_ns;
            if self.best_offset_ns.is_none() {
                self.best_offset_ns = Some(now_ns as f64);
                self.best_at_ns = now_ns;
            }
        }
        arrival
    }

    /// Whether `tick` goes on from the clock that was left for a jumped one, as far as the
    /// wall time since allows.
    fn continues_the_clock_before_a_jump(&self, tick: u32, now_ns: u64) -> bool {
        self.before_jump.is_some_and(|(t, at_ns)| {
            let ahead = tick.wrapping_sub(t) as i32;
            ahead > 0
                && u64::from(ahead as u32) * 1_000_000
                    <= now_ns.saturating_sub(at_ns) + TICK_JUMP_SLACK_NS
        })
    }

    /// A state whose tick is `ahead_ms` past the last one: fresh, late or jumped.
    fn judge_advance(
        &mut self,
        ahead_ms: u32,
        now_ns: u64,
        skipped_ns: u64,
        max_age_ns: u64,
    ) -> Arrival {
        let since_ns = now_ns.saturating_sub(self.last_at_ns);
        if u64::from(ahead_ms) * 1_000_000 > since_ns + TICK_JUMP_SLACK_NS {
            self.jumped += 1;
            if self.jumped < TICK_JUMP_ADOPT {
                return Arrival::Jumped;
            }
            // The robot's clock was reset: its new time is the baseline.
            self.best_offset_ns = None;
            self.before_jump = self.last_tick.map(|t| (t, self.last_at_ns));
        }
        self.jumped = 0;
        if since_ns > max_age_ns {
            // After a silence the clocks cannot be compared across it (the path or the
            // robot may have restarted; an emulator may have paused): a new baseline. A
            // silence that long has tripped the state timeout already in Ramp and Run.
            self.best_offset_ns = None;
        }
        self.robot_ms += u64::from(ahead_ms);
        // A robot (or an emulator in lockstep) whose clock advances with the commands it
        // takes is not late for the periods the loop itself skipped.
        let offset = now_ns as f64 - skipped_ns as f64 - self.robot_ms as f64 * 1e6;
        let forget = now_ns.saturating_sub(self.best_at_ns) as f64 * 1e-9 * STATE_AGE_FORGET_PER_S;
        let best = self
            .best_offset_ns
            .map_or(offset, |b| (b + forget).min(offset));
        self.best_offset_ns = Some(best);
        self.best_at_ns = now_ns;
        self.age_ns = (offset - best).max(0.0) as u64;
        if self.age_ns > max_age_ns {
            Arrival::Late
        } else {
            Arrival::Fresh
        }
    }
}

/// Supervise: what kind of command to send.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Supervised {
    action: Action,
    transition: Option<Transition>,
    prev_state: SupervisorState,
    now_ns: u64,
}

/// The desired path of a controlled tick.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Desired {
    q: [f64; JOINTS],
    dq: [f64; JOINTS],
    /// The raw trajectory (before the reference model).
    q_r: [f64; JOINTS],
}

/// What control found that the supervisor judges.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct ControlReport {
    /// The leg's path or its controller failed: a silent stream that is to damp, a non-finite
    /// torque.
    failed: Option<FaultReason>,
    /// The largest |q - q_d| over the joints, on ticks the controller ran.
    tracking_error: Option<f64>,
}

/// Control: the controller's torque (Control actions only) and its report; the action is
/// the supervisor's until the judge stage makes it final.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Controlled {
    action: Action,
    transition: Option<Transition>,
    prev_state: SupervisorState,
    tau_raw: [f64; JOINTS],
    desired: Option<Desired>,
    diagnostics: Option<Diagnostics>,
    report: ControlReport,
}

/// Command: what went into the command datagram for the leg's motors.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Commanded {
    tau: [f64; JOINTS],
    kp: [f64; JOINTS],
    kd: [f64; JOINTS],
    /// The PD set-point sent (ramp, damping), after the torque bound.
    q_des: [f64; JOINTS],
    dq_des: [f64; JOINTS],
    limited: [bool; JOINTS],
    exit: bool,
}

/// When the tick ran, ns of the loop's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct TickTimes {
    deadline_ns: u64,
    wake_ns: u64,
    /// The link's read returned (the tick's state, if any, is in hand).
    read_ns: u64,
    done_ns: u64,
}

/// What one tick did to one leg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegOutcome {
    pub sample: Sample,
    /// The controller's diagnostics, on ticks it ran.
    pub diagnostics: Option<Diagnostics>,
}

/// What one tick did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutcome {
    /// Each driven leg, at its leg's index.
    pub legs: PerLeg<LegOutcome>,
    /// The supervisor has sent its stop commands: the loop ends.
    pub exit: bool,
}

impl TickOutcome {
    /// The driven legs' outcomes, in leg order.
    pub fn driven(&self) -> impl Iterator<Item = &LegOutcome> {
        self.legs.iter().flatten()
    }

    /// Leg `leg`'s outcome, if driven.
    pub fn leg(&self, leg: Leg) -> Option<&LegOutcome> {
        self.legs[leg.index()].as_ref()
    }

    /// The first driven leg's sample (the one leg of a one-leg setup).
    pub fn sample(&self) -> &Sample {
        &self
            .driven()
            .next()
            .expect("a loop drives at least one leg")
            .sample
    }
}

/// Why a loop could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LoopBuildError {
    #[error("the loop's parameters drive no leg")]
    NoLeg,
    #[error("leg {0} is driven but has no controller")]
    MissingController(&'static str),
    #[error("leg {0} has a controller but is not driven")]
    ExtraController(&'static str),
}

/// Stream samples taken per source and tick, at most (the rest wait for the next tick).
const SETPOINTS_PER_TICK: usize = 64;
/// Sources that can stream to the loop at once.
const STREAM_INPUTS: usize = 2;
/// Points taken in one tick, at most (every leg of every sample of every source).
const PENDING_RECORDS: usize = SETPOINTS_PER_TICK * STREAM_INPUTS * LEGS;

/// The controller with its reference model.
struct ControlStage {
    controller: Box<Controller>,
    reference: ReferenceModel,
    /// The desired path of the last controlled tick (what a switch to a stream continues).
    last_desired: JointState3,
    /// Reset since it was installed or last faulted.
    live: bool,
    /// Torque that really acts (the wire's rounding), fed to the momentum filters next tick.
    applied_tau: [f64; JOINTS],
}

/// One driven leg's stages: its supervisor, controller and limiter.
struct LegChannel {
    leg: Leg,
    supervisor: Supervisor,
    control: ControlStage,
    limiter: TorqueLimiter,
    temperature_warned: [bool; JOINTS],
    tracking_error: f64,
    plausibility: PlausibilityFilter,
    /// Why this tick's state was not used, if it was not plausible.
    rejected: Implausible,
    /// The joint speeds of the newest state that arrived, used or not: damping is bounded
    /// against the faster of these and the last plausible ones (the conservative reading).
    reported_dq: [f64; JOINTS],
    /// The controller's joint velocity, from every plausible state.
    estimator: LegEstimator,
    /// The desired path from a setpoint stream.
    stream: StreamGenerator,
    /// The stream has been silent for longer than its timeout.
    stream_silent: bool,
}

/// The loop: its legs' stages, the robot-wide state and the seams. `tick` is one period's
/// work, `run` the periodic driver.
pub struct ControlLoop<L: RobotLink> {
    link: L,
    params: LoopParams,
    legs: PerLeg<LegChannel>,
    cmd: LowCmd,
    handover: Option<HandoverReceiver>,
    telemetry: Option<RtTelemetry>,
    status: Option<StatusPublisher>,
    shared: Arc<LoopShared>,
    counts: LoopCounts,
    freshness: Freshness,
    tick: u64,
    setpoints: [Option<SetpointReceiver>; STREAM_INPUTS],
    /// The points this tick took, recorded once its command is out.
    pending: Box<[SetpointRecord; PENDING_RECORDS]>,
    pending_len: usize,
}

fn v3(a: &[f64; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

fn arr(v: &Vec3) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

impl LegChannel {
    fn new(p: &LegParams, controller: Box<Controller>, period_ns: u64) -> LegChannel {
        let start = arr(&p.trajectory.at(0.0).q);
        LegChannel {
            leg: p.leg,
            supervisor: Supervisor::new(p.supervisor, start),
            control: ControlStage {
                controller,
                reference: ReferenceModel::new(p.omega, period_ns as f64 * 1e-9),
                last_desired: JointState3::default(),
                live: false,
                applied_tau: [0.0; JOINTS],
            },
            limiter: TorqueLimiter::default(),
            temperature_warned: [false; JOINTS],
            tracking_error: 0.0,
            plausibility: PlausibilityFilter::default(),
            rejected: Implausible::None,
            reported_dq: [0.0; JOINTS],
            estimator: LegEstimator::default(),
            stream: StreamGenerator::default(),
            stream_silent: false,
        }
    }
}

impl<L: RobotLink> ControlLoop<L> {
    /// A loop in Connecting with one controller per driven leg (allocated by the caller, off
    /// the RT thread), at its leg's index.
    pub fn new(
        link: L,
        params: LoopParams,
        mut controllers: PerLeg<Box<Controller>>,
    ) -> Result<Self, LoopBuildError> {
        if params.driven().next().is_none() {
            return Err(LoopBuildError::NoLeg);
        }
        let mut legs: PerLeg<LegChannel> = Default::default();
        for leg in Leg::ALL {
            let i = leg.index();
            match (&params.legs[i], controllers[i].take()) {
                (Some(p), Some(c)) => legs[i] = Some(LegChannel::new(p, c, params.period_ns)),
                (Some(_), None) => return Err(LoopBuildError::MissingController(leg.name())),
                (None, Some(_)) => return Err(LoopBuildError::ExtraController(leg.name())),
                (None, None) => {}
            }
        }
        Ok(Self {
            link,
            cmd: LowCmd::init(params.robot),
            freshness: Freshness::new(&params),
            params,
            legs,
            handover: None,
            telemetry: None,
            status: None,
            shared: Arc::new(LoopShared::new()),
            counts: LoopCounts::default(),
            tick: 0,
            setpoints: Default::default(),
            pending: Box::new(
                [SetpointRecord {
                    tick: 0,
                    leg: Leg::FR,
                    source: PathSource::File,
                    arrival_ns: 0,
                    due_ns: 0,
                    q: [0.0; JOINTS],
                    dq: None,
                    ddq: None,
                    jump: false,
                    latency_ns: 0,
                }; PENDING_RECORDS],
            ),
            pending_len: 0,
        })
    }

    /// Takes new configurations from the control plane.
    pub fn with_handover(mut self, handover: HandoverReceiver) -> Self {
        self.handover = Some(handover);
        self
    }

    /// Takes setpoint streams from this source's ring (up to two sources).
    pub fn with_setpoints(mut self, rx: SetpointReceiver) -> Self {
        if let Some(slot) = self.setpoints.iter_mut().find(|s| s.is_none()) {
            *slot = Some(rx);
        }
        self
    }

    /// Pushes every tick's samples and every event into these rings.
    pub fn with_telemetry(mut self, telemetry: RtTelemetry) -> Self {
        self.telemetry = Some(telemetry);
        self
    }

    /// Publishes the status after every tick.
    pub fn with_status(mut self, mut status: StatusPublisher) -> Self {
        let mut before_the_first_tick: PerLeg<Sample> = [None; LEGS];
        for (i, p) in self.params.legs.iter().enumerate() {
            if let Some(p) = p {
                before_the_first_tick[i] = Some(Sample {
                    leg: p.leg,
                    config_generation: self.params.generation,
                    mode: p.mode,
                    ..Sample::default()
                });
            }
        }
        status.publish(self.status_of(&before_the_first_tick));
        self.status = Some(status);
        self
    }

    /// The atomics other threads use to talk to the loop.
    pub fn shared(&self) -> &Arc<LoopShared> {
        &self.shared
    }

    pub fn link(&self) -> &L {
        &self.link
    }

    pub fn link_mut(&mut self) -> &mut L {
        &mut self.link
    }

    /// Leg `leg`'s supervisor, if it is driven.
    pub fn leg_supervisor(&self, leg: Leg) -> Option<&Supervisor> {
        self.legs[leg.index()].as_ref().map(|c| &c.supervisor)
    }

    /// Leg `leg`'s controller, if it is driven.
    pub fn leg_controller(&self, leg: Leg) -> Option<&Controller> {
        self.legs[leg.index()]
            .as_ref()
            .map(|c| &*c.control.controller)
    }

    fn first_leg(&self) -> &LegChannel {
        self.legs
            .iter()
            .flatten()
            .next()
            .expect("a loop drives at least one leg")
    }

    /// The first driven leg's supervisor (the one leg of a one-leg setup).
    pub fn supervisor(&self) -> &Supervisor {
        &self.first_leg().supervisor
    }

    /// The first driven leg's controller (the one leg of a one-leg setup).
    pub fn controller(&self) -> &Controller {
        &self.first_leg().control.controller
    }

    pub fn params(&self) -> &LoopParams {
        &self.params
    }

    /// Ticks run so far.
    pub fn ticks(&self) -> u64 {
        self.tick
    }

    /// The counters as the last published status has them.
    pub fn status_counts(&self) -> LoopCounts {
        self.counts
    }

    /// Runs the periodic loop until the supervisor has sent its stop commands. Absolute
    /// deadlines (next += period); a tick that ends past the next deadline skips the missed
    /// ones (counted), never a burst to catch up.
    pub fn run<C: Clock>(&mut self, clock: &mut C) {
        let mut deadline = clock.now_ns() + self.params.period_ns;
        loop {
            clock.sleep_until_ns(deadline);
            if self.tick(clock, deadline).exit {
                break;
            }
            deadline = self.next_deadline(deadline, clock.now_ns());
        }
        self.shared.set_finished();
    }

    fn next_deadline(&self, deadline: u64, now: u64) -> u64 {
        let period = self.params.period_ns.max(1);
        let next = deadline + period;
        if now <= next {
            return next;
        }
        let timing = &self.shared.timing;
        timing
            .deadline_misses
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let behind = (now - next) / period + 1;
        timing
            .skipped_deadlines
            .fetch_add(behind, std::sync::atomic::Ordering::Relaxed);
        next + behind * period
    }

    /// One period's work for the deadline `deadline_ns` of `clock`: every driven leg from the
    /// same state datagram into the same command datagram.
    pub fn tick<C: Clock>(&mut self, clock: &C, deadline_ns: u64) -> TickOutcome {
        let wake_ns = clock.now_ns();
        self.apply_handover(wake_ns);
        let reading = self.read(wake_ns);
        let read_ns = clock.now_ns();
        let plausible = self.measure(&reading, wake_ns);
        let jumps = self.take_setpoints(wake_ns);
        let supervised = self.supervise(&plausible, &reading, &jumps, wake_ns);
        let mut controlled = self.control(&supervised);
        self.judge(&mut controlled, wake_ns);
        let commanded = self.command(&controlled);
        self.link.send(&self.cmd);
        let times = TickTimes {
            deadline_ns,
            wake_ns,
            read_ns,
            done_ns: clock.now_ns(),
        };
        self.publish(&times, &reading, &controlled, &commanded)
    }

    // ---- read ----

    fn read(&mut self, now_ns: u64) -> Reading {
        let state = self.link.recv_latest();
        let max_age_ns = self
            .params
            .legs
            .iter()
            .flatten()
            .map(|p| p.supervisor.max_state_age_ns)
            .min()
            .unwrap_or(u64::MAX);
        let skipped_ns = self
            .shared
            .timing
            .skipped_deadlines
            .load(std::sync::atomic::Ordering::Relaxed)
            .saturating_mul(self.params.period_ns);
        let arrival = state
            .as_ref()
            .map(|s| self.freshness.classify(s, now_ns, skipped_ns, max_age_ns));
        match arrival {
            Some(Arrival::Duplicate) => self.counts.duplicate_states += 1,
            Some(Arrival::Reordered) => self.counts.reordered_states += 1,
            Some(Arrival::Late) => self.counts.late_states += 1,
            Some(Arrival::Jumped) => self.counts.tick_jumps += 1,
            _ => {}
        }
        self.counts.state_age_ns = self.freshness.age_ns;
        let newest = state;
        let fresh = state.filter(|_| arrival == Some(Arrival::Fresh));
        if fresh.is_none() {
            self.counts.stale_ticks += 1;
        }
        Reading {
            robot_tick: fresh.filter(|_| self.freshness.tick_filled).map(|s| s.tick),
            fresh,
            arrived: arrival.is_some(),
            late: arrival == Some(Arrival::Late),
            newest,
        }
    }

    // ---- plausible, estimate ----

    /// Each leg's plausible state of this tick (fed to its velocity estimator).
    fn measure(&mut self, reading: &Reading, now_ns: u64) -> PerLeg<Measured> {
        let mut plausible: PerLeg<Measured> = [None; LEGS];
        for (i, ch) in self.legs.iter_mut().enumerate() {
            if let (Some(ch), Some(p)) = (ch.as_mut(), self.params.legs[i].as_ref()) {
                let fresh = reading.fresh.as_ref().map(|s| measured(s, ch.leg.motors()));
                if let Some(s) = reading.newest.as_ref() {
                    ch.reported_dq = measured(s, ch.leg.motors()).dq;
                }
                plausible[i] = ch.plausible(fresh, reading, now_ns, &mut self.counts);
                ch.estimate(plausible[i].as_ref(), reading, now_ns, p);
            }
        }
        plausible
    }

    // ---- setpoints ----

    /// Offers every leg the points its source streamed since the last tick; returns the
    /// re-ramps of legs whose stream jumped.
    fn take_setpoints(&mut self, now_ns: u64) -> PerLeg<Transition> {
        let mut jumps: PerLeg<Transition> = [None; LEGS];
        self.pending_len = 0;
        for input in self.setpoints.iter_mut().flatten() {
            for _ in 0..SETPOINTS_PER_TICK {
                let Ok(sample) = input.rx.pop() else { break };
                for (i, ch) in self.legs.iter_mut().enumerate() {
                    let (Some(ch), Some(p)) = (ch.as_mut(), self.params.legs[i].as_ref()) else {
                        continue;
                    };
                    if !sample.legs[i] {
                        continue;
                    }
                    if p.source != sample.source {
                        self.counts.setpoint_refusals[SetpointRefusal::NotTheSource as usize] += 1;
                        continue;
                    }
                    let point = sample.point(i);
                    let (offer, jump) = ch.take_point(point, sample.arrival_ns, now_ns, p);
                    match offer {
                        Offer::Refused(reason) => {
                            self.counts.setpoint_refusals[reason as usize] += 1;
                            continue;
                        }
                        Offer::Jump => {
                            self.counts.setpoint_jumps += 1;
                            jumps[i] = jumps[i].or(jump);
                        }
                        Offer::Taken => {}
                    }
                    self.counts.setpoints_taken += 1;
                    if self.pending_len < PENDING_RECORDS {
                        self.pending[self.pending_len] = SetpointRecord {
                            tick: self.tick,
                            leg: ch.leg,
                            source: sample.source,
                            arrival_ns: sample.arrival_ns,
                            due_ns: point.due_ns,
                            q: point.q,
                            dq: point.dq,
                            ddq: point.ddq,
                            jump: offer == Offer::Jump,
                            latency_ns: 0,
                        };
                        self.pending_len += 1;
                    }
                }
            }
        }
        jumps
    }

    // ---- supervise ----

    /// Every leg's supervisor step on its plausible state and the operator's request; a
    /// stream's jump re-ramps a leg whose step changed nothing.
    fn supervise(
        &mut self,
        plausible: &PerLeg<Measured>,
        reading: &Reading,
        jumps: &PerLeg<Transition>,
        now_ns: u64,
    ) -> PerLeg<Supervised> {
        let operator = self.operator_request(now_ns);
        let stop = self.shared.stop_requested();
        let mut out: PerLeg<Supervised> = [None; LEGS];
        for (i, ch) in self.legs.iter_mut().enumerate() {
            if let Some(ch) = ch.as_mut() {
                let mut s = ch.supervise(plausible[i], reading, operator, stop, now_ns);
                s.transition = s.transition.or(jumps[i]);
                out[i] = Some(s);
            }
        }
        out
    }

    /// The operator's request of this tick, as every leg is to see it. With the robot as the
    /// fault scope a re-arm happens on every faulted leg or on none: if one of them could not
    /// re-arm, none is asked to (the refusal is recorded on the leg that could not).
    fn operator_request(&mut self, now_ns: u64) -> OperatorRequest {
        let operator = self.shared.take_request();
        if operator != OperatorRequest::Rearm {
            return operator;
        }
        let mut any_faulted = false;
        let mut blocked = false;
        for ch in self.legs.iter_mut().flatten() {
            let sup = &mut ch.supervisor;
            any_faulted |= sup.state() == SupervisorState::Fault;
            if let Some(refusal) = sup.rearm_refusal(now_ns) {
                blocked = true;
                sup.refuse_rearm(refusal);
            }
        }
        if !any_faulted {
            for ch in self.legs.iter_mut().flatten() {
                ch.supervisor.refuse_if_not_fault();
            }
            return OperatorRequest::None;
        }
        if blocked && self.params.fault_scope == FaultScope::Robot {
            return OperatorRequest::None;
        }
        operator
    }

    // ---- control ----

    fn control(&mut self, supervised: &PerLeg<Supervised>) -> PerLeg<Controlled> {
        let mut out: PerLeg<Controlled> = [None; LEGS];
        for (i, ch) in self.legs.iter_mut().enumerate() {
            if let (Some(ch), Some(p), Some(s)) =
                (ch.as_mut(), self.params.legs[i].as_ref(), supervised[i])
            {
                out[i] = Some(ch.control(s, p, &mut self.counts));
            }
        }
        out
    }

    // ---- judge ----

    /// Each leg's supervisor judges what its control reported; then the fault scope.
    fn judge(&mut self, controlled: &mut PerLeg<Controlled>, now_ns: u64) {
        for (ch, c) in self.legs.iter_mut().zip(controlled.iter_mut()) {
            if let (Some(ch), Some(c)) = (ch.as_mut(), c.as_mut()) {
                ch.judge(c, now_ns);
            }
        }
        self.contain_faults(controlled);
    }

    /// With the robot as the fault scope, a leg in Fault damps every other leg too (it
    /// latches [`FaultReason::OtherLeg`] on them in the same tick).
    fn contain_faults(&mut self, controlled: &mut PerLeg<Controlled>) {
        if self.params.fault_scope != FaultScope::Robot {
            return;
        }
        let faulted = self
            .legs
            .iter()
            .flatten()
            .any(|ch| ch.supervisor.state() == SupervisorState::Fault);
        if !faulted {
            return;
        }
        for (ch, c) in self.legs.iter_mut().zip(controlled.iter_mut()) {
            if let (Some(ch), Some(c)) = (ch.as_mut(), c.as_mut())
                && let Some(t) = ch.supervisor.trip_for_other_leg()
            {
                c.transition = Some(t);
                c.action = ch.supervisor.damping_or_zero();
                c.tau_raw = [0.0; JOINTS];
                c.desired = None;
                ch.control.live = false;
            }
        }
    }

    // ---- command ----

    fn command(&mut self, controlled: &PerLeg<Controlled>) -> PerLeg<Commanded> {
        for m in 0..NUM_MOTORS {
            self.cmd.motor_cmd[m] = self.params.other_motors;
        }
        for ch in self.legs.iter().flatten() {
            for m in ch.leg.motors() {
                self.cmd.motor_cmd[m] = MotorCmd::init();
            }
        }
        let mut out: PerLeg<Commanded> = [None; LEGS];
        let mut clipped = false;
        let mut blend_peak: f64 = 0.0;
        for (i, ch) in self.legs.iter_mut().enumerate() {
            if let (Some(ch), Some(p), Some(c)) =
                (ch.as_mut(), self.params.legs[i].as_ref(), controlled[i])
            {
                let cmd = ch.command(&c, p, &mut self.cmd);
                clipped |= cmd.limited.iter().any(|&l| l);
                blend_peak = blend_peak.max(ch.limiter.blend_peak_step());
                out[i] = Some(cmd);
            }
        }
        if clipped {
            self.counts.limited_ticks += 1;
        }
        self.counts.switch_max_torque_step = blend_peak;
        out
    }

    // ---- publish ----

    fn publish(
        &mut self,
        times: &TickTimes,
        reading: &Reading,
        controlled: &PerLeg<Controlled>,
        commanded: &PerLeg<Commanded>,
    ) -> TickOutcome {
        let mut legs: PerLeg<LegOutcome> = [None; LEGS];
        let mut samples: PerLeg<Sample> = [None; LEGS];
        let mut exit = true;
        for i in 0..LEGS {
            let (Some(c), Some(cmd)) = (controlled[i], commanded[i]) else {
                continue;
            };
            let Some(sample) = self.sample_of(i, times, reading, &c, &cmd) else {
                continue;
            };
            if let Some(t) = self.telemetry.as_mut() {
                t.push_sample(sample);
            }
            if let Some(t) = c.transition {
                self.transition_events(times.done_ns, sample.leg, t, c.prev_state);
            }
            self.temperature_events(times.done_ns, i, &sample);
            exit &= cmd.exit;
            samples[i] = Some(sample);
            legs[i] = Some(LegOutcome {
                sample,
                diagnostics: c.diagnostics,
            });
        }
        self.record_setpoints(times.done_ns);
        let timing = &self.shared.timing;
        let wake_latency = times.wake_ns.saturating_sub(times.deadline_ns);
        timing.wake_latency.record(wake_latency);
        timing
            .compute
            .record(times.done_ns.saturating_sub(times.wake_ns));
        if reading.fresh.is_some() {
            timing
                .state_to_command
                .record(times.done_ns.saturating_sub(times.read_ns));
        }
        self.tick += 1;
        if self.status.is_some() {
            let status = self.status_of(&samples);
            if let Some(p) = self.status.as_mut() {
                p.publish(status);
            }
        }
        self.shared.beat();
        TickOutcome { legs, exit }
    }

    /// The points this tick took, with the time from their arrival to its command.
    fn record_setpoints(&mut self, done_ns: u64) {
        let mut last_arrival = None;
        for r in self.pending[..self.pending_len].iter_mut() {
            r.latency_ns = done_ns.saturating_sub(r.arrival_ns);
            // One figure per sample, not per leg it carries.
            if last_arrival != Some(r.arrival_ns) {
                self.shared.timing.setpoint_to_command.record(r.latency_ns);
                last_arrival = Some(r.arrival_ns);
            }
            if let Some(t) = self.telemetry.as_mut() {
                t.push_setpoint(*r);
            }
        }
        self.pending_len = 0;
    }

    fn sample_of(
        &self,
        i: usize,
        times: &TickTimes,
        reading: &Reading,
        c: &Controlled,
        cmd: &Commanded,
    ) -> Option<Sample> {
        let ch = self.legs[i].as_ref()?;
        let p = self.params.legs[i].as_ref()?;
        let mut sample = Sample {
            tick: self.tick,
            leg: ch.leg,
            time_ns: times.deadline_ns,
            config_generation: self.params.generation,
            state: ch.supervisor.state(),
            mode: p.mode,
            source: p.source,
            fresh_state: reading.fresh.is_some(),
            implausible: ch.rejected,
            state_age_ns: self.counts.state_age_ns,
            tau_raw: c.tau_raw,
            tau_cmd: cmd.tau,
            kp_cmd: cmd.kp,
            kd_cmd: cmd.kd,
            limited: cmd.limited,
            fault: ch.supervisor.fault(),
            wake_latency_ns: times.wake_ns.saturating_sub(times.deadline_ns),
            compute_ns: times.done_ns.saturating_sub(times.wake_ns),
            ..Sample::default()
        };
        if let Some(m) = ch.supervisor.last_measured() {
            sample.q = m.q;
            sample.dq = m.dq;
            sample.dq_est = ch.estimator.velocity();
            sample.tau_est = m.tau_est;
            sample.temperature = m.temperature;
        }
        if let Some(d) = c.desired {
            sample.q_d = d.q;
            sample.dq_d = d.dq;
            sample.q_r = d.q_r;
        }
        if let Action::Ramp { .. } | Action::Damping { .. } = c.action {
            sample.q_d = cmd.q_des;
            sample.dq_d = cmd.dq_des;
        }
        if let Some(d) = c.diagnostics {
            sample.prediction_error_norm = d.prediction_error_norm;
            sample.sigma_min = d.sigma_min;
        }
        let est = ch.control.controller.estimates();
        let n = est.len().min(ESTIMATES_IN_SAMPLE);
        sample.estimates[..n].copy_from_slice(&est[..n]);
        sample.estimates_len = n as u8;
        Some(sample)
    }

    fn status_of(&self, samples: &PerLeg<Sample>) -> LoopStatus {
        let mut legs: PerLeg<LegStatus> = [None; LEGS];
        for (i, (ch, s)) in self.legs.iter().zip(samples).enumerate() {
            let (Some(ch), Some(s)) = (ch, s) else {
                continue;
            };
            legs[i] = Some(LegStatus {
                sample: *s,
                fault_joint: ch.supervisor.fault_joint(),
                torque_derating: ch.supervisor.torque_derating(),
                estimates_count: ch.control.controller.estimates().len(),
                tracking_error: ch.tracking_error,
            });
        }
        let driven = legs.iter().flatten().map(|l| &l.sample);
        LoopStatus {
            ticks: self.tick,
            state: robot_state(driven.clone().map(|l| l.state)),
            fault: driven
                .clone()
                .map(|l| l.fault)
                .find(|f| *f != FaultReason::None)
                .unwrap_or(FaultReason::None),
            generation: self.params.generation,
            connected: self.legs.iter().flatten().any(|c| c.supervisor.connected()),
            counts: self.counts,
            link: self.link.counters(),
            legs,
        }
    }

    fn event(&mut self, now: u64, leg: Option<Leg>, kind: EventKind) {
        if let Some(t) = self.telemetry.as_mut() {
            t.push_event(Event {
                tick: self.tick,
                time_ns: now,
                kind,
                message: EventMessage::EMPTY,
                leg,
            });
        }
    }

    /// One warning each time a motor passes the warning threshold (re-armed 2 deg C below).
    fn temperature_events(&mut self, now: u64, i: usize, sample: &Sample) {
        let Some(ch) = self.legs[i].as_mut() else {
            return;
        };
        let warn = ch.supervisor.params().temperature_warn;
        let mut warnings = [None; JOINTS];
        for j in 0..JOINTS {
            let t = sample.temperature[j];
            if t >= warn && !ch.temperature_warned[j] {
                ch.temperature_warned[j] = true;
                warnings[j] = Some(t);
            } else if t < warn - 2.0 {
                ch.temperature_warned[j] = false;
            }
        }
        for (j, w) in warnings.iter().enumerate() {
            if let Some(celsius) = *w {
                let kind = EventKind::TemperatureWarning {
                    joint: j as u8,
                    celsius,
                };
                self.event(now, Some(sample.leg), kind);
            }
        }
    }

    fn transition_events(
        &mut self,
        now: u64,
        leg: Leg,
        t: Transition,
        prev_state: SupervisorState,
    ) {
        let leg = Some(leg);
        if t.to == SupervisorState::Fault {
            self.event(now, leg, EventKind::Fault { reason: t.reason });
        }
        let from = if t.from == t.to { prev_state } else { t.from };
        self.event(now, leg, EventKind::StateChange { from, to: t.to });
        if t.from == SupervisorState::Fault && t.to == SupervisorState::Ramp {
            self.event(now, leg, EventKind::Rearm);
        }
    }

    // ---- configuration hand-over ----

    fn apply_handover(&mut self, now: u64) {
        let Some(rx) = self.handover.as_mut() else {
            return;
        };
        if rx.retired.slots() == 0 {
            // The control plane has not collected the last retired one: try next tick.
            return;
        }
        let Ok(mut h) = rx.rx.pop() else {
            return;
        };
        if !self.params.same_legs(&h.params) {
            // The driven legs are fixed for a run (the control plane refuses such a reload);
            // a handover that changes them is sent back unused, and said.
            let _ = rx.retired.push(h);
            if let Some(t) = self.telemetry.as_mut() {
                t.push_event(Event {
                    tick: self.tick,
                    time_ns: now,
                    kind: EventKind::ConfigRefused,
                    message: EventMessage::new("the driven legs cannot change while running"),
                    leg: None,
                });
            }
            return;
        }
        // Swapped, not assigned: the old parameters go back with the handover, so a path of
        // points they alone held is freed off the RT thread.
        std::mem::swap(&mut self.params, &mut h.params);
        let period_ns = self.params.period_ns;
        for i in 0..LEGS {
            let (Some(ch), Some(new), Some(old)) = (
                self.legs[i].as_mut(),
                self.params.legs[i].as_ref(),
                h.params.legs[i].as_ref(),
            ) else {
                continue;
            };
            let reramped = ch.take_over(new, old, h.controllers[i].as_mut(), period_ns, now);
            if let Some(t) = reramped {
                let kind = EventKind::StateChange {
                    from: t.from,
                    to: t.to,
                };
                self.event(now, Some(new.leg), kind);
            }
        }
        self.counts.switch_max_torque_step = 0.0;
        self.counts.switch_latency_ticks = self.tick.saturating_sub(h.pushed_at_tick);
        let generation = self.params.generation;
        let mode = self
            .params
            .first()
            .map_or(ControllerMode::Damping, |p| p.mode);
        self.event(now, None, EventKind::ConfigApplied { generation, mode });
        // The retired controllers go back to be dropped elsewhere (a slot is free: checked
        // above).
        if let Some(rx) = self.handover.as_mut() {
            let _ = rx.retired.push(h);
        }
    }
}

impl LegChannel {
    // ---- supervise ----

    /// The fresh state if it is plausible; an implausible one is counted by reason and the
    /// leg goes on with its last plausible state.
    fn plausible(
        &mut self,
        fresh: Option<Measured>,
        reading: &Reading,
        now_ns: u64,
        counts: &mut LoopCounts,
    ) -> Option<Measured> {
        self.rejected = Implausible::None;
        let m = fresh?;
        let driven = matches!(
            self.supervisor.state(),
            SupervisorState::Ramp | SupervisorState::Run
        );
        let params = *self.supervisor.params();
        let verdict = self
            .plausibility
            .judge(m, reading.robot_tick, now_ns, &params, !driven);
        if let Some((reason, _)) = verdict.rejected {
            self.rejected = reason;
            counts.implausible_states[reason as usize] += 1;
        }
        verdict.plausible
    }

    /// Feeds a plausible state to the velocity estimator, at the robot's time of it (its
    /// tick, or the loop's clock for a robot that does not fill it).
    fn estimate(&mut self, m: Option<&Measured>, reading: &Reading, now_ns: u64, p: &LegParams) {
        let Some(m) = m else { return };
        let time_s = match reading.robot_tick {
            Some(tick) => f64::from(tick) * 1e-3,
            None => now_ns as f64 * 1e-9,
        };
        self.estimator.update(&m.q, &m.dq, time_s, &p.estimation);
    }

    /// Offers a point of the leg's stream to its generator. A jump moves the next ramp's
    /// target to it and, from Ramp or Run, ramps there now (the controller restarts when Run
    /// begins); any point taken becomes where a later ramp (a re-arm) goes.
    fn take_point(
        &mut self,
        point: crate::stream::StreamPoint,
        arrival_ns: u64,
        now_ns: u64,
        p: &LegParams,
    ) -> (Offer, Option<Transition>) {
        let hold = if self.control.live {
            self.control.last_desired.q
        } else {
            self.supervisor.start()
        };
        let offer = self
            .stream
            .offer(point, arrival_ns, now_ns, &p.stream, hold);
        if offer == Offer::Taken || offer == Offer::Jump {
            self.supervisor.set_start(point.q);
        }
        let mut transition = None;
        if offer == Offer::Jump {
            transition = self.supervisor.reramp();
            if transition.is_some() {
                self.control.live = false;
            }
        }
        (offer, transition)
    }

    fn supervise(
        &mut self,
        fresh: Option<Measured>,
        reading: &Reading,
        operator: OperatorRequest,
        stop: bool,
        now_ns: u64,
    ) -> Supervised {
        let prev_state = self.supervisor.state();
        let params = *self.supervisor.params();
        let (action, transition) = self.supervisor.step(&TickInput {
            now_ns,
            fresh,
            arrived: reading.arrived,
            operator,
            stop,
            late: reading.late,
            implausible_for_ns: self.plausibility.implausible_for_ns(now_ns),
            implausible_fault: self.plausibility.lasting_fault(&params),
        });
        Supervised {
            action,
            transition,
            prev_state,
            now_ns,
        }
    }

    // ---- control ----

    fn control(&mut self, s: Supervised, p: &LegParams, counts: &mut LoopCounts) -> Controlled {
        let mut out = Controlled {
            action: s.action,
            transition: s.transition,
            prev_state: s.prev_state,
            tau_raw: [0.0; JOINTS],
            desired: None,
            diagnostics: None,
            report: ControlReport::default(),
        };
        let Action::Control { start, t } = s.action else {
            self.control.live =
                self.control.live && self.supervisor.state() == SupervisorState::Run;
            return out;
        };
        let Some(m) = self.supervisor.last_measured().copied() else {
            out.action = Action::ZeroTorque;
            return out;
        };
        if p.source.is_stream() && self.stream_timed_out(s.now_ns, p, counts) {
            out.report.failed = Some(FaultReason::SetpointTimeout);
            return out;
        }
        let (q, dq) = (v3(&m.q), v3(&self.estimator.velocity()));
        let restart = start || !self.control.live;
        if restart {
            counts.controller_restarts += 1;
            let c = &mut self.control;
            c.controller.reset(&q, &dq);
            c.live = true;
            c.applied_tau = [0.0; JOINTS];
        }
        let (d, q_r) = self.desired(&m, t, restart, s.now_ns, p);
        let c = &mut self.control;
        c.last_desired = d;
        let input = ControlInput {
            q,
            dq,
            q_d: v3(&d.q),
            dq_d: v3(&d.dq),
            ddq_d: v3(&d.ddq),
            applied_tau: v3(&c.applied_tau),
        };
        out.desired = Some(Desired {
            q: d.q,
            dq: d.dq,
            q_r,
        });
        match c.controller.step(&input) {
            Ok(o) if o.tau.iter().all(|v| v.is_finite()) => {
                out.tau_raw = arr(&o.tau);
                out.diagnostics = Some(o.diagnostics);
                self.tracking_error = (0..JOINTS)
                    .map(|j| (m.q[j] - d.q[j]).abs())
                    .fold(0.0, f64::max);
                out.report.tracking_error = Some(self.tracking_error);
            }
            _ => out.report.failed = Some(FaultReason::NonFinite),
        }
        out
    }

    // ---- judge ----

    /// The supervisor's verdict on what control reported: a failed path or controller trips
    /// the leg at once, a tracking error that lasts trips it too. A tripped leg damps, and its
    /// controller restarts when Run begins again.
    fn judge(&mut self, c: &mut Controlled, now_ns: u64) {
        let tripped = match c.report.failed {
            Some(reason) => {
                c.transition = self.supervisor.controller_failed(reason);
                true
            }
            None => {
                let trip = c
                    .report
                    .tracking_error
                    .and_then(|e| self.supervisor.following(e, now_ns));
                c.transition = trip.or(c.transition);
                trip.is_some()
            }
        };
        if tripped {
            c.action = self.supervisor.damping_or_zero();
            self.control.live = false;
        }
    }

    /// The desired path at this tick, and the raw target it follows: the stream's generator,
    /// or the file's trajectory through the reference model. A restart starts either from
    /// the measured state.
    fn desired(
        &mut self,
        m: &Measured,
        t: f64,
        restart: bool,
        now_ns: u64,
        p: &LegParams,
    ) -> (JointState3, [f64; JOINTS]) {
        if p.source.is_stream() {
            if restart {
                let measured = JointState3 {
                    q: m.q,
                    dq: self.estimator.velocity(),
                    ddq: [0.0; JOINTS],
                };
                self.stream.restart(measured, now_ns, &p.stream);
            }
            let d = self.stream.step(now_ns, &p.stream);
            return (d, self.stream.target());
        }
        let c = &mut self.control;
        let r = p.trajectory.faded_in(t, p.fade_in_s);
        if restart {
            c.reference
                .reset(&v3(&m.q), &v3(&self.estimator.velocity()), &r);
        }
        let d = c.reference.desired(&r);
        c.reference.advance();
        let d = JointState3 {
            q: arr(&d.q),
            dq: arr(&d.dq),
            ddq: arr(&d.ddq),
        };
        (d, arr(&r.q))
    }

    /// Whether the leg's stream has been silent for longer than its timeout and is to damp;
    /// each silence is counted once.
    fn stream_timed_out(&mut self, now_ns: u64, p: &LegParams, counts: &mut LoopCounts) -> bool {
        let silent = self
            .stream
            .last_taken_ns()
            .is_some_and(|t| now_ns.saturating_sub(t) > p.stream.timeout_ns);
        if silent && !self.stream_silent {
            counts.setpoint_timeouts += 1;
        }
        self.stream_silent = silent;
        silent && p.stream.on_timeout == StreamTimeout::Damp
    }

    // ---- command ----

    /// Writes the leg's three motor records of `cmd`.
    fn command(&mut self, c: &Controlled, p: &LegParams, cmd: &mut LowCmd) -> Commanded {
        let motors = self.leg.motors();
        let pd_limit = self.supervisor.params().pd_torque_limit;
        // Damping and the ramp only ever run after a valid state.
        let m = self.supervisor.last_measured().copied();
        let mut out = Commanded {
            tau: [0.0; JOINTS],
            kp: [0.0; JOINTS],
            kd: [0.0; JOINTS],
            q_des: [0.0; JOINTS],
            dq_des: [0.0; JOINTS],
            limited: [false; JOINTS],
            exit: false,
        };
        match c.action {
            Action::ZeroTorque => {
                for &m in &motors {
                    cmd.motor_cmd[m] = MotorCmd::torque(0.0);
                }
            }
            Action::Damping { kd } => self.damping_command(kd, m, pd_limit, cmd, &mut out),
            Action::Ramp { q, dq, kp, kd } => {
                for (j, &slot) in motors.iter().enumerate() {
                    // The plan's set-point, fixed when the ramp began; the gains, not the
                    // target, give way to the torque bound at the measured state.
                    let s = match m {
                        Some(m) => {
                            pd_gain_scale(q[j], dq[j], kp[j], kd[j], m.q[j], m.dq[j], pd_limit)
                        }
                        None => 1.0,
                    };
                    let (kp, kd) = (kp[j] * s, kd[j] * s);
                    cmd.motor_cmd[slot] =
                        MotorCmd::pd(q[j] as f32, dq[j] as f32, kp as f32, kd as f32, 0.0);
                    out.kp[j] = kp;
                    out.kd[j] = kd;
                    out.q_des[j] = q[j];
                    out.dq_des[j] = dq[j];
                }
            }
            Action::Control { .. } => {
                // Hot motors get a lower limit (the hottest joint derates all three).
                let derate = self.supervisor.torque_derating();
                let limit = p.torque_limit.map(|l| l * derate);
                let limited = self.limiter.limit(c.tau_raw, limit);
                out.tau = limited.tau;
                out.limited = limited.clipped;
                for (j, &m) in motors.iter().enumerate() {
                    cmd.motor_cmd[m] = MotorCmd::torque(out.tau[j] as f32);
                }
            }
            Action::Stop => cmd.set_all(MotorCmd::stop()),
            Action::Exit => {
                cmd.set_all(MotorCmd::stop());
                out.exit = true;
            }
        }
        if !matches!(c.action, Action::Control { .. }) {
            self.limiter.idle();
        }
        for j in 0..JOINTS {
            self.control.applied_tau[j] = f64::from(a1_proto::quantize_tau(out.tau[j] as f32));
        }
        out
    }

    /// Passive damping: no set-point; the gain falls with the reported speed (the faster of
    /// the last plausible and the newest state's) so the braking torque stays within the
    /// bound.
    fn damping_command(
        &self,
        kd: [f64; JOINTS],
        m: Option<Measured>,
        pd_limit: f64,
        cmd: &mut LowCmd,
        out: &mut Commanded,
    ) {
        for (j, &slot) in self.leg.motors().iter().enumerate() {
            let dq = m.map_or(0.0, |m| m.dq[j]);
            let reported = self.reported_dq[j];
            let fastest = if reported.is_finite() && reported.abs() > dq.abs() {
                reported
            } else {
                dq
            };
            let kd = damping_gain(kd[j], fastest, pd_limit);
            cmd.motor_cmd[slot] = MotorCmd::damping(kd as f32);
            out.kd[j] = kd;
        }
    }

    // ---- configuration hand-over ----

    /// Takes the leg's new parameters (`new`; `old` were running) and, if given, its new
    /// controller (the old one is left in `controller`'s place to be retired). Returns the
    /// re-ramp if the desired path moved.
    fn take_over(
        &mut self,
        new: &LegParams,
        old: &LegParams,
        controller: Option<&mut Box<Controller>>,
        period_ns: u64,
        now_ns: u64,
    ) -> Option<Transition> {
        let c = &mut self.control;
        let swapped = controller.is_some();
        if let Some(fresh) = controller {
            // Carry the estimates over; the filter bank restarts at the next sample.
            let _ = fresh.set_estimates(c.controller.estimates());
            std::mem::swap(&mut c.controller, fresh);
        }
        let start = if new.source.is_stream() {
            self.supervisor.start()
        } else {
            arr(&new.trajectory.at(0.0).q)
        };
        self.supervisor.set_params(new.supervisor, start);
        if new.omega != old.omega {
            c.reference = ReferenceModel::new(new.omega, period_ns as f64 * 1e-9);
        }
        if new.source != old.source && new.source.is_stream() {
            // A new stream continues from the path being left: it holds there, brought to
            // rest, until its first point.
            self.stream.clear();
            self.stream_silent = false;
            if c.live {
                self.stream.restart(c.last_desired, now_ns, &new.stream);
            }
        }
        let path_moved = !new.source.is_stream()
            && (old.source.is_stream()
                || new.trajectory != old.trajectory
                || new.omega != old.omega
                || new.fade_in_s != old.fade_in_s);
        let mut reramped = None;
        if path_moved {
            // Never a re-seeded reference: the ramp takes the leg from where it is to the new
            // path's start, and the controller restarts when Run begins.
            c.live = false;
            reramped = self.supervisor.reramp();
        }
        if swapped
            && c.live
            && let Some(m) = self.supervisor.last_measured()
        {
            c.controller.reset(&v3(&m.q), &v3(&m.dq));
        }
        if swapped || new != old {
            self.limiter
                .begin_blend(new.switch_ticks, new.switch_max_step);
        }
        reramped
    }
}

/// The leg's joints of a state, in joint order.
fn measured(s: &LowState, motors: [usize; JOINTS]) -> Measured {
    let remote = a1_proto::Remote::decode(&s.wireless_remote);
    Measured {
        q: motors.map(|m| f64::from(s.motor_state[m].q)),
        dq: motors.map(|m| f64::from(s.motor_state[m].dq)),
        tau_est: motors.map(|m| f64::from(s.motor_state[m].tau_est)),
        temperature: motors.map(|m| f64::from(s.motor_state[m].temperature)),
        buttons: remote.buttons.bits(),
    }
}
