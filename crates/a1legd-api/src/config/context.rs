//! What every section's validation uses: the error, where it points, and the actuator's
//! bounds no configuration may exceed.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The A1 actuator's peak torque, N m: no configuration may command more.
pub const MAX_TORQUE: f64 = 33.5;
/// The A1 actuator's top speed, rad/s.
pub const MAX_VELOCITY: f64 = 21.0;

/// A configuration that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {reason}")]
    Read { file: PathBuf, reason: String },
    #[error("{file}: `{key}` = {value}: {reason}")]
    Invalid {
        file: PathBuf,
        key: String,
        value: String,
        reason: String,
    },
}

impl ConfigError {
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Read { .. } => None,
            ConfigError::Invalid { key, .. } => Some(key),
        }
    }
}

/// Where errors point to and relative paths start from.
pub(super) struct Cx<'a> {
    pub(super) file: &'a Path,
    /// The config file's folder.
    pub(super) base: &'a Path,
}

/// Why an address was refused, wherever one is read.
pub(super) const ADDRESS_EXPECTED: &str =
    "expected an IP address and port such as \"192.168.123.10:8007\"";

impl Cx<'_> {
    pub(super) fn err(
        &self,
        key: &str,
        value: impl std::fmt::Display,
        reason: impl Into<String>,
    ) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_path_buf(),
            key: key.to_string(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }

    pub(super) fn addr(&self, key: &str, text: &str) -> Result<SocketAddr, ConfigError> {
        text.parse()
            .map_err(|_| self.err(key, format!("{text:?}"), ADDRESS_EXPECTED))
    }

    pub(super) fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, v, "expected a positive finite number"))
        }
    }

    pub(super) fn in_range(
        &self,
        key: &str,
        v: f64,
        lo: f64,
        hi: f64,
        unit: &str,
    ) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(self.err(key, v, format!("expected a value in [{lo}, {hi}] {unit}")))
        }
    }

    pub(super) fn gains(&self, key: &str, v: [f64; 3], hi: f64) -> Result<[f64; 3], ConfigError> {
        for (j, g) in v.iter().enumerate() {
            if !(g.is_finite() && *g >= 0.0 && *g <= hi) {
                return Err(self.err(
                    &format!("{key}[{j}]"),
                    g,
                    format!("expected a gain in [0, {hi}]"),
                ));
            }
        }
        Ok(v)
    }

    pub(super) fn existing_file(&self, key: &str, p: &Path) -> Result<PathBuf, ConfigError> {
        let full = resolve(self.base, p);
        if full.is_file() {
            Ok(full)
        } else {
            Err(self.err(
                key,
                format!("{:?}", p.display().to_string()),
                format!("no such file ({})", full.display()),
            ))
        }
    }
}

pub(super) fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}
