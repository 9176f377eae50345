//! No single bad sample drives the leg, by property: the real tick against the emulated leg
//! (its plant holds the true state), with one glitched state, or a short burst of them, in
//! any supervisor state. For every command the torque it implies at the *true* state is
//! checked: within the PD bound outside Run (plus what one period of motion and the sensor
//! noise can add), never beyond the running peak of the same run without the glitch in Run,
//! and a single glitch trips nothing.

use a1_proto::{LowCmd, LowState, Robot};
use adaptive::reference::{HarmonicReference, PathReference};
use adaptive::{Controller, ControllerConfig, Mode};
use leg_dynamics::{Leg, LegModel, Vec3};
use leg_loop::supervisor::{OperatorRequest, SupervisorParams};
use leg_loop::{
    Clock, ControlLoop, FaultScope, LegParams, LinkCounters, LoopParams, ManualClock, RobotLink,
    SupervisorState,
};
use leg_plant::PlantLink;
use proptest::prelude::*;

const MS: u64 = 1_000_000;

/// What a glitch does to one sample of FR's joint `joint`.
#[derive(Debug, Clone, Copy)]
enum Glitch {
    Position(f64),
    Velocity(f64),
    Torque(f64),
    Temperature(i8),
    NotFinite,
    /// The robot's tick leaps ahead by this many ms.
    Tick(u32),
    /// Not a glitch: the state is lost (the twin every glitch is compared with).
    Lost,
}

/// The plant link with a glitch on the states it answers with, and the torque each command
/// implies at the true state the plant is in when it takes the command.
struct GlitchLink {
    inner: PlantLink,
    /// Answers received so far (the index of the next one).
    answers: u32,
    glitch_at: u32,
    burst: u32,
    joint: usize,
    glitch: Glitch,
    leg: Leg,
    implied: [f64; 3],
}

impl GlitchLink {
    fn corrupt(&self, s: &mut LowState) {
        let m = &mut s.motor_state[self.leg.motors()[self.joint]];
        match self.glitch {
            Glitch::Position(d) => m.q += d as f32,
            Glitch::Velocity(d) => m.dq += d as f32,
            Glitch::Torque(d) => m.tau_est += d as f32,
            Glitch::Temperature(d) => m.temperature = m.temperature.saturating_add(d),
            Glitch::NotFinite => m.dq = f32::NAN,
            Glitch::Tick(d) => s.tick = s.tick.wrapping_add(d),
            Glitch::Lost => {}
        }
    }
}

impl RobotLink for GlitchLink {
    fn recv_latest(&mut self) -> Option<LowState> {
        let mut s = self.inner.recv_latest()?;
        let k = self.answers;
        self.answers += 1;
        if k >= self.glitch_at && k < self.glitch_at + self.burst {
            if matches!(self.glitch, Glitch::Lost) {
                return None;
            }
            self.corrupt(&mut s);
        }
        Some(s)
    }

    fn send(&mut self, cmd: &LowCmd) -> bool {
        let (q, dq) = self.inner.robot().plant().true_state();
        for (j, &m) in self.leg.motors().iter().enumerate() {
            let c = cmd.motor_cmd[m];
            let kp_term = if c.kp == 0.0 {
                0.0
            } else {
                f64::from(c.kp) * (f64::from(c.q) - q[j])
            };
            self.implied[j] =
                f64::from(c.tau) + kp_term + f64::from(c.kd) * (f64::from(c.dq) - dq[j]);
        }
        self.inner.send(cmd)
    }

    fn counters(&self) -> LinkCounters {
        self.inner.counters()
    }
}

