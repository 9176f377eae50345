//! `a1leg check-config`: validates a daemon configuration without running it.

use a1legd_api::config::Config;
use std::path::PathBuf;

/// Arguments of `a1leg check-config`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The configuration file.
    pub file: PathBuf,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let cfg = Config::load(&args.file)?;
    // Building the controller checks what only the model can tell (URDF, gains rule).
    cfg.build_controller()?;
    println!(
        "{}: ok (robot {} leg {} via {} -> {}, mode {}, torque limit {:?} N m{})",
        args.file.display(),
        cfg.robot.variant,
        cfg.robot.leg,
        cfg.robot.local,
        cfg.robot.address,
        cfg.mode().name(),
        cfg.limits.torque,
        if cfg.emulator.enabled {
            ", embedded emulator"
        } else {
            ""
        }
    );
    Ok(())
}
