//! The RT loop: built with its channels, run on its own thread beside the last-gasp watchdog.
//! [`LoopThread`] owns both threads: dropping it stops the loop (or tells a loop still
//! waiting for its go not to start) and joins the loop, then the watchdog.

use crate::last_gasp::{EndFlag, Plan, PlanSlot, Watchdog};
use crate::rt::{self, RtSetup};
use crate::udp_link::UdpLink;
use a1_proto::udp::PcEndpoint;
use a1legd_api::config::Config;
use anyhow::{Context, bail};
use leg_loop::handover::HandoverSender;
use leg_loop::stream::{SetpointSender, setpoint_channel};
use leg_loop::telemetry::{EventSender, TelemetryConsumer};
use leg_loop::{Clock, ControlLoop, LoopShared, StatusReader};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::thread::JoinHandle;

/// Wraps the clock the RT loop runs on (test binaries only: the shipped daemon runs on
/// CLOCK_MONOTONIC itself). Called on the RT thread before its loop starts.
pub type ClockWrapper = Box<dyn FnOnce(rt::MonotonicClock) -> Box<dyn Clock + Send> + Send>;

/// The last-gasp timeout at least, when the loop runs without real-time scheduling.
const DEGRADED_WATCHDOG_NS: u64 = 500_000_000;

/// The loop, built and not started, and every handle the rest of the daemon keeps on it.
pub(super) struct LoopParts {
    pub control_loop: ControlLoop<UdpLink>,
    pub shared: Arc<LoopShared>,
    pub status: StatusReader,
    pub telemetry: TelemetryConsumer,
    pub events: EventSender,
    pub handover: HandoverSender,
    /// Stops the loop's sends (the last gasp's first act).
    pub silencer: Arc<AtomicBool>,
    /// The stop the last gasp sends, kept current by the control plane.
    pub gasp_plan: Arc<PlanSlot>,
    /// A ring per setpoint source the configuration allows.
    pub ros2_setpoints: Option<SetpointSender>,
    pub local_setpoints: Option<SetpointSender>,
}

impl LoopParts {
    pub fn build(cfg: &Config, endpoint: PcEndpoint) -> anyhow::Result<LoopParts> {
        let controllers = cfg.build_controllers()?;
        // Samples, not ticks: with four legs the ring holds a quarter of the time (2 s at the
        // default), which the recorder, draining it every few ms, never needs; the locked
        // memory stays what the configuration says.
        let (rt_telemetry, telemetry, events) =
            leg_loop::telemetry::channel(cfg.telemetry.ring_capacity, 1024);
        let (handover, handover_rx) = leg_loop::handover_channel();
        let (status_tx, status) = leg_loop::status_channel();
        let link = UdpLink::new(endpoint);
        let silencer = link.silencer();
        let params = cfg.loop_params(1);
        let gasp_plan = Arc::new(PlanSlot::new(Plan::of(&params)));
        let control_loop = ControlLoop::new(link, params, controllers)?
            .with_handover(handover_rx)
            .with_telemetry(rt_telemetry)
            .with_status(status_tx);
        let (control_loop, ros2_setpoints) =
            with_setpoint_ring(control_loop, cfg.ros2.enabled && cfg.ros2.accept_setpoints);
        let (control_loop, local_setpoints) = with_setpoint_ring(control_loop, cfg.setpoints.local);
        Ok(LoopParts {
            shared: control_loop.shared().clone(),
            control_loop,
            status,
            telemetry,
            events,
            handover,
            silencer,
            gasp_plan,
            ros2_setpoints,
            local_setpoints,
        })
    }
}

/// Gives the loop a setpoint ring when `wanted`; returns the producers' end.
fn with_setpoint_ring(
    control_loop: ControlLoop<UdpLink>,
    wanted: bool,
) -> (ControlLoop<UdpLink>, Option<SetpointSender>) {
    if !wanted {
        return (control_loop, None);
    }
    let (tx, rx) = setpoint_channel();
    (control_loop.with_setpoints(rx), Some(tx))
}

/// The loop's thread, set up and waiting for its go, then running; and its watchdog.
pub(super) struct LoopThread {
    shared: Arc<LoopShared>,
    go: Option<crossbeam_channel::Sender<bool>>,
    thread: Option<JoinHandle<()>>,
    watchdog: Option<JoinHandle<()>>,
    /// Set when the thread ends, also by a panic (see [`EndFlag`]).
    ended: Arc<AtomicBool>,
    /// What the thread got: CPU, priority, locked memory.
    pub setup: RtSetup,
}

