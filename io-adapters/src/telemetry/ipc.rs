//! iceoryx2 publish-subscribe for telemetry: the services, the publisher the tick uses and the
//! subscriber the loggers use.
//!
//! Services (`P` is the configurable prefix, default `minibus`):
//!
//! | service | payload | subscriber buffer (default) | history |
//! |---|---|---|---|
//! | `P/telemetry` | [`TelemetrySample`] | 1000 samples = 1 s at 1 kHz | 0 |
//! | `P/can` | [`CanSample`] | 4096 frames (a 500 kbit/s bus carries at most ~4400 frames/s) | 0 |
//! | `P/events` | [`EventSample`] | 256 events | 16 |
//! | `P/attach` | [`AttachSample`]: subscribers announce they are attached | 12 | 0 |
//!
//! A subscriber that stalls for 100 ms at 1 kHz needs 100 samples of buffer; the telemetry buffer
//! holds 10 times that. What happens when a subscriber's buffer is full is the publisher's
//! [`Delivery`]: a real-time publisher drops the sample for that subscriber (never waits), a
//! lockstep publisher waits until the subscriber has room (nothing lost; the run goes at the
//! slowest logger's pace). Either way the subscriber counts any loss from the sequence-number gap
//! ([`LossCounter`]). One publisher per service: a second publishing run on the same prefix is
//! refused ([`TelemetryError::Busy`]).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::samples::{AttachSample, CanSample, EventSample};
use super::signals::TelemetrySample;

/// Errors of setting up or using the telemetry services.
#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    /// The telemetry I/O thread could not be started.
    #[error("cannot start the telemetry I/O thread: {0}")]
    Thread(String),
    /// A service name (prefix + stream) that iceoryx2 does not accept.
    #[error("`{name}` is not a valid iceoryx2 service name: {reason}")]
    ServiceName {
        /// The name.
        name: String,
        /// Why.
        reason: String,
    },
    /// Another process already publishes on the service (one publishing run at a time).
    #[error(
        "another process already publishes on `{service}`: one publishing run at a time per \
         prefix (stop it, or publish under another prefix with --prefix)"
    )]
    Busy {
        /// The service name.
        service: String,
    },
    /// An iceoryx2 call failed.
    #[error("{what}: {reason}")]
    Ipc {
        /// What the bench was doing.
        what: String,
        /// iceoryx2's error.
        reason: String,
    },
}

fn ipc_err(what: impl Into<String>, e: impl std::fmt::Debug) -> TelemetryError {
    TelemetryError::Ipc {
        what: what.into(),
        reason: format!("{e:?}"),
    }
}

/// The three telemetry streams.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    /// One [`TelemetrySample`] a tick.
    Telemetry,
    /// Every CAN frame, [`CanSample`].
    Can,
    /// Run, fault and check events, [`EventSample`].
    Events,
}

impl Stream {
    /// All streams.
    pub const ALL: [Stream; 3] = [Stream::Telemetry, Stream::Can, Stream::Events];

    /// The stream's name, the last part of its service name.
    pub fn name(self) -> &'static str {
        match self {
            Stream::Telemetry => "telemetry",
            Stream::Can => "can",
            Stream::Events => "events",
        }
    }

    /// Parses `telemetry`, `can` or `events`.
    pub fn parse(s: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|x| x.name() == s)
    }
}

/// Service names and sizes. Both sides must use the same sizes (the first to open a service
/// creates it with them).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TelemetryConfig {
    /// Service name prefix: services are `PREFIX/telemetry`, `PREFIX/can`, `PREFIX/events`.
    /// Default `minibus`; tests use a unique prefix each so that parallel runs do not collide.
    pub prefix: String,
    /// Subscriber buffer of `telemetry`, samples. Default 1000 (1 s at 1 kHz).
    pub telemetry_buffer: usize,
    /// Subscriber buffer of `can`, frames. Default 4096.
    pub can_buffer: usize,
    /// Subscriber buffer of `events`. Default 256.
    pub events_buffer: usize,
    /// History of `events` a late subscriber receives. Default 16.
    pub events_history: usize,
    /// Subscribers per service. Default 4.
    pub max_subscribers: usize,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        TelemetryConfig {
            prefix: "minibus".to_owned(),
            telemetry_buffer: 1000,
            can_buffer: 4096,
            events_buffer: 256,
            events_history: 16,
            max_subscribers: 4,
        }
    }
}

