//! Issue 7: telemetry over iceoryx2. Every test uses its own service prefix.

use std::thread;
use std::time::{Duration, Instant};

use io_adapters::telemetry::csv::{header_columns, CsvWriter};
use io_adapters::telemetry::{
    EventKind, EventSample, LossCounter, TelemetryConfig, TelemetryNode, TelemetryPublisher,
    TelemetrySample, TelemetrySubscriber, EVENT_TEXT_LEN, SIGNALS,
};

fn unique_prefix(test: &str) -> String {
    format!(
        "test_{}_{}_{}",
        test,
        std::process::id(),
        io_adapters::telemetry::wall_ns()
    )
}

fn sample(seq: u64) -> TelemetrySample {
    TelemetrySample {
        seq,
        t_s: seq as f64 * 1e-3,
        vehicle_speed_kmh: seq as f64,
        ..TelemetrySample::default()
    }
}

/// Starts `read` on a thread of its own with a subscriber (node `name`) to `cfg`'s telemetry,
/// and returns once the subscriber exists, so that a publisher created next finds it.
fn spawn_reader<R: Send + 'static>(
    cfg: &TelemetryConfig,
    name: &'static str,
    read: impl FnOnce(&mut TelemetrySubscriber<TelemetrySample>) -> R + Send + 'static,
) -> thread::JoinHandle<R> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let cfg = cfg.clone();
    let reader = thread::spawn(move || {
        let node = TelemetryNode::create(name).unwrap();
        let mut sub = TelemetrySubscriber::<TelemetrySample>::create(&node, &cfg).unwrap();
        ready_tx.send(()).unwrap();
        read(&mut sub)
    });
    ready_rx.recv().unwrap();
    reader
}

/// Receives until `n` samples arrived or `timeout` passed.
fn receive_n(
    sub: &mut TelemetrySubscriber<TelemetrySample>,
    n: u64,
    timeout: Duration,
) -> Vec<TelemetrySample> {
    let t0 = Instant::now();
    let mut got = Vec::new();
    while (got.len() as u64) < n && t0.elapsed() < timeout {
        match sub.receive().unwrap() {
            Some(s) => got.push(s),
            None => thread::sleep(Duration::from_micros(200)),
        }
    }
    got
}

#[test]
fn a_subscriber_in_another_thread_receives_every_sample_in_order() {
    let cfg = TelemetryConfig::with_prefix(&unique_prefix("order"));
    const N: u64 = 5000;
    let reader = spawn_reader(&cfg, "sub", move |sub| {
        let got = receive_n(sub, N, Duration::from_secs(20));
        (got, sub.loss())
    });
    let mut publisher = TelemetryPublisher::create(&cfg).unwrap();
    for k in 0..N {
        assert!(publisher.publish_telemetry(&sample(k)));
        if k % 20 == 0 {
            thread::sleep(Duration::from_millis(1)); // at most 20 kHz: a reader late by 40 ms keeps up
        }
    }
    let (got, loss) = reader.join().unwrap();
    assert_eq!(got.len() as u64, N);
    assert!(got
        .iter()
        .enumerate()
        .all(|(i, s)| s.seq == i as u64 && s.vehicle_speed_kmh == i as f64));
    assert_eq!(loss.received, N);
    assert_eq!(loss.lost, 0);
}

#[test]
fn a_subscriber_stalled_for_100_ms_at_1_khz_loses_nothing() {
    let cfg = TelemetryConfig::with_prefix(&unique_prefix("stall"));
    let node = TelemetryNode::create("sub").unwrap();
    let mut sub = TelemetrySubscriber::<TelemetrySample>::create(&node, &cfg).unwrap();
    assert!(sub.buffer_size() >= 200, "buffer {}", sub.buffer_size());
    let mut publisher = TelemetryPublisher::create(&cfg).unwrap();
    // 300 ms at 1 kHz; the subscriber reads nothing during the middle 100+ ms.
    let mut got = Vec::new();
    let t0 = Instant::now();
    for k in 0..300u64 {
        while t0.elapsed() < Duration::from_millis(k) {
            std::hint::spin_loop();
        }
        publisher.publish_telemetry(&sample(k));
        let stalled = (100..=220).contains(&k);
        if !stalled {
            while let Some(s) = sub.receive().unwrap() {
                got.push(s.seq);
            }
        }
    }
    while let Some(s) = sub.receive().unwrap() {
        got.push(s.seq);
    }
    assert_eq!(got, (0..300).collect::<Vec<_>>());
    assert_eq!(sub.loss().lost, 0);
}

