//! The telemetry fan-out: one thread drains the RT loop's rings and hands every sample,
//! event and streamed point, in log-time order, to each of its sinks. The sinks are equals
//! behind [`Sink`]: the recording ([`crate::recorder::Recording`]), the live view and ROS 2
//! (each a [`Feed`] into its own thread's wait-free ring), and whatever comes next. The loop
//! pushes once, into the fan-out's rings, whoever listens; a sink that falls behind costs the
//! others nothing when it only offers to a ring (a feed drops and counts).

mod feed;
mod merge;
mod sink;

pub use feed::{ConsumerThread, FEED_CAPACITY, Feed, FeedItem};
use leg_loop::telemetry::TelemetryConsumer;
use merge::Drain;
pub use sink::{Drops, Sink};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How often the rings are looked at when they were empty. With 4096 samples of ring at
/// 1 kHz, anything well below 4 s keeps up.
pub const POLL_INTERVAL: Duration = Duration::from_millis(5);

/// The running fan-out thread. Stopping it (or dropping it) drains what is left, finishes
/// every sink, and joins the thread.
pub struct FanOut {
    thread: ConsumerThread,
}

impl FanOut {
    pub fn start(
        telemetry: TelemetryConsumer,
        sinks: Vec<Box<dyn Sink>>,
    ) -> std::io::Result<FanOut> {
        let mut drain = Drain::new(telemetry);
        let thread = ConsumerThread::spawn("a1legd-fanout", move |stop| {
            run(&mut drain, sinks, &stop, POLL_INTERVAL)
        })?;
        Ok(FanOut { thread })
    }

    /// Set to end the thread from elsewhere (the last gasp, which cannot own this).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.thread.stop_flag()
    }

    /// Drains what is left, finishes the sinks and joins the thread; `false` if the thread
    /// panicked. Call it after the RT loop has pushed its last sample.
    pub fn stop(self) -> bool {
        self.thread.stop()
    }
}

fn run(drain: &mut Drain, mut sinks: Vec<Box<dyn Sink>>, stop: &AtomicBool, poll: Duration) {
    loop {
        // Read the flag before draining: whatever was pushed before the stop was asked for
        // is then drained by this pass.
        let stopping = stop.load(Ordering::Acquire);
        let drained = drain.pass(&mut sinks);
        for sink in &mut sinks {
            sink.after_drain();
        }
        if stopping || drain.producers_gone() {
            // Loop until the rings are empty (a large backlog takes several batches).
            drain.flushing = true;
            while drain.pass(&mut sinks) > 0 {}
            break;
        }
        if drained == 0 {
            std::thread::sleep(poll);
        }
    }
    for sink in &mut sinks {
        sink.finish();
    }
}
