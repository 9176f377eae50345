//! `a1leg`: the operator's and researcher's tools around the daemon: the wire codec, the leg
//! model, the paper's experiment on the daemon's own loop, identification, the daemon's
//! status, config checks and plots. Each subcommand is a module of [`cli`].

pub mod cli;
pub mod plotting;
