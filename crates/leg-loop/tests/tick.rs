//! Every supervisor path at the tick: a scripted robot, a manual clock, the daemon's own
//! tick. Deterministic: no sockets, no threads, no wall time.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use a1_proto::{Buttons, LowState, MODE_SERVO, MODE_STOP, MotorCmd, Remote, Robot};
use adaptive::reference::{HarmonicReference, PathReference};
use adaptive::{Controller, ControllerConfig, Mode};
use leg_dynamics::{Leg, LegModel};
use leg_loop::links::{ScriptedLink, leg_state};
use leg_loop::names::Implausible;
use leg_loop::supervisor::{OperatorRequest, SupervisorParams};
use leg_loop::{
    Clock, ControlLoop, FaultReason, FaultScope, Handover, HandoverSender, LegParams, LoopParams,
    ManualClock, PerLeg, SupervisorState, TickOutcome, handover_channel,
};

const MS: u64 = 1_000_000;
const PERIOD_NS: u64 = MS;
const MOTORS: [usize; 3] = [0, 1, 2];
const ESTOP: Buttons = Buttons(Buttons::L2.0 | Buttons::B.0);

fn params() -> LoopParams {
    LoopParams {
        generation: 1,
        period_ns: PERIOD_NS,
        robot: Robot::A1,
        other_motors: MotorCmd::init(),
        fault_scope: FaultScope::Robot,
        legs: [Some(leg_params()), None, None, None],
    }
}

/// FR's parameters in [`params`].
fn fr(p: &mut LoopParams) -> &mut LegParams {
    p.legs[0].as_mut().expect("FR is driven")
}

/// `x` on FR, no other leg.
fn on_fr<T>(x: T) -> PerLeg<T> {
    [Some(x), None, None, None]
}

fn leg_params() -> LegParams {
    LegParams {
        leg: Leg::FR,
        mode: Mode::Proposed,
        torque_limit: [33.5; 3],
        supervisor: SupervisorParams {
            ramp_min_ticks: 20,
            ramp_max_velocity: 1.0,
            state_timeout_ns: 20 * MS,
            frozen_timeout_ns: 50 * MS,
            start_states: 3,
            stop_damping_ticks: 30,
            stop_command_ticks: 5,
            estop_buttons: ESTOP.bits(),
            ..SupervisorParams::default()
        },
        trajectory: PathReference::Harmonic(HarmonicReference::paper()),
        fade_in_s: 0.2,
        omega: 8.0,
        switch_ticks: 200,
        switch_max_step: 0.05,
        estimation: Default::default(),
        source: Default::default(),
        stream: Default::default(),
    }
}

fn controller(mode: Mode) -> Box<Controller> {
    let mut config = ControllerConfig::tuned();
    config.mode = mode;
    config.reference = HarmonicReference::paper();
    Box::new(Controller::new(&config, &LegModel::a1_nominal(Leg::FR)).expect("controller"))
}

/// The trajectory's start pose: where the ramp ends.
fn start() -> [f64; 3] {
    let p = HarmonicReference::paper().at(0.0).q;
    [p[0], p[1], p[2]]
}

fn state_at(q: [f64; 3]) -> LowState {
    leg_state(Robot::A1, MOTORS, q, [0.0; 3], [0.0; 3])
}

fn with_buttons(mut s: LowState, buttons: Buttons) -> LowState {
    s.wireless_remote = Remote {
        buttons,
        ..Remote::default()
    }
    .encode();
    s
}

struct Harness {
    lp: ControlLoop<ScriptedLink>,
    clock: ManualClock,
    handover: HandoverSender,
    /// The scripted robot's own clock, stamped on every state it sends: it runs with the
    /// loop's clock, through silences too, as a robot's does.
    robot_tick: u32,
    last_stamp_ns: u64,
}

impl Harness {
    fn new() -> Harness {
        let (handover, rx) = handover_channel();
        let lp = ControlLoop::new(
            ScriptedLink::new(),
            params(),
            on_fr(controller(Mode::Proposed)),
        )
        .expect("loop")
        .with_handover(rx);
        Harness {
            lp,
            clock: ManualClock::new(0),
            handover,
            robot_tick: 0,
            last_stamp_ns: 0,
        }
    }

    /// One tick that receives `state` (or nothing), stamped with the robot's next tick.
    fn tick(&mut self, state: Option<LowState>) -> TickOutcome {
        let now = self.clock.now_ns() + PERIOD_NS;
        let stamped = state.map(|mut s| {
            let ms = (now.saturating_sub(self.last_stamp_ns) / MS).max(1);
            self.robot_tick = self.robot_tick.wrapping_add(ms as u32);
            self.last_stamp_ns = now;
            s.tick = self.robot_tick;
            s
        });
        self.tick_as_is(stamped)
    }

