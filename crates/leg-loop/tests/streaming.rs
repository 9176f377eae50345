//! Streamed setpoints at the tick, against the in-process plant of the whole robot on a
//! manual clock (deterministic): a twelve-joint stream at 50 and 500 Hz tracks like the same
//! path from the configuration with no ramp and no controller restart after its first point;
//! the recorded desired path is the generator run again on the recorded points; a stream
//! that stops holds, then holds or damps after its timeout; a jump ramps; points from a
//! source that does not drive are refused; switching between the file and a stream.

// Joint loops compare several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use a1_proto::{MotorCmd, Robot};
use adaptive::reference::{HarmonicReference, PathReference};
use adaptive::{Controller, ControllerConfig, Mode};
use leg_dynamics::{Leg, LegModel};
use leg_loop::names::{PathSource, SetpointRefusal, StreamTimeout};
use leg_loop::shared::LoopCounts;
use leg_loop::stream::{
    JointState3, ROBOT_JOINTS, SetpointRecord, SetpointSample, SetpointSender, StreamGenerator,
    StreamParams, setpoint_channel,
};
use leg_loop::supervisor::SupervisorParams;
use leg_loop::telemetry::{Sample, TelemetryConsumer};
use leg_loop::{
    Clock, ControlLoop, FaultReason, FaultScope, Handover, HandoverSender, LegParams, LoopParams,
    ManualClock, PerLeg, SupervisorState, handover_channel,
};
use leg_plant::PlantLink;

const MS: u64 = 1_000_000;

/// The path streamed and configured: the default configuration's harmonic.
fn path() -> HarmonicReference {
    let mut h = HarmonicReference::paper();
    h.offset[2] = -1.7;
    h
}

fn leg_params(leg: Leg, source: PathSource, stream: StreamParams) -> LegParams {
    LegParams {
        leg,
        mode: Mode::Proposed,
        torque_limit: [33.5; 3],
        supervisor: SupervisorParams {
            ramp_min_ticks: 200,
            ramp_max_velocity: 1.0,
            state_timeout_ns: 50 * MS,
            frozen_timeout_ns: 100 * MS,
            ..SupervisorParams::default()
        },
        trajectory: PathReference::Harmonic(path()),
        fade_in_s: 0.2,
        omega: 8.0,
        switch_ticks: 200,
        switch_max_step: 0.05,
        estimation: Default::default(),
        source,
        stream,
    }
}

fn params(source: PathSource, stream: StreamParams) -> LoopParams {
    LoopParams {
        generation: 1,
        period_ns: MS,
        robot: Robot::A1,
        other_motors: MotorCmd::init(),
        fault_scope: FaultScope::Leg,
        legs: Leg::ALL.map(|l| Some(leg_params(l, source, stream))),
    }
}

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

/// The whole robot on the plant (realistic sensors), a stream into the loop, telemetry out.
struct Rig {
    lp: ControlLoop<PlantLink>,
    clock: ManualClock,
    stream: SetpointSender,
    other: SetpointSender,
    telemetry: TelemetryConsumer,
    handover: HandoverSender,
    samples: Vec<Sample>,
    records: Vec<SetpointRecord>,
}

impl Rig {
    fn new(source: PathSource, stream: StreamParams) -> Rig {
        let p = params(source, stream);
        let start = path().at(0.0).q;
        let robot = leg_plant::EmulatedRobot::new(
            &leg_plant::Truth::a1_2022(),
            &Leg::ALL,
            Robot::A1,
            start,
            7,
            std::time::Duration::from_millis(1),
        )
        .expect("robot");
        let (tx, rx) = setpoint_channel();
        let (other, other_rx) = setpoint_channel();
        let (telemetry_tx, telemetry, _events) = leg_loop::telemetry::channel(1 << 16, 256);
        let (handover, handover_rx) = handover_channel();
        let lp = ControlLoop::new(PlantLink::new(robot, Robot::A1), p.clone(), controllers(&p))
            .expect("loop")
            .with_setpoints(rx)
            .with_setpoints(other_rx)
            .with_telemetry(telemetry_tx)
            .with_handover(handover_rx);
        Rig {
            lp,
            clock: ManualClock::new(0),
            stream: tx,
            other,
            telemetry,
            handover,
            samples: Vec::new(),
            records: Vec::new(),
        }
    }