impl TelemetryConfig {
    /// The default sizes with another prefix.
    pub fn with_prefix(prefix: &str) -> Self {
        TelemetryConfig {
            prefix: prefix.to_owned(),
            ..TelemetryConfig::default()
        }
    }

    /// The service name of a stream: `PREFIX/NAME`.
    pub fn service_name(&self, stream: Stream) -> String {
        format!("{}/{}", self.prefix, stream.name())
    }

    /// The service on which subscribers announce that they are attached: `PREFIX/attach`.
    pub fn attach_service_name(&self) -> String {
        format!("{}/attach", self.prefix)
    }

    fn sizes(&self, stream: Stream) -> (usize, usize) {
        match stream {
            Stream::Telemetry => (self.telemetry_buffer, 0),
            Stream::Can => (self.can_buffer, 0),
            Stream::Events => (self.events_buffer, self.events_history),
        }
    }
}

/// An iceoryx2 node of the bench, created after removing what dead nodes left behind.
pub struct TelemetryNode {
    node: Node<ipc::Service>,
    cleaned_dead_nodes: u64,
}

/// iceoryx2's global configuration, loaded once. The bench uses iceoryx2's defaults and ships
/// no config file, so iceoryx2's warning that it found none ("No config file was loaded")
/// would be printed by every logger and publisher: it is kept quiet unless `IOX2_LOG_LEVEL` is
/// set (iceoryx2's own variable: `IOX2_LOG_LEVEL=warn` shows its config-file lookup).
fn iceoryx2_config() -> &'static Config {
    static LOADED: std::sync::Once = std::sync::Once::new();
    LOADED.call_once(|| {
        if std::env::var_os("IOX2_LOG_LEVEL").is_none() {
            set_log_level(LogLevel::Error);
            let _ = Config::global_config();
            set_log_level_from_env_or_default();
        }
    });
    Config::global_config()
}