    /// One tick that receives `state` exactly as given (its robot tick untouched).
    fn tick_as_is(&mut self, state: Option<LowState>) -> TickOutcome {
        match state {
            Some(s) => self.lp.link_mut().push_state(s),
            None => self.lp.link_mut().push_silence(1),
        }
        self.clock.advance(PERIOD_NS);
        let now = self.clock.now_ns();
        self.lp.tick(&self.clock, now)
    }

    fn state(&self) -> SupervisorState {
        self.lp.supervisor().state()
    }

    /// The leg's three motor commands of the last tick.
    fn leg_cmd(&self) -> [MotorCmd; 3] {
        let cmd = self.lp.link().last_sent().expect("a command was sent");
        MOTORS.map(|m| cmd.motor_cmd[m])
    }

    /// Ticks at the trajectory start until the loop runs the controller.
    fn drive_to_run(&mut self) {
        for _ in 0..1000 {
            self.tick(Some(state_at(start())));
            if self.state() == SupervisorState::Run {
                return;
            }
        }
        panic!("never reached Run");
    }

    /// Ticks with the leg where the last command's set-point wanted it (through a ramp) until
    /// the loop runs the controller.
    fn follow_to_run(&mut self) {
        for _ in 0..10_000 {
            let c = self.leg_cmd();
            let q = [0, 1, 2].map(|j| f64::from(c[j].q));
            self.tick(Some(state_at(q)));
            if self.state() == SupervisorState::Run {
                return;
            }
        }
        panic!("never reached Run");
    }

    /// `ticks` ticks of a leg that tracks perfectly: each state is where the last tick wanted
    /// the leg (from the trajectory's start). Returns the last tick's outcome.
    fn track(&mut self, ticks: usize) -> TickOutcome {
        let mut out = self.tick(Some(state_at(start())));
        for _ in 0..ticks {
            out = self.tick(Some(state_at(out.sample().q_d)));
        }
        out
    }

    /// Ticks into `target` (Connecting, Ramp, Run or Fault by operator e-stop).
    fn drive_to(&mut self, target: SupervisorState) {
        match target {
            SupervisorState::Connecting => {}
            SupervisorState::Ramp => {
                for _ in 0..3 {
                    self.tick(Some(state_at([0.0, 0.9, -1.8])));
                }
            }
            SupervisorState::Run => self.drive_to_run(),
            SupervisorState::Fault => {
                self.drive_to_run();
                self.lp.shared().request(OperatorRequest::Estop);
                self.tick(Some(state_at(start())));
            }
            other => panic!("no path to {other:?} here"),
        }
        assert_eq!(self.state(), target);
    }

    fn push_config(&mut self, mode: Mode, generation: u64) {
        let mut p = params();
        fr(&mut p).mode = mode;
        p.generation = generation;
        assert!(self.handover.tx.push(handover(p, self.lp.ticks())).is_ok());
    }
}

/// A new configuration `p` with its mode's controller, pushed at `tick`.
fn handover(p: LoopParams, tick: u64) -> Box<Handover> {
    Box::new(Handover {
        controllers: p.legs.clone().map(|l| l.map(|l| controller(l.mode))),
        params: p,
        pushed_at_tick: tick,
    })
}

/// The harmonic path of `p` (every test here starts from one).
fn harmonic(p: &LegParams) -> HarmonicReference {
    match &p.trajectory {
        PathReference::Harmonic(h) => *h,
        PathReference::Points(_) => panic!("a harmonic path was expected"),
    }
}

/// `p` reloaded as generation 2 with the issue-sized path move: the thigh's offset +0.6 rad
/// and omega 8 -> 50.
fn with_moved_path(mut p: LoopParams) -> LoopParams {
    p.generation = 2;
    let l = fr(&mut p);
    let mut h = harmonic(l);
    h.offset[1] += 0.6;
    l.trajectory = PathReference::Harmonic(h);
    l.omega = 50.0;
    p
}

fn is_zero_torque(c: &MotorCmd) -> bool {
    c.mode == MODE_SERVO && c.tau == 0.0 && c.kp == 0.0 && c.kd == 0.0
}

fn is_damping(c: &MotorCmd) -> bool {
    c.mode == MODE_SERVO && c.tau == 0.0 && c.kp == 0.0 && c.kd > 0.0 && c.dq == 0.0
}

fn is_torque(c: &MotorCmd) -> bool {
    c.mode == MODE_SERVO && c.kp == 0.0 && c.kd == 0.0
}

