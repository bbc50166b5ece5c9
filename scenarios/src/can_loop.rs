//! The CAN loop: the plant, the driver, the virtual bus and the five nodes (PLANT, HCU, MCU, ECU,
//! BMS), joined only by frames. The same tick as the architecture's:
//!
//! ```text
//! every 1 ms (tick k):
//!   1. frames in:   the bus advances to k ms; each node's received frames go to its inbox
//!   2. devices due: every 10 ms, with phases so they do not fire on the same tick:
//!                   PLANT (driver + sensors) at 0, HCU at 1, MCU at 2, ECU at 3, BMS at 5;
//!                   each reads its inbox and writes its outbox
//!   3. plant step:  the MCU's torque, the ECU's engine command and the HCU's driveline command
//!   4. frames out:  every outbox is queued on the bus (and a replayed log's frames due)
//! ```
//!
//! In real-time runs with bench ports a gateway node joins them to the bus at step 1
//! (`io_adapters::bus::gateway`, docs/hil.md); external nodes are not stepped.
//!
//! No allocation in the tick: inboxes and outboxes are fixed arrays, the bus queues are
//! allocated at attach.

use io_adapters::bms::{Bms, BmsParams};
use io_adapters::bus::gateway::Gateway;
use io_adapters::bus::{BusConfig, NodeId, VirtualBus};
use io_adapters::dbc::{decode, MessageHandle, Network, SignalHandle};
use io_adapters::device::DeviceError;
use io_adapters::ecu::{Ecu, EcuParams};
use io_adapters::hcu::node::{HcuNode, HcuParams};
use io_adapters::hcu::strategy::StrategyParams;
use io_adapters::mcu::{inverter_switching, Mcu, McuParams, McuState};
use io_adapters::plant_node::PlantNode;
use io_adapters::CanFrame;
use plant_rt::driver::{Driver, DriverParams, Pedals};
use plant_rt::engine::EngineCommand;
use plant_rt::executive::{is_due, Task};
use plant_rt::hybrid::{Environment, HybridInit, HybridPlant};
use plant_rt::params::HybridParams;

use crate::direct::{DriverInput, CONTROL_PERIOD_TICKS, TICK_S};
use crate::faults::FaultEngine;

/// Node index of the PLANT node (inboxes, outboxes, phases).
pub const PLANT: usize = 0;
/// Node index of the HCU.
pub const HCU: usize = 1;
/// Node index of the MCU.
pub const MCU: usize = 2;
/// Node index of the ECU.
pub const ECU: usize = 3;
/// Node index of the BMS.
pub const BMS: usize = 4;
/// Node names on the bus, by index.
pub const NODE_NAMES: [&str; 5] = ["PLANT", "HCU", "MCU", "ECU", "BMS"];
/// Phase (tick within the 10 ms period) of each node, by index.
pub const PHASE_TICKS: [u32; 5] = [0, 1, 2, 3, 5];
/// Frames an inbox or outbox holds (more than 10 ms of the whole network).
pub const BOX_FRAMES: usize = 64;

const TICK_NS: u64 = 1_000_000;
/// Frames the bus monitor holds between two drains (more than 1 ms of a full bus).
pub const MONITOR_FRAMES: usize = 256;

/// A frame the bus monitor saw, with its bus time.
#[derive(Clone, Copy, Debug)]
pub struct Seen {
    /// End of its transmission, ns of bus time.
    pub t_ns: u64,
    /// The frame.
    pub frame: CanFrame,
}

/// Whose a frame from a port is, by the DBC ([`sender_of_frame`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DbcSender {
    /// Node `0`'s DBC message, as the DBC defines it.
    Its(usize),
    /// One of node `0`'s identifiers, but not its message: an extended identifier for a
    /// standard one, a remote frame, or a DLC other than the DBC's.
    NotIts(usize),
}

/// Whose DBC message `frame` is: a data frame with the message's identifier, in its format
/// (standard or extended), with its DLC. Only such a frame tells that an external device is
/// there: a real HCU_MotorCmd is a standard 0x110 data frame of 8 bytes, and an extended
/// 0x00000110, a remote frame or a 2-byte 0x110 is something else on the wire (the emulated
/// devices do not take them either: [`MessageHandle::matches`] and their DLC checks). A frame
/// with a node's identifier that is not its message is [`DbcSender::NotIts`], to be reported;
/// `None` for an identifier of no DBC message.
pub fn sender_of_frame(senders: &[(MessageHandle, usize)], frame: &CanFrame) -> Option<DbcSender> {
    if let Some(&(m, node)) = senders.iter().find(|(m, _)| m.matches(frame)) {
        return Some(if frame.len == m.dlc {
            DbcSender::Its(node)
        } else {
            DbcSender::NotIts(node)
        });
    }
    senders
        .iter()
        .find(|(m, _)| m.id == frame.id)
        .map(|&(_, node)| DbcSender::NotIts(node))
}

/// A fixed-size frame buffer.
#[derive(Clone, Copy, Debug)]
struct FrameBox {
    frames: [CanFrame; BOX_FRAMES],
    len: usize,
    overflow: u64,
}

impl FrameBox {
    fn new() -> Self {
        FrameBox {
            frames: [CanFrame::standard(0, &[]); BOX_FRAMES],
            len: 0,
            overflow: 0,
        }
    }

    fn push(&mut self, f: CanFrame) {
        if self.len < BOX_FRAMES {
            self.frames[self.len] = f;
            self.len += 1;
        } else {
            self.overflow += 1;
        }
    }

