//! The daemon's run, as a list of stages: the robot (the embedded emulator if configured,
//! the UDP endpoints), the loop and its thread with the last-gasp watchdog, the outputs (the
//! recording, the live view, ROS 2), the sockets (e-stop, local setpoints, status), then the
//! control plane until the end of the run. Each stage owns what it started, and what it
//! started stops when it is dropped: a stage that fails unwinds every earlier one, in reverse
//! order, with no unwinding written by hand.

mod loop_thread;
mod outputs;
mod robot;
mod snapshot;
mod sockets;

use crate::control_plane::{self, PlaneInfo, PlaneOptions, Reloader};
use crate::last_gasp::Watchdog;
use crate::rt::RtSetup;
use crate::status::Command;
use a1legd_api::config::Config;
use anyhow::Context;
pub use loop_thread::ClockWrapper;
use loop_thread::{LoopParts, LoopThread};
use outputs::Outputs;
use robot::Robot;
pub use robot::start_emulator;
pub use snapshot::status_provider;
use sockets::{SocketInputs, Sockets};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock, PoisonError};
use std::time::{Duration, Instant};

/// Options of one run.
#[derive(Default)]
pub struct RunOptions {
    pub config: PathBuf,
    pub duration: Option<Duration>,
    /// Write the final status snapshot as JSON here when the run ends.
    pub summary_json: Option<PathBuf>,
    pub wrap_clock: Option<ClockWrapper>,
}

/// Runs the daemon until SIGTERM / SIGINT or the end of `duration`.
pub fn run(mut options: RunOptions) -> anyhow::Result<()> {
    let started = Instant::now();
    let cfg = Config::load(&options.config)?;
    tracing::info!(config = %cfg.path.display(), mode = %cfg.mode().name(), "starting");

    let Robot {
        emulator,
        endpoint,
        gasp_endpoint,
    } = Robot::connect(&cfg)?;
    let parts = LoopParts::build(&cfg, endpoint)?;
    let shared = parts.shared.clone();
    let rt_setup = Arc::new(Mutex::new(RtSetup::default()));
    let info = Arc::new(Mutex::new(PlaneInfo {
        handed_over: 1,
        ..PlaneInfo::default()
    }));
    let provider = status_provider(
        shared.clone(),
        parts.status.clone(),
        info.clone(),
        rt_setup.clone(),
        cfg.path.display().to_string(),
        started,
        parts.telemetry.dropped.clone(),
    );

    let mut loop_thread = LoopThread::spawn(&cfg, parts.control_loop, options.wrap_clock.take())?;
    // Filled once the recorder runs (after the loop started): the last gasp finishes it.
    let gasp_recording = Arc::new(OnceLock::new());
    let watchdog = Watchdog {
        recording: gasp_recording.clone(),
        events: parts.events.clone(),
        shared: shared.clone(),
        thread_ended: loop_thread.end_flag(),
        silencer: parts.silencer,
        status: parts.status.clone(),
        plan: parts.gasp_plan.clone(),
        endpoint: gasp_endpoint,
        timeout_ns: loop_thread.watchdog_timeout_ns(&cfg),
    };
    loop_thread.watch(&cfg, watchdog)?;
    *rt_setup.lock().unwrap_or_else(PoisonError::into_inner) = loop_thread.setup.clone();
    loop_thread.go(&cfg)?;

    let outputs = Outputs::start(&cfg, parts.telemetry, parts.ros2_setpoints)?;
    let _ = gasp_recording.set(outputs.finish_handle());
    let (commands, command_rx) = crossbeam_channel::unbounded::<Command>();
    let sockets = Sockets::start(
        &cfg,
        SocketInputs {
            shared: shared.clone(),
            provider: provider.clone(),
            commands,
            local_setpoints: parts.local_setpoints,
            outputs: &outputs,
        },
    );

    let reloader = Reloader::new(
        cfg.clone(),
        1,
        parts.handover,
        (shared, parts.status),
        parts.events,
        info,
    )
    .with_last_gasp_plan(parts.gasp_plan);
    // Returns once the loop finished, or at once when it could not start (signal set-up):
    // stopping the loop thread then stops the loop, which nothing else would.
    let plane = control_plane::run(reloader, command_rx, plane_options(&cfg, options.duration));

    loop_thread.stop();
    drop(sockets);
    outputs.stop();
    drop(emulator);
    write_summary(&provider, options.summary_json.as_deref())?;
    plane
}

fn plane_options(cfg: &Config, duration: Option<Duration>) -> PlaneOptions {
    let notifier = crate::sdnotify::Notifier::from_env().unwrap_or_else(|e| {
        tracing::warn!("systemd notifications disabled: {e}");
        crate::sdnotify::Notifier::disabled()
    });
    PlaneOptions {
        notifier,
        duration,
        status_line: cfg.telemetry.status_line,
    }
}

/// Logs the run's end and writes its final status snapshot where asked.
fn write_summary(
    provider: &a1legd_api::status::StatusProvider,
    path: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    let snapshot = provider();
    if let Some(p) = path {
        std::fs::write(p, serde_json::to_vec_pretty(&snapshot)?)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    tracing::info!(
        ticks = snapshot.loop_counters.ticks,
        misses = snapshot.timing.deadline_misses,
        wake_p99_us = snapshot.timing.wake_latency.p99_ns / 1000,
        "stopped"
    );
    Ok(())
}