#[test]
fn connecting_then_ramp_then_run() {
    let mut h = Harness::new();
    // Nothing from the robot: zero torque, never a gain.
    for _ in 0..50 {
        let out = h.tick(None);
        assert_eq!(out.sample().state, SupervisorState::Connecting);
        assert!(h.leg_cmd().iter().all(is_zero_torque));
    }
    // Three agreeing states start the ramp: PD toward the measured pose first.
    let pose = [0.0, 0.9, -1.8];
    for _ in 0..2 {
        assert_eq!(
            h.tick(Some(state_at(pose))).sample().state,
            SupervisorState::Connecting
        );
        assert!(h.leg_cmd().iter().all(is_zero_torque));
    }
    let out = h.tick(Some(state_at(pose)));
    assert_eq!(out.sample().state, SupervisorState::Ramp);
    let c = h.leg_cmd();
    for j in 0..3 {
        assert!(c[j].kp > 0.0 && c[j].kd > 0.0, "{c:?}");
        assert!((f64::from(c[j].q) - pose[j]).abs() < 1e-3, "{c:?}");
    }
    // The ramp ends at the trajectory start, then the controller sends pure torque.
    let mut ramp_ticks = 1;
    let mut q = pose;
    while h.state() == SupervisorState::Ramp {
        let c = h.leg_cmd();
        q = [c[0].q, c[1].q, c[2].q].map(f64::from);
        h.tick(Some(state_at(q)));
        ramp_ticks += 1;
        assert!(ramp_ticks < 5000);
    }
    for j in 0..3 {
        assert!((q[j] - start()[j]).abs() < 1e-3, "ramp ended at {q:?}");
    }
    assert_eq!(h.state(), SupervisorState::Run);
    let out = h.tick(Some(state_at(start())));
    assert!(h.leg_cmd().iter().all(is_torque));
    assert!(out.leg(Leg::FR).expect("FR").diagnostics.is_some());
    assert!(
        out.sample().tau_cmd.iter().any(|t| *t != 0.0),
        "{:?}",
        out.sample()
    );
    // The commanded torque is what went on the wire.
    for j in 0..3 {
        assert_eq!(h.leg_cmd()[j].tau, out.sample().tau_cmd[j] as f32);
    }
    // The other motors are left at the SDK's initial record.
    let cmd = h.lp.link().last_sent().unwrap();
    assert!(cmd.motor_cmd[3..].iter().all(|m| *m == MotorCmd::init()));
}

#[test]
fn a_state_timeout_latches_damping() {
    let mut h = Harness::new();
    h.drive_to_run();
    let timeout = leg_params().supervisor.state_timeout_ns / PERIOD_NS;
    for _ in 0..timeout {
        h.tick(None);
        assert_eq!(h.state(), SupervisorState::Run);
    }
    let out = h.tick(None);
    assert_eq!(out.sample().state, SupervisorState::Fault);
    assert_eq!(out.sample().fault, FaultReason::StateTimeout);
    assert!(h.leg_cmd().iter().all(is_damping));
    // Latched: states again do not resume control.
    for _ in 0..100 {
        h.tick(Some(state_at(start())));
        assert!(h.leg_cmd().iter().all(is_damping));
    }
    assert_eq!(h.lp.supervisor().fault(), FaultReason::StateTimeout);
}

#[test]
fn after_a_blackout_a_rearm_ramps_from_where_the_leg_is() {
    let mut h = Harness::new();
    h.drive_to_run();
    for _ in 0..100 {
        h.tick(None);
    }
    assert_eq!(h.state(), SupervisorState::Fault);
    // Still blind: a re-arm is refused.
    h.lp.shared().request(OperatorRequest::Rearm);
    h.tick(None);
    assert_eq!(h.state(), SupervisorState::Fault);
    // The robot is back, the leg has sagged; re-armed, the ramp starts at the measured pose.
    let sagged = [0.05, 0.8, -1.5];
    h.tick(Some(state_at(sagged)));
    h.lp.shared().request(OperatorRequest::Rearm);
    let out = h.tick(Some(state_at(sagged)));
    assert_eq!(out.sample().state, SupervisorState::Ramp);
    assert_eq!(out.sample().fault, FaultReason::None);
    let c = h.leg_cmd();
    for j in 0..3 {
        assert!((f64::from(c[j].q) - sagged[j]).abs() < 1e-3, "{c:?}");
    }
    h.follow_to_run();
    h.tick(Some(state_at(start())));
    assert!(h.leg_cmd().iter().all(is_torque));
}

#[test]
fn the_remote_chord_and_the_operator_each_stop_the_leg() {
    let mut h = Harness::new();
    h.drive_to_run();
    // One button of the chord is not enough.
    h.tick(Some(with_buttons(state_at(start()), Buttons::L2)));
    assert_eq!(h.state(), SupervisorState::Run);
    let out = h.tick(Some(with_buttons(state_at(start()), ESTOP)));
    assert_eq!(out.sample().fault, FaultReason::RemoteEstop);
    assert!(h.leg_cmd().iter().all(is_damping));
    // A re-arm while the chord is held is refused.
    h.lp.shared().request(OperatorRequest::Rearm);
    h.tick(Some(with_buttons(state_at(start()), ESTOP)));
    assert_eq!(h.state(), SupervisorState::Fault);

    let mut h = Harness::new();
    h.drive_to_run();
    h.lp.shared().request(OperatorRequest::Estop);
    let out = h.tick(Some(state_at(start())));
    assert_eq!(out.sample().state, SupervisorState::Fault);
    assert_eq!(out.sample().fault, FaultReason::OperatorEstop);
    assert!(h.leg_cmd().iter().all(is_damping));
}

