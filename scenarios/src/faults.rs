//! Fault injection for the CAN loop: what a scenario's CAN-level `[[fault]]`s do to the frames
//! crossing the virtual bus between the nodes, and what its plant-side sensor faults make the
//! pack sensors read ([`SensorFaults`], used by both loops).
//!
//! Every fault is armed once, before the run ([`FaultEngine::new`]: resolves its DBC target,
//! preallocates its state); in the tick it only compares, copies and flips bits: no allocation.
//! Frames go through [`FaultEngine::on_tx`] between a node's outbox and the bus (so every
//! receiver sees the same faulty frame, as on a real bus); bus-level faults (`bus_off`,
//! `babble`), delayed frames and the end of a `reorder` window act in
//! [`FaultEngine::before_tx`], frames a `reorder` group releases in [`FaultEngine::after_tx`].
//! Faults apply in the order of the file; a frame held back (`delay`, `reorder`) or dropped
//! skips the faults listed after the one that took it.
//!
//! Every CAN fault kind is implemented (see [`implemented`]). A `port` target (real-time runs
//! with bench ports) acts on the frames the bench receives from that port, before the gateway
//! queues them on the bus ([`FaultEngine::on_port_rx`], after [`FaultEngine::bind_ports`]), for
//! the kinds in [`PORT_KINDS`]. Probabilistic decisions (`probability`, `delay` jitter, `corrupt` bit positions,
//! `counter` mode random) draw from one SplitMix64 stream seeded with the scenario's `seed`
//! (same seed, same frames).
//!
//! Every frame a fault touches (changed, dropped, delayed, duplicated, injected, reordered) and
//! every bus-off and recovery it causes is counted per fault and recorded in a preallocated
//! ring of [`Touched`] events, which the runner drains into `faults.log` next to `can.log`.

use io_adapters::bus::{bits, ErrorState, NodeId, VirtualBus};
use io_adapters::dbc::{
    checksum, decode_raw, encode, encode_raw, Network, Protection, SignalHandle,
};
use io_adapters::plant_node::SensorOverride;
use io_adapters::CanFrame;

use crate::can_loop::NODE_NAMES;
use crate::scenario::{Fault, FaultKind, FaultTarget, Sensor, Window};
use crate::tap::FaultSwitches;

/// The fault kinds that act on a bench port's incoming frames: the ones that change, drop or
/// repeat a frame in place. The others are refused on a port by the runner.
pub const PORT_KINDS: &[FaultKind] = &[
    FaultKind::Drop,
    FaultKind::Silence,
    FaultKind::Corrupt,
    FaultKind::Duplicate,
];

/// [`PORT_KINDS`] for messages: `` `drop`, `silence`, `corrupt`, `duplicate` ``.
pub fn port_kind_names() -> String {
    PORT_KINDS
        .iter()
        .map(|k| format!("`{}`", k.name()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The port that `want` names (`names[i]`: the names port `i` answers to), if any.
pub fn port_index(want: &str, names: &[Vec<String>]) -> Option<usize> {
    names.iter().position(|n| n.iter().any(|x| x == want))
}

/// The error for a port target `want` that none of the ports answers to, naming the ports there
/// are (`names[i]`: the names port `i` answers to).
pub fn unknown_port(want: &str, names: &[Vec<String>]) -> String {
    let there = names
        .iter()
        .map(|n| n.join(" or "))
        .collect::<Vec<_>>()
        .join(", ");
    if there.is_empty() {
        format!("port `{want}`: this run has no bench ports")
    } else {
        format!("port `{want}` is not a bench port of this run (ports: {there})")
    }
}

/// Frames a `delay` fault can hold at once (all delay faults together).
pub const DELAY_SLOTS: usize = 512;
/// Touched-frame events kept between two drains.
pub const TOUCHED_SLOTS: usize = 1024;
/// Frames a fault changed, delayed, duplicated, reordered or made up that the engine remembers
/// until the bus monitor sees them ([`FaultEngine::take_mark`]).
pub const MARK_SLOTS: usize = 2048;
/// How long, ns of bus time, a mark waits for its frame (one the bus refused or a bus-off node
/// never sent is forgotten then).
pub const MARK_TTL_NS: u64 = 1_000_000_000;
/// Transmit errors injected to take a node bus-off (TEC 8 per error: 32 x 8 = 256).
pub const BUS_OFF_ERRORS: u32 = 32;
/// `reorder` group size without `depth`.
pub const REORDER_DEPTH_DEFAULT: u32 = 2;

/// Whether the CAN loop implements fault `kind` (plant-side kinds are the runner's): every CAN
/// kind.
pub fn implemented(kind: FaultKind) -> bool {
    kind.is_can()
}

/// SplitMix64 (Steele, Lea, Flood 2014, "Fast splittable pseudorandom number generators").
#[derive(Clone, Copy, Debug)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum CounterMode {
    Freeze,
    Skip,
    Reverse,
    Random,
}

/// What one fault did to one frame (for `faults.log`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// Not sent.
    Dropped,
    /// Sent changed.
    Changed,
    /// Held back, to be sent later.
    Delayed,
    /// Sent with extra copies.
    Duplicated,
    /// Sent by the fault itself (babble).
    Injected,
    /// The node was taken bus-off.
    BusOff,
    /// Sent out of its order (reorder), logged when it goes on the bus.
    Reordered,
    /// The bench asked a node it kept bus-off to recover (`bus_off` with `recovery = false`,
    /// at the window's end).
    Recovery,
    /// Neither sent nor held: a `delay` found its line full ([`DELAY_SLOTS`] frames held).
    Lost,
}

impl Action {
    /// The word in `faults.log`.
    pub fn name(self) -> &'static str {
        match self {
            Action::Dropped => "dropped",
            Action::Changed => "changed",
            Action::Delayed => "delayed",
            Action::Duplicated => "duplicated",
            Action::Injected => "injected",
            Action::BusOff => "bus_off",
            Action::Reordered => "reordered",
            Action::Recovery => "recovery",
            Action::Lost => "lost",
        }
    }

    /// What follows `action=` in `faults.log`: the word, and why for a frame lost (nothing may
    /// be lost without saying so).
    pub fn log_text(self) -> &'static str {
        match self {
            Action::Lost => "lost reason=delay_line_full",
            other => other.name(),
        }
    }
}

