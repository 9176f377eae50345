//! The real-time loop: one thread, absolute 1 kHz deadlines (clock_nanosleep TIMER_ABSTIME
//! on CLOCK_MONOTONIC, next += period, skipped deadlines counted, never a burst to catch up).
//!
//! Each tick: drain the socket to the newest valid state -> supervisor -> controller ->
//! torque limits -> encode and send -> one telemetry sample into a wait-free ring. No
//! allocation, lock, log call or blocking call other than the sleep and non-blocking socket
//! calls (`tests/no_alloc.rs` proves the allocation part with a counting allocator).
//!
//! Configuration handover: the control plane builds a complete [`Handover`] (validated
//! parameters and a fresh controller) off the RT thread and pushes it into an rtrb ring that
//! the loop polls at the start of every tick, so a switch takes effect on the next tick. The
//! loop moves the estimates into the new controller, bounds the torque step for the
//! configured blend, and sends the retired controller back through a second ring so that it
//! is dropped (deallocated) on the control plane's thread, never here.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::supervisor::{
    Action, Measured, OperatorRequest, Supervisor, SupervisorParams, TickInput,
};
use crate::telemetry::{
    ControllerMode, ESTIMATES_IN_SAMPLE, Event, EventKind, FaultReason, JOINTS, Percentiles,
    RtTelemetry, Sample, SupervisorState, TimingSummary,
};
use a1_proto::udp::PcEndpoint;
use a1_proto::{LowCmd, MotorCmd, NUM_MOTORS, Robot};
use adaptive::reference::{HarmonicReference, ReferenceModel};
use adaptive::{ControlInput, Controller};
use leg_dynamics::Vec3;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU8, AtomicU64, Ordering};

// ---- histograms ----

/// Buckets of 1 us up to 2 ms, then 100 us up to 100 ms, then one overflow bucket.
const FINE_BUCKETS: usize = 2000;
const COARSE_BUCKETS: usize = 980;
const BUCKETS: usize = FINE_BUCKETS + COARSE_BUCKETS + 1;

/// A fixed-bucket latency histogram, written by the RT thread and read by others (relaxed
/// atomics: no locks, no allocation after construction).
pub struct Histogram {
    buckets: Box<[AtomicU64]>,
    count: AtomicU64,
    max: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    pub fn new() -> Self {
        Self {
            buckets: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            max: AtomicU64::new(0),
        }
    }

    fn bucket_of(ns: u64) -> usize {
        let us = ns / 1000;
        if us < FINE_BUCKETS as u64 {
            us as usize
        } else {
            let coarse = (us - FINE_BUCKETS as u64) / 100;
            FINE_BUCKETS + (coarse as usize).min(COARSE_BUCKETS)
        }
    }

    /// Upper edge of a bucket, ns.
    fn bucket_upper_ns(b: usize) -> u64 {
        if b < FINE_BUCKETS {
            (b as u64 + 1) * 1000
        } else {
            (FINE_BUCKETS as u64 + (b - FINE_BUCKETS) as u64 * 100 + 100) * 1000
        }
    }

