//! UDP endpoints for both sides of the link, on socket2.
//!
//! Both sockets are non-blocking and deliberately not `connect()`ed: a connected UDP socket
//! silently filters other sources in the kernel, uncounted. The PC side instead attaches a
//! socket filter (classic BPF) that accepts only the robot's address and port: a foreign
//! datagram is dropped by the kernel before it takes room in the receive queue, so a flood
//! cannot crowd out the robot's states, and the kernel counts it in the socket's drops
//! ([`Counters::kernel_drops`], also `/proc/net/udp`). Whatever gets past (the filter cannot
//! be attached, or a datagram queued before it was) is checked again by source before
//! decoding and counted as `foreign_source`. `SO_REUSEADDR` stays off, so a second process
//! cannot bind the same port. Send and receive use fixed buffers inside the endpoint and do
//! not allocate.

use crate::{
    DecodeError, EncodeError, EncodeReport, LowCmd, LowState, MAX_DATAGRAM_LEN, Robot, decode_cmd,
    decode_state, encode_cmd, encode_state,
};
use serde::Serialize;
use socket2::{Domain, Protocol, Socket, Type};
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

/// Receive buffer: longer than any valid datagram, so an oversized one shows up as a wrong
/// length instead of being truncated to a valid one.
const RX_BUF_LEN: usize = 2048;
/// Most datagrams one [`PcEndpoint::recv_latest`] reads: a flood cannot stretch a tick
/// without bound; what is left waits for the next call.
pub const MAX_DATAGRAMS_PER_POLL: usize = 64;
/// Longest one [`PcEndpoint::recv_latest`] keeps reading, checked every few datagrams.
pub const RECV_BUDGET: Duration = Duration::from_micros(200);
/// The kernel's receive queue of the PC side: room for a few ticks' worth of a full-rate
/// burst, so the robot's next state is not the datagram the kernel has to drop.
const PC_RECV_BUFFER_BYTES: usize = 1 << 20;

/// Traffic counters of one endpoint (monotonic since bind).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Datagrams sent successfully.
    pub sent: u64,
    /// Valid datagrams received from the expected peer.
    pub received: u64,
    /// Datagrams of the wrong length for the expected kind.
    pub wrong_length: u64,
    pub bad_crc: u64,
    pub bad_flag: u64,
    /// Go1 datagrams not starting with FE EF.
    pub bad_head: u64,
    /// Datagrams from another address than the expected peer (dropped unread).
    pub foreign_source: u64,
    /// Failed or short sends.
    pub send_errors: u64,
    /// PC side: `recv_latest` calls that found no new valid state.
    pub missed_states: u64,
    /// Receive errors other than "nothing queued".
    pub recv_errors: u64,
    /// Sends in which at least one value was limited.
    pub limited_sends: u64,
    /// PC side: `recv_latest` calls that stopped at the datagram or time bound with more
    /// possibly queued (a flood).
    pub recv_bound_hits: u64,
    /// PC side: valid states read but not returned because a newer one (by the robot's
    /// `tick`, or by arrival where the robot does not fill it) came in the same call.
    pub superseded: u64,
    /// PC side: datagrams the kernel dropped for this socket: refused by the source filter
    /// (foreign) or with the receive queue full (`SO_MEMINFO`; 0 where not available).
    pub kernel_drops: u64,
}

impl Counters {
    fn count_decode_error(&mut self, e: &DecodeError) {
        match e {
            DecodeError::WrongLength { .. } => self.wrong_length += 1,
            DecodeError::BadCrc { .. } => self.bad_crc += 1,
            DecodeError::BadLevelFlag { .. } => self.bad_flag += 1,
            DecodeError::BadHead { .. } => self.bad_head += 1,
        }
    }
}

