//! `a1leg experiment`.

/// Arguments of `a1leg experiment`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("a1leg experiment is not available in this build")
}
