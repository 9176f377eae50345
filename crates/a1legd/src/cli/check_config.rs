//! `a1leg check-config`.

/// Arguments of `a1leg check-config`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("a1leg check-config is not available in this build")
}
