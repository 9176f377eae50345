//! A loopback client: a plain UDP socket and the a1-proto codec, counting what it rejects.

#![allow(dead_code)]

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use a1_proto::{DecodeError, LowCmd, LowState, MAX_DATAGRAM_LEN, MotorCmd, Robot};

/// Long enough for any answer on a loaded machine.
pub const ANSWER: Duration = Duration::from_secs(5);
/// How long to wait before concluding that nothing comes.
pub const SILENCE: Duration = Duration::from_millis(150);

pub struct Client {
    pub socket: UdpSocket,
    pub server: SocketAddr,
    pub robot: Robot,
    pub bad_crc: u64,
    pub wrong_length: u64,
    pub other_errors: u64,
}

impl Client {
    pub fn new(server: SocketAddr, robot: Robot) -> Client {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        Client {
            socket,
            server,
            robot,
            bad_crc: 0,
            wrong_length: 0,
            other_errors: 0,
        }
    }

    pub fn send(&self, cmd: &LowCmd) {
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        a1_proto::encode_cmd(cmd, self.robot, &mut buf).unwrap();
        self.send_raw(&buf[..self.robot.cmd_len()]);
    }

    pub fn send_raw(&self, bytes: &[u8]) {
        self.socket.send_to(bytes, self.server).unwrap();
    }

    /// The next valid state within `timeout`; invalid datagrams are counted and skipped.
    pub fn recv(&mut self, timeout: Duration) -> Option<LowState> {
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 2048];
        loop {
            let left = deadline.checked_duration_since(Instant::now())?;
            if left.is_zero() {
                return None;
            }
            self.socket.set_read_timeout(Some(left)).unwrap();
            let len = match self.socket.recv_from(&mut buf) {
                Ok((len, _)) => len,
                Err(_) => return None,
            };
            match a1_proto::decode_state(self.robot, &buf[..len]) {
                Ok(state) => return Some(state),
                Err(DecodeError::BadCrc { .. }) => self.bad_crc += 1,
                Err(DecodeError::WrongLength { .. }) => self.wrong_length += 1,
                Err(_) => self.other_errors += 1,
            }
        }
    }

    /// Every valid state that arrives until `SILENCE` passes without one.
    pub fn drain(&mut self) -> Vec<LowState> {
        let mut out = Vec::new();
        while let Some(s) = self.recv(SILENCE) {
            out.push(s);
        }
        out
    }

    /// Sends `cmd` and waits for its state.
    pub fn exchange(&mut self, cmd: &LowCmd) -> LowState {
        self.send(cmd);
        match self.recv(ANSWER) {
            Some(s) => s,
            None => panic!("no state within {ANSWER:?}"),
        }
    }
}

/// A command with the given record on the FR leg's three motors, the SDK's idle record
/// elsewhere.
pub fn leg_command(robot: Robot, leg_base: usize, motor: [MotorCmd; 3]) -> LowCmd {
    let mut cmd = LowCmd::init(robot);
    for (j, m) in motor.into_iter().enumerate() {
        cmd.motor_cmd[leg_base + j] = m;
    }
    cmd
}