    fn slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }

    /// Keeps only the frames `keep` says, in order.
    fn retain(&mut self, keep: impl Fn(&CanFrame) -> bool) {
        let mut n = 0;
        for i in 0..self.len {
            if keep(&self.frames[i]) {
                self.frames[n] = self.frames[i];
                n += 1;
            }
        }
        self.len = n;
    }
}

/// The five nodes' outboxes and which of them hold frames, so that `frames_out` visits only
/// those (most ticks one node stepped, if any) instead of testing five lengths every tick.
/// Frames go in only by [`push`](Outboxes::push), which marks the box.
#[derive(Clone, Copy, Debug)]
struct Outboxes {
    boxes: [FrameBox; 5],
    /// Bit `i`: box `i` was pushed to since `frames_out` last emptied the boxes.
    filled: u8,
}

impl Outboxes {
    fn new() -> Self {
        Outboxes {
            boxes: [FrameBox::new(); 5],
            filled: 0,
        }
    }

    fn push(&mut self, node: usize, f: CanFrame) {
        self.boxes[node].push(f);
        self.filled |= 1 << node;
    }
}

/// A recorded bus replayed onto the bus from its own node at the recorded times.
#[derive(Clone, Debug)]
struct Replay {
    node: NodeId,
    /// (bus time ns, frame), sorted by time.
    frames: Vec<(u64, CanFrame)>,
    next: usize,
    refused: u64,
}

/// Where the plant takes an external MCU's or ECU's output from: their status frames.
#[derive(Clone, Copy, Debug)]
struct ExternalDecode {
    mcu_status: MessageHandle,
    motor_torque: SignalHandle,
    mcu_state: SignalHandle,
    mcu_discharge: SignalHandle,
    ecu_status: MessageHandle,
    engine_torque: SignalHandle,
    engine_state: SignalHandle,
}

/// The emulated devices as they power up: what a key-on restarts them from (their code from
/// flash; the BMS's SOC estimate comes from its non-volatile memory).
#[derive(Clone, Debug)]
struct PowerOnImage {
    hcu: HcuNode,
    mcu: Mcu,
    ecu: Ecu,
    bms: Bms,
}

/// The hybrid minibus with its driver and the five nodes on one virtual bus.
pub struct CanLoop {
    /// The plant.
    pub plant: HybridPlant,
    driver: Driver,
    pedals: Pedals,
    /// The bus (500 kbit/s).
    pub bus: VirtualBus,
    ids: [NodeId; 5],
    inbox: [FrameBox; 5],
    outbox: Outboxes,
    /// The PLANT node.
    pub plant_node: PlantNode,
    /// The HCU node.
    pub hcu: HcuNode,
    /// The motor controller.
    pub mcu: Mcu,
    /// The engine ECU.
    pub ecu: Ecu,
    /// The BMS.
    pub bms: Bms,
    tick: u64,
    /// Fault for tests: from this time on the BMS's frames are dropped before the bus.
    pub drop_bms_from_ns: Option<u64>,
    /// The scenario's CAN faults, applied between the outboxes and the bus.
    pub faults: Option<FaultEngine>,
    monitor: Option<NodeId>,
    seen: Vec<Seen>,
    seen_lost: u64,
    tx_refused: u64,
    /// Nodes a real device plays (by node index; PLANT never): their emulation is not stepped
    /// and what they receive is discarded. Set with [`set_external`](Self::set_external).
    external: [bool; 5],
    /// The gateway to the bench's ports (real-time runs with external devices).
    pub gateway: Option<Gateway>,
    /// Bus time of the last frame from the ports sent by each node (by the DBC's senders).
    ext_last_ns: [Option<u64>; 5],
    ext_frames: [u64; 5],
    /// Frames from the ports with one of a node's identifiers that are not its DBC message
    /// ([`sender_of_frame`]), and the first of them.
    ext_not_its: [u64; 5],
    ext_first_not_its: [Option<CanFrame>; 5],
    /// Each DBC message and its sending node index.
    senders: Vec<(MessageHandle, usize)>,
    ext: ExternalDecode,
    replay: Option<Replay>,
    ext_motor_torque_nm: f64,
    /// Whether the external MCU's inverter switches, from its last `MCU_Status`.
    ext_inverter_switching: bool,
    /// An external MCU's `McuActiveDischarge`: its resistor across the plant's link.
    ext_active_discharge: bool,
    ext_engine: EngineCommand,
    /// [`VirtualBus::frames_delivered`] when `frames_in` last emptied the nodes' and the
    /// monitor's receive queues.
    delivered_when_drained: u64,
    /// Terminal 15 (the ignition line to the four emulated devices).
    ignition_on: bool,
    power_on: Box<PowerOnImage>,
    /// Copies of `power_on` for the run's key-ons, each swapped in at one (no allocation in
    /// the tick); the devices they replace stay here until the loop is dropped.
    spare_images: Vec<PowerOnImage>,
    spares_used: usize,
    /// A key-on happened before this tick's `frames_in`: what the bus delivers in it was sent
    /// by the devices before their power-up.
    powered_up: bool,
}

