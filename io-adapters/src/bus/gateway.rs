//! The bench as a gateway between its ports (socketcand server, SocketCAN, a remote socketcand)
//! and the virtual bus, in wall time: what lets a real controller take an emulated device's
//! place.
//!
//! One node on the [`VirtualBus`] (default name `GW`) stands for every port:
//! - **port -> bus** ([`Gateway::ports_to_bus`]): each frame a port received is queued on the bus
//!   from the gateway node (arbitrated with the emulated nodes' frames like any other) and copied
//!   to every other port;
//! - **bus -> port** ([`Gateway::bus_to_ports`]): each frame the gateway node received from the
//!   bus (everything the emulated nodes sent) goes out on every port.
//!
//! The gateway also keeps, per port frame, its arrival time until the bus delivered it, so that
//! [`Gateway::delivery_latency_ns`] measures "frame arrived on the socket" to "the emulated
//! devices have it in their inboxes". Nothing here allocates after [`Gateway::attach`]: the
//! latency FIFO and the histogram are preallocated, the ports are non-blocking.
//!
//! Every frame the gateway takes from or puts on a port is also noted in a per-tick port log
//! ([`Gateway::port_frames`], [`PORT_LOG`] entries, preallocated) for telemetry: the caller
//! reads it after the tick and clears it; frames past its capacity are counted, not kept.

use hdrhistogram::Histogram;

use super::{BusError, NodeId, VirtualBus};
use crate::frame::CanFrame;
use crate::transport::{Transport, TransportError};

/// Frames whose arrival times the gateway holds until the bus delivers them.
pub const LATENCY_FIFO: usize = 1024;

/// Port frames the gateway notes per tick for telemetry ([`Gateway::port_frames`]): a
/// saturated 1 Mbit/s bus carries about 8 frames per ms, each noted once per port.
pub const PORT_LOG: usize = 512;

/// A frame the gateway took from a port or sent to one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PortFrame {
    /// The port's index in [`Gateway::ports`].
    pub port: usize,
    /// Received from the port (true) or sent to it (false).
    pub rx: bool,
    /// The frame.
    pub frame: CanFrame,
}

/// One port of the gateway.
pub struct GatewayPort {
    /// Name for logs (the URI or address).
    pub name: String,
    /// The port.
    pub port: Box<dyn Transport>,
    /// Frames received from it.
    pub rx_frames: u64,
    /// Frames sent to it.
    pub tx_frames: u64,
    /// Frames it refused (queue full) or could not carry.
    pub tx_errors: u64,
    /// It reported `Closed` (its peer went away); no more frames are taken from it.
    pub closed: bool,
}

impl std::fmt::Debug for GatewayPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GatewayPort")
            .field("name", &self.name)
            .field("rx_frames", &self.rx_frames)
            .field("tx_frames", &self.tx_frames)
            .field("tx_errors", &self.tx_errors)
            .field("closed", &self.closed)
            .finish()
    }
}

/// Counters of a gateway.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GatewayStats {
    /// Frames from the ports queued on the bus.
    pub to_bus: u64,
    /// Frames from the ports the bus refused (its queue full, invalid, error frames).
    pub to_bus_refused: u64,
    /// Bus frames sent out on the ports (counted once per frame, not per port).
    pub from_bus: u64,
    /// Frames from the ports a fault on the port dropped.
    pub dropped_by_faults: u64,
}

/// The gateway node and its ports. See the [module documentation](self).
pub struct Gateway {
    node: NodeId,
    ports: Vec<GatewayPort>,
    stats: GatewayStats,
    /// Arrival times (CLOCK_MONOTONIC ns) of frames queued on the bus, oldest first.
    in_flight: [u64; LATENCY_FIFO],
    in_flight_len: usize,
    latency: Histogram<u64>,
    queue_latency: Histogram<u64>,
    port_log: Vec<PortFrame>,
    port_log_lost: u64,
}

impl std::fmt::Debug for Gateway {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gateway")
            .field("node", &self.node)
            .field("ports", &self.ports)
            .field("stats", &self.stats)
            .finish()
    }
}

impl Gateway {
    /// Attaches the gateway node `name` to `bus` with these ports (set-up; allocates).
    pub fn attach(
        bus: &mut VirtualBus,
        name: &str,
        ports: Vec<GatewayPort>,
    ) -> Result<Gateway, BusError> {
        let node = bus.attach(name)?;
        Ok(Gateway {
            node,
            ports,
            stats: GatewayStats::default(),
            in_flight: [0; LATENCY_FIFO],
            in_flight_len: 0,
            port_log: Vec::with_capacity(PORT_LOG),
            port_log_lost: 0,
            latency: Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("constant histogram bounds are valid"),
            queue_latency: Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("constant histogram bounds are valid"),
        })
    }

