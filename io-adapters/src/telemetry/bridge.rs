//! The tick's side of the telemetry: samples go into preallocated lock-free SPSC rings, and an
//! I/O thread publishes them on iceoryx2. iceoryx2 0.10 allocates a small block per loan, so the
//! publisher must not run in the 1 kHz tick; through the bridge the tick only copies a sample into
//! a ring (no allocation, no lock, no system call).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use plant_rt::executive::{spsc_ring, RingReceiver, RingSender};

use super::ipc::{Delivery, TelemetryConfig, TelemetryError, TelemetryPublisher};
use super::samples::{CanSample, EventKind, EventSample};
use super::signals::TelemetrySample;

/// Ring sizes of the bridge: two seconds of telemetry at 1 kHz, and room for a saturated bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BridgeCapacity {
    /// Telemetry samples (default 2000).
    pub telemetry: usize,
    /// CAN samples (default 8192).
    pub can: usize,
    /// Events (default 256).
    pub events: usize,
}

impl Default for BridgeCapacity {
    fn default() -> Self {
        BridgeCapacity {
            telemetry: 2000,
            can: 8192,
            events: 256,
        }
    }
}

/// What the I/O thread did, reported when the bridge is closed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct BridgeStats {
    /// Samples of all three services published.
    pub published: u64,
    /// Publishes iceoryx2 refused.
    pub failed_sends: u64,
    /// Samples the tick could not queue because a ring was full (also a sequence gap for the
    /// subscribers).
    pub dropped_in_ring: u64,
}

/// The tick's handle: non-blocking, allocation-free queueing of samples for the I/O thread.
pub struct TelemetryBridge {
    lossless: bool,
    telemetry: RingSender<TelemetrySample>,
    can: RingSender<CanSample>,
    events: RingSender<EventSample>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<BridgeStats>>,
    cleaned_dead_nodes: u64,
}

/// How long the I/O thread sleeps when the rings are empty: a tick's worth. It drains
/// everything each time it wakes (the rings hold 2 s), so a longer sleep loses nothing and wakes
/// the machine a fifth as often as 200 us did.
const IDLE_SLEEP: Duration = Duration::from_millis(1);

impl TelemetryBridge {
    /// Creates the services (cleaning up dead nodes first) and starts the I/O thread, for a
    /// real-time run: nothing ever waits, a full ring or subscriber buffer drops the sample.
    pub fn spawn(cfg: &TelemetryConfig, capacity: BridgeCapacity) -> Result<Self, TelemetryError> {
        Self::spawn_with(cfg, capacity, Delivery::DropWhenFull)
    }

    /// [`spawn`](Self::spawn) with the given delivery. With [`Delivery::WaitForSubscribers`]
    /// (lockstep runs) the `publish_*` calls wait for room in a full ring, and the I/O thread
    /// waits for room in full subscriber buffers: nothing is lost, the run goes at the pace of
    /// the slowest logger.
    pub fn spawn_with(
        cfg: &TelemetryConfig,
        capacity: BridgeCapacity,
        delivery: Delivery,
    ) -> Result<Self, TelemetryError> {
        let mut publisher = TelemetryPublisher::create_with(cfg, delivery)?;
        let cleaned_dead_nodes = publisher.node().cleaned_dead_nodes();
        let (mut telemetry, mut telemetry_rx) = spsc_ring::<TelemetrySample>(capacity.telemetry);
        let (mut can, mut can_rx) = spsc_ring::<CanSample>(capacity.can);
        let (mut events, mut events_rx) = spsc_ring::<EventSample>(capacity.events);
        // Touch every slot once now, so that the tick's first lap through the rings does not
        // take a page fault every few samples (mlockall does this too, when it is allowed).
        prefault(
            &mut telemetry,
            &mut telemetry_rx,
            TelemetrySample::default(),
        );
        prefault(&mut can, &mut can_rx, CanSample::default());
        prefault(
            &mut events,
            &mut events_rx,
            EventSample::new(0, EventKind::Note, 0, ""),
        );
        let stop = Arc::new(AtomicBool::new(false));
        let stop_io = stop.clone();
        let thread = std::thread::Builder::new()
            .name("telemetry-io".into())
            .spawn(move || {
                let mut stats = BridgeStats::default();
                loop {
                    // Read the stop flag first: everything queued before it was set is sent.
                    let stopping = stop_io.load(Ordering::Acquire);
                    // Events go out after the samples queued before them: count them first,
                    // drain the samples, then send only those events (a logger that sees the
                    // run-stop event has every sample of the run in its buffers).
                    let events_ready = events_rx.len();
                    let n = drain(&mut telemetry_rx, usize::MAX, &mut stats, |s| {
                        publisher.publish_telemetry(s)
                    }) + drain(&mut can_rx, usize::MAX, &mut stats, |s| {
                        publisher.publish_can(*s)
                    }) + drain(&mut events_rx, events_ready, &mut stats, |s| {
                        publisher.publish_event(*s)
                    });
                    if stopping && n == 0 {
                        break;
                    }
                    if n == 0 {
                        std::thread::sleep(IDLE_SLEEP);
                    }
                }
                stats.failed_sends = publisher.failed_sends();
                stats
            })
            .map_err(|e| TelemetryError::Thread(e.to_string()))?;
        Ok(TelemetryBridge {
            lossless: matches!(delivery, Delivery::WaitForSubscribers { .. }),
            telemetry,
            can,
            events,
            stop,
            thread: Some(thread),
            cleaned_dead_nodes,
        })
    }