impl CanLoop {
    /// The loop over the given vehicle, start state and strategy tuning. The BMS starts from the
    /// plant's start SOC (a BMS remembers its estimate over key-off).
    pub fn new(
        params: HybridParams,
        init: HybridInit,
        strategy: StrategyParams,
    ) -> Result<Self, DeviceError> {
        let net = Network::minibus()?;
        let mut bus = VirtualBus::new(BusConfig::default());
        let mut ids = [NodeId(0); 5];
        for (id, name) in ids.iter_mut().zip(NODE_NAMES) {
            *id = bus
                .attach(name)
                .map_err(|e| DeviceError::InvalidParams(format!("bus: {e}")))?;
        }
        let driver = Driver::new(
            DriverParams::default(),
            params.vehicle.clone(),
            strategy.pedal_map,
        );
        let (st, ecu_st) = (net.message("MCU_Status")?, net.message("ECU_Status")?);
        let ext = ExternalDecode {
            mcu_status: st.handle,
            motor_torque: st.signal("MotorTorqueActual")?,
            mcu_state: st.signal("McuState")?,
            mcu_discharge: st.signal("McuActiveDischarge")?,
            ecu_status: ecu_st.handle,
            engine_torque: ecu_st.signal("EngineTorqueActual")?,
            engine_state: ecu_st.signal("EngineState")?,
        };
        let senders = net
            .messages()
            .iter()
            .filter_map(|m| {
                let node = NODE_NAMES.iter().position(|n| *n == m.sender)?;
                Some((m.handle, node))
            })
            .collect();
        let mcu_params = McuParams {
            motor: params.motor.clone(),
            ..McuParams::default()
        };
        let hcu = HcuNode::new(HcuParams::default(), strategy, &params, &net)?;
        let mcu = Mcu::new(mcu_params, &net)?;
        let ecu = Ecu::new(EcuParams::default(), &net)?;
        let bms = Bms::new(BmsParams::default().with_initial_soc(init.soc), &net)?;
        let mut sim = CanLoop {
            plant_node: PlantNode::new(init.gear, &net)?,
            // Key-on: the contactor open and the DC link discharged; the BMS precharges and
            // closes it (`PlantNode`'s module documentation).
            plant: HybridPlant::new(
                params,
                HybridInit {
                    main_contactor_closed: false,
                    ..init.held_on_brake(driver.standstill_brake_nm())
                },
                TICK_S,
            ),
            driver,
            pedals: Pedals::default(),
            bus,
            ids,
            inbox: [FrameBox::new(); 5],
            outbox: Outboxes::new(),
            tick: 0,
            drop_bms_from_ns: None,
            faults: None,
            monitor: None,
            seen: Vec::new(),
            seen_lost: 0,
            tx_refused: 0,
            external: [false; 5],
            gateway: None,
            ext_last_ns: [None; 5],
            ext_frames: [0; 5],
            ext_not_its: [0; 5],
            ext_first_not_its: [None; 5],
            senders,
            ext,
            replay: None,
            ext_motor_torque_nm: 0.0,
            ext_inverter_switching: false,
            ext_active_discharge: false,
            ext_engine: EngineCommand::default(),
            delivered_when_drained: 0,
            ignition_on: true,
            powered_up: false,
            spare_images: Vec::new(),
            spares_used: 0,
            power_on: Box::new(PowerOnImage {
                hcu: hcu.clone(),
                mcu: mcu.clone(),
                ecu: ecu.clone(),
                bms: bms.clone(),
            }),
            hcu,
            mcu,
            ecu,
            bms,
        };
        sim.filter_rx()?;
        Ok(sim)
    }

    /// Gives each node's bus queue an acceptance filter of the messages it reads, so that
    /// `frames_in` copies a frame only into the inboxes of the nodes that read it (the devices
    /// pass over every other identifier; the listen-only monitor and the gateway stay unfiltered).
    /// PLANT also receives `MCU_Status` and `ECU_Status`, from which the plant takes an external
    /// MCU's or ECU's output. Set-up; allocates.
    fn filter_rx(&mut self) -> Result<(), DeviceError> {
        let key = |m: MessageHandle| (m.id, m.extended);
        let [driveline_cmd, bms_state] = self.plant_node.received_messages();
        let plant = [
            driveline_cmd,
            bms_state,
            self.ext.mcu_status,
            self.ext.ecu_status,
        ];
        let filters: [(usize, &[MessageHandle]); 5] = [
            (PLANT, &plant),
            (HCU, &self.hcu.received_messages()),
            (MCU, &self.mcu.received_messages()),
            (ECU, &[self.ecu.command_message()]),
            (BMS, &[self.bms.sense_message()]),
        ];
        for (node, messages) in filters {
            self.bus
                .set_rx_filter(self.ids[node], messages.iter().copied().map(key))
                .map_err(|e| DeviceError::InvalidParams(format!("bus: {e}")))?;
        }
        Ok(())
    }

    /// Makes node `node` (HCU, MCU, ECU or BMS; not PLANT) external or emulated again. An
    /// external node's emulation is not stepped: its frames come from the gateway's ports. With
    /// the MCU or ECU external, the plant takes the motor torque from `MCU_Status`
    /// (`MotorTorqueActual`) and the engine's state and torque from `ECU_Status`.
    pub fn set_external(&mut self, node: usize, external: bool) {
        if node != PLANT && node < self.external.len() {
            self.external[node] = external;
        }
    }

    /// Takes the emulated devices as they are now for what a key-on restarts them from: call
    /// after changing their set-up (test switches) before the run starts, with the number of
    /// key-ons the run will have, so that each swaps in a copy made now instead of cloning in
    /// the tick. [`CanLoop::new`] takes them as built, with no copy. Set-up; allocates.
    pub fn keep_power_on_image(&mut self, key_ons: usize) {
        *self.power_on = PowerOnImage {
            hcu: self.hcu.clone(),
            mcu: self.mcu.clone(),
            ecu: self.ecu.clone(),
            bms: self.bms.clone(),
        };
        self.spare_images = vec![(*self.power_on).clone(); key_ons];
        self.spares_used = 0;
    }