    /// A port entry around `port` called `name`.
    pub fn port(name: impl Into<String>, port: Box<dyn Transport>) -> GatewayPort {
        GatewayPort {
            name: name.into(),
            port,
            rx_frames: 0,
            tx_frames: 0,
            tx_errors: 0,
            closed: false,
        }
    }

    /// The gateway's node on the bus.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The ports and their counters.
    pub fn ports(&self) -> &[GatewayPort] {
        &self.ports
    }

    /// The counters.
    pub fn stats(&self) -> GatewayStats {
        self.stats
    }

    /// Arrival on a port to delivery by the bus (the emulated nodes' inboxes), ns.
    pub fn delivery_latency_ns(&self) -> &Histogram<u64> {
        &self.latency
    }

    /// The port frames noted since the last [`Gateway::clear_port_frames`], in order.
    pub fn port_frames(&self) -> &[PortFrame] {
        &self.port_log
    }

    /// Empties the port log (no deallocation).
    pub fn clear_port_frames(&mut self) {
        self.port_log.clear();
    }

    /// Port frames not noted because the port log was full.
    pub fn port_frames_lost(&self) -> u64 {
        self.port_log_lost
    }

    /// Before a run: takes every frame waiting on the ports and hands it to `seen` without
    /// queuing it anywhere (e.g. to wait until the external devices are there).
    pub fn drain_ports(&mut self, seen: &mut dyn FnMut(&CanFrame)) {
        for p in self.ports.iter_mut().filter(|p| !p.closed) {
            loop {
                match p.port.try_recv() {
                    Ok(Some(f)) => seen(&f.frame),
                    Ok(None) => break,
                    Err(TransportError::Closed) => {
                        p.closed = true;
                        break;
                    }
                    Err(_) => break,
                }
            }
        }
    }

    /// Arrival on a port to being queued on the bus (the gateway's own delay, without the bus's
    /// arbitration and transmission), ns.
    pub fn queue_latency_ns(&self) -> &Histogram<u64> {
        &self.queue_latency
    }

    /// Port -> bus: every frame waiting on a port is queued on the bus from the gateway node and
    /// copied to the other ports. `faults(port, frame)` may change the frame in place (fault
    /// injection on the port's wire) and returns how many times it goes on: 0 drops it (neither
    /// the bus nor the other ports get it), 1 as it is, more duplicates it. `seen(frame)` is
    /// called for each copy that goes on, as the faults left it (e.g. to tell which external
    /// device is alive): a port fault is a fault on the wire between the device and the bench,
    /// so a frame it dropped never arrived and must not count as the device being there. The
    /// port log notes the frame as it came in on the port, before the faults (what the device
    /// sent; `faults.log` says what a fault did to it), and each copy sent to another port as
    /// sent. Frames are queued at the bus's present time. Never blocks.
    pub fn ports_to_bus(
        &mut self,
        bus: &mut VirtualBus,
        seen: &mut dyn FnMut(&CanFrame),
        faults: &mut dyn FnMut(usize, &mut CanFrame) -> u32,
    ) {
        let now_ns = plant_rt::executive::monotonic_ns();
        for i in 0..self.ports.len() {
            loop {
                let p = &mut self.ports[i];
                if p.closed {
                    break;
                }
                let mut f = match p.port.try_recv() {
                    Ok(Some(f)) => f,
                    Ok(None) => break,
                    Err(TransportError::Closed) => {
                        p.closed = true;
                        tracing::warn!(port = %p.name, "gateway: port closed");
                        break;
                    }
                    Err(e) => {
                        tracing::debug!(port = %p.name, "gateway: receive error: {e}");
                        break;
                    }
                };
                p.rx_frames += 1;
                if f.frame.error {
                    // Error frames from a real interface are not data for the virtual bus.
                    continue;
                }
                note(
                    &mut self.port_log,
                    &mut self.port_log_lost,
                    i,
                    true,
                    &f.frame,
                );
                let copies = faults(i, &mut f.frame);
                if copies == 0 {
                    self.stats.dropped_by_faults += 1;
                }
                for _ in 0..copies {
                    seen(&f.frame);
                    self.port_frame_to_bus(bus, i, &f, now_ns);
                }
            }
        }
    }

