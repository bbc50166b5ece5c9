//! Issue 4: the virtual bus behaves like a classic CAN bus (arbitration, frame time, load,
//! fault confinement), and its port looks like any other transport.

use std::cell::RefCell;
use std::rc::Rc;

use io_adapters::bus::bits::{
    crc15, frame_bits, stuff_bits, unstuffed_bits, worst_case_frame_bits,
};
use io_adapters::bus::{
    BusConfig, BusError, ErrorState, NodeId, VirtualBus, VirtualPort, BUS_OFF_RECOVERY_BITS,
};
use io_adapters::{CanFrame, Transport, TransportError};

const MS: u64 = 1_000_000;
const BIT_NS: u64 = 2_000; // 500 kbit/s

fn ext(id: u32, data: &[u8]) -> CanFrame {
    let mut f = CanFrame::standard(0, data);
    f.id = id;
    f.extended = true;
    f
}

fn bus_with(names: &[&str]) -> (VirtualBus, Vec<NodeId>) {
    let mut bus = VirtualBus::new(BusConfig::default());
    let ids = names.iter().map(|n| bus.attach(n).unwrap()).collect();
    (bus, ids)
}

fn drain(bus: &mut VirtualBus, node: NodeId) -> Vec<(u64, CanFrame)> {
    let mut out = Vec::new();
    while let Some(f) = bus.receive(node).unwrap() {
        out.push((f.t_ns, f.frame));
    }
    out
}

#[test]
fn crc15_matches_the_catalogue_check_value() {
    // CRC-15/CAN of the ASCII bytes "123456789", MSB first: 0x059E.
    let bits = b"123456789"
        .iter()
        .flat_map(|&b| (0..8).rev().map(move |i| (b >> i) & 1 == 1));
    assert_eq!(crc15(bits), 0x059E);
}

#[test]
fn frame_bit_lengths_match_hand_computed_frames() {
    // 8-byte standard data frame: 1+11+1+1+1+4+64+15 = 98 stuffed-region bits, + 13 = 111.
    let zero8 = CanFrame::standard(0x000, &[0; 8]);
    assert_eq!(unstuffed_bits(&zero8), 111);
    // Identifier 0, 8 zero bytes, CRC 0x145B: 15 zeros (SOF, id, RTR, IDE, r0) give 3 stuff
    // bits; the last stuff bit and DLC 1000 leave a run of 3 zeros; with the 64 data zeros
    // that is 67 zeros: 13 stuff bits; CRC 001010001011011 adds none. 16 in all: 127 bits.
    assert_eq!(stuff_bits(&zero8), 16);
    assert_eq!(frame_bits(&zero8), 127);
    // No data, identifier 0: 19 zeros and a CRC of 0: 34 zeros, 6 stuff bits: 47 + 6.
    assert_eq!(frame_bits(&CanFrame::standard(0, &[])), 53);
    // 0x555 with 0x55 data alternates bits: one stuff bit only (in the CRC 0x1B04).
    assert_eq!(frame_bits(&CanFrame::standard(0x555, &[0x55; 8])), 112);
    assert_eq!(frame_bits(&CanFrame::standard(0x7FF, &[0xFF; 8])), 126);
    let mixed = CanFrame::standard(0x110, &[0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE, 0xF0]);
    assert_eq!(frame_bits(&mixed), 114);
    // Extended 8-byte frame: 131 bits before stuffing.
    let e = ext(0x1234_5678, &[0; 8]);
    assert_eq!(unstuffed_bits(&e), 131);
    assert_eq!(frame_bits(&e), 145);
    for f in [zero8, mixed, e] {
        assert!(frame_bits(&f) <= worst_case_frame_bits(f.extended, f.len));
    }
    assert_eq!(worst_case_frame_bits(false, 8), 135);
}

#[test]
fn arbitration_order_and_frame_time() {
    let (mut bus, n) = bus_with(&["A", "B", "C", "RX"]);
    let (a, b, c, rx) = (n[0], n[1], n[2], n[3]);
    let f300 = CanFrame::standard(0x300, &[1; 8]);
    let f200 = CanFrame::standard(0x200, &[2; 8]);
    let f100 = CanFrame::standard(0x100, &[3; 8]);
    let f100_ext = ext(0x100 << 18, &[4; 8]);
    let mut f100_rtr = CanFrame::standard(0x100, &[]);
    f100_rtr.rtr = true;
    f100_rtr.len = 8;
    bus.queue(a, &f300).unwrap();
    bus.queue(b, &f100_ext).unwrap();
    bus.queue(a, &f200).unwrap(); // queued after 0x300 by the same node, still wins first
    bus.queue(c, &f100_rtr).unwrap();
    bus.queue(c, &f100).unwrap();
    bus.advance(10 * MS);
    let got = drain(&mut bus, rx);
    let ids: Vec<_> = got.iter().map(|(_, f)| (f.id, f.extended, f.rtr)).collect();
    assert_eq!(
        ids,
        [
            (0x100, false, false),
            (0x100, false, true),
            (0x100 << 18, true, false),
            (0x200, false, false),
            (0x300, false, false)
        ]
    );
    // Back to back from t = 0: each receive time is the sum of the stuffed lengths so far.
    let mut t = 0;
    for (t_ns, f) in &got {
        t += u64::from(frame_bits(f)) * BIT_NS;
        assert_eq!(*t_ns, t);
    }
    // The sender does not receive its own frames; the others do.
    assert_eq!(drain(&mut bus, a).len(), 3);
    assert_eq!(bus.stats(rx).unwrap().rx_frames, 5);
}

