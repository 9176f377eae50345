//! The `a1legd` command line: arguments, logging, then [`daemon::run`]. The shipped binary
//! calls [`main`] with no clock wrapper; a test binary (hil-tests' `a1legd-stalling`) passes
//! one, so no build of the daemon itself carries test-only code.

use crate::daemon::{self, ClockWrapper, RunOptions};
use clap::Parser;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "a1legd",
    version,
    about = "Real-time controller daemon for one Unitree A1 leg"
)]
struct Args {
    /// Configuration file [default: config/default.toml of the workspace when run by cargo,
    /// else /etc/a1legd/a1legd.toml].
    #[arg(long)]
    config: Option<PathBuf>,
    /// Stop after this many seconds, as SIGTERM would.
    #[arg(long)]
    duration: Option<f64>,
    /// Write the final status (JSON) to this file when the run ends.
    #[arg(long)]
    summary_json: Option<PathBuf>,
}

fn default_config() -> PathBuf {
    // Under `cargo run` the manifest directory is known; installed binaries use /etc.
    match std::env::var_os("CARGO_MANIFEST_DIR") {
        Some(dir) => PathBuf::from(dir).join("../../config/default.toml"),
        None => PathBuf::from("/etc/a1legd/a1legd.toml"),
    }
}

/// The daemon's `main`: `wrap_clock` (tests only) wraps the clock the RT loop runs on.
pub fn main(wrap_clock: Option<ClockWrapper>) -> ExitCode {
    let args = Args::parse();
    // A file size limit (ulimit -f, systemd's LimitFSIZE=) must end the recording like a full
    // disk does, with an error the recorder reports, not kill the process that holds the leg.
    // SAFETY: sets this process's disposition of one signal before any thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,foxglove=warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(crate::terminal::log_writer)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let duration = match args.duration {
        Some(d) if d.is_finite() && d > 0.0 => Some(Duration::from_secs_f64(d)),
        Some(d) => {
            eprintln!("error: --duration {d}: expected a positive number of seconds");
            return ExitCode::from(2);
        }
        None => None,
    };
    let options = RunOptions {
        config: args.config.unwrap_or_else(default_config),
        duration,
        summary_json: args.summary_json,
        wrap_clock,
    };
    match daemon::run(options) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
