//! `[estimation]`: where the controllers' joint velocity comes from (live-reloadable: a
//! change carries the current estimate over, so the controller sees no step).

use super::{ConfigError, Cx};
use leg_loop::estimation::EstimationParams;
use leg_loop::names::VelocityEstimator;
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawEstimation {
    velocity: VelocityEstimator,
    kalman_bandwidth_hz: f64,
    lowpass_cutoff_hz: f64,
}

impl Default for RawEstimation {
    fn default() -> Self {
        let d = EstimationParams::default();
        Self {
            velocity: d.velocity,
            kalman_bandwidth_hz: d.kalman_bandwidth_hz,
            lowpass_cutoff_hz: d.lowpass_cutoff_hz,
        }
    }
}

impl RawEstimation {
    /// Frequencies must lie below the loop's Nyquist frequency (`period` s).
    pub(super) fn build(self, period: f64, cx: &Cx) -> Result<EstimationParams, ConfigError> {
        let nyquist = 0.5 / period;
        let frequency = |key: &str, v: f64| {
            if v.is_finite() && v >= 1.0 && v < nyquist {
                Ok(v)
            } else {
                Err(cx.err(
                    key,
                    v,
                    format!("expected a frequency in [1, {nyquist}) Hz (below the loop's Nyquist frequency)"),
                ))
            }
        };
        Ok(EstimationParams {
            velocity: self.velocity,
            kalman_bandwidth_hz: frequency(
                "estimation.kalman_bandwidth_hz",
                self.kalman_bandwidth_hz,
            )?,
            lowpass_cutoff_hz: frequency("estimation.lowpass_cutoff_hz", self.lowpass_cutoff_hz)?,
        })
    }
}