#[test]
fn frames_are_delivered_only_when_their_transmission_ended() {
    let (mut bus, n) = bus_with(&["TX", "RX"]);
    let f = CanFrame::standard(0x123, &[0xAA; 8]);
    let end = u64::from(frame_bits(&f)) * BIT_NS;
    bus.queue(n[0], &f).unwrap();
    bus.advance(end - 1);
    assert!(bus.receive(n[1]).unwrap().is_none(), "still on the wire");
    bus.advance(end);
    assert_eq!(bus.receive(n[1]).unwrap().unwrap().t_ns, end);
}

#[test]
fn bus_load_of_a_known_periodic_load() {
    let (mut bus, n) = bus_with(&["TX", "RX"]);
    let f = CanFrame::standard(0x110, &[0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE, 0xF0]);
    assert_eq!(frame_bits(&f), 114);
    for k in 0..3000u64 {
        bus.queue(n[0], &f).unwrap();
        bus.advance((k + 1) * MS);
        drain(&mut bus, n[1]);
    }
    // 1000 frames/s x 114 bits / 500 kbit/s = 22.8 %.
    assert!((bus.load_pct() - 22.8).abs() < 1e-6, "{}", bus.load_pct());
    assert!((bus.load_max_pct() - 22.8).abs() < 1e-6);
    // Load falls to zero after an idle second; the maximum stays.
    bus.advance(5000 * MS);
    assert_eq!(bus.load_pct(), 0.0);
    assert!((bus.load_max_pct() - 22.8).abs() < 1e-6);
}

#[test]
fn a_flood_of_high_priority_frames_delays_low_priority_ones() {
    let (mut bus, n) = bus_with(&["FLOOD", "LOW", "RX"]);
    let (flood, low, rx) = (n[0], n[1], n[2]);
    let low_frame = CanFrame::standard(0x700, &[0; 8]);
    let high = CanFrame::standard(0x010, &[0xFF; 8]);
    bus.queue(low, &low_frame).unwrap();
    // Five pending frames at every ms (5 x ~250 us > 1 ms): the bus is saturated.
    let mut got = Vec::new();
    for k in 0..100u64 {
        while bus.tx_pending(flood).unwrap() < 5 {
            bus.queue(flood, &high).unwrap();
        }
        bus.advance((k + 1) * MS);
        got.extend(drain(&mut bus, rx));
    }
    assert!(got.len() > 300, "{} high frames", got.len());
    assert!(got.iter().all(|(_, f)| f.id == 0x010), "low frame starved");
    // Flood stops: the low-priority frame goes out right after the queued ones.
    bus.advance(200 * MS);
    let got = drain(&mut bus, rx);
    let last = got.last().unwrap();
    assert_eq!(last.1.id, 0x700);
    assert!(last.0 > 100 * MS);

    // Under a moderate load the low frame waits for every higher one queued with it.
    let (mut bus, n) = bus_with(&["A", "B", "RX"]);
    bus.queue(n[1], &low_frame).unwrap();
    for _ in 0..3 {
        bus.queue(n[0], &high).unwrap();
    }
    bus.advance(2 * MS);
    let got = drain(&mut bus, n[2]);
    assert_eq!(got.last().unwrap().1.id, 0x700);
    let expected = u64::from(3 * frame_bits(&high) + frame_bits(&low_frame)) * BIT_NS;
    assert_eq!(got.last().unwrap().0, expected);
}

#[test]
fn error_counters_follow_iso_11898_1() {
    let (mut bus, n) = bus_with(&["TX", "RX"]);
    let (tx, rx) = (n[0], n[1]);
    let f = CanFrame::standard(0x100, &[1, 2, 3]);
    bus.inject_tx_errors(tx, 1).unwrap();
    bus.queue(tx, &f).unwrap();
    // First attempt fails: TEC +8, REC +1; the retransmission succeeds: TEC -1, REC -1.
    bus.advance(MS);
    assert_eq!(bus.tec(tx).unwrap(), 7);
    assert_eq!(bus.rec(rx).unwrap(), 0);
    assert_eq!(
        drain(&mut bus, rx).len(),
        1,
        "retransmitted once, received once"
    );
    assert_eq!(bus.stats(tx).unwrap().tx_errors, 1);

    // 16 more failures: TEC 7 + 128 - 1 = 134 > 127: error-passive.
    bus.inject_tx_errors(tx, 16).unwrap();
    bus.queue(tx, &f).unwrap();
    bus.advance(10 * MS);
    assert_eq!(bus.tec(tx).unwrap(), 134);
    assert_eq!(bus.error_state(tx).unwrap(), ErrorState::ErrorPassive);
    assert_eq!(bus.error_state(rx).unwrap(), ErrorState::ErrorActive);
}