    fn tick(&mut self) {
        self.clock.advance(MS);
        let now = self.clock.now_ns();
        self.lp.tick(&self.clock, now);
        while let Ok(s) = self.telemetry.samples.pop() {
            self.samples.push(s);
        }
        while let Ok(r) = self.telemetry.setpoints.pop() {
            self.records.push(r);
        }
    }

    fn run_until(&mut self, state: SupervisorState) {
        for _ in 0..5000 {
            self.tick();
            if self.states() == [state; 4] {
                return;
            }
        }
        panic!("never reached {state:?}: {:?}", self.states());
    }

    fn states(&self) -> [SupervisorState; 4] {
        Leg::ALL.map(|l| self.lp.leg_supervisor(l).expect("driven").state())
    }

    fn now(&self) -> u64 {
        self.clock.now_ns()
    }

    fn counts(&self) -> LoopCounts {
        self.lp.status_counts()
    }

    /// Streams the path from `t0` (s of the path) for `seconds` at `hz`, a point every
    /// period, each leg the same path; returns the tick at which the first point went in.
    fn stream_path(&mut self, hz: u64, t0: f64, seconds: f64) {
        let every = 1000 / hz;
        let ticks = (seconds * 1000.0) as u64;
        for k in 0..ticks {
            if k % every == 0 {
                let s = sample(PathSource::Local, self.now(), path_at(t0 + k as f64 * 1e-3));
                assert!(self.stream.offer(s));
            }
            self.tick();
        }
    }

    /// RMS of |q - q_d| over every joint of every leg in the ticks `from..`.
    fn rms_error(&self, from: u64) -> f64 {
        let (mut sum, mut n) = (0.0, 0);
        for s in self.samples.iter().filter(|s| s.tick >= from) {
            for j in 0..3 {
                sum += (s.q[j] - s.q_d[j]).powi(2);
                n += 1;
            }
        }
        (sum / n as f64).sqrt()
    }
}

/// The path as a planner would stream it: started softly, as the file's path is (its
/// fade-in), then the same.
fn path_at(t: f64) -> [f64; 3] {
    let q = path().faded_in(t, 0.2).q;
    [q[0], q[1], q[2]]
}

/// Every leg at `q`.
fn sample(source: PathSource, arrival_ns: u64, q: [f64; 3]) -> SetpointSample {
    let mut all = [0.0; ROBOT_JOINTS];
    for leg in 0..4 {
        all[3 * leg..3 * leg + 3].copy_from_slice(&q);
    }
    SetpointSample {
        source,
        arrival_ns,
        after_ns: 0,
        legs: [true; 4],
        q: all,
        dq: None,
        ddq: None,
    }
}

/// The same path from the file: RMS over the window the stream is measured in.
fn file_rms() -> f64 {
    let mut rig = Rig::new(PathSource::File, StreamParams::default());
    rig.run_until(SupervisorState::Run);
    let from = rig.lp.ticks() + 2000;
    for _ in 0..6000 {
        rig.tick();
    }
    rig.rms_error(from)
}

fn stream_run(hz: u64) -> (Rig, f64, u64) {
    let stream = StreamParams {
        delay_ns: (1000 / hz) * MS,
        ..StreamParams::default()
    };
    let mut rig = Rig::new(PathSource::Local, stream);
    rig.run_until(SupervisorState::Run);
    let first = rig.lp.ticks();
    let restarts = rig.counts().controller_restarts;
    rig.stream_path(hz, 0.0, 6.0);
    assert!(
        rig.samples
            .iter()
            .filter(|s| s.tick >= first)
            .all(|s| s.state == SupervisorState::Run && s.source == PathSource::Local),
        "Run throughout on the stream"
    );
    let c = rig.counts();
    assert_eq!(c.controller_restarts, restarts, "no filter restart");
    assert_eq!(c.setpoint_jumps, 0);
    assert_eq!(c.setpoints_taken, 4 * 6 * hz);
    let rms = rig.rms_error(first + 2000);
    (rig, rms, first)
}

