//! The in-process virtual CAN bus (`virtual://`).
//!
//! Classic CAN semantics at the bit rate of the network:
//! - nodes [`attach`](VirtualBus::attach) at set-up and [`queue`](VirtualBus::queue) frames;
//! - whenever the bus goes idle, the pending frame with the highest priority wins arbitration
//!   (lowest identifier; a standard frame beats an extended one with the same base identifier;
//!   a data frame beats a remote frame with the same identifier), as ISO 11898-1 does bit by bit;
//! - each frame occupies the bus for its real stuffed length ([`bits::frame_bits`], CRC-15
//!   computed) at `bitrate_bps`, so a loaded bus delays low-priority frames;
//! - [`advance`](VirtualBus::advance) moves bus time forward and delivers every frame whose
//!   transmission ended to every other attached node, stamped with its end time;
//! - bus load is measured over each whole second of bus time, with a running maximum;
//! - each node has ISO 11898-1 error counters (TEC, REC) and states (error-active, error-passive
//!   above 127, bus-off above 255), with bus-off recovery after 128 x 11 recessive bits;
//! - [`inject_tx_errors`](VirtualBus::inject_tx_errors) makes a node's next transmissions fail;
//! - [`set_rx_filter`](VirtualBus::set_rx_filter) gives a node an acceptance filter, as a CAN
//!   controller has: frames with other identifiers take part in its error counting but are not
//!   copied into its receive queue.
//!
//! Everything is allocated in [`VirtualBus::new`] and `attach`; `queue`, `advance` and
//! `receive` allocate nothing (checked by `tests/issue_4_bus_alloc.rs`).

pub mod bits;
pub mod gateway;
mod port;

pub use port::{SharedBus, VirtualPort};

use std::collections::VecDeque;

use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};
use crate::transport::TimestampedFrame;

/// Default transmit queue capacity per node (frames). A device sends at most a few frames per
/// tick; 32 leaves room for a burst while the bus is busy.
pub const DEFAULT_TX_CAPACITY: usize = 32;
/// Default receive queue capacity per node (frames): more than 100 ms of the whole minibus
/// network, so a node that reads every 10 ms never loses a frame.
pub const DEFAULT_RX_CAPACITY: usize = 256;
/// Default largest number of attached nodes.
pub const DEFAULT_MAX_NODES: usize = 16;
/// Most nodes a bus takes, whatever `max_nodes` says: the bus keeps sets of nodes (receivers of
/// an identifier, bus-off nodes, nodes with a non-zero REC) as 64-bit masks, bit `i` for node `i`.
pub const NODES_LIMIT: usize = 64;
/// Recessive bits a bus-off node must see before it may rejoin (128 x 11, ISO 11898-1).
pub const BUS_OFF_RECOVERY_BITS: u64 = 128 * 11;
/// Bits of an error frame (6-bit flag, up to 6 echoed, 8-bit delimiter) as modelled here.
pub const ERROR_FRAME_BITS: u64 = 6 + 6 + 8;
/// Length of a bus-load measurement window.
pub const LOAD_WINDOW_NS: u64 = 1_000_000_000;
/// Entries of the frame-length memo (a power of two). 256, not 64: with 64 the minibus network's
/// `HCU_DrivelineCmd` (0x112) and `ECU_Status` (0x190), both sent every 10 ms, shared a slot and
/// evicted each other; with 256 its 13 identifiers have a slot each (7 KB, of which only the
/// used slots are touched).
const BITS_MEMO_ENTRIES: usize = 256;

/// The last frame whose length was computed in each of [`BITS_MEMO_ENTRIES`] slots (picked by
/// identifier), with that length and its [`bits::Header`]: cyclic messages often repeat their
/// last frame exactly (a third of the frames on the minibus network), and the length of an
/// identical frame is the same, so the CRC-15 and stuff count run only for frames that changed;
/// and a frame that changed only in its data (identifier, format, RTR and DLC the same, as a
/// cyclic message's are) starts from the stored header state and walks only its data bytes.
#[derive(Debug)]
#[cfg_attr(test, derive(Clone))]
struct BitsMemo {
    slots: [(CanFrame, u32, bits::Header); BITS_MEMO_ENTRIES],
}

impl BitsMemo {
    fn new() -> Self {
        // An error frame is never queued, so the empty slots match no frame; their header is
        // the header of that frame, so a frame with the same header may still use it.
        let empty = CanFrame {
            error: true,
            ..CanFrame::standard(0, &[])
        };
        BitsMemo {
            slots: [(empty, 0, bits::Header::of(&empty)); BITS_MEMO_ENTRIES],
        }
    }

    /// [`bits::frame_bits`] of `frame`, from the memo when its slot holds the same frame.
    fn frame_bits(&mut self, frame: &CanFrame) -> u32 {
        let id = frame.id as usize;
        let slot = &mut self.slots[(id ^ (id >> 6) ^ (id >> 12)) % BITS_MEMO_ENTRIES];
        if slot.0 != *frame {
            if !bits::Header::same_header(&slot.0, frame) {
                slot.2 = bits::Header::of(frame);
            }
            slot.0 = *frame;
            slot.1 = slot.2.frame_bits(frame);
        }
        slot.1
    }
}

/// Set-up of a [`VirtualBus`]; `Default` is the minibus network (500 kbit/s).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BusConfig {
    /// Bit rate in bit/s.
    pub bitrate_bps: u32,
    /// Transmit queue capacity of each node, in frames.
    pub tx_capacity: usize,
    /// Receive queue capacity of each node, in frames.
    pub rx_capacity: usize,
    /// Largest number of nodes that may attach (at most [`NODES_LIMIT`] whatever this says).
    pub max_nodes: usize,
    /// Whether a bus-off node recovers by itself after 128 x 11 recessive bits.
    pub auto_bus_off_recovery: bool,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            bitrate_bps: 500_000,
            tx_capacity: DEFAULT_TX_CAPACITY,
            rx_capacity: DEFAULT_RX_CAPACITY,
            max_nodes: DEFAULT_MAX_NODES,
            auto_bus_off_recovery: true,
        }
    }
}

/// A node on a [`VirtualBus`], returned by [`VirtualBus::attach`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(pub u8);

/// ISO 11898-1 fault confinement state of a node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorState {
    /// TEC and REC at most 127: sends active error flags.
    ErrorActive,
    /// TEC or REC above 127.
    ErrorPassive,
    /// TEC above 255: the node takes no part in bus traffic.
    BusOff,
}

/// Errors of the virtual bus. Carry no heap data, so returning one does not allocate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BusError {
    /// `attach` beyond `max_nodes`.
    #[error("bus full: at most {max_nodes} nodes")]
    TooManyNodes {
        /// The configured limit.
        max_nodes: usize,
    },
    /// `attach` with a name already on the bus.
    #[error("a node with that name is already attached")]
    DuplicateNode,
    /// A `NodeId` this bus never handed out.
    #[error("unknown node {0:?}")]
    UnknownNode(NodeId),
    /// The node's transmit queue is full; the frame was dropped and counted.
    #[error("transmit queue of node {0:?} full")]
    TxQueueFull(NodeId),
    /// The node is bus-off; the frame was dropped.
    #[error("node {0:?} is bus-off")]
    BusOff(NodeId),
    /// The frame cannot go on a classic CAN bus.
    #[error("invalid frame: {0}")]
    InvalidFrame(&'static str),
}