impl TelemetryNode {
    /// Creates a node named `name` (iceoryx2 does not install signal handlers: the bench has its
    /// own). First removes the stale resources of dead nodes (a `kill -9`'d bench), so that the
    /// services can be opened again with no manual step.
    pub fn create(name: &str) -> Result<Self, TelemetryError> {
        let node_name = NodeName::new(name).map_err(|e| ipc_err("node name", e))?;
        let node = NodeBuilder::new()
            .config(iceoryx2_config())
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| ipc_err("creating the iceoryx2 node", e))?;
        let cleanup = node.blocking_cleanup_dead_nodes(Duration::from_millis(500));
        if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
            tracing::info!(
                cleaned = cleanup.cleanups,
                failed = cleanup.failed_cleanups,
                "removed the iceoryx2 resources of dead nodes"
            );
        }
        Ok(TelemetryNode {
            node,
            cleaned_dead_nodes: cleanup.cleanups,
        })
    }

    /// Process ids of the iceoryx2 nodes on this machine that are dead and not yet cleaned up.
    pub fn dead_node_pids() -> Result<Vec<i32>, TelemetryError> {
        use iceoryx2::node::NodeView;
        let mut pids = Vec::new();
        Node::<ipc::Service>::list(iceoryx2_config(), |state| {
            if let NodeState::Dead(view) = state {
                if let Some(details) = view.details() {
                    pids.push(details.process_id().value());
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| ipc_err("listing iceoryx2 nodes", e))?;
        Ok(pids)
    }

    /// How many dead nodes the start-up cleanup removed.
    pub fn cleaned_dead_nodes(&self) -> u64 {
        self.cleaned_dead_nodes
    }

    /// `PREFIX/attach`, where every [`TelemetrySubscriber`] announces that it is attached (one
    /// publisher per subscriber, the lossless publisher subscribes).
    fn attach_service(
        &self,
        cfg: &TelemetryConfig,
    ) -> Result<PubSubService<AttachSample>, TelemetryError> {
        let ports = Stream::ALL.len() * cfg.max_subscribers;
        self.open_service(&cfg.attach_service_name(), |b| {
            b.subscriber_max_buffer_size(ports)
                .history_size(0)
                .max_subscribers(2)
                .max_publishers(ports)
        })
    }

    fn service<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        cfg: &TelemetryConfig,
        stream: Stream,
    ) -> Result<PubSubService<T>, TelemetryError> {
        let (buffer, history) = cfg.sizes(stream);
        self.open_service(&cfg.service_name(stream), |b| {
            b.subscriber_max_buffer_size(buffer)
                .history_size(history)
                .max_subscribers(cfg.max_subscribers)
                .max_publishers(1)
                // No overwriting: a full subscriber buffer is handled by the publisher's
                // backpressure strategy (see `Delivery`).
                .enable_safe_overflow(false)
        })
    }

    /// Opens (or creates) the publish-subscribe service `name` with the settings `configure`
    /// gives it.
    fn open_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        configure: impl FnOnce(
            iceoryx2::service::builder::publish_subscribe::Builder<T, (), ipc::Service>,
        ) -> iceoryx2::service::builder::publish_subscribe::Builder<
            T,
            (),
            ipc::Service,
        >,
    ) -> Result<PubSubService<T>, TelemetryError> {
        let service_name = ServiceName::new(name).map_err(|e| TelemetryError::ServiceName {
            name: name.to_owned(),
            reason: format!("{e:?}"),
        })?;
        configure(
            self.node
                .service_builder(&service_name)
                .publish_subscribe::<T>(),
        )
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening service `{name}`"), e))
    }
}

/// A publish-subscribe service of the bench's (its port factory).
type PubSubService<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// The publishers of the three services, created at set-up; the `publish_*` calls are for the
/// tick: loan, write, send, never blocking and, after the first sends, never allocating.
///
/// Owns its iceoryx2 node, so that it can move as a whole into the executive's task.
pub struct TelemetryPublisher {
    telemetry: Publisher<ipc::Service, TelemetrySample, ()>,
    can: Publisher<ipc::Service, CanSample, ()>,
    events: Publisher<ipc::Service, EventSample, ()>,
    can_seq: u64,
    event_seq: u64,
    failed: u64,
    // Declared last: dropped after the ports.
    node: TelemetryNode,
}

// SAFETY: iceoryx2's `ipc::Service` ports are `!Send` because they share reference-counted
// (non-atomic) handles with their node. This struct owns the node and every port made from it and
// hands none of them out, so all the handles move together to the thread that uses them; no
// two threads ever touch them at once.
unsafe impl Send for TelemetryPublisher {}

impl TelemetryPublisher {
    /// Creates a node (cleaning up dead nodes first) and the three services and publishers, for a
    /// real-time run ([`Delivery::DropWhenFull`]).
    pub fn create(cfg: &TelemetryConfig) -> Result<Self, TelemetryError> {
        Self::create_with(cfg, Delivery::DropWhenFull)
    }

