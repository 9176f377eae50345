//! Controller configuration (serde), its validation and the two shipped presets.

use serde::{Deserialize, Serialize};

/// Largest filter-bank order supported (storage is fixed-size).
pub const MAX_FILTER_ORDER: usize = 16;

/// A configuration key that is wrong, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("controller config `{key}`: {reason}")]
    Invalid { key: &'static str, reason: String },
    #[error(
        "cannot switch controllers: `{key}` differs ({reason}); estimates cannot be carried over"
    )]
    Incompatible { key: &'static str, reason: String },
}

pub(crate) fn invalid(key: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key,
        reason: reason.into(),
    }
}

/// Which control law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// tau = -kd dq.
    Damping,
    /// PD toward the pose held when the mode was entered, plus estimated gravity.
    Hold,
    /// Slotine-Li: u = Y_c theta - K s, theta' = -gamma_c Y_c^T s (eq. 2.6-2.7).
    Conventional,
    /// Same u, composite update with the momentum extension (eq. 2.12).
    Composite,
    /// u = [Y_c - lambda Phi_p(q, s)] theta, composite update (eq. 3.9-3.10).
    #[default]
    Proposed,
}

impl Mode {
    /// Every mode, in declaration order.
    pub const ALL: &'static [Mode] = &[
        Mode::Damping,
        Mode::Hold,
        Mode::Conventional,
        Mode::Composite,
        Mode::Proposed,
    ];

    pub fn adapts(self) -> bool {
        matches!(self, Mode::Conventional | Mode::Composite | Mode::Proposed)
    }

    pub fn name(self) -> &'static str {
        match self {
            Mode::Damping => "damping",
            Mode::Hold => "hold",
            Mode::Conventional => "conventional",
            Mode::Composite => "composite",
            Mode::Proposed => "proposed",
        }
    }
}

/// The feedback gain K of the conventional and composite laws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum FeedbackGain {
    /// "lambda_mean_inertia": K = lambda * mean nominal M along the configured reference path
    /// (the paper's choice).
    Rule(GainRule),
    /// A diagonal K, N m s / rad.
    Diagonal([f64; 3]),
    /// A full symmetric positive definite K (rows).
    Matrix([[f64; 3]; 3]),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GainRule {
    LambdaMeanInertia,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Sliding-surface gain lambda, 1/s.
    pub lambda: f64,
    /// Tracking-error adaptation gain gamma_c.
    pub gamma_c: f64,
    /// Prediction-error (momentum extension) adaptation gain gamma_p; 0 disables it.
    pub gamma_p: f64,
    /// Feedback gain K (conventional and composite laws).
    pub k: FeedbackGain,
}

/// Rigid-body parameters per body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RigidSet {
    /// [m x_c, m y_c, m z_c, m, Ixx, Iyy, Izz] per body (21 for the leg), off-diagonal
    /// inertia neglected, as in the paper.
    Paper7,
    /// [m, m c, Ixx, Ixy, Iyy, Ixz, Iyz, Izz] per body (30 for the leg).
    Full10,
}

/// How regressor columns are scaled into relative parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scaling {
    /// By |nominal| (the paper), with a physical magnitude where the nominal entry is tiny.
    Nominal,
    /// By physical magnitudes: mass by the link mass, first moment by mass x link length,
    /// inertia by mass x length^2, actuator parameters by their expected size.
    Physical,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Parameterization {
    pub rigid: RigidSet,
    /// Adds per joint armature, viscous and dry friction (9 parameters).
    pub actuator: bool,
    pub scaling: Scaling,
    /// Initial armature estimate per joint, kg m^2 (only with `actuator`; the URDF has none).
    pub initial_armature: [f64; 3],
}

/// A spread of values over an interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpreadKind {
    Linear,
    Log,
}

/// Filter coefficients: an explicit list, or `order` values spread over [min, max].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged, deny_unknown_fields)]
pub enum Coefficients {
    List(Vec<f64>),
    Spread {
        spread: SpreadKind,
        min: f64,
        max: f64,
    },
}

