//! The control plane: a tokio current-thread runtime on its own thread that handles signals
//! (SIGHUP reload, SIGTERM / SIGINT stop), watches the configuration's directory (editors
//! replace files by rename, so the file itself cannot be watched), validates new files off
//! the RT thread and hands them over, records operator e-stops (the status server applies
//! them), ends bounded runs and draws the live status line.

use crate::last_gasp::{Plan, PlanSlot};
use crate::sdnotify::{HeartbeatWatchdog, Notifier};
use crate::status::Command;
use a1_proto::Leg;
use a1legd_api::config::Config;
use leg_loop::names::PathSource;
use leg_loop::telemetry::{Event, EventKind, EventSender, FaultReason, SupervisorState};
use leg_loop::{Handover, HandoverSender, LoopShared, LoopStatus, StatusReader};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

/// What the control plane tells the status provider.
#[derive(Debug, Clone, Default)]
pub struct PlaneInfo {
    /// Generation of the last configuration handed over (the loop publishes the one it runs).
    pub handed_over: u64,
    /// Error of the last refused reload (cleared by a successful one).
    pub config_error: Option<String>,
    pub reloads: u64,
    pub refusals: u64,
}

/// The reload machinery, usable without the runtime (tests).
pub struct Reloader {
    path: PathBuf,
    current: Config,
    last_text: Option<String>,
    generation: u64,
    handover: HandoverSender,
    shared: Arc<LoopShared>,
    status: StatusReader,
    events: EventSender,
    info: Arc<Mutex<PlaneInfo>>,
    last_gasp: Option<Arc<PlanSlot>>,
    /// Each leg's source as the operator switched it (`a1leg source`), over the file's
    /// `setpoints.source` until the file changes that.
    sources: [Option<PathSource>; 4],
}

impl Reloader {
    pub fn new(
        current: Config,
        generation: u64,
        handover: HandoverSender,
        loop_handles: (Arc<LoopShared>, StatusReader),
        events: EventSender,
        info: Arc<Mutex<PlaneInfo>>,
    ) -> Self {
        let (shared, status) = loop_handles;
        let last_text = std::fs::read_to_string(&current.path).ok();
        Self {
            path: current.path.clone(),
            current,
            last_text,
            generation,
            handover,
            shared,
            status,
            events,
            info,
            last_gasp: None,
            sources: [None; 4],
        }
    }

    /// Keeps the last-gasp watchdog's plan in step with the configuration handed to the loop.
    pub fn with_last_gasp_plan(mut self, plan: Arc<PlanSlot>) -> Self {
        self.last_gasp = Some(plan);
        self
    }

    fn event(&self, kind: EventKind, message: &str) {
        let tick = self.shared.heartbeat();
        let _ = self
            .events
            .try_send(Event::new(tick, crate::rt::monotonic_ns(), kind, message));
    }