    /// [`create`](Self::create) with the given behaviour towards full subscriber buffers.
    pub fn create_with(cfg: &TelemetryConfig, delivery: Delivery) -> Result<Self, TelemetryError> {
        let node = TelemetryNode::create("bench")?;
        // Subscribed before the publishers exist, so that no announcement can be missed.
        let attach = match delivery {
            Delivery::WaitForSubscribers { .. } => Some(
                node.attach_service(cfg)?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| ipc_err("subscribing to the attach announcements", e))?,
            ),
            Delivery::DropWhenFull => None,
        };
        let given_up: Arc<Mutex<Vec<u128>>> = Arc::default();
        let telemetry = make_publisher::<TelemetrySample>(&node, cfg, delivery, &given_up)?;
        let can = make_publisher::<CanSample>(&node, cfg, delivery, &given_up)?;
        let events = make_publisher::<EventSample>(&node, cfg, delivery, &given_up)?;
        if let (Some(attach), Delivery::WaitForSubscribers { give_up_after }) = (attach, delivery) {
            let missing = await_attached(&node, cfg, &attach, give_up_after)?;
            if !missing.is_empty() {
                tracing::warn!(
                    subscribers = missing.len(),
                    waited_ms = give_up_after.as_millis() as u64,
                    "subscribers did not announce that they are attached: they may miss the \
                     first samples (a subscriber not made with TelemetrySubscriber, or stalled)"
                );
            }
        }
        Ok(TelemetryPublisher {
            telemetry,
            can,
            events,
            can_seq: 0,
            event_seq: 0,
            failed: 0,
            node,
        })
    }

    /// The node (for its cleanup report).
    pub fn node(&self) -> &TelemetryNode {
        &self.node
    }

    /// Publishes a telemetry sample as it is (its `seq` is the caller's, normally the tick).
    /// Returns false (and counts it) if iceoryx2 refused; never blocks.
    #[inline]
    pub fn publish_telemetry(&mut self, sample: &TelemetrySample) -> bool {
        let ok = match self.telemetry.loan_uninit() {
            Ok(s) => s.write_payload(*sample).send().is_ok(),
            Err(_) => false,
        };
        self.failed += u64::from(!ok);
        ok
    }

    /// Publishes a CAN sample, numbering it.
    #[inline]
    pub fn publish_can(&mut self, mut sample: CanSample) -> bool {
        sample.seq = self.can_seq;
        self.can_seq += 1;
        let ok = match self.can.loan_uninit() {
            Ok(s) => s.write_payload(sample).send().is_ok(),
            Err(_) => false,
        };
        self.failed += u64::from(!ok);
        ok
    }

    /// Publishes an event, numbering it.
    pub fn publish_event(&mut self, mut event: EventSample) -> bool {
        event.seq = self.event_seq;
        self.event_seq += 1;
        if event.wall_ns == 0 {
            event.wall_ns = wall_ns();
        }
        let ok = match self.events.loan_uninit() {
            Ok(s) => s.write_payload(event).send().is_ok(),
            Err(_) => false,
        };
        self.failed += u64::from(!ok);
        ok
    }

    /// Publishes that iceoryx2 refused (a bug or a broken shared-memory segment, not a slow
    /// subscriber: those lose samples on their side).
    pub fn failed_sends(&self) -> u64 {
        self.failed
    }
}

