//! The whole robot at the tick: four legs, each with its own supervisor and controller, from
//! one state datagram into one command datagram; the fault scope; re-arm and e-stop across
//! legs; a reload that targets one leg. Deterministic: a manual clock, a scripted robot or the
//! in-process plant.

use a1_proto::{LowCmd, LowState, MODE_SERVO, MotorCmd, Robot};
use adaptive::reference::{HarmonicReference, PathReference};
use adaptive::{Controller, ControllerConfig, Mode};
use leg_dynamics::{Leg, LegModel};
use leg_loop::links::ScriptedLink;
use leg_loop::supervisor::{OperatorRequest, SupervisorParams};
use leg_loop::{
    Clock, ControlLoop, FaultReason, FaultScope, Handover, HandoverSender, LegParams, LoopParams,
    ManualClock, PerLeg, RobotLink, SupervisorState, TickOutcome, handover_channel,
};
use leg_plant::PlantLink;

const MS: u64 = 1_000_000;

/// The paper's path with the calf's centre moved inside the band (as the default config).
fn path() -> HarmonicReference {
    let mut h = HarmonicReference::paper();
    h.offset[2] = -1.7;
    h
}

fn leg_params(leg: Leg, mode: Mode) -> LegParams {
    LegParams {
        leg,
        mode,
        torque_limit: [33.5; 3],
        supervisor: SupervisorParams {
            ramp_min_ticks: 20,
            ramp_max_velocity: 1.0,
            state_timeout_ns: 20 * MS,
            frozen_timeout_ns: 50 * MS,
            start_states: 3,
            stop_damping_ticks: 30,
            stop_command_ticks: 5,
            ..SupervisorParams::default()
        },
        trajectory: PathReference::Harmonic(path()),
        fade_in_s: 0.2,
        omega: 8.0,
        switch_ticks: 200,
        switch_max_step: 0.05,
        estimation: Default::default(),
        source: Default::default(),
        stream: Default::default(),
    }
}

fn params(scope: FaultScope, mode: Mode) -> LoopParams {
    LoopParams {
        generation: 1,
        period_ns: MS,
        robot: Robot::A1,
        other_motors: MotorCmd::init(),
        fault_scope: scope,
        legs: Leg::ALL.map(|l| Some(leg_params(l, mode))),
    }
}

/// Each leg's controller on its own leg's nominal model.
fn controllers(p: &LoopParams) -> PerLeg<Box<Controller>> {
    p.legs.clone().map(|l| {
        l.map(|l| {
            let mut config = ControllerConfig::tuned();
            config.mode = l.mode;
            config.reference = path();
            let model = LegModel::a1_nominal(l.leg);
            Box::new(Controller::new(&config, &model).expect("controller"))
        })
    })
}

/// A state of the whole robot: each leg at its pose.
fn robot_at(q: [[f64; 3]; 4], tick: u32) -> LowState {
    let mut s = LowState::default_for(Robot::A1);
    for leg in Leg::ALL {
        for (j, m) in leg.motors().into_iter().enumerate() {
            s.motor_state[m].q = q[leg.index()][j] as f32;
        }
    }
    s.tick = tick;
    s
}

fn start() -> [f64; 3] {
    let q = path().at(0.0).q;
    [q[0], q[1], q[2]]
}

struct Robot4 {
    lp: ControlLoop<ScriptedLink>,
    clock: ManualClock,
    handover: HandoverSender,
    robot_tick: u32,
}

impl Robot4 {
    fn new(scope: FaultScope) -> Robot4 {
        let p = params(scope, Mode::Proposed);
        let (handover, rx) = handover_channel();
        let lp = ControlLoop::new(ScriptedLink::new(), p.clone(), controllers(&p))
            .expect("loop")
            .with_handover(rx);
        Robot4 {
            lp,
            clock: ManualClock::new(0),
            handover,
            robot_tick: 0,
        }
    }

    fn tick(&mut self, q: [[f64; 3]; 4]) -> TickOutcome {
        self.robot_tick += 1;
        self.lp.link_mut().push_state(robot_at(q, self.robot_tick));
        self.clock.advance(MS);
        let now = self.clock.now_ns();
        self.lp.tick(&self.clock, now)
    }

    fn states(&self) -> [SupervisorState; 4] {
        Leg::ALL.map(|l| self.lp.leg_supervisor(l).expect("driven").state())
    }