#[test]
fn the_loss_counter_counts_a_gap() {
    // Pure counter.
    let mut loss = LossCounter::default();
    for seq in [0, 1, 2, 5, 6, 10] {
        loss.observe(seq);
    }
    assert_eq!((loss.received, loss.lost), (6, 2 + 3));

    // Through iceoryx2: a subscriber whose buffer is full misses the samples published
    // meanwhile (a real-time publisher drops them for it, never waits), and counts exactly those
    // once a later sample arrives.
    let cfg = TelemetryConfig {
        telemetry_buffer: 200,
        ..TelemetryConfig::with_prefix(&unique_prefix("gap"))
    };
    let node = TelemetryNode::create("sub").unwrap();
    let mut sub = TelemetrySubscriber::<TelemetrySample>::create(&node, &cfg).unwrap();
    let mut publisher = TelemetryPublisher::create(&cfg).unwrap();
    for k in 0..10u64 {
        publisher.publish_telemetry(&sample(k));
    }
    assert_eq!(sub.receive().unwrap().map(|s| s.seq), Some(0));
    // Injected gap: 1..=9 are still buffered; publish 500 more without reading: 10..=200 fit,
    // 201..=509 find the buffer full.
    for k in 10..510u64 {
        assert!(publisher.publish_telemetry(&sample(k)), "never refused");
    }
    let held = receive_n(&mut sub, 200, Duration::from_secs(2));
    assert_eq!(held.len(), 200);
    assert_eq!(held.last().unwrap().seq, 200);
    assert_eq!(sub.loss().lost, 0, "no gap seen yet");
    publisher.publish_telemetry(&sample(510));
    let next = receive_n(&mut sub, 1, Duration::from_secs(2));
    assert_eq!(next.iter().map(|s| s.seq).collect::<Vec<_>>(), [510]);
    assert_eq!(sub.loss().received, 202);
    assert_eq!(sub.loss().lost, 509 - 200);
}

#[test]
fn the_signal_list_and_the_csv_header_agree() {
    let cols = header_columns();
    assert_eq!(cols.len(), 3 + SIGNALS.len());
    for (col, sig) in cols[3..].iter().zip(SIGNALS) {
        assert!(col.starts_with(sig.name), "{col} vs {}", sig.name);
        if !sig.unit.is_empty() {
            assert!(col.ends_with(&format!("[{}]", sig.unit)), "{col}");
        }
    }
    // The sample holds exactly the header fields and one f64 per signal, in table order.
    assert_eq!(
        std::mem::size_of::<TelemetrySample>(),
        8 * (3 + SIGNALS.len())
    );
    let s = TelemetrySample {
        battery_soc: 0.625,
        ..TelemetrySample::default()
    };
    let idx = SIGNALS
        .iter()
        .position(|x| x.name == "battery_soc")
        .unwrap();
    assert_eq!((SIGNALS[idx].get)(&s), 0.625);
    let mut w = CsvWriter::new(Vec::new()).unwrap();
    w.write_sample(&s).unwrap();
    let text = String::from_utf8(w.finish().unwrap()).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], cols.join(","));
    let fields: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(fields.len(), cols.len());
    assert_eq!(fields[3 + idx], "0.625");
    // Every signal name is unique.
    let mut names: Vec<_> = SIGNALS.iter().map(|s| s.name).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), SIGNALS.len());
}

#[test]
fn event_text_is_cut_at_a_character_boundary() {
    let long = "é".repeat(EVENT_TEXT_LEN); // 2 bytes each
    let e = EventSample::new(5, EventKind::FaultOpen, 3, &long);
    assert_eq!(e.kind(), Some(EventKind::FaultOpen));
    assert_eq!(e.text().len(), EVENT_TEXT_LEN);
    assert!(e.text().chars().all(|c| c == 'é'));
    let odd = format!("x{long}");
    assert_eq!(
        EventSample::new(0, EventKind::Note, 0, &odd).text().len(),
        EVENT_TEXT_LEN - 1
    );
}