/// One touched frame.
#[derive(Clone, Copy, Debug)]
pub struct Touched {
    /// Bus time, ns.
    pub t_ns: u64,
    /// Index of the fault in the scenario's `[[fault]]` list (CAN and plant faults together).
    pub fault: usize,
    /// What was done.
    pub action: Action,
    /// The frame as it went on the bus (or as it was before being dropped or delayed; an empty
    /// frame with identifier 0 for `bus_off` and `recovery`).
    pub frame: CanFrame,
}

/// A frame held by a `delay` fault.
#[derive(Clone, Copy, Debug)]
struct Held {
    due_ns: u64,
    /// Order of holding: frames due in the same tick go out in this order.
    seq: u64,
    node: usize,
    frame: CanFrame,
}

/// The payload bits of a protected message that a corruption may flip and still re-seal into
/// a different frame: bytes 0..6 without the rolling counter (re-sealing restores the counter
/// and rewrites the checksum byte).
pub(crate) fn resealable_bits(id: u32, pr: Protection) -> u64 {
    let mut base = [0u8; 8];
    pr.seal(id, &mut base, 0);
    let mut mask = 0u64;
    for bit in 0..checksum::COVERED_BYTES * 8 {
        let mut d = [0u8; 8];
        d[bit / 8] ^= 1 << (bit % 8);
        pr.seal(id, &mut d, 0);
        if d != base {
            mask |= 1 << bit;
        }
    }
    mask
}

/// Bits 0 .. 8 len of a payload.
fn payload_bits(len: u8) -> u64 {
    match u32::from(len.min(8)) * 8 {
        64 => u64::MAX,
        n => (1u64 << n) - 1,
    }
}

/// The index of the `n`-th (from 0) set bit of `mask` (which has more than `n` set bits).
fn nth_set_bit(mut mask: u64, n: u32) -> u32 {
    for _ in 0..n {
        mask &= mask - 1;
    }
    mask.trailing_zeros()
}

#[derive(Clone, Debug)]
struct Armed {
    /// Index in the scenario's fault list.
    index: usize,
    kind: FaultKind,
    from_ns: u64,
    to_ns: u64,
    /// Sending node (node targets, bus_off, babble, silence).
    node: Option<usize>,
    /// Message identifier (message and signal targets).
    id: Option<u32>,
    /// Bench port: its name in the scenario, and its index once bound ([`FaultEngine::bind_ports`]).
    port_name: Option<String>,
    port: Option<usize>,
    /// Switched by hand: held active or inactive whatever the window ([`FaultEngine::switch`]).
    forced: Option<bool>,
    protection: Option<Protection>,
    signal: Option<SignalHandle>,
    value: f64,
    probability: f64,
    /// Drop every n-th frame (0: not given).
    every: u32,
    counter_mode: CounterMode,
    frames_in_window: u32,
    held_counter: Option<u8>,
    frozen: Option<CanFrame>,
    count: u32,
    dlc: u8,
    delay_ns: u64,
    jitter_ns: f64,
    valid_checksum: bool,
    bits: u32,
    babble_id: u32,
    babble_period_ns: f64,
    babble_load_pct: Option<f64>,
    babble_credit: f64,
    bus_off_armed: bool,
    /// `bus_off` with ISO automatic recovery (true) or held bus-off to the window's end.
    recovery: bool,
    /// `recovery = false`: this fault took the node bus-off and has not released it yet.
    holding_bus_off: bool,
    /// `reorder`: group size and the frames held (sender, frame), oldest first.
    depth: usize,
    group: Vec<(usize, CanFrame)>,
    touched: u64,
    /// Frames this fault lost (a `delay` with its line full), counted in `touched` too.
    lost: u64,
}

impl Armed {
    fn open(&self, t_ns: u64) -> bool {
        self.forced
            .unwrap_or(t_ns >= self.from_ns && t_ns < self.to_ns)
    }

    fn targets(&self, from: Sender, frame: &CanFrame) -> bool {
        match from {
            Sender::Node(node) => match (self.id, self.node) {
                (Some(id), _) => frame.id == id && !frame.extended,
                (None, Some(n)) => n == node,
                (None, None) => false,
            },
            Sender::Port(p) => self.port == Some(p),
        }
    }
}

/// Who put a frame on the wire: an emulated node (index in [`NODE_NAMES`]) or a bench port
/// (index in the gateway's ports).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Sender {
    Node(usize),
    Port(usize),
}

/// The armed CAN faults of one run. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct FaultEngine {
    faults: Vec<Armed>,
    rng: SplitMix64,
    delayed: Vec<Held>,
    delay_seq: u64,
    /// Frames a completed `reorder` group sends after its last one, this tick (fault, sender,
    /// frame), in sending order.
    released: Vec<(usize, usize, CanFrame)>,
    /// Every protected message: identifier, protection, re-sealable bits (`corrupt` with
    /// `valid_checksum` on a node target).
    protected: Vec<(u32, Protection, u64)>,
    touched: Vec<Touched>,
    touched_lost: u64,
    frames_touched: u64,
    /// (queued at ns, frame) of every touched frame queued on the bus, oldest first.
    marks: Vec<(u64, CanFrame)>,
    marks_lost: u64,
    /// Frames a `corrupt` fault flipped fewer bits of than its `bits` (the frame had fewer).
    short_corruptions: u64,
}

fn s_to_ns(t_s: f64) -> u64 {
    (t_s * 1e9).round().max(0.0) as u64
}

fn node_index(name: &str) -> Option<usize> {
    NODE_NAMES.iter().position(|n| *n == name)
}

