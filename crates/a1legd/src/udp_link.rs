//! The robot over UDP: the A1 low-level protocol endpoint as the loop's [`RobotLink`]. The
//! real robot, mock-motor and sim-bridge all sit behind it.

use a1_proto::udp::PcEndpoint;
use a1_proto::{LowCmd, LowState};
use leg_loop::{LinkCounters, RobotLink};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The PC's endpoint: non-blocking socket, newest valid state per tick, foreign datagrams
/// refused by the kernel's source filter (or counted and dropped), malformed ones counted and
/// dropped.
#[derive(Debug)]
pub struct UdpLink {
    endpoint: PcEndpoint,
    silenced: Arc<AtomicBool>,
}

impl UdpLink {
    pub fn new(endpoint: PcEndpoint) -> Self {
        UdpLink {
            endpoint,
            silenced: Arc::new(AtomicBool::new(false)),
        }
    }

    pub fn endpoint(&self) -> &PcEndpoint {
        &self.endpoint
    }

    /// The flag that silences this link for good once set. The last-gasp watchdog sets it
    /// before it commands the robot, so a loop that wakes up after all cannot send torque
    /// between the watchdog's damping commands.
    pub fn silencer(&self) -> Arc<AtomicBool> {
        self.silenced.clone()
    }
}

impl RobotLink for UdpLink {
    fn recv_latest(&mut self) -> Option<LowState> {
        self.endpoint.recv_latest()
    }

    /// `false`, and nothing sent, once silenced.
    fn send(&mut self, cmd: &LowCmd) -> bool {
        if self.silenced.load(Ordering::Acquire) {
            return false;
        }
        self.endpoint.send(cmd).is_ok()
    }

    fn counters(&self) -> LinkCounters {
        let c = self.endpoint.counters();
        LinkCounters {
            sent: c.sent,
            send_errors: c.send_errors,
            received_valid: c.received,
            received_invalid: c.wrong_length + c.bad_crc + c.bad_flag + c.bad_head,
            foreign_source: c.foreign_source,
            recv_bound_hits: c.recv_bound_hits,
            superseded: c.superseded,
            kernel_drops: c.kernel_drops,
        }
    }
}