/// A send that did not happen.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    #[error("cannot encode: {0}")]
    Encode(#[from] EncodeError),
    #[error("send failed: {0}")]
    Io(#[from] io::Error),
    #[error("short send: {sent} of {len} bytes")]
    Short { sent: usize, len: usize },
}

fn bind_socket(local: SocketAddr) -> io::Result<UdpSocket> {
    let socket = Socket::new(Domain::for_address(local), Type::DGRAM, Some(Protocol::UDP))?;
    socket.set_reuse_address(false)?;
    socket.set_nonblocking(true)?;
    socket.bind(&local.into())?;
    Ok(socket.into())
}

/// The classic BPF program that accepts only datagrams from `robot` (source address and
/// port); `None` for an IPv4-mapped IPv6 address (its datagrams carry an IPv4 header on an
/// IPv6 socket, which this program does not look for). A socket filter on UDP sees the
/// datagram from its UDP header on; the IP header is at `SKF_NET_OFF`.
pub fn source_filter(robot: SocketAddr) -> Option<Vec<libc::sock_filter>> {
    const LD_W_ABS: u16 = (libc::BPF_LD | libc::BPF_W | libc::BPF_ABS) as u16;
    const LD_H_ABS: u16 = (libc::BPF_LD | libc::BPF_H | libc::BPF_ABS) as u16;
    const JEQ_K: u16 = (libc::BPF_JMP | libc::BPF_JEQ | libc::BPF_K) as u16;
    const RET_K: u16 = (libc::BPF_RET | libc::BPF_K) as u16;
    let net = |offset: u32| (libc::SKF_NET_OFF as u32).wrapping_add(offset);
    let words: Vec<(u32, u32)> = match robot.ip() {
        std::net::IpAddr::V4(a) => vec![(net(12), u32::from(a))],
        std::net::IpAddr::V6(a) if a.to_ipv4_mapped().is_some() => return None,
        std::net::IpAddr::V6(a) => a
            .octets()
            .chunks_exact(4)
            .enumerate()
            .map(|(i, w)| {
                let word = u32::from_be_bytes([w[0], w[1], w[2], w[3]]);
                (net(8 + 4 * i as u32), word)
            })
            .collect(),
    };
    let op = |code: u16, jt: u8, jf: u8, k: u32| libc::sock_filter { code, jt, jf, k };
    // Each check jumps to the refusal, the last instruction, when it fails.
    let checks = words.len() + 1;
    let mut program = Vec::with_capacity(2 * checks + 2);
    for (i, (offset, value)) in words.into_iter().enumerate() {
        let to_refusal = (2 * (checks - i) - 1) as u8;
        program.push(op(LD_W_ABS, 0, 0, offset));
        program.push(op(JEQ_K, 0, to_refusal, value));
    }
    program.push(op(LD_H_ABS, 0, 0, 0));
    program.push(op(JEQ_K, 0, 1, u32::from(robot.port())));
    program.push(op(RET_K, 0, 0, u32::MAX));
    program.push(op(RET_K, 0, 0, 0));
    Some(program)
}

/// The socket's kernel drop counter (`SO_MEMINFO`), if the kernel tells it.
fn kernel_drops(socket: &UdpSocket) -> Option<u64> {
    use std::os::fd::AsRawFd;
    const VARS: usize = libc::SK_MEMINFO_DROPS as usize + 1;
    let mut info = [0u32; VARS];
    let mut len = std::mem::size_of_val(&info) as libc::socklen_t;
    // SAFETY: the buffer and its length are valid for the call; the kernel writes at most
    // `len` bytes and reports how many.
    let rc = unsafe {
        libc::getsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_MEMINFO,
            info.as_mut_ptr().cast(),
            &mut len,
        )
    };
    (rc == 0 && len as usize >= std::mem::size_of_val(&info))
        .then(|| u64::from(info[libc::SK_MEMINFO_DROPS as usize]))
}

