//! The truth file: what the emulated robot really is (assets/truth/*.toml).

use std::path::{Path, PathBuf};

use leg_dynamics::{Leg, LegModel};
use serde::Deserialize;

/// The repository's default truth file, embedded so that the default configuration runs
/// without any file on disk.
const A1_2022_TOML: &str = include_str!("../../../assets/truth/a1-2022.toml");

/// Errors reading or validating a truth file.
#[derive(Debug, thiserror::Error)]
pub enum TruthError {
    #[error("cannot read truth file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("truth file {origin} is not valid: {message}")]
    Parse { origin: String, message: String },
    #[error("truth file {origin}: `{field}` is {found}, expected {expected}")]
    Invalid {
        origin: String,
        field: &'static str,
        found: String,
        expected: &'static str,
    },
}

/// Where the rigid-body parameters of the true leg come from.
#[derive(Debug, Clone, PartialEq)]
pub enum RigidBody {
    /// A URDF file (resolved against the truth file's directory).
    Urdf(PathBuf),
    /// The 2022 inertial set built into leg-dynamics (`LegModel::a1_true_2022`); used by the
    /// embedded default, whose URDF path would be meaningless without the repository.
    BuiltinA1_2022,
}

/// Actuator limits and the stop-mode model, joint side.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorTruth {
    /// Peak torque, N m (applied torque is clamped to +-this).
    pub torque_limit: f64,
    /// No-load speed, rad/s: the motor cannot drive the joint faster than this.
    pub velocity_limit: f64,
    /// Mode 0x00: tau = -brake_damping * dq, N m s / rad.
    pub brake_damping: f64,
}

/// Sensor effects.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorTruth {
    /// Encoder resolution, rad (q is reported rounded to a multiple of it).
    pub encoder_resolution: f64,
    /// Time constant of the motor's own velocity estimate (a first-order lag of the joint
    /// velocity), s; 0: no lag.
    pub velocity_lag: f64,
    /// Standard deviation of the Gaussian noise on the reported velocity, rad/s.
    pub velocity_noise_std: f64,
    /// Standard deviation of the Gaussian noise on the reported torque estimate, N m.
    pub torque_noise_std: f64,
}

/// Hard stops at the joint limits: a penalty spring-damper.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardStops {
    pub enabled: bool,
    /// N m / rad of penetration.
    pub stiffness: f64,
    /// N m s / rad, only while moving further into the stop.
    pub damping: f64,
}

/// Integration scheme of the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum IntegratorKind {
    /// v += h a(q, v); q += h v (MuJoCo's default "Euler").
    #[serde(rename = "semi-implicit-euler")]
    SemiImplicitEuler,
    /// Classical fourth-order Runge-Kutta, torque held over the substep.
    #[serde(rename = "rk4")]
    Rk4,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Integrator {
    pub kind: IntegratorKind,
    /// Largest substep, s. A step of `period` is split into ceil(period / dt) equal substeps;
    /// the motor law is evaluated at every substep (the driver's fast inner loop).
    pub dt: f64,
}

/// The emulated true robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub rigid_body: RigidBody,
    /// Reflected rotor inertia per joint (hip, thigh, calf), kg m^2.
    pub armature: [f64; 3],
    /// Viscous friction per joint, N m s / rad.
    pub viscous: [f64; 3],
    /// Dry (Coulomb) friction per joint, N m.
    pub coulomb: [f64; 3],
    /// Velocity scale of the tanh that smooths dry friction, rad/s.
    pub coulomb_smoothing: f64,
    /// Point mass at the foot, unknown to the controller, kg.
    pub payload_mass: f64,
    pub motor: MotorTruth,
    pub sensors: SensorTruth,
    pub limits: HardStops,
    pub integrator: Integrator,
}

