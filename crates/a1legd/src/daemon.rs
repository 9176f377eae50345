//! Wiring of the daemon: the embedded emulator (if configured), the UDP endpoint, the RT
//! loop thread, the control plane, telemetry, status and the e-stop socket; and the orderly
//! end of a run.

use crate::control_plane::{self, PlaneInfo, PlaneOptions, Reloader};
use crate::estop::{EstopService, EstopServiceConfig};
use crate::fanout::Feed;
use crate::last_gasp::{EndFlag, Plan, PlanSlot, Watchdog};
use crate::live::{LiveOptions, LiveRates, LiveView};
use crate::recorder::{Recorder, RecorderConfig};
use crate::ros2::{Ros2Bridge, Ros2BridgeOptions};
use crate::rt::{self, RtSetup};
use crate::setpoint_socket::{SetpointSocket, SetpointSocketConfig};
use crate::status::{Command, RearmPolicy, StatusServer, StatusServerConfig};
use crate::udp_link::UdpLink;
use a1legd_api::config::Config;
use a1legd_api::recording::estimate_error::{EstimateTruth, LegTruths};
use a1legd_api::recording::robot_view::RobotView;
use a1legd_api::status::{
    EstimatesSummary, LegSnapshot, LoopCounters, ProtocolCounters, SetpointCounters,
    StatusProvider, StatusSnapshot,
};
use a1legd_ros2::Ros2Options;
use anyhow::{Context, bail};
use leg_loop::stream::{SetpointSender, setpoint_channel};
use leg_loop::telemetry::DropCounters;
use leg_loop::{Clock, ControlLoop, LegStatus, LoopShared, StatusReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, OnceLock, PoisonError};
use std::time::{Duration, Instant};

/// The last-gasp timeout at least, when the loop runs without real-time scheduling.
const DEGRADED_WATCHDOG_NS: u64 = 500_000_000;

/// The embedded emulator's true leg: `emulator.truth`, or the built-in 2022 set.
fn emulator_truth(cfg: &Config) -> anyhow::Result<mock_motor::Truth> {
    Ok(match &cfg.emulator.truth {
        Some(p) => mock_motor::Truth::from_path(p)
            .with_context(|| format!("emulator.truth {}", p.display()))?,
        None => mock_motor::Truth::a1_2022(),
    })
}

/// What the estimates are compared with: known only when the robot is the embedded
/// emulator (a real robot's parameters are what the controller is estimating).
fn estimate_truth(cfg: &Config) -> LegTruths {
    let mut out: LegTruths = Default::default();
    if !cfg.emulator.enabled {
        return out;
    }
    let Ok(truth) = emulator_truth(cfg) else {
        return out;
    };
    for leg in cfg.driven_legs() {
        out[leg.index()] = leg_truth(cfg, &truth, leg);
    }
    out
}

fn leg_truth(cfg: &Config, truth: &mock_motor::Truth, leg: a1_proto::Leg) -> Option<EstimateTruth> {
    let model = truth.leg_model(leg).ok()?;
    let controller = cfg.build_controller(leg).ok()?;
    let relative = controller.relative_of(&model, &truth.armature, &truth.viscous, &truth.coulomb);
    let (projector, _) = controller.identifiable_projector();
    EstimateTruth::new(relative, projector)
}

