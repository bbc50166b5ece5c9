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
//!
//! A subscriber that stalls for 100 ms at 1 kHz needs 100 samples of buffer; the telemetry buffer
//! holds 10 times that. Publishing never blocks: when a subscriber's buffer is full the oldest
//! sample is overwritten (iceoryx2 "safe overflow"), and the subscriber counts the loss from the
//! sequence-number gap ([`LossCounter`]).

use std::time::Duration;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::samples::{CanSample, EventSample};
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

impl TelemetryNode {
    /// Creates a node named `name` (iceoryx2 does not install signal handlers: the bench has its
    /// own). First removes the stale resources of dead nodes (a `kill -9`'d bench), so that the
    /// services can be opened again with no manual step.
    pub fn create(name: &str) -> Result<Self, TelemetryError> {
        let node_name = NodeName::new(name).map_err(|e| ipc_err("node name", e))?;
        let node = NodeBuilder::new()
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
        Node::<ipc::Service>::list(Config::global_config(), |state| {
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

    fn service<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        cfg: &TelemetryConfig,
        stream: Stream,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        TelemetryError,
    > {
        let name = cfg.service_name(stream);
        let service_name = ServiceName::new(&name).map_err(|e| TelemetryError::ServiceName {
            name: name.clone(),
            reason: format!("{e:?}"),
        })?;
        let (buffer, history) = cfg.sizes(stream);
        self.node
            .service_builder(&service_name)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(buffer)
            .history_size(history)
            .max_subscribers(cfg.max_subscribers)
            .max_publishers(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| ipc_err(format!("opening service `{name}`"), e))
    }
}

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
    /// Creates a node (cleaning up dead nodes first) and the three services and publishers.
    pub fn create(cfg: &TelemetryConfig) -> Result<Self, TelemetryError> {
        let node = TelemetryNode::create("bench")?;
        let publisher =
            |stream: Stream| format!("creating the publisher of `{}`", cfg.service_name(stream));
        let telemetry = node
            .service::<TelemetrySample>(cfg, Stream::Telemetry)?
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err(publisher(Stream::Telemetry), e))?;
        let can = node
            .service::<CanSample>(cfg, Stream::Can)?
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err(publisher(Stream::Can), e))?;
        let events = node
            .service::<EventSample>(cfg, Stream::Events)?
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err(publisher(Stream::Events), e))?;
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
    /// Samples received.
    pub received: u64,
    /// Samples missing between received ones.
    pub lost: u64,
}

impl LossCounter {
    /// Counts one received sequence number. A number below the expected one (a publisher that
    /// restarted) starts counting afresh from it.
    pub fn observe(&mut self, seq: u64) {
        if let Some(next) = self.next {
            if seq > next {
                self.lost += seq - next;
            }
        }
        self.received += 1;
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
    loss: LossCounter,
}

impl<T: Sequenced> TelemetrySubscriber<T> {
    /// Subscribes to `T`'s stream on `node`, with the stream's full buffer.
    pub fn create(node: &TelemetryNode, cfg: &TelemetryConfig) -> Result<Self, TelemetryError> {
        let (buffer, _) = cfg.sizes(T::STREAM);
        let subscriber = node
            .service::<T>(cfg, T::STREAM)?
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
        Ok(TelemetrySubscriber {
            subscriber,
            loss: LossCounter::default(),
        })
    }

    /// The next sample, if one is waiting (copied out of shared memory), counted for loss.
    pub fn receive(&mut self) -> Result<Option<T>, TelemetryError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => {
                let value = *sample;
                self.loss.observe(value.seq());
                Ok(Some(value))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(ipc_err("receiving a sample", e)),
        }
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