/// The file as written; `Truth` adds resolved paths.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TruthFile {
    urdf: PathBuf,
    armature: [f64; 3],
    viscous: [f64; 3],
    coulomb: [f64; 3],
    coulomb_smoothing: f64,
    payload_mass: f64,
    motor: MotorTruth,
    sensors: SensorTruth,
    limits: HardStops,
    integrator: Integrator,
}

impl Truth {
    /// Reads a truth file; its `urdf` path is taken relative to the file's directory.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Truth, TruthError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| TruthError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let origin = path.display().to_string();
        let file = parse(&text, &origin)?;
        let urdf = base.join(&file.urdf);
        let truth = Truth::from_file(file, RigidBody::Urdf(urdf));
        truth.validate(&origin)?;
        Ok(truth)
    }

    /// Parses truth text; a relative `urdf` path is resolved against `base_dir`.
    pub fn from_toml_str(text: &str, base_dir: &Path) -> Result<Truth, TruthError> {
        let origin = "<text>";
        let file = parse(text, origin)?;
        let urdf = base_dir.join(&file.urdf);
        let truth = Truth::from_file(file, RigidBody::Urdf(urdf));
        truth.validate(origin)?;
        Ok(truth)
    }

    /// The repository's `assets/truth/a1-2022.toml`, embedded at build time, with the rigid
    /// body taken from leg-dynamics' built-in 2022 set (the same numbers as its URDF).
    pub fn a1_2022() -> Truth {
        let origin = "embedded a1-2022.toml";
        // The embedded file is part of this crate's source and is checked by a unit test, so a
        // failure here is a build defect, not bad input.
        let file = match parse(A1_2022_TOML, origin) {
            Ok(file) => file,
            Err(e) => panic!("{e}"),
        };
        let truth = Truth::from_file(file, RigidBody::BuiltinA1_2022);
        if let Err(e) = truth.validate(origin) {
            panic!("{e}");
        }
        truth
    }

    fn from_file(file: TruthFile, rigid_body: RigidBody) -> Truth {
        Truth {
            rigid_body,
            armature: file.armature,
            viscous: file.viscous,
            coulomb: file.coulomb,
            coulomb_smoothing: file.coulomb_smoothing,
            payload_mass: file.payload_mass,
            motor: file.motor,
            sensors: file.sensors,
            limits: file.limits,
            integrator: file.integrator,
        }
    }

    /// The true rigid-body model of `leg`, payload included (what the plant integrates); the
    /// error names the URDF that did not load.
    pub fn leg_model(&self, leg: Leg) -> Result<LegModel, String> {
        let model = match &self.rigid_body {
            RigidBody::BuiltinA1_2022 => LegModel::a1_true_2022(leg),
            RigidBody::Urdf(path) => LegModel::from_urdf_path(path, leg)
                .map_err(|e| format!("{}: {e}", path.display()))?,
        };
        Ok(model.with_foot_payload(self.payload_mass))
    }

    /// Every physical quantity finite and in its range.
    pub fn validate(&self, origin: &str) -> Result<(), TruthError> {
        let invalid = |field: &'static str, found: f64, expected: &'static str| {
            Err(TruthError::Invalid {
                origin: origin.to_string(),
                field,
                found: format!("{found}"),
                expected,
            })
        };
        let non_negative = "a finite number >= 0";
        let positive = "a finite number > 0";
        for (field, values) in [
            ("armature", &self.armature),
            ("viscous", &self.viscous),
            ("coulomb", &self.coulomb),
        ] {
            for &v in values {
                if !(v.is_finite() && v >= 0.0) {
                    return invalid(field, v, non_negative);
                }
            }
        }
        let checks: [(&'static str, f64, bool); 12] = [
            ("coulomb_smoothing", self.coulomb_smoothing, true),
            ("payload_mass", self.payload_mass, false),
            ("motor.torque_limit", self.motor.torque_limit, true),
            ("motor.velocity_limit", self.motor.velocity_limit, true),
            ("motor.brake_damping", self.motor.brake_damping, false),
            (
                "sensors.encoder_resolution",
                self.sensors.encoder_resolution,
                false,
            ),
            ("sensors.velocity_lag", self.sensors.velocity_lag, false),
            (
                "sensors.velocity_noise_std",
                self.sensors.velocity_noise_std,
                false,
            ),
            (
                "sensors.torque_noise_std",
                self.sensors.torque_noise_std,
                false,
            ),
            ("limits.stiffness", self.limits.stiffness, false),
            ("limits.damping", self.limits.damping, false),
            ("integrator.dt", self.integrator.dt, true),
        ];
        for (field, v, strictly_positive) in checks {
            if strictly_positive {
                if !(v.is_finite() && v > 0.0) {
                    return invalid(field, v, positive);
                }
            } else if !(v.is_finite() && v >= 0.0) {
                return invalid(field, v, non_negative);
            }
        }
        Ok(())
    }
}