#[test]
fn bus_off_and_recovery() {
    for auto in [true, false] {
        let mut bus = VirtualBus::new(BusConfig {
            auto_bus_off_recovery: auto,
            ..BusConfig::default()
        });
        let tx = bus.attach("TX").unwrap();
        let rx = bus.attach("RX").unwrap();
        let f = CanFrame::standard(0x100, &[0; 8]);
        bus.inject_tx_errors(tx, 32).unwrap();
        bus.queue(tx, &f).unwrap();
        bus.queue(tx, &f).unwrap();
        // Step in 10 us until the node is bus-off: 32 failures x 8 = 256 > 255.
        let mut t = 0;
        while bus.error_state(tx).unwrap() != ErrorState::BusOff {
            t += 10_000;
            bus.advance(t);
            assert!(t < 50 * MS, "never went bus-off");
        }
        assert_eq!(bus.tec(tx).unwrap(), 256);
        assert_eq!(bus.stats(tx).unwrap().bus_off_count, 1);
        assert_eq!(
            bus.stats(tx).unwrap().tx_aborted,
            2,
            "pending frames discarded"
        );
        assert_eq!(bus.queue(tx, &f), Err(BusError::BusOff(tx)));
        assert_eq!(drain(&mut bus, rx).len(), 0);
        let recovery_ns = BUS_OFF_RECOVERY_BITS * BIT_NS; // 2.816 ms
        bus.advance(t + recovery_ns + 10_000);
        if auto {
            assert_eq!(bus.error_state(tx).unwrap(), ErrorState::ErrorActive);
        } else {
            assert_eq!(bus.error_state(tx).unwrap(), ErrorState::BusOff);
            let asked = bus.now_ns();
            bus.request_recovery(tx).unwrap();
            bus.advance(asked + recovery_ns - 1);
            assert_eq!(bus.error_state(tx).unwrap(), ErrorState::BusOff);
            bus.advance(asked + recovery_ns);
            assert_eq!(bus.error_state(tx).unwrap(), ErrorState::ErrorActive);
        }
        assert_eq!(bus.tec(tx).unwrap(), 0);
        bus.queue(tx, &f).unwrap();
        bus.advance(bus.now_ns() + MS);
        assert_eq!(drain(&mut bus, rx).len(), 1, "sends again after recovery");
    }
}

#[test]
fn full_queues_count_instead_of_panicking() {
    let mut bus = VirtualBus::new(BusConfig {
        tx_capacity: 4,
        rx_capacity: 2,
        ..BusConfig::default()
    });
    let tx = bus.attach("TX").unwrap();
    let rx = bus.attach("RX").unwrap();
    assert_eq!(bus.attach("TX"), Err(BusError::DuplicateNode));
    let f = CanFrame::standard(0x100, &[0; 8]);
    for _ in 0..4 {
        bus.queue(tx, &f).unwrap();
    }
    assert_eq!(bus.queue(tx, &f), Err(BusError::TxQueueFull(tx)));
    assert_eq!(bus.stats(tx).unwrap().tx_overflow, 1);
    bus.advance(5 * MS);
    assert_eq!(bus.rx_pending(rx).unwrap(), 2);
    assert_eq!(bus.stats(rx).unwrap().rx_overflow, 2);
    assert!(matches!(
        bus.queue(NodeId(9), &f),
        Err(BusError::UnknownNode(NodeId(9)))
    ));
}

#[test]
fn virtual_port_is_a_transport() {
    let bus = Rc::new(RefCell::new(VirtualBus::new(BusConfig::default())));
    let mut hcu = VirtualPort::attach(&bus, "HCU").unwrap();
    let mut mcu = VirtualPort::attach(&bus, "MCU").unwrap();
    fn send_all(port: &mut dyn Transport, frames: &[CanFrame]) -> Result<(), TransportError> {
        frames.iter().try_for_each(|f| port.send(f))
    }
    let f = CanFrame::standard(0x110, &[9; 8]);
    send_all(&mut hcu, &[f, f]).unwrap();
    assert!(mcu.try_recv().unwrap().is_none());
    bus.borrow_mut().advance(MS);
    let got = mcu.try_recv().unwrap().unwrap();
    assert_eq!(got.frame, f);
    assert_eq!(got.t_ns, u64::from(frame_bits(&f)) * BIT_NS);
    assert!(mcu.try_recv().unwrap().is_some());
    assert!(hcu.try_recv().unwrap().is_none());
    let mut bad = f;
    bad.len = 9;
    assert!(matches!(
        hcu.send(&bad),
        Err(TransportError::InvalidFrame(_))
    ));
}
