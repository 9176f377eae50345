//! The status snapshot: built on a status request from the loop's published status and the
//! control plane's info.

use crate::control_plane::PlaneInfo;
use crate::rt::RtSetup;
use a1legd_api::status::{
    EstimatesSummary, LegSnapshot, LoopCounters, ProtocolCounters, SetpointCounters,
    StatusProvider, StatusSnapshot,
};
use leg_loop::names::{Implausible, SetpointRefusal};
use leg_loop::telemetry::DropCounters;
use leg_loop::{LegStatus, LinkCounters, LoopShared, LoopStatus, StatusReader};
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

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
        let config_error = info
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .config_error
            .clone();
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
            config_error,
            protocol: protocol_counters(&s.link),
            loop_counters: loop_counters(&s, &legs, &dropped),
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

/// The link's counters; `received_invalid` counts every datagram dropped, the foreign ones
/// (from another source than the robot) included.
fn protocol_counters(link: &LinkCounters) -> ProtocolCounters {
    ProtocolCounters {
        sent: link.sent,
        send_errors: link.send_errors,
        received_valid: link.received_valid,
        received_invalid: link.received_invalid + link.foreign_source,
        superseded: link.superseded,
        recv_bound_hits: link.recv_bound_hits,
        kernel_drops: link.kernel_drops,
    }
}

fn loop_counters(s: &LoopStatus, legs: &[LegSnapshot], dropped: &DropCounters) -> LoopCounters {
    let c = &s.counts;
    LoopCounters {
        ticks: s.ticks,
        stale_ticks: c.stale_ticks,
        duplicate_states: c.duplicate_states,
        reordered_states: c.reordered_states,
        late_states: c.late_states,
        tick_jumps: c.tick_jumps,
        state_age_ms: c.state_age_ns as f64 * 1e-6,
        implausible_states: nonzero_by_name(
            Implausible::ALL.iter().map(|r| r.as_str()),
            &c.implausible_states,
        ),
        samples_dropped: dropped.samples.load(Ordering::Relaxed),
        events_dropped: dropped.events.load(Ordering::Relaxed),
        limited_ticks: c.limited_ticks,
        config_switch_latency_ticks: c.switch_latency_ticks,
        config_switch_max_torque_step: c.switch_max_torque_step,
        tracking_error: legs.iter().map(|l| l.tracking_error).fold(0.0, f64::max),
        setpoints: SetpointCounters {
            taken: c.setpoints_taken,
            jumps: c.setpoint_jumps,
            timeouts: c.setpoint_timeouts,
            refused: nonzero_by_name(
                SetpointRefusal::ALL.iter().map(|r| r.as_str()),
                &c.setpoint_refusals,
            ),
            controller_restarts: c.controller_restarts,
        },
    }
}

/// The counts that are not zero, by their reason's name.
fn nonzero_by_name<'a>(
    names: impl Iterator<Item = &'a str>,
    counts: &[u64],
) -> BTreeMap<String, u64> {
    names
        .zip(counts.iter().copied())
        .filter(|(_, n)| *n > 0)
        .map(|(r, n)| (r.to_string(), n))
        .collect()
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
