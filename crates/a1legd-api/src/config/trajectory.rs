//! `[trajectory]`: the reference path: the paper's harmonic (offset, amplitude, frequency),
//! or a CSV file of points (`file`: time and three joint positions a row) through which a C2
//! spline runs, held at its end or looped. A path of points is checked at load along its
//! whole length, between the points too, against the joint limits less the protection band
//! and against `max_velocity` and `max_acceleration`; an error names the rows.

use super::context::{ConfigError, Cx, resolve};
use adaptive::reference::{HarmonicReference, PathReference};
use adaptive::spline::{PathEnd, SplinePath};
use serde::Deserialize;
use std::path::PathBuf;
use std::sync::Arc;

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
    /// A CSV file of points (time, hip, thigh, calf) instead of the harmonic.
    file: Option<PathBuf>,
    /// What a path of points does after its last point.
    end: PathEnd,
    /// Limits of a path of points (the file's, and setpoints from ROS 2).
    max_velocity: f64,
    max_acceleration: f64,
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
            file: None,
            end: PathEnd::Hold,
            max_velocity: 6.0,
            max_acceleration: 60.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryConfig {
    /// The harmonic path; also what the controller's gains are designed along.
    pub reference: HarmonicReference,
    /// The path of points read from `trajectory.file`, when set: the loop follows it.
    pub points: Option<Arc<SplinePath>>,
    pub omega: f64,
    /// Soft start of the path at every start of Run, s (0: none).
    pub fade_in_s: f64,
    /// Largest joint speed and acceleration a path of points may ask for.
    pub max_velocity: f64,
    pub max_acceleration: f64,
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
        cx.in_range(
            "trajectory.max_acceleration",
            self.max_acceleration,
            1e-3,
            1000.0,
            "rad/s^2",
        )?;
        let points = match &self.file {
            None => None,
            Some(file) => Some(Arc::new(read_points(
                &resolve(cx.base, file),
                self.end,
                cx,
            )?)),
        };
        Ok(TrajectoryConfig {
            reference: HarmonicReference {
                offset: self.offset,
                amplitude: self.amplitude,
                frequency_hz: self.frequency_hz,
            },
            points,
            omega: self.omega,
            fade_in_s: self.fade_in_s,
            max_velocity: self.max_velocity,
            max_acceleration: self.max_acceleration,
        })
    }
}

fn read_points(path: &std::path::Path, end: PathEnd, cx: &Cx) -> Result<SplinePath, ConfigError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| cx.err("trajectory.file", &shown, format!("cannot read it: {e}")))?;
    SplinePath::from_csv(&text, end).map_err(|e| cx.err("trajectory.file", &shown, e.to_string()))
}

impl TrajectoryConfig {
    /// The path the loop follows: the file's points, else the harmonic.
    pub fn path(&self) -> PathReference {
        match &self.points {
            Some(p) => PathReference::Points(p.clone()),
            None => PathReference::Harmonic(self.reference),
        }
    }

    /// The whole path must stay `band` inside the joint limits (`[limits]` sets the band); a
    /// path of points also under its speed and acceleration limits, the speed under
    /// `velocity_trip` (what trips the supervisor).
    pub(super) fn check_inside_band(
        &self,
        joint_limits: &[(f64, f64); 3],
        band: f64,
        velocity_trip: f64,
        cx: &Cx,
    ) -> Result<(), ConfigError> {
        if !(self.max_velocity > 0.0 && self.max_velocity < velocity_trip) {
            return Err(cx.err(
                "trajectory.max_velocity",
                self.max_velocity,
                format!("expected a speed in (0, {velocity_trip}) rad/s (under limits.velocity, which trips)"),
            ));
        }
        if let Some(points) = &self.points {
            return points
                .check_limits(
                    joint_limits.map(|l| l.0),
                    joint_limits.map(|l| l.1),
                    band,
                    [self.max_velocity; 3],
                    [self.max_acceleration; 3],
                )
                .map_err(|e| cx.err("trajectory.file", "its points", e.to_string()));
        }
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