/// Waits up to `timeout` until every subscriber of the three streams has announced on
/// `PREFIX/attach` that it is attached to this node's publishers (see [`AttachSample`]); returns
/// the port ids of those that did not.
fn await_attached(
    node: &TelemetryNode,
    cfg: &TelemetryConfig,
    attach: &Subscriber<ipc::Service, AttachSample, ()>,
    timeout: Duration,
) -> Result<Vec<u128>, TelemetryError> {
    use iceoryx2::service::port_factory::PortFactory as _;
    fn subscribers_of<T: std::fmt::Debug + ZeroCopySend + 'static>(
        f: &PubSubService<T>,
        out: &mut Vec<u128>,
    ) {
        f.dynamic_config().list_subscribers(|d| {
            out.push(d.subscriber_id.value());
            CallbackProgression::Continue
        });
    }
    let telemetry = node.service::<TelemetrySample>(cfg, Stream::Telemetry)?;
    let can = node.service::<CanSample>(cfg, Stream::Can)?;
    let events = node.service::<EventSample>(cfg, Stream::Events)?;
    let deadline = std::time::Instant::now() + timeout;
    let mut attached = Vec::new();
    let mut listed = Vec::new();
    loop {
        while let Some(a) = attach
            .receive()
            .map_err(|e| ipc_err("receiving an attach announcement", e))?
        {
            attached.push(a.subscriber_id);
        }
        listed.clear();
        subscribers_of(&telemetry, &mut listed);
        subscribers_of(&can, &mut listed);
        subscribers_of(&events, &mut listed);
        listed.retain(|id| !attached.contains(id));
        if listed.is_empty() || std::time::Instant::now() >= deadline {
            return Ok(listed);
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// What a publisher does when a subscriber's buffer is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Delivery {
    /// Real-time runs: the sample is not delivered to that subscriber (it sees a sequence gap);
    /// publishing never waits.
    DropWhenFull,
    /// Lockstep runs: wait until the subscriber has room, so that nothing is lost and the run
    /// goes at the pace of the slowest logger. A subscriber whose buffer stays full for
    /// `give_up_after` (a stopped or killed logger) is given up: from then on it only gets the
    /// samples it has room for.
    WaitForSubscribers {
        /// How long one full subscriber may hold up the publisher.
        give_up_after: Duration,
    },
}

impl Delivery {
    /// Lockstep delivery with a 2 s give-up time.
    pub const LOSSLESS: Delivery = Delivery::WaitForSubscribers {
        give_up_after: Duration::from_secs(2),
    };
}

fn make_publisher<T: std::fmt::Debug + ZeroCopySend + Sequenced>(
    node: &TelemetryNode,
    cfg: &TelemetryConfig,
    delivery: Delivery,
    given_up: &Arc<Mutex<Vec<u128>>>,
) -> Result<Publisher<ipc::Service, T, ()>, TelemetryError> {
    let service_name = cfg.service_name(T::STREAM);
    let service = node.service::<T>(cfg, T::STREAM)?;
    let builder = service.publisher_builder().max_loaned_samples(1);
    let builder = match delivery {
        Delivery::DropWhenFull => builder.backpressure_strategy(BackpressureStrategy::DiscardData),
        Delivery::WaitForSubscribers { give_up_after } => {
            let given_up = given_up.clone();
            let name = service_name.clone();
            builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &BackpressureInfo| {
                    // Called by the publishing (I/O) thread only, while it waits.
                    let mut g = given_up.lock().unwrap_or_else(|e| e.into_inner());
                    if g.contains(&info.receiver_port_id) {
                        return BackpressureAction::DiscardData;
                    }
                    if info.elapsed_time >= give_up_after {
                        tracing::warn!(
                            service = %name,
                            waited_ms = info.elapsed_time.as_millis() as u64,
                            "a subscriber took nothing: giving it up (it will see a gap)"
                        );
                        g.push(info.receiver_port_id);
                        return BackpressureAction::DiscardData;
                    }
                    BackpressureAction::Retry
                })
        }
    };
    builder.create().map_err(|e| match e {
        PublisherCreateError::ExceedsMaxSupportedPublishers => TelemetryError::Busy {
            service: service_name.clone(),
        },
        e => ipc_err(format!("creating the publisher of `{service_name}`"), e),
    })
}

/// Wall time, ns since the Unix epoch (no allocation).
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Counts lost samples from sequence-number gaps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LossCounter {
    next: Option<u64>,
    /// Sequence number of the first sample received.
    pub first: Option<u64>,
    /// Samples received.
    pub received: u64,
    /// Samples missing between received ones.
    pub lost: u64,
}

impl LossCounter {
    /// Sequence number of the last sample received.
    pub fn last(&self) -> Option<u64> {
        self.next.map(|n| n - 1)
    }

