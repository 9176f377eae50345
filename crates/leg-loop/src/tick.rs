//! The 1 kHz tick, in five stages:
//!
//! ```text
//! read       newest state from the link        -> Reading { fresh }
//! supervise  the safety state machine          -> Supervised { action, transition }
//! control    the controller, when told to run  -> Controlled { action, tau_raw, desired }
//! command    limits and the switch blend, wire -> Commanded { tau, kp, kd, exit }  -> link.send
//! publish    one Copy sample: ring, status, histograms, heartbeat
//! ```
//!
//! Generic over the [`RobotLink`] and the [`Clock`] (no dynamic dispatch). No allocation,
//! lock, log call or blocking call other than the clock's sleep and the link's non-blocking
//! calls (the workspace's `no_alloc` test proves the allocation part).

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::handover::{HandoverReceiver, LoopParams};
use crate::limits::{TorqueLimiter, bound_pd};
use crate::names::{FaultReason, SupervisorState};
use crate::seam::{Clock, RobotLink};
use crate::shared::{LoopCounts, LoopShared, LoopStatus, StatusPublisher};
use crate::supervisor::{Action, Measured, Supervisor, TickInput, Transition};
use crate::telemetry::{
    ESTIMATES_IN_SAMPLE, Event, EventKind, EventMessage, JOINTS, RtTelemetry, Sample,
};
use a1_proto::{LowCmd, LowState, MotorCmd, NUM_MOTORS};
use adaptive::reference::ReferenceModel;
use adaptive::{ControlInput, Controller, Diagnostics};
use leg_dynamics::Vec3;
use std::sync::Arc;

/// Read: the newest valid state of this tick, in joint order, if the robot's clock says it
/// is new.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    pub fresh: Option<Measured>,
    /// A valid datagram arrived (fresh, duplicate or reordered).
    pub arrived: bool,
}

/// How a valid state relates to the last one used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Arrival {
    Fresh,
    /// The robot's tick did not advance (a repeat or a frozen robot).
    Duplicate,
    /// The robot's tick went back (an older datagram arriving late).
    Reordered,
}

/// Freshness from the robot's own clock: a state is used only if its `tick` advanced
/// (wrap-aware). A robot that never fills `tick` (it stays 0) is judged by its motor records
/// instead: a state is fresh if the leg's records changed.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Freshness {
    last_tick: Option<u32>,
    tick_filled: bool,
    last_record: [u32; 9],
}

