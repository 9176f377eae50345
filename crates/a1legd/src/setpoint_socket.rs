//! The setpoint socket's service (the format is [`a1legd_api::setpoint_wire`]): a Unix
//! datagram socket beside the status socket on which a local planner, MPC or policy streams
//! joint setpoints to the loop without ROS ([`PathSource::Local`]).
//!
//! Its own plain thread blocks in `recv` (with a timeout, so that it notices when to stop)
//! and, for each datagram, takes its arrival time on the loop's clock first, then decodes
//! it, checks it against the [`SetpointLimits`] and offers it to the loop's ring without
//! waiting. Nothing is answered: what was taken, refused (by reason) or found no room in the
//! ring is counted for the status. Each refusal reason is logged once, the rest only
//! counted: a client sending at 1 kHz must not turn a mistake into 1000 log lines a second.
//!
//! The socket is created with mode 0660 like the status socket (whoever may use that may
//! stream here), a stale socket file from a crashed run is replaced, a live one is refused,
//! and a file that is not a socket is left alone and refused.

use a1legd_api::setpoint_wire::{self, MAX_DATAGRAM_BYTES, SetpointDatagram};
use leg_loop::names::{PathSource, SetpointRefusal};
use leg_loop::stream::{SETPOINT_REFUSALS, SetpointLimits, SetpointSample, SetpointSender};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// How long a receive waits before the thread looks whether it should stop.
pub const RECEIVE_TIMEOUT: Duration = Duration::from_millis(50);
/// Receive buffer: room for any valid datagram and more, so a longer one is seen as too
/// long (it is cut to this, and refused).
const RECEIVE_BYTES: usize = 512;
const WHAT: &str = "setpoint socket";