    /// Counts one received sequence number. A number below the expected one (a publisher that
    /// restarted) starts counting afresh from it.
    pub fn observe(&mut self, seq: u64) {
        if let Some(next) = self.next {
            if seq > next {
                self.lost += seq - next;
            }
        }
        self.received += 1;
        self.first.get_or_insert(seq);
        self.next = Some(seq + 1);
    }
}

/// A sample type of a telemetry stream: has a sequence number.
pub trait Sequenced: Copy + std::fmt::Debug + ZeroCopySend + 'static {
    /// The stream it travels on.
    const STREAM: Stream;
    /// Its sequence number.
    fn seq(&self) -> u64;
}

impl Sequenced for TelemetrySample {
    const STREAM: Stream = Stream::Telemetry;
    fn seq(&self) -> u64 {
        self.seq
    }
}

impl Sequenced for CanSample {
    const STREAM: Stream = Stream::Can;
    fn seq(&self) -> u64 {
        self.seq
    }
}

impl Sequenced for EventSample {
    const STREAM: Stream = Stream::Events;
    fn seq(&self) -> u64 {
        self.seq
    }
}

/// A subscriber of one stream that counts loss.
pub struct TelemetrySubscriber<T: Sequenced> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    // Announces on `PREFIX/attach` when the subscriber has attached to a publisher.
    announcer: Publisher<ipc::Service, AttachSample, ()>,
    announced: bool,
    // Kept for its view of the service's live ports (declared after the subscriber: dropped
    // after it).
    service: PubSubService<T>,
    loss: LossCounter,
}

impl<T: Sequenced> TelemetrySubscriber<T> {
    /// Subscribes to `T`'s stream on `node`, with the stream's full buffer.
    pub fn create(node: &TelemetryNode, cfg: &TelemetryConfig) -> Result<Self, TelemetryError> {
        let (buffer, _) = cfg.sizes(T::STREAM);
        let service = node.service::<T>(cfg, T::STREAM)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| {
                ipc_err(
                    format!(
                        "creating the subscriber of `{}`",
                        cfg.service_name(T::STREAM)
                    ),
                    e,
                )
            })?;
        let announcer = node
            .attach_service(cfg)?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err("creating the attach announcer", e))?;
        Ok(TelemetrySubscriber {
            subscriber,
            announcer,
            announced: false,
            service,
            loss: LossCounter::default(),
        })
    }

    /// The next sample, if one is waiting (copied out of shared memory), counted for loss.
    /// The first call after a publisher appeared attaches to it (iceoryx2 does that in
    /// `receive`) and then announces it on `PREFIX/attach`; a lossless publisher waits for that.
    pub fn receive(&mut self) -> Result<Option<T>, TelemetryError> {
        // Counted before `receive` attaches: every publisher counted is attached after it.
        let publishers = self.publishers();
        let received = self.subscriber.receive();
        if publishers == 0 {
            // A later publisher (the next run) is announced to again.
            self.announced = false;
        } else if !self.announced {
            let id = self.subscriber.id().value();
            // Failing to announce costs only the publisher's wait (it warns and goes on).
            self.announced = self
                .announcer
                .send_copy(AttachSample { subscriber_id: id })
                .is_ok();
        }
        match received {
            Ok(Some(sample)) => {
                let value = *sample;
                self.loss.observe(value.seq());
                Ok(Some(value))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(ipc_err("receiving a sample", e)),
        }
    }

    /// Publishers on the service now (the bench's, while it runs; a publisher that ended
    /// normally has left, one that was killed stays until its node is cleaned up).
    pub fn publishers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.service.dynamic_config().number_of_publishers()
    }

    /// Received and lost so far.
    pub fn loss(&self) -> LossCounter {
        self.loss
    }

    /// The subscriber's buffer, samples.
    pub fn buffer_size(&self) -> usize {
        self.subscriber.buffer_size()
    }
}
