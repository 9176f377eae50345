//! The last-gasp watchdog: a plain thread (neither the RT thread nor the control plane) that
//! watches the loop's heartbeat. When the loop stops ticking before it finished (a stall
//! longer than `realtime.watchdog_ms`, or the RT thread's end without `finished`, e.g. a
//! panic) it silences the loop's link, commands the robot on a socket of its own (damping for
//! `stopping.damping_s`, then `stopping.stop_commands` stop commands, paced at the loop
//! period). Only then, the leg's commands sent, it writes a `last_gasp` event and asks the
//! recorder to finish the file (drain the rings, write the summary and footer), waiting for
//! it at most [`RECORDING_FINISH_TIMEOUT`]; it logs whether the recording was finished and
//! ends the process with [`EXIT_LOOP_DEAD`] so systemd restarts it.
//!
//! A stalled loop cannot be trusted to stop the leg: the robot keeps applying the last
//! command it received, torque included. The watchdog never fires before the first tick
//! (start-up) nor after the loop finished (the orderly stop sends its own damping and stop
//! commands).

use crate::recorder::{FinishHandle, FinishOutcome};
use a1_proto::udp::PcEndpoint;
use a1_proto::{LowCmd, MotorCmd, NUM_LEG_MOTORS, Robot};
use leg_loop::limits::damping_gain;
use leg_loop::supervisor::SupervisorParams;
use leg_loop::telemetry::{Event, EventKind, EventSender, JOINTS};
use leg_loop::{Clock, LoopParams, LoopShared, StatusReader};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

/// Exit status after the last gasp (EX_SOFTWARE): not 0, so `Restart=on-failure` applies.
pub const EXIT_LOOP_DEAD: i32 = 70;

/// The longest the last gasp waits for the recorder to finish the file, after the leg's
/// commands went out. Past it the daemon exits with the file unfinished (the samples in
/// closed chunks stay readable by a reader that tolerates a missing summary).
pub const RECORDING_FINISH_TIMEOUT: Duration = Duration::from_secs(1);

/// What the last gasp sends: the loop's robot, leg and period, and its stopping settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    pub robot: Robot,
    /// The driven legs' motor slots.
    pub driven: [bool; NUM_LEG_MOTORS],
    pub period_ns: u64,
    /// `stopping.damping_kd`.
    pub damping_kd: [f64; JOINTS],
    /// Damping commands before the stop commands (`stopping.damping_s` / period).
    pub damping_commands: u32,
    /// `stopping.stop_commands`.
    pub stop_commands: u32,
    /// `ramp.torque_limit`: what a damping command may imply on a motor.
    pub pd_torque_limit: f64,
}

impl Plan {
    /// The driven motor slots, in slot order.
    pub fn motors(&self) -> impl Iterator<Item = usize> + '_ {
        (0..NUM_LEG_MOTORS).filter(|&m| self.driven[m])
    }

    pub fn of(params: &LoopParams) -> Plan {
        // Stopping and the ramp's torque bound are robot-wide: every leg has the same.
        let s = params
            .first()
            .map_or_else(SupervisorParams::default, |l| l.supervisor);
        Plan {
            robot: params.robot,
            driven: params.driven_motors(),
            period_ns: params.period_ns,
            damping_kd: s.damping_kd,
            damping_commands: s.stop_damping_ticks,
            stop_commands: s.stop_command_ticks,
            pd_torque_limit: s.pd_torque_limit,
        }
    }
}

/// The plan of the configuration last handed to the loop (a reload may change the stopping
/// settings). Locked only for a copy.
#[derive(Debug)]
pub struct PlanSlot(Mutex<Plan>);

impl PlanSlot {
    pub fn new(plan: Plan) -> PlanSlot {
        PlanSlot(Mutex::new(plan))
    }

    pub fn set(&self, plan: Plan) {
        *self.0.lock().unwrap_or_else(PoisonError::into_inner) = plan;
    }