    /// Queues a telemetry sample; false when the ring was full (the sample is dropped, counted).
    /// A lossless bridge waits for room instead.
    #[inline]
    pub fn publish_telemetry(&mut self, sample: &TelemetrySample) -> bool {
        let lossless = self.lossless;
        queue(&mut self.telemetry, *sample, lossless)
    }

    /// Brings the telemetry ring's next slot into the cache, so that the tick's
    /// [`publish_telemetry`](Self::publish_telemetry) later does not wait for it (call it early
    /// in the tick).
    #[inline]
    pub fn prefetch_telemetry_slot(&mut self) {
        self.telemetry.prefetch_next();
    }

    /// Queues a CAN sample; false when the ring was full.
    #[inline]
    pub fn publish_can(&mut self, sample: CanSample) -> bool {
        let lossless = self.lossless;
        queue(&mut self.can, sample, lossless)
    }

    /// Queues an event; false when the ring was full.
    #[inline]
    pub fn publish_event(&mut self, event: EventSample) -> bool {
        let lossless = self.lossless;
        queue(&mut self.events, event, lossless)
    }

    /// True when the `publish_*` calls wait for room ([`Delivery::WaitForSubscribers`]).
    pub fn is_lossless(&self) -> bool {
        self.lossless
    }

    /// Stale resources of dead nodes removed when the services were created.
    pub fn cleaned_dead_nodes(&self) -> u64 {
        self.cleaned_dead_nodes
    }

    /// Samples dropped because a ring was full.
    pub fn dropped(&self) -> u64 {
        self.telemetry.dropped() + self.can.dropped() + self.events.dropped()
    }

    /// Publishes what is still queued, stops the I/O thread and reports.
    pub fn close(mut self) -> BridgeStats {
        self.finish()
    }

    fn finish(&mut self) -> BridgeStats {
        self.stop.store(true, Ordering::Release);
        let dropped = self.dropped();
        let mut stats = self
            .thread
            .take()
            .map(|t| t.join().unwrap_or_default())
            .unwrap_or_default();
        stats.dropped_in_ring = dropped;
        stats
    }
}

impl Drop for TelemetryBridge {
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.finish();
        }
    }
}

/// Fills the ring once and empties it again (set-up only).
fn prefault<T: Copy>(tx: &mut RingSender<T>, rx: &mut RingReceiver<T>, value: T) {
    while tx.push(value).is_ok() {}
    rx.drain_into(usize::MAX, |_| {});
}

/// Pushes `value`; in lossless mode waits while the ring is full and the I/O thread lives, else
/// drops and counts it.
#[inline]
fn queue<T>(tx: &mut RingSender<T>, value: T, lossless: bool) -> bool {
    if lossless {
        tx.push_or_wait(value)
    } else {
        tx.push_or_drop(value)
    }
}

fn drain<T>(
    rx: &mut RingReceiver<T>,
    max: usize,
    stats: &mut BridgeStats,
    mut publish: impl FnMut(&T) -> bool,
) -> usize {
    rx.drain_into(max, |s| {
        if publish(&s) {
            stats.published += 1;
        }
    })
}