/// Counters of one node.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Frames transmitted successfully.
    pub tx_frames: u64,
    /// Frames received (that passed the node's acceptance filter, if it has one).
    pub rx_frames: u64,
    /// Frames refused because the transmit queue was full.
    pub tx_overflow: u64,
    /// Frames lost because the receive queue was full.
    pub rx_overflow: u64,
    /// Transmission attempts that failed (injected errors).
    pub tx_errors: u64,
    /// Pending frames discarded when the node went bus-off, or refused while bus-off.
    pub tx_aborted: u64,
    /// Times the node went bus-off.
    pub bus_off_count: u64,
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    frame: CanFrame,
    key: u64,
    queued_ns: u64,
}

/// Number of standard (11-bit) identifiers.
const STANDARD_IDS: usize = STANDARD_ID_MAX as usize + 1;

/// A node's acceptance filter: the identifiers whose frames it receives.
#[derive(Debug)]
#[cfg_attr(test, derive(Clone))]
struct RxFilter {
    /// One bit per standard identifier (bit `id % 64` of word `id / 64`).
    standard: [u64; (STANDARD_ID_MAX as usize + 1) / 64],
    /// The accepted extended identifiers.
    extended: Vec<u32>,
}

impl RxFilter {
    fn accepts(&self, frame: &CanFrame) -> bool {
        if frame.extended {
            self.extended.contains(&frame.id)
        } else {
            let id = (frame.id & STANDARD_ID_MAX) as usize;
            self.standard[id / 64] & (1 << (id % 64)) != 0
        }
    }
}

#[derive(Debug)]
#[cfg_attr(test, derive(Clone))]
struct Node {
    name: String,
    tx: Vec<Pending>,
    rx: VecDeque<TimestampedFrame>,
    /// `None`: receives every frame.
    rx_filter: Option<Box<RxFilter>>,
    tec: u16,
    rec: u16,
    bus_off_since_ns: Option<u64>,
    recovery_requested: bool,
    /// Recovers by itself after bus-off (the bus's `auto_bus_off_recovery`, or
    /// [`VirtualBus::set_auto_recovery`]).
    auto_recovery: bool,
    inject_errors: u32,
    stats: NodeStats,
}

impl Node {
    /// Puts `frame` (a queueable one) at the end of the transmit queue, queued at `now_ns`, or
    /// counts why it cannot go there: the node is bus-off, or its queue holds `capacity` frames.
    #[inline]
    fn push_tx(
        &mut self,
        id: NodeId,
        frame: &CanFrame,
        now_ns: u64,
        capacity: usize,
    ) -> Result<(), BusError> {
        if self.bus_off_since_ns.is_some() {
            self.stats.tx_aborted += 1;
            return Err(BusError::BusOff(id));
        }
        if self.tx.len() >= capacity {
            self.stats.tx_overflow += 1;
            return Err(BusError::TxQueueFull(id));
        }
        self.tx.push(Pending {
            frame: *frame,
            key: arbitration_key(frame),
            queued_ns: now_ns,
        });
        Ok(())
    }

