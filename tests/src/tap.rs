//! A wire tap between the daemon and the emulated robot: it forwards every datagram both
//! ways, records each command with the torque it implies on the *true* leg (the state the
//! emulator last reported, whatever the daemon was shown), and can falsify the states it
//! passes on (frozen, glitched, withheld) to inject faults the emulator does not make.

use a1_proto::{Buttons, LowCmd, LowState, MODE_STOP, Remote, Robot, decode_cmd, decode_state};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the tap does to the emulator's states before the daemon sees them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum StateFault {
    /// Pass them on unchanged.
    None = 0,
    /// Pass on the last state forwarded before this mode began, again and again (a stuck
    /// driver or a replayed datagram: same tick, same values).
    Freeze = 1,
    /// Report the calf at [`GLITCH_CALF`] rad (outside its joint range).
    Glitch = 2,
    /// Pass nothing on (the daemon hears nothing; the emulator still gets every command).
    Withhold = 3,
    /// Pass each state on, then replay the one from [`REPLAY_AGE`] states before it (an old
    /// datagram read after the new one in the same tick).
    ReplayOld = 4,
    /// One encoder glitch: the next state has the calf [`GLITCH_STEP_Q`] rad and
    /// [`GLITCH_STEP_DQ`] rad/s off, then the tap passes states on unchanged again.
    GlitchOnce = 5,
    /// A path that falls behind: each state's robot tick advances [`LAG_RATE`] as fast as
    /// the emulator's from the moment this began, so the states look ever older.
    Lag = 6,
}

/// How far a single glitch moves the calf's position (rad) and speed (rad/s).
pub const GLITCH_STEP_Q: f32 = 0.8;
pub const GLITCH_STEP_DQ: f32 = 40.0;
/// How fast a lagging path's robot clock runs, as a share of the emulator's.
pub const LAG_RATE: f64 = 0.9;

/// How many states back [`StateFault::ReplayOld`] replays.
pub const REPLAY_AGE: usize = 5;

impl StateFault {
    fn from_u8(v: u8) -> StateFault {
        match v {
            1 => StateFault::Freeze,
            2 => StateFault::Glitch,
            3 => StateFault::Withhold,
            4 => StateFault::ReplayOld,
            5 => StateFault::GlitchOnce,
            6 => StateFault::Lag,
            _ => StateFault::None,
        }
    }
}

/// The calf angle a glitched state reports, rad (the joint's range ends near -0.9 rad).
pub const GLITCH_CALF: f32 = -0.3;

/// How a command asks the leg to behave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CmdKind {
    /// Every one of the 20 motors in stop mode.
    Stop,
    /// No torque, no stiffness, some damping on each leg motor.
    Damping,
    /// No torque, no gains (passive).
    Zero,
    /// A PD set-point with stiffness (the ramp).
    Pd,
    /// Torque only, no gains (Run).
    Torque,
}

impl CmdKind {
    /// Torque or stiffness: the leg is driven.
    pub fn drives(self) -> bool {
        matches!(self, CmdKind::Pd | CmdKind::Torque)
    }
}

/// What the twelve-motor robot's other nine leg motors were told.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OthersCmd {
    /// Servo mode, no torque, no gains.
    Passive,
    /// Stop mode (the motor's brake).
    Brake,
    /// Anything else.
    Other,
}

/// One command as it crossed the tap.
#[derive(Debug, Clone, Copy)]
pub struct TappedCmd {
    pub at: Instant,
    pub kind: CmdKind,
    pub others: OthersCmd,
    /// |tau + kp (q_des - q) + kd (dq_des - dq)| on each leg motor, at the true state.
    pub implied: [f64; 3],
    pub from: SocketAddr,
}

impl TappedCmd {
    pub fn peak(&self) -> f64 {
        self.implied.iter().fold(0.0, |a, b| a.max(*b))
    }
}

/// One state the daemon was sent (after the tap's fault).
#[derive(Debug, Clone, Copy)]
pub struct ForwardedState {
    pub at: Instant,
    pub tick: u32,
    pub buttons: Buttons,
    /// The hottest leg motor's reported temperature, deg C.
    pub max_temperature: i8,
}

#[derive(Default)]
struct Log {
    cmds: Vec<TappedCmd>,
    forwarded: Vec<ForwardedState>,
    truth: Option<([f64; 3], [f64; 3])>,
    daemon: Option<SocketAddr>,
}