    pub fn get(&self) -> Plan {
        *self.0.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// Sets its flag when dropped: the RT thread holds one, so its end is seen whether it returned
/// or unwound from a panic.
#[derive(Debug)]
pub struct EndFlag(pub Arc<AtomicBool>);

impl Drop for EndFlag {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// What the detector makes of one look at the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Ticking, or not started yet.
    Alive,
    /// The loop ended normally: nothing to do.
    Finished,
    /// No heartbeat change for `silent_ns` (at least the timeout).
    Stalled { heartbeat: u64, silent_ns: u64 },
    /// The RT thread ended without the loop finishing (it panicked).
    Died { heartbeat: u64 },
}

/// One look at the loop, in the order it must be read (see [`Detector::judge`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Look {
    pub heartbeat: u64,
    pub thread_ended: bool,
    pub finished: bool,
}

impl Look {
    /// Reads the thread's end before `finished`: the RT thread sets `finished` before it ends,
    /// so an ended thread is never taken for a dead one because `finished` was read first.
    pub fn take(shared: &LoopShared, thread_ended: &AtomicBool) -> Look {
        let ended = thread_ended.load(Ordering::Acquire);
        Look {
            heartbeat: shared.heartbeat(),
            thread_ended: ended,
            finished: shared.finished(),
        }
    }
}

/// Decides from successive looks whether the loop is dead. Pure: times are passed in.
#[derive(Debug, Clone)]
pub struct Detector {
    timeout_ns: u64,
    last_heartbeat: u64,
    /// When the heartbeat last changed; `None` before the first tick.
    changed_at_ns: Option<u64>,
}

impl Detector {
    pub fn new(timeout_ns: u64) -> Detector {
        Detector {
            timeout_ns,
            last_heartbeat: 0,
            changed_at_ns: None,
        }
    }

    pub fn judge(&mut self, look: Look, now_ns: u64) -> Verdict {
        if look.finished {
            return Verdict::Finished;
        }
        if look.thread_ended {
            return Verdict::Died {
                heartbeat: look.heartbeat,
            };
        }
        if look.heartbeat != self.last_heartbeat {
            self.last_heartbeat = look.heartbeat;
            self.changed_at_ns = Some(now_ns);
            return Verdict::Alive;
        }
        // Start-up (no tick yet: set-up, mlockall) is not a stall.
        let Some(changed_at) = self.changed_at_ns else {
            return Verdict::Alive;
        };
        let silent_ns = now_ns.saturating_sub(changed_at);
        if silent_ns >= self.timeout_ns {
            Verdict::Stalled {
                heartbeat: look.heartbeat,
                silent_ns,
            }
        } else {
            Verdict::Alive
        }
    }
}

/// A damping command as the loop sends it in Fault and Stopping: every driven leg's motors
/// damp passively (kp 0, dq_des 0), with `kd` lowered for a joint whose speed `dq` (by motor
/// slot, when known) would brake beyond the limit; the other motors as the loop leaves them.
pub fn damping_command(plan: &Plan, dq: Option<[f64; NUM_LEG_MOTORS]>) -> LowCmd {
    let mut cmd = LowCmd::init(plan.robot);
    for slot in plan.motors() {
        let kd = plan.damping_kd[slot % JOINTS];
        let kd = match dq {
            Some(dq) => damping_gain(kd, dq[slot], plan.pd_torque_limit),
            None => kd,
        };
        cmd.motor_cmd[slot] = MotorCmd::damping(kd as f32);
    }
    cmd
}

/// The driven legs' last measured speeds, by motor slot (0 elsewhere).
fn last_speeds(status: &leg_loop::LoopStatus) -> [f64; NUM_LEG_MOTORS] {
    let mut dq = [0.0; NUM_LEG_MOTORS];
    for l in status.driven() {
        for (j, m) in l.sample.leg.motors().into_iter().enumerate() {
            dq[m] = l.sample.dq[j];
        }
    }
    dq
}

/// Stop commands sent once more just before the exit, after the recording was dealt with: a
/// loop that stalled inside its send (past the silencer's check) and resumed during that time
/// must not leave the robot on its command.
pub const FINAL_STOP_COMMANDS: u32 = 3;

/// Mode 0 on all 20 motors.
pub fn stop_command(robot: Robot) -> LowCmd {
    let mut cmd = LowCmd::init(robot);
    cmd.set_all(MotorCmd::stop());
    cmd
}

/// What the last gasp sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Report {
    pub damping_sent: u32,
    pub stops_sent: u32,
    pub send_errors: u32,
    /// States that came back on the watchdog's socket (each bounds the next damping command).
    pub states_received: u32,
    /// Clock time of the first and the last command.
    pub first_ns: u64,
    pub last_ns: u64,
}