impl Freshness {
    fn classify(&mut self, s: &LowState, motors: [usize; JOINTS]) -> Arrival {
        let mut record = [0u32; 9];
        for (j, &m) in motors.iter().enumerate() {
            let r = &s.motor_state[m];
            record[3 * j] = r.q.to_bits();
            record[3 * j + 1] = r.dq.to_bits();
            record[3 * j + 2] = r.tau_est.to_bits();
        }
        self.tick_filled |= s.tick != 0;
        let arrival = match self.last_tick {
            None => Arrival::Fresh,
            Some(last) if self.tick_filled => match (s.tick.wrapping_sub(last) as i32).signum() {
                1 => Arrival::Fresh,
                0 => Arrival::Duplicate,
                _ => Arrival::Reordered,
            },
            Some(_) if record != self.last_record => Arrival::Fresh,
            Some(_) => Arrival::Duplicate,
        };
        if arrival == Arrival::Fresh {
            self.last_tick = Some(s.tick);
            self.last_record = record;
        }
        arrival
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

/// Control: the controller's torque (Control actions only; a failing controller turns the
/// action into damping).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Controlled {
    action: Action,
    transition: Option<Transition>,
    prev_state: SupervisorState,
    tau_raw: [f64; JOINTS],
    desired: Option<Desired>,
    diagnostics: Option<Diagnostics>,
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

/// What one tick did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutcome {
    pub sample: Sample,
    /// The controller's diagnostics, on ticks it ran.
    pub diagnostics: Option<Diagnostics>,
    /// The supervisor has sent its stop commands: the loop ends.
    pub exit: bool,
}

/// The controller with its reference model.
struct ControlStage {
    controller: Box<Controller>,
    reference: ReferenceModel,
    /// Reset since it was installed or last faulted.
    live: bool,
    /// Torque that really acts (the wire's rounding), fed to the momentum filters next tick.
    applied_tau: [f64; JOINTS],
}

/// The loop: its stages' state and the seams. `tick` is one period's work, `run` the
/// periodic driver.
pub struct ControlLoop<L: RobotLink> {
    link: L,
    params: LoopParams,
    supervisor: Supervisor,
    control: ControlStage,
    limiter: TorqueLimiter,
    cmd: LowCmd,
    handover: Option<HandoverReceiver>,
    telemetry: Option<RtTelemetry>,
    status: Option<StatusPublisher>,
    shared: Arc<LoopShared>,
    counts: LoopCounts,
    freshness: Freshness,
    temperature_warned: [bool; JOINTS],
    tracking_error: f64,
    tick: u64,
}

fn v3(a: &[f64; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

fn arr(v: &Vec3) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

impl<L: RobotLink> ControlLoop<L> {
    /// A loop in Connecting with `controller` (allocated by the caller, off the RT thread).
    pub fn new(link: L, params: LoopParams, controller: Box<Controller>) -> Self {
        let start = arr(&params.trajectory.at(0.0).q);
        Self {
            link,
            cmd: LowCmd::init(params.robot),
            supervisor: Supervisor::new(params.supervisor, start),
            control: ControlStage {
                controller,
                reference: ReferenceModel::new(params.omega, params.period_ns as f64 * 1e-9),
                live: false,
                applied_tau: [0.0; JOINTS],
            },
            params,
            limiter: TorqueLimiter::default(),
            handover: None,
            telemetry: None,
            status: None,
            shared: Arc::new(LoopShared::new()),
            counts: LoopCounts::default(),
            freshness: Freshness::default(),
            temperature_warned: [false; JOINTS],
            tracking_error: 0.0,
            tick: 0,
        }
    }

    /// Takes new configurations from the control plane.
    pub fn with_handover(mut self, handover: HandoverReceiver) -> Self {
        self.handover = Some(handover);
        self
    }

    /// Pushes every tick's sample and every event into these rings.
    pub fn with_telemetry(mut self, telemetry: RtTelemetry) -> Self {
        self.telemetry = Some(telemetry);
        self
    }

    /// Publishes the status after every tick.
    pub fn with_status(mut self, mut status: StatusPublisher) -> Self {
        let before_the_first_tick = Sample {
            config_generation: self.params.generation,
            mode: self.params.mode,
            ..Sample::default()
        };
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

    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    pub fn controller(&self) -> &Controller {
        &self.control.controller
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

    /// One period's work for the deadline `deadline_ns` of `clock`.
    pub fn tick<C: Clock>(&mut self, clock: &C, deadline_ns: u64) -> TickOutcome {
        let wake_ns = clock.now_ns();
        self.apply_handover(wake_ns);
        let reading = self.read();
        let read_ns = clock.now_ns();
        let supervised = self.supervise(&reading, wake_ns);
        let controlled = self.control(supervised);
        let commanded = self.command(&controlled);
        self.link.send(&self.cmd);
        let times = TickTimes {
            deadline_ns,
            wake_ns,
            read_ns,
            done_ns: clock.now_ns(),
        };
        let sample = self.publish(&times, &reading, &controlled, &commanded);
        TickOutcome {
            sample,
            diagnostics: controlled.diagnostics,
            exit: commanded.exit,
        }
    }

    // ---- read ----

    fn read(&mut self) -> Reading {
        let motors = self.params.motors;
        let state = self.link.recv_latest();
        let arrival = state.as_ref().map(|s| self.freshness.classify(s, motors));
        match arrival {
            Some(Arrival::Duplicate) => self.counts.duplicate_states += 1,
            Some(Arrival::Reordered) => self.counts.reordered_states += 1,
            _ => {}
        }
        let fresh = state
            .filter(|_| arrival == Some(Arrival::Fresh))
            .map(|s| measured(&s, motors));
        if fresh.is_none() {
            self.counts.stale_ticks += 1;
        }
        Reading {
            fresh,
            arrived: arrival.is_some(),
        }
    }

    // ---- supervise ----

    fn supervise(&mut self, reading: &Reading, now_ns: u64) -> Supervised {
        let operator = self.shared.take_request();
        if operator == crate::supervisor::OperatorRequest::Rearm {
            self.supervisor.refuse_if_not_fault();
        }
        let prev_state = self.supervisor.state();
        let (action, transition) = self.supervisor.step(&TickInput {
            now_ns,
            fresh: reading.fresh,
            arrived: reading.arrived,
            operator,
            stop: self.shared.stop_requested(),
        });
        Supervised {
            action,
            transition,
            prev_state,
            now_ns,
        }
    }

    // ---- control ----

    fn control(&mut self, s: Supervised) -> Controlled {
        let mut out = Controlled {
            action: s.action,
            transition: s.transition,
            prev_state: s.prev_state,
            tau_raw: [0.0; JOINTS],
            desired: None,
            diagnostics: None,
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
        let c = &mut self.control;
        let (q, dq) = (v3(&m.q), v3(&m.dq));
        let r = self.params.trajectory.faded_in(t, self.params.fade_in_s);
        if start || !c.live {
            c.controller.reset(&q, &dq);
            c.reference.reset(&q, &dq, &r);
            c.live = true;
            c.applied_tau = [0.0; JOINTS];
        }
        let d = c.reference.desired(&r);
        let input = ControlInput {
            q,
            dq,
            q_d: d.q,
            dq_d: d.dq,
            ddq_d: d.ddq,
            applied_tau: v3(&c.applied_tau),
        };
        c.reference.advance();
        out.desired = Some(Desired {
            q: arr(&d.q),
            dq: arr(&d.dq),
            q_r: arr(&r.q),
        });
        match c.controller.step(&input) {
            Ok(o) if o.tau.iter().all(|v| v.is_finite()) => {
                out.tau_raw = arr(&o.tau);
                out.diagnostics = Some(o.diagnostics);
                self.tracking_error = (0..JOINTS)
                    .map(|j| (m.q[j] - d.q[j]).abs())
                    .fold(0.0, f64::max);
                if let Some(t) = self.supervisor.following(self.tracking_error, s.now_ns) {
                    out.transition = Some(t);
                    out.action = Action::Damping {
                        kd: self.supervisor.params().damping_kd,
                    };
                    c.live = false;
                }
            }
            _ => {
                out.transition = self.supervisor.controller_failed(FaultReason::NonFinite);
                out.action = Action::Damping {
                    kd: self.supervisor.params().damping_kd,
                };
                c.live = false;
            }
        }
        out
    }

    // ---- command ----

    fn command(&mut self, c: &Controlled) -> Commanded {
        let motors = self.params.motors;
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
        for m in 0..NUM_MOTORS {
            self.cmd.motor_cmd[m] = self.params.other_motors;
        }
        for &m in &motors {
            self.cmd.motor_cmd[m] = MotorCmd::init();
        }
        match c.action {
            Action::ZeroTorque => {
                for &m in &motors {
                    self.cmd.motor_cmd[m] = MotorCmd::torque(0.0);
                }
            }
            Action::Damping { kd } => {
                for (j, &slot) in motors.iter().enumerate() {
                    // Velocity target 0, pulled toward the joint's speed so the braking torque
                    // stays within the bound.
                    let dq = m.map_or(0.0, |m| m.dq[j]);
                    let (_, dq_des) = bound_pd(0.0, 0.0, 0.0, kd[j], 0.0, dq, pd_limit);
                    self.cmd.motor_cmd[slot] = MotorCmd {
                        dq: dq_des as f32,
                        ..MotorCmd::damping(kd[j] as f32)
                    };
                    out.kd[j] = kd[j];
                    out.dq_des[j] = dq_des;
                }
            }
            Action::Ramp { q, dq, kp, kd } => {
                for (j, &slot) in motors.iter().enumerate() {
                    let (q_des, dq_des) = match m {
                        Some(m) => bound_pd(q[j], dq[j], kp[j], kd[j], m.q[j], m.dq[j], pd_limit),
                        None => (q[j], dq[j]),
                    };
                    self.cmd.motor_cmd[slot] =
                        MotorCmd::pd(q_des as f32, dq_des as f32, kp[j] as f32, kd[j] as f32, 0.0);
                    out.kp[j] = kp[j];
                    out.kd[j] = kd[j];
                    out.q_des[j] = q_des;
                    out.dq_des[j] = dq_des;
                }
            }
            Action::Control { .. } => {
                // Hot motors get a lower limit (the hottest joint derates all three).
                let derate = self.supervisor.torque_derating();
                let limit = self.params.torque_limit.map(|l| l * derate);
                let limited = self.limiter.limit(c.tau_raw, limit);
                if limited.any_clipped() {
                    self.counts.limited_ticks += 1;
                }
                self.counts.switch_max_torque_step = self.limiter.blend_peak_step();
                out.tau = limited.tau;
                out.limited = limited.clipped;
                for (j, &m) in motors.iter().enumerate() {
                    self.cmd.motor_cmd[m] = MotorCmd::torque(out.tau[j] as f32);
                }
            }
            Action::Stop => self.cmd.set_all(MotorCmd::stop()),
            Action::Exit => {
                self.cmd.set_all(MotorCmd::stop());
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

    // ---- publish ----

    fn publish(
        &mut self,
        times: &TickTimes,
        reading: &Reading,
        c: &Controlled,
        cmd: &Commanded,
    ) -> Sample {
        let sample = self.sample(times, reading, c, cmd);
        if let Some(t) = self.telemetry.as_mut() {
            t.push_sample(sample);
        }
        if let Some(t) = c.transition {
            self.transition_events(times.done_ns, t, c.prev_state);
        }
        self.temperature_events(times.done_ns, &sample);
        let timing = &self.shared.timing;
        timing.wake_latency.record(sample.wake_latency_ns);
        timing.compute.record(sample.compute_ns);
        if reading.fresh.is_some() {
            timing
                .state_to_command
                .record(times.done_ns.saturating_sub(times.read_ns));
        }
        self.tick += 1;
        if self.status.is_some() {
            let status = self.status_of(&sample);
            if let Some(p) = self.status.as_mut() {
                p.publish(status);
            }
        }
        self.shared.beat();
        sample
    }

    fn sample(
        &self,
        times: &TickTimes,
        reading: &Reading,
        c: &Controlled,
        cmd: &Commanded,
    ) -> Sample {
        let mut sample = Sample {
            tick: self.tick,
            time_ns: times.deadline_ns,
            config_generation: self.params.generation,
            state: self.supervisor.state(),
            mode: self.params.mode,
            fresh_state: reading.fresh.is_some(),
            tau_raw: c.tau_raw,
            tau_cmd: cmd.tau,
            kp_cmd: cmd.kp,
            kd_cmd: cmd.kd,
            limited: cmd.limited,
            fault: self.supervisor.fault(),
            wake_latency_ns: times.wake_ns.saturating_sub(times.deadline_ns),
            compute_ns: times.done_ns.saturating_sub(times.wake_ns),
            ..Sample::default()
        };
        if let Some(m) = self.supervisor.last_measured() {
            sample.q = m.q;
            sample.dq = m.dq;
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
        let est = self.control.controller.estimates();
        let n = est.len().min(ESTIMATES_IN_SAMPLE);
        sample.estimates[..n].copy_from_slice(&est[..n]);
        sample.estimates_len = n as u8;
        sample
    }

    fn status_of(&self, sample: &Sample) -> LoopStatus {
        LoopStatus {
            ticks: self.tick,
            state: sample.state,
            fault: sample.fault,
            fault_joint: self.supervisor.fault_joint(),
            mode: self.params.mode,
            generation: self.params.generation,
            connected: self.supervisor.connected(),
            q: sample.q,
            dq: sample.dq,
            q_d: sample.q_d,
            tau_cmd: sample.tau_cmd,
            temperature: sample.temperature,
            torque_derating: self.supervisor.torque_derating(),
            estimates: sample.estimates,
            estimates_count: self.control.controller.estimates().len(),
            prediction_error_norm: sample.prediction_error_norm,
            sigma_min: sample.sigma_min,
            tracking_error: self.tracking_error,
            counts: self.counts,
            link: self.link.counters(),
        }
    }

    fn event(&mut self, now: u64, kind: EventKind) {
        if let Some(t) = self.telemetry.as_mut() {
            t.push_event(Event {
                tick: self.tick,
                time_ns: now,
                kind,
                message: EventMessage::EMPTY,
            });
        }
    }

    /// One warning each time a motor passes the warning threshold (re-armed 2 deg C below).
    fn temperature_events(&mut self, now: u64, sample: &Sample) {
        let warn = self.supervisor.params().temperature_warn;
        for j in 0..JOINTS {
            let t = sample.temperature[j];
            if t >= warn && !self.temperature_warned[j] {
                self.temperature_warned[j] = true;
                let kind = EventKind::TemperatureWarning {
                    joint: j as u8,
                    celsius: t,
                };
                self.event(now, kind);
            } else if t < warn - 2.0 {
                self.temperature_warned[j] = false;
            }
        }
    }

    fn transition_events(&mut self, now: u64, t: Transition, prev_state: SupervisorState) {
        if t.to == SupervisorState::Fault {
            self.event(now, EventKind::Fault { reason: t.reason });
        }
        let from = if t.from == t.to { prev_state } else { t.from };
        self.event(now, EventKind::StateChange { from, to: t.to });
        if t.from == SupervisorState::Fault && t.to == SupervisorState::Ramp {
            self.event(now, EventKind::Rearm);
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
        let c = &mut self.control;
        // Carry the estimates over; the filter bank restarts at the next sample.
        let _ = h.controller.set_estimates(c.controller.estimates());
        std::mem::swap(&mut c.controller, &mut h.controller);
        // Swapped, not assigned: the old parameters go back with the handover, so a path of
        // points they alone held is freed off the RT thread.
        std::mem::swap(&mut self.params, &mut h.params);
        let old = &h.params;
        let start = arr(&self.params.trajectory.at(0.0).q);
        self.supervisor.set_params(self.params.supervisor, start);
        if self.params.omega != old.omega || self.params.period_ns != old.period_ns {
            c.reference =
                ReferenceModel::new(self.params.omega, self.params.period_ns as f64 * 1e-9);
        }
        let path_moved = self.params.trajectory != old.trajectory
            || self.params.omega != old.omega
            || self.params.fade_in_s != old.fade_in_s;
        let mut reramped = None;
        if path_moved {
            // Never a re-seeded reference: the ramp takes the leg from where it is to the new
            // path's start, and the controller restarts when Run begins.
            c.live = false;
            reramped = self.supervisor.reramp();
        }
        if c.live
            && let Some(m) = self.supervisor.last_measured()
        {
            c.controller.reset(&v3(&m.q), &v3(&m.dq));
        }
        if let Some(t) = reramped {
            self.event(
                now,
                EventKind::StateChange {
                    from: t.from,
                    to: t.to,
                },
            );
        }
        self.limiter
            .begin_blend(self.params.switch_ticks, self.params.switch_max_step);
        self.counts.switch_max_torque_step = 0.0;
        self.counts.switch_latency_ticks = self.tick.saturating_sub(h.pushed_at_tick);
        let (generation, mode) = (self.params.generation, self.params.mode);
        self.event(now, EventKind::ConfigApplied { generation, mode });
        // The retired controller goes back to be dropped elsewhere (a slot is free: checked
        // above).
        if let Some(rx) = self.handover.as_mut() {
            let _ = rx.retired.push(h);
        }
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
