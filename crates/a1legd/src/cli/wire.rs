//! `a1leg wire`.

/// Subcommands of `a1leg wire`.
#[derive(Debug, clap::Subcommand)]
pub enum Command {}

pub fn run(command: &Command) -> anyhow::Result<()> {
    match *command {}
}
