//! The server loop: receive commands, advance the plant, answer with states through the
//! fault injector.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use a1_proto::{LowCmd, MAX_DATAGRAM_LEN, NUM_LEG_MOTORS, NUM_MOTORS, Remote};
use leg_plant::EmulatedRobot;

use crate::faults::{Fate, FaultInjector};
use crate::stats::Stats;
use crate::{EmulatorClock, MockError, MockMotorConfig, STANDING_POSE, Shared, Vec3};

/// How often a blocked receive wakes up to look at the stop flag.
const POLL: Duration = Duration::from_millis(20);
/// Most states waiting in the delay queue; beyond it the oldest is sent late rather than the
/// queue growing without bound.
const OUTBOX_CAPACITY: usize = 4096;
/// A realtime server this many periods behind skips ahead instead of catching up.
const MAX_LAG_PERIODS: u64 = 100;

/// The realtime server's wall clock: the next period's end and the robot-side watchdog.
struct WallClock {
    next_deadline_ns: u64,
    watchdog_ns: Option<u64>,
    last_command_ns: Option<u64>,
}

/// A datagram waiting for its due time.
#[derive(Clone, Copy)]
struct Pending {
    due_ns: u64,
    len: usize,
    to: SocketAddr,
    bytes: [u8; MAX_DATAGRAM_LEN],
}

pub(crate) struct Server {
    socket: UdpSocket,
    config: MockMotorConfig,
    robot: EmulatedRobot,
    faults: FaultInjector,
    stats: Stats,
    period_ns: u64,
    /// Delayed datagrams, sorted by due time.
    delayed: Vec<Pending>,
    /// A datagram held back to be sent after the next one (reordering).
    held: Option<Pending>,
    recv_buf: [u8; 2048],
}

impl Server {
    pub(crate) fn new(config: MockMotorConfig) -> Result<Server, MockError> {
        if config.period.is_zero() {
            return Err(MockError::Config("period must be longer than zero".into()));
        }
        if config.watchdog.is_some_and(|w| w.is_zero()) {
            return Err(MockError::Config(
                "watchdog must be longer than zero (or off)".into(),
            ));
        }
        let q0 = config.initial_q.unwrap_or(Vec3::from(STANDING_POSE));
        let legs: Vec<_> = config.legs.legs().collect();
        let robot = EmulatedRobot::new(
            &config.truth,
            &legs,
            config.robot,
            q0,
            config.seed,
            config.period,
        )?;
        let socket = UdpSocket::bind(config.listen).map_err(|source| MockError::Bind {
            addr: config.listen,
            source,
        })?;
        let faults = FaultInjector::new(config.faults.clone(), config.seed);
        let period_ns = config.period.as_nanos() as u64;
        let mut server = Server {
            socket,
            config,
            robot,
            faults,
            stats: Stats::default(),
            period_ns,
            delayed: Vec::with_capacity(OUTBOX_CAPACITY),
            held: None,
            recv_buf: [0; 2048],
        };
        server.refresh_state(0);
        Ok(server)
    }

    pub(crate) fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub(crate) fn run(&mut self, shared: &Shared) -> Result<(), MockError> {
        shared.publish(&self.stats);
        let result = match self.config.clock {
            EmulatorClock::Lockstep => self.run_lockstep(shared),
            EmulatorClock::Realtime => self.run_realtime(shared),
        };
        shared.publish(&self.stats);
        result
    }

    fn run_lockstep(&mut self, shared: &Shared) -> Result<(), MockError> {
        self.socket.set_read_timeout(Some(POLL))?;
        while !shared.stop.load(Ordering::Relaxed) {
            let Some((cmd, from)) = self.receive()? else {
                shared.publish(&self.stats);
                continue;
            };
            self.accept(&cmd);
            self.advance();
            let now_ns = self.now_lockstep();
            if self.faults.exited(now_ns) {
                self.stats.exited_by_fault = true;
                return Ok(());
            }
            self.flush_due(now_ns);
            self.refresh_state(now_ns);
            self.emit(from, now_ns)?;
            shared.publish(&self.stats);
        }
        Ok(())
    }

