//! Issue 7: publishing allocates nothing in the tick (through the bridge), and what a direct
//! iceoryx2 publish allocates after warm-up (counting allocator; this binary
//! holds only this test).
//!
//! Finding: iceoryx2 0.10's `Publisher::loan_uninit` allocates one 48-byte `Rc` (the sample's
//! shared state, `ChunkMutSharedState::new`) per loan and frees it on `send`; `send_copy` loans
//! the same way. So a publish is one small malloc/free pair, not zero. This test pins that: more
//! than one allocation per publish (or any growth) fails it. Zero needs a change in iceoryx2.

use io_adapters::telemetry::{
    direction, CanSample, EventKind, EventSample, TelemetryConfig, TelemetryNode,
    TelemetryPublisher, TelemetrySample, TelemetrySubscriber,
};
use io_adapters::CanFrame;

mod common;

#[test]
fn publishing_allocates_at_most_the_one_iceoryx2_loan_block_per_sample() {
    let prefix = format!(
        "test_alloc_{}_{}",
        std::process::id(),
        io_adapters::telemetry::wall_ns()
    );
    let cfg = TelemetryConfig::with_prefix(&prefix);
    let node = TelemetryNode::create("sub").unwrap();
    let mut sub = TelemetrySubscriber::<TelemetrySample>::create(&node, &cfg).unwrap();
    let mut can_sub = TelemetrySubscriber::<CanSample>::create(&node, &cfg).unwrap();
    let mut publisher = TelemetryPublisher::create(&cfg).unwrap();
    let frame = CanFrame::standard(0x123, &[1, 2, 3]);
    let mut s = TelemetrySample::default();
    // Warm-up: the first sends connect to the subscribers.
    for k in 0..10 {
        s.seq = k;
        publisher.publish_telemetry(&s);
        publisher.publish_can(CanSample::from_frame(k, 0, direction::TX, &frame));
    }
    let (ok, allocations) = common::allocations_during(|| {
        let mut ok = 0u32;
        for k in 10..1010u64 {
            s.seq = k;
            s.t_s = k as f64 * 1e-3;
            ok += u32::from(publisher.publish_telemetry(&s));
            ok += u32::from(publisher.publish_can(CanSample::from_frame(
                k,
                0,
                direction::TX,
                &frame,
            )));
            if k % 100 == 0 {
                ok += u32::from(publisher.publish_event(EventSample::new(
                    k,
                    EventKind::Note,
                    0,
                    "x",
                )));
            }
        }
        ok
    });
    assert_eq!(ok, 2000 + 10);
    let publishes = 2000 + 10;
    assert!(
        allocations <= publishes,
        "{allocations} allocations for {publishes} publishes"
    );
    let mut n = 0;
    while sub.receive().unwrap().is_some() {
        n += 1;
    }
    // 1010 samples into a 1000-sample buffer: the 10 newest found it full and were dropped for
    // this subscriber (a gap it would count at its next sample).
    assert_eq!(n, 1000);
    assert_eq!(
        sub.loss().lost,
        0,
        "the gap is before the first sample received"
    );
    while can_sub.receive().unwrap().is_some() {}
    assert_eq!(can_sub.loss().received, 1010);
    assert_eq!(can_sub.loss().lost, 0);
}

/// The tick publishes through the bridge: queueing samples allocates nothing on the tick's
/// thread, and the I/O thread delivers every one of them.
#[test]
fn tick_side_of_the_bridge_allocates_nothing_and_delivers_everything() {
    use io_adapters::telemetry::{BridgeCapacity, TelemetryBridge};
    let prefix = format!(
        "test_bridge_{}_{}",
        std::process::id(),
        io_adapters::telemetry::wall_ns()
    );
    let cfg = TelemetryConfig::with_prefix(&prefix);
    let node = TelemetryNode::create("sub").unwrap();
    let mut sub = TelemetrySubscriber::<TelemetrySample>::create(&node, &cfg).unwrap();
    let mut can_sub = TelemetrySubscriber::<CanSample>::create(&node, &cfg).unwrap();
    let mut bridge = TelemetryBridge::spawn(&cfg, BridgeCapacity::default()).unwrap();
    let frame = CanFrame::standard(0x123, &[1, 2, 3]);
    let mut s = TelemetrySample::default();
    for k in 0..10 {
        s.seq = k;
        bridge.publish_telemetry(&s);
    }
    let (queued, allocations) = common::allocations_during(|| {
        let mut queued = 0u32;
        for k in 10..900u64 {
            s.seq = k;
            queued += u32::from(bridge.publish_telemetry(&s));
            queued +=
                u32::from(bridge.publish_can(CanSample::from_frame(k, 0, direction::TX, &frame)));
            if k % 100 == 0 {
                queued +=
                    u32::from(bridge.publish_event(EventSample::new(k, EventKind::Note, 0, "x")));
            }
        }
        queued
    });
    assert_eq!(
        allocations, 0,
        "allocations on the tick's side of the bridge"
    );
    assert_eq!(queued, 2 * 890 + 8);
    // The I/O thread publishes while the publisher lives: read everything, then close.
    let (mut n, mut c) = (0, 0);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while (n < 900 || c < 890) && std::time::Instant::now() < deadline {
        while sub.receive().unwrap().is_some() {
            n += 1;
        }
        while can_sub.receive().unwrap().is_some() {
            c += 1;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert_eq!(n, 900);
    assert_eq!(sub.loss().lost, 0);
    assert_eq!(c, 890);
    let stats = bridge.close();
    assert_eq!(stats.dropped_in_ring, 0);
    assert_eq!(stats.failed_sends, 0);
    assert_eq!(stats.published, 10 + 2 * 890 + 8);
}