/// Sends the damping commands, then the stop commands, one per period on absolute deadlines.
/// `dq` is the leg's last known speed; states the robot sends back to this socket replace it.
pub fn send_last_gasp<C: Clock>(
    endpoint: &mut PcEndpoint,
    plan: &Plan,
    mut dq: Option<[f64; NUM_LEG_MOTORS]>,
    clock: &mut C,
) -> Report {
    let mut report = Report {
        first_ns: clock.now_ns(),
        ..Report::default()
    };
    let period = plan.period_ns.max(1);
    let mut deadline = report.first_ns;
    let total = u64::from(plan.damping_commands) + u64::from(plan.stop_commands);
    for i in 0..total {
        clock.sleep_until_ns(deadline);
        let damping = i < u64::from(plan.damping_commands);
        let cmd = if damping {
            if let Some(s) = endpoint.recv_latest() {
                report.states_received += 1;
                let measured: [f64; NUM_LEG_MOTORS] =
                    std::array::from_fn(|m| f64::from(s.motor_state[m].dq));
                if measured.iter().all(|v| v.is_finite()) {
                    dq = Some(measured);
                }
            }
            damping_command(plan, dq)
        } else {
            stop_command(plan.robot)
        };
        match endpoint.send(&cmd) {
            Ok(_) if damping => report.damping_sent += 1,
            Ok(_) => report.stops_sent += 1,
            Err(_) => report.send_errors += 1,
        }
        report.last_ns = clock.now_ns();
        deadline += period;
    }
    report
}

/// Why the watchdog fired, and what it sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fired {
    pub verdict: Verdict,
    pub detected_ns: u64,
    pub report: Report,
}

/// Everything the watchdog needs; built on the main thread before the loop starts, so the
/// last gasp itself opens nothing.
pub struct Watchdog {
    pub shared: Arc<LoopShared>,
    /// Set when the RT thread ends (see [`EndFlag`]).
    pub thread_ended: Arc<AtomicBool>,
    /// The loop link's [`crate::udp_link::UdpLink::silencer`].
    pub silencer: Arc<AtomicBool>,
    pub status: StatusReader,
    pub plan: Arc<PlanSlot>,
    /// Its own socket to the robot, bound on an ephemeral port.
    pub endpoint: PcEndpoint,
    pub timeout_ns: u64,
    /// Set once the recorder runs: the last gasp finishes the recording through it.
    pub recording: Arc<OnceLock<FinishHandle>>,
    /// Events into the recording (the `last_gasp` event).
    pub events: EventSender,
}

impl Watchdog {
    /// How often the heartbeat is looked at: a tenth of the timeout, 1 to 10 ms.
    pub fn poll_ns(&self) -> u64 {
        (self.timeout_ns / 10).clamp(1_000_000, 10_000_000)
    }

    /// Watches until the loop finishes (`None`) or dies: then silences the loop's link, sends
    /// the last gasp and returns what it did.
    pub fn watch<C: Clock>(&mut self, clock: &mut C) -> Option<Fired> {
        let mut detector = Detector::new(self.timeout_ns);
        let poll = self.poll_ns();
        loop {
            let now = clock.now_ns();
            match detector.judge(Look::take(&self.shared, &self.thread_ended), now) {
                Verdict::Finished => return None,
                Verdict::Alive => clock.sleep_until_ns(now + poll),
                verdict => {
                    self.silencer.store(true, Ordering::SeqCst);
                    let plan = self.plan.get();
                    let last = self.status.latest();
                    let dq = last.connected.then(|| last_speeds(&last));
                    let report = send_last_gasp(&mut self.endpoint, &plan, dq, clock);
                    return Some(Fired {
                        verdict,
                        detected_ns: now,
                        report,
                    });
                }
            }
        }
    }

