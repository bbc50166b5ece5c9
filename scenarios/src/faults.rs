//! CAN fault injection for the CAN loop: what a scenario's CAN-level `[[fault]]`s do to the
//! frames crossing the virtual bus between the nodes.
//!
//! Every fault is armed once, before the run ([`FaultEngine::new`]: resolves its DBC target,
//! preallocates its state); in the tick it only compares, copies and flips bits: no allocation.
//! Frames go through [`FaultEngine::on_tx`] between a node's outbox and the bus (so every
//! receiver sees the same faulty frame, as on a real bus); bus-level faults (`bus_off`,
//! `babble`) and delayed frames act in [`FaultEngine::before_tx`].
//!
//! Implemented kinds (see [`implemented`]): `drop`, `silence`, `counter`, `checksum`, `corrupt`,
//! `signal_override`, `bus_off`, `babble`, `delay`, `freeze`, `duplicate`, `dlc`. `reorder` and
//! `port` targets stay refused by the runner. Probabilistic decisions draw from one SplitMix64
//! stream seeded with the scenario's `seed` (same seed, same frames).
//!
//! Every frame a fault touches (changed, dropped, delayed, duplicated, injected) is counted per
//! fault and recorded in a preallocated ring of [`Touched`] events, which the runner drains into
//! `faults.log` next to `can.log`.

use io_adapters::bus::{ErrorState, NodeId, VirtualBus};
use io_adapters::dbc::{
    checksum, decode_raw, encode, encode_raw, Network, Protection, SignalHandle,
};
use io_adapters::CanFrame;

use crate::can_loop::NODE_NAMES;
use crate::scenario::{Fault, FaultKind, FaultTarget};

/// Frames a `delay` fault can hold at once (all delay faults together).
pub const DELAY_SLOTS: usize = 512;
/// Touched-frame events kept between two drains.
pub const TOUCHED_SLOTS: usize = 1024;
/// Transmit errors injected to take a node bus-off (TEC 8 per error: 32 x 8 = 256).
pub const BUS_OFF_ERRORS: u32 = 32;

/// Whether the CAN loop implements fault `kind` (plant-side kinds are the runner's).
pub fn implemented(kind: FaultKind) -> bool {
    kind.is_can() && kind != FaultKind::Reorder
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
    /// The frame as it went on the bus (or as it was before being dropped).
    pub frame: CanFrame,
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
    protection: Option<Protection>,
    signal: Option<SignalHandle>,
    value: f64,
    probability: f64,
    counter_mode: CounterMode,
    frames_in_window: u32,
    held_counter: Option<u8>,
    frozen: Option<CanFrame>,
    count: u32,
    dlc: u8,
    delay_ns: u64,
    babble_id: u32,
    babble_period_ns: f64,
    babble_credit: f64,
    bus_off_armed: bool,
    touched: u64,
}

impl Armed {
    fn open(&self, t_ns: u64) -> bool {
        t_ns >= self.from_ns && t_ns < self.to_ns
    }

    fn targets(&self, node: usize, frame: &CanFrame) -> bool {
        match (self.id, self.node) {
            (Some(id), _) => frame.id == id && !frame.extended,
            (None, Some(n)) => n == node,
            (None, None) => false,
        }
    }
}

