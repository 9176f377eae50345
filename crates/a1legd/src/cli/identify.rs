//! `a1leg identify`.

/// Arguments of `a1leg identify`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("a1leg identify is not available in this build")
}