    /// Terminal 15, the ignition line to the emulated HCU, MCU, ECU and BMS (read before the
    /// next tick's steps). Off, each runs its shutdown and then sleeps (its step does nothing
    /// and sends nothing; what it received goes with its inbox). Back on, each is restarted from its
    /// power-on state ([`keep_power_on_image`](Self::keep_power_on_image)), the BMS with what
    /// its non-volatile memory kept ([`Bms::memory`]: its SOC estimate, a weld), and the PLANT
    /// node takes their counters as starting again. The PLANT node (the bench) and the plant
    /// are not switched. A key-on swaps in a copy of the image
    /// made at set-up; beyond the key-ons set up for, it clones the image (allocates).
    pub fn set_ignition(&mut self, on: bool) {
        if on == self.ignition_on {
            return;
        }
        self.ignition_on = on;
        if on {
            let memory = self.bms.memory();
            if let Some(img) = self.spare_images.get_mut(self.spares_used) {
                std::mem::swap(&mut self.hcu, &mut img.hcu);
                std::mem::swap(&mut self.mcu, &mut img.mcu);
                std::mem::swap(&mut self.ecu, &mut img.ecu);
                std::mem::swap(&mut self.bms, &mut img.bms);
                self.spares_used += 1;
            } else {
                // More key-ons than set up for: cloned here (allocates).
                let img = &*self.power_on;
                self.hcu.clone_from(&img.hcu);
                self.mcu.clone_from(&img.mcu);
                self.ecu.clone_from(&img.ecu);
                self.bms.clone_from(&img.bms);
            }
            self.bms.power_up_with(memory);
            // What they received before their power-up, and their transmit queues, go with
            // their power. What they sent before it and no node has read yet is dropped too,
            // with the frame still on the wire (`frames_in`, after the next delivery), so that
            // the PLANT node's guards and the new devices' take the new devices' first frames as
            // the first (found by review: a key-on within an after-run had the PLANT node reject
            // the new HCU's first command).
            for node in [HCU, MCU, ECU, BMS] {
                self.inbox[node].len = 0;
                let _ = self.bus.drop_tx(self.ids[node]);
            }
            self.powered_up = true;
            tracing::debug!(tick = self.tick, "key-on: the emulated devices power up");
        } else {
            self.hcu.set_ignition(false);
            self.mcu.set_ignition(false);
            self.ecu.set_ignition(false);
            self.bms.set_ignition(false);
            tracing::debug!(tick = self.tick, "key-off");
        }
    }

    /// The ignition line is on.
    pub fn ignition_on(&self) -> bool {
        self.ignition_on
    }

    /// Attaches a `REPLAY` node that queues `frames` (bus time ns from the start of the run,
    /// frame; sorted here) on the bus at their times, at the end of the tick they fall in.
    /// Set-up; allocates.
    pub fn attach_replay(&mut self, mut frames: Vec<(u64, CanFrame)>) -> Result<(), DeviceError> {
        let node = self
            .bus
            .attach("REPLAY")
            .map_err(|e| DeviceError::InvalidParams(format!("bus: {e}")))?;
        frames.sort_by_key(|(t, _)| *t);
        self.replay = Some(Replay {
            node,
            frames,
            next: 0,
            refused: 0,
        });
        Ok(())
    }

    /// The node (index) whose DBC message `frame` is, if it is one exactly
    /// ([`sender_of_frame`]): what tells that an external device is there.
    pub fn sender_of(&self, frame: &CanFrame) -> Option<usize> {
        match sender_of_frame(&self.senders, frame) {
            Some(DbcSender::Its(node)) => Some(node),
            _ => None,
        }
    }

    /// Frames the ports delivered from node `node` (its DBC messages, [`sender_of_frame`]).
    pub fn external_frames(&self, node: usize) -> u64 {
        self.ext_frames.get(node).copied().unwrap_or(0)
    }

    /// Frames the ports delivered with one of node `node`'s identifiers that are not its DBC
    /// message (an extended identifier for a standard one, a remote frame, another DLC): they
    /// do not count as the device being there. With the first of them, to show.
    pub fn external_not_its(&self, node: usize) -> (u64, Option<CanFrame>) {
        (
            self.ext_not_its.get(node).copied().unwrap_or(0),
            self.ext_first_not_its.get(node).copied().flatten(),
        )
    }

    /// Bus time of the last frame a port delivered from node `node` (by the DBC's sender of
    /// its identifier), if any.
    pub fn external_last_ns(&self, node: usize) -> Option<u64> {
        self.ext_last_ns.get(node).copied().flatten()
    }

    /// Attaches a listen-only monitor node (`LOG`, it never transmits) whose frames
    /// [`seen`](Self::seen) returns: what a logger on the bus records. Set-up; allocates.
    pub fn attach_monitor(&mut self) -> Result<(), DeviceError> {
        let id = self
            .bus
            .attach("LOG")
            .map_err(|e| DeviceError::InvalidParams(format!("bus: {e}")))?;
        self.monitor = Some(id);
        self.seen = Vec::with_capacity(MONITOR_FRAMES);
        Ok(())
    }

    /// Frames the monitor received since the last [`clear_seen`](Self::clear_seen).
    pub fn seen(&self) -> &[Seen] {
        &self.seen
    }

    /// [`seen`](Self::seen) with the fault engine beside it, to ask which frames it touched.
    pub fn seen_with_faults(&mut self) -> (&[Seen], Option<&mut FaultEngine>) {
        (&self.seen, self.faults.as_mut())
    }