/// Starts the embedded emulator; returns its handle and address.
pub fn start_emulator(cfg: &Config) -> anyhow::Result<(mock_motor::MockMotorHandle, SocketAddr)> {
    let e = &cfg.emulator;
    let truth = emulator_truth(cfg)?;
    let mc = mock_motor::MockMotorConfig {
        listen: e.listen,
        robot: cfg.robot.variant,
        clock: e.clock,
        legs: cfg.robot.legs,
        truth,
        faults: e.faults.clone(),
        seed: e.seed,
        watchdog: None,
        period: Duration::from_nanos(cfg.realtime.period_ns),
        initial_q: e.initial_q.map(|q| mock_motor::Vec3::new(q[0], q[1], q[2])),
    };
    // Threads inherit their creator's scheduling: spawning the emulator from a SCHED_FIFO
    // thread (one step below the loop) keeps a loaded machine from starving the emulated
    // robot, which a real robot's own controller never is.
    let priority = (cfg.realtime.priority - 1).max(1);
    let h = std::thread::scope(|s| {
        s.spawn(|| {
            let param = libc::sched_param {
                sched_priority: priority,
            };
            // SAFETY: valid sched_param; 0 = this thread. Refusal is fine (SCHED_OTHER).
            unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
            mock_motor::spawn(mc)
        })
        .join()
    })
    .map_err(|_| anyhow::anyhow!("the emulator start-up thread panicked"))?
    .context("embedded emulator")?;
    let addr = h.local_addr();
    Ok((h, addr))
}

/// Wraps the clock the RT loop runs on (test binaries only: the shipped daemon runs on
/// CLOCK_MONOTONIC itself). Called on the RT thread before its loop starts.
pub type ClockWrapper = Box<dyn FnOnce(rt::MonotonicClock) -> Box<dyn Clock + Send> + Send>;

/// Options of one run.
#[derive(Default)]
pub struct RunOptions {
    pub config: PathBuf,
    pub duration: Option<Duration>,
    /// Write the final status snapshot as JSON here when the run ends.
    pub summary_json: Option<PathBuf>,
    pub wrap_clock: Option<ClockWrapper>,
}

/// Builds the status snapshot from the loop's published status and the control plane's info.
pub fn status_provider(
    shared: Arc<LoopShared>,
    status: StatusReader,
    info: Arc<Mutex<PlaneInfo>>,
    rt_setup: Arc<Mutex<RtSetup>>,
    config_path: String,
    started: Instant,
    dropped: Arc<DropCounters>,
) -> StatusProvider {
    Arc::new(move || {
        let info = info.lock().unwrap_or_else(PoisonError::into_inner).clone();
        let rt = rt_setup
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .status_now();
        let s = status.latest();
        let legs: Vec<LegSnapshot> = s.driven().map(leg_snapshot).collect();
        let first = legs.first().cloned().unwrap_or_else(|| {
            leg_snapshot(&LegStatus::new(a1_proto::Leg::FR, Default::default()))
        });
        StatusSnapshot {
            state: s.state,
            fault_reason: s.fault,
            fault_detail: first.fault_detail.clone(),
            controller_mode: first.controller_mode,
            config_generation: s.generation,
            config_path: config_path.clone(),
            config_error: info.config_error.clone(),
            protocol: ProtocolCounters {
                sent: s.link.sent,
                send_errors: s.link.send_errors,
                received_valid: s.link.received_valid,
                received_invalid: s.link.received_invalid + s.link.foreign_source,
                superseded: s.link.superseded,
                recv_bound_hits: s.link.recv_bound_hits,
                kernel_drops: s.link.kernel_drops,
            },
            loop_counters: LoopCounters {
                ticks: s.ticks,
                stale_ticks: s.counts.stale_ticks,
                duplicate_states: s.counts.duplicate_states,
                reordered_states: s.counts.reordered_states,
                late_states: s.counts.late_states,
                tick_jumps: s.counts.tick_jumps,
                state_age_ms: s.counts.state_age_ns as f64 * 1e-6,
                implausible_states: leg_loop::names::Implausible::ALL
                    .iter()
                    .zip(s.counts.implausible_states)
                    .filter(|(_, n)| *n > 0)
                    .map(|(r, n)| (r.as_str().to_string(), n))
                    .collect(),
                samples_dropped: dropped.samples.load(std::sync::atomic::Ordering::Relaxed),
                events_dropped: dropped.events.load(std::sync::atomic::Ordering::Relaxed),
                limited_ticks: s.counts.limited_ticks,
                config_switch_latency_ticks: s.counts.switch_latency_ticks,
                config_switch_max_torque_step: s.counts.switch_max_torque_step,
                tracking_error: legs.iter().map(|l| l.tracking_error).fold(0.0, f64::max),
                setpoints: SetpointCounters {
                    taken: s.counts.setpoints_taken,
                    jumps: s.counts.setpoint_jumps,
                    timeouts: s.counts.setpoint_timeouts,
                    refused: leg_loop::names::SetpointRefusal::ALL
                        .iter()
                        .zip(s.counts.setpoint_refusals)
                        .filter(|(_, n)| *n > 0)
                        .map(|(r, n)| (r.as_str().to_string(), n))
                        .collect(),
                    controller_restarts: s.counts.controller_restarts,
                },
            },
            timing: shared.timing.summary(),
            rt,
            estimates: first.estimates.clone(),
            q: first.q,
            q_d: first.q_d,
            tau_cmd: first.tau_cmd,
            temperature: first.temperature,
            torque_derating: first.torque_derating,
            uptime_s: started.elapsed().as_secs_f64(),
            connected: s.connected,
            heartbeat: shared.heartbeat(),
            legs,
        }
    })
}