#[test]
fn a_non_finite_sample_is_ridden_through_and_a_lasting_one_trips_to_damping() {
    let mut h = Harness::new();
    h.drive_to_run();
    let mut s = state_at(start());
    s.motor_state[MOTORS[1]].dq = f32::NAN;
    let out = h.tick(Some(s));
    assert_eq!(out.sample().state, SupervisorState::Run);
    assert_eq!(out.sample().implausible, Implausible::NonFinite);
    assert!(
        out.sample().dq.iter().all(|v| v.is_finite()),
        "the last plausible state"
    );
    assert!(h.leg_cmd().iter().all(is_torque));
    let out = h.tick(Some(state_at(start())));
    assert_eq!(out.sample().implausible, Implausible::None);
    assert_eq!(
        h.lp.status_counts().implausible_states[Implausible::NonFinite as usize],
        1
    );
    // Lasting: a fault within the configured time, damping.
    let lasting = leg_params().supervisor.implausible_fault_ns / PERIOD_NS;
    for _ in 0..=lasting + 1 {
        assert_eq!(h.state(), SupervisorState::Run);
        h.tick(Some(s));
    }
    assert_eq!(h.lp.supervisor().fault(), FaultReason::NonFinite);
    assert_eq!(h.lp.supervisor().fault_joint(), Some(1));
    assert!(h.leg_cmd().iter().all(is_damping));
}

#[test]
fn a_non_finite_first_state_keeps_the_loop_connecting() {
    let mut h = Harness::new();
    let mut s = state_at(start());
    s.motor_state[MOTORS[0]].q = f32::INFINITY;
    let out = h.tick(Some(s));
    assert_eq!(out.sample().state, SupervisorState::Connecting);
    assert!(h.leg_cmd().iter().all(is_zero_torque));
}

#[test]
fn a_reload_applies_at_the_next_tick_in_every_state() {
    // Connecting, Ramp, Run and Fault: the new configuration runs from the next tick, the
    // supervisor's state is kept, the retired controller comes back to be dropped.
    for target in [
        SupervisorState::Connecting,
        SupervisorState::Ramp,
        SupervisorState::Run,
        SupervisorState::Fault,
    ] {
        let mut h = Harness::new();
        h.tick(None);
        h.drive_to(target);
        h.push_config(Mode::Composite, 2);
        let state = (target != SupervisorState::Connecting).then(|| state_at(start()));
        let out = h.tick(state);
        assert_eq!(out.sample().config_generation, 2, "{target:?}");
        assert_eq!(out.sample().mode, Mode::Composite);
        assert_eq!(h.state(), target, "a reload changed the state");
        assert_eq!(h.handover.collect_retired(), 1);
    }
}

#[test]
fn a_switch_in_run_blends_the_torque() {
    let mut h = Harness::new();
    h.drive_to_run();
    let mut out = h.track(300);
    let mut last = out.sample().tau_cmd;
    h.push_config(Mode::Damping, 2);
    let max_step = leg_params().switch_max_step;
    let mut limited = 0;
    for _ in 0..leg_params().switch_ticks {
        out = h.tick(Some(state_at(out.sample().q_d)));
        assert_eq!(out.sample().state, SupervisorState::Run);
        for j in 0..3 {
            assert!(
                (out.sample().tau_cmd[j] - last[j]).abs() <= max_step + 1e-12,
                "step {} > {max_step}",
                (out.sample().tau_cmd[j] - last[j]).abs()
            );
        }
        limited += usize::from(out.sample().limited.iter().any(|&l| l));
        last = out.sample().tau_cmd;
    }
    assert!(limited > 0, "the blend never had to act");
}

#[test]
fn a_stop_in_every_state_damps_then_stops_then_ends() {
    let p = leg_params().supervisor;
    for target in [
        SupervisorState::Connecting,
        SupervisorState::Ramp,
        SupervisorState::Run,
        SupervisorState::Fault,
    ] {
        let mut h = Harness::new();
        h.drive_to(target);
        let connected = target != SupervisorState::Connecting;
        h.lp.shared().request_stop();
        let (mut damping, mut stops, mut zero) = (0, 0, 0);
        loop {
            let state = connected.then(|| state_at(start()));
            let out = h.tick(state);
            let c = h.leg_cmd();
            if out.exit {
                assert!(c.iter().all(|m| m.mode == MODE_STOP));
                break;
            }
            if c.iter().all(|m| m.mode == MODE_STOP) {
                stops += 1;
            } else if c.iter().all(is_damping) {
                damping += 1;
            } else if c.iter().all(is_zero_torque) {
                zero += 1;
            } else {
                panic!("{target:?}: unexpected command {c:?}");
            }
            assert!(damping + stops + zero < 10_000);
        }
        if connected {
            assert_eq!((damping, zero), (p.stop_damping_ticks, 0), "{target:?}");
        } else {
            // Never a gain before a valid state.
            assert_eq!((damping, zero), (0, p.stop_damping_ticks), "{target:?}");
        }
        assert_eq!(stops, p.stop_command_ticks, "{target:?}");
        assert_eq!(h.state(), SupervisorState::Stopped);
    }
}