    /// Every leg at the trajectory start until all run.
    fn drive_to_run(&mut self) -> TickOutcome {
        for _ in 0..2000 {
            let out = self.tick([start(); 4]);
            if self.states() == [SupervisorState::Run; 4] {
                return out;
            }
        }
        panic!("never reached Run: {:?}", self.states());
    }

    fn last_cmd(&self) -> LowCmd {
        *self.lp.link().last_sent().expect("a command was sent")
    }
}

fn leg_cmd(cmd: &LowCmd, leg: Leg) -> [MotorCmd; 3] {
    leg.motors().map(|m| cmd.motor_cmd[m])
}

fn is_torque(c: &MotorCmd) -> bool {
    c.mode == MODE_SERVO && c.kp == 0.0 && c.kd == 0.0
}

fn is_damping(c: &MotorCmd) -> bool {
    c.mode == MODE_SERVO && c.tau == 0.0 && c.kp == 0.0 && c.kd > 0.0
}

#[test]
fn four_legs_track_the_plant_from_one_datagram_each_way_per_tick() {
    let p = params(FaultScope::Robot, Mode::Proposed);
    let robot = leg_plant::EmulatedRobot::new(
        &leg_plant::Truth::a1_2022(),
        &Leg::ALL,
        Robot::A1,
        leg_dynamics::Vec3::new(0.0, 0.9, -1.8),
        1,
        std::time::Duration::from_millis(1),
    )
    .expect("robot");
    let mut lp = ControlLoop::new(PlantLink::new(robot, Robot::A1), p.clone(), controllers(&p))
        .expect("loop");
    let mut clock = ManualClock::new(0);
    let ticks = 6000;
    let mut worst_late = [0.0f64; 4];
    for t in 0..ticks {
        clock.advance(MS);
        let out = lp.tick(&clock, clock.now_ns());
        assert_eq!(out.driven().count(), 4);
        for o in out.driven() {
            assert_eq!(o.sample.tick, t, "every leg's sample is of this tick");
            if t >= 4000 {
                let s = &o.sample;
                assert_eq!(s.state, SupervisorState::Run, "{:?}", s.leg);
                let e = (0..3)
                    .map(|j| (s.q[j] - s.q_d[j]).abs())
                    .fold(0.0, f64::max);
                let w = &mut worst_late[s.leg.index()];
                *w = w.max(e);
            }
        }
    }
    assert_eq!(
        lp.link().counters().sent,
        ticks,
        "one command datagram per tick"
    );
    assert_eq!(lp.link().counters().received_valid, ticks - 1);
    for leg in Leg::ALL {
        assert!(
            worst_late[leg.index()] < 0.05,
            "{leg:?} tracks: worst |q - q_d| {} rad",
            worst_late[leg.index()]
        );
    }
}

/// Ticks with `q` (one leg jumped away) until `leg` trips; the tick that tripped it. The other
/// legs keep running until then.
fn trip_by_a_lasting_jump(r: &mut Robot4, q: [[f64; 3]; 4], leg: Leg) -> leg_loop::TickOutcome {
    for k in 0..100 {
        let out = r.tick(q);
        if out.leg(leg).expect("driven").sample.state == SupervisorState::Fault {
            let lasted = k as u64 * MS;
            assert!(
                lasted >= 20 * MS,
                "tripped after {lasted} ns: one sample is ridden through"
            );
            return out;
        }
        assert_eq!(
            out.leg(leg).expect("driven").sample.implausible.as_str(),
            "position"
        );
    }
    panic!("{leg:?} never tripped on a lasting jump");
}

#[test]
fn with_the_robot_as_fault_scope_one_leg_out_of_its_band_damps_all_four_in_that_tick() {
    let mut r = Robot4::new(FaultScope::Robot);
    let out = r.drive_to_run();
    assert!(
        Leg::ALL
            .iter()
            .all(|&l| leg_cmd(&r.last_cmd(), l).iter().all(is_torque))
    );
    let mut q = [[0.0; 3]; 4];
    for leg in Leg::ALL {
        q[leg.index()] = out.leg(leg).expect("driven").sample.q_d;
    }
    // Far above the calf's upper limit, at once: implausible (no motor moves so fast) until
    // it has lasted `implausible_fault_ns`, then the leg trips.
    q[Leg::RL.index()][2] = -0.5;
    let out = trip_by_a_lasting_jump(&mut r, q, Leg::RL);
    let rl = out.leg(Leg::RL).expect("RL").sample;
    assert_eq!(rl.state, SupervisorState::Fault);
    assert_eq!(rl.fault, FaultReason::Implausible);
    for leg in [Leg::FR, Leg::FL, Leg::RR] {
        let s = out.leg(leg).expect("driven").sample;
        assert_eq!(s.state, SupervisorState::Fault, "{leg:?}");
        assert_eq!(s.fault, FaultReason::OtherLeg, "{leg:?}");
        assert_eq!(s.tau_cmd, [0.0; 3], "{leg:?}");
    }
    let cmd = r.last_cmd();
    for leg in Leg::ALL {
        assert!(leg_cmd(&cmd, leg).iter().all(is_damping), "{leg:?} damps");
    }
}