/// The armed CAN faults of one run. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct FaultEngine {
    faults: Vec<Armed>,
    rng: SplitMix64,
    delayed: Vec<(u64, usize, CanFrame)>,
    touched: Vec<Touched>,
    touched_lost: u64,
    frames_touched: u64,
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
                    return Err(format!(
                        "port `{p}`: ports exist only with external devices"
                    ))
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
            armed.push(Armed {
                index,
                kind: f.kind,
                from_ns: s_to_ns(f.window.from_s),
                to_ns: f.window.to_s.map_or(u64::MAX, s_to_ns),
                node,
                id,
                protection,
                signal,
                value: f.value.unwrap_or(0.0),
                probability: f.probability.unwrap_or(1.0),
                counter_mode,
                frames_in_window: 0,
                held_counter: None,
                frozen: None,
                count: f.count.unwrap_or(1),
                dlc: f.dlc.unwrap_or(0),
                delay_ns: s_to_ns(f.delay_ms.unwrap_or(0.0) * 1e-3),
                babble_id: f.id.unwrap_or(0),
                // Without `period_ms` a babbling node keeps its transmit queue full.
                babble_period_ns: f.period_ms.map_or(0.0, |p| p * 1e6),
                babble_credit: 0.0,
                bus_off_armed: false,
                touched: 0,
            });
        }
        Ok(FaultEngine {
            faults: armed,
            rng: SplitMix64(seed),
            delayed: Vec::with_capacity(DELAY_SLOTS),
            touched: Vec::with_capacity(TOUCHED_SLOTS),
            touched_lost: 0,
            frames_touched: 0,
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

    /// Touched-frame events lost because the ring was full between two drains.
    pub fn touched_lost(&self) -> u64 {
        self.touched_lost
    }

    /// The touched-frame events since the last [`clear_touched`](Self::clear_touched).
    pub fn touched(&self) -> &[Touched] {
        &self.touched
    }

    /// Forgets the touched-frame events (after the runner logged them).
    pub fn clear_touched(&mut self) {
        self.touched.clear();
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

    /// Bus-level faults at `t_ns`, before the outboxes go out: takes nodes bus-off, lets
    /// babbling nodes flood, queues delayed frames that are due. Returns frames the bus refused.
    /// No allocation.
    pub fn before_tx(&mut self, t_ns: u64, bus: &mut VirtualBus, ids: &[NodeId]) -> u64 {
        let mut refused = 0;
        let mut i = 0;
        while i < self.delayed.len() {
            let (due, node, frame) = self.delayed[i];
            if due <= t_ns {
                if bus.queue(ids[node], &frame).is_err() {
                    refused += 1;
                }
                self.delayed.swap_remove(i);
            } else {
                i += 1;
            }
        }
        for k in 0..self.faults.len() {
            let a = &self.faults[k];
            if !a.open(t_ns) {
                continue;
            }
            let Some(node) = a.node else { continue };
            match a.kind {
                FaultKind::BusOff => {
                    // Re-armed after each bus-off, so auto-recovery inside the window is undone
                    // at the node's next transmission; after the window the node recovers.
                    let state = bus.error_state(ids[node]).unwrap_or(ErrorState::BusOff);
                    if state == ErrorState::BusOff {
                        self.faults[k].bus_off_armed = false;
                    } else if !a.bus_off_armed {
                        let _ = bus.inject_tx_errors(ids[node], BUS_OFF_ERRORS);
                        self.faults[k].bus_off_armed = true;
                        self.flag(k, t_ns, Action::BusOff, CanFrame::standard(0, &[]));
                    }
                }
                FaultKind::Babble => {
                    let frame = CanFrame::standard(a.babble_id, &[0xA5; 8]);
                    let n = if a.babble_period_ns > 0.0 {
                        let credit = a.babble_credit + 1e6 / a.babble_period_ns;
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
                        self.flag(k, t_ns, Action::Injected, frame);
                    }
                }
                _ => {}
            }
        }
        refused
    }

    /// A frame `node` sends at `t_ns`: the faults change it in place; returns how many times it
    /// goes on the bus now (0 = dropped or delayed). No allocation.
    pub fn on_tx(&mut self, t_ns: u64, node: usize, frame: &mut CanFrame) -> u32 {
        let mut copies = 1u32;
        for k in 0..self.faults.len() {
            let a = &mut self.faults[k];
            if !a.targets(node, frame) {
                continue;
            }
            if !a.open(t_ns) {
                a.frames_in_window = 0;
                a.held_counter = None;
                a.frozen = None;
                continue;
            }
            a.frames_in_window = a.frames_in_window.wrapping_add(1);
            let p = a.probability;
            let hit = p >= 1.0 || self.rng.unit() < p;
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
                    let bit = (self.rng.next_u64() % (u64::from(frame.len) * 8)) as usize;
                    frame.data[bit / 8] ^= 1 << (bit % 8);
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
                    let due = t_ns + a.delay_ns;
                    if self.delayed.len() < DELAY_SLOTS {
                        self.delayed.push((due, node, *frame));
                    }
                    // A full delay line loses the frame (counted as touched all the same).
                    copies = 0;
                    Some(Action::Delayed)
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
            pos: Default::default(),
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
}
