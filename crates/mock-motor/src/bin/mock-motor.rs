//! `mock-motor`: the A1 / Go1 leg emulator as a process. Writes its counters as JSON on exit
//! (end of `--duration`, an `exit` fault, SIGINT or SIGTERM).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use mock_motor::{EmulatorClock, FaultSpec, LegSet, MockMotorConfig, Robot, Truth};

#[derive(Debug, Parser)]
#[command(
    name = "mock-motor",
    about = "Unitree A1 / Go1 leg emulator behind the real low-level UDP protocol"
)]
struct Args {
    /// UDP address to serve on.
    #[arg(long, default_value = "127.0.0.1:8007")]
    listen: SocketAddr,
    /// Wire variant: a1 or go1.
    #[arg(long, default_value = "a1")]
    robot: Robot,
    /// realtime (physics follows the wall clock) or lockstep (one period per command).
    #[arg(long, default_value = "realtime")]
    clock: EmulatorClock,
    /// The simulated legs: "all" or names separated by commas (FR, FL, RR, RL).
    #[arg(long, alias = "leg", default_value = "all")]
    legs: LegSet,
    /// Truth file (default: the built-in assets/truth/a1-2022.toml).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Faults, e.g. "drop=0.05,burst=0.01:20,delay=2ms,jitter=1ms,blackout=1s+0.2s,exit=5s".
    #[arg(long, default_value = "")]
    faults: FaultSpec,
    /// Seed of the sensor noise and the fault decisions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the counters as JSON here on exit.
    #[arg(long)]
    stats_json: Option<PathBuf>,
    /// Robot-side watchdog (realtime clock): brake after this many ms without a valid command.
    #[arg(long)]
    watchdog_ms: Option<u64>,
    /// Stop after this many seconds of wall time.
    #[arg(long)]
    duration: Option<f64>,
    /// Serve from a SCHED_FIFO thread at this priority (1 to 99) when allowed, as a real
    /// robot's controller is never delayed by the PC's load; refused: a warning, SCHED_OTHER.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    rt_priority: Option<i32>,
}

static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() -> Result<()> {
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe; the
        // sigaction struct is zero-initialised and then filled in.
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error()).context("cannot install signal handler");
        }
    }
    Ok(())
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}

fn run(args: Args) -> Result<()> {
    let duration = match args.duration {
        Some(secs) if !(secs.is_finite() && secs >= 0.0) => {
            anyhow::bail!("--duration {secs} is not valid, expected seconds >= 0")
        }
        Some(secs) => Some(Duration::from_secs_f64(secs)),
        None => None,
    };
    let truth = match &args.truth {
        Some(path) => Truth::from_path(path)?,
        None => Truth::a1_2022(),
    };
    let config = MockMotorConfig {
        listen: args.listen,
        robot: args.robot,
        clock: args.clock,
        legs: args.legs,
        truth,
        faults: args.faults,
        seed: args.seed,
        watchdog: args.watchdog_ms.map(Duration::from_millis),
        ..MockMotorConfig::default()
    };
    install_signal_handlers()?;
    if let Some(priority) = args.rt_priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: valid sched_param; 0 = this thread. The server's threads, spawned next,
        // inherit the policy.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            eprintln!(
                "mock-motor: SCHED_FIFO {priority} refused ({}): serving SCHED_OTHER",
                std::io::Error::last_os_error()
            );
        }
    }
    let handle = mock_motor::spawn(config)?;
    eprintln!(
        "mock-motor: serving {} {:?} legs {} on {}",
        args.robot,
        args.clock,
        args.legs,
        handle.local_addr()
    );
    let start = Instant::now();
    while !SIGNALLED.load(Ordering::SeqCst)
        && !handle.is_finished()
        && duration.is_none_or(|d| start.elapsed() < d)
    {
        std::thread::sleep(Duration::from_millis(5));
    }
    let error = handle.error();
    let stats = handle.stop();
    if let Some(path) = &args.stats_json {
        let json = serde_json::to_string_pretty(&stats)?;
        std::fs::write(path, json + "\n")
            .with_context(|| format!("cannot write stats to {}", path.display()))?;
    }
    match error {
        Some(e) => anyhow::bail!("server stopped: {e}"),
        None => Ok(()),
    }
}
