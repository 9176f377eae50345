//! What a running a1legd exposes, as the daemon and the tools both read it: its configuration
//! file ([`config`]), its recordings ([`recording`]), its status socket ([`status`]), its
//! e-stop socket ([`estop`]) and its setpoint socket's datagrams ([`setpoint_wire`]). No
//! threads and no real-time code: the daemon process is `a1legd`, the tools are `a1leg`.

pub mod config;
pub mod estop;
pub mod recording;
pub mod setpoint_wire;
pub mod status;
pub mod unix_users;