    fn run_realtime(&mut self, shared: &Shared) -> Result<(), MockError> {
        let start = Instant::now();
        let elapsed_ns = || start.elapsed().as_nanos() as u64;
        let mut clock = WallClock {
            next_deadline_ns: self.period_ns,
            watchdog_ns: self.config.watchdog.map(|w| w.as_nanos() as u64),
            // The watchdog arms with the first command.
            last_command_ns: None,
        };
        // Waits are ppoll's (to the microsecond), never the socket's receive timeout (to the
        // scheduler tick): a state delayed by 0.3 ms goes out 0.3 ms later.
        self.socket.set_nonblocking(true)?;
        while !shared.stop.load(Ordering::Relaxed) {
            let now_ns = elapsed_ns();
            self.catch_up(&mut clock, now_ns, shared);
            if self.faults.exited(now_ns) {
                self.stats.exited_by_fault = true;
                return Ok(());
            }
            self.flush_due(now_ns);
            // Woken by a command or a delayed state's due time only: the periods passed in
            // between are caught up when it wakes, the same physics as waking at each of them.
            let wake = self.delayed.first().map_or(u64::MAX, |p| p.due_ns);
            let timeout = Duration::from_nanos(wake.saturating_sub(now_ns)).min(POLL);
            if timeout < Duration::from_micros(5) {
                continue;
            }
            if a1_proto::udp::wait_readable(&self.socket, timeout)?
                && let Some((cmd, from)) = self.receive()?
            {
                let now_ns = elapsed_ns();
                // The answer is the state of now (which shows the brake if the watchdog
                // tripped in the silence before this command); the command runs from the next
                // period on.
                self.catch_up(&mut clock, now_ns, shared);
                clock.last_command_ns = Some(now_ns);
                self.accept(&cmd);
                self.emit(from, now_ns)?;
                self.robot.set_braked(false);
                shared.publish(&self.stats);
            }
        }
        Ok(())
    }

    /// Advances the plant through every period that ended by `now_ns` (the robot-side
    /// watchdog judged at each), then refreshes the state; skips ahead when far behind.
    fn catch_up(&mut self, clock: &mut WallClock, now_ns: u64, shared: &Shared) {
        if now_ns < clock.next_deadline_ns {
            return;
        }
        let behind = (now_ns - clock.next_deadline_ns) / self.period_ns;
        if behind > MAX_LAG_PERIODS {
            self.stats.overruns += behind;
            clock.next_deadline_ns += behind * self.period_ns;
        }
        while now_ns >= clock.next_deadline_ns {
            if let (Some(w), Some(last)) = (clock.watchdog_ns, clock.last_command_ns)
                && !self.robot.braked()
                && clock.next_deadline_ns.saturating_sub(last) > w
            {
                self.robot.set_braked(true);
                self.stats.watchdog_trips += 1;
            }
            self.advance();
            clock.next_deadline_ns += self.period_ns;
        }
        self.refresh_state(now_ns);
        shared.publish(&self.stats);
    }

    fn now_lockstep(&self) -> u64 {
        self.robot.ticks() * self.period_ns
    }