/// The torque a PD command implies on a motor at the measured state, N m.
fn implied(c: &MotorCmd, q: f64, dq: f64) -> f64 {
    let kp_term = if c.kp == 0.0 {
        0.0
    } else {
        f64::from(c.kp) * (f64::from(c.q) - q)
    };
    f64::from(c.tau) + kp_term + f64::from(c.kd) * (f64::from(c.dq) - dq)
}

#[test]
fn only_states_whose_robot_tick_advanced_are_used() {
    let mut h = Harness::new();
    // The robot's clock wraps around during the start: its states stay fresh.
    h.robot_tick = u32::MAX - 2;
    h.drive_to_run();
    assert!(h.robot_tick < 1000, "the robot's tick did not wrap");
    let fresh = h.tick(Some(state_at(start())));
    assert!(fresh.sample().fresh_state);
    // The same robot tick again (a repeated datagram) and an older one (reordered).
    let mut repeat = state_at(start());
    repeat.tick = h.robot_tick;
    let out = h.tick_as_is(Some(repeat));
    assert!(!out.sample().fresh_state);
    let mut old = state_at([0.3, 0.3, -2.0]);
    old.tick = h.robot_tick.wrapping_sub(5);
    let out = h.tick_as_is(Some(old));
    assert!(!out.sample().fresh_state);
    assert_ne!(
        out.sample().q,
        [0.3, 0.3, -2.0],
        "a reordered state was used"
    );
    let counts = h.lp.status_counts();
    assert_eq!((counts.duplicate_states, counts.reordered_states), (1, 1));
    assert!(h.tick(Some(state_at(start()))).sample().fresh_state);
    assert_eq!(h.state(), SupervisorState::Run);
}

#[test]
fn state_to_command_is_timed_on_the_ticks_with_a_fresh_state_only() {
    let mut h = Harness::new();
    let mut fresh = 0;
    for i in 0..50 {
        let state = (i % 3 != 0).then(|| state_at(start()));
        if h.tick(state).sample().fresh_state {
            fresh += 1;
        }
    }
    // A repeated datagram is not fresh either.
    let mut repeat = state_at(start());
    repeat.tick = h.robot_tick;
    assert!(!h.tick_as_is(Some(repeat)).sample().fresh_state);
    let t = h.lp.shared().timing.summary();
    assert_eq!(t.compute.count, 51);
    assert_eq!(t.state_to_command.count, fresh);
    assert!(fresh > 0 && fresh < 50, "{fresh}");
}

#[test]
fn a_frozen_robot_ends_in_damping_within_the_frozen_timeout() {
    let mut h = Harness::new();
    h.drive_to_run();
    // The robot keeps sending, but its tick (and state) stopped changing.
    let mut frozen = state_at(start());
    frozen.tick = h.robot_tick;
    let frozen_at = h.clock.now_ns();
    while h.state() == SupervisorState::Run {
        h.tick_as_is(Some(frozen));
        assert!(
            h.clock.now_ns() - frozen_at < 100 * MS,
            "still in Run after 100 ms"
        );
    }
    assert_eq!(h.lp.supervisor().fault(), FaultReason::FrozenState);
    assert!(h.clock.now_ns() - frozen_at <= leg_params().supervisor.frozen_timeout_ns + PERIOD_NS);
    assert!(h.leg_cmd().iter().all(is_damping));
}

#[test]
fn a_robot_that_never_fills_its_tick_is_judged_by_its_records() {
    let mut h = Harness::new();
    let mut q = start();
    // tick stays 0: states are fresh while the records change.
    for _ in 0..2000 {
        q[2] += 1e-6;
        h.tick_as_is(Some(state_at(q)));
        if h.state() == SupervisorState::Run {
            break;
        }
    }
    assert_eq!(h.state(), SupervisorState::Run);
    // The same record again and again: frozen.
    for _ in 0..100 {
        h.tick_as_is(Some(state_at(q)));
    }
    assert_eq!(h.lp.supervisor().fault(), FaultReason::FrozenState);
}

