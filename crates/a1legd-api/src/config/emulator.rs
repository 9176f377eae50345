//! `[emulator]`: the embedded mock-motor. Its settings are checked by mock-motor
//! ([`mock_motor::EmbeddedConfig`]); this side names the key and the value as written.

use super::context::{ADDRESS_EXPECTED, ConfigError, Cx, resolve};
use mock_motor::{EmbeddedConfig, EmbeddedConfigError, EmbeddedSettings};
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawEmulator {
    enabled: bool,
    clock: String,
    listen: String,
    faults: String,
    truth: Option<PathBuf>,
    seed: u64,
    initial_q: Option<[f64; 3]>,
}

impl Default for RawEmulator {
    fn default() -> Self {
        Self {
            enabled: false,
            clock: "realtime".into(),
            listen: "127.0.0.1:0".into(),
            faults: String::new(),
            truth: None,
            seed: 0,
            initial_q: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    pub enabled: bool,
    pub clock: mock_motor::EmulatorClock,
    pub listen: SocketAddr,
    pub faults: mock_motor::FaultSpec,
    /// Truth file (None: the built-in 2022 set).
    pub truth: Option<PathBuf>,
    pub seed: u64,
    pub initial_q: Option<[f64; 3]>,
}

impl RawEmulator {
    /// `joint_limits`: the range `initial_q` must keep (the supervisor's joint limits).
    pub(super) fn build(
        self,
        joint_limits: &[(f64, f64); 3],
        cx: &Cx,
    ) -> Result<EmulatorConfig, ConfigError> {
        let truth = self.truth.as_deref().map(|p| resolve(cx.base, p));
        let settings = EmbeddedSettings {
            enabled: self.enabled,
            clock: &self.clock,
            listen: &self.listen,
            faults: &self.faults,
            truth: truth.as_deref(),
            initial_q: self.initial_q,
        };
        let checked =
            EmbeddedConfig::new(&settings, joint_limits).map_err(|e| self.error(e, cx))?;
        Ok(EmulatorConfig {
            enabled: self.enabled,
            clock: checked.clock,
            listen: checked.listen,
            faults: checked.faults,
            truth: checked.truth,
            seed: self.seed,
            initial_q: checked.initial_q,
        })
    }

    /// mock-motor's error as the daemon's: the key, the value as written, why.
    fn error(&self, e: EmbeddedConfigError, cx: &Cx) -> ConfigError {
        match e {
            EmbeddedConfigError::Clock { .. } => cx.err(
                "emulator.clock",
                format!("{:?}", self.clock),
                "expected \"realtime\" or \"lockstep\"",
            ),
            EmbeddedConfigError::Listen { .. } => cx.err(
                "emulator.listen",
                format!("{:?}", self.listen),
                ADDRESS_EXPECTED,
            ),
            EmbeddedConfigError::NotLoopback { .. } => cx.err(
                "emulator.listen",
                &self.listen,
                "the embedded emulator serves on loopback only (127.0.0.1)",
            ),
            EmbeddedConfigError::Faults(err) => cx.err(
                "emulator.faults",
                format!("{:?}", self.faults),
                err.to_string(),
            ),
            EmbeddedConfigError::MissingTruth { path } => cx.err(
                "emulator.truth",
                format!(
                    "{:?}",
                    self.truth.as_deref().unwrap_or(&path).display().to_string()
                ),
                format!("no such file ({})", path.display()),
            ),
            EmbeddedConfigError::InitialQ {
                joint,
                value,
                lo,
                hi,
            } => cx.err(
                &format!("emulator.initial_q[{joint}]"),
                value,
                format!("expected a value in [{lo}, {hi}] rad"),
            ),
        }
    }
}