    /// Forgets the monitor's frames (after the runner logged them).
    pub fn clear_seen(&mut self) {
        self.seen.clear();
    }

    /// Monitor frames lost (its buffer full between two drains).
    pub fn seen_lost(&self) -> u64 {
        self.seen_lost
    }

    /// The pedals the driver is pressing.
    pub fn pedals(&self) -> Pedals {
        self.pedals
    }

    /// Frames lost: inbox or outbox full, or refused by the bus.
    pub fn frames_lost(&self) -> u64 {
        self.tx_refused
            + self
                .inbox
                .iter()
                .chain(self.outbox.boxes.iter())
                .map(|b| b.overflow)
                .sum::<u64>()
    }

    /// Tick order 1: the bus advances to `tick`; received frames go to the inboxes.
    pub fn frames_in(&mut self, tick: u64) {
        // Frames that came on the ports during the last tick go on the bus at its present time
        // (the last tick's end), so that the emulated nodes have them after this advance.
        let t_ns = tick * TICK_NS;
        if let Some(gw) = self.gateway.as_mut() {
            let (senders, last, count) =
                (&self.senders, &mut self.ext_last_ns, &mut self.ext_frames);
            let (not_its, first_not_its) = (&mut self.ext_not_its, &mut self.ext_first_not_its);
            let faults = &mut self.faults;
            gw.ports_to_bus(
                &mut self.bus,
                &mut |f: &CanFrame| match sender_of_frame(senders, f) {
                    Some(DbcSender::Its(node)) => {
                        last[node] = Some(t_ns);
                        count[node] += 1;
                    }
                    Some(DbcSender::NotIts(node)) => {
                        not_its[node] += 1;
                        first_not_its[node].get_or_insert(*f);
                    }
                    None => {}
                },
                &mut |port, f| faults.as_mut().map_or(1, |fe| fe.on_port_rx(t_ns, port, f)),
            );
        }
        self.bus.advance(t_ns);
        if self.bus.frames_delivered() != self.delivered_when_drained {
            self.drain_nodes();
            self.delivered_when_drained = self.bus.frames_delivered();
        }
        if std::mem::take(&mut self.powered_up) {
            // Sent before the key-on, read by no node yet (and the frame that was on the wire,
            // delivered now): only the PLANT node's frames are kept, it was not powered down.
            let senders = &self.senders;
            for b in &mut self.inbox {
                b.retain(|f| sender_of_frame(senders, f) == Some(DbcSender::Its(PLANT)));
            }
            self.plant_node.devices_powered_up();
        }
        if let Some(gw) = self.gateway.as_mut() {
            gw.bus_to_ports(&mut self.bus, plant_rt::executive::monotonic_ns());
        }
    }

    /// The frames the nodes and the monitor received go to the inboxes and to `seen`, leaving
    /// their receive queues empty. Called only when the bus delivered a frame since the last
    /// call (`frames_in`): otherwise every queue is still empty and there is nothing to move
    /// (no frame was delivered in 3 to 4 ticks of 10).
    fn drain_nodes(&mut self) {
        for i in 0..self.ids.len() {
            if i == PLANT && (self.external[MCU] || self.external[ECU]) {
                // The plant also reads an external MCU's or ECU's status (needs `self`).
                while let Ok(Some(f)) = self.bus.receive(self.ids[i]) {
                    self.inbox[i].push(f.frame);
                    self.take_external_status(&f.frame);
                }
            } else if self.external[i] {
                // A real device plays the node: what its emulation would read is discarded.
                let _ = self.bus.drain_rx(self.ids[i], |_| {});
            } else {
                let inbox = &mut self.inbox[i];
                let _ = self.bus.drain_rx(self.ids[i], |f| inbox.push(f.frame));
            }
        }
        if let Some(m) = self.monitor {
            while let Ok(Some(f)) = self.bus.receive(m) {
                if self.seen.len() < self.seen.capacity() {
                    self.seen.push(Seen {
                        t_ns: f.t_ns,
                        frame: f.frame,
                    });
                } else {
                    self.seen_lost += 1;
                }
            }
        }
    }

    fn take_external_status(&mut self, f: &CanFrame) {
        let x = self.ext;
        let d = &f.payload_bytes();
        if self.external[MCU] && x.mcu_status.matches(f) && f.len >= x.mcu_status.dlc {
            self.ext_motor_torque_nm = decode(d, x.motor_torque);
            // A state the DBC does not define is taken as not switching, unless torque flows.
            let state = McuState::from_raw(decode(d, x.mcu_state).round() as u8);
            self.ext_inverter_switching =
                inverter_switching(state.unwrap_or(McuState::Off), self.ext_motor_torque_nm);
            self.ext_active_discharge = decode(d, x.mcu_discharge) >= 0.5;
        } else if self.external[ECU] && x.ecu_status.matches(f) && f.len >= x.ecu_status.dlc {
            let state = decode(d, x.engine_state).round() as u8;
            self.ext_engine = EngineCommand {
                // Cranking (1) or running (2).
                run: state == 1 || state == 2,
                torque_nm: decode(d, x.engine_torque).max(0.0),
            };
        }
    }

    /// Tick order 2, PLANT: the driver decides, the PLANT node sends the sensors.
    pub fn step_plant_node(&mut self, input: DriverInput, env: &Environment) {
        let dt = TICK_S * CONTROL_PERIOD_TICKS as f64;
        let s = *self.plant.sensors();
        self.pedals = match input {
            DriverInput::Track {
                target_m_s,
                target_ahead_m_s,
            } => self.driver.step(
                target_m_s,
                target_ahead_m_s,
                s.vehicle_speed_m_s,
                env.grade_pct,
                dt,
            ),
            DriverInput::Pedals(p) => p,
        };
        let out = &mut self.outbox;
        self.plant_node
            .step(&s, self.pedals, self.inbox[PLANT].slice(), &mut |f| {
                out.push(PLANT, f)
            });
        self.inbox[PLANT].len = 0;
    }