fn leg_snapshot(l: &LegStatus) -> LegSnapshot {
    let fault_detail = match (l.fault, l.fault_joint) {
        (leg_loop::FaultReason::None, _) => String::new(),
        (f, Some(j)) => format!("{} on joint {j}", f.as_str()),
        (f, None) => f.as_str().to_string(),
    };
    LegSnapshot {
        leg: l.leg,
        state: l.state,
        fault_reason: l.fault,
        fault_detail,
        controller_mode: l.mode,
        source: l.source,
        q: l.q,
        q_d: l.q_d,
        tau_cmd: l.tau_cmd,
        temperature: l.temperature,
        torque_derating: l.torque_derating,
        tracking_error: l.tracking_error,
        estimates: EstimatesSummary {
            count: l.estimates_count,
            leading: l.leading_estimates().to_vec(),
            prediction_error_norm: l.prediction_error_norm,
            sigma_min: l.sigma_min,
        },
    }
}

/// The driven leg as viewers draw it (None, with the reason logged, if the URDF will not
/// make one: the run goes on without `/tf` and `/robot_description`).
fn robot_view(cfg: &Config) -> Option<RobotView> {
    let text = match &cfg.urdf {
        Some(p) => match std::fs::read_to_string(p) {
            Ok(t) => t,
            Err(e) => {
                tracing::error!(path = %p.display(), error = %e, "no 3D view: cannot read the URDF");
                return None;
            }
        },
        None => leg_dynamics::A1_NOMINAL_URDF.to_string(),
    };
    let models: Result<Vec<_>, _> = cfg.driven_legs().map(|l| cfg.nominal_model(l)).collect();
    let view = models
        .map_err(anyhow::Error::new)
        .and_then(|m| RobotView::of_legs(m, &text).map_err(anyhow::Error::new));
    match view {
        Ok(v) => Some(v),
        Err(e) => {
            tracing::error!(error = %format!("{e:#}"), "no 3D view");
            None
        }
    }
}

/// Starts the live view when configured. A live view that cannot start (port taken) is
/// logged and left out: it is a window on the run, and the leg does not need it.
fn start_live_view(
    cfg: &Config,
    view: Option<&RobotView>,
    truth: LegTruths,
    time_base: a1legd_api::recording::TimeBase,
) -> Option<(LiveView, Feed)> {
    if !cfg.live.enabled {
        return None;
    }
    let view = view?.clone();
    let options = LiveOptions {
        listen: cfg.live.listen,
        rates: LiveRates {
            state_every: cfg.live.state_every,
            estimates_every: cfg.live.estimates_every,
            transforms_every: cfg.live.transforms_every,
        },
        view,
        time_base,
        truth,
    };
    match LiveView::start(options) {
        Ok((live, feed)) => {
            tracing::info!(
                url = live.url(),
                foxglove = %foxglove::AppUrl::new().with_websocket(live.url()),
                "live view (Foxglove WebSocket)"
            );
            Some((live, feed))
        }
        Err(e) => {
            tracing::error!(error = %e, "live view unavailable");
            None
        }
    }
}