    /// Re-reads the file; `force` reloads even if the text is unchanged (SIGHUP).
    /// Returns the new generation, `Ok(None)` if nothing changed.
    pub fn reload(&mut self, force: bool) -> Result<Option<u64>, String> {
        self.handover.collect_retired();
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) => return self.refuse(format!("{}: cannot read: {e}", self.path.display())),
        };
        if !force && self.last_text.as_deref() == Some(text.as_str()) {
            return Ok(None);
        }
        self.last_text = Some(text.clone());
        let new = match Config::parse(&text, &self.path) {
            Ok(c) => c,
            Err(e) => return self.refuse(e.to_string()),
        };
        let fixed = self.current.restart_only_differences(&new);
        if !fixed.is_empty() {
            return self.refuse(format!(
                "{}: changes to {} need a restart; the running configuration stays",
                self.path.display(),
                fixed.join(", ")
            ));
        }
        // A file that names another source takes over from the operator's switches.
        if new.setpoints.source != self.current.setpoints.source {
            self.sources = [None; 4];
        }
        self.hand_over(new).map(Some)
    }

    /// Makes `source` what drives `leg` (every driven leg if `None`), on the running
    /// configuration: a stream continues from the path being left, the file's path is ramped
    /// to. Refused (nothing changes) for a source the configuration does not serve.
    pub fn switch_source(&mut self, source: PathSource, leg: Option<Leg>) -> Result<u64, String> {
        self.handover.collect_retired();
        let ros2 = self.current.ros2.enabled && self.current.ros2.accept_setpoints;
        if let Err(why) = self.current.setpoints.allows(source, ros2) {
            return self
                .refuse(format!("source {source} refused: {why}"))
                .map(|_| self.generation);
        }
        if let Some(l) = leg
            && !self.current.robot.legs.contains(l)
        {
            return self
                .refuse(format!("source {source} refused: {l} is not driven"))
                .map(|_| self.generation);
        }
        for l in self.current.driven_legs() {
            if leg.is_none_or(|only| only == l) {
                self.sources[l.index()] = Some(source);
            }
        }
        let current = self.current.clone();
        self.hand_over(current)
    }

    /// What drives each driven leg, in leg order.
    pub fn sources(&self) -> impl Iterator<Item = (Leg, PathSource)> + '_ {
        self.current.driven_legs().map(|l| {
            let source = self.sources[l.index()].unwrap_or(self.current.setpoints.source);
            (l, source)
        })
    }

    fn sources_text(&self) -> String {
        self.sources()
            .map(|(l, s)| format!("{l}={s}"))
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Builds `new`'s controller and loop parameters (with the operator's sources) and pushes
    /// them to the loop.
    fn hand_over(&mut self, new: Config) -> Result<u64, String> {
        // Only the legs whose settings changed get a new controller: a switch on one leg
        // leaves the others' controllers running undisturbed.
        let mut controllers: leg_loop::PerLeg<Box<adaptive::Controller>> = Default::default();
        for leg in new.driven_legs() {
            let (old, now) = (self.current.leg(leg), new.leg(leg));
            let same = old.controller == now.controller
                && self.current.leg_params(leg) == new.leg_params(leg)
                && self.current.urdf == new.urdf;
            if same {
                continue;
            }
            match new.build_controller(leg) {
                Ok(c) => controllers[leg.index()] = Some(c),
                Err(e) => {
                    return self
                        .refuse(format!("{}: {e:#}", self.path.display()))
                        .map(|_| self.generation);
                }
            }
        }
        let generation = self.generation + 1;
        let mut params = new.loop_params(generation);
        for (leg, source) in self.sources.iter().enumerate() {
            if let (Some(p), Some(s)) = (params.legs[leg].as_mut(), source) {
                p.source = *s;
            }
        }
        let plan = Plan::of(&params);
        let handover = Box::new(Handover {
            params,
            controllers,
            pushed_at_tick: self.shared.heartbeat(),
        });
        if self.handover.tx.push(handover).is_err() {
            return self
                .refuse("the loop has not taken the previous configuration yet".into())
                .map(|_| self.generation);
        }
        if let Some(slot) = &self.last_gasp {
            slot.set(plan);
        }
        self.generation = generation;
        let mode = new.mode();
        self.current = new;
        {
            let mut info = self.info.lock().unwrap_or_else(PoisonError::into_inner);
            info.handed_over = generation;
            info.config_error = None;
            info.reloads += 1;
        }
        let sources = self.sources_text();
        tracing::info!(generation, mode = %mode.name(), %sources, "configuration reloaded");
        self.event(
            EventKind::ConfigReloaded { generation },
            &format!(
                "generation {generation}, mode {}, paths from {sources}",
                mode.name()
            ),
        );
        Ok(generation)
    }

    fn refuse(&self, reason: String) -> Result<Option<u64>, String> {
        tracing::error!("configuration refused: {reason}");
        {
            let mut info = self.info.lock().unwrap_or_else(PoisonError::into_inner);
            info.config_error = Some(reason.clone());
            info.refusals += 1;
        }
        self.event(EventKind::ConfigRefused, &reason);
        Err(reason)
    }

    pub fn generation(&self) -> u64 {
        self.generation
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn collect_retired(&mut self) {
        self.handover.collect_retired();
    }
}

/// Options of the control plane.
pub struct PlaneOptions {
    /// systemd notifications (READY after the first valid state, STATUS, WATCHDOG while the
    /// loop keeps at least 90 % of its ticks).
    pub notifier: Notifier,
    /// End the run after this long, like SIGTERM.
    pub duration: Option<Duration>,
    pub status_line: bool,
}