fn leg_params(leg: Leg) -> LegParams {
    LegParams {
        leg,
        mode: Mode::Proposed,
        torque_limit: [33.5; 3],
        supervisor: SupervisorParams {
            ramp_min_ticks: 300,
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

/// What one run showed.
#[derive(Debug, Default)]
struct Run {
    /// Largest |implied torque| at the true state of a PD command (outside Run) and of a
    /// Run command, N m.
    pd_peak: f64,
    run_peak: f64,
    /// The torque commanded on each Run tick (tick, torque).
    run_torques: Vec<(u64, [f64; 3])>,
    states: Vec<SupervisorState>,
    tripped: bool,
}

/// Runs `ticks` ticks from power-on of `leg` (the only one driven) with the glitch, an e-stop
/// at `estop_at` (a tick) if given.
fn run(
    leg: Leg,
    glitch: Option<(u32, u32, usize, Glitch)>,
    estop_at: Option<u64>,
    ticks: u64,
) -> Run {
    let q0 = Vec3::new(0.0, 0.8, -1.5);
    let robot = leg_plant::EmulatedRobot::new(
        &leg_plant::Truth::a1_2022(),
        &[leg],
        Robot::A1,
        q0,
        1,
        std::time::Duration::from_millis(1),
    )
    .expect("the emulated leg");
    let (glitch_at, burst, joint, glitch) = glitch.unwrap_or((u32::MAX, 0, 0, Glitch::NotFinite));
    let link = GlitchLink {
        inner: PlantLink::new(robot, Robot::A1),
        answers: 0,
        glitch_at,
        burst,
        joint,
        glitch,
        leg,
        implied: [0.0; 3],
    };
    let params = LoopParams {
        generation: 1,
        period_ns: MS,
        robot: Robot::A1,
        other_motors: a1_proto::MotorCmd::init(),
        fault_scope: FaultScope::Robot,
        legs: std::array::from_fn(|i| (i == leg.index()).then(|| leg_params(leg))),
    };
    let mut config = ControllerConfig::tuned();
    config.mode = Mode::Proposed;
    config.reference = HarmonicReference::paper();
    let controller =
        Box::new(Controller::new(&config, &LegModel::a1_nominal(leg)).expect("controller"));
    let mut controllers = [None, None, None, None];
    controllers[leg.index()] = Some(controller);
    let mut lp = ControlLoop::new(link, params, controllers).expect("loop");
    let mut clock = ManualClock::new(0);
    let mut out = Run::default();
    for k in 0..ticks {
        if Some(k) == estop_at {
            lp.shared().request(OperatorRequest::Estop);
        }
        clock.advance(MS);
        let sample = *lp.tick(&clock, clock.now_ns()).sample();
        let worst = lp.link().implied.iter().fold(0.0f64, |a, t| a.max(t.abs()));
        if sample.state == SupervisorState::Run {
            out.run_peak = out.run_peak.max(worst);
            out.run_torques.push((k, sample.tau_cmd));
        } else {
            out.pd_peak = out.pd_peak.max(worst);
        }
        out.tripped |= sample.state == SupervisorState::Fault && estop_at.is_none_or(|e| k < e);
        if out.states.last() != Some(&sample.state) {
            out.states.push(sample.state);
        }
    }
    out
}

fn glitch() -> impl Strategy<Value = Glitch> {
    prop_oneof![
        (0.2f64..3.0, any::<bool>()).prop_map(|(d, neg)| Glitch::Position(if neg {
            -d
        } else {
            d
        })),
        (12.0f64..200.0, any::<bool>()).prop_map(|(d, neg)| Glitch::Velocity(if neg {
            -d
        } else {
            d
        })),
        (60.0f64..500.0).prop_map(Glitch::Torque),
        (10i8..100).prop_map(Glitch::Temperature),
        Just(Glitch::NotFinite),
        (200u32..1_000_000).prop_map(Glitch::Tick),
    ]
}

/// The PD bound at the true state: the configured limit, plus what one period of motion
/// (the measurement is a tick old) and the sensor noise add through the gains.
fn pd_bound() -> f64 {
    let p = leg_params(Leg::FR).supervisor;
    p.pd_torque_limit + 0.5
}

/// Cases per property: 1000 in the test suite, `PROPTEST_CASES` for more by hand.
fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000)
}

/// The run of `leg` without a glitch (the same for every case: the emulated leg is
/// deterministic).
fn clean_run(leg: Leg) -> &'static Run {
    static CLEAN: [std::sync::OnceLock<Run>; 4] = [const { std::sync::OnceLock::new() }; 4];
    CLEAN[leg.index()].get_or_init(|| run(leg, None, None, TICKS))
}

fn any_leg() -> impl Strategy<Value = Leg> {
    (0usize..4).prop_map(|i| Leg::ALL[i])
}

