//! Where the run's telemetry goes: the fan-out drains the loop's rings into its sinks, the
//! recording, the live view and ROS 2. A live view or a ROS 2 interface that cannot start is
//! logged and left out (a window on the run the leg does not need); a recording that cannot
//! start ends the run.

use crate::fanout::{FanOut, Feed, Sink};
use crate::live::{LiveOptions, LiveRates, LiveView};
use crate::recorder::{FinishHandle, RecorderConfig, Recording, RecordingHandle};
use crate::ros2::{Ros2Bridge, Ros2BridgeOptions};
use crate::status::StatusPart;
use a1legd_api::config::Config;
use a1legd_api::recording::TimeBase;
use a1legd_api::recording::estimate_error::LegTruths;
use a1legd_api::recording::robot_view::RobotView;
use a1legd_ros2::Ros2Options;
use anyhow::Context;
use leg_loop::stream::SetpointSender;
use leg_loop::telemetry::TelemetryConsumer;
use std::sync::Arc;

/// The running outputs. Dropped (or stopped) in reverse order of their start: the fan-out,
/// which feeds the others, first.
pub(super) struct Outputs {
    fanout: FanOut,
    pub recording: RecordingHandle,
    pub ros2: Option<Ros2Bridge>,
    pub live: Option<LiveView>,
}

impl Outputs {
    pub fn start(
        cfg: &Config,
        telemetry: TelemetryConsumer,
        ros2_setpoints: Option<SetpointSender>,
    ) -> anyhow::Result<Outputs> {
        let time_base = TimeBase::from_system_clocks();
        let view = robot_view(cfg);
        let truth = super::robot::estimate_truth(cfg);
        let mut sinks: Vec<Box<dyn Sink>> = Vec::new();
        let live = start_live_view(cfg, view.as_ref(), truth.clone(), time_base).map(|(l, f)| {
            sinks.push(Box::new(f));
            l
        });
        let ros2 = start_ros2(cfg, time_base, ros2_setpoints).map(|(r, f)| {
            sinks.push(Box::new(f));
            r
        });
        let recorder_config = RecorderConfig {
            dir: cfg.recording.enabled.then(|| cfg.recording.dir.clone()),
            view,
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
        let (sink, recording) =
            Recording::create(recorder_config, telemetry.dropped.clone(), time_base)
                .context("cannot start the recording")?;
        if let Some(p) = recording.path() {
            tracing::info!(path = %p.display(), "recording");
        }
        sinks.insert(0, Box::new(sink));
        let fanout =
            FanOut::start(telemetry, sinks).context("cannot start the telemetry fan-out")?;
        Ok(Outputs {
            fanout,
            recording,
            ros2,
            live,
        })
    }

    /// Each output's counters, for the status socket.
    pub fn status_parts(&self) -> Vec<Arc<dyn StatusPart>> {
        let mut parts: Vec<Arc<dyn StatusPart>> = vec![self.recording.stats()];
        parts.extend(self.live.as_ref().map(|l| l.stats() as Arc<dyn StatusPart>));
        parts.extend(self.ros2.as_ref().map(|r| r.stats() as Arc<dyn StatusPart>));
        parts
    }

    /// Lets the last gasp finish the recording when the loop is dead.
    pub fn finish_handle(&self) -> FinishHandle {
        self.recording.finish_handle(&self.fanout)
    }

    /// Finishes the recording (call it once the loop has pushed its last sample), then stops
    /// ROS 2 and the live view; logs what each did.
    pub fn stop(self) {
        match self.recording.finish(self.fanout) {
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
        if let Some(r) = self.ros2 {
            let counters = r.stats().counters();
            r.stop();
            tracing::info!(?counters, "ROS 2 interface stopped");
        }
        if let Some(l) = self.live {
            l.stop();
        }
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

/// Starts the live view when configured (and the view could be made).
fn start_live_view(
    cfg: &Config,
    view: Option<&RobotView>,
    truth: LegTruths,
    time_base: TimeBase,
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

/// Joins ROS 2 when configured.
fn start_ros2(
    cfg: &Config,
    time_base: TimeBase,
    setpoints: Option<SetpointSender>,
) -> Option<(Ros2Bridge, Feed)> {
    let r = &cfg.ros2;
    if !r.enabled {
        return None;
    }
    let options = match ros2_options(cfg, time_base, setpoints) {
        Ok(o) => o,
        Err(e) => {
            tracing::error!(error = %e, "ROS 2 interface unavailable");
            return None;
        }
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

fn ros2_options(
    cfg: &Config,
    time_base: TimeBase,
    setpoints: Option<SetpointSender>,
) -> Result<Ros2BridgeOptions, a1legd_api::config::ControllerBuildError> {
    let r = &cfg.ros2;
    // Every driven leg's joints, in leg order.
    let mut joint_names = Vec::new();
    for leg in cfg.driven_legs() {
        joint_names.extend(cfg.nominal_model(leg)?.joints().clone().map(|j| j.name));
    }
    let period_s = cfg.realtime.period_ns as f64 * 1e-9;
    Ok(Ros2BridgeOptions {
        node: Ros2Options {
            domain_id: r.domain_id,
            namespace: r.namespace.clone(),
            node_name: r.node_name.clone(),
            networks: r.networks.clone(),
            joint_names,
            frame_id: a1legd_api::recording::robot_view::BASE_FRAME.to_string(),
            accept_setpoints: r.accept_setpoints,
        },
        every: (1.0 / (r.rate_hz * period_s)).round().max(1.0) as u64,
        legs: cfg.driven_legs().count(),
        time_base,
        setpoints: setpoints.map(|s| (cfg.setpoint_limits(), s)),
    })
}
