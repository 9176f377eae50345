//! a1legd: the real-time daemon for one Unitree A1 leg, and the library behind the `a1leg`
//! command-line tools.

pub mod cli;
pub mod config;
pub mod control_plane;
pub mod daemon;
pub mod plotting;
pub mod recorder;
pub mod rt;
pub mod sdnotify;
pub mod status;
pub mod udp_link;
