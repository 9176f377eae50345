//! Subcommands of the `a1leg` tool. Each module owns one subcommand: its arguments and `run`.
//! Every error returned from `run` is reported by the binary with exit status 2.

pub mod check_config;
pub mod estop;
pub mod experiment;
pub mod identify;
pub mod model;
pub mod plot;
pub mod status;
pub mod wire;