#[test]
fn with_the_leg_as_fault_scope_the_other_legs_go_on() {
    let mut r = Robot4::new(FaultScope::Leg);
    let mut out = r.drive_to_run();
    let mut q = [[0.0; 3]; 4];
    for leg in Leg::ALL {
        q[leg.index()] = out.leg(leg).expect("driven").sample.q_d;
    }
    q[Leg::FL.index()][2] = -0.5;
    out = trip_by_a_lasting_jump(&mut r, q, Leg::FL);
    assert_eq!(
        out.leg(Leg::FL).expect("FL").sample.fault,
        FaultReason::Implausible
    );
    for _ in 0..200 {
        for leg in Leg::ALL {
            q[leg.index()] = out.leg(leg).expect("driven").sample.q_d;
        }
        q[Leg::FL.index()] = start();
        out = r.tick(q);
    }
    assert_eq!(
        r.states(),
        [
            SupervisorState::Run,
            SupervisorState::Fault,
            SupervisorState::Run,
            SupervisorState::Run
        ]
    );
    let cmd = r.last_cmd();
    assert!(leg_cmd(&cmd, Leg::FL).iter().all(is_damping));
    for leg in [Leg::FR, Leg::RR, Leg::RL] {
        assert!(
            leg_cmd(&cmd, leg).iter().all(is_torque),
            "{leg:?} still tracks"
        );
    }
    // A re-arm brings FL back through its ramp; the others never left Run.
    r.lp.shared().request(OperatorRequest::Rearm);
    r.tick([start(); 4]);
    assert_eq!(r.states()[Leg::FL.index()], SupervisorState::Ramp);
    assert_eq!(r.states()[Leg::FR.index()], SupervisorState::Run);
}

#[test]
fn the_robot_rearms_all_faulted_legs_together_or_none() {
    let mut r = Robot4::new(FaultScope::Robot);
    r.drive_to_run();
    r.lp.shared().request(OperatorRequest::Estop);
    r.tick([start(); 4]);
    assert_eq!(r.states(), [SupervisorState::Fault; 4]);
    // RR still moves too fast: nobody re-arms.
    let mut fast = robot_at([start(); 4], 0);
    fast.motor_state[Leg::RR.motors()[0]].dq = 50.0;
    r.robot_tick += 1;
    fast.tick = r.robot_tick;
    r.lp.link_mut().push_state(fast);
    r.clock.advance(MS);
    r.lp.tick(&r.clock, r.clock.now_ns());
    r.lp.shared().request(OperatorRequest::Rearm);
    r.tick([start(); 4]);
    // The fast state was the last fresh one of RR until this tick's: the re-arm checks the
    // state in hand at the request, so it is refused for everyone.
    assert_eq!(r.states(), [SupervisorState::Fault; 4]);
    r.lp.shared().request(OperatorRequest::Rearm);
    r.tick([start(); 4]);
    assert_eq!(r.states(), [SupervisorState::Ramp; 4]);
}

#[test]
fn stop_and_estop_act_on_every_leg_whatever_the_scope() {
    let mut r = Robot4::new(FaultScope::Leg);
    r.drive_to_run();
    r.lp.shared().request(OperatorRequest::Estop);
    let out = r.tick([start(); 4]);
    for o in out.driven() {
        assert_eq!(
            o.sample.fault,
            FaultReason::OperatorEstop,
            "{:?}",
            o.sample.leg
        );
    }
    r.lp.shared().request_stop();
    let mut exit = false;
    for _ in 0..100 {
        if r.tick([start(); 4]).exit {
            exit = true;
            break;
        }
    }
    assert!(
        exit,
        "the loop ends once every leg has sent its stop commands"
    );
    assert_eq!(r.states(), [SupervisorState::Stopped; 4]);
}