/// Joins ROS 2 when configured. Like the live view, an interface that cannot start is logged
/// and left out.
fn start_ros2(
    cfg: &Config,
    time_base: a1legd_api::recording::TimeBase,
    setpoints: Option<SetpointSender>,
) -> Option<(Ros2Bridge, Feed)> {
    let r = &cfg.ros2;
    if !r.enabled {
        return None;
    }
    // Every driven leg's joints, in leg order.
    let mut joint_names = Vec::new();
    for leg in cfg.driven_legs() {
        match cfg.nominal_model(leg) {
            Ok(m) => joint_names.extend(m.joints().clone().map(|j| j.name)),
            Err(e) => {
                tracing::error!(error = %e, "ROS 2 interface unavailable");
                return None;
            }
        }
    }
    let period_s = cfg.realtime.period_ns as f64 * 1e-9;
    let options = Ros2BridgeOptions {
        node: Ros2Options {
            domain_id: r.domain_id,
            namespace: r.namespace.clone(),
            node_name: r.node_name.clone(),
            networks: r.networks.clone(),
            joint_names: joint_names.clone(),
            frame_id: a1legd_api::recording::robot_view::BASE_FRAME.to_string(),
            accept_setpoints: r.accept_setpoints,
        },
        every: (1.0 / (r.rate_hz * period_s)).round().max(1.0) as u64,
        legs: cfg.driven_legs().count(),
        time_base,
        setpoints: setpoints.map(|s| (cfg.setpoint_limits(), s)),
    };
    match Ros2Bridge::start(options) {
        Ok((bridge, feed)) => {
            tracing::info!(
                domain = r.domain_id,
                namespace = %r.namespace,
                node = %r.node_name,
                rate_hz = r.rate_hz,
                accept_setpoints = r.accept_setpoints,
                "ROS 2 interface: joint_states, joint_states_desired, diagnostics"
            );
            Some((bridge, feed))
        }
        Err(e) => {
            tracing::error!(error = %e, "ROS 2 interface unavailable");
            None
        }
    }
}