impl LoopThread {
    /// Spawns the thread, which sets itself up and reports how before it waits for its go:
    /// `realtime.require_rt` can then refuse to start.
    pub fn spawn(
        cfg: &Config,
        mut control_loop: ControlLoop<UdpLink>,
        wrap_clock: Option<ClockWrapper>,
    ) -> anyhow::Result<LoopThread> {
        let (setup_tx, setup_rx) = crossbeam_channel::bounded::<RtSetup>(1);
        let (go_tx, go_rx) = crossbeam_channel::bounded::<bool>(1);
        let rtc = cfg.realtime.clone();
        let ended = Arc::new(AtomicBool::new(false));
        let end_flag = EndFlag(ended.clone());
        let shared = control_loop.shared().clone();
        // Everything the loop uses is built: lock it in memory now, before the RT thread and
        // the service threads start (their stacks are then locked as they are touched).
        let memory = rtc.lock_memory.then(rt::lock_process_memory);
        let thread = std::thread::Builder::new()
            .name("a1legd-rt".into())
            .stack_size(rt::RT_THREAD_STACK)
            .spawn(move || {
                // Dropped last, also when the loop panics: the watchdog sees the thread's end.
                let _ended = end_flag;
                let setup =
                    rt::setup_current_thread(rtc.cpu, rtc.priority, memory, rtc.cpu_latency_us);
                let _ = setup_tx.send(setup.clone());
                if go_rx.recv().unwrap_or(false) {
                    run_loop(&mut control_loop, &setup, wrap_clock);
                }
                setup.record_end();
                control_loop.shared().set_finished();
            })
            .context("cannot start the RT thread")?;
        let mut started = LoopThread {
            shared,
            go: Some(go_tx),
            thread: Some(thread),
            watchdog: None,
            ended,
            setup: RtSetup::default(),
        };
        started.setup = setup_rx
            .recv()
            .context("the RT thread ended during set-up")?;
        log_setup(&started.setup);
        Ok(started)
    }

    /// Set when the thread ends: what the watchdog tells a finished loop from a dead one by.
    pub fn end_flag(&self) -> Arc<AtomicBool> {
        self.ended.clone()
    }

    /// Starts the last-gasp watchdog on the loop's heartbeat.
    pub fn watch(&mut self, cfg: &Config, watchdog: Watchdog) -> anyhow::Result<()> {
        let handle = watchdog
            .spawn(cfg.realtime.priority)
            .context("cannot start the last-gasp watchdog")?;
        self.watchdog = Some(handle);
        Ok(())
    }

    /// Without SCHED_FIFO a busy machine can keep the loop off the CPU for 100 ms and more: a
    /// tight last-gasp timeout would then kill a working daemon.
    pub fn watchdog_timeout_ns(&self, cfg: &Config) -> u64 {
        let configured = cfg.realtime.watchdog_ns;
        if self.setup.status.sched_fifo {
            return configured;
        }
        let raised = configured.max(DEGRADED_WATCHDOG_NS);
        if raised != configured {
            tracing::warn!(
                "RT loop DEGRADED: last-gasp watchdog timeout raised to {} ms (no SCHED_FIFO)",
                raised / 1_000_000
            );
        }
        raised
    }

    /// Lets the loop run, unless `realtime.require_rt` refuses the set-up it got.
    pub fn go(&mut self, cfg: &Config) -> anyhow::Result<()> {
        let st = &self.setup.status;
        let refuse = cfg.realtime.require_rt && !st.sched_fifo;
        if let Some(go) = self.go.take() {
            let _ = go.send(!refuse);
        }
        if refuse {
            bail!(
                "realtime.require_rt is set and the RT loop could not get real-time scheduling: {}",
                st.degraded_reasons.join("; ")
            );
        }
        Ok(())
    }

    /// Stops the loop (nothing to do once it finished) and joins the loop, then the watchdog,
    /// which returns once it saw the loop finish (after a dead loop it ends the process).
    pub fn stop(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        match self.go.take() {
            Some(go) => {
                let _ = go.send(false);
            }
            None => self.shared.request_stop(),
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(w) = self.watchdog.take() {
            let _ = w.join();
        }
    }
}

impl Drop for LoopThread {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

fn run_loop(control_loop: &mut ControlLoop<UdpLink>, setup: &RtSetup, wrap: Option<ClockWrapper>) {
    match wrap {
        None => {
            setup.start_counting();
            control_loop.run(&mut rt::MonotonicClock);
        }
        Some(wrap) => {
            let mut clock = wrap(rt::MonotonicClock);
            setup.start_counting();
            control_loop.run(&mut clock);
        }
    }
}

fn log_setup(setup: &RtSetup) {
    let st = &setup.status;
    if st.realtime {
        tracing::info!(
            priority = st.priority,
            cpu = %st.cpu.map_or("any".to_string(), |c| c.to_string()),
            "RT loop: SCHED_FIFO, memory locked"
        );
        return;
    }
    for r in &st.degraded_reasons {
        tracing::warn!("RT loop DEGRADED: {r}");
    }
    if st.timer_slack_1ns {
        tracing::warn!("RT loop DEGRADED: running SCHED_OTHER with 1 ns timer slack");
    }
}