#[test]
fn a_reload_that_switches_one_leg_leaves_the_others_undisturbed() {
    let mut r = Robot4::new(FaultScope::Robot);
    let mut out = r.drive_to_run();
    let track = |out: &TickOutcome| {
        let mut q = [[0.0; 3]; 4];
        for leg in Leg::ALL {
            q[leg.index()] = out.leg(leg).expect("driven").sample.q_d;
        }
        q
    };
    for _ in 0..300 {
        out = r.tick(track(&out));
    }
    // A twin loop without the reload: FR, FL and RR must match it exactly.
    let mut twin = Robot4::new(FaultScope::Robot);
    let mut twin_out = twin.drive_to_run();
    for _ in 0..300 {
        twin_out = twin.tick(track(&twin_out));
    }
    assert_eq!(out, twin_out, "twins before the reload");
    let mut p = params(FaultScope::Robot, Mode::Proposed);
    p.generation = 2;
    let rl = p.legs[Leg::RL.index()].as_mut().expect("RL");
    rl.mode = Mode::Composite;
    let mut fresh = controllers(&p);
    for leg in [Leg::FR, Leg::FL, Leg::RR] {
        fresh[leg.index()] = None;
    }
    let h = Box::new(Handover {
        params: p,
        controllers: fresh,
        pushed_at_tick: r.lp.ticks(),
    });
    assert!(r.handover.tx.push(h).is_ok());
    for _ in 0..300 {
        out = r.tick(track(&out));
        twin_out = twin.tick(track(&twin_out));
        for leg in [Leg::FR, Leg::FL, Leg::RR] {
            let (a, b) = (out.leg(leg).expect("a"), twin_out.leg(leg).expect("b"));
            assert_eq!(a.sample.tau_cmd, b.sample.tau_cmd, "{leg:?}");
            assert_eq!(a.sample.estimates, b.sample.estimates, "{leg:?}");
        }
    }
    let rl = out.leg(Leg::RL).expect("RL").sample;
    assert_eq!(rl.mode, Mode::Composite);
    assert_eq!(rl.config_generation, 2);
    assert_eq!(r.states(), [SupervisorState::Run; 4]);
    assert_eq!(r.handover.collect_retired(), 1);
}

#[test]
fn a_loop_needs_a_controller_for_each_driven_leg_and_no_other() {
    let p = params(FaultScope::Robot, Mode::Proposed);
    let mut c = controllers(&p);
    c[Leg::RR.index()] = None;
    let e = ControlLoop::new(ScriptedLink::new(), p.clone(), c).err();
    assert_eq!(
        e,
        Some(leg_loop::tick::LoopBuildError::MissingController("RR"))
    );
    let mut one = p.clone();
    one.legs = [None, None, None, None];
    let e = ControlLoop::new(ScriptedLink::new(), one, Default::default()).err();
    assert_eq!(e, Some(leg_loop::tick::LoopBuildError::NoLeg));
    let mut fr_only = p.clone();
    fr_only.legs = [p.legs[0].clone(), None, None, None];
    let e = ControlLoop::new(ScriptedLink::new(), fr_only, controllers(&p)).err();
    assert_eq!(
        e,
        Some(leg_loop::tick::LoopBuildError::ExtraController("FL"))
    );
}

#[test]
fn a_handover_that_changes_the_driven_legs_is_sent_back_unused_and_said() {
    let p = params(FaultScope::Robot, Mode::Proposed);
    let (tel, mut consumer, _events) = leg_loop::telemetry::channel(1 << 12, 64);
    let (mut handover, rx) = handover_channel();
    let mut lp = ControlLoop::new(ScriptedLink::new(), p.clone(), controllers(&p))
        .expect("loop")
        .with_handover(rx)
        .with_telemetry(tel);
    let mut fewer = p.clone();
    fewer.generation = 2;
    fewer.legs[Leg::RL.index()] = None;
    let h = Box::new(Handover {
        controllers: controllers(&fewer),
        params: fewer,
        pushed_at_tick: 0,
    });
    assert!(handover.tx.push(h).is_ok());
    let clock = ManualClock::new(MS);
    let out = lp.tick(&clock, MS);
    assert_eq!(out.driven().count(), 4, "RL still driven");
    assert_eq!(lp.params().generation, 1, "the running parameters stay");
    assert_eq!(
        handover.collect_retired(),
        1,
        "sent back to be dropped off the loop"
    );
    let mut refused = None;
    while let Ok(e) = consumer.rt_events.pop() {
        if e.kind == leg_loop::telemetry::EventKind::ConfigRefused {
            refused = Some(e);
        }
    }
    let e = refused.expect("a refusal event");
    assert!(e.message.as_str().contains("driven legs"), "{e:?}");
}
