//! a1legd: the real-time daemon for one Unitree A1 leg, and the library behind the `a1leg`
//! command-line tools.

pub mod cli;
