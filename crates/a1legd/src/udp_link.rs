//! The robot over UDP: the A1 low-level protocol endpoint as the loop's [`RobotLink`]. The
//! real robot, mock-motor and sim-bridge all sit behind it.

use a1_proto::udp::PcEndpoint;
use a1_proto::{LowCmd, LowState};
use leg_loop::{LinkCounters, RobotLink};

/// The PC's endpoint: non-blocking socket, newest valid state per tick, foreign and malformed
/// datagrams counted and dropped.
#[derive(Debug)]
pub struct UdpLink(pub PcEndpoint);

impl RobotLink for UdpLink {
    fn recv_latest(&mut self) -> Option<LowState> {
        self.0.recv_latest()
    }

    fn send(&mut self, cmd: &LowCmd) -> bool {
        self.0.send(cmd).is_ok()
    }

    fn counters(&self) -> LinkCounters {
        let c = self.0.counters();
        LinkCounters {
            sent: c.sent,
            send_errors: c.send_errors,
            received_valid: c.received,
            received_invalid: c.wrong_length + c.bad_crc + c.bad_flag + c.bad_head,
            foreign_source: c.foreign_source,
            recv_bound_hits: c.recv_bound_hits,
        }
    }
}