    fn port_frame_to_bus(
        &mut self,
        bus: &mut VirtualBus,
        from: usize,
        f: &crate::transport::TimestampedFrame,
        now_ns: u64,
    ) {
        match bus.queue(self.node, &f.frame) {
            Ok(()) => {
                self.stats.to_bus += 1;
                self.queue_latency
                    .saturating_record(now_ns.saturating_sub(f.t_ns).max(1));
                if self.in_flight_len < LATENCY_FIFO {
                    self.in_flight[self.in_flight_len] = f.t_ns;
                    self.in_flight_len += 1;
                }
            }
            Err(_) => self.stats.to_bus_refused += 1,
        }
        fan_out(
            &mut self.ports,
            &mut self.port_log,
            &mut self.port_log_lost,
            Some(from),
            &f.frame,
        );
    }

    /// Bus -> ports: every frame the gateway node received goes out on every port; then the
    /// frames from the ports that the bus has delivered since the last call get their latency
    /// recorded (`now_ns`: CLOCK_MONOTONIC, the moment the nodes' inboxes have them). Call after
    /// [`VirtualBus::advance`].
    pub fn bus_to_ports(&mut self, bus: &mut VirtualBus, now_ns: u64) {
        while let Ok(Some(f)) = bus.receive(self.node) {
            self.stats.from_bus += 1;
            fan_out(
                &mut self.ports,
                &mut self.port_log,
                &mut self.port_log_lost,
                None,
                &f.frame,
            );
        }
        // Frames still waiting in the gateway's transmit queue were not delivered yet: the
        // oldest `in_flight_len - pending` were (the bus sends one node's frames in order of
        // identifier, so this is exact when the ports send one identifier at a time and an
        // approximation otherwise).
        let pending = bus.tx_pending(self.node).unwrap_or(0);
        let delivered = self.in_flight_len.saturating_sub(pending);
        for &t in &self.in_flight[..delivered] {
            self.latency
                .saturating_record(now_ns.saturating_sub(t).max(1));
        }
        self.in_flight.copy_within(delivered..self.in_flight_len, 0);
        self.in_flight_len -= delivered;
    }
}

/// Sends `frame` on `p`; true when the port took it.
fn send(p: &mut GatewayPort, frame: &CanFrame) -> bool {
    match p.port.send(frame) {
        Ok(()) => {
            p.tx_frames += 1;
            true
        }
        Err(TransportError::Closed) => {
            if !p.closed {
                tracing::warn!(port = %p.name, "gateway: port closed");
            }
            p.closed = true;
            false
        }
        Err(_) => {
            p.tx_errors += 1;
            false
        }
    }
}

/// Sends `frame` on every open port but `skip`, noting each one that took it.
fn fan_out(
    ports: &mut [GatewayPort],
    log: &mut Vec<PortFrame>,
    lost: &mut u64,
    skip: Option<usize>,
    frame: &CanFrame,
) {
    for (j, p) in ports.iter_mut().enumerate() {
        if Some(j) != skip && !p.closed && send(p, frame) {
            note(log, lost, j, false, frame);
        }
    }
}

