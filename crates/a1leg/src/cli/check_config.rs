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
    cfg.build_controllers()?;
    println!(
        "{}: ok (robot {} legs {} via {} -> {}, fault scope {}{})",
        args.file.display(),
        cfg.robot.variant,
        cfg.robot.legs,
        cfg.robot.local,
        cfg.robot.address,
        cfg.robot.fault_scope,
        if cfg.emulator.enabled {
            ", embedded emulator"
        } else {
            ""
        }
    );
    // Each leg as it will run: its own sections where it has them, else the robot-wide.
    for leg in cfg.driven_legs() {
        let l = cfg.leg(leg);
        let own = cfg.legs[leg.index()].is_some();
        let t = &l.trajectory;
        let path = if t.points.is_some() {
            "points from trajectory.file".to_string()
        } else {
            format!(
                "harmonic offset {:?} amplitude {:?} rad",
                t.reference.offset, t.reference.amplitude
            )
        };
        println!(
            "  {leg}: mode {}, torque limit {:?} N m, band {} rad, {path}{}",
            l.controller.mode.name(),
            l.limits.torque,
            l.supervisor.position_band,
            if own { " (own [legs] table)" } else { "" }
        );
    }
    Ok(())
}
