//! The live view: a Foxglove WebSocket server (the official SDK, subprotocol
//! `foxglove.sdk.v1`) on its own thread, publishing the channels a recording has
//! ([`a1legd_api::recording::channels`]), with the same schemas and log times.
//!
//! It is a sink of the telemetry fan-out through a wait-free ring ([`crate::fanout::Feed`]): the
//! fan-out never waits on it, and when this thread falls behind the ring drops and counts. Each
//! client gets the SDK's bounded backlog ([`BACKLOG_MESSAGES`]); a client that stops reading
//! loses its oldest messages, and nothing grows without bound. Nothing a client sends can
//! reach the loop: the server advertises no client publishing, services or parameters.

pub mod server;

pub use server::{BACKLOG_MESSAGES, LiveError, LiveOptions, LiveRates, LiveStats, LiveView};