/// Runs the control plane until the RT loop has finished. Blocks the calling thread.
pub fn run(
    reloader: Reloader,
    commands: crossbeam_channel::Receiver<Command>,
    options: PlaneOptions,
) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        use tokio::signal::unix::{SignalKind, signal};
        let mut hup = signal(SignalKind::hangup())?;
        let mut term = signal(SignalKind::terminate())?;
        let mut int = signal(SignalKind::interrupt())?;
        let (fs_tx, mut fs_rx) = tokio::sync::mpsc::unbounded_channel::<()>();
        let _watcher = watch_dir(reloader.path(), fs_tx);
        let mut poll = tokio::time::interval(Duration::from_millis(5));
        let mut line = tokio::time::interval(Duration::from_millis(200));
        let mut notify_status = tokio::time::interval(Duration::from_secs(1));
        let mut plane = Plane::new(reloader, options);
        let (status_line, notifying) = (plane.status_line, plane.notifier.is_enabled());
        loop {
            tokio::select! {
                _ = hup.recv() => {
                    tracing::info!("SIGHUP: reloading {}", plane.reloader.path().display());
                    let _ = plane.reloader.reload(true);
                }
                _ = term.recv() => plane.stop("SIGTERM"),
                _ = int.recv() => plane.stop("SIGINT"),
                Some(()) = fs_rx.recv() => {
                    // Editors write in several steps: let them finish, then coalesce.
                    tokio::time::sleep(Duration::from_millis(30)).await;
                    while fs_rx.try_recv().is_ok() {}
                    let _ = plane.reloader.reload(false);
                }
                _ = poll.tick() => {
                    plane.poll(&commands);
                    if plane.shared.finished() {
                        break;
                    }
                }
                _ = line.tick(), if status_line => {
                    draw_status_line(&plane.status.latest(), &plane.shared);
                }
                _ = notify_status.tick(), if notifying => plane.notify_systemd(),
            }
        }
        if status_line {
            crate::terminal::STDERR.end_status();
        }
        plane.reloader.collect_retired();
        Ok::<(), anyhow::Error>(())
    })
}

/// What the control plane keeps between its wake-ups.
struct Plane {
    reloader: Reloader,
    shared: Arc<LoopShared>,
    status: StatusReader,
    events: EventSender,
    deadline: Option<std::time::Instant>,
    status_line: bool,
    notifier: Notifier,
    watchdog: Option<HeartbeatWatchdog>,
    ready_sent: bool,
    stopping: bool,
    last_seen: (SupervisorState, FaultReason),
}

impl Plane {
    fn new(reloader: Reloader, options: PlaneOptions) -> Plane {
        let period = Duration::from_nanos(reloader.current.realtime.period_ns);
        let status = reloader.status.clone();
        let last_seen = {
            let s = status.latest();
            (s.state, s.fault)
        };
        Plane {
            shared: reloader.shared.clone(),
            events: reloader.events.clone(),
            status,
            reloader,
            deadline: options.duration.map(|d| std::time::Instant::now() + d),
            status_line: options.status_line && std::io::stderr().is_terminal(),
            notifier: options.notifier,
            watchdog: crate::sdnotify::watchdog_interval()
                .map(|interval| HeartbeatWatchdog::for_interval(interval, period)),
            ready_sent: false,
            stopping: false,
            last_seen,
        }
    }

    /// Asks the loop to stop (once) and records why.
    fn stop(&mut self, why: &str) {
        if self.stopping {
            return;
        }
        self.stopping = true;
        tracing::info!("stopping: {why}");
        self.shared.request_stop();
        self.record(EventKind::Stopping, why);
    }

    /// Best effort: a full event channel loses the event, not the run.
    fn record(&self, kind: EventKind, message: &str) {
        let tick = self.shared.heartbeat();
        let _ = self
            .events
            .try_send(Event::new(tick, crate::rt::monotonic_ns(), kind, message));
    }

    /// The 5 ms housekeeping: retired handovers, the systemd watchdog, state changes, the
    /// sockets' commands and the end of a bounded run.
    fn poll(&mut self, commands: &crossbeam_channel::Receiver<Command>) {
        self.reloader.collect_retired();
        self.pet_watchdog();
        let now = self.status.latest();
        let seen = (now.state, now.fault);
        if seen != self.last_seen {
            log_state_change(self.last_seen, &now);
            self.last_seen = seen;
        }
        while let Ok(c) = commands.try_recv() {
            self.apply(c);
        }
        if self
            .deadline
            .is_some_and(|d| std::time::Instant::now() >= d)
        {
            self.stop("end of the bounded run");
        }
    }