#[test]
fn timeouts_count_wall_time_when_deadlines_are_skipped() {
    let mut h = Harness::new();
    h.drive_to_run();
    // The loop only gets to run every 5 ms (skipped deadlines): 20 ms of silence is 4 ticks.
    let mut silent = 0;
    while h.state() == SupervisorState::Run {
        h.clock.advance(4 * PERIOD_NS);
        h.tick(None);
        silent += 1;
        assert!(silent < 20);
    }
    assert_eq!(silent, 5);
    assert_eq!(h.lp.supervisor().fault(), FaultReason::StateTimeout);
}

#[test]
fn a_glitched_first_sample_cannot_make_the_start_push_the_leg() {
    let mut h = Harness::new();
    let limit = leg_params().supervisor.pd_torque_limit;
    // The calf reads -0.3 rad (outside its range; the leg hangs at -1.5): refused.
    for _ in 0..20 {
        h.tick(Some(state_at([0.0, 0.8, -0.3])));
        assert_eq!(h.state(), SupervisorState::Connecting);
        assert!(h.leg_cmd().iter().all(is_zero_torque));
    }
    // One glitch among good states restarts the count; the ramp begins from the good pose.
    let pose = [0.0, 0.8, -1.5];
    h.tick(Some(state_at(pose)));
    h.tick(Some(state_at([0.0, 0.8, -0.95])));
    h.tick(Some(state_at(pose)));
    h.tick(Some(state_at(pose)));
    assert_eq!(h.state(), SupervisorState::Connecting);
    // Through the whole ramp, whatever the leg reads, no command implies more than the bound:
    // here the leg lags 0.3 rad behind the set-point from the start.
    let mut q = pose;
    let mut worst: f64 = 0.0;
    for _ in 0..3000 {
        h.tick(Some(state_at(q)));
        let c = h.leg_cmd();
        for j in 0..3 {
            worst = worst.max(implied(&c[j], q[j], 0.0).abs());
        }
        if h.state() == SupervisorState::Ramp {
            // Drifting at 2 rad/s to 0.3 rad off the set-point path (a plausible motion).
            for (qj, to) in q.iter_mut().zip([0.0, 1.1, -1.2]) {
                *qj += (to - *qj).clamp(-2e-3, 2e-3);
            }
        } else if h.state() != SupervisorState::Connecting {
            break;
        }
    }
    assert!(worst > 0.5 * limit, "the bound never mattered ({worst})");
    assert!(worst <= limit * 1.001, "a ramp command implied {worst} N m");
}

#[test]
fn damping_a_fast_joint_stays_within_the_bound() {
    let mut h = Harness::new();
    h.drive_to_run();
    h.lp.shared().request(OperatorRequest::Estop);
    // The thigh spins up to 15 rad/s in 30 ms (as a motor can), its position with it.
    let mut q = start();
    for k in 1..=40 {
        let dq = (f64::from(k) * 0.5).min(15.0);
        q[1] += dq * 1e-3;
        let mut s = state_at(q);
        s.motor_state[MOTORS[1]].dq = dq as f32;
        let out = h.tick(Some(s));
        assert_eq!(out.sample().implausible, Implausible::None, "state {k}");
    }
    let c = h.leg_cmd();
    assert!(c.iter().all(|m| m.kp == 0.0 && m.tau == 0.0));
    let worst = implied(&c[1], 0.0, 15.0).abs();
    let limit = leg_params().supervisor.pd_torque_limit;
    assert!((worst - limit).abs() < 0.05, "damping implied {worst} N m");
    // A slow joint gets the plain damping command.
    assert!(is_damping(&c[0]));
}

#[test]
fn a_reload_that_moves_the_path_goes_through_the_ramp() {
    let mut h = Harness::new();
    h.drive_to_run();
    let here = h.track(200).sample().q_d;
    let moved = handover(with_moved_path(params()), h.lp.ticks());
    assert!(h.handover.tx.push(moved).is_ok());
    let out = h.tick(Some(state_at(here)));
    assert_eq!(out.sample().state, SupervisorState::Ramp);
    // The ramp starts where the leg is, not at the new path.
    let c = h.leg_cmd();
    for j in 0..3 {
        assert!(
            (f64::from(c[j].q) - here[j]).abs() < 0.01,
            "{c:?} vs {here:?}"
        );
    }
}