    pub fn record(&self, ns: u64) {
        self.buckets[Self::bucket_of(ns)].fetch_add(1, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.max.fetch_max(ns, Ordering::Relaxed);
    }

    pub fn reset(&self) {
        for b in self.buckets.iter() {
            b.store(0, Ordering::Relaxed);
        }
        self.count.store(0, Ordering::Relaxed);
        self.max.store(0, Ordering::Relaxed);
    }

    /// Percentiles (bucket upper edges, so at most 1 us above the true value below 2 ms).
    pub fn percentiles(&self) -> Percentiles {
        let counts: Vec<u64> = self
            .buckets
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect();
        let total: u64 = counts.iter().sum();
        let max = self.max.load(Ordering::Relaxed);
        let at = |p: f64| -> u64 {
            if total == 0 {
                return 0;
            }
            let rank = ((p * total as f64).ceil() as u64).clamp(1, total);
            let mut seen = 0;
            for (b, c) in counts.iter().enumerate() {
                seen += c;
                if seen >= rank {
                    return Self::bucket_upper_ns(b).min(max);
                }
            }
            max
        };
        Percentiles {
            count: total,
            p50_ns: at(0.5),
            p99_ns: at(0.99),
            p999_ns: at(0.999),
            max_ns: max,
        }
    }
}

// ---- state shared with other threads ----

fn store_f64(a: &AtomicU64, v: f64) {
    a.store(v.to_bits(), Ordering::Relaxed);
}

fn load_f64(a: &AtomicU64) -> f64 {
    f64::from_bits(a.load(Ordering::Relaxed))
}

/// What the RT loop publishes and what it is told, all atomics.
pub struct RtShared {
    pub wake_latency: Histogram,
    pub compute: Histogram,
    pub skipped_deadlines: AtomicU64,
    pub deadline_misses: AtomicU64,
    /// Increments every tick (systemd watchdog pings only while it advances).
    pub heartbeat: AtomicU64,
    pub state: AtomicU8,
    pub fault: AtomicU8,
    pub fault_joint: AtomicI64,
    pub mode: AtomicU8,
    pub generation: AtomicU64,
    pub connected: AtomicBool,
    pub stale_ticks: AtomicU64,
    pub limited_ticks: AtomicU64,
    /// Protocol counters copied from the endpoint every tick.
    pub sent: AtomicU64,
    pub send_errors: AtomicU64,
    pub received_valid: AtomicU64,
    pub received_invalid: AtomicU64,
    pub foreign_source: AtomicU64,
    /// Ticks between the control plane's push of a config and the loop applying it.
    pub last_switch_latency_ticks: AtomicU64,
    /// Largest torque change between consecutive ticks in the blend after the last switch.
    pub last_switch_max_step: AtomicU64,
    pub q: [AtomicU64; JOINTS],
    pub q_d: [AtomicU64; JOINTS],
    pub tau_cmd: [AtomicU64; JOINTS],
    pub estimates: [AtomicU64; ESTIMATES_IN_SAMPLE],
    pub estimates_count: AtomicU64,
    pub prediction_error_norm: AtomicU64,
    pub sigma_min: AtomicU64,
    /// Tracking error |q - q_d| (max over joints) of the last Run tick, rad.
    pub tracking_error: AtomicU64,
    /// Operator request for the next tick (0 none, 1 re-arm, 2 e-stop).
    pub operator: AtomicU8,
    /// Set by the control plane on SIGTERM / SIGINT / end of a bounded run.
    pub stop: AtomicBool,
    /// Set by the loop when it has ended.
    pub finished: AtomicBool,
}

impl Default for RtShared {
    fn default() -> Self {
        Self::new()
    }
}

impl RtShared {
    pub fn new() -> Self {
        let z = || AtomicU64::new(0);
        Self {
            wake_latency: Histogram::new(),
            compute: Histogram::new(),
            skipped_deadlines: z(),
            deadline_misses: z(),
            heartbeat: z(),
            state: AtomicU8::new(0),
            fault: AtomicU8::new(0),
            fault_joint: AtomicI64::new(-1),
            mode: AtomicU8::new(0),
            generation: z(),
            connected: AtomicBool::new(false),
            stale_ticks: z(),
            limited_ticks: z(),
            sent: z(),
            send_errors: z(),
            received_valid: z(),
            received_invalid: z(),
            foreign_source: z(),
            last_switch_latency_ticks: z(),
            last_switch_max_step: z(),
            q: std::array::from_fn(|_| z()),
            q_d: std::array::from_fn(|_| z()),
            tau_cmd: std::array::from_fn(|_| z()),
            estimates: std::array::from_fn(|_| z()),
            estimates_count: z(),
            prediction_error_norm: z(),
            sigma_min: z(),
            tracking_error: z(),
            operator: AtomicU8::new(0),
            stop: AtomicBool::new(false),
            finished: AtomicBool::new(false),
        }
    }

