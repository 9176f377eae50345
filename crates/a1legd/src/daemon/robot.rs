//! The robot end of a run: the embedded emulator when configured, the loop's UDP endpoint and
//! the last gasp's own, and what the estimates are compared with.

use a1_proto::udp::PcEndpoint;
use a1legd_api::config::Config;
use a1legd_api::recording::estimate_error::{EstimateTruth, LegTruths};
use anyhow::Context;
use std::net::SocketAddr;
use std::time::Duration;

/// The robot's endpoints; the emulator (when it is the robot) stops when this is dropped.
pub(super) struct Robot {
    pub emulator: Option<mock_motor::MockMotorHandle>,
    /// The loop's socket.
    pub endpoint: PcEndpoint,
    /// The last gasp's own socket, bound now: a dead loop's watchdog opens nothing.
    pub gasp_endpoint: PcEndpoint,
}

impl Robot {
    pub fn connect(cfg: &Config) -> anyhow::Result<Robot> {
        let mut emulator = None;
        let robot_addr = if cfg.emulator.enabled {
            let (h, addr) = start_emulator(cfg)?;
            tracing::info!(%addr, clock = %cfg.emulator.clock, "embedded emulator serving on loopback");
            emulator = Some(h);
            addr
        } else {
            cfg.robot.address
        };
        let endpoint = PcEndpoint::bind(cfg.robot.local, robot_addr, cfg.robot.variant)
            .with_context(|| format!("cannot bind robot.local {}", cfg.robot.local))?;
        log_endpoint(&endpoint, robot_addr);
        let gasp_local = SocketAddr::new(cfg.robot.local.ip(), 0);
        let gasp_endpoint = PcEndpoint::bind(gasp_local, robot_addr, cfg.robot.variant)
            .with_context(|| format!("cannot bind the last-gasp socket on {gasp_local}"))?;
        Ok(Robot {
            emulator,
            endpoint,
            gasp_endpoint,
        })
    }
}

fn log_endpoint(endpoint: &PcEndpoint, robot_addr: SocketAddr) {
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
}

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
pub(super) fn estimate_truth(cfg: &Config) -> LegTruths {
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