fn parse(text: &str, origin: &str) -> Result<TruthFile, TruthError> {
    toml::from_str(text).map_err(|e: toml::de::Error| TruthError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_parses_with_the_documented_values() {
        let t = Truth::a1_2022();
        assert_eq!(t.rigid_body, RigidBody::BuiltinA1_2022);
        assert_eq!(t.armature, [0.01; 3]);
        assert_eq!(t.motor.torque_limit, 33.5);
        assert_eq!(t.motor.velocity_limit, 21.0);
        assert_eq!(t.integrator.kind, IntegratorKind::SemiImplicitEuler);
        assert_eq!(t.sensors.velocity_noise_std, 0.1);
        assert_eq!(t.sensors.velocity_lag, 0.002);
    }

    #[test]
    fn the_ideal_twin_differs_only_in_its_sensors() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/truth");
        let realistic = Truth::from_path(dir.join("a1-2022.toml")).unwrap();
        let ideal = Truth::from_path(dir.join("a1-2022-ideal.toml")).unwrap();
        assert_eq!(ideal.sensors.velocity_lag, 0.0);
        assert_eq!(ideal.sensors.torque_noise_std, 0.0);
        assert!(ideal.sensors.velocity_noise_std < realistic.sensors.velocity_noise_std);
        assert_eq!(
            Truth {
                sensors: realistic.sensors.clone(),
                ..ideal
            },
            realistic
        );
    }

    #[test]
    fn relative_urdf_path_resolves_against_the_file() {
        let t = Truth::from_toml_str(A1_2022_TOML, Path::new("/some/dir/truth")).unwrap();
        assert_eq!(
            t.rigid_body,
            RigidBody::Urdf(PathBuf::from("/some/dir/truth/../urdf/a1_2022.urdf"))
        );
    }

    #[test]
    fn unknown_key_is_named_in_the_error() {
        let text = A1_2022_TOML.replace("payload_mass = 0.0", "payload_mass = 0.0\nbogus = 1");
        let err = Truth::from_toml_str(&text, Path::new(".")).unwrap_err();
        assert!(err.to_string().contains("bogus"), "{err}");
    }

    #[test]
    fn negative_value_is_named_in_the_error() {
        let text = A1_2022_TOML.replace("brake_damping = 1.0", "brake_damping = -1.0");
        let err = Truth::from_toml_str(&text, Path::new(".")).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("motor.brake_damping") && msg.contains("-1"),
            "{msg}"
        );
    }

    #[test]
    fn unknown_integrator_is_rejected() {
        let text = A1_2022_TOML.replace("\"semi-implicit-euler\"", "\"leapfrog\"");
        let err = Truth::from_toml_str(&text, Path::new(".")).unwrap_err();
        assert!(err.to_string().contains("leapfrog"), "{err}");
    }

    #[test]
    fn missing_file_names_the_path() {
        let err = Truth::from_path("/nonexistent/truth.toml").unwrap_err();
        assert!(err.to_string().contains("/nonexistent/truth.toml"), "{err}");
    }
}