/// Runs the daemon until SIGTERM / SIGINT or the end of `duration`.
pub fn run(mut options: RunOptions) -> anyhow::Result<()> {
    let started = Instant::now();
    let cfg = Config::load(&options.config)?;
    tracing::info!(
        config = %cfg.path.display(),
        mode = %cfg.mode().name(),
        "starting"
    );

    let mut emulator = None;
    let robot_addr = if cfg.emulator.enabled {
        let (h, addr) = start_emulator(&cfg)?;
        tracing::info!(%addr, clock = %cfg.emulator.clock, "embedded emulator serving on loopback");
        emulator = Some(h);
        addr
    } else {
        cfg.robot.address
    };
    let endpoint = a1_proto::udp::PcEndpoint::bind(cfg.robot.local, robot_addr, cfg.robot.variant)
        .with_context(|| format!("cannot bind robot.local {}", cfg.robot.local))?;
    tracing::info!(
        local = %endpoint
            .local_addr()
            .map_or_else(|e| format!("unknown ({e})"), |a| a.to_string()),
        robot = %robot_addr,
        kernel_source_filter = endpoint.kernel_filter(),
        "UDP endpoint bound"
    );
    if !endpoint.kernel_filter() {
        tracing::warn!(
            "no kernel source filter on the robot socket: foreign datagrams are dropped only \
             after they were queued, and a flood can crowd out the robot's states"
        );
    }
    // The last gasp's own socket, bound now: a dead loop's watchdog opens nothing.
    let gasp_local = SocketAddr::new(cfg.robot.local.ip(), 0);
    let gasp_endpoint = a1_proto::udp::PcEndpoint::bind(gasp_local, robot_addr, cfg.robot.variant)
        .with_context(|| format!("cannot bind the last-gasp socket on {gasp_local}"))?;
    let wrap_clock = options.wrap_clock.take();

    let controllers = cfg.build_controllers()?;
    // Samples, not ticks: with four legs the ring holds a quarter of the time (2 s at the
    // default), which the recorder, draining it every few ms, never needs; the locked
    // memory stays what the configuration says.
    let (rt_tel, consumer, events) =
        leg_loop::telemetry::channel(cfg.telemetry.ring_capacity, 1024);
    let (handover_tx, handover_rx) = leg_loop::handover_channel();
    let (status_tx, status) = leg_loop::status_channel();
    let link = UdpLink::new(endpoint);
    let silencer = link.silencer();
    let params = cfg.loop_params(1);
    let gasp_plan = Arc::new(PlanSlot::new(Plan::of(&params)));
    let mut rt_loop = ControlLoop::new(link, params, controllers)?
        .with_handover(handover_rx)
        .with_telemetry(rt_tel)
        .with_status(status_tx);
    // A ring per setpoint source the configuration allows.
    let mut ros2_setpoints = None;
    if cfg.ros2.enabled && cfg.ros2.accept_setpoints {
        let (tx, rx) = setpoint_channel();
        rt_loop = rt_loop.with_setpoints(rx);
        ros2_setpoints = Some(tx);
    }
    let mut local_setpoints = None;
    if cfg.setpoints.local {
        let (tx, rx) = setpoint_channel();
        rt_loop = rt_loop.with_setpoints(rx);
        local_setpoints = Some(tx);
    }
    let shared = rt_loop.shared().clone();
    let rt_ended = Arc::new(AtomicBool::new(false));

    let rt_setup = Arc::new(Mutex::new(RtSetup::default()));
    let info = Arc::new(Mutex::new(PlaneInfo {
        handed_over: 1,
        ..PlaneInfo::default()
    }));
    let provider = status_provider(
        shared.clone(),
        status.clone(),
        info.clone(),
        rt_setup.clone(),
        cfg.path.display().to_string(),
        started,
        consumer.dropped.clone(),
    );

    // The RT thread reports its set-up before running, so require_rt can refuse to start.
    let (setup_tx, setup_rx) = crossbeam_channel::bounded::<RtSetup>(1);
    let (go_tx, go_rx) = crossbeam_channel::bounded::<bool>(1);
    let rtc = cfg.realtime.clone();
    let ended = EndFlag(rt_ended.clone());
    // Everything the loop uses is built: lock it in memory now, before the RT thread and the
    // service threads start (their stacks are then locked as they are touched).
    let memory = rtc.lock_memory.then(rt::lock_process_memory);
    let rt_thread = std::thread::Builder::new()
        .name("a1legd-rt".into())
        .stack_size(rt::RT_THREAD_STACK)
        .spawn(move || {
            // Dropped last, also when the loop panics: the watchdog sees the thread's end.
            let _ended = ended;
            let setup = rt::setup_current_thread(rtc.cpu, rtc.priority, memory, rtc.cpu_latency_us);
            let _ = setup_tx.send(setup.clone());
            if go_rx.recv().unwrap_or(false) {
                match wrap_clock {
                    None => {
                        setup.start_counting();
                        rt_loop.run(&mut rt::MonotonicClock);
                    }
                    Some(wrap) => {
                        let mut clock = wrap(rt::MonotonicClock);
                        setup.start_counting();
                        rt_loop.run(&mut clock);
                    }
                }
            }
            setup.record_end();
            rt_loop.shared().set_finished();
        })
        .context("cannot start the RT thread")?;
    let setup = setup_rx
        .recv()
        .context("the RT thread ended during set-up")?;
    let st = &setup.status;
    // Without SCHED_FIFO a busy machine can keep the loop off the CPU for 100 ms and more: a
    // tight last-gasp timeout would then kill a working daemon.
    let timeout_ns = if st.sched_fifo {
        cfg.realtime.watchdog_ns
    } else {
        cfg.realtime.watchdog_ns.max(DEGRADED_WATCHDOG_NS)
    };
    if timeout_ns != cfg.realtime.watchdog_ns {
        tracing::warn!(
            "RT loop DEGRADED: last-gasp watchdog timeout raised to {} ms (no SCHED_FIFO)",
            timeout_ns / 1_000_000
        );
    }
    // Filled once the recorder runs (after the loop started): the last gasp finishes it.
    let gasp_recording = Arc::new(OnceLock::new());
    let watchdog = Watchdog {
        recording: gasp_recording.clone(),
        events: events.clone(),
        shared: shared.clone(),
        thread_ended: rt_ended,
        silencer,
        status: status.clone(),
        plan: gasp_plan.clone(),
        endpoint: gasp_endpoint,
        timeout_ns,
    }
    .spawn(cfg.realtime.priority);
    let watchdog = match watchdog {
        Ok(w) => w,
        Err(e) => {
            let _ = go_tx.send(false);
            let _ = rt_thread.join();
            return Err(anyhow::Error::new(e).context("cannot start the last-gasp watchdog"));
        }
    };
    if st.realtime {
        tracing::info!(
            priority = st.priority,
            cpu = %st.cpu.map_or("any".to_string(), |c| c.to_string()),
            "RT loop: SCHED_FIFO, memory locked"
        );
    } else {
        for r in &st.degraded_reasons {
            tracing::warn!("RT loop DEGRADED: {r}");
        }
        if st.timer_slack_1ns {
            tracing::warn!("RT loop DEGRADED: running SCHED_OTHER with 1 ns timer slack");
        }
    }
    let refuse = cfg.realtime.require_rt && !st.sched_fifo;
    *rt_setup.lock().unwrap_or_else(PoisonError::into_inner) = setup.clone();
    let _ = go_tx.send(!refuse);
    if refuse {
        let _ = rt_thread.join();
        bail!(
            "realtime.require_rt is set and the RT loop could not get real-time scheduling: {}",
            st.degraded_reasons.join("; ")
        );
    }

    let time_base = a1legd_api::recording::TimeBase::from_system_clocks();
    let view = robot_view(&cfg);
    let truth = estimate_truth(&cfg);
    let live = start_live_view(&cfg, view.as_ref(), truth.clone(), time_base);
    let mut feeds = Vec::new();
    let live = live.map(|(l, f)| {
        feeds.push(f);
        l
    });
    let (cmd_tx, cmd_rx) = crossbeam_channel::unbounded::<Command>();
    let ros2 = start_ros2(&cfg, time_base, ros2_setpoints).map(|(r, f)| {
        feeds.push(f);
        r
    });
    let recorder_config = RecorderConfig {
        dir: cfg.recording.enabled.then(|| cfg.recording.dir.clone()),
        view,
        feeds,
        truth,
        metadata: [
            ("config".to_string(), cfg.path.display().to_string()),
            ("mode".to_string(), cfg.mode().name().to_string()),
            ("legs".to_string(), cfg.robot.legs.to_string()),
            ("robot".to_string(), cfg.robot.variant.to_string()),
        ]
        .into_iter()
        .collect(),
        ..RecorderConfig::default()
    };
    let recorder = match Recorder::start_with_time_base(recorder_config, consumer, time_base) {
        Ok(r) => r,
        Err(e) => {
            shared.request_stop();
            let _ = rt_thread.join();
            let _ = watchdog.join();
            return Err(anyhow::Error::new(e).context("cannot start the recording"));
        }
    };
    let _ = gasp_recording.set(recorder.finish_handle());
    if let Some(p) = recorder.path() {
        tracing::info!(path = %p.display(), "recording");
    }
    if let Some(dir) = cfg.status_socket.parent() {
        // Best effort for relative and temporary paths; /run/a1legd comes from systemd.
        let _ = std::fs::create_dir_all(dir);
    }
    // First, and stopped last: the e-stop nothing on the status socket can delay.
    let estop_service = match EstopService::start(EstopServiceConfig {
        socket_path: a1legd_api::estop::socket_beside(&cfg.status_socket),
        shared: shared.clone(),
        commands: cmd_tx.clone(),
    }) {
        Ok(s) => Some(s),
        Err(e) => {
            tracing::error!("e-stop socket unavailable (e-stops only over the status socket): {e}");
            None
        }
    };
    if let Some(s) = &estop_service {
        tracing::info!(path = %s.path().display(), "e-stop socket");
    }
    let setpoint_socket = local_setpoints.and_then(|sender| {
        let started = SetpointSocket::start(SetpointSocketConfig {
            socket_path: a1legd_api::setpoint_wire::socket_beside(&cfg.status_socket),
            limits: cfg.setpoint_limits(),
            sender,
        });
        match started {
            Ok(s) => {
                tracing::info!(path = %s.path().display(), "setpoint socket");
                Some(s)
            }
            Err(e) => {
                tracing::error!("setpoint socket unavailable (no local stream): {e}");
                None
            }
        }
    });
    let status_server = match StatusServer::start(StatusServerConfig {
        socket_path: cfg.status_socket.clone(),
        provider: provider.clone(),
        shared: shared.clone(),
        commands: cmd_tx,
        rearm: RearmPolicy::for_this_process(cfg.status_rearm_group.clone()),
        recorder: Some(recorder.stats()),
        live: live.as_ref().map(LiveView::stats),
        ros2: ros2.as_ref().map(Ros2Bridge::stats),
        local_setpoints: setpoint_socket.as_ref().map(SetpointSocket::stats),
    }) {
        Ok(s) => Some(s),
        Err(e) => {
            tracing::error!("status socket unavailable: {e}");
            None
        }
    };
    if let Some(s) = &status_server {
        tracing::info!(path = %s.path().display(), "status socket");
    }
    let notifier = crate::sdnotify::Notifier::from_env().unwrap_or_else(|e| {
        tracing::warn!("systemd notifications disabled: {e}");
        crate::sdnotify::Notifier::disabled()
    });
    let reloader = Reloader::new(
        cfg.clone(),
        1,
        handover_tx,
        (shared.clone(), status.clone()),
        events,
        info,
    )
    .with_last_gasp_plan(gasp_plan);
    let plane = control_plane::run(
        reloader,
        cmd_rx,
        PlaneOptions {
            notifier,
            duration: options.duration,
            status_line: cfg.telemetry.status_line,
        },
    );
    if plane.is_err() {
        // The control plane failed (e.g. signal set-up): nothing would ever stop the loop, and
        // the join below would wait for ever while the leg runs unattended.
        shared.request_stop();
    }
    let _ = rt_thread.join();
    // Returns once it saw the loop finish; after a dead loop it ends the process itself.
    let _ = watchdog.join();
    match recorder.stop() {
        Ok(Some(summary)) => tracing::info!(
            path = %summary.path.display(),
            samples = summary.samples,
            events = summary.events,
            bytes = summary.bytes,
            "recording finished"
        ),
        Ok(None) => {}
        Err(e) => tracing::error!("recording: {e}"),
    }
    if let Some(s) = status_server {
        s.shutdown();
    }
    if let Some(s) = estop_service {
        s.shutdown();
    }
    if let Some(s) = setpoint_socket {
        s.stop();
    }
    if let Some(l) = live {
        l.stop();
    }
    if let Some(r) = ros2 {
        let c = r.stats().counters();
        r.stop();
        tracing::info!(
            published = c.published,
            write_refused = c.write_refused,
            setpoints_accepted = c.setpoints_accepted,
            setpoints_refused = c.setpoints_refused,
            dropped = c.dropped,
            "ROS 2 interface stopped"
        );
    }
    if let Some(h) = emulator.take() {
        h.stop();
    }
    let snapshot = provider();
    if let Some(p) = &options.summary_json {
        std::fs::write(p, serde_json::to_vec_pretty(&snapshot)?)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    tracing::info!(
        ticks = snapshot.loop_counters.ticks,
        misses = snapshot.timing.deadline_misses,
        wake_p99_us = snapshot.timing.wake_latency.p99_ns / 1000,
        "stopped"
    );
    plane
}