    /// [`FINAL_STOP_COMMANDS`] stop commands at the loop period, from the watchdog's socket;
    /// how many went out.
    pub fn send_final_stops<C: Clock>(&mut self, clock: &mut C) -> u32 {
        let plan = self.plan.get();
        let cmd = stop_command(plan.robot);
        let mut sent = 0;
        let mut deadline = clock.now_ns();
        for _ in 0..FINAL_STOP_COMMANDS {
            clock.sleep_until_ns(deadline);
            sent += u32::from(self.endpoint.send(&cmd).is_ok());
            deadline += plan.period_ns.max(1);
        }
        sent
    }

    /// After the last gasp went out: writes the `last_gasp` event and asks the recorder to
    /// finish the file, waiting at most [`RECORDING_FINISH_TIMEOUT`]. `None` when the
    /// recorder had not started yet.
    pub fn finish_recording(&self, fired: &Fired, now_ns: u64) -> Option<FinishOutcome> {
        let recorder = self.recording.get()?;
        let r = &fired.report;
        let message = format!(
            "{}; {} damping and {} stop commands sent ({} send errors); exiting with \
             status {EXIT_LOOP_DEAD}",
            fired.verdict.text(),
            r.damping_sent,
            r.stops_sent,
            r.send_errors
        );
        // Best effort: a full event channel loses the event, not the recording.
        let _ = self.events.try_send(Event::new(
            fired.verdict.heartbeat(),
            now_ns,
            EventKind::LastGasp,
            &message,
        ));
        Some(recorder.finish_within(RECORDING_FINISH_TIMEOUT))
    }

    /// Runs [`Self::watch`] on a thread of its own, SCHED_FIFO one step above the loop when
    /// allowed (so a loop spinning at its priority cannot starve it). If the loop dies, the
    /// thread logs what happened and ends the process with [`EXIT_LOOP_DEAD`]; it returns
    /// only after the loop finished normally.
    pub fn spawn(mut self, loop_priority: i32) -> std::io::Result<JoinHandle<()>> {
        std::thread::Builder::new()
            .name("a1legd-lastgasp".into())
            .stack_size(crate::rt::SERVICE_THREAD_STACK)
            .spawn(move || {
                let priority = (loop_priority + 1).min(99);
                let param = libc::sched_param {
                    sched_priority: priority,
                };
                // SAFETY: valid sched_param; 0 = this thread.
                let fifo = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0;
                tracing::info!(
                    timeout_ms = self.timeout_ns / 1_000_000,
                    sched_fifo = fifo,
                    priority = %if fifo { priority.to_string() } else { "-".into() },
                    "last-gasp watchdog watching the loop's heartbeat"
                );
                let mut clock = crate::rt::MonotonicClock;
                if let Some(fired) = self.watch(&mut clock) {
                    let recording = self.finish_recording(&fired, clock.now_ns());
                    log_fired(&fired, recording.as_ref());
                    self.send_final_stops(&mut clock);
                    std::process::exit(EXIT_LOOP_DEAD);
                }
            })
    }
}

impl Verdict {
    /// The last tick the loop made (0 for `Alive` and `Finished`).
    pub fn heartbeat(&self) -> u64 {
        match *self {
            Verdict::Stalled { heartbeat, .. } | Verdict::Died { heartbeat } => heartbeat,
            Verdict::Alive | Verdict::Finished => 0,
        }
    }

    /// Why the watchdog fired, in words.
    pub fn text(&self) -> String {
        match *self {
            Verdict::Stalled {
                heartbeat,
                silent_ns,
            } => format!(
                "the RT loop stalled: no tick for {} ms after tick {heartbeat}",
                silent_ns / 1_000_000
            ),
            Verdict::Died { heartbeat } => {
                format!("the RT thread ended without finishing the loop after tick {heartbeat}")
            }
            Verdict::Alive | Verdict::Finished => "the loop stopped".to_string(),
        }
    }
}

