//! a1legd: the real-time daemon for a Unitree A1 leg. It runs the control loop ([`leg_loop`])
//! on a pinned real-time thread over UDP ([`udp_link`], [`rt`]), and around it the control
//! plane (signals, config reloads, operator commands), the status socket, the e-stop socket,
//! systemd notifications and the recorder. Its files and sockets are described in [`a1legd_api`].

pub mod cli;
pub mod control_plane;
pub mod daemon;
pub mod estop;
pub mod fanout;
pub mod last_gasp;
pub mod live;
pub mod recorder;
pub mod ros2;
pub mod rt;
pub mod sdnotify;
pub mod setpoint_socket;
pub mod socket_file;
pub mod status;
pub mod terminal;
pub mod udp_link;
