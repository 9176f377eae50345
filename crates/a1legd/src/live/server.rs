//! The live view's thread: a current-thread tokio runtime that hosts the SDK's WebSocket
//! server and, between the server's own tasks, drains the feed ring and logs each item.

use crate::fanout::{ConsumerThread, FEED_CAPACITY, Feed, FeedItem};
use a1legd_api::recording::TimeBase;
use a1legd_api::recording::channels::{
    CommandMessage, EstimatesMessage, ROBOT_DESCRIPTION_TOPIC, RobotDescriptionMessage,
    StateMessage, TimingMessage, channel_specs, event_json, slot,
};
use a1legd_api::recording::estimate_error::LegTruths;
use a1legd_api::recording::robot_view::RobotView;
use a1legd_api::status::LiveCounters;
use foxglove::websocket::{Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema};
use leg_loop::telemetry::Sample;
use serde::Serialize;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// Messages the SDK queues per client before it drops the oldest.
pub const BACKLOG_MESSAGES: usize = 1024;

/// How often each kind of message is published, in ticks (1 = every tick).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LiveRates {
    /// `/state`, `/command` and `/timing`.
    pub state_every: u64,
    /// `/estimates`.
    pub estimates_every: u64,
    /// `/tf`.
    pub transforms_every: u64,
}

impl LiveRates {
    fn due(every: u64, tick: u64) -> bool {
        tick.is_multiple_of(every.max(1))
    }
}

/// Sleep between two drains of the feed ring (a 1 kHz loop fills 5 items meanwhile).
pub(super) const POLL_INTERVAL: Duration = Duration::from_millis(5);
/// Where the display URDF is served to clients that fetch assets (Foxglove's "URL" source).
pub const URDF_ASSET_URI: &str = "package://a1legd/urdf/a1.urdf";

/// Why the live view did not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("live.listen {addr}: cannot listen: {reason}")]
    Bind { addr: SocketAddr, reason: String },
    #[error("live view channel {topic}: {reason}")]
    Channel { topic: &'static str, reason: String },
    #[error("cannot start the live view thread: {0}")]
    Thread(#[source] std::io::Error),
    #[error("the live view thread ended during start-up")]
    StartUp,
}

/// How the live view runs.
#[derive(Clone, Debug)]
pub struct LiveOptions {
    pub listen: SocketAddr,
    pub rates: LiveRates,
    pub view: RobotView,
    /// The recorder's, so live and recorded log times agree.
    pub time_base: TimeBase,
    /// Each leg's truth `/estimates` takes the estimates' error against, when known.
    pub truth: LegTruths,
}

/// The live view's counters, shared with the status socket.
#[derive(Debug)]
pub struct LiveStats {
    url: String,
    clients: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
}

impl LiveStats {
    pub fn counters(&self) -> LiveCounters {
        LiveCounters {
            url: self.url.clone(),
            clients: self.clients.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
        }
    }
}

impl crate::status::StatusPart for LiveStats {
    fn report(&self, response: &mut a1legd_api::status::Response) {
        response.live = Some(self.counters());
    }
}

/// The running live view.
pub struct LiveView {
    stats: Arc<LiveStats>,
    thread: ConsumerThread,
}

impl LiveView {
    /// Binds the server (errors surface here) and starts the thread; returns the feed the
    /// recorder offers every drained item to.
    pub fn start(options: LiveOptions) -> Result<(LiveView, Feed), LiveError> {
        let (feed, consumer, dropped) = Feed::ring(FEED_CAPACITY);
        let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
        let thread = ConsumerThread::spawn("a1legd-live", move |stop| {
            serve(options, consumer, stop, ready_tx)
        })
        .map_err(LiveError::Thread)?;
        let (addr, clients) = ready_rx.recv().map_err(|_| LiveError::StartUp)??;
        let stats = Arc::new(LiveStats {
            // The brackets of an IPv6 address are SocketAddr's Display.
            url: format!("ws://{addr}"),
            clients,
            dropped,
        });
        let view = LiveView { stats, thread };
        Ok((view, feed))
    }

    /// `ws://host:port` (the port is the OS's choice when 0 was asked): what Foxglove's "Open
    /// connection" takes.
    pub fn url(&self) -> &str {
        &self.stats.url
    }

    /// Counters for the status socket.
    pub fn stats(&self) -> Arc<LiveStats> {
        self.stats.clone()
    }

    /// Disconnects the clients and joins the thread.
    pub fn stop(self) {
        self.thread.stop();
    }
}

/// The bound address and the client count, or why the server did not start.
type Ready = std::sync::mpsc::SyncSender<Result<(SocketAddr, Arc<AtomicU64>), LiveError>>;

fn serve(
    options: LiveOptions,
    consumer: rtrb::Consumer<FeedItem>,
    stop: Arc<AtomicBool>,
    ready: Ready,
) {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            let _ = ready.send(Err(LiveError::Thread(e)));
            return;
        }
    };
    runtime.block_on(serve_async(options, consumer, stop, ready));
}