/// Waits until `socket` has a datagram (or an error) queued, up to `timeout`; `Ok(false)`
/// when the time ran out or a signal came first. ppoll waits on a high-resolution timer,
/// where a socket's receive timeout (SO_RCVTIMEO) counts scheduler ticks: on a 250 Hz kernel
/// a 0.3 ms receive timeout takes 8 ms.
pub fn wait_readable(socket: &impl AsRawFd, timeout: Duration) -> io::Result<bool> {
    let mut fd = libc::pollfd {
        fd: socket.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask.
    let rc = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
    if rc < 0 {
        let e = io::Error::last_os_error();
        return if e.kind() == io::ErrorKind::Interrupted {
            Ok(false)
        } else {
            Err(e)
        };
    }
    Ok(rc > 0)
}

fn is_nothing_queued(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

fn send_datagram(
    socket: &UdpSocket,
    bytes: &[u8],
    to: SocketAddr,
    counters: &mut Counters,
) -> Result<(), SendError> {
    match socket.send_to(bytes, to) {
        Ok(n) if n == bytes.len() => {
            counters.sent += 1;
            Ok(())
        }
        Ok(n) => {
            counters.send_errors += 1;
            Err(SendError::Short {
                sent: n,
                len: bytes.len(),
            })
        }
        Err(e) => {
            counters.send_errors += 1;
            Err(SendError::Io(e))
        }
    }
}

/// The PC side: sends commands to one robot address and keeps the newest valid state.
#[derive(Debug)]
pub struct PcEndpoint {
    socket: UdpSocket,
    robot: SocketAddr,
    robot_kind: Robot,
    kernel_filter: bool,
    counters: Counters,
    tx: [u8; MAX_DATAGRAM_LEN],
    rx: [u8; RX_BUF_LEN],
}

impl PcEndpoint {
    /// Binds `local` (e.g. 0.0.0.0:8080 or 127.0.0.1:0) to talk to `robot` (e.g.
    /// 192.168.123.10:8007). Only datagrams whose source is exactly `robot` are accepted: the
    /// kernel's source filter refuses the others when it can be attached
    /// ([`Self::kernel_filter`]), the source check before decoding in any case.
    pub fn bind(local: SocketAddr, robot: SocketAddr, robot_kind: Robot) -> io::Result<Self> {
        let mut endpoint = Self::bind_without_kernel_filter(local, robot, robot_kind)?;
        if let Some(program) = source_filter(robot) {
            // Best effort, like the buffer: without it the source check below still holds.
            endpoint.kernel_filter = socket2::SockRef::from(&endpoint.socket)
                .attach_filter(&program)
                .is_ok();
        }
        Ok(endpoint)
    }

    /// [`Self::bind`] without the kernel's source filter: foreign datagrams reach the socket's
    /// queue and are counted and dropped by the source check (tests of that check).
    pub fn bind_without_kernel_filter(
        local: SocketAddr,
        robot: SocketAddr,
        robot_kind: Robot,
    ) -> io::Result<Self> {
        let socket = bind_socket(local)?;
        // Best effort: the kernel caps it at net.core.rmem_max (unprivileged).
        let _ = socket2::SockRef::from(&socket).set_recv_buffer_size(PC_RECV_BUFFER_BYTES);
        Ok(PcEndpoint {
            socket,
            robot,
            robot_kind,
            kernel_filter: false,
            counters: Counters::default(),
            tx: [0; MAX_DATAGRAM_LEN],
            rx: [0; RX_BUF_LEN],
        })
    }

    /// Whether the kernel refuses foreign datagrams before they are queued.
    pub fn kernel_filter(&self) -> bool {
        self.kernel_filter
    }

    /// Encodes and sends one command. Limited values are in the report (and counted in
    /// `limited_sends`); encode errors send nothing.
    pub fn send(&mut self, cmd: &LowCmd) -> Result<EncodeReport, SendError> {
        let report = match encode_cmd(cmd, self.robot_kind, &mut self.tx) {
            Ok(r) => r,
            Err(e) => {
                self.counters.send_errors += 1;
                return Err(e.into());
            }
        };
        let len = self.robot_kind.cmd_len();
        send_datagram(
            &self.socket,
            &self.tx[..len],
            self.robot,
            &mut self.counters,
        )?;
        if report.any_limited() {
            self.counters.limited_sends += 1;
        }
        Ok(report)
    }

    /// Reads the queued datagrams, at most [`MAX_DATAGRAMS_PER_POLL`] and for at most
    /// [`RECV_BUDGET`], and returns the newest valid state from the robot, or `None`
    /// (counted in `missed_states`) if none arrived since the last call. Newest is by the
    /// robot's own clock: a late or replayed state read after a newer one does not hide it.
    /// Foreign datagrams are dropped before decoding; invalid ones are counted and dropped.
    pub fn recv_latest(&mut self) -> Option<LowState> {
        let mut newest = None;
        let started = Instant::now();
        for n in 0.. {
            if n == MAX_DATAGRAMS_PER_POLL || (n % 8 == 7 && started.elapsed() > RECV_BUDGET) {
                self.counters.recv_bound_hits += 1;
                break;
            }
            match self.socket.recv_from(&mut self.rx) {
                Ok((len, from)) => {
                    if from != self.robot {
                        self.counters.foreign_source += 1;
                        continue;
                    }
                    match decode_state(self.robot_kind, &self.rx[..len]) {
                        Ok(s) => {
                            self.counters.received += 1;
                            match &newest {
                                Some(kept) if !is_at_least_as_new(&s, kept) => {
                                    self.counters.superseded += 1
                                }
                                Some(_) => {
                                    self.counters.superseded += 1;
                                    newest = Some(s);
                                }
                                None => newest = Some(s),
                            }
                        }
                        Err(e) => self.counters.count_decode_error(&e),
                    }
                }
                Err(e) if is_nothing_queued(&e) => break,
                Err(_) => {
                    self.counters.recv_errors += 1;
                    break;
                }
            }
        }
        if newest.is_none() {
            self.counters.missed_states += 1;
        }
        newest
    }

    /// The counters; `kernel_drops` is read from the kernel on each call (one system call).
    pub fn counters(&self) -> Counters {
        Counters {
            kernel_drops: kernel_drops(&self.socket).unwrap_or(0),
            ..self.counters
        }
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn robot_addr(&self) -> SocketAddr {
        self.robot
    }

    pub fn robot_kind(&self) -> Robot {
        self.robot_kind
    }
}

/// Whether `s` is at least as new as `kept` by the robot's `tick` (wrap-aware); a robot that
/// leaves `tick` at zero is judged by arrival, so the later one wins.
fn is_at_least_as_new(s: &LowState, kept: &LowState) -> bool {
    // Equal ticks (also a robot that leaves `tick` at zero): the later arrival wins.
    s.tick.wrapping_sub(kept.tick) as i32 >= 0
}

/// The robot side (emulators, simulators, tests): receives commands and answers with states.
#[derive(Debug)]
pub struct RobotEndpoint {
    socket: UdpSocket,
    robot_kind: Robot,
    peer_filter: Option<SocketAddr>,
    counters: Counters,
    tx: [u8; MAX_DATAGRAM_LEN],
    rx: [u8; RX_BUF_LEN],
}

impl RobotEndpoint {
    /// Binds `listen` (e.g. 127.0.0.1:8007) and accepts commands from any source until
    /// [`RobotEndpoint::set_peer_filter`] restricts it.
    pub fn bind(listen: SocketAddr, robot_kind: Robot) -> io::Result<Self> {
        Ok(RobotEndpoint {
            socket: bind_socket(listen)?,
            robot_kind,
            peer_filter: None,
            counters: Counters::default(),
            tx: [0; MAX_DATAGRAM_LEN],
            rx: [0; RX_BUF_LEN],
        })
    }

    /// Accept commands only from `peer` (others count as `foreign_source`), or from anyone.
    pub fn set_peer_filter(&mut self, peer: Option<SocketAddr>) {
        self.peer_filter = peer;
    }

    /// Returns the next valid command and its source. Invalid and foreign datagrams are
    /// counted and skipped. `None` for the timeout: returns `Ok(None)` at once if nothing is
    /// queued; `Some(t)`: waits up to `t`, then `Ok(None)`.
    pub fn recv_cmd(
        &mut self,
        timeout: Option<Duration>,
    ) -> io::Result<Option<(LowCmd, SocketAddr)>> {
        let deadline = timeout.map(|t| Instant::now() + t);
        loop {
            match self.socket.recv_from(&mut self.rx) {
                Ok((n, from)) => {
                    if self.peer_filter.is_some_and(|p| p != from) {
                        self.counters.foreign_source += 1;
                        continue;
                    }
                    match decode_cmd(self.robot_kind, &self.rx[..n]) {
                        Ok(cmd) => {
                            self.counters.received += 1;
                            return Ok(Some((cmd, from)));
                        }
                        Err(e) => self.counters.count_decode_error(&e),
                    }
                }
                Err(e) if is_nothing_queued(&e) => {
                    let left = deadline.map_or(Duration::ZERO, |d| {
                        d.saturating_duration_since(Instant::now())
                    });
                    if left.is_zero() {
                        return Ok(None);
                    }
                    if let Err(e) = wait_readable(&self.socket, left) {
                        self.counters.recv_errors += 1;
                        return Err(e);
                    }
                }
                Err(e) => {
                    self.counters.recv_errors += 1;
                    return Err(e);
                }
            }
        }
    }

    /// Encodes and sends one state to `to`; `tau_est` values out of range are limited and
    /// reported.
    pub fn send_state(
        &mut self,
        state: &LowState,
        to: SocketAddr,
    ) -> Result<EncodeReport, SendError> {
        let report = match encode_state(state, self.robot_kind, &mut self.tx) {
            Ok(r) => r,
            Err(e) => {
                self.counters.send_errors += 1;
                return Err(e.into());
            }
        };
        let len = self.robot_kind.state_len();
        send_datagram(&self.socket, &self.tx[..len], to, &mut self.counters)?;
        if report.any_limited() {
            self.counters.limited_sends += 1;
        }
        Ok(report)
    }

    /// Sends arbitrary bytes (fault injection: corrupt, short, foreign-format datagrams).
    pub fn send_raw(&mut self, bytes: &[u8], to: SocketAddr) -> Result<(), SendError> {
        send_datagram(&self.socket, bytes, to, &mut self.counters)
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn robot_kind(&self) -> Robot {
        self.robot_kind
    }
}
