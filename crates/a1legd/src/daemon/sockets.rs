//! The operator's ways in, beside the status socket's path: the e-stop socket, the local
//! setpoint socket and the status socket. Each that cannot start is logged and left out (the
//! leg's own safety does not depend on any of them).

use crate::estop::{EstopService, EstopServiceConfig};
use crate::setpoint_socket::{SetpointSocket, SetpointSocketConfig};
use crate::status::{Command, RearmPolicy, StatusPart, StatusServer, StatusServerConfig};
use a1legd_api::config::Config;
use a1legd_api::status::StatusProvider;
use leg_loop::LoopShared;
use leg_loop::stream::SetpointSender;
use std::sync::Arc;

/// The sockets being served; dropping this closes them in reverse order of their start, the
/// e-stop (started first, so nothing on the status socket can delay it) last.
pub(super) struct Sockets {
    _status: Option<StatusServer>,
    _setpoints: Option<SetpointSocket>,
    _estop: Option<EstopService>,
}

/// What the sockets act on and report.
pub(super) struct SocketInputs<'a> {
    pub shared: Arc<LoopShared>,
    pub provider: StatusProvider,
    /// Commands the status and e-stop sockets applied, for the control plane.
    pub commands: crossbeam_channel::Sender<Command>,
    pub local_setpoints: Option<SetpointSender>,
    pub outputs: &'a super::outputs::Outputs,
}

impl Sockets {
    pub fn start(cfg: &Config, inputs: SocketInputs<'_>) -> Sockets {
        if let Some(dir) = cfg.status_socket.parent() {
            // Best effort for relative and temporary paths; /run/a1legd comes from systemd.
            let _ = std::fs::create_dir_all(dir);
        }
        let estop = started(
            "e-stop socket",
            "e-stops only over the status socket",
            EstopService::start(EstopServiceConfig {
                socket_path: a1legd_api::estop::socket_beside(&cfg.status_socket),
                shared: inputs.shared.clone(),
                commands: inputs.commands.clone(),
            }),
            EstopService::path,
        );
        let setpoints = inputs.local_setpoints.and_then(|sender| {
            started(
                "setpoint socket",
                "no local stream",
                SetpointSocket::start(SetpointSocketConfig {
                    socket_path: a1legd_api::setpoint_wire::socket_beside(&cfg.status_socket),
                    limits: cfg.setpoint_limits(),
                    sender,
                }),
                SetpointSocket::path,
            )
        });
        let mut parts = inputs.outputs.status_parts();
        parts.extend(setpoints.as_ref().map(|s| s.stats() as Arc<dyn StatusPart>));
        let status = started(
            "status socket",
            "no status, re-arm or source switch",
            StatusServer::start(StatusServerConfig {
                socket_path: cfg.status_socket.clone(),
                provider: inputs.provider,
                shared: inputs.shared,
                commands: inputs.commands,
                rearm: RearmPolicy::for_this_process(cfg.status_rearm_group.clone()),
                parts,
            }),
            StatusServer::path,
        );
        Sockets {
            _status: status,
            _setpoints: setpoints,
            _estop: estop,
        }
    }
}

/// The socket when it started (its path logged), or `None` with what is lost logged.
fn started<S, E: std::fmt::Display>(
    what: &str,
    without: &str,
    start: Result<S, E>,
    path: fn(&S) -> &std::path::Path,
) -> Option<S> {
    match start {
        Ok(s) => {
            tracing::info!(path = %path(&s).display(), "{what}");
            Some(s)
        }
        Err(e) => {
            tracing::error!("{what} unavailable ({without}): {e}");
            None
        }
    }
}