impl Coefficients {
    /// The `order` coefficients (a list must have exactly `order` entries).
    pub fn values(
        &self,
        order: usize,
        key: &'static str,
    ) -> Result<[f64; MAX_FILTER_ORDER], ConfigError> {
        let mut out = [0.0; MAX_FILTER_ORDER];
        match self {
            Coefficients::List(list) => {
                if list.len() != order {
                    return Err(invalid(
                        key,
                        format!(
                            "has {} entries, expected filters.order = {order}",
                            list.len()
                        ),
                    ));
                }
                out[..order].copy_from_slice(list);
            }
            Coefficients::Spread { spread, min, max } => {
                for (i, v) in out.iter_mut().take(order).enumerate() {
                    let f = if order == 1 {
                        0.0
                    } else {
                        i as f64 / (order - 1) as f64
                    };
                    *v = match spread {
                        SpreadKind::Linear => min + f * (max - min),
                        SpreadKind::Log => min * (max / min).powf(f),
                    };
                }
            }
        }
        for v in &out[..order] {
            if !(v.is_finite() && *v > 0.0) {
                return Err(invalid(
                    key,
                    format!("contains {v}, expected positive finite values"),
                ));
            }
        }
        Ok(out)
    }
}

/// How the state-dependent filter input is held over a period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputHold {
    /// Zero-order hold at the previous sample (as method.md states it).
    Zoh,
    /// First-order hold between the previous and the current sample: removes the half-period
    /// lag that ZOH gives the regressor against the exactly held torque.
    Foh,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterBank {
    /// Order r (number of filters), 1..=16.
    pub order: usize,
    /// Poles alpha_i, 1/s.
    pub alpha: Coefficients,
    /// Gains beta_i.
    pub beta: Coefficients,
    /// Hold of the regressor input (the torque input is always exactly zero-order held).
    pub regressor_hold: InputHold,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Update {
    /// theta[k+1] = theta[k] + T theta' (the paper).
    Explicit,
    /// Implicit in the composite term: unconditionally stable in gamma_p.
    SemiImplicit,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    /// Each relative parameter stays within this distance of its nominal value (in units of
    /// its scale); none = unbounded.
    pub relative_box: Option<f64>,
    /// Masses, diagonal inertias, armature and friction stay non-negative.
    pub physical: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionFeedForward {
    /// Viscous coefficient per joint, N m s / rad.
    pub viscous: [f64; 3],
    /// Dry friction per joint, N m.
    pub coulomb: [f64; 3],
    /// Velocity scale of the smooth sign tanh(v / smoothing), rad/s.
    pub smoothing: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoldGains {
    pub kp: [f64; 3],
    pub kd: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// The blend after a switch of law or gains, applied by the control loop's command stage to
/// the torque it sends (the controller itself switches at once).
pub struct Switching {
    /// Ticks after a switch during which the commanded torque's step is bounded.
    pub ramp_ticks: u32,
    /// Largest change of any joint torque between consecutive ticks during the blend, N m.
    pub max_torque_step: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiagnosticsConfig {
    /// sigma_min of the extended regressor on the identifiable subspace is estimated from a
    /// capture of the Gram matrix at most every this many ticks (0 = never); each estimate is
    /// computed a bounded slice per tick, over some tens of ticks, and the next capture waits
    /// for it.
    pub sigma_min_every: u32,
}

/// Everything the controller needs to know.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    pub mode: Mode,
    /// Control period, s.
    pub period: f64,
    pub gains: Gains,
    pub parameters: Parameterization,
    pub filters: FilterBank,
    pub update: Update,
    pub bounds: Bounds,
    /// Friction feed-forward (used when actuator parameters are not adapted; with
    /// `parameters.actuator` these are the initial friction estimates).
    pub friction: FrictionFeedForward,
    /// Reference path used for the K rule and the identifiable-subspace sampling.
    pub reference: crate::reference::HarmonicReference,
    pub hold: HoldGains,
    pub damping_kd: [f64; 3],
    pub switching: Switching,
    pub diagnostics: DiagnosticsConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self::tuned()
    }
}

impl ControllerConfig {
    /// Exactly the paper's setup: 7 parameters per body scaled by the nominal set,
    /// lambda = 7, gamma_c = 0.5, gamma_p = 0.5, K = lambda * mean nominal M,
    /// r = 8 with beta over [6, 10] and alpha over [8, 12] (linear), explicit update.
    pub fn paper() -> Self {
        ControllerConfig {
            mode: Mode::Proposed,
            period: 1e-3,
            gains: Gains {
                lambda: 7.0,
                gamma_c: 0.5,
                gamma_p: 0.5,
                k: FeedbackGain::Rule(GainRule::LambdaMeanInertia),
            },
            parameters: Parameterization {
                rigid: RigidSet::Paper7,
                actuator: false,
                scaling: Scaling::Nominal,
                initial_armature: [0.0; 3],
            },
            filters: FilterBank {
                order: 8,
                alpha: Coefficients::Spread {
                    spread: SpreadKind::Linear,
                    min: 8.0,
                    max: 12.0,
                },
                beta: Coefficients::Spread {
                    spread: SpreadKind::Linear,
                    min: 6.0,
                    max: 10.0,
                },
                regressor_hold: InputHold::Zoh,
            },
            update: Update::Explicit,
            bounds: Bounds {
                relative_box: None,
                physical: false,
            },
            friction: FrictionFeedForward {
                viscous: [0.05; 3],
                coulomb: [0.2; 3],
                smoothing: 0.05,
            },
            reference: crate::reference::HarmonicReference::paper(),
            hold: HoldGains {
                kp: [40.0; 3],
                kd: [1.0; 3],
            },
            damping_kd: [1.0; 3],
            switching: Switching {
                ramp_ticks: 50,
                max_torque_step: 0.5,
            },
            diagnostics: DiagnosticsConfig {
                sigma_min_every: 100,
            },
        }
    }

    /// The daemon's default: full 10 parameters per body plus armature and friction per
    /// joint (39), physical scaling, 16 filters with log-spread poles over [2, 60] 1/s, the
    /// semi-implicit update, estimates kept physically consistent and within a box.
    /// lambda = 14 sets the error dynamics' double pole at -14 1/s: the loop hands the
    /// controller a leg at rest on the path's start, the path fades in over 0.2 s, and the
    /// start's error must settle within 0.5 s (lambda 12: 0.55 s, 13: 0.52 s, 14: 0.47 s in
    /// `a1leg experiment`, which runs the daemon's defaults). K of the conventional and
    /// composite laws follows lambda by the paper's rule, so every law gets the same feedback.
    pub fn tuned() -> Self {
        let mut c = Self::paper();
        c.gains.lambda = 14.0;
        c.gains.gamma_c = 0.5;
        c.gains.gamma_p = 5.0;
        c.parameters = Parameterization {
            rigid: RigidSet::Full10,
            actuator: true,
            scaling: Scaling::Physical,
            initial_armature: [0.0; 3],
        };
        c.filters = FilterBank {
            order: 16,
            alpha: Coefficients::Spread {
                spread: SpreadKind::Log,
                min: 2.0,
                max: 60.0,
            },
            beta: Coefficients::Spread {
                spread: SpreadKind::Log,
                min: 2.0,
                max: 60.0,
            },
            regressor_hold: InputHold::Foh,
        };
        c.update = Update::SemiImplicit;
        c.bounds = Bounds {
            relative_box: Some(3.0),
            physical: true,
        };
        c
    }

    /// Number of adapted parameters.
    pub fn parameter_count(&self) -> usize {
        let rigid = match self.parameters.rigid {
            RigidSet::Paper7 => 21,
            RigidSet::Full10 => 30,
        };
        rigid + if self.parameters.actuator { 9 } else { 0 }
    }

    /// Checks every key; the error names the first wrong one and why.
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("period", self.period)?;
        if self.period > 0.1 {
            return Err(invalid(
                "period",
                format!("is {} s, expected at most 0.1 s", self.period),
            ));
        }
        self.gains.validate()?;
        if self.parameters.actuator {
            for v in self.parameters.initial_armature {
                non_negative("parameters.initial_armature", v)?;
            }
        }
        self.filters.validate()?;
        if let Some(b) = self.bounds.relative_box {
            positive("bounds.relative_box", b)?;
        }
        for v in self.friction.viscous {
            non_negative("friction.viscous", v)?;
        }
        for v in self.friction.coulomb {
            non_negative("friction.coulomb", v)?;
        }
        positive("friction.smoothing", self.friction.smoothing)?;
        self.validate_per_joint()?;
        positive("switching.max_torque_step", self.switching.max_torque_step)?;
        Ok(())
    }

    /// The reference path and the hold and damping gains, joint by joint (the first wrong
    /// joint names the error, whichever key it is).
    fn validate_per_joint(&self) -> Result<(), ConfigError> {
        for j in 0..3 {
            non_negative("reference.frequency_hz", self.reference.frequency_hz[j])?;
            if !(self.reference.offset[j].is_finite() && self.reference.amplitude[j].is_finite()) {
                return Err(invalid("reference", "offset and amplitude must be finite"));
            }
            non_negative("hold.kp", self.hold.kp[j])?;
            non_negative("hold.kd", self.hold.kd[j])?;
            non_negative("damping_kd", self.damping_kd[j])?;
        }
        Ok(())
    }
}

impl Gains {
    fn validate(&self) -> Result<(), ConfigError> {
        positive("gains.lambda", self.lambda)?;
        non_negative("gains.gamma_c", self.gamma_c)?;
        non_negative("gains.gamma_p", self.gamma_p)?;
        match &self.k {
            FeedbackGain::Rule(_) => Ok(()),
            FeedbackGain::Diagonal(d) => d.iter().try_for_each(|v| non_negative("gains.k", *v)),
            FeedbackGain::Matrix(m) => validate_gain_matrix(m),
        }
    }
}

/// A full K must be finite, symmetric and positive semi-definite.
fn validate_gain_matrix(m: &[[f64; 3]; 3]) -> Result<(), ConfigError> {
    let k = nalgebra::Matrix3::from_fn(|i, j| m[i][j]);
    if !k.iter().all(|v| v.is_finite()) || (k - k.transpose()).norm() > 1e-9 * k.norm() {
        return Err(invalid("gains.k", "expected a finite symmetric matrix"));
    }
    if k.symmetric_eigenvalues().min() < 0.0 {
        return Err(invalid(
            "gains.k",
            "expected a positive semi-definite matrix",
        ));
    }
    Ok(())
}

impl FilterBank {
    fn validate(&self) -> Result<(), ConfigError> {
        let r = self.order;
        if r == 0 || r > MAX_FILTER_ORDER {
            return Err(invalid(
                "filters.order",
                format!("is {r}, expected 1..={MAX_FILTER_ORDER}"),
            ));
        }
        self.alpha.values(r, "filters.alpha")?;
        self.beta.values(r, "filters.beta")?;
        for (key, c) in [("filters.alpha", &self.alpha), ("filters.beta", &self.beta)] {
            if let Coefficients::Spread { min, max, .. } = c
                && min > max
            {
                return Err(invalid(key, format!("min {min} exceeds max {max}")));
            }
        }
        Ok(())
    }
}

fn positive(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("is {v}, expected a positive finite number"),
        ))
    }
}

