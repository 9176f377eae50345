//! `a1leg status`.

/// Arguments of `a1leg status`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("a1leg status is not available in this build")
}