impl FaultEngine {
    /// Arms the CAN-level faults of `faults` (plant-side ones are skipped: the runner applies
    /// them). Set-up: allocates. Errors name a fault this engine cannot arm (a kind it does not
    /// implement, a port target, a target missing from the network).
    pub fn new(faults: &[Fault], net: &Network, seed: u64) -> Result<Self, String> {
        let mut armed = Vec::new();
        for (index, f) in faults.iter().enumerate() {
            if !f.kind.is_can() {
                continue;
            }
            if !implemented(f.kind) {
                return Err(format!("fault `{}` is not implemented", f.kind.name()));
            }
            let (mut node, mut id, mut protection, mut signal) = (None, None, None, None);
            let mut port_name = None;
            match &f.target {
                FaultTarget::Message(m) => {
                    let info = net.message(m).map_err(|e| e.to_string())?;
                    id = Some(info.handle.id);
                    protection = info.protection;
                }
                FaultTarget::Signal {
                    message,
                    signal: sig,
                } => {
                    let info = net.message(message).map_err(|e| e.to_string())?;
                    id = Some(info.handle.id);
                    protection = info.protection;
                    signal = Some(info.signal(sig).map_err(|e| e.to_string())?);
                }
                FaultTarget::Node(n) => {
                    node = Some(
                        node_index(n)
                            .ok_or_else(|| format!("node `{n}` is not on the CAN loop"))?,
                    );
                }
                FaultTarget::Port(p) => {
                    if !PORT_KINDS.contains(&f.kind) {
                        return Err(format!(
                            "fault `{}` on port `{p}`: on a port only {} act",
                            f.kind.name(),
                            port_kind_names()
                        ));
                    }
                    port_name = Some(p.clone());
                }
                FaultTarget::Sensor(_) | FaultTarget::Component(_) => {
                    return Err("a CAN fault needs a message, signal or node".into())
                }
            }
            let counter_mode = match f.mode.as_deref() {
                Some("skip") => CounterMode::Skip,
                Some("reverse") => CounterMode::Reverse,
                Some("random") => CounterMode::Random,
                _ => CounterMode::Freeze,
            };
            let depth = f.depth.unwrap_or(REORDER_DEPTH_DEFAULT).max(2) as usize;
            armed.push(Armed {
                index,
                kind: f.kind,
                from_ns: s_to_ns(f.window.from_s),
                to_ns: f.window.to_s.map_or(u64::MAX, s_to_ns),
                node,
                id,
                port_name,
                port: None,
                forced: None,
                protection,
                signal,
                value: f.value.unwrap_or(0.0),
                probability: f.probability.unwrap_or(1.0),
                every: f.every.unwrap_or(0),
                counter_mode,
                frames_in_window: 0,
                held_counter: None,
                frozen: None,
                count: f.count.unwrap_or(1),
                dlc: f.dlc.unwrap_or(0),
                delay_ns: s_to_ns(f.delay_ms.unwrap_or(0.0) * 1e-3),
                jitter_ns: f.jitter_ms.unwrap_or(0.0) * 1e6,
                valid_checksum: f.valid_checksum.unwrap_or(false),
                bits: f.bits.unwrap_or(1).clamp(1, 64),
                babble_id: f.id.unwrap_or(0),
                // Without `period_ms` or `load_pct` a babbling node keeps its transmit queue
                // full.
                babble_period_ns: f.period_ms.map_or(0.0, |p| p * 1e6),
                babble_load_pct: f.load_pct,
                babble_credit: 0.0,
                bus_off_armed: false,
                recovery: f.recovery.unwrap_or(true),
                holding_bus_off: false,
                depth,
                group: if f.kind == FaultKind::Reorder {
                    Vec::with_capacity(depth)
                } else {
                    Vec::new()
                },
                touched: 0,
                lost: 0,
            });
        }
        let released_slots = armed
            .iter()
            .filter(|a| a.kind == FaultKind::Reorder)
            .map(|a| a.depth)
            .sum();
        let protected = net
            .messages()
            .iter()
            .filter_map(|m| {
                m.protection
                    .map(|p| (m.handle.id, p, resealable_bits(m.handle.id, p)))
            })
            .collect();
        Ok(FaultEngine {
            faults: armed,
            rng: SplitMix64(seed),
            delayed: Vec::with_capacity(DELAY_SLOTS),
            delay_seq: 0,
            released: Vec::with_capacity(released_slots),
            protected,
            touched: Vec::with_capacity(TOUCHED_SLOTS),
            touched_lost: 0,
            frames_touched: 0,
            marks: Vec::with_capacity(MARK_SLOTS),
            marks_lost: 0,
            short_corruptions: 0,
        })
    }

    /// No CAN fault armed.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// Frames touched so far, all faults together.
    pub fn frames_touched(&self) -> u64 {
        self.frames_touched
    }

    /// Frames touched so far by scenario fault `index`.
    pub fn touched_by(&self, index: usize) -> u64 {
        self.faults
            .iter()
            .filter(|a| a.index == index)
            .map(|a| a.touched)
            .sum()
    }

    /// Frames scenario fault `index` lost (a `delay` whose line was full), among those it
    /// touched.
    pub fn lost_by(&self, index: usize) -> u64 {
        self.faults
            .iter()
            .filter(|a| a.index == index)
            .map(|a| a.lost)
            .sum()
    }

    /// Touched-frame events lost because the ring was full between two drains.
    pub fn touched_lost(&self) -> u64 {
        self.touched_lost
    }

    /// Frames a `corrupt` fault could flip fewer bits of than its `bits` (see `flip_bits`).
    pub fn short_corruptions(&self) -> u64 {
        self.short_corruptions
    }

    /// The touched-frame events since the last [`clear_touched`](Self::clear_touched).
    pub fn touched(&self) -> &[Touched] {
        &self.touched
    }

    /// Forgets the touched-frame events (after the runner logged them).
    pub fn clear_touched(&mut self) {
        self.touched.clear();
    }

    /// Remembers that `frame`, touched by a fault, was queued on the bus at `t_ns`.
    fn mark(&mut self, t_ns: u64, frame: CanFrame) {
        if self.marks.len() < MARK_SLOTS {
            self.marks.push((t_ns, frame));
        } else {
            self.marks_lost += 1;
        }
    }

    /// Whether `frame`, seen on the bus at `t_ns`, is one a fault touched: takes the oldest
    /// mark with the same identifier, length and payload (so each touched frame flags one frame
    /// on the bus), after forgetting marks older than [`MARK_TTL_NS`]. An untouched frame
    /// identical to a touched one still waiting is taken for it: the telemetry flag is exact
    /// for every fault that changes the payload, and may shift between identical copies.
    pub fn take_mark(&mut self, t_ns: u64, frame: &CanFrame) -> bool {
        if self.marks.is_empty() {
            return false;
        }
        let stale = self
            .marks
            .partition_point(|(t, _)| t.saturating_add(MARK_TTL_NS) < t_ns);
        self.marks.drain(..stale);
        match self.marks.iter().position(|(_, f)| f == frame) {
            Some(i) => {
                self.marks.remove(i);
                true
            }
            None => false,
        }
    }