/// Why the setpoint socket could not start.
#[derive(Debug, thiserror::Error)]
pub enum SetpointSocketError {
    #[error(transparent)]
    Socket(#[from] crate::socket_file::SocketFileError),
    #[error("cannot set the receive timeout of the setpoint socket {path}: {source}")]
    Timeout {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot start the setpoint socket's thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// What the service needs from the daemon.
pub struct SetpointSocketConfig {
    pub socket_path: PathBuf,
    /// What a point may ask of the legs; a point beyond is refused here, before the loop.
    pub limits: SetpointLimits,
    /// The loop's ring for [`PathSource::Local`].
    pub sender: SetpointSender,
}

pub use a1legd_api::status::SetpointSocketCounters;

fn refusal_index(reason: SetpointRefusal) -> usize {
    // The enum's values are declared in the order of ALL.
    reason as usize
}

/// The live counters, shared between the socket's thread and the status.
#[derive(Debug, Default)]
pub struct SetpointSocketStats {
    received: AtomicU64,
    accepted: AtomicU64,
    refused: AtomicU64,
    by_reason: [AtomicU64; SETPOINT_REFUSALS],
    sequence_gaps: AtomicU64,
    ring_full: AtomicU64,
    receive_errors: AtomicU64,
    last_refusal: Mutex<Option<String>>,
}

impl crate::status::StatusPart for SetpointSocketStats {
    fn report(&self, response: &mut a1legd_api::status::Response) {
        response.local_setpoints = Some(self.counters());
    }
}

impl SetpointSocketStats {
    /// The counters now.
    pub fn counters(&self) -> SetpointSocketCounters {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        SetpointSocketCounters {
            received: get(&self.received),
            accepted: get(&self.accepted),
            refused: get(&self.refused),
            by_reason: SetpointRefusal::ALL
                .iter()
                .zip(&self.by_reason)
                .map(|(r, n)| (r.as_str().to_string(), get(n)))
                .filter(|(_, n)| *n > 0)
                .collect(),
            sequence_gaps: get(&self.sequence_gaps),
            ring_full: get(&self.ring_full),
            receive_errors: get(&self.receive_errors),
            last_refusal: self.last_refusal_text().clone(),
        }
    }

    fn last_refusal_text(&self) -> std::sync::MutexGuard<'_, Option<String>> {
        // Only a string is behind the lock: a panic while holding it leaves nothing torn.
        self.last_refusal
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

fn count(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// The running service. Dropping it (or [`SetpointSocket::stop`]) stops the thread and
/// removes the socket file.
pub struct SetpointSocket {
    path: PathBuf,
    stopping: Arc<AtomicBool>,
    stats: Arc<SetpointSocketStats>,
    thread: Option<JoinHandle<()>>,
}

impl SetpointSocket {
    /// Binds the socket and starts serving on a new thread.
    pub fn start(config: SetpointSocketConfig) -> Result<SetpointSocket, SetpointSocketError> {
        let path = config.socket_path.clone();
        let socket = crate::socket_file::bind_datagram(&path, WHAT)?;
        let cleanup = |e| {
            let _ = std::fs::remove_file(&path);
            e
        };
        socket
            .set_read_timeout(Some(RECEIVE_TIMEOUT))
            .map_err(|source| {
                cleanup(SetpointSocketError::Timeout {
                    path: path.clone(),
                    source,
                })
            })?;
        let stopping = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(SetpointSocketStats::default());
        let mut handler = Handler::new(config.limits, config.sender, stats.clone());
        let thread = {
            let stopping = stopping.clone();
            std::thread::Builder::new()
                .name("a1legd-setpoints".into())
                .stack_size(crate::rt::STATUS_THREAD_STACK)
                .spawn(move || serve(&socket, &mut handler, &stopping))
                .map_err(|e| cleanup(SetpointSocketError::Thread(e)))?
        };
        Ok(SetpointSocket {
            path,
            stopping,
            stats,
            thread: Some(thread),
        })
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The live counters (for the status).
    pub fn stats(&self) -> Arc<SetpointSocketStats> {
        self.stats.clone()
    }

    /// Stops serving (within [`RECEIVE_TIMEOUT`]) and removes the socket file.
    pub fn stop(mut self) {
        self.shut_down();
    }

    fn shut_down(&mut self) {
        let stopping = &self.stopping;
        let wake = || stopping.store(true, Ordering::Release);
        if crate::socket_file::end_serving(self.thread.take(), &self.path, wake) {
            tracing::info!(counters = ?self.stats.counters(), "setpoint socket closed");
        }
    }
}

impl Drop for SetpointSocket {
    fn drop(&mut self) {
        self.shut_down();
    }
}

fn serve(socket: &UnixDatagram, handler: &mut Handler, stopping: &AtomicBool) {
    let mut buf = [0u8; RECEIVE_BYTES];
    while !stopping.load(Ordering::Acquire) {
        match socket.recv(&mut buf) {
            Ok(len) => {
                // Before anything else: the loop measures the latency from here.
                let arrival_ns = crate::rt::monotonic_ns();
                handler.handle(&buf[..len], arrival_ns);
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) => {}
            Err(e) => {
                count(&handler.stats.receive_errors);
                if !handler.receive_error_logged {
                    handler.receive_error_logged = true;
                    tracing::warn!(
                        error = %e,
                        "setpoint socket receive failed (further failures are counted, not logged)"
                    );
                }
                // No datagram: back off instead of spinning.
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

/// Turns datagrams into samples for the loop, and counts what became of each.
struct Handler {
    limits: SetpointLimits,
    sender: SetpointSender,
    stats: Arc<SetpointSocketStats>,
    last_sequence: Option<u32>,
    /// Which refusal reasons were logged (each once).
    logged: [bool; SETPOINT_REFUSALS],
    ring_full_logged: bool,
    receive_error_logged: bool,
}

impl Handler {
    fn new(
        limits: SetpointLimits,
        sender: SetpointSender,
        stats: Arc<SetpointSocketStats>,
    ) -> Self {
        Handler {
            limits,
            sender,
            stats,
            last_sequence: None,
            logged: [false; SETPOINT_REFUSALS],
            ring_full_logged: false,
            receive_error_logged: false,
        }
    }

    fn handle(&mut self, bytes: &[u8], arrival_ns: u64) {
        count(&self.stats.received);
        let datagram = match setpoint_wire::decode(bytes) {
            Ok(d) => d,
            Err(e) => {
                let text = if bytes.len() > MAX_DATAGRAM_BYTES {
                    // Cut by the receive buffer, so its length may be more than was read.
                    format!(
                        "a setpoint datagram of {} bytes{}; the longest is {MAX_DATAGRAM_BYTES}",
                        bytes.len(),
                        if bytes.len() == RECEIVE_BYTES {
                            " or more"
                        } else {
                            ""
                        }
                    )
                } else {
                    e.to_string()
                };
                self.refuse(SetpointRefusal::BadMessage, text);
                return;
            }
        };
        if let Some(last) = self.last_sequence
            && datagram.sequence != last.wrapping_add(1)
        {
            count(&self.stats.sequence_gaps);
        }
        self.last_sequence = Some(datagram.sequence);
        let sample = sample_of(&datagram, arrival_ns);
        if let Err(reason) = self.limits.check(&sample) {
            let text = format!("setpoint sequence {}: {reason}", datagram.sequence);
            self.refuse(reason, text);
            return;
        }
        if self.sender.offer(sample) {
            count(&self.stats.accepted);
        } else {
            count(&self.stats.ring_full);
            if !self.ring_full_logged {
                self.ring_full_logged = true;
                tracing::warn!(
                    "setpoint socket: the loop's ring is full, points dropped (the loop is not \
                     taking them, or they come faster than it ticks; further drops are counted, \
                     not logged)"
                );
            }
        }
    }

    fn refuse(&mut self, reason: SetpointRefusal, text: String) {
        count(&self.stats.refused);
        count(&self.stats.by_reason[refusal_index(reason)]);
        let logged = &mut self.logged[refusal_index(reason)];
        if !*logged {
            *logged = true;
            tracing::warn!(
                %reason,
                detail = %text,
                "setpoint refused (further refusals for this reason are counted, not logged)"
            );
        }
        *self.stats.last_refusal_text() = Some(text);
    }
}

fn sample_of(d: &SetpointDatagram, arrival_ns: u64) -> SetpointSample {
    SetpointSample {
        source: PathSource::Local,
        arrival_ns,
        after_ns: u64::from(d.after_us) * 1000,
        legs: d.legs,
        q: d.q,
        dq: d.dq,
        ddq: d.ddq,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::socket_file::SocketFileError;
    use a1legd_api::setpoint_wire::encode;
    use leg_loop::stream::{
        MAX_AHEAD_NS, ROBOT_JOINTS, SETPOINT_RING, SetpointReceiver, setpoint_channel,
    };
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    use std::os::unix::net::UnixListener;
    use std::time::Instant;

    /// FR, FL and RL driven; RR not.
    fn limits() -> SetpointLimits {
        SetpointLimits {
            driven: [true, true, false, true],
            joint_limits: [[(-0.8, 0.8), (-1.0, 4.2), (-2.7, -0.9)]; 4],
            band: 0.05,
            max_velocity: 6.0,
            max_acceleration: 60.0,
        }
    }

    fn good(sequence: u32) -> SetpointDatagram {
        let mut q = [0.0; ROBOT_JOINTS];
        for leg in 0..4 {
            q[3 * leg..3 * leg + 3].copy_from_slice(&[0.0, 0.7, -1.5]);
        }
        SetpointDatagram {
            sequence,
            legs: [true, false, false, false],
            after_us: 0,
            q,
            dq: None,
            ddq: None,
        }
    }

    struct Fixture {
        socket: Option<SetpointSocket>,
        path: PathBuf,
        receiver: SetpointReceiver,
        client: UnixDatagram,
        // Last: the directory goes after the socket has stopped.
        _dir: tempfile::TempDir,
    }

    impl Fixture {
        fn start() -> Fixture {
            let dir = tempfile::Builder::new()
                .prefix("setpoints")
                .tempdir()
                .unwrap();
            let path = setpoint_wire::socket_beside(&dir.path().join("status.sock"));
            let (sender, receiver) = setpoint_channel();
            let socket = SetpointSocket::start(SetpointSocketConfig {
                socket_path: path.clone(),
                limits: limits(),
                sender,
            })
            .unwrap();
            Fixture {
                socket: Some(socket),
                path,
                receiver,
                client: UnixDatagram::unbound().unwrap(),
                _dir: dir,
            }
        }

        fn send(&self, bytes: &[u8]) {
            self.client.send_to(bytes, &self.path).unwrap();
        }

        fn counters(&self) -> SetpointSocketCounters {
            self.socket.as_ref().unwrap().stats().counters()
        }

        /// The counters once every datagram received so far has been handled and `done`
        /// holds of them.
        fn wait_for(
            &self,
            done: impl Fn(&SetpointSocketCounters) -> bool,
        ) -> SetpointSocketCounters {
            let deadline = Instant::now() + Duration::from_secs(10);
            loop {
                let c = self.counters();
                if c.accepted + c.refused + c.ring_full == c.received && done(&c) {
                    return c;
                }
                assert!(Instant::now() < deadline, "timed out at {c:?}");
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }

    #[test]
    fn a_valid_datagram_reaches_the_loop_with_its_arrival_time() {
        let mut f = Fixture::start();
        let meta = std::fs::symlink_metadata(&f.path).unwrap();
        assert!(meta.file_type().is_socket());
        assert_eq!(meta.permissions().mode() & 0o777, 0o660);
        assert_eq!(f.path.file_name().unwrap(), "setpoints.sock");

        let mut d = good(41);
        d.legs = [true, true, false, false];
        d.after_us = 20_000;
        d.dq = Some([0.5; ROBOT_JOINTS]);
        d.ddq = Some([-2.0; ROBOT_JOINTS]);
        let before = crate::rt::monotonic_ns();
        f.send(&encode(&d));
        let c = f.wait_for(|c| c.accepted == 1);
        let after = crate::rt::monotonic_ns();
        assert_eq!(c.received, 1);
        assert_eq!(c.refused, 0);
        assert_eq!(c.last_refusal, None);
        let s = f.receiver.pop().expect("the sample is in the ring");
        assert!(f.receiver.pop().is_none());
        assert_eq!(s.source, PathSource::Local);
        assert!(
            (before..=after).contains(&s.arrival_ns),
            "{before} {} {after}",
            s.arrival_ns
        );
        assert_eq!(s.after_ns, 20_000_000);
        assert_eq!(s.legs, d.legs);
        // The legs not carried come as zeros, the others as sent.
        assert_eq!(s.q[..6], d.q[..6]);
        assert_eq!(s.q[6..], [0.0; 6]);
        assert_eq!(s.dq.unwrap()[..6], [0.5; 6]);
        assert_eq!(s.ddq.unwrap()[..6], [-2.0; 6]);

        // Stopping is prompt and takes the file away.
        let t = Instant::now();
        f.socket.take().unwrap().stop();
        assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
        assert!(!f.path.exists());
    }

    #[test]
    fn each_bad_datagram_is_counted_by_its_reason_and_kept_from_the_loop() {
        let mut f = Fixture::start();
        let valid = encode(&good(0));
        let with_byte = |at: usize, value: u8| {
            let mut b = valid.clone();
            b[at] = value;
            b
        };
        let with = |change: &dyn Fn(&mut SetpointDatagram)| {
            let mut d = good(0);
            change(&mut d);
            encode(&d)
        };
        let bad_messages: Vec<Vec<u8>> = vec![
            Vec::new(),
            b"estop".to_vec(),
            valid[..111].to_vec(),
            [valid.as_slice(), &[0; 600]].concat(),
            with_byte(0, b'B'),
            with_byte(4, 9),
            with_byte(5, 0x80),
            with_byte(6, 0),
            with_byte(7, 1),
        ];
        for b in &bad_messages {
            f.send(b);
        }
        let c = f.wait_for(|c| c.received == bad_messages.len() as u64);
        assert_eq!(
            c.refused_for(SetpointRefusal::BadMessage),
            bad_messages.len() as u64
        );
        assert_eq!(
            c.last_refusal.as_deref(),
            Some("reserved byte 0x01 in a setpoint datagram (must be 0)")
        );

        f.send(&[valid.as_slice(), &[0; 600]].concat());
        let c = f.wait_for(|c| c.received == bad_messages.len() as u64 + 1);
        assert_eq!(
            c.last_refusal.as_deref(),
            Some("a setpoint datagram of 512 bytes or more; the longest is 304")
        );

        let beyond: Vec<(SetpointRefusal, Vec<u8>)> = vec![
            (SetpointRefusal::NotDriven, with(&|d| d.legs[2] = true)),
            (SetpointRefusal::PositionLimit, with(&|d| d.q[1] = 4.2)),
            (SetpointRefusal::NonFinite, with(&|d| d.q[0] = f64::NAN)),
            (
                SetpointRefusal::VelocityLimit,
                with(&|d| d.dq = Some([6.5; ROBOT_JOINTS])),
            ),
            (
                SetpointRefusal::AccelerationLimit,
                with(&|d| {
                    d.dq = Some([0.0; ROBOT_JOINTS]);
                    d.ddq = Some([-61.0; ROBOT_JOINTS]);
                }),
            ),
            (
                SetpointRefusal::TooFarAhead,
                with(&|d| d.after_us = (MAX_AHEAD_NS / 1000 + 1) as u32),
            ),
        ];
        let before = f.counters().received;
        for (_, b) in &beyond {
            f.send(b);
        }
        let c = f.wait_for(|c| c.received == before + beyond.len() as u64);
        for (reason, _) in &beyond {
            assert_eq!(c.refused_for(*reason), 1, "{reason}");
        }
        assert_eq!(c.refused, c.received);
        assert_eq!(c.accepted, 0);
        assert_eq!(
            c.last_refusal.as_deref(),
            Some("setpoint sequence 0: too_far_ahead")
        );
        assert!(
            f.receiver.pop().is_none(),
            "nothing refused reaches the loop"
        );

        // And a good one still does.
        f.send(&valid);
        f.wait_for(|c| c.accepted == 1);
        assert!(f.receiver.pop().is_some());
    }

    #[test]
    fn sequence_gaps_are_counted_and_the_points_used() {
        let mut f = Fixture::start();
        // 3 and 4 lost, then the client restarts at 0, and the counter wraps.
        for sequence in [1, 2, 5, 6, 0, u32::MAX, 0] {
            f.send(&encode(&good(sequence)));
        }
        let c = f.wait_for(|c| c.received == 7);
        assert_eq!(c.sequence_gaps, 3);
        assert_eq!(c.accepted, 7);
        assert_eq!(std::iter::from_fn(|| f.receiver.pop()).count(), 7);
    }

    #[test]
    fn a_flood_neither_blocks_the_socket_nor_loses_count() {
        let mut f = Fixture::start();
        const FLOOD: u64 = 10_000;
        // Nobody takes from the ring: it fills, and the rest are counted, not waited for.
        let valid = encode(&good(0));
        let t = Instant::now();
        for i in 0..FLOOD {
            let mut b = valid.clone();
            b[8..12].copy_from_slice(&(i as u32).to_le_bytes());
            if i % 10 == 9 {
                b[7] = 1;
            }
            f.send(&b);
        }
        let c = f.wait_for(|c| c.received == FLOOD);
        assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
        assert_eq!(c.refused, FLOOD / 10);
        assert_eq!(c.accepted, SETPOINT_RING as u64);
        assert_eq!(c.ring_full, FLOOD - FLOOD / 10 - SETPOINT_RING as u64);
        assert_eq!(c.accepted + c.refused + c.ring_full, c.received);
        // A refused datagram's sequence is not read: each one leaves a gap.
        assert_eq!(c.sequence_gaps, FLOOD / 10 - 1);
        assert_eq!(
            std::iter::from_fn(|| f.receiver.pop()).count(),
            SETPOINT_RING
        );
        // With room again, points are taken again.
        f.send(&valid);
        f.wait_for(|c| c.accepted == SETPOINT_RING as u64 + 1);
    }

    fn config_for(path: &Path) -> SetpointSocketConfig {
        SetpointSocketConfig {
            socket_path: path.to_path_buf(),
            limits: limits(),
            sender: setpoint_channel().0,
        }
    }

    #[test]
    fn a_stale_socket_is_replaced_a_live_one_and_other_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(setpoint_wire::SOCKET_NAME);
        // Left by a crashed run: a datagram socket bound, then closed; or a stream socket.
        for stale in ["datagram", "stream"] {
            if stale == "datagram" {
                drop(UnixDatagram::bind(&path).unwrap());
            } else {
                drop(UnixListener::bind(&path).unwrap());
            }
            assert!(path.exists());
            let service = SetpointSocket::start(config_for(&path)).unwrap();
            // A second daemon is refused and leaves the first one serving.
            let err = SetpointSocket::start(config_for(&path)).err().unwrap();
            assert!(
                matches!(
                    err,
                    SetpointSocketError::Socket(SocketFileError::InUse { .. })
                ),
                "{stale}: {err}"
            );
            assert!(err.to_string().contains("already running"), "{err}");
            assert!(crate::socket_file::datagram_serving(&path).unwrap());
            service.stop();
            assert!(!path.exists());
        }

        // A live socket of another kind is not ours to remove.
        let listener = UnixListener::bind(&path).unwrap();
        let err = SetpointSocket::start(config_for(&path)).err().unwrap();
        assert!(
            matches!(
                err,
                SetpointSocketError::Socket(SocketFileError::Probe { .. })
            ),
            "{err}"
        );
        drop(listener);
        std::fs::remove_file(&path).unwrap();

        std::fs::write(&path, "keep me").unwrap();
        let err = SetpointSocket::start(config_for(&path)).err().unwrap();
        assert!(
            matches!(
                err,
                SetpointSocketError::Socket(SocketFileError::NotASocket { .. })
            ),
            "{err}"
        );
        assert!(err.to_string().contains("not a socket"), "{err}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "keep me");

        let missing = dir.path().join("no-such-dir").join("setpoints.sock");
        let err = SetpointSocket::start(config_for(&missing)).err().unwrap();
        assert!(
            matches!(
                err,
                SetpointSocketError::Socket(SocketFileError::MissingDirectory { .. })
            ),
            "{err}"
        );
    }

    #[test]
    fn refusal_counters_are_indexed_as_all() {
        for (i, r) in SetpointRefusal::ALL.iter().enumerate() {
            assert_eq!(refusal_index(*r), i, "{r}");
        }
    }
}