/// The tap: the daemon's `robot.address` is [`WireTap::addr`].
pub struct WireTap {
    pub addr: SocketAddr,
    fault: Arc<AtomicU8>,
    log: Arc<Mutex<Log>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

const POLL: Duration = Duration::from_millis(20);

impl WireTap {
    /// Starts forwarding between a daemon (whoever sends commands to [`WireTap::addr`]) and
    /// the robot emulator at `robot`, for the leg `leg`.
    pub fn start(robot: SocketAddr, leg: a1_proto::Leg) -> WireTap {
        let facing_daemon = UdpSocket::bind("127.0.0.1:0").expect("bind the tap");
        let facing_robot = UdpSocket::bind("127.0.0.1:0").expect("bind the tap");
        for s in [&facing_daemon, &facing_robot] {
            s.set_read_timeout(Some(POLL)).expect("socket timeout");
        }
        let addr = facing_daemon.local_addr().expect("tap address");
        let fault = Arc::new(AtomicU8::new(StateFault::None as u8));
        let log = Arc::new(Mutex::new(Log::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let motors = leg.motors();
        let commands = {
            let (rx, tx) = (
                facing_daemon.try_clone().expect("clone"),
                facing_robot.try_clone().expect("clone"),
            );
            let (log, stop) = (log.clone(), stop.clone());
            std::thread::spawn(move || {
                raise_priority();
                let mut buf = [0u8; 2048];
                while !stop.load(Ordering::Relaxed) {
                    let Ok((n, from)) = rx.recv_from(&mut buf) else {
                        continue;
                    };
                    let at = Instant::now();
                    if let Ok(cmd) = decode_cmd(Robot::A1, &buf[..n]) {
                        let mut l = log.lock().unwrap_or_else(PoisonError::into_inner);
                        let tapped = tap_cmd(&cmd, motors, l.truth, at, from);
                        l.cmds.push(tapped);
                        l.daemon.get_or_insert(from);
                    }
                    let _ = tx.send_to(&buf[..n], robot);
                }
            })
        };
        let states = {
            let (rx, tx) = (facing_robot, facing_daemon);
            let (log, stop, fault) = (log.clone(), stop.clone(), fault.clone());
            std::thread::spawn(move || {
                raise_priority();
                let mut buf = [0u8; 2048];
                let mut out = [0u8; 2048];
                let mut history: std::collections::VecDeque<Vec<u8>> =
                    std::collections::VecDeque::with_capacity(REPLAY_AGE + 1);
                let mut frozen: Option<Vec<u8>> = None;
                // The emulator's tick when the lag began.
                let mut lag_from: Option<u32> = None;
                while !stop.load(Ordering::Relaxed) {
                    let Ok((n, _)) = rx.recv_from(&mut buf) else {
                        continue;
                    };
                    let at = Instant::now();
                    let Ok(state) = decode_state(Robot::A1, &buf[..n]) else {
                        // Corrupted or truncated by the emulator's faults: pass it on as is.
                        forward(&tx, &log, &buf[..n], None, at);
                        continue;
                    };
                    log.lock().unwrap_or_else(PoisonError::into_inner).truth = Some((
                        motors.map(|m| state.motor_state[m].q as f64),
                        motors.map(|m| state.motor_state[m].dq as f64),
                    ));
                    let mode = StateFault::from_u8(fault.load(Ordering::Relaxed));
                    if mode != StateFault::Freeze {
                        frozen = None;
                    }
                    if mode != StateFault::Lag {
                        lag_from = None;
                    }
                    let reencoded = |s: &LowState, out: &mut [u8]| {
                        let len = Robot::A1.state_len();
                        a1_proto::encode_state(s, Robot::A1, &mut out[..len])
                            .expect("re-encode a decoded state");
                        out[..len].to_vec()
                    };
                    let bytes: Vec<u8> = match mode {
                        StateFault::None | StateFault::ReplayOld => buf[..n].to_vec(),
                        StateFault::Withhold => continue,
                        StateFault::Freeze => frozen
                            .get_or_insert_with(|| {
                                history.back().cloned().unwrap_or_else(|| buf[..n].to_vec())
                            })
                            .clone(),
                        StateFault::Glitch => {
                            let mut s = state;
                            s.motor_state[motors[2]].q = GLITCH_CALF;
                            reencoded(&s, &mut out)
                        }
                        StateFault::GlitchOnce => {
                            let mut s = state;
                            s.motor_state[motors[2]].q += GLITCH_STEP_Q;
                            s.motor_state[motors[2]].dq += GLITCH_STEP_DQ;
                            // Once: the next state is as the emulator sent it.
                            let _ = fault.compare_exchange(
                                StateFault::GlitchOnce as u8,
                                StateFault::None as u8,
                                Ordering::Relaxed,
                                Ordering::Relaxed,
                            );
                            reencoded(&s, &mut out)
                        }
                        StateFault::Lag => {
                            let mut s = state;
                            let from = *lag_from.get_or_insert(state.tick);
                            let since = f64::from(state.tick.wrapping_sub(from));
                            s.tick = from.wrapping_add((since * LAG_RATE) as u32);
                            reencoded(&s, &mut out)
                        }
                    };
                    let shown = decode_state(Robot::A1, &bytes).ok();
                    forward(&tx, &log, &bytes, shown.as_ref(), at);
                    if history.len() > REPLAY_AGE {
                        history.pop_front();
                    }
                    history.push_back(bytes);
                    if mode == StateFault::ReplayOld && history.len() > REPLAY_AGE {
                        forward(&tx, &log, &history[0], None, at);
                    }
                }
            })
        };
        WireTap {
            addr,
            fault,
            log,
            stop,
            threads: vec![commands, states],
        }
    }

    /// Changes what is done to the states from now on; returns when the change was made.
    pub fn set_fault(&self, f: StateFault) -> Instant {
        self.fault.store(f as u8, Ordering::Relaxed);
        Instant::now()
    }

    /// Every command seen so far.
    pub fn commands(&self) -> Vec<TappedCmd> {
        self.lock().cmds.clone()
    }

    /// Every state forwarded to the daemon so far.
    pub fn forwarded(&self) -> Vec<ForwardedState> {
        self.lock().forwarded.clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Log> {
        self.log.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Drop for WireTap {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn forward(tx: &UdpSocket, log: &Mutex<Log>, bytes: &[u8], shown: Option<&LowState>, at: Instant) {
    let mut l = log.lock().unwrap_or_else(PoisonError::into_inner);
    let Some(daemon) = l.daemon else {
        return;
    };
    if let Some(s) = shown {
        l.forwarded.push(ForwardedState {
            at,
            tick: s.tick,
            buttons: Remote::decode(&s.wireless_remote).buttons,
            max_temperature: s.motor_state[..a1_proto::NUM_LEG_MOTORS]
                .iter()
                .map(|m| m.temperature)
                .max()
                .unwrap_or(i8::MIN),
        });
    }
    drop(l);
    let _ = tx.send_to(bytes, daemon);
}

fn tap_cmd(
    cmd: &LowCmd,
    motors: [usize; 3],
    truth: Option<([f64; 3], [f64; 3])>,
    at: Instant,
    from: SocketAddr,
) -> TappedCmd {
    let m = motors.map(|i| cmd.motor_cmd[i]);
    let (q, dq) = truth.unwrap_or(([0.0; 3], [0.0; 3]));
    let implied = std::array::from_fn(|j| {
        let c = &m[j];
        if c.mode == MODE_STOP {
            return 0.0;
        }
        (c.tau as f64 + c.kp as f64 * (c.q as f64 - q[j]) + c.kd as f64 * (c.dq as f64 - dq[j]))
            .abs()
    });
    let kind = if cmd.motor_cmd.iter().all(|c| c.mode == MODE_STOP) {
        CmdKind::Stop
    } else if m.iter().any(|c| c.kp != 0.0) {
        CmdKind::Pd
    } else if m.iter().any(|c| c.tau != 0.0) {
        CmdKind::Torque
    } else if m.iter().all(|c| c.kd > 0.0) {
        CmdKind::Damping
    } else {
        CmdKind::Zero
    };
    TappedCmd {
        at,
        kind,
        others: others_of(cmd, motors),
        implied,
        from,
    }
}

fn others_of(cmd: &LowCmd, motors: [usize; 3]) -> OthersCmd {
    let others = (0..a1_proto::NUM_LEG_MOTORS).filter(|i| !motors.contains(i));
    let all =
        |f: &dyn Fn(&a1_proto::MotorCmd) -> bool| others.clone().all(|i| f(&cmd.motor_cmd[i]));
    if all(&|c| c.mode == MODE_STOP) {
        OthersCmd::Brake
    } else if all(&|c| c.mode == a1_proto::MODE_SERVO && c.tau == 0.0 && c.kp == 0.0 && c.kd == 0.0)
    {
        OthersCmd::Passive
    } else {
        OthersCmd::Other
    }
}

/// SCHED_FIFO below the daemon's loop when allowed (CI runs as root), so that a tap the
/// machine delays does not become the fault under test; nothing otherwise.
fn raise_priority() {
    crate::make_current_thread_fifo(50);
}
