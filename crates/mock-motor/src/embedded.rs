//! The settings of an emulator embedded in a host process (the daemon's `[emulator]` table),
//! checked when the host reads its configuration: before anything is bound or loaded, so a
//! bad file is refused up front and not when the emulator starts.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use crate::{EmulatorClock, FaultSpec, FaultSpecError};

/// The settings as a configuration file writes them.
#[derive(Debug, Clone, Copy)]
pub struct EmbeddedSettings<'a> {
    /// Whether the host runs the emulator; the loopback rule applies only then.
    pub enabled: bool,
    /// "realtime" or "lockstep".
    pub clock: &'a str,
    /// IP address and port, e.g. "127.0.0.1:0".
    pub listen: &'a str,
    /// A [`FaultSpec`] ("" = none).
    pub faults: &'a str,
    /// Truth file, already resolved by the host (e.g. against its configuration's folder);
    /// `None` is the built-in 2022 set.
    pub truth: Option<&'a Path>,
    /// Start pose of the simulated leg, rad; `None` is [`crate::STANDING_POSE`].
    pub initial_q: Option<[f64; 3]>,
}

/// Settings that passed [`EmbeddedConfig::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct EmbeddedConfig {
    pub clock: EmulatorClock,
    pub listen: SocketAddr,
    pub faults: FaultSpec,
    /// An existing file, or `None` for the built-in truth.
    pub truth: Option<PathBuf>,
    pub initial_q: Option<[f64; 3]>,
}

/// The first setting of an [`EmbeddedSettings`] that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EmbeddedConfigError {
    #[error("unknown clock {found:?}, expected \"realtime\" or \"lockstep\"")]
    Clock { found: String },
    #[error("listen address {found:?} is not an IP address and port")]
    Listen { found: String },
    #[error("an embedded emulator serves on loopback only, not on {listen}")]
    NotLoopback { listen: SocketAddr },
    #[error(transparent)]
    Faults(#[from] FaultSpecError),
    #[error("truth file {} does not exist", path.display())]
    MissingTruth { path: PathBuf },
    #[error("initial_q[{joint}] = {value} rad is outside the joint limits [{lo}, {hi}] rad")]
    InitialQ {
        joint: usize,
        value: f64,
        lo: f64,
        hi: f64,
    },
}

impl EmbeddedConfig {
    /// Checks `settings` in the order of [`EmbeddedSettings`]' fields and reports the first
    /// problem. `joint_limits` are (lower, upper) per joint, rad: the host's own limits, so the
    /// emulated leg starts where the host accepts a measured pose.
    pub fn new(
        settings: &EmbeddedSettings<'_>,
        joint_limits: &[(f64, f64); 3],
    ) -> Result<EmbeddedConfig, EmbeddedConfigError> {
        let clock: EmulatorClock =
            settings
                .clock
                .parse()
                .map_err(|_| EmbeddedConfigError::Clock {
                    found: settings.clock.to_owned(),
                })?;
        let listen: SocketAddr =
            settings
                .listen
                .parse()
                .map_err(|_| EmbeddedConfigError::Listen {
                    found: settings.listen.to_owned(),
                })?;
        // An emulator reachable from the network could be taken for a robot by another host.
        if settings.enabled && !listen.ip().is_loopback() {
            return Err(EmbeddedConfigError::NotLoopback { listen });
        }
        let faults: FaultSpec = settings.faults.parse()?;
        if let Some(path) = settings.truth
            && !path.is_file()
        {
            return Err(EmbeddedConfigError::MissingTruth {
                path: path.to_path_buf(),
            });
        }
        if let Some(q) = settings.initial_q {
            for (joint, (&value, &(lo, hi))) in q.iter().zip(joint_limits).enumerate() {
                if !(value.is_finite() && value >= lo && value <= hi) {
                    return Err(EmbeddedConfigError::InitialQ {
                        joint,
                        value,
                        lo,
                        hi,
                    });
                }
            }
        }
        Ok(EmbeddedConfig {
            clock,
            listen,
            faults,
            truth: settings.truth.map(Path::to_path_buf),
            initial_q: settings.initial_q,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: [(f64, f64); 3] = [(-0.8, 0.8), (-1.0, 4.2), (-2.7, -0.9)];

    fn settings() -> EmbeddedSettings<'static> {
        EmbeddedSettings {
            enabled: true,
            clock: "Lockstep",
            listen: "127.0.0.1:0",
            faults: "drop=0.1",
            truth: None,
            initial_q: Some([0.0, 0.8, -1.5]),
        }
    }

    #[test]
    fn valid_settings_are_typed() {
        let c = EmbeddedConfig::new(&settings(), &LIMITS).unwrap();
        assert_eq!(c.clock, EmulatorClock::Lockstep);
        assert_eq!(c.listen, SocketAddr::from(([127, 0, 0, 1], 0)));
        assert_eq!(c.faults.drop, 0.1);
        assert_eq!(c.initial_q, Some([0.0, 0.8, -1.5]));
    }

    #[test]
    fn each_bad_setting_is_named() {
        let check = |s: EmbeddedSettings<'_>| EmbeddedConfig::new(&s, &LIMITS).unwrap_err();
        let e = check(EmbeddedSettings {
            clock: "wallclock",
            ..settings()
        });
        assert!(matches!(e, EmbeddedConfigError::Clock { .. }), "{e}");
        let e = check(EmbeddedSettings {
            listen: "localhost",
            ..settings()
        });
        assert!(matches!(e, EmbeddedConfigError::Listen { .. }), "{e}");
        let e = check(EmbeddedSettings {
            listen: "0.0.0.0:8007",
            ..settings()
        });
        assert!(matches!(e, EmbeddedConfigError::NotLoopback { .. }), "{e}");
        let e = check(EmbeddedSettings {
            faults: "dorp=0.1",
            ..settings()
        });
        assert!(matches!(e, EmbeddedConfigError::Faults(_)), "{e}");
        let e = check(EmbeddedSettings {
            truth: Some(Path::new("/nonexistent-mock-motor/truth.toml")),
            ..settings()
        });
        assert!(matches!(e, EmbeddedConfigError::MissingTruth { .. }), "{e}");
        let e = check(EmbeddedSettings {
            initial_q: Some([0.0, 0.8, f64::NAN]),
            ..settings()
        });
        assert!(
            matches!(e, EmbeddedConfigError::InitialQ { joint: 2, .. }),
            "{e}"
        );
    }

    #[test]
    fn a_disabled_emulator_may_name_any_address() {
        let s = EmbeddedSettings {
            enabled: false,
            listen: "0.0.0.0:8007",
            ..settings()
        };
        assert!(EmbeddedConfig::new(&s, &LIMITS).is_ok());
    }
}