    pub fn request(&self, r: OperatorRequest) {
        let v = match r {
            OperatorRequest::None => 0,
            OperatorRequest::Rearm => 1,
            OperatorRequest::Estop => 2,
        };
        // An e-stop is never overwritten by a later re-arm before the loop saw it.
        if v == 1 {
            let _ = self
                .operator
                .compare_exchange(0, 1, Ordering::AcqRel, Ordering::Relaxed);
        } else {
            self.operator.store(v, Ordering::Release);
        }
    }

    pub fn state(&self) -> SupervisorState {
        state_from_u8(self.state.load(Ordering::Relaxed))
    }

    pub fn fault(&self) -> FaultReason {
        fault_from_u8(self.fault.load(Ordering::Relaxed))
    }

    pub fn mode(&self) -> ControllerMode {
        mode_from_u8(self.mode.load(Ordering::Relaxed))
    }

    pub fn timing(&self) -> TimingSummary {
        TimingSummary {
            wake_latency: self.wake_latency.percentiles(),
            compute: self.compute.percentiles(),
            skipped_deadlines: self.skipped_deadlines.load(Ordering::Relaxed),
            deadline_misses: self.deadline_misses.load(Ordering::Relaxed),
        }
    }

    pub fn q(&self) -> [f64; JOINTS] {
        std::array::from_fn(|j| load_f64(&self.q[j]))
    }
    pub fn q_d(&self) -> [f64; JOINTS] {
        std::array::from_fn(|j| load_f64(&self.q_d[j]))
    }
    pub fn tau_cmd(&self) -> [f64; JOINTS] {
        std::array::from_fn(|j| load_f64(&self.tau_cmd[j]))
    }
    pub fn estimates(&self) -> Vec<f64> {
        let n = (self.estimates_count.load(Ordering::Relaxed) as usize).min(ESTIMATES_IN_SAMPLE);
        (0..n).map(|i| load_f64(&self.estimates[i])).collect()
    }
    pub fn prediction_error_norm(&self) -> f64 {
        load_f64(&self.prediction_error_norm)
    }
    pub fn sigma_min(&self) -> f64 {
        load_f64(&self.sigma_min)
    }
    pub fn tracking_error(&self) -> f64 {
        load_f64(&self.tracking_error)
    }
    pub fn last_switch_max_step(&self) -> f64 {
        load_f64(&self.last_switch_max_step)
    }
}

const STATES: [SupervisorState; 6] = [
    SupervisorState::Connecting,
    SupervisorState::Ramp,
    SupervisorState::Run,
    SupervisorState::Fault,
    SupervisorState::Stopping,
    SupervisorState::Stopped,
];
const FAULTS: [FaultReason; 9] = [
    FaultReason::None,
    FaultReason::StateTimeout,
    FaultReason::PositionBand,
    FaultReason::Velocity,
    FaultReason::Power,
    FaultReason::NonFinite,
    FaultReason::Controller,
    FaultReason::RemoteEstop,
    FaultReason::OperatorEstop,
];
const MODES: [ControllerMode; 5] = [
    ControllerMode::Damping,
    ControllerMode::Hold,
    ControllerMode::Conventional,
    ControllerMode::Composite,
    ControllerMode::Proposed,
];

fn state_to_u8(s: SupervisorState) -> u8 {
    STATES.iter().position(|x| *x == s).unwrap_or(0) as u8
}
fn state_from_u8(v: u8) -> SupervisorState {
    STATES.get(usize::from(v)).copied().unwrap_or_default()
}
fn fault_to_u8(s: FaultReason) -> u8 {
    FAULTS.iter().position(|x| *x == s).unwrap_or(0) as u8
}
fn fault_from_u8(v: u8) -> FaultReason {
    FAULTS.get(usize::from(v)).copied().unwrap_or_default()
}
fn mode_to_u8(s: ControllerMode) -> u8 {
    MODES.iter().position(|x| *x == s).unwrap_or(0) as u8
}
fn mode_from_u8(v: u8) -> ControllerMode {
    MODES.get(usize::from(v)).copied().unwrap_or_default()
}

// ---- parameters and handover ----

/// Everything the loop needs from a configuration, fixed size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopParams {
    pub generation: u64,
    pub mode: ControllerMode,
    pub period_ns: u64,
    pub robot: Robot,
    pub motors: [usize; JOINTS],
    pub torque_limit: [f64; JOINTS],
    pub supervisor: SupervisorParams,
    pub trajectory: HarmonicReference,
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
    rx: rtrb::Consumer<Box<Handover>>,
    retired: rtrb::Producer<Box<Handover>>,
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

// ---- the loop ----

/// The loop's state. `tick` is the body, `run` the periodic driver.
pub struct RtLoop {
    endpoint: PcEndpoint,
    params: LoopParams,
    supervisor: Supervisor,
    controller: Box<Controller>,
    reference: ReferenceModel,
    handover: HandoverReceiver,
    telemetry: RtTelemetry,
    shared: Arc<RtShared>,
    cmd: LowCmd,
    tick: u64,
    applied_tau: [f64; JOINTS],
    last_tau: [f64; JOINTS],
    blend_left: u32,
    blend_max_step: f64,
    /// Whether the controller has been reset since it was installed or last faulted.
    controller_live: bool,
    t_base_ns: u64,
}

/// What one tick did (for tests and the driver).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutcome {
    pub sample: Sample,
    pub exit: bool,
}

pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the valid timespec we pass.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn sleep_until_ns(deadline: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            break;
        }
    }
}

fn v3(a: &[f64; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

fn arr(v: &Vec3) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

impl RtLoop {
    pub fn new(
        endpoint: PcEndpoint,
        params: LoopParams,
        controller: Box<Controller>,
        handover: HandoverReceiver,
        telemetry: RtTelemetry,
        shared: Arc<RtShared>,
    ) -> Self {
        let start = {
            let p = params.trajectory.at(0.0);
            arr(&p.q)
        };
        let supervisor = Supervisor::new(params.supervisor, start);
        let reference = ReferenceModel::new(params.omega, params.period_ns as f64 * 1e-9);
        shared
            .generation
            .store(params.generation, Ordering::Relaxed);
        shared
            .mode
            .store(mode_to_u8(params.mode), Ordering::Relaxed);
        Self {
            endpoint,
            cmd: LowCmd::init(params.robot),
            params,
            supervisor,
            controller,
            reference,
            handover,
            telemetry,
            shared,
            tick: 0,
            applied_tau: [0.0; JOINTS],
            last_tau: [0.0; JOINTS],
            blend_left: 0,
            blend_max_step: f64::INFINITY,
            controller_live: false,
            t_base_ns: 0,
        }
    }

    pub fn shared(&self) -> &Arc<RtShared> {
        &self.shared
    }

    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    fn event(&mut self, now: u64, kind: EventKind) {
        let e = Event {
            tick: self.tick,
            time_ns: now,
            kind,
            message: crate::telemetry::EventMessage::EMPTY,
        };
        self.telemetry.push_event(e);
    }

    fn poll_handover(&mut self, now: u64) {
        if self.handover.retired.slots() == 0 {
            // The control plane has not collected the last retired one: try next tick.
            return;
        }
        let Ok(mut h) = self.handover.rx.pop() else {
            return;
        };
        // Carry the estimates over; the filter bank restarts at the next sample.
        let _ = h.controller.set_estimates(self.controller.estimates());
        std::mem::swap(&mut self.controller, &mut h.controller);
        let old_params = self.params;
        self.params = h.params;
        let start = arr(&self.params.trajectory.at(0.0).q);
        self.supervisor.set_params(self.params.supervisor, start);
        if self.params.omega != old_params.omega || self.params.period_ns != old_params.period_ns {
            self.reference =
                ReferenceModel::new(self.params.omega, self.params.period_ns as f64 * 1e-9);
            self.controller_live = false;
        }
        if self.params.trajectory != old_params.trajectory {
            // Restart the trajectory from where the leg is (next Run tick resets).
            self.controller_live = false;
        }
        if self.controller_live
            && let Some(m) = self.supervisor.last_measured()
        {
            let (q, dq) = (v3(&m.q), v3(&m.dq));
            self.controller.reset(&q, &dq);
        }
        self.blend_left = self.params.switch_ticks;
        self.blend_max_step = self.params.switch_max_step;
        self.shared
            .last_switch_max_step
            .store(0f64.to_bits(), Ordering::Relaxed);
        self.shared.last_switch_latency_ticks.store(
            self.tick.saturating_sub(h.pushed_at_tick),
            Ordering::Relaxed,
        );
        self.shared
            .generation
            .store(self.params.generation, Ordering::Relaxed);
        self.shared
            .mode
            .store(mode_to_u8(self.params.mode), Ordering::Relaxed);
        let generation = self.params.generation;
        let mode = self.params.mode;
        self.event(now, EventKind::ConfigApplied { generation, mode });
        // Retired controller goes back to be dropped elsewhere (a slot is free: checked above).
        let _ = self.handover.retired.push(h);
    }

    /// One tick's work at `deadline_ns` (the tick's nominal time), woken at `wake_ns`.
    pub fn tick(&mut self, deadline_ns: u64, wake_ns: u64) -> TickOutcome {
        if self.tick == 0 {
            self.t_base_ns = deadline_ns;
        }
        self.poll_handover(wake_ns);

        let operator = match self.shared.operator.swap(0, Ordering::AcqRel) {
            1 => OperatorRequest::Rearm,
            2 => OperatorRequest::Estop,
            _ => OperatorRequest::None,
        };
        if operator == OperatorRequest::Rearm {
            self.supervisor.refuse_if_not_fault();
        }
        let stop = self.shared.stop.load(Ordering::Relaxed);

        let motors = self.params.motors;
        let fresh = self.endpoint.recv_latest().map(|s| {
            let remote = a1_proto::Remote::decode(&s.wireless_remote);
            Measured {
                q: motors.map(|m| f64::from(s.motor_state[m].q)),
                dq: motors.map(|m| f64::from(s.motor_state[m].dq)),
                tau_est: motors.map(|m| f64::from(s.motor_state[m].tau_est)),
                buttons: remote.buttons.bits(),
            }
        });
        if fresh.is_none() {
            self.shared.stale_ticks.fetch_add(1, Ordering::Relaxed);
        }

        let prev_state = self.supervisor.state();
        let (mut action, mut transition) = self.supervisor.step(&TickInput {
            fresh,
            operator,
            stop,
        });

        let mut sample = Sample {
            tick: self.tick,
            time_ns: deadline_ns,
            config_generation: self.params.generation,
            mode: self.params.mode,
            fresh_state: fresh.is_some(),
            ..Sample::default()
        };
        if let Some(m) = self.supervisor.last_measured() {
            sample.q = m.q;
            sample.dq = m.dq;
            sample.tau_est = m.tau_est;
        }

        // Controller.
        let mut tau_raw = [0.0; JOINTS];
        if let Action::Control { start, t } = action {
            let m = self.supervisor.last_measured().copied();
            match m {
                Some(m) => {
                    let (q, dq) = (v3(&m.q), v3(&m.dq));
                    let r = self.params.trajectory.at(t);
                    if start || !self.controller_live {
                        self.controller.reset(&q, &dq);
                        self.reference.reset(&q, &dq, &r);
                        self.controller_live = true;
                        self.applied_tau = [0.0; JOINTS];
                    }
                    let d = self.reference.desired(&r);
                    let input = ControlInput {
                        q,
                        dq,
                        q_d: d.q,
                        dq_d: d.dq,
                        ddq_d: d.ddq,
                        applied_tau: v3(&self.applied_tau),
                    };
                    self.reference.advance();
                    sample.q_d = arr(&d.q);
                    sample.dq_d = arr(&d.dq);
                    sample.q_r = arr(&r.q);
                    match self.controller.step(&input) {
                        Ok(out) if out.tau.iter().all(|v| v.is_finite()) => {
                            tau_raw = arr(&out.tau);
                            sample.prediction_error_norm = out.diagnostics.prediction_error_norm;
                            sample.sigma_min = out.diagnostics.sigma_min;
                            let mut err: f64 = 0.0;
                            for j in 0..JOINTS {
                                err = err.max((m.q[j] - d.q[j]).abs());
                            }
                            store_f64(&self.shared.tracking_error, err);
                        }
                        _ => {
                            transition = self.supervisor.controller_failed(FaultReason::NonFinite);
                            action = Action::Damping {
                                kd: self.supervisor.params().damping_kd,
                            };
                            self.controller_live = false;
                        }
                    }
                }
                None => {
                    action = Action::ZeroTorque;
                }
            }
        } else if !matches!(action, Action::Control { .. }) {
            self.controller_live =
                self.controller_live && self.supervisor.state() == SupervisorState::Run;
        }

        // Commands.
        let mut exit = false;
        let mut tau_cmd = [0.0; JOINTS];
        let mut kp_cmd = [0.0; JOINTS];
        let mut kd_cmd = [0.0; JOINTS];
        for m in 0..NUM_MOTORS {
            self.cmd.motor_cmd[m] = MotorCmd::init();
        }
        match action {
            Action::ZeroTorque => {
                for &m in &motors {
                    self.cmd.motor_cmd[m] = MotorCmd::torque(0.0);
                }
            }
            Action::Damping { kd } => {
                for (j, &m) in motors.iter().enumerate() {
                    self.cmd.motor_cmd[m] = MotorCmd::damping(kd[j] as f32);
                    kd_cmd[j] = kd[j];
                }
            }
            Action::Ramp { q, dq, kp, kd } => {
                for (j, &m) in motors.iter().enumerate() {
                    self.cmd.motor_cmd[m] =
                        MotorCmd::pd(q[j] as f32, dq[j] as f32, kp[j] as f32, kd[j] as f32, 0.0);
                    kp_cmd[j] = kp[j];
                    kd_cmd[j] = kd[j];
                }
                sample.q_d = q;
                sample.dq_d = dq;
            }
            Action::Control { .. } => {
                let mut limited_any = false;
                for j in 0..JOINTS {
                    let lim = self.params.torque_limit[j];
                    let mut t = tau_raw[j].clamp(-lim, lim);
                    if self.blend_left > 0 {
                        let step = self.blend_max_step;
                        t = t.clamp(self.last_tau[j] - step, self.last_tau[j] + step);
                    }
                    if t != tau_raw[j] {
                        sample.limited[j] = true;
                        limited_any = true;
                    }
                    tau_cmd[j] = t;
                }
                if limited_any {
                    self.shared.limited_ticks.fetch_add(1, Ordering::Relaxed);
                }
                if self.blend_left > 0 {
                    let mut step: f64 = 0.0;
                    for j in 0..JOINTS {
                        step = step.max((tau_cmd[j] - self.last_tau[j]).abs());
                    }
                    let prev = self.shared.last_switch_max_step();
                    store_f64(&self.shared.last_switch_max_step, prev.max(step));
                    self.blend_left -= 1;
                }
                for (j, &m) in motors.iter().enumerate() {
                    self.cmd.motor_cmd[m] = MotorCmd::torque(tau_cmd[j] as f32);
                }
            }
            Action::Stop => {
                self.cmd.set_all(MotorCmd::stop());
            }
            Action::Exit => {
                self.cmd.set_all(MotorCmd::stop());
                exit = true;
            }
        }
        // Torque that really acts (wire quantisation) feeds the momentum filters next tick.
        for j in 0..JOINTS {
            self.applied_tau[j] = f64::from(a1_proto::quantize_tau(tau_cmd[j] as f32));
        }
        if !matches!(action, Action::Control { .. }) {
            self.blend_left = self.blend_left.min(self.params.switch_ticks);
        }
        self.last_tau = tau_cmd;
        let _ = self.endpoint.send(&self.cmd);
        let done_ns = monotonic_ns();

        // Telemetry.
        let state = self.supervisor.state();
        sample.state = state;
        sample.fault = self.supervisor.fault();
        sample.tau_raw = tau_raw;
        sample.tau_cmd = tau_cmd;
        sample.kp_cmd = kp_cmd;
        sample.kd_cmd = kd_cmd;
        sample.wake_latency_ns = wake_ns.saturating_sub(deadline_ns);
        sample.compute_ns = done_ns.saturating_sub(wake_ns);
        let est = self.controller.estimates();
        let est_count = est.len();
        let n = est_count.min(ESTIMATES_IN_SAMPLE);
        sample.estimates[..n].copy_from_slice(&est[..n]);
        sample.estimates_len = n as u8;
        self.telemetry.push_sample(sample);
        if let Some(t) = transition {
            if t.to == SupervisorState::Fault {
                self.event(done_ns, EventKind::Fault { reason: t.reason });
            }
            self.event(
                done_ns,
                EventKind::StateChange {
                    from: if t.from == t.to { prev_state } else { t.from },
                    to: t.to,
                },
            );
            if t.from == SupervisorState::Fault && t.to == SupervisorState::Ramp {
                self.event(done_ns, EventKind::Rearm);
            }
        }

        // Shared view.
        let sh = &self.shared;
        sh.wake_latency.record(sample.wake_latency_ns);
        sh.compute.record(sample.compute_ns);
        sh.state.store(state_to_u8(state), Ordering::Relaxed);
        sh.fault.store(fault_to_u8(sample.fault), Ordering::Relaxed);
        sh.fault_joint.store(
            self.supervisor.fault_joint().map_or(-1, |j| j as i64),
            Ordering::Relaxed,
        );
        sh.connected
            .store(self.supervisor.connected(), Ordering::Relaxed);
        for j in 0..JOINTS {
            store_f64(&sh.q[j], sample.q[j]);
            store_f64(&sh.q_d[j], sample.q_d[j]);
            store_f64(&sh.tau_cmd[j], tau_cmd[j]);
        }
        for (i, v) in sample.estimates[..n].iter().enumerate() {
            store_f64(&sh.estimates[i], *v);
        }
        sh.estimates_count
            .store(est_count as u64, Ordering::Relaxed);
        store_f64(&sh.prediction_error_norm, sample.prediction_error_norm);
        store_f64(&sh.sigma_min, sample.sigma_min);
        let c = self.endpoint.counters();
        sh.sent.store(c.sent, Ordering::Relaxed);
        sh.send_errors.store(c.send_errors, Ordering::Relaxed);
        sh.received_valid.store(c.received, Ordering::Relaxed);
        sh.received_invalid.store(
            c.wrong_length + c.bad_crc + c.bad_flag + c.bad_head,
            Ordering::Relaxed,
        );
        sh.foreign_source.store(c.foreign_source, Ordering::Relaxed);
        sh.heartbeat.fetch_add(1, Ordering::Release);

        self.tick += 1;
        TickOutcome { sample, exit }
    }

    /// Runs the periodic loop until the supervisor has sent its stop commands.
    pub fn run(&mut self) {
        let period = self.params.period_ns;
        let mut deadline = monotonic_ns() + period;
        loop {
            sleep_until_ns(deadline);
            let wake = monotonic_ns();
            let outcome = self.tick(deadline, wake);
            if outcome.exit {
                break;
            }
            let period = self.params.period_ns.max(1);
            let _ = period;
            let now = monotonic_ns();
            deadline += self.params.period_ns;
            if now > deadline {
                // Work ran past the next deadline: skip the missed ones, never burst.
                self.shared.deadline_misses.fetch_add(1, Ordering::Relaxed);
                let behind = (now - deadline) / self.params.period_ns + 1;
                self.shared
                    .skipped_deadlines
                    .fetch_add(behind, Ordering::Relaxed);
                deadline += behind * self.params.period_ns;
            }
        }
        let _ = period;
        self.shared.finished.store(true, Ordering::Release);
    }
}

// ---- real-time set-up of the current thread ----

/// What the real-time set-up achieved.
pub use crate::telemetry::RtStatus;

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Locks memory, pins the thread, asks for SCHED_FIFO; falls back to 1 ns timer slack. Call
/// on the RT thread before the loop.
pub fn setup_current_thread(cpu: Option<usize>, priority: i32, lock_memory: bool) -> RtStatus {
    let mut st = RtStatus {
        priority,
        cpu,
        ..RtStatus::default()
    };
    if lock_memory {
        // SAFETY: plain syscall with flag arguments.
        let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if r == 0 {
            st.memory_locked = true;
        } else {
            st.degraded_reasons
                .push(format!("mlockall refused: {}", errno_text()));
        }
    } else {
        st.degraded_reasons
            .push("memory locking disabled by configuration".into());
    }
    match cpu {
        Some(cpu) => {
            // SAFETY: cpu_set_t is plain data; CPU_SET writes inside it; 0 = this thread.
            let r = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            if r == 0 {
                st.pinned = true;
            } else {
                st.degraded_reasons
                    .push(format!("cannot pin to CPU {cpu}: {}", errno_text()));
            }
        }
        None => st
            .degraded_reasons
            .push("no CPU configured: not pinned".into()),
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: valid sched_param; 0 = this thread.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        st.sched_fifo = true;
    } else {
        st.degraded_reasons.push(format!(
            "SCHED_FIFO priority {priority} refused: {}",
            errno_text()
        ));
        // SAFETY: prctl with integer arguments.
        let r = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
        if r == 0 {
            st.timer_slack_1ns = true;
        } else {
            st.degraded_reasons
                .push(format!("timer slack 1 ns refused: {}", errno_text()));
        }
    }
    st.realtime = st.sched_fifo && st.memory_locked && (cpu.is_none() || st.pinned);
    st
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentiles_follow_the_recorded_distribution() {
        let h = Histogram::new();
        for i in 0..1000u64 {
            h.record(i * 1000 + 500); // 0.5 us .. 999.5 us
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        assert!((p.p50_ns as i64 - 500_000).abs() <= 1500, "{p:?}");
        assert!((p.p99_ns as i64 - 990_000).abs() <= 1500, "{p:?}");
        assert_eq!(p.max_ns, 999_500);
        h.record(50_000_000);
        assert_eq!(h.percentiles().max_ns, 50_000_000);
        h.record(u64::MAX / 2);
        assert_eq!(h.percentiles().count, 1002);
    }

    #[test]
    fn operator_estop_is_not_overwritten_by_rearm() {
        let s = RtShared::new();
        s.request(OperatorRequest::Estop);
        s.request(OperatorRequest::Rearm);
        assert_eq!(s.operator.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn enum_codes_round_trip() {
        for s in STATES {
            assert_eq!(state_from_u8(state_to_u8(s)), s);
        }
        for f in FAULTS {
            assert_eq!(fault_from_u8(fault_to_u8(f)), f);
        }
        for m in MODES {
            assert_eq!(mode_from_u8(mode_to_u8(m)), m);
        }
    }
}
