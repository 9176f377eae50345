//! `a1leg plot`.

/// Arguments of `a1leg plot`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("a1leg plot is not available in this build")
}