    /// Touched frames that got no mark because [`MARK_SLOTS`] were in use.
    pub fn marks_lost(&self) -> u64 {
        self.marks_lost
    }

    fn flag(&mut self, k: usize, t_ns: u64, action: Action, frame: CanFrame) {
        self.faults[k].touched += 1;
        self.frames_touched += 1;
        if self.touched.len() < TOUCHED_SLOTS {
            self.touched.push(Touched {
                t_ns,
                fault: self.faults[k].index,
                action,
                frame,
            });
        } else {
            self.touched_lost += 1;
        }
    }

    /// Bus-level faults at `t_ns`, before the outboxes go out: takes nodes bus-off (and asks
    /// them to recover at the end of a window without automatic recovery), lets babbling nodes
    /// flood, queues delayed frames that are due (in the order they were held) and the partial
    /// group of a `reorder` window that closed. Returns frames the bus refused. No allocation.
    pub fn before_tx(&mut self, t_ns: u64, bus: &mut VirtualBus, ids: &[NodeId]) -> u64 {
        let mut refused = 0;
        if !self.delayed.is_empty() {
            // Unstable sort: no allocation; (due, seq) is unique, so the order is total.
            self.delayed.sort_unstable_by_key(|h| (h.due_ns, h.seq));
            let due = self.delayed.partition_point(|h| h.due_ns <= t_ns);
            for i in 0..due {
                let h = self.delayed[i];
                if bus.queue(ids[h.node], &h.frame).is_err() {
                    refused += 1;
                } else {
                    self.mark(t_ns, h.frame);
                }
            }
            self.delayed.drain(..due);
        }
        for k in 0..self.faults.len() {
            let open = self.faults[k].open(t_ns);
            match self.faults[k].kind {
                FaultKind::Reorder if !open && !self.faults[k].group.is_empty() => {
                    // The window closed with a partial group: it goes now, reversed.
                    while let Some((node, frame)) = self.faults[k].group.pop() {
                        if bus.queue(ids[node], &frame).is_err() {
                            refused += 1;
                        } else {
                            self.mark(t_ns, frame);
                        }
                        self.flag(k, t_ns, Action::Reordered, frame);
                    }
                }
                FaultKind::BusOff => refused += self.bus_off(k, t_ns, open, bus, ids),
                FaultKind::Babble if open => self.babble(k, t_ns, bus, ids),
                _ => {}
            }
        }
        refused
    }

    fn bus_off(
        &mut self,
        k: usize,
        t_ns: u64,
        open: bool,
        bus: &mut VirtualBus,
        ids: &[NodeId],
    ) -> u64 {
        let a = &self.faults[k];
        let Some(node) = a.node else { return 0 };
        let id = ids[node];
        if !a.recovery {
            // No automatic recovery: bus-off once at the opening, held to the window's end,
            // then the recovery request a controller's software would make (the node rejoins
            // 128 x 11 recessive bits later).
            if open && !a.holding_bus_off {
                let _ = bus.set_auto_recovery(id, false);
                let _ = bus.inject_tx_errors(id, BUS_OFF_ERRORS);
                self.faults[k].holding_bus_off = true;
                self.flag(k, t_ns, Action::BusOff, CanFrame::standard(0, &[]));
            } else if !open && a.holding_bus_off {
                let auto = bus.config().auto_bus_off_recovery;
                let _ = bus.set_auto_recovery(id, auto);
                let _ = bus.request_recovery(id);
                self.faults[k].holding_bus_off = false;
                self.flag(k, t_ns, Action::Recovery, CanFrame::standard(0, &[]));
            }
            return 0;
        }
        if !open {
            return 0;
        }
        // ISO 11898-1 automatic recovery after 128 x 11 recessive bits; the cause persists
        // while the window is open, so it is re-armed after each bus-off and the node's next
        // transmission after a recovery fails again. After the window the node stays on.
        let state = bus.error_state(id).unwrap_or(ErrorState::BusOff);
        if state == ErrorState::BusOff {
            self.faults[k].bus_off_armed = false;
        } else if !a.bus_off_armed {
            let _ = bus.inject_tx_errors(id, BUS_OFF_ERRORS);
            self.faults[k].bus_off_armed = true;
            self.flag(k, t_ns, Action::BusOff, CanFrame::standard(0, &[]));
        }
        0
    }

    fn babble(&mut self, k: usize, t_ns: u64, bus: &mut VirtualBus, ids: &[NodeId]) {
        let a = &self.faults[k];
        let Some(node) = a.node else { return };
        let frame = CanFrame::standard(a.babble_id, &[0xA5; 8]);
        // `load_pct`: one frame (its stuffed length with the interframe space) per
        // 100 / load_pct frame times.
        let period_ns = match a.babble_load_pct {
            Some(load) => f64::from(bits::frame_bits(&frame)) * bus.bit_time_ns() * 100.0 / load,
            None => a.babble_period_ns,
        };
        let n = if period_ns > 0.0 {
            let credit = a.babble_credit + 1e6 / period_ns;
            let n = credit.floor();
            self.faults[k].babble_credit = credit - n;
            n as u32
        } else {
            u32::MAX
        };
        for _ in 0..n {
            if bus.queue(ids[node], &frame).is_err() {
                break;
            }
            self.mark(t_ns, frame);
            self.flag(k, t_ns, Action::Injected, frame);
        }
    }

    /// After the outboxes went out at `t_ns`: queues the frames completed `reorder` groups
    /// release behind their last frame (newest first). Returns frames the bus refused. No
    /// allocation.
    pub fn after_tx(&mut self, t_ns: u64, bus: &mut VirtualBus, ids: &[NodeId]) -> u64 {
        let mut refused = 0;
        for i in 0..self.released.len() {
            let (k, node, frame) = self.released[i];
            if bus.queue(ids[node], &frame).is_err() {
                refused += 1;
            } else {
                self.mark(t_ns, frame);
            }
            self.flag(k, t_ns, Action::Reordered, frame);
        }
        self.released.clear();
        refused
    }