    /// The status server has already requested re-arms and e-stops from the loop and logged
    /// who sent them; the e-stop's reason goes into the recording here (the loop records its
    /// own re-arm event when it leaves the fault). Source switches are applied here.
    fn apply(&mut self, command: Command) {
        match command {
            // A stop in progress takes no new path.
            Command::Source { .. } if self.stopping => {}
            Command::Source { source, leg, by } => {
                tracing::info!(uid = by.uid, pid = by.pid, %source, "source switch");
                let _ = self.reloader.switch_source(source, leg);
            }
            Command::Estop { reason, by } => {
                let who = by.map_or_else(|| "unknown client".to_string(), |p| p.to_string());
                self.record(
                    EventKind::Estop {
                        reason: FaultReason::OperatorEstop,
                    },
                    &format!("{reason} ({who})"),
                );
            }
            Command::Rearm { .. } => {}
        }
    }

    fn pet_watchdog(&mut self) {
        if let Some(w) = self.watchdog.as_mut() {
            let _ = w.poll(
                &self.notifier,
                self.shared.heartbeat(),
                std::time::Instant::now(),
            );
        }
    }

    /// READY after the first valid state, STATUS every second after.
    fn notify_systemd(&mut self) {
        let now = self.status.latest();
        if !self.ready_sent && now.connected {
            self.ready_sent = true;
            let _ = self.notifier.ready(&summary_text(&now));
        } else {
            let _ = self.notifier.status(&summary_text(&now));
        }
        self.pet_watchdog();
    }
}

fn summary_text(status: &LoopStatus) -> String {
    let mut s = status.state.as_str().to_string();
    for l in status.driven() {
        s.push_str(&format!(" {}={}", l.sample.leg, l.sample.mode.name()));
        if l.sample.fault != FaultReason::None {
            s.push_str(&format!("(fault={})", l.sample.fault.as_str()));
        }
    }
    s
}

fn log_state_change(from: (SupervisorState, FaultReason), to: &LoopStatus) {
    if to.state != SupervisorState::Fault {
        tracing::info!("state {} -> {}", from.0.as_str(), to.state.as_str());
        return;
    }
    for l in to.driven().filter(|l| l.sample.fault != FaultReason::None) {
        let q = l.sample.q;
        tracing::warn!(
            "FAULT on {}: {} (joint {}), q = [{:.3}, {:.3}, {:.3}]: damping until re-armed",
            l.sample.leg,
            l.sample.fault.as_str(),
            l.fault_joint.map_or("-".into(), |j| j.to_string()),
            q[0],
            q[1],
            q[2]
        );
    }
}

/// One line: the robot's state, then each leg's mode, tracking error and torques.
fn draw_status_line(status: &LoopStatus, shared: &LoopShared) {
    let t = shared.timing.summary();
    let mut line = format!("{:<10}", status.state.as_str());
    for l in status.driven() {
        let tau = l.sample.tau_cmd;
        line.push_str(&format!(
            " | {} {} |q-q_d| {:5.3} tau [{:+5.1} {:+5.1} {:+5.1}]",
            l.sample.leg,
            l.sample.mode.name(),
            l.tracking_error,
            tau[0],
            tau[1],
            tau[2],
        ));
    }
    line.push_str(&format!(
        " | wake p99 {} us miss {}",
        t.wake_latency.p99_ns / 1000,
        t.deadline_misses
    ));
    if status.fault != FaultReason::None {
        line.push_str(&format!("  FAULT {}", status.fault.as_str()));
    }
    crate::terminal::STDERR.draw_status(&line);
}

/// Watches the directory of `path` and signals changes to that file name.
fn watch_dir(
    path: &Path,
    tx: tokio::sync::mpsc::UnboundedSender<()>,
) -> Option<notify::RecommendedWatcher> {
    use notify::{EventKind as K, RecursiveMode, Watcher};
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let name = path.file_name()?.to_os_string();
    let mut watcher =
        match notify::recommended_watcher(move |res: notify::Result<notify::Event>| {
            if let Ok(ev) = res {
                let relevant =
                    matches!(ev.kind, K::Create(_) | K::Modify(_) | K::Remove(_) | K::Any);
                if relevant
                    && ev
                        .paths
                        .iter()
                        .any(|p| p.file_name() == Some(name.as_os_str()))
                {
                    let _ = tx.send(());
                }
            }
        }) {
            Ok(w) => w,
            Err(e) => {
                tracing::warn!("cannot watch {}: {e}; reload with SIGHUP", dir.display());
                return None;
            }
        };
    if let Err(e) = watcher.watch(&dir, RecursiveMode::NonRecursive) {
        tracing::warn!("cannot watch {}: {e}; reload with SIGHUP", dir.display());
        return None;
    }
    Some(watcher)
}