#[test]
fn a_twelve_joint_stream_at_50_and_500_hz_tracks_like_the_file_with_no_ramp_after_its_first_point()
{
    let file = file_rms();
    for hz in [50, 500] {
        let (_, rms, _) = stream_run(hz);
        eprintln!("RMS |q - q_d|: file {file:.2e} rad, {hz} Hz stream {rms:.2e} rad");
        assert!(
            rms <= 1.5 * file,
            "{hz} Hz: {rms:e} against the file's {file:e}"
        );
    }
}

#[test]
fn the_recorded_desired_path_is_the_generator_run_again_on_the_recorded_points() {
    let (rig, _, first) = stream_run(50);
    let params = leg_params(
        Leg::FR,
        PathSource::Local,
        StreamParams {
            delay_ns: 20 * MS,
            ..StreamParams::default()
        },
    )
    .stream;
    let fr = |s: &&Sample| s.leg == Leg::FR;
    let mut samples = rig
        .samples
        .iter()
        .filter(fr)
        .filter(|s| s.tick + 1 >= first);
    // The generator started at Run's first tick on the measured state; it held since.
    let start = rig
        .samples
        .iter()
        .filter(fr)
        .find(|s| s.state == SupervisorState::Run)
        .expect("a Run tick");
    let mut g = StreamGenerator::default();
    g.restart(
        JointState3 {
            q: start.q,
            dq: start.dq_est,
            ddq: [0.0; 3],
        },
        start.time_ns,
        &params,
    );
    for s in rig
        .samples
        .iter()
        .filter(fr)
        .filter(|s| s.tick > start.tick && s.tick < first)
    {
        g.step(s.time_ns, &params);
    }
    let mut compared = 0;
    let mut records = rig.records.iter().filter(|r| r.leg == Leg::FR).peekable();
    for s in samples.by_ref().filter(|s| s.tick >= first) {
        while let Some(r) = records.next_if(|r| r.tick == s.tick) {
            let point = leg_loop::stream::StreamPoint {
                due_ns: r.due_ns,
                q: r.q,
                dq: r.dq,
                ddq: r.ddq,
                ..Default::default()
            };
            g.offer(point, r.arrival_ns, s.time_ns, &params, [0.0; 3]);
        }
        let d = g.step(s.time_ns, &params);
        assert_eq!(d.q, s.q_d, "tick {}", s.tick);
        assert_eq!(d.dq, s.dq_d, "tick {}", s.tick);
        assert_eq!(g.target(), s.q_r, "tick {}", s.tick);
        compared += 1;
    }
    assert!(compared >= 5999, "{compared} ticks compared");
    assert_eq!(
        rig.records.len(),
        4 * 300,
        "every point of every leg recorded"
    );
    assert!(rig.records.iter().all(|r| r.latency_ns == MS && !r.jump));
}

#[test]
fn a_stream_that_stops_holds_its_last_point_then_holds_or_damps_after_its_timeout() {
    for on_timeout in [StreamTimeout::Hold, StreamTimeout::Damp] {
        let stream = StreamParams {
            on_timeout,
            timeout_ns: 300 * MS,
            ..StreamParams::default()
        };
        let mut rig = Rig::new(PathSource::Local, stream);
        rig.run_until(SupervisorState::Run);
        rig.stream_path(50, 0.0, 1.0);
        let last = rig.records.last().expect("points taken").q;
        let stopped = rig.lp.ticks();
        for _ in 0..600 {
            rig.tick();
        }
        let fr: Vec<&Sample> = rig.samples.iter().filter(|s| s.leg == Leg::FR).collect();
        // Brought to rest at the last point within the bounds, well before the timeout.
        let rest = fr.iter().find(|s| s.tick == stopped + 250).unwrap();
        for j in 0..3 {
            assert!(
                (rest.q_d[j] - last[j]).abs() < 1e-3,
                "{:?} {last:?}",
                rest.q_d
            );
            assert!(rest.dq_d[j].abs() < 0.02, "{:?}", rest.dq_d);
        }
        assert!(
            fr.iter()
                .filter(|s| s.tick >= stopped)
                .all(|s| s.dq_d.iter().all(|v| v.abs() <= stream.max_velocity)),
        );
        // The last point came 20 ms before the stop: the timeout runs from it.
        let before = fr.iter().find(|s| s.tick == stopped + 270).unwrap();
        assert_eq!(before.state, SupervisorState::Run);
        let after = fr.last().unwrap();
        assert_eq!(
            rig.counts().setpoint_timeouts,
            4,
            "each leg's silence counted once"
        );
        match on_timeout {
            StreamTimeout::Hold => {
                assert_eq!(after.state, SupervisorState::Run);
                for j in 0..3 {
                    assert!((after.q_d[j] - last[j]).abs() < 1e-6, "still holding");
                }
            }
            StreamTimeout::Damp => {
                assert_eq!(after.state, SupervisorState::Fault);
                assert_eq!(after.fault, FaultReason::SetpointTimeout);
                assert!(after.kd_cmd.iter().all(|&k| k > 0.0) && after.kp_cmd == [0.0; 3]);
            }
        }
    }
}