    /// Flips `n` distinct bits of `frame` chosen among `mask` (payload bits) from the stream.
    ///
    /// Validation holds `n` to the bits of the target message's (or node's shortest) frames,
    /// but a frame may still have fewer (a port's, or one a `dlc` fault shortened): all of its
    /// bits are flipped then, and counted ([`short_corruptions`](Self::short_corruptions)), so
    /// the run warns after the tick loop rather than doing less than asked in silence (the tick
    /// does not log).
    fn flip_bits(&mut self, frame: &mut CanFrame, mask: u64, n: u32) {
        let mut left = mask & payload_bits(frame.len);
        if left.count_ones() < n {
            self.short_corruptions += 1;
        }
        for _ in 0..n {
            let c = left.count_ones();
            if c == 0 {
                break;
            }
            let bit = nth_set_bit(left, (self.rng.next_u64() % u64::from(c)) as u32);
            frame.data[(bit / 8) as usize] ^= 1 << (bit % 8);
            left &= !(1u64 << bit);
        }
    }

    /// A frame `node` sends at `t_ns`: the faults change it in place; returns how many times it
    /// goes on the bus now (0 = dropped or held back). No allocation.
    ///
    /// A touched frame that goes on the bus gets `copies` marks ([`FaultEngine::take_mark`]);
    /// the caller queues it.
    pub fn on_tx(&mut self, t_ns: u64, node: usize, frame: &mut CanFrame) -> u32 {
        self.apply_and_mark(t_ns, Sender::Node(node), frame)
    }

    /// Faults switched by hand for the coming tick (`Overrides::faults`); cheap, every tick.
    pub fn switch(&mut self, switches: FaultSwitches) {
        for a in &mut self.faults {
            a.forced = switches.forced(a.index);
        }
    }

    /// Resolves the faults' `port` targets against the run's bench ports: `names[i]` are the
    /// names port `i` answers to. Before the run; an unknown port name is an error naming the
    /// ports there are, with the index of the fault in the scenario's list.
    pub fn bind_ports(&mut self, names: &[Vec<String>]) -> Result<(), (usize, String)> {
        for a in &mut self.faults {
            let Some(want) = a.port_name.as_deref() else {
                continue;
            };
            match port_index(want, names) {
                Some(i) => a.port = Some(i),
                None => return Err((a.index, unknown_port(want, names))),
            }
        }
        Ok(())
    }

    /// A frame the bench received from port `port` at `t_ns` (bus time): the port's faults
    /// change it in place; returns how many times it goes on the bus (0 = dropped). A touched
    /// frame that goes on gets its marks ([`FaultEngine::take_mark`]). No allocation.
    pub fn on_port_rx(&mut self, t_ns: u64, port: usize, frame: &mut CanFrame) -> u32 {
        self.apply_and_mark(t_ns, Sender::Port(port), frame)
    }

    /// The faults on a frame from `from`, and one mark per copy that goes on when one touched it.
    fn apply_and_mark(&mut self, t_ns: u64, from: Sender, frame: &mut CanFrame) -> u32 {
        let touched_before = self.frames_touched;
        let copies = self.apply_tx_faults(t_ns, from, frame);
        if copies > 0 && self.frames_touched > touched_before {
            for _ in 0..copies {
                self.mark(t_ns, *frame);
            }
        }
        copies
    }

    fn apply_tx_faults(&mut self, t_ns: u64, from: Sender, frame: &mut CanFrame) -> u32 {
        let mut copies = 1u32;
        for k in 0..self.faults.len() {
            let a = &mut self.faults[k];
            if !a.targets(from, frame) {
                continue;
            }
            if !a.open(t_ns) {
                a.frames_in_window = 0;
                a.held_counter = None;
                a.frozen = None;
                continue;
            }
            a.frames_in_window = a.frames_in_window.wrapping_add(1);
            let hit = if a.every > 0 {
                a.frames_in_window.is_multiple_of(a.every)
            } else {
                let p = a.probability;
                p >= 1.0 || self.rng.unit() < p
            };
            let a = &mut self.faults[k];
            let action = match a.kind {
                FaultKind::Drop | FaultKind::Silence if hit => {
                    copies = 0;
                    Some(Action::Dropped)
                }
                FaultKind::Counter => {
                    let Some(pr) = a.protection else { continue };
                    let c = decode_raw(&frame.data, pr.counter) as u8;
                    let n = a.frames_in_window as u8;
                    let new = match a.counter_mode {
                        CounterMode::Freeze => *a.held_counter.get_or_insert(c),
                        CounterMode::Skip => c.wrapping_add(n),
                        CounterMode::Reverse => c.wrapping_sub(n.wrapping_mul(2)),
                        CounterMode::Random => self.rng.next_u64() as u8,
                    };
                    pr.seal(frame.id, &mut frame.data, new);
                    Some(Action::Changed)
                }
                FaultKind::Checksum => {
                    frame.data[checksum::CHECKSUM_BYTE] ^= 0xFF;
                    Some(Action::Changed)
                }
                FaultKind::Corrupt if hit && frame.len > 0 => {
                    let n = a.bits;
                    // With `valid_checksum` a protected frame keeps its counter and gets the
                    // checksum of its corrupted payload: the receiver cannot tell.
                    let reseal = if a.valid_checksum {
                        let id = frame.id;
                        self.protected
                            .iter()
                            .find(|(pid, _, _)| *pid == id && !frame.extended)
                            .map(|(_, pr, mask)| (*pr, *mask))
                    } else {
                        None
                    };
                    match reseal {
                        Some((pr, mask)) => {
                            let c = decode_raw(&frame.data, pr.counter) as u8;
                            self.flip_bits(frame, mask, n);
                            pr.seal(frame.id, &mut frame.data, c);
                        }
                        None => self.flip_bits(frame, u64::MAX, n),
                    }
                    Some(Action::Changed)
                }
                FaultKind::SignalOverride => {
                    let Some(sig) = a.signal else { continue };
                    encode(&mut frame.data, sig, a.value);
                    if let Some(pr) = a.protection {
                        // Re-sealed as the sender would: same counter, right checksum.
                        let c = decode_raw(&frame.data, pr.counter);
                        encode_raw(&mut frame.data, pr.counter, c);
                        checksum::seal(frame.id, &mut frame.data);
                    }
                    Some(Action::Changed)
                }
                FaultKind::Dlc => {
                    let len = a.dlc.min(8);
                    for b in &mut frame.data[usize::from(len)..] {
                        *b = 0;
                    }
                    frame.len = len;
                    Some(Action::Changed)
                }
                FaultKind::Freeze => {
                    *frame = *a.frozen.get_or_insert(*frame);
                    Some(Action::Changed)
                }
                FaultKind::Duplicate if hit && copies > 0 => {
                    copies += a.count;
                    Some(Action::Duplicated)
                }
                FaultKind::Delay if hit && copies > 0 => {
                    // They hold frames for a node to send later; never armed on a port.
                    let Sender::Node(node) = from else { continue };
                    let jitter = if a.jitter_ns > 0.0 {
                        (self.rng.unit() * a.jitter_ns).round() as u64
                    } else {
                        0
                    };
                    let due_ns = t_ns + a.delay_ns + jitter;
                    copies = 0;
                    if self.delayed.len() < DELAY_SLOTS {
                        self.delayed.push(Held {
                            due_ns,
                            seq: self.delay_seq,
                            node,
                            frame: *frame,
                        });
                        self.delay_seq += 1;
                        Some(Action::Delayed)
                    } else {
                        // A full delay line loses the frame: logged and counted as lost, not
                        // as delayed (it never reaches the bus).
                        a.lost += 1;
                        Some(Action::Lost)
                    }
                }
                FaultKind::Reorder if copies > 0 => {
                    // They hold frames for a node to send later; never armed on a port.
                    let Sender::Node(node) = from else { continue };
                    if a.group.len() + 1 < a.depth {
                        // Held until the group is complete (logged when it goes out).
                        a.group.push((node, *frame));
                        copies = 0;
                        None
                    } else {
                        // The group's last frame goes now; the held ones follow it, newest
                        // first, after the outboxes (after_tx).
                        while let Some((n, f)) = a.group.pop() {
                            self.released.push((k, n, f));
                        }
                        Some(Action::Reordered)
                    }
                }
                _ => None,
            };
            if let Some(act) = action {
                self.flag(k, t_ns, act, *frame);
            }
            if copies == 0 {
                break;
            }
        }
        copies
    }
}