async fn serve_async(
    options: LiveOptions,
    mut consumer: rtrb::Consumer<FeedItem>,
    stop: Arc<AtomicBool>,
    ready: Ready,
) {
    let context = Context::new();
    let clients = Arc::new(AtomicU64::new(0));
    let mut publisher = match Publisher::new(&context, &options) {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let host = match options.listen {
        SocketAddr::V4(a) => a.ip().to_string(),
        SocketAddr::V6(a) => format!("[{}]", a.ip()),
    };
    let urdf = options.view.urdf().to_string();
    let server = foxglove::WebSocketServer::new()
        .name("a1legd")
        .context(&context)
        .bind(host, options.listen.port())
        .message_backlog_size(BACKLOG_MESSAGES)
        .listener(Arc::new(Listener {
            resend: publisher.resend_description.clone(),
            clients: clients.clone(),
        }))
        .fetch_asset_handler_blocking_fn(move |_client, uri: String| {
            if uri == URDF_ASSET_URI {
                Ok(urdf.clone().into_bytes())
            } else {
                Err(format!(
                    "no asset {uri:?}: the live view serves only {URDF_ASSET_URI}"
                ))
            }
        })
        .start()
        .await;
    let server = match server {
        Ok(s) => s,
        Err(e) => {
            let _ = ready.send(Err(LiveError::Bind {
                addr: options.listen,
                reason: e.to_string(),
            }));
            return;
        }
    };
    let addr = SocketAddr::new(options.listen.ip(), server.port());
    let _ = ready.send(Ok((addr, clients)));
    let mut interval = tokio::time::interval(POLL_INTERVAL);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while !stop.load(Ordering::Acquire) {
        interval.tick().await;
        publisher.drain(&mut consumer);
    }
    server.stop().wait().await;
}

/// Counts the clients, and asks for the URDF again whenever a client subscribes to it: SDK
/// channels keep no last message, and a viewer that connects late would draw nothing.
struct Listener {
    resend: Arc<AtomicBool>,
    clients: Arc<AtomicU64>,
}

impl ServerListener for Listener {
    fn on_subscribe(&self, _client: Client, channel: foxglove::websocket::ChannelView) {
        if channel.topic() == ROBOT_DESCRIPTION_TOPIC {
            self.resend.store(true, Ordering::Release);
        }
    }

    fn on_client_connect(&self) {
        self.clients.fetch_add(1, Ordering::Relaxed);
    }

    fn on_client_disconnect(&self) {
        let _ = self
            .clients
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
    }
}

/// The channels, in [`channel_specs`] order, and what encoding them needs.
struct Publisher {
    channels: Vec<Arc<RawChannel>>,
    rates: LiveRates,
    view: RobotView,
    time_base: TimeBase,
    truth: LegTruths,
    /// The tick whose `/timing` went out last (one per tick, not per leg).
    timing_tick: Option<u64>,
    resend_description: Arc<AtomicBool>,
    buffer: Vec<u8>,
}

impl Publisher {
    fn new(context: &Arc<Context>, options: &LiveOptions) -> Result<Self, LiveError> {
        let channels = channel_specs()
            .into_iter()
            .map(|spec| {
                let schema = Schema::new(
                    spec.schema_name,
                    spec.schema_encoding(),
                    spec.schema_bytes(),
                );
                context
                    .channel_builder(spec.topic)
                    .message_encoding(spec.message_encoding())
                    .schema(schema)
                    .build_raw()
                    .map_err(|e| LiveError::Channel {
                        topic: spec.topic,
                        reason: e.to_string(),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Publisher {
            channels,
            rates: options.rates,
            view: options.view.clone(),
            time_base: options.time_base,
            truth: options.truth.clone(),
            timing_tick: None,
            resend_description: Arc::new(AtomicBool::new(true)),
            buffer: Vec::with_capacity(4096),
        })
    }

    fn drain(&mut self, consumer: &mut rtrb::Consumer<FeedItem>) {
        let mut newest_time = None;
        while let Ok(item) = consumer.pop() {
            match item {
                FeedItem::Sample {
                    sample,
                    samples_dropped,
                    events_dropped,
                } => {
                    newest_time = Some(sample.time_ns);
                    self.publish_sample(&sample, samples_dropped, events_dropped);
                }
                FeedItem::Event(e) => {
                    if let Ok(data) = event_json(&e) {
                        self.log(slot::EVENTS, e.time_ns, &data);
                    }
                }
            }
        }
        if let Some(time_ns) = newest_time
            && self.resend_description.swap(false, Ordering::AcqRel)
        {
            let message = RobotDescriptionMessage {
                data: self.view.urdf().to_string(),
            };
            self.log_json(slot::ROBOT_DESCRIPTION, time_ns, &message);
        }
    }

    /// Every leg's state, command, estimates and transforms (each message names its leg);
    /// the timing once per tick, with the first leg's sample.
    fn publish_sample(&mut self, s: &Sample, samples_dropped: u64, events_dropped: u64) {
        let first_of_tick = self.timing_tick != Some(s.tick);
        self.timing_tick = Some(s.tick);
        if LiveRates::due(self.rates.state_every, s.tick) {
            self.log_json(slot::STATE, s.time_ns, &StateMessage::from_sample(s));
            self.log_json(slot::COMMAND, s.time_ns, &CommandMessage::from_sample(s));
            if first_of_tick {
                let timing = TimingMessage::from_sample(s, samples_dropped, events_dropped);
                self.log_json(slot::TIMING, s.time_ns, &timing);
            }
        }
        if LiveRates::due(self.rates.estimates_every, s.tick) {
            let truth = self.truth[s.leg.index()].as_ref();
            let estimates = EstimatesMessage::from_sample_and_truth(s, truth);
            self.log_json(slot::ESTIMATES, s.time_ns, &estimates);
        }
        if LiveRates::due(self.rates.transforms_every, s.tick)
            && self.channels[slot::TF].has_sinks()
        {
            let unix_ns = self.time_base.log_time(s.time_ns);
            let mut buffer = std::mem::take(&mut self.buffer);
            if let Ok(true) = self
                .view
                .encode_leg_transforms(s.leg, &s.q, unix_ns, &mut buffer)
            {
                self.log(slot::TF, s.time_ns, &buffer);
            }
            self.buffer = buffer;
        }
    }

    /// Encodes only when somebody listens: an idle live view costs the daemon nothing.
    fn log_json(&mut self, slot: usize, time_ns: u64, message: &impl Serialize) {
        if !self.channels[slot].has_sinks() {
            return;
        }
        let mut buffer = std::mem::take(&mut self.buffer);
        buffer.clear();
        if serde_json::to_writer(&mut buffer, message).is_ok() {
            self.log(slot, time_ns, &buffer);
        }
        self.buffer = buffer;
    }

    fn log(&self, slot: usize, time_ns: u64, data: &[u8]) {
        let log_time = self.time_base.log_time(time_ns);
        self.channels[slot].log_with_meta(data, PartialMetadata::with_log_time(log_time));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_pick_every_nth_tick() {
        let due: Vec<u64> = (0..25).filter(|&t| LiveRates::due(10, t)).collect();
        assert_eq!(due, [0, 10, 20]);
        assert!((0..5).all(|t| LiveRates::due(1, t)));
        // A zero (refused by the config) never divides by zero here.
        assert!(LiveRates::due(0, 7));
    }
}