#[test]
fn a_lossless_bridge_waits_for_a_slow_subscriber_and_loses_nothing() {
    use io_adapters::telemetry::{BridgeCapacity, Delivery, TelemetryBridge};
    let cfg = TelemetryConfig {
        telemetry_buffer: 50,
        ..TelemetryConfig::with_prefix(&unique_prefix("lossless"))
    };
    const N: u64 = 3000;
    let reader = spawn_reader(&cfg, "sub", move |sub| {
        let mut got = Vec::new();
        let t0 = Instant::now();
        while (got.len() as u64) < N && t0.elapsed() < Duration::from_secs(60) {
            match sub.receive().unwrap() {
                Some(s) => got.push(s.seq),
                // Much slower than the publisher: reads a burst every 2 ms.
                None => thread::sleep(Duration::from_millis(2)),
            }
        }
        (got, sub.loss())
    });
    let capacity = BridgeCapacity {
        telemetry: 64,
        ..BridgeCapacity::default()
    };
    let mut bridge = TelemetryBridge::spawn_with(&cfg, capacity, Delivery::LOSSLESS).unwrap();
    for k in 0..N {
        assert!(bridge.publish_telemetry(&sample(k)));
    }
    let stats = bridge.close();
    let (got, loss) = reader.join().unwrap();
    assert_eq!(got, (0..N).collect::<Vec<_>>());
    assert_eq!(loss.lost, 0);
    assert_eq!(stats.dropped_in_ring, 0);
    assert_eq!(stats.published, N);
}

#[test]
fn a_lossless_bridge_gives_up_a_subscriber_that_takes_nothing() {
    use io_adapters::telemetry::{BridgeCapacity, Delivery, TelemetryBridge};
    let cfg = TelemetryConfig {
        telemetry_buffer: 20,
        ..TelemetryConfig::with_prefix(&unique_prefix("giveup"))
    };
    let node = TelemetryNode::create("sub").unwrap();
    let mut stuck = TelemetrySubscriber::<TelemetrySample>::create(&node, &cfg).unwrap();
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    const N: u64 = 1000;
    // A logger that keeps up: it gets everything although the other one takes nothing.
    let reader = spawn_reader(&cfg, "sub2", move |sub| {
        let got = receive_n(sub, N, Duration::from_secs(30));
        done_tx.send(()).unwrap();
        (got.len() as u64, sub.loss())
    });
    let delivery = Delivery::WaitForSubscribers {
        give_up_after: Duration::from_millis(100),
    };
    let mut bridge =
        TelemetryBridge::spawn_with(&cfg, BridgeCapacity::default(), delivery).unwrap();
    for k in 0..N {
        assert!(bridge.publish_telemetry(&sample(k)));
    }
    // Once the fast logger has everything, the publisher is done with every sample: the stuck
    // subscriber holds the first 20 (its buffer) and was given up for the rest.
    done_rx.recv_timeout(Duration::from_secs(30)).unwrap();
    let got: Vec<u64> = std::iter::from_fn(|| stuck.receive().unwrap())
        .map(|s| s.seq)
        .collect();
    assert_eq!(got, (0..20).collect::<Vec<_>>());
    let stats = bridge.close();
    assert_eq!(stats.dropped_in_ring, 0);
    let (n, loss) = reader.join().unwrap();
    assert_eq!((n, loss.lost), (N, 0));
}

/// iceoryx2 waits for room only in the buffer of a subscriber that has attached to the
/// publisher (in a `receive` after the publisher appeared). A logger that was descheduled from
/// the publisher's creation to its end used to lose the whole run, and then wait forever for its
/// run-stop event. The lossless publisher now waits, at set-up, for every subscriber's
/// announcement on `PREFIX/attach`.
#[test]
fn a_lossless_bridge_waits_for_a_subscriber_that_has_not_attached_yet() {
    use io_adapters::telemetry::{BridgeCapacity, Delivery, TelemetryBridge};
    let cfg = TelemetryConfig {
        telemetry_buffer: 50,
        ..TelemetryConfig::with_prefix(&unique_prefix("attach"))
    };
    const N: u64 = 3000;
    let reader = spawn_reader(&cfg, "late", move |sub| {
        // Does not look at the service until well after the publisher was created.
        thread::sleep(Duration::from_millis(300));
        let got = receive_n(sub, N, Duration::from_secs(30));
        (got.len() as u64, sub.loss())
    });
    let mut bridge =
        TelemetryBridge::spawn_with(&cfg, BridgeCapacity::default(), Delivery::LOSSLESS).unwrap();
    for k in 0..N {
        assert!(bridge.publish_telemetry(&sample(k)));
    }
    // The publisher leaves before the reader has necessarily read anything.
    let stats = bridge.close();
    assert_eq!(stats.published, N);
    let (n, loss) = reader.join().unwrap();
    assert_eq!((n, loss.lost), (N, 0));
}