fn note(log: &mut Vec<PortFrame>, lost: &mut u64, port: usize, rx: bool, frame: &CanFrame) {
    if log.len() < PORT_LOG {
        log.push(PortFrame {
            port,
            rx,
            frame: *frame,
        });
    } else {
        *lost += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::BusConfig;
    use crate::transport::TimestampedFrame;
    use std::collections::VecDeque;

    /// A port backed by two queues the test fills and reads.
    #[derive(Default)]
    struct FakePort {
        inbound: VecDeque<TimestampedFrame>,
        sent: std::rc::Rc<std::cell::RefCell<Vec<CanFrame>>>,
    }

    impl Transport for FakePort {
        fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
            self.sent.borrow_mut().push(*frame);
            Ok(())
        }
        fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError> {
            Ok(self.inbound.pop_front())
        }
    }

    #[test]
    fn frames_cross_in_both_directions_and_between_ports() {
        let mut bus = VirtualBus::new(BusConfig::default());
        let dev = bus.attach("DEV").unwrap();
        let a_sent = std::rc::Rc::default();
        let b_sent: std::rc::Rc<std::cell::RefCell<Vec<CanFrame>>> = std::rc::Rc::default();
        let mut a = FakePort {
            sent: std::rc::Rc::clone(&a_sent),
            ..FakePort::default()
        };
        let from_port = CanFrame::standard(0x110, &[1, 2, 3]);
        a.inbound.push_back(TimestampedFrame {
            t_ns: 5,
            frame: from_port,
        });
        let b = FakePort {
            sent: std::rc::Rc::clone(&b_sent),
            ..FakePort::default()
        };
        let mut gw = Gateway::attach(
            &mut bus,
            "GW",
            vec![
                Gateway::port("a", Box::new(a)),
                Gateway::port("b", Box::new(b)),
            ],
        )
        .unwrap();
        let mut seen = 0;
        gw.ports_to_bus(&mut bus, &mut |_| seen += 1, &mut |_, _| 1);
        assert_eq!(seen, 1);
        // Copied to the other port at once, not back to its own.
        assert_eq!(b_sent.borrow().as_slice(), &[from_port]);
        assert!(a_sent.borrow().is_empty());
        bus.queue(dev, &CanFrame::standard(0x200, &[9])).unwrap();
        bus.advance(1_000_000);
        // The device got the port's frame.
        assert_eq!(bus.receive(dev).unwrap().unwrap().frame, from_port);
        gw.bus_to_ports(&mut bus, 1_000_005);
        // The device's frame went out on both ports.
        assert_eq!(
            a_sent.borrow().as_slice(),
            &[CanFrame::standard(0x200, &[9])]
        );
        assert_eq!(b_sent.borrow().len(), 2);
        assert_eq!(gw.stats().to_bus, 1);
        assert_eq!(gw.stats().from_bus, 1);
        assert_eq!(gw.delivery_latency_ns().len(), 1);
        // 1 ms from arrival (5 ns) to delivery, within the histogram's 0.1 % resolution.
        let max = gw.delivery_latency_ns().max() as f64;
        assert!((max - 1_000_000.0).abs() <= 1_000.0, "{max}");
        // The port log: in from a, out to b (the copy), then the device's frame out to both.
        let dev_frame = CanFrame::standard(0x200, &[9]);
        let log: Vec<(usize, bool, CanFrame)> = gw
            .port_frames()
            .iter()
            .map(|p| (p.port, p.rx, p.frame))
            .collect();
        assert_eq!(
            log,
            vec![
                (0, true, from_port),
                (1, false, from_port),
                (0, false, dev_frame),
                (1, false, dev_frame),
            ]
        );
        gw.clear_port_frames();
        assert!(gw.port_frames().is_empty());
        assert_eq!(gw.port_frames_lost(), 0);
    }

    #[test]
    fn presence_sees_the_frames_a_port_fault_leaves_and_the_port_log_what_came_in() {
        let mut bus = VirtualBus::new(BusConfig::default());
        let dev = bus.attach("DEV").unwrap();
        let mut a = FakePort::default();
        let (dropped, changed, doubled) = (
            CanFrame::standard(0x110, &[1]),
            CanFrame::standard(0x111, &[2]),
            CanFrame::standard(0x112, &[3]),
        );
        for (t_ns, frame) in [(1, dropped), (2, changed), (3, doubled)] {
            a.inbound.push_back(TimestampedFrame { t_ns, frame });
        }
        let mut gw =
            Gateway::attach(&mut bus, "GW", vec![Gateway::port("a", Box::new(a))]).unwrap();
        let mut seen = Vec::new();
        // The port's wire drops 0x110, flips 0x111's byte, doubles 0x112.
        gw.ports_to_bus(&mut bus, &mut |f| seen.push(*f), &mut |_, f| match f.id {
            0x110 => 0,
            0x111 => {
                f.data[0] = 0xFF;
                1
            }
            _ => 2,
        });
        let changed_to = CanFrame::standard(0x111, &[0xFF]);
        // Presence: not the dropped frame, the changed one as changed, each copy of the doubled.
        assert_eq!(seen, vec![changed_to, doubled, doubled]);
        // The port log: the three as they came in on the wire.
        let log: Vec<CanFrame> = gw.port_frames().iter().map(|p| p.frame).collect();
        assert_eq!(log, vec![dropped, changed, doubled]);
        assert!(gw.port_frames().iter().all(|p| p.rx && p.port == 0));
        assert_eq!(gw.stats().dropped_by_faults, 1);
        assert_eq!(gw.stats().to_bus, 3);
        bus.advance(1_000_000);
        let mut got = Vec::new();
        while let Ok(Some(f)) = bus.receive(dev) {
            got.push(f.frame);
        }
        assert_eq!(got, vec![changed_to, doubled, doubled]);
    }
}
