//! Benchmark of the socketcand server (docs/performance.md): one raw TCP client sends
//! `< send .. >` frames at a given rate (default 8,000 frames/s, a saturated 1 Mbit/s bus) or as
//! fast as it can (`--rate 0`); the tick side drains the port every 1 ms on absolute deadlines,
//! as the real-time runner does. Prints frames sent, received, lost (by sequence number in the
//! payload and by the server's counters), the achieved rate, and the latency from a frame's
//! arrival on the socket to the tick taking it (p50 / p99 / max).
//!
//! `cargo run --release -p io-adapters --example socketcand_throughput -- [--frames N] [--rate R]`

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use io_adapters::socketcand::SocketcandServer;
use io_adapters::Transport;
use plant_rt::executive::{monotonic_ns, sleep_until_ns};

fn expect(s: &mut TcpStream, want: &str) {
    let mut buf = [0u8; 64];
    let n = s.read(&mut buf).expect("read");
    let got = String::from_utf8_lossy(&buf[..n]);
    assert_eq!(got.trim(), want, "handshake");
}

fn main() {
    let mut frames: u64 = 80_000;
    let mut rate: u64 = 8_000;
    let args: Vec<String> = std::env::args().collect();
    let mut i = 1;
    while i < args.len() {
        match args[i].as_str() {
            "--frames" => frames = args[i + 1].parse().expect("--frames N"),
            "--rate" => rate = args[i + 1].parse().expect("--rate R"),
            other => panic!("unknown argument {other}"),
        }
        i += 2;
    }
    let (server, mut port) =
        SocketcandServer::bind("127.0.0.1:0".parse().unwrap(), "can0").expect("bind");
    let addr = server.local_addr();
    let client = std::thread::spawn(move || {
        let mut s = TcpStream::connect(addr).expect("connect");
        s.set_nodelay(true).unwrap();
        expect(&mut s, "< hi >");
        s.write_all(b"< open can0 >").unwrap();
        expect(&mut s, "< ok >");
        s.write_all(b"< rawmode >").unwrap();
        expect(&mut s, "< ok >");
        let t0 = Instant::now();
        let mut line = String::with_capacity(64);
        let per_ms = if rate == 0 {
            u64::MAX
        } else {
            rate.div_ceil(1000)
        };
        let mut sent = 0u64;
        let mut batch = Vec::with_capacity(8192);
        while sent < frames {
            let due = Duration::from_nanos((sent * 1_000_000_000).checked_div(rate).unwrap_or(0));
            if let Some(wait) = due.checked_sub(t0.elapsed()) {
                std::thread::sleep(wait);
            }
            batch.clear();
            for _ in 0..per_ms.min(frames - sent).min(256) {
                let b = (sent as u32).to_le_bytes();
                line.clear();
                use std::fmt::Write as _;
                let _ = write!(
                    line,
                    "< send 123 8 {:02X} {:02X} {:02X} {:02X} 00 00 00 00 >",
                    b[0], b[1], b[2], b[3]
                );
                batch.extend_from_slice(line.as_bytes());
                sent += 1;
            }
            s.write_all(&batch).unwrap();
        }
        let secs = t0.elapsed().as_secs_f64();
        std::thread::sleep(Duration::from_millis(500));
        (sent, secs)
    });
    // The tick: every 1 ms, take everything the port has.
    let mut latency = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
    let mut received = 0u64;
    let mut next_seq = 0u32;
    let mut out_of_order = 0u64;
    let t0 = monotonic_ns() + 1_000_000;
    let mut k = 0u64;
    let mut idle_ticks = 0u64;
    let mut first_ns = None;
    let mut last_ns = 0;
    loop {
        sleep_until_ns(t0 + k * 1_000_000, 0);
        k += 1;
        let now = monotonic_ns();
        let mut got = false;
        while let Ok(Some(f)) = port.try_recv() {
            got = true;
            received += 1;
            first_ns.get_or_insert(f.t_ns);
            last_ns = f.t_ns;
            latency.saturating_record(now.saturating_sub(f.t_ns).max(1));
            let d = f.frame.payload();
            let seq = u32::from_le_bytes([d[0], d[1], d[2], d[3]]);
            if seq != next_seq {
                out_of_order += 1;
            }
            next_seq = seq.wrapping_add(1);
        }
        idle_ticks = if got { 0 } else { idle_ticks + 1 };
        if received >= frames || (received > 0 && idle_ticks > 2000) || k > 600_000 {
            break;
        }
    }
    let (sent, send_s) = client.join().unwrap();
    let st = server.stats();
    let arrival_s = (last_ns - first_ns.unwrap_or(last_ns)) as f64 * 1e-9;
    println!(
        "{{\"frames_sent\": {sent}, \"client_send_s\": {send_s:.3}, \"frames_received\": {received}, \
         \"lost\": {}, \"sequence_gaps\": {out_of_order}, \"server_rx_ring_full\": {}, \
         \"arrival_rate_fps\": {:.0}, \"socket_to_tick_us_p50\": {:.1}, \"socket_to_tick_us_p99\": {:.1}, \
         \"socket_to_tick_us_max\": {:.1}}}",
        sent - received,
        st.frames_dropped_rx_ring_full.load(Ordering::Relaxed),
        if arrival_s > 0.0 { received as f64 / arrival_s } else { f64::NAN },
        latency.value_at_quantile(0.5) as f64 * 1e-3,
        latency.value_at_quantile(0.99) as f64 * 1e-3,
        latency.max() as f64 * 1e-3,
    );
}
