//! `[trajectory]`: the reference path.

use super::{ConfigError, Cx};
use adaptive::reference::HarmonicReference;
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawTrajectory {
    offset: [f64; 3],
    amplitude: [f64; 3],
    frequency_hz: [f64; 3],
    /// Natural frequency of the critically damped reference model, rad/s.
    omega: f64,
    /// The path's clock eases in over this long at every start of Run, s.
    fade_in_s: f64,
}

impl Default for RawTrajectory {
    fn default() -> Self {
        let h = HarmonicReference::paper();
        Self {
            // The calf centre sits 0.1 rad further from its upper limit than the paper's
            // moved centre (-1.6), so tracking errors do not reach the protection band.
            offset: [h.offset[0], h.offset[1], -1.7],
            amplitude: h.amplitude,
            frequency_hz: h.frequency_hz,
            omega: 8.0,
            fade_in_s: 0.2,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryConfig {
    pub reference: HarmonicReference,
    pub omega: f64,
    /// Soft start of the path at every start of Run, s (0: none).
    pub fade_in_s: f64,
}

impl RawTrajectory {
    pub(super) fn build(self, cx: &Cx) -> Result<TrajectoryConfig, ConfigError> {
        for j in 0..3 {
            cx.in_range(
                &format!("trajectory.frequency_hz[{j}]"),
                self.frequency_hz[j],
                0.0,
                5.0,
                "Hz",
            )?;
            cx.in_range(
                &format!("trajectory.amplitude[{j}]"),
                self.amplitude[j],
                -2.0,
                2.0,
                "rad",
            )?;
            cx.in_range(
                &format!("trajectory.offset[{j}]"),
                self.offset[j],
                -3.2,
                4.2,
                "rad",
            )?;
        }
        cx.in_range("trajectory.omega", self.omega, 0.1, 200.0, "rad/s")?;
        cx.in_range("trajectory.fade_in_s", self.fade_in_s, 0.0, 10.0, "s")?;
        Ok(TrajectoryConfig {
            reference: HarmonicReference {
                offset: self.offset,
                amplitude: self.amplitude,
                frequency_hz: self.frequency_hz,
            },
            omega: self.omega,
            fade_in_s: self.fade_in_s,
        })
    }
}

impl TrajectoryConfig {
    /// The whole path must stay `band` inside the joint limits (`[limits]` sets the band).
    pub(super) fn check_inside_band(
        &self,
        joint_limits: &[(f64, f64); 3],
        band: f64,
        cx: &Cx,
    ) -> Result<(), ConfigError> {
        for (j, (lo, hi)) in self.reference.range().iter().enumerate() {
            let (jl, jh) = joint_limits[j];
            if *lo < jl + band || *hi > jh - band {
                return Err(cx.err(
                    &format!("trajectory.offset[{j}]"),
                    self.reference.offset[j],
                    format!(
                        "the path reaches [{lo:.3}, {hi:.3}] rad, outside the protection band \
                         [{:.3}, {:.3}] rad of joint {j}",
                        jl + band,
                        jh - band
                    ),
                ));
            }
        }
        Ok(())
    }
}
