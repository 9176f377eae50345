//! `a1leg model`.

/// Subcommands of `a1leg model`.
#[derive(Debug, clap::Subcommand)]
pub enum Command {}

pub fn run(command: &Command) -> anyhow::Result<()> {
    match *command {}
}