    /// Tick order 2, HCU.
    pub fn step_hcu(&mut self, tick: u64) {
        let out = &mut self.outbox;
        self.hcu
            .step(tick * TICK_NS, self.inbox[HCU].slice(), &mut |f| {
                out.push(HCU, f)
            });
        self.inbox[HCU].len = 0;
    }

    /// Tick order 2, MCU (measurements from the plant first).
    pub fn step_mcu(&mut self, tick: u64) {
        let s = self.plant.sensors();
        let v = s.hv_link_voltage_v;
        let i_dc = if v > 1.0 { s.motor_dc_power_w / v } else { 0.0 };
        self.mcu.set_measurements(
            s.motor_speed_rad_s,
            v,
            i_dc,
            s.motor_winding_temp_c,
            s.motor_inverter_temp_c,
        );
        let out = &mut self.outbox;
        self.mcu
            .step(tick * TICK_NS, self.inbox[MCU].slice(), &mut |f| {
                out.push(MCU, f)
            });
        self.inbox[MCU].len = 0;
    }

    /// Tick order 2, ECU (measurements from the plant first).
    pub fn step_ecu(&mut self, tick: u64) {
        let s = self.plant.sensors();
        self.ecu.set_measurements(
            s.engine_speed_rad_s,
            s.engine_torque_nm,
            s.fuel_rate_kg_s,
            s.engine_state,
        );
        let out = &mut self.outbox;
        self.ecu
            .step(tick * TICK_NS, self.inbox[ECU].slice(), &mut |f| {
                out.push(ECU, f)
            });
        self.inbox[ECU].len = 0;
    }

    /// Tick order 2, BMS.
    pub fn step_bms(&mut self, tick: u64) {
        let out = &mut self.outbox;
        self.bms
            .step(tick * TICK_NS, self.inbox[BMS].slice(), &mut |f| {
                out.push(BMS, f)
            });
        self.inbox[BMS].len = 0;
    }

    /// Tick order 3: the plant steps 1 ms on the MCU's torque and inverter state (its controller
    /// loss is paid only while the inverter switches), the ECU's engine command and the HCU's
    /// driveline command.
    pub fn step_plant(&mut self, env: &Environment) {
        let (torque, switching, discharge) = if self.external[MCU] {
            (
                self.ext_motor_torque_nm,
                self.ext_inverter_switching,
                self.ext_active_discharge,
            )
        } else {
            let t = self.mcu.torque_output_nm();
            (
                t,
                inverter_switching(self.mcu.state(), t),
                self.mcu.active_discharge(),
            )
        };
        let engine = if self.external[ECU] {
            self.ext_engine
        } else {
            self.ecu.engine_command()
        };
        let cmd = self
            .plant_node
            .command(torque, switching, discharge, engine);
        self.plant.step(&cmd, env);
    }

    /// Tick order 4: every outbox goes on the bus through the CAN faults (the BMS's dropped
    /// while the test switch is set), then what a completed `reorder` group releases.
    pub fn frames_out(&mut self, tick: u64) {
        let t_ns = tick * TICK_NS;
        let drop_bms = self.drop_bms_from_ns.is_some_and(|t| t_ns >= t);
        if let Some(fe) = self.faults.as_mut() {
            self.tx_refused += fe.before_tx(t_ns, &mut self.bus, &self.ids);
        }
        // Only the outboxes pushed to since the last tick, in node order; the others are empty.
        let mut filled = std::mem::take(&mut self.outbox.filled);
        while filled != 0 {
            let i = filled.trailing_zeros() as usize;
            filled &= filled - 1;
            let id = &self.ids[i];
            let b = &mut self.outbox.boxes[i];
            if !(i == BMS && drop_bms) {
                match self.faults.as_mut() {
                    Some(fe) => {
                        for f in &b.frames[..b.len] {
                            let mut f = *f;
                            for _ in 0..fe.on_tx(t_ns, i, &mut f) {
                                if self.bus.queue(*id, &f).is_err() {
                                    self.tx_refused += 1;
                                }
                            }
                        }
                    }
                    // Without CAN faults each frame goes on the bus once, as it is: the whole
                    // outbox in one call, the node looked up once.
                    None => self.tx_refused += self.bus.queue_frames(*id, &b.frames[..b.len]),
                }
            }
            b.len = 0;
        }
        if let Some(fe) = self.faults.as_mut() {
            self.tx_refused += fe.after_tx(t_ns, &mut self.bus, &self.ids);
        }
        if let Some(r) = self.replay.as_mut() {
            while let Some(&(t, f)) = r.frames.get(r.next) {
                if t > t_ns {
                    break;
                }
                if self.bus.queue(r.node, &f).is_err() {
                    r.refused += 1;
                }
                r.next += 1;
            }
        }
    }

    /// One whole 1 ms tick in the order above (what the executive tasks do one by one).
    pub fn step(&mut self, input: DriverInput, env: &Environment) {
        let k = self.tick;
        self.frames_in(k);
        let due = |node: usize| is_due(CONTROL_PERIOD_TICKS as u32, PHASE_TICKS[node], k);
        if due(PLANT) {
            self.step_plant_node(input, env);
        }
        let external = self.external;
        let due = |node: usize| due(node) && !external[node];
        if due(HCU) {
            self.step_hcu(k);
        }
        if due(MCU) {
            self.step_mcu(k);
        }
        if due(ECU) {
            self.step_ecu(k);
        }
        if due(BMS) {
            self.step_bms(k);
        }
        self.step_plant(env);
        self.frames_out(k);
        self.tick += 1;
    }
}