    /// One datagram, if a valid command arrived before the socket's timeout; malformed ones
    /// are counted and ignored.
    fn receive(&mut self) -> Result<Option<(LowCmd, SocketAddr)>, MockError> {
        let (len, from) = match self.socket.recv_from(&mut self.recv_buf) {
            Ok(received) => received,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock
                        | ErrorKind::TimedOut
                        | ErrorKind::Interrupted
                        | ErrorKind::ConnectionRefused
                        | ErrorKind::ConnectionReset
                ) =>
            {
                return Ok(None);
            }
            Err(e) => return Err(e.into()),
        };
        match a1_proto::decode_cmd(self.config.robot, &self.recv_buf[..len]) {
            Ok(cmd) => {
                self.stats.commands_received += 1;
                Ok(Some((cmd, from)))
            }
            Err(e) => {
                self.stats.malformed.count(&e);
                Ok(None)
            }
        }
    }

    fn accept(&mut self, cmd: &LowCmd) {
        self.robot.accept(cmd);
    }

    /// One physics period.
    fn advance(&mut self) {
        self.robot.advance();
        self.stats.time_simulated_s = self.robot.plant().time();
    }

    /// Writes the plant's sensors, the tick and the remote into the state.
    fn refresh_state(&mut self, now_ns: u64) {
        let remote = if self.faults.estop(now_ns) {
            Remote {
                buttons: self.faults.spec().estop_buttons,
                ..Remote::default()
            }
            .encode()
        } else {
            [0; 40]
        };
        self.robot.refresh_state(remote);
        if let Some(leg) = self.faults.overheated(now_ns) {
            self.robot
                .report_temperature(leg, crate::faults::OVERHEAT_CELSIUS);
        }
    }

    /// Encodes the latest state and sends it to `to` through the fault injector.
    fn emit(&mut self, to: SocketAddr, now_ns: u64) -> Result<(), MockError> {
        let mut out = Pending {
            due_ns: now_ns,
            len: self.config.robot.state_len(),
            to,
            bytes: [0; MAX_DATAGRAM_LEN],
        };
        a1_proto::encode_state(self.robot.state(), self.config.robot, &mut out.bytes)?;
        let fate: Fate = self.faults.next(now_ns, out.len);
        if fate.dropped {
            self.stats.dropped_by_fault += 1;
            if fate.blacked_out {
                self.stats.blacked_out += 1;
            }
            return Ok(());
        }
        if fate.corrupt {
            // The CRC is the last four bytes; any non-zero xor breaks it.
            out.bytes[out.len - 4] ^= 0x5A;
            self.stats.corrupted += 1;
        }
        if let Some(cut) = fate.truncate_to {
            out.len = cut;
            self.stats.truncated += 1;
        }
        let copies = if fate.duplicate {
            self.stats.duplicated += 1;
            2
        } else {
            1
        };
        if fate.delay_ns > 0 {
            self.stats.delayed += 1;
            out.due_ns = now_ns + fate.delay_ns;
            for _ in 0..copies {
                self.enqueue(out);
            }
            return Ok(());
        }
        if fate.reorder && self.held.is_none() {
            self.stats.reordered += 1;
            self.held = Some(out);
            // The duplicate, if any, goes out now: it is this state's other copy.
            if copies == 2 {
                self.send(&out);
            }
            return Ok(());
        }
        for _ in 0..copies {
            self.send(&out);
        }
        if let Some(held) = self.held.take() {
            self.send(&held);
        }
        Ok(())
    }

    fn enqueue(&mut self, pending: Pending) {
        if self.delayed.len() == OUTBOX_CAPACITY {
            let oldest = self.delayed.remove(0);
            self.send(&oldest);
        }
        let at = self.delayed.partition_point(|p| p.due_ns <= pending.due_ns);
        self.delayed.insert(at, pending);
    }

    /// Sends every delayed datagram due at `now_ns`, earliest first.
    fn flush_due(&mut self, now_ns: u64) {
        let due = self.delayed.partition_point(|p| p.due_ns <= now_ns);
        for k in 0..due {
            let p = self.delayed[k];
            self.send(&p);
        }
        self.delayed.drain(..due);
    }

    fn send(&mut self, p: &Pending) {
        match self.socket.send_to(&p.bytes[..p.len], p.to) {
            Ok(_) => self.stats.states_sent += 1,
            Err(_) => self.stats.send_errors += 1,
        }
    }
}

// Motor slots 12..19 stay zero: `LowState::default_for` leaves them so and nothing writes them.
const _: () = assert!(NUM_MOTORS > NUM_LEG_MOTORS);
