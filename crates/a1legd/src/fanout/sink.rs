//! What the fan-out hands its sinks.

use leg_loop::telemetry::{Event, Sample, SetpointRecord};

/// The loop's drop counters at the moment a sample is handed on (what `/timing` carries).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Drops {
    pub samples: u64,
    pub events: u64,
}

/// One consumer of the loop's telemetry. Called on the fan-out's thread: a sink does little
/// per item, or hands it on to a thread of its own.
pub trait Sink: Send {
    fn sample(&mut self, sample: &Sample, drops: Drops);
    fn event(&mut self, event: &Event);
    /// A streamed point a leg took; the sinks that have no use for them ignore them.
    fn setpoint(&mut self, _record: &SetpointRecord) {}
    /// After every pass over the rings, with or without items (the recording closes its
    /// chunks on time here).
    fn after_drain(&mut self) {}
    /// Once, after the last item: the run's telemetry is over.
    fn finish(&mut self) {}
}