/// The plant-side sensor faults of a scenario (`sensor_offset`, `sensor_stuck` on
/// `pack_current` / `pack_temp`): what the pack sensors read instead of the truth. Both loops
/// use it: the CAN loop hands the readings to the PLANT node, which puts them into
/// PLANT_PackSense (what the BMS senses); the direct loop, which has no BMS, records them as
/// `battery_current_sensed_a` / `battery_temp_sensed_c`.
///
/// Faults apply in the order of the file, each while its window contains the time: an offset
/// adds `value` to the reading so far, a stuck sensor reads `value`, or without it the reading
/// when the window opened (taken again at each opening).
#[derive(Clone, Debug)]
pub struct SensorFaults {
    /// (index in the scenario's fault list, window, kind, sensor, value).
    faults: Vec<(usize, Window, FaultKind, Sensor, Option<f64>)>,
    stuck: Vec<Option<f64>>,
}

impl SensorFaults {
    /// The sensor faults among `faults` (set-up; allocates).
    pub fn new(faults: &[Fault]) -> Self {
        let faults: Vec<_> = faults
            .iter()
            .enumerate()
            .filter_map(|(i, f)| match (f.kind, &f.target) {
                (FaultKind::SensorOffset | FaultKind::SensorStuck, FaultTarget::Sensor(s)) => {
                    Some((i, f.window, f.kind, *s, f.value))
                }
                _ => None,
            })
            .collect();
        SensorFaults {
            stuck: vec![None; faults.len()],
            faults,
        }
    }

