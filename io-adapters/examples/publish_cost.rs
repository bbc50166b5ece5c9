//! Timed loop: the cost of one `publish_telemetry` (loan, write, send) with one subscriber
//! connected. `cargo run --release -p io-adapters --example publish_cost`
use std::time::Instant;

use io_adapters::telemetry::{
    TelemetryConfig, TelemetryNode, TelemetryPublisher, TelemetrySample, TelemetrySubscriber,
};

fn main() {
    let cfg = TelemetryConfig::with_prefix(&format!("publish_cost_{}", std::process::id()));
    let node = TelemetryNode::create("sub").expect("node");
    let mut sub = TelemetrySubscriber::<TelemetrySample>::create(&node, &cfg).expect("sub");
    let mut publisher = TelemetryPublisher::create(&cfg).expect("publisher");
    let mut s = TelemetrySample::default();
    let mut times = Vec::with_capacity(100_000);
    for k in 0..100_000u64 {
        s.seq = k;
        let t0 = Instant::now();
        publisher.publish_telemetry(&s);
        times.push(t0.elapsed().as_nanos() as u64);
        if k % 500 == 0 {
            while sub.receive().expect("receive").is_some() {}
        }
    }
    times.sort_unstable();
    let q = |p: f64| times[((times.len() - 1) as f64 * p) as usize];
    println!(
        "publish_telemetry ({} bytes): p50 {} ns, p99 {} ns, p99.9 {} ns, max {} ns",
        std::mem::size_of::<TelemetrySample>(),
        q(0.5),
        q(0.99),
        q(0.999),
        times[times.len() - 1]
    );
}
