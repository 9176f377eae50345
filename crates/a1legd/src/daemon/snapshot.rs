//! The status snapshot: built on a status request from the loop's published status and the
//! control plane's info.

use crate::control_plane::PlaneInfo;
use crate::rt::RtSetup;
use a1legd_api::status::{
    LegSnapshot, LoopCounters, SetpointCounters, StatusProvider, StatusSnapshot,
};
use leg_loop::names::{Implausible, SetpointRefusal};
use leg_loop::telemetry::DropCounters;
use leg_loop::{LoopShared, LoopStatus, StatusReader};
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
        let legs: Vec<LegSnapshot> = s.driven().map(LegSnapshot::of).collect();
        StatusSnapshot {
            state: s.state,
            fault_reason: s.fault,
            config_generation: s.generation,
            config_path: config_path.clone(),
            config_error,
            protocol: s.link,
            loop_counters: loop_counters(&s, &legs, &dropped),
            timing: shared.timing.summary(),
            rt,
            uptime_s: started.elapsed().as_secs_f64(),
            connected: s.connected,
            heartbeat: shared.heartbeat(),
            legs,
        }
    })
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