    /// No sensor fault in the scenario.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// The readings at `t_s` of sensors whose truth is `current_a` and `temp_c`: None for a
    /// sensor no open fault acts on. No allocation.
    pub fn apply(
        &mut self,
        t_s: f64,
        current_a: f64,
        temp_c: f64,
        switches: FaultSwitches,
    ) -> SensorOverride {
        let mut out = SensorOverride::default();
        for (i, (index, window, kind, sensor, value)) in self.faults.iter().enumerate() {
            if !switches.is_active(*index, window, t_s) {
                self.stuck[i] = None;
                continue;
            }
            let (truth, reading) = match sensor {
                Sensor::PackCurrent => (current_a, &mut out.pack_current_a),
                Sensor::PackTemp => (temp_c, &mut out.pack_temp_c),
            };
            let so_far = reading.unwrap_or(truth);
            *reading = Some(match kind {
                FaultKind::SensorOffset => so_far + value.unwrap_or(0.0),
                _ => *self.stuck[i].get_or_insert(value.unwrap_or(so_far)),
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Window;

    fn fault(kind: FaultKind, target: FaultTarget) -> Fault {
        Fault {
            kind,
            window: Window {
                from_s: 1.0,
                to_s: Some(2.0),
            },
            target,
            probability: None,
            delay_ms: None,
            dlc: None,
            count: None,
            depth: None,
            id: None,
            period_ms: None,
            mode: None,
            value: None,
            temp_c: None,
            every: None,
            jitter_ms: None,
            valid_checksum: None,
            bits: None,
            load_pct: None,
            recovery: None,
            pos: Default::default(),
            target_pos: Default::default(),
        }
    }

    fn limits_frame(net: &Network, counter: u8) -> CanFrame {
        let info = net.message("BMS_Limits").unwrap();
        let mut d = [0u8; 8];
        info.protection
            .unwrap()
            .seal(info.handle.id, &mut d, counter);
        info.handle.frame(&d)
    }

    #[test]
    fn counter_freeze_holds_the_counter_with_a_valid_checksum_inside_the_window_only() {
        let net = Network::minibus().unwrap();
        let f = fault(
            FaultKind::Counter,
            FaultTarget::Message("BMS_Limits".into()),
        );
        let mut e = FaultEngine::new(&[f], &net, 0).unwrap();
        let pr = net.message("BMS_Limits").unwrap().protection.unwrap();
        let mut before = limits_frame(&net, 3);
        assert_eq!(e.on_tx(500_000_000, 4, &mut before), 1);
        assert_eq!(
            before,
            limits_frame(&net, 3),
            "outside the window: untouched"
        );
        for c in 5..9u8 {
            let mut fr = limits_frame(&net, c);
            assert_eq!(e.on_tx(1_000_000_000 + u64::from(c), 4, &mut fr), 1);
            let (counter, ok) = pr.check(fr.id, &fr.data);
            assert_eq!(counter, 5, "held at the first counter of the window");
            assert!(ok, "checksum re-sealed");
        }
        assert_eq!(e.frames_touched(), 4);
    }

    #[test]
    fn probabilistic_drop_follows_the_seed_and_the_probability() {
        let net = Network::minibus().unwrap();
        let mut f = fault(FaultKind::Drop, FaultTarget::Node("BMS".into()));
        f.probability = Some(0.3);
        let run = |seed| {
            let mut e = FaultEngine::new(std::slice::from_ref(&f), &net, seed).unwrap();
            (0..1000)
                .map(|k| {
                    let mut fr = limits_frame(&net, 0);
                    e.on_tx(1_000_000_000 + k, 4, &mut fr)
                })
                .collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7), "same seed, same drops");
        assert_ne!(a, run(8));
        let dropped = a.iter().filter(|c| **c == 0).count();
        assert!(
            (250..350).contains(&dropped),
            "{dropped} of 1000 at p = 0.3"
        );
    }

    #[test]
    fn a_node_target_leaves_other_senders_alone() {
        let net = Network::minibus().unwrap();
        let f = fault(FaultKind::Silence, FaultTarget::Node("BMS".into()));
        let mut e = FaultEngine::new(&[f], &net, 0).unwrap();
        let mut fr = limits_frame(&net, 0);
        assert_eq!(e.on_tx(1_500_000_000, 1, &mut fr), 1, "HCU's frame passes");
        assert_eq!(
            e.on_tx(1_500_000_000, 4, &mut fr),
            0,
            "BMS's frame is dropped"
        );
    }

    fn engine(f: Fault, seed: u64) -> FaultEngine {
        FaultEngine::new(&[f], &Network::minibus().unwrap(), seed).unwrap()
    }

    const IN_WINDOW_NS: u64 = 1_000_000_000;

    #[test]
    fn drop_every_nth_drops_frames_n_2n_3n_of_the_window() {
        let net = Network::minibus().unwrap();
        let mut f = fault(FaultKind::Drop, FaultTarget::Message("BMS_Limits".into()));
        f.every = Some(3);
        let mut e = engine(f, 0);
        let copies: Vec<u32> = (0..9u8)
            .map(|c| e.on_tx(IN_WINDOW_NS + u64::from(c), 4, &mut limits_frame(&net, c)))
            .collect();
        assert_eq!(copies, [1, 1, 0, 1, 1, 0, 1, 1, 0]);
        assert_eq!(e.touched_by(0), 3);
    }

    #[test]
    fn corrupt_with_valid_checksum_keeps_the_counter_and_reseals() {
        let net = Network::minibus().unwrap();
        let pr = net.message("BMS_Limits").unwrap().protection.unwrap();
        // Three bits re-sealed; two bits not (CRC-8 with the primitive 0x11D catches every
        // 2-bit error in up to 255 bits, not every 3-bit one).
        for (valid, bits) in [(true, 3u32), (false, 2)] {
            let mut f = fault(
                FaultKind::Corrupt,
                FaultTarget::Message("BMS_Limits".into()),
            );
            f.valid_checksum = Some(valid);
            f.bits = Some(bits);
            let seed = u64::from(bits);
            let mut e = engine(f, seed);
            for c in 0..200u8 {
                let before = limits_frame(&net, c % 16);
                let mut fr = before;
                assert_eq!(e.on_tx(IN_WINDOW_NS + u64::from(c), 4, &mut fr), 1);
                let (counter, ok) = pr.check(fr.id, &fr.data);
                let flipped: u32 = fr.data[..7]
                    .iter()
                    .zip(&before.data[..7])
                    .map(|(a, b)| (a ^ b).count_ones())
                    .sum();
                if valid {
                    assert!(ok, "re-sealed: the receiver cannot tell");
                    assert_eq!(counter, c % 16, "counter kept");
                    assert_eq!(flipped, 3, "three payload bits outside the counter");
                } else {
                    // CRC-8 catches every error of up to 3 bits in 8 bytes.
                    assert!(!ok, "checksum left as it was: detected");
                    let all: u32 = fr
                        .data
                        .iter()
                        .zip(&before.data)
                        .map(|(a, b)| (a ^ b).count_ones())
                        .sum();
                    assert_eq!(all, 2);
                }
            }
        }
    }

    #[test]
    fn delay_jitter_follows_the_seed_and_stays_inside_delay_plus_jitter() {
        let net = Network::minibus().unwrap();
        let mut f = fault(FaultKind::Delay, FaultTarget::Message("BMS_Limits".into()));
        f.delay_ms = Some(5.0);
        f.jitter_ms = Some(10.0);
        let dues = |seed| {
            let mut e = engine(f.clone(), seed);
            for k in 0..50u64 {
                let t = IN_WINDOW_NS + k * 20_000_000;
                assert_eq!(e.on_tx(t, 4, &mut limits_frame(&net, 0)), 0);
            }
            e.delayed
                .iter()
                .enumerate()
                .map(|(k, h)| h.due_ns - (IN_WINDOW_NS + k as u64 * 20_000_000))
                .collect::<Vec<_>>()
        };
        let a = dues(5);
        assert_eq!(a, dues(5), "same seed, same delays");
        assert_ne!(a, dues(6));
        assert!(
            a.iter().all(|d| (5_000_000..=15_000_000).contains(d)),
            "{a:?}"
        );
        let spread = a.iter().max().unwrap() - a.iter().min().unwrap();
        assert!(spread > 6_000_000, "jitter spreads the delays: {a:?}");
    }

    #[test]
    fn a_frame_a_full_delay_line_cannot_hold_is_logged_and_counted_as_lost_not_delayed() {
        let net = Network::minibus().unwrap();
        let mut f = fault(FaultKind::Delay, FaultTarget::Message("BMS_Limits".into()));
        f.delay_ms = Some(5000.0);
        let mut e = engine(f, 0);
        let extra = 7;
        for k in 0..(DELAY_SLOTS + extra) as u64 {
            assert_eq!(e.on_tx(IN_WINDOW_NS + k, 4, &mut limits_frame(&net, 0)), 0);
        }
        assert_eq!(e.delayed.len(), DELAY_SLOTS);
        let count = |a: Action| e.touched().iter().filter(|x| x.action == a).count();
        assert_eq!(count(Action::Delayed), DELAY_SLOTS);
        assert_eq!(count(Action::Lost), extra);
        assert_eq!(e.lost_by(0), extra as u64);
        assert_eq!(e.touched_by(0), (DELAY_SLOTS + extra) as u64);
        assert_eq!(Action::Lost.log_text(), "lost reason=delay_line_full");
    }

    /// A bus with the five loop nodes and a listen-only logger.
    fn bus() -> (VirtualBus, Vec<NodeId>, NodeId) {
        let mut bus = VirtualBus::new(io_adapters::bus::BusConfig::default());
        let ids = NODE_NAMES.iter().map(|n| bus.attach(n).unwrap()).collect();
        let log = bus.attach("LOG").unwrap();
        (bus, ids, log)
    }

    #[test]
    fn reorder_sends_each_group_of_depth_frames_newest_first_and_flushes_at_the_close() {
        let net = Network::minibus().unwrap();
        let mut f = fault(
            FaultKind::Reorder,
            FaultTarget::Message("BMS_Limits".into()),
        );
        f.depth = Some(3);
        let mut e = engine(f, 0);
        let (mut bus, ids, log) = bus();
        let pr = net.message("BMS_Limits").unwrap().protection.unwrap();
        let mut seen = Vec::new();
        // Eight frames inside the window (1..2 s), one after it.
        for (k, c) in (0..9u8).enumerate() {
            let t = if c < 8 {
                IN_WINDOW_NS + k as u64 * 20_000_000
            } else {
                2_000_000_000
            };
            bus.advance(t);
            e.before_tx(t, &mut bus, &ids);
            let mut fr = limits_frame(&net, c);
            for _ in 0..e.on_tx(t, 4, &mut fr) {
                bus.queue(ids[4], &fr).unwrap();
            }
            e.after_tx(t, &mut bus, &ids);
            bus.advance(t + 5_000_000);
            while let Ok(Some(x)) = bus.receive(log) {
                seen.push(pr.check(x.frame.id, &x.frame.data).0);
            }
        }
        // Groups [0 1 2] [3 4 5] reversed; [6 7] is partial when the window closes and goes
        // out reversed at the close, before frame 8, which is past the window.
        assert_eq!(seen, [2, 1, 0, 5, 4, 3, 7, 6, 8]);
        assert_eq!(e.touched_by(0), 8, "every frame of the window logged once");
    }

    #[test]
    fn bus_off_without_recovery_holds_the_node_off_until_the_window_closes() {
        for recovery in [false, true] {
            let mut f = fault(FaultKind::BusOff, FaultTarget::Node("BMS".into()));
            f.recovery = Some(recovery);
            let net = Network::minibus().unwrap();
            let mut e = engine(f, 0);
            let (mut bus, ids, _) = bus();
            let mut off_ms = 0;
            let mut first_back_ms = None;
            for ms in 900..2100u64 {
                let t = ms * 1_000_000;
                bus.advance(t);
                e.before_tx(t, &mut bus, &ids);
                let mut fr = limits_frame(&net, 0);
                if e.on_tx(t, 4, &mut fr) > 0 {
                    let _ = bus.queue(ids[4], &fr);
                }
                let state = bus.error_state(ids[4]).unwrap();
                if state == ErrorState::BusOff && (1000..2000).contains(&ms) {
                    off_ms += 1;
                }
                if ms >= 2000 && state != ErrorState::BusOff && first_back_ms.is_none() {
                    first_back_ms = Some(ms);
                }
            }
            let bus_offs = e
                .touched()
                .iter()
                .filter(|x| x.action == Action::BusOff)
                .count();
            let recoveries = e
                .touched()
                .iter()
                .filter(|x| x.action == Action::Recovery)
                .count();
            if recovery {
                // Automatic recovery 2.816 ms after each bus-off; taken off again at once.
                assert!(bus_offs > 50, "{bus_offs}");
                assert!(off_ms < 990, "{off_ms}");
                assert_eq!(recoveries, 0);
            } else {
                assert_eq!((bus_offs, recoveries), (1, 1));
                // Off from its 32 failed attempts (a few ms) to the end of the window.
                assert!(off_ms > 985, "{off_ms}");
                // Rejoins 128 x 11 bit times (2.816 ms) after the recovery request at 2 s.
                assert_eq!(first_back_ms, Some(2003));
            }
        }
    }

    #[test]
    fn babble_at_a_bus_load_queues_that_share_of_frame_times() {
        let mut f = fault(FaultKind::Babble, FaultTarget::Node("ECU".into()));
        f.id = Some(1);
        f.load_pct = Some(40.0);
        let mut e = engine(f, 0);
        let (mut bus, ids, _) = bus();
        for ms in 1000..2000u64 {
            bus.advance(ms * 1_000_000);
            e.before_tx(ms * 1_000_000, &mut bus, &ids);
        }
        let bits = f64::from(bits::frame_bits(&CanFrame::standard(1, &[0xA5; 8])));
        let expected = 0.4 * 1e9 / (bits * 2000.0);
        let n = e.touched_by(0) as f64;
        assert!(
            (n - expected).abs() <= 1.0,
            "{n} frames, {expected} expected"
        );
    }

    #[test]
    fn sensor_faults_apply_in_file_order_within_their_windows() {
        let mut offset = fault(
            FaultKind::SensorOffset,
            FaultTarget::Sensor(Sensor::PackCurrent),
        );
        offset.value = Some(10.0);
        let mut stuck = fault(
            FaultKind::SensorStuck,
            FaultTarget::Sensor(Sensor::PackTemp),
        );
        stuck.window.from_s = 1.5;
        let mut sf = SensorFaults::new(&[offset, stuck]);
        assert_eq!(
            sf.apply(0.5, 50.0, 30.0, FaultSwitches::default()),
            SensorOverride::default()
        );
        let o = sf.apply(1.2, 50.0, 30.0, FaultSwitches::default());
        assert_eq!((o.pack_current_a, o.pack_temp_c), (Some(60.0), None));
        // Stuck without a value: the reading when the window opened.
        assert_eq!(
            sf.apply(1.5, 40.0, 31.0, FaultSwitches::default())
                .pack_temp_c,
            Some(31.0)
        );
        assert_eq!(
            sf.apply(1.9, 40.0, 35.0, FaultSwitches::default())
                .pack_temp_c,
            Some(31.0)
        );
        assert_eq!(
            sf.apply(2.0, 40.0, 35.0, FaultSwitches::default()),
            SensorOverride::default()
        );
    }
}