#[test]
fn a_live_reload_of_offset_and_omega_keeps_the_torque_near_its_running_peak() {
    // The in-process plant: the real tick against the emulated leg, lockstep.
    let robot = leg_plant::EmulatedRobot::new(
        &leg_plant::Truth::a1_2022(),
        &[Leg::FR],
        Robot::A1,
        leg_dynamics::Vec3::new(0.0, 0.9, -1.8),
        1,
        std::time::Duration::from_millis(1),
    )
    .expect("the emulated leg");
    let mut p = params();
    let mut h = harmonic(fr(&mut p));
    h.offset[2] = -1.7;
    fr(&mut p).trajectory = PathReference::Harmonic(h);
    let mut lp = ControlLoop::new(
        leg_plant::PlantLink::new(robot, Robot::A1),
        p.clone(),
        on_fr(controller(Mode::Proposed)),
    )
    .expect("loop");
    let (mut tx, rx) = handover_channel();
    lp = lp.with_handover(rx);
    let mut clock = ManualClock::new(0);
    let mut step = |lp: &mut ControlLoop<_>| {
        clock.advance(PERIOD_NS);
        *lp.tick(&clock, clock.now_ns()).sample()
    };
    let mut run_ticks = 0;
    let mut peak: f64 = 0.0;
    while run_ticks < 4000 {
        let s = step(&mut lp);
        if s.state == SupervisorState::Run {
            run_ticks += 1;
            if run_ticks > 3000 {
                peak = s.tau_raw.iter().fold(peak, |a, t| a.max(t.abs()));
            }
        }
        assert_ne!(s.state, SupervisorState::Fault);
    }
    assert!(tx.tx.push(handover(with_moved_path(p), lp.ticks())).is_ok());
    let (mut after, mut limited) = (0.0f64, 0);
    for _ in 0..4000 {
        let s = step(&mut lp);
        assert_ne!(s.state, SupervisorState::Fault, "{:?}", s.fault);
        after = s.tau_raw.iter().fold(after, |a, t| a.max(t.abs()));
        limited += usize::from(s.limited.iter().any(|&l| l));
    }
    assert_eq!(limited, 0, "torque-limited ticks after the reload");
    assert!(
        after <= 3.0 * peak,
        "raw torque {after} N m after, {peak} N m before"
    );
}

#[test]
fn a_blocked_leg_trips_the_following_error() {
    let mut h = Harness::new();
    h.drive_to_run();
    // The leg does not move while the path does.
    let mut tripped_after = None;
    for k in 0..2000 {
        let out = h.tick(Some(state_at(start())));
        if out.sample().state == SupervisorState::Fault {
            tripped_after = Some(k);
            break;
        }
    }
    assert_eq!(h.lp.supervisor().fault(), FaultReason::FollowingError);
    assert!(tripped_after.is_some());
    assert!(h.leg_cmd().iter().all(is_damping));
}

#[test]
fn the_other_motors_get_the_configured_command_on_the_wire() {
    for (other, mode) in [
        (MotorCmd::init(), MODE_SERVO),
        (MotorCmd::stop(), MODE_STOP),
    ] {
        let mut p = params();
        p.other_motors = other;
        let mut h = Harness::new();
        h.lp = ControlLoop::new(ScriptedLink::new(), p, on_fr(controller(Mode::Proposed)))
            .expect("loop");
        h.drive_to_run();
        h.tick(Some(state_at(start())));
        // Encoded and decoded as the robot would: the leg's slots carry torque, the others
        // the configured record.
        let mut wire = [0u8; a1_proto::MAX_DATAGRAM_LEN];
        let sent = *h.lp.link().last_sent().expect("sent");
        a1_proto::encode_cmd(&sent, Robot::A1, &mut wire).expect("encode");
        let got = a1_proto::decode_cmd(Robot::A1, &wire[..Robot::A1.cmd_len()]).expect("decode");
        for (slot, m) in got
            .motor_cmd
            .iter()
            .enumerate()
            .take(a1_proto::NUM_LEG_MOTORS)
        {
            if MOTORS.contains(&slot) {
                assert_eq!(m.mode, MODE_SERVO);
            } else {
                assert_eq!(m.mode, mode, "slot {slot}");
                assert_eq!((m.tau, m.kp, m.kd), (0.0, 0.0, 0.0), "slot {slot}");
            }
        }
    }
}