/// What became of the recording, in words (`None`: the recorder had not started).
pub fn recording_text(outcome: Option<&FinishOutcome>) -> String {
    match outcome {
        None => "no recording: the recorder had not started".to_string(),
        Some(FinishOutcome::Finished(s)) => format!(
            "the recording {} was finished ({} samples, {} events)",
            s.path.display(),
            s.samples,
            s.events
        ),
        Some(FinishOutcome::NotRecording) => "recording is disabled".to_string(),
        Some(FinishOutcome::Failed(e)) => format!("the recording is not finished: {e}"),
        Some(FinishOutcome::TimedOut) => format!(
            "the recording is not finished: the recorder did not finish it within {} ms",
            RECORDING_FINISH_TIMEOUT.as_millis()
        ),
    }
}

/// Logged after the commands went out and the recording was dealt with: a log call may
/// block on a full stderr pipe.
fn log_fired(f: &Fired, recording: Option<&FinishOutcome>) {
    let r = &f.report;
    let why = f.verdict.text();
    let recording_finished = matches!(recording, Some(FinishOutcome::Finished(_)));
    let recording = recording_text(recording);
    tracing::error!(
        damping_sent = r.damping_sent,
        stops_sent = r.stops_sent,
        send_errors = r.send_errors,
        states_received = r.states_received,
        first_command_after_us = r.first_ns.saturating_sub(f.detected_ns) / 1000,
        last_command_after_ms = r.last_ns.saturating_sub(f.detected_ns) / 1_000_000,
        recording_finished,
        "LAST GASP: {why}; the leg was damped and its motors stopped from the watchdog's own \
         socket; {recording}; exiting with status {EXIT_LOOP_DEAD}"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use a1_proto::udp::RobotEndpoint;
    use a1_proto::{LowState, MODE_SERVO, MODE_STOP};
    use std::net::SocketAddr;
    use std::time::Duration;

    const MS: u64 = 1_000_000;

    fn look(heartbeat: u64) -> Look {
        Look {
            heartbeat,
            thread_ended: false,
            finished: false,
        }
    }

    #[test]
    fn a_loop_that_keeps_ticking_is_alive() {
        let mut d = Detector::new(50 * MS);
        for t in 0..1000 {
            assert_eq!(d.judge(look(t + 1), t * MS), Verdict::Alive);
        }
    }

    #[test]
    fn no_tick_for_the_timeout_is_a_stall() {
        let mut d = Detector::new(50 * MS);
        assert_eq!(d.judge(look(7), 100 * MS), Verdict::Alive);
        assert_eq!(d.judge(look(7), 149 * MS), Verdict::Alive);
        assert_eq!(
            d.judge(look(7), 150 * MS),
            Verdict::Stalled {
                heartbeat: 7,
                silent_ns: 50 * MS
            }
        );
    }

    #[test]
    fn start_up_before_the_first_tick_is_never_a_stall() {
        let mut d = Detector::new(50 * MS);
        for t in [0, 60, 10_000, 3_600_000] {
            assert_eq!(d.judge(look(0), t * MS), Verdict::Alive);
        }
        // The timeout counts from the first tick, not from the start.
        assert_eq!(d.judge(look(1), 3_600_001 * MS), Verdict::Alive);
        assert_eq!(d.judge(look(1), 3_600_040 * MS), Verdict::Alive);
        assert!(matches!(
            d.judge(look(1), 3_600_051 * MS),
            Verdict::Stalled { .. }
        ));
    }

    #[test]
    fn a_finished_loop_is_never_a_stall_and_an_ended_thread_without_it_is_dead() {
        let mut d = Detector::new(50 * MS);
        assert_eq!(d.judge(look(5), 0), Verdict::Alive);
        let done = Look {
            heartbeat: 5,
            thread_ended: true,
            finished: true,
        };
        // The orderly stop: the heartbeat stops for good once the loop finished.
        assert_eq!(d.judge(done, 10_000 * MS), Verdict::Finished);
        let panicked = Look {
            finished: false,
            ..done
        };
        // At once, without waiting for the timeout.
        assert_eq!(
            Detector::new(50 * MS).judge(panicked, 0),
            Verdict::Died { heartbeat: 5 }
        );
        let before_the_first_tick = Look {
            heartbeat: 0,
            ..panicked
        };
        assert_eq!(
            Detector::new(50 * MS).judge(before_the_first_tick, 0),
            Verdict::Died { heartbeat: 0 }
        );
    }

    #[test]
    fn reading_the_end_flag_first_never_takes_a_finished_loop_for_a_dead_one() {
        let shared = LoopShared::new();
        let ended = AtomicBool::new(false);
        assert_eq!(Look::take(&shared, &ended), look(0));
        shared.beat();
        shared.set_finished();
        ended.store(true, Ordering::Release);
        let l = Look::take(&shared, &ended);
        assert!(l.finished && l.thread_ended);
        assert_eq!(Detector::new(MS).judge(l, 0), Verdict::Finished);
    }

    fn plan() -> Plan {
        Plan {
            robot: Robot::A1,
            driven: std::array::from_fn(|m| a1_proto::Leg::FL.motors().contains(&m)),
            period_ns: MS,
            damping_kd: [2.0, 3.0, 4.0],
            damping_commands: 12,
            stop_commands: 5,
            pd_torque_limit: 5.0,
        }
    }

    #[test]
    fn damping_commands_damp_the_leg_within_the_torque_bound_and_leave_the_rest() {
        let p = plan();
        let cmd = damping_command(&p, None);
        let fl = a1_proto::Leg::FL.motors();
        for (j, &m) in fl.iter().enumerate() {
            let c = cmd.motor_cmd[m];
            assert_eq!(c.mode, MODE_SERVO);
            assert_eq!((c.tau, c.kp, c.dq), (0.0, 0.0, 0.0));
            assert_eq!(f64::from(c.kd), p.damping_kd[j]);
        }
        for m in (0..a1_proto::NUM_MOTORS).filter(|m| !fl.contains(m)) {
            assert_eq!(cmd.motor_cmd[m], MotorCmd::init(), "motor {m}");
        }
        // At 4 rad/s, kd 2 would brake with 8 N m: the gain falls to keep 5, the target stays 0.
        let mut speeds = [0.0; NUM_LEG_MOTORS];
        for (j, dq) in [4.0, 0.5, -4.0].into_iter().enumerate() {
            speeds[fl[j]] = dq;
        }
        let cmd = damping_command(&p, Some(speeds));
        for (j, dq) in [4.0, 0.5, -4.0].into_iter().enumerate() {
            let c = cmd.motor_cmd[fl[j]];
            assert_eq!((c.kp, c.dq, c.tau), (0.0, 0.0, 0.0));
            let implied = f64::from(c.kd) * dq;
            assert!(implied.abs() <= 5.0 + 1e-5, "joint {j}: {implied} N m");
            assert!(f64::from(c.kd) > 0.0 && f64::from(c.kd) <= p.damping_kd[j]);
        }
        let stop = stop_command(Robot::A1);
        assert!(stop.motor_cmd.iter().all(|c| *c == MotorCmd::stop()));
    }

    /// The robot's side of the watchdog's socket: answers every command with a moving leg.
    fn robot() -> (RobotEndpoint, SocketAddr) {
        let ep = RobotEndpoint::bind("127.0.0.1:0".parse().unwrap(), Robot::A1).unwrap();
        let addr = ep.local_addr().unwrap();
        (ep, addr)
    }

    fn received(robot: &mut RobotEndpoint, answer_dq: f32) -> Vec<LowCmd> {
        let mut out = Vec::new();
        let mut state = LowState::default_for(Robot::A1);
        for m in plan().motors() {
            state.motor_state[m].dq = answer_dq;
        }
        while let Ok(Some((cmd, from))) = robot.recv_cmd(Some(Duration::from_millis(200))) {
            let _ = robot.send_state(&state, from);
            out.push(cmd);
        }
        out
    }

    /// A clock that moves only in sleeps, and calls `at` with the time after each one.
    struct Scripted<F: FnMut(u64)> {
        now: u64,
        at: F,
    }

    impl<F: FnMut(u64)> Clock for Scripted<F> {
        fn now_ns(&self) -> u64 {
            self.now
        }
        fn sleep_until_ns(&mut self, deadline_ns: u64) {
            self.now = self.now.max(deadline_ns);
            (self.at)(self.now);
        }
    }

    fn watchdog(robot_addr: SocketAddr) -> Watchdog {
        let link = PcEndpoint::bind("127.0.0.1:0".parse().unwrap(), robot_addr, Robot::A1);
        let (_, status) = leg_loop::status_channel();
        Watchdog {
            shared: Arc::new(LoopShared::new()),
            thread_ended: Arc::new(AtomicBool::new(false)),
            silencer: Arc::new(AtomicBool::new(false)),
            status,
            plan: Arc::new(PlanSlot::new(plan())),
            endpoint: link.unwrap(),
            timeout_ns: 50 * MS,
            recording: Arc::new(OnceLock::new()),
            events: leg_loop::telemetry::channel(4, 4).2,
        }
    }

    #[test]
    fn a_stalled_loop_gets_silenced_damped_and_stopped() {
        let (mut robot, addr) = robot();
        let mut dog = watchdog(addr);
        let shared = dog.shared.clone();
        // A reload changed the damping: the last gasp uses the newest plan.
        dog.plan.set(Plan {
            damping_kd: [1.0, 1.5, 2.5],
            ..plan()
        });
        // The loop ticks every ms up to 200 ms, then stops.
        let mut clock = Scripted {
            now: 0,
            at: |now: u64| {
                if now <= 200 * MS {
                    shared.beat();
                }
            },
        };
        let fired = dog.watch(&mut clock).expect("fired");
        let Verdict::Stalled { silent_ns, .. } = fired.verdict else {
            panic!("{fired:?}");
        };
        assert!(
            (50 * MS..=60 * MS).contains(&silent_ns),
            "{silent_ns} ns silent"
        );
        assert!(
            dog.silencer.load(Ordering::SeqCst),
            "the loop's link stays silent"
        );
        let r = fired.report;
        assert_eq!((r.damping_sent, r.stops_sent, r.send_errors), (12, 5, 0));
        assert_eq!(
            r.first_ns, fired.detected_ns,
            "the first command goes out at once"
        );
        assert_eq!(r.last_ns - r.first_ns, 16 * MS, "paced at the period");

        let cmds = received(&mut robot, 0.0);
        assert_eq!(cmds.len(), 17);
        for c in &cmds[..12] {
            let p = Plan {
                damping_kd: [1.0, 1.5, 2.5],
                ..plan()
            };
            assert_eq!(
                c.motor_cmd,
                damping_command(&p, Some([0.0; NUM_LEG_MOTORS])).motor_cmd
            );
        }
        for c in &cmds[12..] {
            assert!(c.motor_cmd.iter().all(|m| m.mode == MODE_STOP));
        }
        // Once the recording was dealt with, the stops are said once more, paced likewise.
        let before = clock.now;
        assert_eq!(dog.send_final_stops(&mut clock), FINAL_STOP_COMMANDS);
        assert_eq!(
            clock.now - before,
            u64::from(FINAL_STOP_COMMANDS - 1) * MS,
            "paced at the period"
        );
        let more = received(&mut robot, 0.0);
        assert_eq!(more.len(), FINAL_STOP_COMMANDS as usize);
        assert!(
            more.iter()
                .all(|c| c.motor_cmd.iter().all(|m| m.mode == MODE_STOP))
        );
    }

    fn fired() -> Fired {
        Fired {
            verdict: Verdict::Stalled {
                heartbeat: 1500,
                silent_ns: 50 * MS,
            },
            detected_ns: 0,
            report: Report {
                damping_sent: 300,
                stops_sent: 20,
                ..Report::default()
            },
        }
    }

    #[test]
    fn after_the_last_gasp_the_recording_gets_its_event_and_is_finished() {
        use crate::recorder::{Recorder, RecorderConfig};
        use leg_loop::telemetry::Sample;
        let dir = tempfile::tempdir().unwrap();
        let (mut rt, consumer, events) = leg_loop::telemetry::channel(4096, 64);
        let config = RecorderConfig {
            dir: Some(dir.path().to_path_buf()),
            ..RecorderConfig::default()
        };
        let recorder = Recorder::start(config, consumer).unwrap();
        let (robot, _addr) = robot();
        let mut dog = watchdog(robot.local_addr().unwrap());
        dog.events = events;
        // Before the recorder is known: nothing to finish.
        assert_eq!(dog.finish_recording(&fired(), 0), None);
        assert!(dog.recording.set(recorder.finish_handle()).is_ok());
        // The loop stalled with its producer alive: the rings are never abandoned.
        for k in 1..=1500 {
            assert!(rt.push_sample(Sample {
                tick: k,
                time_ns: k * MS,
                ..Sample::default()
            }));
        }
        let outcome = dog.finish_recording(&fired(), 1600 * MS);
        let Some(FinishOutcome::Finished(summary)) = &outcome else {
            panic!("{outcome:?}");
        };
        assert_eq!(summary.samples, 1500);
        assert!(recording_text(outcome.as_ref()).contains("was finished"));
        let rec = a1legd_api::recording::read_recording(&summary.path).unwrap();
        assert!(rec.has_summary);
        assert_eq!(rec.states.len(), 1500);
        let last = rec.events.last().expect("the last-gasp event");
        assert_eq!((last.kind, last.tick), (EventKind::LastGasp, 1500));
        assert!(last.message.as_str().contains("300 damping"), "{last:?}");
        // Asking again (a second look) reports the same end at once.
        assert_eq!(dog.finish_recording(&fired(), 0), outcome);
        drop(rt);
        assert!(recorder.stop().is_ok());
    }

    #[test]
    fn a_finished_loop_ends_the_watch_without_a_command() {
        let (mut robot, addr) = robot();
        let mut dog = watchdog(addr);
        let shared = dog.shared.clone();
        let ended = dog.thread_ended.clone();
        // Start-up for 10 s without a tick, 1 s of ticks, then the orderly end and silence.
        let mut clock = Scripted {
            now: 0,
            at: |now: u64| {
                if (10_000 * MS..11_000 * MS).contains(&now) {
                    shared.beat();
                } else if now >= 11_000 * MS && !shared.finished() {
                    shared.set_finished();
                    ended.store(true, Ordering::Release);
                }
            },
        };
        assert_eq!(dog.watch(&mut clock), None);
        assert!(!dog.silencer.load(Ordering::SeqCst));
        assert!(received(&mut robot, 0.0).is_empty());
    }

    #[test]
    fn a_panicked_loop_is_damped_at_once_and_states_bound_the_damping() {
        let (mut robot, addr) = robot();
        let mut dog = watchdog(addr);
        dog.shared.beat();
        dog.thread_ended.store(true, Ordering::Release);
        // The robot answers on the watchdog's socket: its leg moves at 6 rad/s.
        let answering = std::thread::spawn(move || received(&mut robot, 6.0));
        let mut clock = Scripted {
            now: 0,
            // Time for each answer to come back before the next command.
            at: |_| std::thread::sleep(Duration::from_millis(2)),
        };
        let fired = dog.watch(&mut clock).expect("fired");
        assert_eq!(fired.verdict, Verdict::Died { heartbeat: 1 });
        assert_eq!(fired.detected_ns, 0);
        let cmds = answering.join().unwrap();
        assert_eq!(cmds.len(), 17);
        assert!(fired.report.states_received >= 5, "{:?}", fired.report);
        // The first command knew no speed; the last damping ones are bounded against 6 rad/s
        // by a lower gain, passive always (no set-point).
        let last = &cmds[11];
        for (j, m) in plan().motors().enumerate() {
            let c = last.motor_cmd[m];
            assert_eq!((c.kp, c.dq, c.tau), (0.0, 0.0, 0.0), "joint {j}");
            let implied = f64::from(c.kd) * 6.0;
            assert!(implied <= 5.0 + 1e-5, "joint {j}: {implied} N m");
            assert!(c.kd > 0.0, "joint {j}");
        }
    }
}