#[test]
fn a_jump_ramps_to_the_new_point_and_points_of_another_source_are_refused() {
    let mut rig = Rig::new(PathSource::Local, StreamParams::default());
    rig.run_until(SupervisorState::Run);
    rig.stream_path(50, 0.0, 0.5);
    let restarts = rig.counts().controller_restarts;
    // 0.3 rad away on the thigh: beyond the continuity bounds.
    let mut far = path_at(0.5);
    far[1] += 0.3;
    let s = sample(PathSource::Local, rig.now(), far);
    assert!(rig.stream.offer(s));
    // The same from ROS 2, which does not drive: refused, counted per leg.
    assert!(
        rig.other
            .offer(sample(PathSource::Ros2, rig.now(), path_at(0.0)))
    );
    rig.tick();
    assert_eq!(rig.states(), [SupervisorState::Ramp; 4]);
    let c = rig.counts();
    assert_eq!(c.setpoint_jumps, 4);
    assert_eq!(
        c.setpoint_refusals[SetpointRefusal::NotTheSource as usize],
        4
    );
    assert!(rig.records.last().unwrap().jump);
    rig.run_until(SupervisorState::Run);
    for _ in 0..1500 {
        rig.tick();
    }
    let end = rig.samples.iter().rev().find(|s| s.leg == Leg::FR).unwrap();
    for j in 0..3 {
        assert!((end.q_d[j] - far[j]).abs() < 1e-6, "holds the jumped point");
        assert!((end.q[j] - far[j]).abs() < 0.01, "{:?} {far:?}", end.q);
    }
    assert_eq!(
        rig.counts().controller_restarts,
        restarts + 4,
        "restarted once per leg"
    );
}

#[test]
fn a_switch_to_a_stream_continues_the_path_and_back_to_the_file_ramps() {
    let mut rig = Rig::new(PathSource::File, StreamParams::default());
    rig.run_until(SupervisorState::Run);
    for _ in 0..1000 {
        rig.tick();
    }
    let restarts = rig.counts().controller_restarts;
    let switch = |rig: &mut Rig, source| {
        let mut p = rig.lp.params().clone();
        p.generation += 1;
        for l in p.legs.iter_mut().flatten() {
            l.source = source;
        }
        let h = Box::new(Handover {
            params: p,
            controllers: Default::default(),
            pushed_at_tick: rig.lp.ticks(),
        });
        assert!(rig.handover.tx.push(h).is_ok());
        rig.tick();
        rig.handover.collect_retired();
    };
    switch(&mut rig, PathSource::Local);
    let at = rig.lp.ticks();
    for _ in 0..500 {
        rig.tick();
    }
    let fr: Vec<&Sample> = rig
        .samples
        .iter()
        .filter(|s| s.leg == Leg::FR && s.tick + 2 >= at)
        .collect();
    assert!(fr.iter().all(|s| s.state == SupervisorState::Run));
    assert_eq!(rig.counts().controller_restarts, restarts, "no restart");
    // The desired path continues across the switch: no step, then comes to rest.
    for w in fr.windows(2) {
        for j in 0..3 {
            assert!(
                (w[1].q_d[j] - w[0].q_d[j]).abs() < 0.01,
                "tick {}",
                w[1].tick
            );
        }
    }
    assert!(fr.last().unwrap().dq_d.iter().all(|v| v.abs() < 1e-3));
    switch(&mut rig, PathSource::File);
    assert_eq!(
        rig.states(),
        [SupervisorState::Ramp; 4],
        "the file path ramps"
    );
}
