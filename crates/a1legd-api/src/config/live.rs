//! `[live]`: the Foxglove WebSocket live view (restart-only).

use super::context::{ConfigError, Cx};
use serde::Deserialize;
use std::net::SocketAddr;

/// Highest decimation accepted: one message a second at 1 kHz.
const MAX_EVERY: u64 = 1000;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawLive {
    enabled: bool,
    listen: String,
    state_every: u64,
    estimates_every: u64,
    transforms_every: u64,
}

impl Default for RawLive {
    fn default() -> Self {
        Self {
            enabled: false,
            listen: "127.0.0.1:8765".to_string(),
            state_every: 1,
            estimates_every: 10,
            transforms_every: 10,
        }
    }
}

/// `[live]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveConfig {
    pub enabled: bool,
    /// Where the WebSocket server listens (loopback unless the operator opens it up).
    pub listen: SocketAddr,
    /// Ticks between two `/state`, `/command` and `/timing` messages (1 = every tick).
    pub state_every: u64,
    /// Ticks between two `/estimates` messages.
    pub estimates_every: u64,
    /// Ticks between two `/tf` messages.
    pub transforms_every: u64,
}

impl RawLive {
    pub(super) fn build(self, cx: &Cx) -> Result<LiveConfig, ConfigError> {
        let listen: SocketAddr = self.listen.parse().map_err(|_| {
            cx.err(
                "live.listen",
                &self.listen,
                "expected an IP address and port, e.g. \"127.0.0.1:8765\" (port 0: any free port)",
            )
        })?;
        let every = |key: &str, v: u64| {
            if (1..=MAX_EVERY).contains(&v) {
                Ok(v)
            } else {
                Err(cx.err(
                    key,
                    v,
                    format!("expected ticks between two messages in [1, {MAX_EVERY}]"),
                ))
            }
        };
        Ok(LiveConfig {
            enabled: self.enabled,
            listen,
            state_every: every("live.state_every", self.state_every)?,
            estimates_every: every("live.estimates_every", self.estimates_every)?,
            transforms_every: every("live.transforms_every", self.transforms_every)?,
        })
    }
}