    fn state(&self) -> ErrorState {
        if self.bus_off_since_ns.is_some() {
            ErrorState::BusOff
        } else if self.tec > 127 || self.rec > 127 {
            ErrorState::ErrorPassive
        } else {
            ErrorState::ErrorActive
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct InFlight {
    node: usize,
    frame: CanFrame,
    end_ns: u64,
    /// The attempt fails (injected transmit error) and ends with an error frame.
    fails: bool,
}

/// The in-process CAN bus. See the module documentation.
#[derive(Debug)]
#[cfg_attr(test, derive(Clone))]
pub struct VirtualBus {
    config: BusConfig,
    nodes: Vec<Node>,
    now_ns: u64,
    idle_at_ns: u64,
    in_flight: Option<InFlight>,
    window_start_ns: u64,
    busy_this_window_ns: u64,
    busy_next_window_ns: u64,
    load_pct: f64,
    load_max_pct: f64,
    frames_on_bus: u64,
    /// The nodes that are bus-off now (bit `i`: node `i` has `bus_off_since_ns`), so that
    /// `advance` skips the recovery scan while none is and `finish` leaves them out by a mask.
    bus_off_mask: u64,
    /// The nodes whose REC is not 0: a reception lowers only those (on the minibus network every
    /// REC is 0 but after injected errors, so `finish` usually has no REC to touch).
    rec_nonzero_mask: u64,
    /// For each standard identifier, the nodes whose acceptance filter takes it (a node without
    /// a filter takes every one): `finish` copies a frame only into those queues instead of
    /// testing every node's filter. Kept by `attach` and `set_rx_filter`.
    standard_receivers: Box<[u64; STANDARD_IDS]>,
    /// Frames in all transmit queues together (so that arbitration with nothing pending, at the
    /// end of every `advance`, is one test, and the scan stops after the last pending frame).
    tx_pending_total: usize,
    /// Frames copied into receive queues since the bus was made (see
    /// [`frames_delivered`](VirtualBus::frames_delivered)).
    frames_delivered: u64,
    bits_memo: BitsMemo,
}

/// Arbitration priority of a frame: lower wins. Built from the arbitration field as it goes
/// on the wire, so comparing keys is comparing bit by bit (dominant 0 wins).
pub fn arbitration_key(frame: &CanFrame) -> u64 {
    let rtr = u64::from(frame.rtr);
    if frame.extended {
        let id = u64::from(frame.id & EXTENDED_ID_MAX);
        // base(11) SRR=1 IDE=1 ext(18) RTR
        ((id >> 18) << 21) | (1 << 20) | (1 << 19) | ((id & 0x3FFFF) << 1) | rtr
    } else {
        // base(11) RTR IDE=0; the rest is never compared against a differing field.
        (u64::from(frame.id & STANDARD_ID_MAX) << 21) | (rtr << 20)
    }
}

/// Why `frame` cannot go on a classic CAN bus, if it cannot.
#[inline]
fn check_queueable(frame: &CanFrame) -> Result<(), BusError> {
    if frame.error {
        return Err(BusError::InvalidFrame("error frames are not queued"));
    }
    if frame.len > 8 {
        return Err(BusError::InvalidFrame("DLC above 8"));
    }
    if (!frame.extended && frame.id > STANDARD_ID_MAX) || frame.id > EXTENDED_ID_MAX {
        return Err(BusError::InvalidFrame("identifier out of range"));
    }
    Ok(())
}

/// ISO 11898-1: a successful reception lowers REC by 1, or from above 127 to 127. Without a
/// branch: 128 and above become 128, then all fall by 1 (0 stays 0).
fn rec_after_reception(rec: u16) -> u16 {
    rec.min(128).saturating_sub(1)
}

impl VirtualBus {
    /// A bus with all queues allocated; bus time starts at 0 ns.
    pub fn new(config: BusConfig) -> Self {
        assert!(config.bitrate_bps > 0, "bitrate_bps must be positive");
        VirtualBus {
            nodes: Vec::with_capacity(config.max_nodes),
            config,
            now_ns: 0,
            idle_at_ns: 0,
            in_flight: None,
            window_start_ns: 0,
            busy_this_window_ns: 0,
            busy_next_window_ns: 0,
            load_pct: 0.0,
            load_max_pct: 0.0,
            frames_on_bus: 0,
            bus_off_mask: 0,
            rec_nonzero_mask: 0,
            standard_receivers: Box::new([0; STANDARD_IDS]),
            tx_pending_total: 0,
            frames_delivered: 0,
            bits_memo: BitsMemo::new(),
        }
    }

    /// The bus's configuration.
    pub fn config(&self) -> &BusConfig {
        &self.config
    }

    /// Attaches a node (set-up only: allocates its queues).
    pub fn attach(&mut self, name: &str) -> Result<NodeId, BusError> {
        if self.nodes.iter().any(|n| n.name == name) {
            return Err(BusError::DuplicateNode);
        }
        // The error names the limit in force, not a `max_nodes` above what the bus can take.
        let limit = self.config.max_nodes.min(NODES_LIMIT);
        if self.nodes.len() >= limit {
            return Err(BusError::TooManyNodes { max_nodes: limit });
        }
        self.nodes.push(Node {
            name: name.to_string(),
            tx: Vec::with_capacity(self.config.tx_capacity),
            rx: VecDeque::with_capacity(self.config.rx_capacity),
            rx_filter: None,
            tec: 0,
            rec: 0,
            bus_off_since_ns: None,
            recovery_requested: false,
            auto_recovery: self.config.auto_bus_off_recovery,
            inject_errors: 0,
            stats: NodeStats::default(),
        });
        let index = self.nodes.len() - 1;
        // No filter yet: the node receives every identifier.
        for receivers in self.standard_receivers.iter_mut() {
            *receivers |= 1 << index;
        }
        let id = NodeId(index as u8);
        tracing::debug!(node = name, ?id, "node attached to the virtual bus");
        Ok(id)
    }

    /// The node of that name, if attached.
    pub fn node(&self, name: &str) -> Option<NodeId> {
        self.nodes
            .iter()
            .position(|n| n.name == name)
            .map(|i| NodeId(i as u8))
    }

    /// Name of a node.
    pub fn node_name(&self, node: NodeId) -> Result<&str, BusError> {
        Ok(&self.get(node)?.name)
    }

    fn get(&self, node: NodeId) -> Result<&Node, BusError> {
        self.nodes
            .get(usize::from(node.0))
            .ok_or(BusError::UnknownNode(node))
    }

    fn get_mut(&mut self, node: NodeId) -> Result<&mut Node, BusError> {
        self.nodes
            .get_mut(usize::from(node.0))
            .ok_or(BusError::UnknownNode(node))
    }

    /// Bus time in ns (the last `advance` target).
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// Duration of one bit in ns (fractional: 2000.0 at 500 kbit/s).
    pub fn bit_time_ns(&self) -> f64 {
        1e9 / f64::from(self.config.bitrate_bps)
    }

    fn bits_to_ns(&self, bits: u64) -> u64 {
        // Exact for bit rates that divide 1e9 (125k, 250k, 500k, 1M); rounded otherwise.
        (bits * 1_000_000_000).div_ceil(u64::from(self.config.bitrate_bps))
    }

    /// Queues `frame` for transmission by `node` at the present bus time. Allocation free.
    #[inline]
    pub fn queue(&mut self, node: NodeId, frame: &CanFrame) -> Result<(), BusError> {
        check_queueable(frame)?;
        let now_ns = self.now_ns;
        let capacity = self.config.tx_capacity;
        self.get_mut(node)?.push_tx(node, frame, now_ns, capacity)?;
        self.tx_pending_total += 1;
        Ok(())
    }

    /// Queues `frames` for transmission by `node`, in order, as [`queue`](Self::queue) of each
    /// one would (the same frames queued, the same refusals counted in the node's stats), and
    /// returns how many were refused. The node is looked up once, not once a frame: the CAN
    /// loop queues an outbox at a time (about a million frames a NEDC). Allocation free.
    #[inline]
    pub fn queue_frames(&mut self, node: NodeId, frames: &[CanFrame]) -> u64 {
        let now_ns = self.now_ns;
        let capacity = self.config.tx_capacity;
        let Some(n) = self.nodes.get_mut(usize::from(node.0)) else {
            // `queue` refuses each one (`UnknownNode`, or the frame's own fault first).
            return frames.len() as u64;
        };
        let mut queued = 0;
        for frame in frames {
            if check_queueable(frame)
                .and_then(|()| n.push_tx(node, frame, now_ns, capacity))
                .is_ok()
            {
                queued += 1;
            }
        }
        self.tx_pending_total += queued;
        (frames.len() - queued) as u64
    }

    /// Takes the oldest received frame of `node`. Allocation free.
    pub fn receive(&mut self, node: NodeId) -> Result<Option<TimestampedFrame>, BusError> {
        Ok(self.get_mut(node)?.rx.pop_front())
    }

    /// Hands every frame in the receive queue of `node` to `take`, oldest first, and empties the
    /// queue: the same frames in the same order as calling [`receive`](Self::receive) until it
    /// returns `None`, without a call, a node look-up and a `Result` per frame (the CAN loop
    /// moves about a million frames a NEDC this way). Allocation free. Inlined: the CAN loop
    /// calls it for six queues after every tick with a delivery, most of them empty, and the
    /// call cost more than the empty test.
    #[inline]
    pub fn drain_rx(
        &mut self,
        node: NodeId,
        mut take: impl FnMut(&TimestampedFrame),
    ) -> Result<(), BusError> {
        let rx = &mut self.get_mut(node)?.rx;
        // Most calls find the queue empty (a node receives a few frames per 10 ms and is
        // drained every 1 ms tick): no slices and no clear then.
        if rx.is_empty() {
            return Ok(());
        }
        let (older, newer) = rx.as_slices();
        older.iter().chain(newer).for_each(&mut take);
        rx.clear();
        Ok(())
    }

    /// Frames waiting in the receive queue of `node`.
    pub fn rx_pending(&self, node: NodeId) -> Result<usize, BusError> {
        Ok(self.get(node)?.rx.len())
    }

    /// Frames waiting in the transmit queue of `node`.
    pub fn tx_pending(&self, node: NodeId) -> Result<usize, BusError> {
        Ok(self.get(node)?.tx.len())
    }

    /// Drops the frames waiting in `node`'s transmit queue, as a CAN controller that loses its
    /// power does (a frame already on the wire completes). Counted as aborted. Returns how many.
    /// Allocation free.
    pub fn drop_tx(&mut self, node: NodeId) -> Result<usize, BusError> {
        let n = self.get_mut(node)?;
        let dropped = n.tx.len();
        n.stats.tx_aborted += dropped as u64;
        n.tx.clear();
        self.tx_pending_total -= dropped;
        Ok(dropped)
    }

    /// Gives `node` an acceptance filter (set-up only: allocates): from now on only frames whose
    /// identifier is one of `ids` (identifier, extended) go into its receive queue and count in
    /// its `rx_frames`. Other frames still count for its receive error counter, as on a CAN
    /// controller whose acceptance filter sits after the protocol layer. A node without a filter
    /// receives every frame. The CAN loop filters its emulated nodes by the messages they read,
    /// so that a frame is not copied into queues that would discard it.
    pub fn set_rx_filter(
        &mut self,
        node: NodeId,
        ids: impl IntoIterator<Item = (u32, bool)>,
    ) -> Result<(), BusError> {
        let mut filter = Box::new(RxFilter {
            standard: [0; (STANDARD_ID_MAX as usize + 1) / 64],
            extended: Vec::new(),
        });
        for (id, extended) in ids {
            if extended {
                if id > EXTENDED_ID_MAX {
                    return Err(BusError::InvalidFrame("identifier out of range"));
                }
                filter.extended.push(id);
            } else {
                if id > STANDARD_ID_MAX {
                    return Err(BusError::InvalidFrame("identifier out of range"));
                }
                filter.standard[id as usize / 64] |= 1 << (id % 64);
            }
        }
        let index = usize::from(node.0);
        let bit = 1u64 << index;
        self.get_mut(node)?;
        for (id, receivers) in self.standard_receivers.iter_mut().enumerate() {
            let accepts = filter.standard[id / 64] & (1 << (id % 64)) != 0;
            *receivers = if accepts {
                *receivers | bit
            } else {
                *receivers & !bit
            };
        }
        self.nodes[index].rx_filter = Some(filter);
        Ok(())
    }

    /// Makes the next `count` transmission attempts of `node` fail with a transmit error
    /// (TEC + 8 each, the frame is retransmitted, receivers' REC + 1). For fault injection.
    pub fn inject_tx_errors(&mut self, node: NodeId, count: u32) -> Result<(), BusError> {
        let n = self.get_mut(node)?;
        n.inject_errors = n.inject_errors.saturating_add(count);
        Ok(())
    }

    /// Transmit error counter of `node`.
    pub fn tec(&self, node: NodeId) -> Result<u16, BusError> {
        Ok(self.get(node)?.tec)
    }

    /// Receive error counter of `node`.
    pub fn rec(&self, node: NodeId) -> Result<u16, BusError> {
        Ok(self.get(node)?.rec)
    }

    /// Fault confinement state of `node`.
    pub fn error_state(&self, node: NodeId) -> Result<ErrorState, BusError> {
        Ok(self.get(node)?.state())
    }

    /// Counters of `node`.
    pub fn stats(&self, node: NodeId) -> Result<NodeStats, BusError> {
        Ok(self.get(node)?.stats)
    }

    /// Asks a bus-off node to recover (needed when `auto_bus_off_recovery` is off): it rejoins
    /// 128 x 11 bit times after this call or after going bus-off, whichever is later.
    pub fn request_recovery(&mut self, node: NodeId) -> Result<(), BusError> {
        let now_ns = self.now_ns;
        let n = self.get_mut(node)?;
        if let Some(since) = n.bus_off_since_ns.as_mut() {
            if !n.recovery_requested {
                *since = (*since).max(now_ns);
                n.recovery_requested = true;
            }
        }
        Ok(())
    }

    /// Whether `node` recovers from bus-off by itself (128 x 11 recessive bits after going
    /// bus-off) instead of waiting for [`request_recovery`](Self::request_recovery); the default
    /// is the bus's `auto_bus_off_recovery`. Turning it off while the node is bus-off cancels a
    /// pending automatic recovery. For fault injection (a controller without automatic
    /// recovery). Allocation free.
    pub fn set_auto_recovery(&mut self, node: NodeId, auto: bool) -> Result<(), BusError> {
        let n = self.get_mut(node)?;
        n.auto_recovery = auto;
        if n.bus_off_since_ns.is_some() && !auto {
            n.recovery_requested = false;
        }
        Ok(())
    }

    /// Bus load of the last whole second of bus time, in percent.
    pub fn load_pct(&self) -> f64 {
        self.load_pct
    }

    /// Highest [`load_pct`](Self::load_pct) so far.
    pub fn load_max_pct(&self) -> f64 {
        self.load_max_pct
    }

    /// Frames copied into the nodes' receive queues so far, all nodes together (the sum of
    /// their `rx_frames`). Only [`advance`](Self::advance) adds frames to a receive queue, so
    /// while this count stands still, a queue that was emptied is still empty: the CAN loop
    /// skips draining its nodes on a tick in which no frame was delivered.
    pub fn frames_delivered(&self) -> u64 {
        self.frames_delivered
    }

    /// Frames that completed on the bus (successful transmissions).
    pub fn frames_on_bus(&self) -> u64 {
        self.frames_on_bus
    }

    /// Moves bus time to `t_ns`: runs arbitration and transmissions up to then and delivers
    /// every frame whose transmission ended at or before `t_ns`. Allocation free.
    /// A `t_ns` in the past is ignored.
    ///
    /// Inlined for its first test: with no frame on the bus or queued and no node bus-off (about
    /// half the CAN loop's ticks), the loop of [`advance_traffic`](Self::advance_traffic) would
    /// only find nothing to arbitrate, so only the load windows and the time move.
    #[inline]
    pub fn advance(&mut self, t_ns: u64) {
        if self.in_flight.is_none()
            && self.tx_pending_total == 0
            && self.bus_off_mask == 0
            && t_ns >= self.now_ns
        {
            self.roll_windows(t_ns);
            self.now_ns = t_ns;
        } else {
            self.advance_traffic(t_ns);
        }
    }

    /// [`advance`](Self::advance) with frames on the bus or queued, or a node bus-off.
    fn advance_traffic(&mut self, t_ns: u64) {
        if t_ns < self.now_ns {
            return;
        }
        // The frame in flight is kept in a local for the loop and stored back after it (nothing
        // the loop calls reads `self.in_flight`). Read back from the field, the 40-byte value
        // the previous turn had just written (several frames start and end within one advance)
        // was loaded before its stores had reached the cache, a store-forwarding stall: 17 % of
        // this function's samples on the one load, in `perf record` of the lockstep NEDC.
        let mut in_flight = self.in_flight.take();
        loop {
            self.recover_nodes(self.idle_at_ns.max(self.now_ns).min(t_ns));
            if let Some(f) = in_flight {
                if f.end_ns > t_ns {
                    break;
                }
                in_flight = None;
                self.idle_at_ns = f.end_ns;
                self.finish(f);
                continue;
            }
            let Some((node, index, start_ns)) = self.arbitrate() else {
                break;
            };
            if start_ns > t_ns {
                break;
            }
            let pending = self.nodes[node].tx[index];
            let fails = self.nodes[node].inject_errors > 0;
            let frame_bits = self.bits_memo.frame_bits(&pending.frame);
            let bits = if fails {
                // The error is signalled at the latest in the ACK slot: the frame up to the
                // ACK delimiter, then an error frame and the interframe space.
                u64::from(frame_bits - (bits::TRAILER_BITS - 2)) + ERROR_FRAME_BITS + 3
            } else {
                u64::from(frame_bits)
            };
            if !fails {
                self.nodes[node].tx.remove(index);
                self.tx_pending_total -= 1;
            }
            let end_ns = start_ns + self.bits_to_ns(bits);
            self.account_busy(start_ns, end_ns);
            in_flight = Some(InFlight {
                node,
                frame: pending.frame,
                end_ns,
                fails,
            });
        }
        self.in_flight = in_flight;
        self.recover_nodes(t_ns);
        self.roll_windows(t_ns);
        self.now_ns = t_ns;
    }

    /// The winning pending frame: (node, index in its queue, start time).
    ///
    /// Arbitration starts when the bus is idle and at least one frame is pending: at
    /// `max(idle_at_ns, earliest queued_ns)`, among the frames queued by then, lowest key first
    /// (the first found on a tie). One pass over the queues: if any frame was queued by the
    /// time the bus went idle, arbitration starts then among those; otherwise it starts at the
    /// earliest queueing time among the frames queued at that very time. The scan ends after
    /// the node that holds the last pending frame (the nodes after it have empty queues and
    /// could not change the result), and with no frame pending there is nothing to scan.
    fn arbitrate(&self) -> Option<(usize, usize, u64)> {
        let mut unseen = self.tx_pending_total;
        if unseen == 0 {
            return None;
        }
        let idle_ns = self.idle_at_ns;
        // Lowest key among the frames queued by `idle_ns`.
        let mut waiting: Option<(u64, usize, usize)> = None;
        // The earliest queueing time, and the lowest key among the frames queued then.
        let mut earliest_ns = u64::MAX;
        let mut first: Option<(u64, usize, usize)> = None;
        for (ni, n) in self.nodes.iter().enumerate() {
            if unseen == 0 {
                break;
            }
            unseen -= n.tx.len();
            if n.bus_off_since_ns.is_some() {
                continue;
            }
            for (pi, p) in n.tx.iter().enumerate() {
                if p.queued_ns <= idle_ns && waiting.is_none_or(|(k, _, _)| p.key < k) {
                    waiting = Some((p.key, ni, pi));
                }
                if p.queued_ns < earliest_ns {
                    earliest_ns = p.queued_ns;
                    first = Some((p.key, ni, pi));
                } else if p.queued_ns == earliest_ns && first.is_none_or(|(k, _, _)| p.key < k) {
                    first = Some((p.key, ni, pi));
                }
            }
        }
        match (waiting, first) {
            (Some((_, ni, pi)), _) => Some((ni, pi, idle_ns)),
            (None, Some((_, ni, pi))) => Some((ni, pi, earliest_ns)),
            (None, None) => None,
        }
    }

    /// The nodes whose acceptance filter takes `frame` (every node without a filter): from the
    /// per-identifier table for a standard frame, from the nodes' filters for an extended one.
    fn receivers(&self, frame: &CanFrame) -> u64 {
        if frame.extended {
            let mut receivers = 0;
            for (i, n) in self.nodes.iter().enumerate() {
                if n.rx_filter.as_ref().is_none_or(|r| r.accepts(frame)) {
                    receivers |= 1 << i;
                }
            }
            receivers
        } else {
            self.standard_receivers[(frame.id & STANDARD_ID_MAX) as usize]
        }
    }

    fn finish(&mut self, f: InFlight) {
        // Every node but the transmitter and the bus-off ones takes part in the frame.
        let others = !self.bus_off_mask & !(1u64 << f.node);
        if f.fails {
            let tx = &mut self.nodes[f.node];
            tx.inject_errors -= 1;
            tx.tec = tx.tec.saturating_add(8);
            tx.stats.tx_errors += 1;
            for (i, n) in self.nodes.iter_mut().enumerate() {
                if others & (1 << i) != 0 {
                    n.rec = n.rec.saturating_add(1);
                    self.rec_nonzero_mask |= 1 << i;
                }
            }
            let tx = &mut self.nodes[f.node];
            if tx.tec > 255 {
                tx.bus_off_since_ns = Some(f.end_ns);
                self.bus_off_mask |= 1 << f.node;
                tx.recovery_requested = tx.auto_recovery;
                tx.stats.bus_off_count += 1;
                tx.stats.tx_aborted += tx.tx.len() as u64;
                self.tx_pending_total -= tx.tx.len();
                tx.tx.clear();
                // The first time and every 100th at warn: an injected fault can send a node
                // bus-off hundreds of times a run (the count is in the node's statistics).
                let times = tx.stats.bus_off_count;
                if times == 1 || times.is_multiple_of(100) {
                    tracing::warn!(node = %tx.name, t_ns = f.end_ns, times, "node went bus-off");
                } else {
                    tracing::debug!(node = %tx.name, t_ns = f.end_ns, times, "node went bus-off");
                }
            }
            return;
        }
        self.frames_on_bus += 1;
        let tx = &mut self.nodes[f.node];
        tx.tec = tx.tec.saturating_sub(1);
        tx.stats.tx_frames += 1;
        // A reception lowers the REC of every node taking part; one at 0 stays at 0.
        let mut lower = self.rec_nonzero_mask & others;
        while lower != 0 {
            let i = lower.trailing_zeros() as usize;
            lower &= lower - 1;
            let n = &mut self.nodes[i];
            n.rec = rec_after_reception(n.rec);
            if n.rec == 0 {
                self.rec_nonzero_mask &= !(1 << i);
            }
        }
        // The frame goes into the queues of the nodes taking part whose filter takes it.
        let rx_capacity = self.config.rx_capacity;
        let mut deliver = self.receivers(&f.frame) & others;
        while deliver != 0 {
            let i = deliver.trailing_zeros() as usize;
            deliver &= deliver - 1;
            let n = &mut self.nodes[i];
            if n.rx.len() >= rx_capacity {
                n.stats.rx_overflow += 1;
            } else {
                n.rx.push_back(TimestampedFrame {
                    t_ns: f.end_ns,
                    frame: f.frame,
                });
                n.stats.rx_frames += 1;
                self.frames_delivered += 1;
            }
        }
    }

    /// Rejoins the bus-off nodes whose recovery time has come by `t_ns`. Called at every step of
    /// `advance`: nothing to do (no scan, no division) unless a node is bus-off, and that test is
    /// inlined into `advance` so that the common case costs no call either (it was 89 M of the
    /// lockstep NEDC's instructions as a call).
    #[inline]
    fn recover_nodes(&mut self, t_ns: u64) {
        if self.bus_off_mask != 0 {
            self.recover_bus_off_nodes(t_ns);
        }
    }

    #[inline(never)]
    fn recover_bus_off_nodes(&mut self, t_ns: u64) {
        let recovery_ns = self.bits_to_ns(BUS_OFF_RECOVERY_BITS);
        for (i, n) in self.nodes.iter_mut().enumerate() {
            if let Some(since) = n.bus_off_since_ns {
                if n.recovery_requested && t_ns >= since + recovery_ns {
                    n.bus_off_since_ns = None;
                    self.bus_off_mask &= !(1 << i);
                    n.recovery_requested = false;
                    n.tec = 0;
                    n.rec = 0;
                    self.rec_nonzero_mask &= !(1 << i);
                    if n.stats.bus_off_count == 1 {
                        tracing::info!(node = %n.name, t_ns, "node recovered from bus-off");
                    } else {
                        tracing::debug!(node = %n.name, t_ns, "node recovered from bus-off");
                    }
                }
            }
        }
    }

    /// Adds a busy interval (shorter than a window) to the load windows.
    fn account_busy(&mut self, start_ns: u64, end_ns: u64) {
        self.roll_windows(start_ns);
        let window_end = self.window_start_ns + LOAD_WINDOW_NS;
        if end_ns <= window_end {
            self.busy_this_window_ns += end_ns - start_ns;
        } else {
            self.busy_this_window_ns += window_end - start_ns;
            self.busy_next_window_ns += end_ns - window_end;
        }
    }

    /// Closes every load window that ended at or before `t_ns`. The test is inlined, the
    /// closing is not: a window closes once a second of bus time, and `roll_windows` runs at every
    /// `advance` and every transmission.
    #[inline]
    fn roll_windows(&mut self, t_ns: u64) {
        if t_ns >= self.window_start_ns + LOAD_WINDOW_NS {
            self.close_windows(t_ns);
        }
    }

    #[inline(never)]
    fn close_windows(&mut self, t_ns: u64) {
        while t_ns >= self.window_start_ns + LOAD_WINDOW_NS {
            self.load_pct = self.busy_this_window_ns as f64 / LOAD_WINDOW_NS as f64 * 100.0;
            self.load_max_pct = self.load_max_pct.max(self.load_pct);
            self.busy_this_window_ns = self.busy_next_window_ns;
            self.busy_next_window_ns = 0;
            self.window_start_ns += LOAD_WINDOW_NS;
            if self.busy_this_window_ns == 0 && t_ns >= self.window_start_ns + 2 * LOAD_WINDOW_NS {
                // Idle for whole windows: jump instead of looping over each.
                let skip = (t_ns - self.window_start_ns) / LOAD_WINDOW_NS - 1;
                self.window_start_ns += skip * LOAD_WINDOW_NS;
                self.load_pct = 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_rt::test_rng::Xorshift64;

    #[test]
    fn a_bus_configured_for_more_nodes_than_it_takes_names_the_limit_in_force() {
        let mut bus = VirtualBus::new(BusConfig {
            max_nodes: 100,
            ..BusConfig::default()
        });
        for i in 0..NODES_LIMIT {
            bus.attach(&format!("N{i}")).unwrap();
        }
        let e = bus.attach("one_more").unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("bus full: at most {NODES_LIMIT} nodes")
        );
    }

    #[test]
    fn the_length_memo_gives_the_computed_length_of_every_frame() {
        // Repeats, changes in one bit of data, length, flags, and identifiers that share a slot.
        let mut memo = BitsMemo::new();
        let mut rng = Xorshift64::new(0x2545_F491_4F6C_DD1D);
        for k in 0..20_000u32 {
            let x = rng.next_u64();
            let extended = k % 5 == 0;
            let id = 0x100 + (x as u32 % 3) * 64 + if extended { 0x1000 } else { 0 };
            let mut frame = CanFrame::standard(0, &(x >> 8).to_le_bytes()[..(k % 9) as usize]);
            frame.id = id;
            frame.extended = extended;
            frame.rtr = k % 13 == 0;
            if k % 3 == 0 {
                frame.data[0] ^= 1;
            }
            assert_eq!(
                memo.frame_bits(&frame),
                bits::frame_bits(&frame),
                "{frame:?}"
            );
            assert_eq!(
                memo.frame_bits(&frame),
                bits::frame_bits(&frame),
                "{frame:?}"
            );
        }
    }

    /// `arbitrate` as it was before the pending-frame count: every node's queue scanned.
    fn arbitrate_reference(bus: &VirtualBus) -> Option<(usize, usize, u64)> {
        let idle_ns = bus.idle_at_ns;
        let mut waiting: Option<(u64, usize, usize)> = None;
        let mut earliest_ns = u64::MAX;
        let mut first: Option<(u64, usize, usize)> = None;
        for (ni, n) in bus.nodes.iter().enumerate() {
            if n.bus_off_since_ns.is_some() {
                continue;
            }
            for (pi, p) in n.tx.iter().enumerate() {
                if p.queued_ns <= idle_ns && waiting.is_none_or(|(k, _, _)| p.key < k) {
                    waiting = Some((p.key, ni, pi));
                }
                if p.queued_ns < earliest_ns {
                    earliest_ns = p.queued_ns;
                    first = Some((p.key, ni, pi));
                } else if p.queued_ns == earliest_ns && first.is_none_or(|(k, _, _)| p.key < k) {
                    first = Some((p.key, ni, pi));
                }
            }
        }
        match (waiting, first) {
            (Some((_, ni, pi)), _) => Some((ni, pi, idle_ns)),
            (None, Some((_, ni, pi))) => Some((ni, pi, earliest_ns)),
            (None, None) => None,
        }
    }

    #[test]
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
    fn arbitration_with_the_pending_count_picks_the_reference_frame_in_every_state() {
        // Six nodes queueing bursts of few identifiers (ties of key across nodes and within a
        // queue), full queues, injected errors up to bus-off, manual and automatic recovery,
        // advances short and long; after every operation the kept counts are the queues' and
        // arbitration picks what the full scan picks.
        let config = BusConfig {
            tx_capacity: 6,
            rx_capacity: 5,
            ..BusConfig::default()
        };
        let mut rng = Xorshift64::new(0x94D0_49BB_1331_11EB);
        for run in 0..40u64 {
            let mut bus = VirtualBus::new(config);
            let nodes: Vec<NodeId> = (0..6)
                .map(|i| bus.attach(&format!("N{i}")).unwrap())
                .collect();
            if run % 2 == 0 {
                bus.set_auto_recovery(nodes[1], false).unwrap();
            }
            let mut t_ns = 0u64;
            for _ in 0..3_000 {
                let x = rng.next_u64();
                let node = nodes[(x % 6) as usize];
                match (x >> 8) % 10 {
                    0..=4 => {
                        let id = [0x100, 0x101, 0x180, 0x7FF, 0x48D][((x >> 16) % 5) as usize];
                        let mut frame = CanFrame::standard(
                            id,
                            &(x >> 24).to_le_bytes()[..((x >> 20) % 9) as usize],
                        );
                        frame.extended = (x >> 30) % 7 == 0;
                        frame.rtr = (x >> 33) % 11 == 0;
                        let _ = bus.queue(node, &frame);
                    }
                    5 => {
                        let _ = bus.inject_tx_errors(node, ((x >> 16) % 40) as u32);
                    }
                    6 => {
                        let _ = bus.request_recovery(node);
                    }
                    _ => {
                        t_ns += (x >> 16) % 3_000_000;
                        bus.advance(t_ns);
                        for &n in &nodes {
                            if (x >> 40) % 3 != 0 {
                                let _ = bus.drain_rx(n, |_| {});
                            }
                        }
                    }
                }
                let queued: usize = bus.nodes.iter().map(|n| n.tx.len()).sum();
                let delivered: u64 = bus.nodes.iter().map(|n| n.stats.rx_frames).sum();
                assert_eq!(bus.tx_pending_total, queued);
                assert_eq!(bus.frames_delivered(), delivered);
                assert_eq!(bus.arbitrate(), arbitrate_reference(&bus));
                assert_masks_match_the_nodes(&bus);
            }
        }
    }

    /// `finish` as it was before the receiver masks: every node visited, its bus-off state,
    /// REC and acceptance filter tested one by one. Keeps the bus-off mask as the old count was
    /// kept, so that the bus stays consistent; the REC mask it does not keep.
    fn finish_reference(bus: &mut VirtualBus, f: InFlight) {
        if f.fails {
            let tx = &mut bus.nodes[f.node];
            tx.inject_errors -= 1;
            tx.tec = tx.tec.saturating_add(8);
            tx.stats.tx_errors += 1;
            for (i, n) in bus.nodes.iter_mut().enumerate() {
                if i != f.node && n.bus_off_since_ns.is_none() {
                    n.rec = n.rec.saturating_add(1);
                }
            }
            let tx = &mut bus.nodes[f.node];
            if tx.tec > 255 {
                bus.bus_off_mask |= 1 << f.node;
                tx.bus_off_since_ns = Some(f.end_ns);
                tx.recovery_requested = tx.auto_recovery;
                tx.stats.bus_off_count += 1;
                tx.stats.tx_aborted += tx.tx.len() as u64;
                bus.tx_pending_total -= tx.tx.len();
                tx.tx.clear();
            }
            return;
        }
        bus.frames_on_bus += 1;
        let tx = &mut bus.nodes[f.node];
        tx.tec = tx.tec.saturating_sub(1);
        tx.stats.tx_frames += 1;
        let rx_capacity = bus.config.rx_capacity;
        for (i, n) in bus.nodes.iter_mut().enumerate() {
            if i == f.node || n.bus_off_since_ns.is_some() {
                continue;
            }
            n.rec = rec_after_reception(n.rec);
            if n.rx_filter.as_ref().is_some_and(|r| !r.accepts(&f.frame)) {
                continue;
            }
            if n.rx.len() >= rx_capacity {
                n.stats.rx_overflow += 1;
            } else {
                n.rx.push_back(TimestampedFrame {
                    t_ns: f.end_ns,
                    frame: f.frame,
                });
                n.stats.rx_frames += 1;
                bus.frames_delivered += 1;
            }
        }
    }

    /// The masks the bus keeps beside its nodes, checked against the nodes.
    fn assert_masks_match_the_nodes(bus: &VirtualBus) {
        let mut bus_off = 0u64;
        let mut rec_nonzero = 0u64;
        for (i, n) in bus.nodes.iter().enumerate() {
            bus_off |= u64::from(n.bus_off_since_ns.is_some()) << i;
            rec_nonzero |= u64::from(n.rec != 0) << i;
        }
        assert_eq!(bus.bus_off_mask, bus_off);
        assert_eq!(bus.rec_nonzero_mask, rec_nonzero);
    }

    /// Everything `finish` may change, node by node.
    fn assert_same_after_finish(a: &VirtualBus, b: &VirtualBus) {
        assert_eq!(a.frames_on_bus, b.frames_on_bus);
        assert_eq!(a.frames_delivered, b.frames_delivered);
        assert_eq!(a.tx_pending_total, b.tx_pending_total);
        assert_eq!(a.bus_off_mask, b.bus_off_mask);
        for (x, y) in a.nodes.iter().zip(&b.nodes) {
            assert_eq!(
                (
                    x.tec,
                    x.rec,
                    x.stats,
                    x.bus_off_since_ns,
                    x.recovery_requested
                ),
                (
                    y.tec,
                    y.rec,
                    y.stats,
                    y.bus_off_since_ns,
                    y.recovery_requested
                ),
                "{}",
                x.name
            );
            assert_eq!(x.inject_errors, y.inject_errors);
            assert_eq!(x.tx.len(), y.tx.len());
            assert!(x.rx.iter().eq(y.rx.iter()), "{}", x.name);
        }
    }

    #[test]
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
    fn finish_with_the_receiver_masks_delivers_and_counts_as_the_reference() {
        // Buses of 1 to 9 nodes (and one of 64), some filtered on a few standard and extended
        // identifiers, driven through random traffic, injected errors, bus-off and recovery
        // (non-zero RECs, bus-off receivers, full receive queues); at random points one frame
        // (standard or extended, on a node's filter or not, failing or not) is finished by
        // `finish` and, on a copy of the bus, by the reference: the buses must be the same.
        let config = BusConfig {
            tx_capacity: 6,
            rx_capacity: 5,
            max_nodes: NODES_LIMIT,
            ..BusConfig::default()
        };
        let ids: [(u32, bool); 7] = [
            (0x100, false),
            (0x101, false),
            (0x7FF, false),
            (0x000, false),
            (0x101, true),
            (0x1234_5678, true),
            (0x1FFF_FFFF, true),
        ];
        let mut rng = Xorshift64::new(0x2F7A_61C3_9B0D_4E85);
        for run in 0..60u64 {
            let mut bus = VirtualBus::new(config);
            let count = if run == 0 {
                NODES_LIMIT
            } else {
                1 + (run % 9) as usize
            };
            let nodes: Vec<NodeId> = (0..count)
                .map(|i| bus.attach(&format!("N{i}")).unwrap())
                .collect();
            for &n in &nodes {
                let x = rng.next_u64();
                if x % 3 != 0 {
                    let accepted = ids
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| (x >> (8 + k)) & 1 == 1);
                    bus.set_rx_filter(n, accepted.map(|(_, &id)| id)).unwrap();
                }
            }
            for (id, &receivers) in bus.standard_receivers.iter().enumerate() {
                let frame = CanFrame::standard(id as u32, &[]);
                let reference = bus.nodes.iter().enumerate().fold(0u64, |m, (i, n)| {
                    m | u64::from(n.rx_filter.as_ref().is_none_or(|r| r.accepts(&frame))) << i
                });
                assert_eq!(receivers, reference, "identifier {id:#x}");
            }
            let mut t_ns = 0u64;
            for _ in 0..1_500 {
                let x = rng.next_u64();
                let node = nodes[(x % count as u64) as usize];
                let (id, extended) = ids[((x >> 16) % ids.len() as u64) as usize];
                let frame = CanFrame {
                    id,
                    extended,
                    rtr: (x >> 33) % 11 == 0,
                    ..CanFrame::standard(0, &(x >> 24).to_le_bytes()[..((x >> 20) % 9) as usize])
                };
                match (x >> 8) % 12 {
                    0..=3 => {
                        let _ = bus.queue(node, &frame);
                    }
                    4 => {
                        let _ = bus.inject_tx_errors(node, ((x >> 40) % 40) as u32);
                    }
                    5 => {
                        let _ = bus.request_recovery(node);
                    }
                    6..=8 => {
                        t_ns += (x >> 40) % 3_000_000;
                        bus.advance(t_ns);
                        for &n in &nodes {
                            if (x >> 50) % 3 != 0 {
                                let _ = bus.drain_rx(n, |_| {});
                            }
                        }
                    }
                    _ => {
                        let fails = (x >> 45) % 3 == 0;
                        if fails {
                            bus.inject_tx_errors(node, 1).unwrap();
                        }
                        let f = InFlight {
                            node: usize::from(node.0),
                            frame,
                            end_ns: bus.now_ns,
                            fails,
                        };
                        let mut reference = bus.clone();
                        bus.finish(f);
                        finish_reference(&mut reference, f);
                        assert_same_after_finish(&bus, &reference);
                    }
                }
                assert_masks_match_the_nodes(&bus);
            }
        }
    }

    /// The whole state of a bus that `advance` may change, for comparing two buses.
    fn advance_state(bus: &VirtualBus) -> impl PartialEq + std::fmt::Debug {
        let nodes: Vec<_> = bus
            .nodes
            .iter()
            .map(|n| {
                let pending: Vec<_> = n.tx.iter().map(|p| (p.frame, p.key, p.queued_ns)).collect();
                let received: Vec<_> = n.rx.iter().copied().collect();
                let errors = (n.tec, n.rec, n.bus_off_since_ns, n.recovery_requested);
                (pending, received, errors, n.inject_errors, n.stats)
            })
            .collect();
        let in_flight = bus.in_flight.map(|f| (f.node, f.frame, f.end_ns, f.fails));
        let times = (bus.now_ns, bus.idle_at_ns, bus.window_start_ns);
        let busy = (bus.busy_this_window_ns, bus.busy_next_window_ns);
        let load = (bus.load_pct.to_bits(), bus.load_max_pct.to_bits());
        let counts = (
            bus.frames_on_bus,
            bus.frames_delivered,
            bus.tx_pending_total,
        );
        let masks = (bus.bus_off_mask, bus.rec_nonzero_mask);
        (nodes, in_flight, times, busy, load, counts, masks)
    }

    #[test]
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
    fn advance_with_its_idle_test_is_the_full_advance() {
        // Random traffic with idle stretches (whole load windows), bursts, injected errors,
        // bus-off with and without automatic recovery, and targets in the past: `advance` (with
        // its idle fast path) and `advance_traffic` on a copy leave the same bus.
        let config = BusConfig {
            tx_capacity: 6,
            rx_capacity: 5,
            ..BusConfig::default()
        };
        let mut rng = Xorshift64::new(0x9FB2_1C65_1E98_DF25);
        for run in 0..30u64 {
            let mut bus = VirtualBus::new(config);
            let nodes: Vec<NodeId> = (0..4)
                .map(|i| bus.attach(&format!("N{i}")).unwrap())
                .collect();
            if run % 2 == 0 {
                bus.set_auto_recovery(nodes[2], false).unwrap();
            }
            let mut t_ns = 0u64;
            for _ in 0..2_000 {
                let x = rng.next_u64();
                let node = nodes[(x % 4) as usize];
                match (x >> 8) % 10 {
                    0..=2 => {
                        let id = [0x100, 0x101, 0x7FF][((x >> 16) % 3) as usize];
                        let _ = bus.queue(node, &CanFrame::standard(id, &(x >> 24).to_le_bytes()));
                    }
                    3 => {
                        let _ = bus.inject_tx_errors(node, ((x >> 16) % 40) as u32);
                    }
                    4 => {
                        let _ = bus.request_recovery(node);
                    }
                    _ => {
                        let step_ns = match (x >> 16) % 4 {
                            0 => (x >> 20) % 4_000_000_000,
                            _ => (x >> 20) % 1_500_000,
                        };
                        // Now and then a target in the past.
                        let target_ns = if (x >> 60) % 8 == 0 {
                            t_ns.saturating_sub(step_ns)
                        } else {
                            t_ns += step_ns;
                            t_ns
                        };
                        let mut reference = bus.clone();
                        bus.advance(target_ns);
                        reference.advance_traffic(target_ns);
                        assert_eq!(advance_state(&bus), advance_state(&reference));
                        for &n in &nodes {
                            let _ = bus.drain_rx(n, |_| {});
                        }
                    }
                }
            }
        }
    }

    #[test]
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
    fn queue_frames_queues_and_refuses_as_queue_of_each_frame() {
        // Random batches (valid frames, error frames, DLCs above 8, identifiers out of range)
        // for attached and unknown nodes, into queues that fill up, from nodes that go bus-off:
        // `queue_frames` on the bus and `queue` frame by frame on a copy leave the same queues
        // and counts, and the refusals are the `queue` errors.
        let config = BusConfig {
            tx_capacity: 7,
            rx_capacity: 5,
            ..BusConfig::default()
        };
        let mut rng = Xorshift64::new(0x5851_F42D_4C95_7F2D);
        for _ in 0..30 {
            let mut bus = VirtualBus::new(config);
            let nodes: Vec<NodeId> = (0..4)
                .map(|i| bus.attach(&format!("N{i}")).unwrap())
                .collect();
            let mut t_ns = 0u64;
            for _ in 0..400 {
                let x = rng.next_u64();
                let node = if x % 13 == 0 {
                    NodeId(9)
                } else {
                    nodes[(x % 4) as usize]
                };
                let frames: Vec<CanFrame> = (0..(x >> 4) % 6)
                    .map(|_| {
                        let y = rng.next_u64();
                        CanFrame {
                            id: [0x100, 0x7FF, 0x800, 0x1FFF_FFFF, 0x2000_0000][(y % 5) as usize],
                            extended: (y >> 3) % 3 == 0,
                            rtr: (y >> 5) % 7 == 0,
                            error: (y >> 8) % 17 == 0,
                            len: ((y >> 12) % 11) as u8,
                            data: (y >> 16).to_le_bytes(),
                        }
                    })
                    .collect();
                let mut reference = bus.clone();
                let refused = bus.queue_frames(node, &frames);
                let reference_refused = frames
                    .iter()
                    .filter(|f| reference.queue(node, f).is_err())
                    .count();
                assert_eq!(refused, reference_refused as u64);
                assert_eq!(bus.tx_pending_total, reference.tx_pending_total);
                for (a, b) in bus.nodes.iter().zip(&reference.nodes) {
                    assert_eq!(a.stats, b.stats);
                    let fields = |p: &Pending| (p.frame, p.key, p.queued_ns);
                    assert!(a.tx.iter().map(fields).eq(b.tx.iter().map(fields)));
                }
                match (x >> 40) % 4 {
                    0 => {
                        let _ = bus.inject_tx_errors(node, ((x >> 44) % 40) as u32);
                    }
                    1 => {
                        t_ns += (x >> 44) % 3_000_000;
                        bus.advance(t_ns);
                    }
                    _ => {}
                }
            }
        }
    }

    #[test]
    fn a_reception_lowers_rec_as_the_branchy_rule_does_for_every_count() {
        for rec in 0..=u16::MAX {
            let reference = if rec > 127 {
                127
            } else {
                rec.saturating_sub(1)
            };
            assert_eq!(rec_after_reception(rec), reference, "{rec}");
        }
    }

    #[test]
    fn an_rx_filter_keeps_other_identifiers_out_of_the_queue_but_not_out_of_rec() {
        let mut bus = VirtualBus::new(BusConfig::default());
        let tx = bus.attach("TX").unwrap();
        let all = bus.attach("ALL").unwrap();
        let some = bus.attach("SOME").unwrap();
        bus.set_rx_filter(some, [(0x101, false), (0x1234_5678, true)])
            .unwrap();
        let ext = CanFrame {
            id: 0x1234_5678,
            extended: true,
            ..CanFrame::standard(0, &[1])
        };
        let frames = [
            CanFrame::standard(0x100, &[1]),
            CanFrame::standard(0x101, &[2]),
            // Same number as an accepted extended id, but standard: rejected.
            CanFrame::standard(0x678, &[3]),
            ext,
        ];
        for f in &frames {
            bus.queue(tx, f).unwrap();
        }
        bus.inject_tx_errors(tx, 1).unwrap();
        bus.advance(10_000_000);
        let ids = |bus: &mut VirtualBus, node| {
            let mut v = Vec::new();
            while let Some(f) = bus.receive(node).unwrap() {
                v.push(f.frame.id);
            }
            v
        };
        // In arbitration order: the extended frame's base identifier 0x48D beats 0x678.
        assert_eq!(ids(&mut bus, all), vec![0x100, 0x101, 0x1234_5678, 0x678]);
        assert_eq!(ids(&mut bus, some), vec![0x101, 0x1234_5678]);
        assert_eq!(bus.stats(some).unwrap().rx_frames, 2);
        // The failed attempt raised both receivers' REC, the four receptions lowered it again.
        assert_eq!(bus.rec(some).unwrap(), bus.rec(all).unwrap());
        assert!(bus.set_rx_filter(some, [(0x800, false)]).is_err());
    }
}
