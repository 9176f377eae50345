//! `[estimation]`: where the controllers' joint velocity comes from (live-reloadable: a
//! change carries the current estimate over, so the controller sees no step).

use super::context::{ConfigError, Cx};
use leg_loop::estimation::EstimationParams;
use leg_loop::names::VelocityEstimator;
use serde::Deserialize;

/// A frequency not written is the default, or a fifth of the loop's rate if that is lower
/// (a slow loop: 40 Hz would be beyond its Nyquist frequency).
const DEFAULT_SHARE_OF_RATE: f64 = 0.2;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawEstimation {
    velocity: VelocityEstimator,
    kalman_bandwidth_hz: Option<f64>,
    lowpass_cutoff_hz: Option<f64>,
}

impl RawEstimation {
    /// Frequencies must lie below the loop's Nyquist frequency (`period` s).
    pub(super) fn build(self, period: f64, cx: &Cx) -> Result<EstimationParams, ConfigError> {
        let nyquist = 0.5 / period;
        let defaults = EstimationParams::default();
        let slow = DEFAULT_SHARE_OF_RATE / period;
        let kalman = self
            .kalman_bandwidth_hz
            .unwrap_or(defaults.kalman_bandwidth_hz.min(slow));
        let lowpass = self
            .lowpass_cutoff_hz
            .unwrap_or(defaults.lowpass_cutoff_hz.min(slow));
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
            kalman_bandwidth_hz: frequency("estimation.kalman_bandwidth_hz", kalman)?,
            lowpass_cutoff_hz: frequency("estimation.lowpass_cutoff_hz", lowpass)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::config::Config;
    use leg_loop::names::VelocityEstimator;
    use std::path::Path;

    const MINIMAL: &str = "[robot]\nlocal = \"127.0.0.1:0\"\naddress = \"127.0.0.1:8007\"\n";

    fn parse(extra: &str) -> Result<Config, crate::config::ConfigError> {
        Config::parse(
            &format!("{MINIMAL}{extra}"),
            Path::new("/etc/a1legd/test.toml"),
        )
    }

    #[test]
    fn the_kalman_estimate_is_the_default_and_every_key_is_checked() {
        let c = parse("").unwrap();
        assert_eq!(c.estimation.velocity, VelocityEstimator::Kalman);
        assert_eq!(c.estimation.kalman_bandwidth_hz, 40.0);
        let c = parse("[estimation]\nvelocity = \"lowpass\"\nlowpass_cutoff_hz = 30\n").unwrap();
        assert_eq!(c.estimation.velocity, VelocityEstimator::LowPass);
        assert_eq!(c.estimation.lowpass_cutoff_hz, 30.0);
        assert_eq!(c.loop_params(1).first().unwrap().estimation, c.estimation);
        let e = parse("[estimation]\nvelocity = \"median\"\n").unwrap_err();
        assert!(e.to_string().contains("kalman, lowpass, raw"), "{e}");
        let e = parse("[estimation]\nkalman_bandwidth_hz = 600\n").unwrap_err();
        assert_eq!(e.key(), Some("estimation.kalman_bandwidth_hz"));
        assert!(e.to_string().contains("Nyquist"), "{e}");
        let e = parse("[estimation]\nlowpass_cutoff_hz = nan\n").unwrap_err();
        assert_eq!(e.key(), Some("estimation.lowpass_cutoff_hz"));
    }

    #[test]
    fn a_changed_estimator_is_reloaded_live_not_refused_as_restart_only() {
        let running = parse("").unwrap();
        let edited = parse("[estimation]\nvelocity = \"raw\"\nkalman_bandwidth_hz = 60\n").unwrap();
        assert!(running.restart_only_differences(&edited).is_empty());
        assert_ne!(
            running.loop_params(1).first().unwrap().estimation,
            edited.loop_params(2).first().unwrap().estimation
        );
    }

    #[test]
    fn a_slow_loop_gets_defaults_below_its_nyquist_frequency() {
        let slow = "[timeouts]\nstate_timeout_ms = 100.0\nfrozen_ms = 100.0\n[realtime]\nperiod_us = 20000\nwatchdog_ms = 100\n";
        let c = parse(slow).unwrap();
        assert!((c.estimation.kalman_bandwidth_hz - 10.0).abs() < 1e-9);
        assert!((c.estimation.lowpass_cutoff_hz - 10.0).abs() < 1e-9);
    }
}