/// The world of a lockstep or real-time run of the CAN loop: the minibus, its bus and its cycle.
pub struct CanCycleWorld {
    /// Plant, driver, bus and nodes.
    pub sim: CanLoop,
    /// The cycle the driver follows.
    pub cycle: crate::cycles::DriveCycle,
    /// Road and weather.
    pub env: Environment,
}

impl CanCycleWorld {
    /// The paper's minibus on `cycle` (embedded parameters, default start state and strategy).
    pub fn minibus(cycle: crate::cycles::DriveCycle) -> Self {
        CanCycleWorld {
            sim: CanLoop::new(
                HybridParams::minibus(),
                HybridInit::default(),
                StrategyParams::default(),
            )
            .expect("the embedded minibus network sets up every node"),
            cycle,
            env: Environment::default(),
        }
    }
}

impl plant_rt::executive::StateHash for CanCycleWorld {
    fn hash_state(&self, h: &mut plant_rt::executive::Fnv1a) {
        self.sim.plant.hash_state(h);
        for x in [
            self.sim.mcu.torque_output_nm(),
            self.sim.bms.dcl_a(),
            self.sim.bms.ccl_a(),
            self.sim.bus.frames_on_bus() as f64,
        ] {
            x.hash_state(h);
        }
    }
}

/// One step of the CAN loop's tick as an executive task.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanLoopStage {
    /// Frames from the bus into the inboxes (every tick).
    FramesIn,
    /// The driver and the PLANT node (10 ms, phase 0).
    Plant,
    /// The HCU (10 ms, phase 1).
    Hcu,
    /// The MCU (10 ms, phase 2).
    Mcu,
    /// The ECU (10 ms, phase 3).
    Ecu,
    /// The BMS (10 ms, phase 5).
    Bms,
    /// The plant step (every tick).
    PlantStep,
    /// Outboxes onto the bus (every tick).
    FramesOut,
}

/// A stage of the CAN loop as an executive task.
pub struct CanLoopTask(pub CanLoopStage);

impl CanLoopTask {
    /// The whole CAN loop, in tick order.
    pub fn all() -> Vec<Box<dyn Task<CanCycleWorld>>> {
        STAGES
            .into_iter()
            .map(|s| Box::new(CanLoopTask(s)) as Box<dyn Task<CanCycleWorld>>)
            .collect()
    }

    fn node(&self) -> Option<usize> {
        match self.0 {
            CanLoopStage::Plant => Some(PLANT),
            CanLoopStage::Hcu => Some(HCU),
            CanLoopStage::Mcu => Some(MCU),
            CanLoopStage::Ecu => Some(ECU),
            CanLoopStage::Bms => Some(BMS),
            _ => None,
        }
    }
}

/// The stages of the CAN loop's tick, in tick order ([`CanLoopTask::all`]).
const STAGES: [CanLoopStage; 8] = {
    use CanLoopStage::*;
    [FramesIn, Plant, Hcu, Mcu, Ecu, Bms, PlantStep, FramesOut]
};

/// The node stage whose phase is each tick of the 10 ms period (`None`: no node's).
const NODE_STAGE_AT_PHASE: [Option<CanLoopStage>; CONTROL_PERIOD_TICKS as usize] = {
    let nodes = [
        (PLANT, CanLoopStage::Plant),
        (HCU, CanLoopStage::Hcu),
        (MCU, CanLoopStage::Mcu),
        (ECU, CanLoopStage::Ecu),
        (BMS, CanLoopStage::Bms),
    ];
    let mut table = [None; CONTROL_PERIOD_TICKS as usize];
    let mut i = 0;
    while i < nodes.len() {
        let phase = PHASE_TICKS[nodes[i].0] as usize;
        // Distinct phases below the period: one node a tick at most.
        assert!(phase < CONTROL_PERIOD_TICKS as usize && table[phase].is_none());
        table[phase] = Some(nodes[i].1);
        i += 1;
    }
    table
};

/// The whole CAN loop as one executive task: every tick, the stages of [`CanLoopTask::all`] in
/// the same order, each on the ticks its task is due, by the same [`CanLoopTask::step`]. A
/// node's task (period 10 ticks, phase `p` below 10) is due on the ticks with `tick % 10 == p`
/// ([`is_due`]), and the phases differ, so each tick steps at most one node: the one
/// [`NODE_STAGE_AT_PHASE`] names. The same tick as the eight tasks, without the executive's
/// walk over eight task slots and eight indirect calls a tick; `bench perf` registers it (the
/// test `the_fused_task_is_the_eight_tasks_tick_by_tick` compares the two).
pub struct CanLoopTickTask;

impl Task<CanCycleWorld> for CanLoopTickTask {
    fn name(&self) -> &str {
        "can-loop"
    }

    fn step(&mut self, tick: u64, w: &mut CanCycleWorld) {
        CanLoopTask(CanLoopStage::FramesIn).step(tick, w);
        if let Some(node) = NODE_STAGE_AT_PHASE[(tick % CONTROL_PERIOD_TICKS) as usize] {
            CanLoopTask(node).step(tick, w);
        }
        CanLoopTask(CanLoopStage::PlantStep).step(tick, w);
        CanLoopTask(CanLoopStage::FramesOut).step(tick, w);
    }
}