const TICKS: u64 = 1600;

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), ..ProptestConfig::default() })]

    /// One glitched sample, or a burst shorter than the fault time, at any time from the
    /// first states through the ramp into Run: no trip, no PD command beyond the bound at the
    /// true state, and in Run the very torques of the same run with those states lost (an
    /// implausible state is used as no state at all; a single lost state is what the loop
    /// rides through all the time); a single glitch, or a leaping tick, within the running
    /// peak without it.
    #[test]
    fn a_glitch_in_any_state_drives_nothing_and_trips_nothing(
        leg in any_leg(),
        at in 0u32..1500,
        burst in prop_oneof![Just(1u32), 2u32..15],
        joint in 0usize..3,
        g in glitch(),
    ) {
        // From the very first state on for a whole start window, a glitch is all the loop
        // has ever seen of the leg: it starts from it, and trips when the true states come
        // (safe, tested by `a_glitch_that_fills_the_start_window_trips_in_the_ramp`).
        let start_states = leg_params(leg).supervisor.start_states;
        prop_assume!(!(at == 0 && burst >= start_states));
        let clean = clean_run(leg);
        prop_assert!(clean.states.contains(&SupervisorState::Run), "{:?}", clean.states);
        let glitched = run(leg, Some((at, burst, joint, g)), None, TICKS);
        prop_assert!(!glitched.tripped, "{leg:?} {g:?} x{burst} at {at} tripped: {:?}", glitched.states);
        prop_assert!(glitched.pd_peak <= pd_bound(), "{g:?} at {at}: PD {} N m", glitched.pd_peak);
        // A leaping tick leaves the motor data true: ten that agree are believed (a reset
        // clock), so the loop may use more of them than the lost twin has. A glitched very
        // first state has nothing to be judged against: it is the reference until the true
        // states that follow agree for long enough (safe, but later than the twin).
        if !matches!(g, Glitch::Tick(_)) && at > 0 {
            let lost = run(leg, Some((at, burst, joint, Glitch::Lost)), None, TICKS);
            prop_assert!(
                glitched.run_torques == lost.run_torques,
                "{leg:?} {g:?} x{burst} at {at}: Run torques differ from the same states lost"
            );
        }
        if burst == 1 || matches!(g, Glitch::Tick(_)) {
            prop_assert!(
                glitched.run_peak <= clean.run_peak * 1.05 + 0.5,
                "{g:?} at {at}: Run {} N m, {} without the glitch",
                glitched.run_peak,
                clean.run_peak
            );
        }
    }

    /// In Fault (damping after an e-stop), a glitch cannot make a damping command drive the
    /// leg: every command implies no more than the bound at the true state.
    #[test]
    fn a_glitch_while_damping_drives_nothing(
        leg in any_leg(),
        after in 1u32..200,
        burst in prop_oneof![Just(1u32), 2u32..15],
        joint in 0usize..3,
        g in glitch(),
    ) {
        let estop = 1300u64;
        let glitched = run(leg, Some((estop as u32 + after, burst, joint, g)), Some(estop), estop + 300);
        prop_assert!(glitched.pd_peak <= pd_bound(), "{g:?}: PD {} N m", glitched.pd_peak);
    }
}

/// A glitch that lasts (the calf reads 0.8 rad off from then on) trips within the fault
/// time and damps; the leg is never driven toward the wrong reading.
#[test]
fn a_lasting_glitch_in_run_trips_within_the_fault_time() {
    let fault_ticks = leg_params(Leg::FR).supervisor.implausible_fault_ns / MS;
    let r = run(
        Leg::FR,
        Some((1400, 10_000, 2, Glitch::Position(0.8))),
        None,
        1400 + fault_ticks + 5,
    );
    assert!(r.tripped, "{:?}", r.states);
    assert_eq!(r.states.last(), Some(&SupervisorState::Fault));
    assert!(r.pd_peak <= pd_bound(), "{}", r.pd_peak);
}

/// A glitch from the very first state on for a whole start window (the hip reads 10 deg C
/// hotter) is all the loop has seen of the leg: it starts from it; when the true states come,
/// they are implausible against it and the leg, now driven, trips: never driven from them.
#[test]
fn a_glitch_that_fills_the_start_window_trips_in_the_ramp() {
    let start_states = leg_params(Leg::FR).supervisor.start_states;
    let r = run(
        Leg::FR,
        Some((0, start_states, 0, Glitch::Temperature(10))),
        None,
        400,
    );
    assert!(r.tripped, "{:?}", r.states);
    assert_eq!(
        r.states,
        [
            SupervisorState::Connecting,
            SupervisorState::Ramp,
            SupervisorState::Fault
        ]
    );
    assert!(r.pd_peak <= pd_bound(), "{}", r.pd_peak);
}