fn non_negative(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("is {v}, expected a non-negative finite number"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_round_trip_through_toml() {
        for c in [ControllerConfig::paper(), ControllerConfig::tuned()] {
            c.validate().unwrap();
            let text = toml::to_string(&c).unwrap();
            let back: ControllerConfig = toml::from_str(&text).unwrap();
            assert_eq!(back, c);
        }
        assert_eq!(ControllerConfig::default(), ControllerConfig::tuned());
        assert_eq!(ControllerConfig::paper().parameter_count(), 21);
        assert_eq!(ControllerConfig::tuned().parameter_count(), 39);
        // n r >= l in both presets.
        for c in [ControllerConfig::paper(), ControllerConfig::tuned()] {
            assert!(3 * c.filters.order >= c.parameter_count());
        }
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let mut text = toml::to_string(&ControllerConfig::paper()).unwrap();
        text = text.replace("mode = \"proposed\"", "mode = \"proposed\"\nlamda = 3.0");
        let err = toml::from_str::<ControllerConfig>(&text)
            .unwrap_err()
            .to_string();
        assert!(err.contains("lamda"), "{err}");
    }

    #[test]
    fn validation_names_the_key() {
        let mut c = ControllerConfig::paper();
        c.gains.lambda = -1.0;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("gains.lambda")
        );
        let mut c = ControllerConfig::paper();
        c.filters.alpha = Coefficients::List(vec![1.0, 2.0]);
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("filters.alpha") && e.contains("2 entries"),
            "{e}"
        );
        let mut c = ControllerConfig::tuned();
        c.filters.order = 17;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("filters.order")
        );
    }

    #[test]
    fn spreads_cover_the_interval() {
        let lin = Coefficients::Spread {
            spread: SpreadKind::Linear,
            min: 8.0,
            max: 12.0,
        }
        .values(8, "a")
        .unwrap();
        assert_eq!(lin[0], 8.0);
        assert!((lin[7] - 12.0).abs() < 1e-12);
        assert!((lin[1] - lin[0] - 4.0 / 7.0).abs() < 1e-12);
        let log = Coefficients::Spread {
            spread: SpreadKind::Log,
            min: 2.0,
            max: 60.0,
        }
        .values(16, "a")
        .unwrap();
        assert!((log[15] - 60.0).abs() < 1e-9);
        let ratio = log[1] / log[0];
        assert!((log[9] / log[8] - ratio).abs() < 1e-12);
    }
}