impl Task<CanCycleWorld> for CanLoopTask {
    fn name(&self) -> &str {
        match self.0 {
            CanLoopStage::FramesIn => "can-frames-in",
            CanLoopStage::Plant => "can-plant-node",
            CanLoopStage::Hcu => "can-hcu",
            CanLoopStage::Mcu => "can-mcu",
            CanLoopStage::Ecu => "can-ecu",
            CanLoopStage::Bms => "can-bms",
            CanLoopStage::PlantStep => "can-plant-step",
            CanLoopStage::FramesOut => "can-frames-out",
        }
    }

    fn period_ticks(&self) -> u32 {
        match self.node() {
            Some(_) => CONTROL_PERIOD_TICKS as u32,
            None => 1,
        }
    }

    fn phase_ticks(&self) -> u32 {
        self.node().map_or(0, |n| PHASE_TICKS[n])
    }

    // Inlined into `CanLoopTickTask::step`, where three of its four stages are constants and
    // the `match` folds away: called out of line, its jump table's indirect jump, to a
    // different stage four times a tick, drew a third of this function's perf samples.
    #[inline(always)]
    fn step(&mut self, tick: u64, w: &mut CanCycleWorld) {
        match self.0 {
            CanLoopStage::FramesIn => w.sim.frames_in(tick),
            CanLoopStage::Plant => {
                let t = tick as f64 * TICK_S;
                let preview = DriverParams::default().preview_s;
                let input = DriverInput::Track {
                    target_m_s: w.cycle.speed_m_s(t),
                    target_ahead_m_s: w.cycle.speed_m_s(t + preview),
                };
                let env = w.env;
                w.sim.step_plant_node(input, &env);
            }
            CanLoopStage::Hcu => w.sim.step_hcu(tick),
            CanLoopStage::Mcu => w.sim.step_mcu(tick),
            CanLoopStage::Ecu => w.sim.step_ecu(tick),
            CanLoopStage::Bms => w.sim.step_bms(tick),
            CanLoopStage::PlantStep => {
                let env = w.env;
                w.sim.step_plant(&env);
            }
            CanLoopStage::FramesOut => w.sim.frames_out(tick),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_rt::executive::ExecutiveBuilder;
    use plant_rt::test_rng::Xorshift64;

    /// The state hash after every tick of a lockstep run of the first 200 s of the NEDC, with
    /// the given tasks, and the plant's sensors at the end.
    fn hashes_with(
        tasks: Vec<Box<dyn Task<CanCycleWorld>>>,
    ) -> (Vec<u64>, plant_rt::hybrid::HybridSensors) {
        const TICKS: u64 = 200_000;
        let cycle = crate::cycles::DriveCycle::named("nedc_100").unwrap();
        let mut exec = ExecutiveBuilder::new(CanCycleWorld::minibus(cycle))
            .tasks(tasks)
            .end_tick(TICKS)
            .hash_each_tick(TICKS as usize)
            .build()
            .unwrap();
        exec.run().unwrap();
        let sensors = *exec.world().sim.plant.sensors();
        (exec.tick_hashes().to_vec(), sensors)
    }

    #[test]
    fn the_fused_schedule_is_the_executive_rule_for_every_stage() {
        for tick in 0..1_000u64 {
            for stage in STAGES {
                let task = CanLoopTask(stage);
                let rule = is_due(task.period_ticks(), task.phase_ticks(), tick);
                let fused = match task.node() {
                    None => true,
                    Some(_) => {
                        NODE_STAGE_AT_PHASE[(tick % CONTROL_PERIOD_TICKS) as usize] == Some(stage)
                    }
                };
                assert_eq!(rule, fused, "{stage:?} at tick {tick}");
            }
        }
    }

    #[test]
    fn the_fused_task_is_the_eight_tasks_tick_by_tick() {
        let (staged, staged_end) = hashes_with(CanLoopTask::all());
        let (fused, fused_end) = hashes_with(vec![Box::new(CanLoopTickTask)]);
        assert_eq!(staged.len(), 200_000);
        assert_eq!(staged, fused);
        // The run went somewhere: the bus carried frames and the minibus moved.
        assert!(staged_end.distance_m > 100.0, "{}", staged_end.distance_m);
        assert_eq!(format!("{staged_end:?}"), format!("{fused_end:?}"));
    }

    #[test]
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
    fn the_filled_mask_names_exactly_the_outboxes_holding_frames() {
        // Random pushes (none, a few, past a box's capacity) into random boxes: the boxes
        // `frames_out` visits from the mask, in its order, are the ones the loop over all five
        // boxes that it replaced found non-empty.
        let mut rng = Xorshift64::new(0x6A09_E667_F3BC_C908);
        let mut out = Outboxes::new();
        for _ in 0..5_000 {
            for _ in 0..rng.next_u64() % 4 {
                let x = rng.next_u64();
                let node = (x % 5) as usize;
                let count = if x % 17 == 0 { 70 } else { (x >> 8) % 4 };
                for k in 0..count {
                    out.push(node, CanFrame::standard(k as u32, &[]));
                }
            }
            let reference: Vec<usize> = (0..5).filter(|&i| out.boxes[i].len != 0).collect();
            let mut visited = Vec::new();
            let mut filled = std::mem::take(&mut out.filled);
            while filled != 0 {
                let i = filled.trailing_zeros() as usize;
                filled &= filled - 1;
                visited.push(i);
                out.boxes[i].len = 0;
            }
            assert_eq!(visited, reference);
            assert!(out.boxes.iter().all(|b| b.len == 0));
        }
    }
}