#[test]
fn hot_motors_warn_then_derate_then_trip() {
    let (tel, mut consumer, _events) = leg_loop::telemetry::channel(1 << 14, 64);
    let mut h = Harness::new();
    // A low limit, so that the derated one is below what the controller asks.
    let mut lp = params();
    fr(&mut lp).torque_limit = [1.0; 3];
    h.lp = ControlLoop::new(ScriptedLink::new(), lp, on_fr(controller(Mode::Proposed)))
        .expect("loop")
        .with_telemetry(tel);
    let p = leg_params().supervisor;
    let hot = |q: [f64; 3], t: f64| {
        let mut s = state_at(q);
        s.motor_state[MOTORS[1]].temperature = t as i8;
        s
    };
    h.drive_to_run();
    let mut out = h.tick(Some(state_at(start())));
    // Heating a degree per state (what the motor can do, give or take).
    let mut t = out.sample().temperature[1];
    for _ in 0..100 {
        t = (t + 1.0).min(p.temperature_warn + 1.0);
        out = h.tick(Some(hot(out.sample().q_d, t)));
    }
    assert_eq!(out.sample().temperature[1], p.temperature_warn + 1.0);
    // Halfway between derating and the fault: half the torque limit.
    let mid = 0.5 * (p.temperature_derate + p.temperature_fault);
    for _ in 0..50 {
        t = (t + 1.0).min(mid.floor());
        out = h.tick(Some(hot(out.sample().q_d, t)));
    }
    let (mut worst, mut clipped): (f64, usize) = (0.0, 0);
    for _ in 0..100 {
        out = h.tick(Some(hot(out.sample().q_d, mid.floor())));
        worst = out
            .sample()
            .tau_cmd
            .iter()
            .fold(worst, |a, t| a.max(t.abs()));
        clipped += usize::from(out.sample().limited.iter().any(|&l| l));
    }
    let derated =
        (p.temperature_fault - mid.floor()) / (p.temperature_fault - p.temperature_derate);
    assert!(worst <= derated + 1e-9, "{worst} > {derated}");
    assert!(clipped > 0, "the derated limit never acted");
    assert_eq!(h.state(), SupervisorState::Run);
    for _ in 0..10 {
        t = (t + 1.0).min(p.temperature_fault - 1.0);
        out = h.tick(Some(hot(out.sample().q_d, t)));
    }
    let out = h.tick(Some(hot(out.sample().q_d, p.temperature_fault)));
    assert_eq!(out.sample().fault, FaultReason::Overheat);
    assert!(h.leg_cmd().iter().all(is_damping));
    let mut warnings = 0;
    while let Ok(e) = consumer.rt_events.pop() {
        if let leg_loop::telemetry::EventKind::TemperatureWarning { joint, .. } = e.kind {
            assert_eq!(joint, 1);
            warnings += 1;
        }
    }
    assert_eq!(warnings, 1, "one warning per crossing");
}

/// A robot whose state comes with its own tick, one per period: stamped `tick`.
fn at_tick(tick: u32) -> LowState {
    let mut s = state_at(start());
    s.tick = tick;
    s
}

/// After a silence the state age starts again: a robot whose clock stood still (an emulator
/// that paused, a peer that counts only the states it sends) is not late ever after.
#[test]
fn after_a_silence_the_state_age_starts_again() {
    let mut h = Harness::new();
    let mut tick = 0;
    for _ in 0..1000 {
        tick += 1;
        h.tick_as_is(Some(at_tick(tick)));
    }
    for _ in 0..200 {
        h.tick_as_is(None);
    }
    for _ in 0..100 {
        tick += 1;
        h.tick_as_is(Some(at_tick(tick)));
    }
    let c = h.lp.status_counts();
    assert_eq!((c.late_states, c.state_age_ns), (0, 0));
}

/// A path that falls behind: the robot's clock advances 0.9 ms per period of the loop, so
/// its states are ever older; past `timeouts.max_state_age_ms` they are late, not used, and
/// lasting lateness trips `late_state` (not a frozen robot). A steady delay is not late.
#[test]
fn a_lagging_path_is_noticed_and_trips_late_state() {
    let mut h = Harness::new();
    h.drive_to_run();
    let mut robot_us: u64 = u64::from(h.robot_tick) * 1000;
    let max_age = leg_params().supervisor.max_state_age_ns;
    let frozen = leg_params().supervisor.frozen_timeout_ns;
    let mut first_late = None;
    for k in 0..2000u64 {
        robot_us += 900;
        let out = h.tick_as_is(Some(at_tick((robot_us / 1000) as u32)));
        if first_late.is_none() && h.lp.status_counts().late_states > 0 {
            first_late = Some(k);
            let age = h.lp.status_counts().state_age_ns;
            assert!(
                age > max_age && age < max_age + 2 * MS,
                "age {age} ns at the first late"
            );
        }
        if out.sample().state == SupervisorState::Fault {
            assert_eq!(out.sample().fault, FaultReason::StateLate);
            let late_at = first_late.expect("late states before the trip");
            let lasted = (k - late_at) * PERIOD_NS;
            // The frozen timeout runs from the last fresh state, a period before the first late.
            assert!(
                lasted + PERIOD_NS >= frozen && lasted <= frozen + 2 * MS,
                "tripped {lasted} ns after"
            );
            assert!(h.leg_cmd().iter().all(is_damping));
            return;
        }
    }
    panic!("a lagging path never tripped: {:?}", h.lp.status_counts());
}

#[test]
fn a_steady_delay_is_not_late() {
    let mut h = Harness::new();
    h.drive_to_run();
    // From here every state is 5 ms older than before (a longer path), and stays so; the
    // leg follows its path.
    let mut tick = h.robot_tick - 5;
    let mut q = start();
    for _ in 0..3000 {
        tick += 1;
        let mut s = state_at(q);
        s.tick = tick;
        q = h.tick_as_is(Some(s)).sample().q_d;
    }
    assert_eq!(h.lp.status_counts().late_states, 0);
    assert_eq!(h.state(), SupervisorState::Run);
}
