//! The PLANT node: the bench's sensors and actuators on the bus.
//!
//! Sends `PLANT_Vehicle` (0x200), `PLANT_Shafts` (0x201) and `PLANT_PackSense` (0x202), all every
//! 10 ms, from the plant's [`HybridSensors`] and the driver model's pedals; receives
//! `HCU_DrivelineCmd` (0x112, counter and checksum checked by [`RxGuard`]) and turns it into the
//! plant's gear, clutch, planetary-brake and friction-brake commands. The motor torque and the
//! engine command do not come through this node: they are what the MCU applies
//! ([`crate::mcu::Mcu::torque_output_nm`]) and what the ECU asks of the engine
//! ([`crate::ecu::Ecu::engine_command`]); [`PlantNode::command`] joins the three.
//!
//! - Until the first accepted `HCU_DrivelineCmd` the driveline command is the start state: the
//!   start gear and the sun brake engaged (pure electric at rest), no friction brake.
//! - The last accepted command holds when commands stop (the actuators stay where they are; the
//!   MCU and ECU watchdogs take the torques away).
//! - `GearActual` is the gear engaged and locked, 0 (Neutral) while shifting.
//! - **Main contactor**: the contactor's coils follow `BMS_State.ContactorState` (0x1A0,
//!   counter and checksum checked): Precharge precharges the DC link, Closed connects the pack,
//!   Open, Welded and Fault tell it to open ([`plant_rt::hv_bus`]; a BMS that reports Welded has
//!   tried to open it). A real BMS drives the contactor coils by wire; the bench has no such
//!   wire, so it takes what the BMS reports it drives. It is open at key-on, until the first
//!   accepted `BMS_State`; it holds its position when the frames stop (the coils stay as the BMS
//!   left them) or carry a value outside the DBC's table.
//! - **Contact faults** ([`PlantNode::set_contact_fault`]): the contacts may not do what the
//!   coils are told: open whatever they are told, or welded closed
//!   ([`plant_rt::hv_bus::contacts`]). The plant gets the contacts' position
//!   ([`PlantNode::main_contactor`]); the BMS learns of the fault only through what it senses.
//! - **Link voltage**: `PLANT_PackSense.LinkVoltageSensed` is the DC-link voltage on the load side
//!   of the contactor ([`HybridSensors::hv_link_voltage_v`]); the BMS judges its precharge on it.
//! - **Sensor faults** ([`PlantNode::set_sensor_override`]): `PLANT_PackSense` carries what the
//!   pack current and temperature sensors read; by default the plant's truth, under a plant-side
//!   sensor fault (offset, stuck) the faulty reading the scenario runner computes. The BMS senses
//!   the pack only through this message, so it (and through its SOC and limits the HCU) reacts
//!   as to a bad sensor.

use plant_rt::driveline::RowState;
use plant_rt::driver::Pedals;
use plant_rt::engine::EngineCommand;
use plant_rt::hv_bus::{contacts, ContactFault, MainContactor};
use plant_rt::hybrid::{HybridCommand, HybridSensors};
use plant_rt::units::{m_s_to_kmh, rad_s_to_rpm};

use crate::bms::ContactorState;
use crate::dbc::{decode, encode, EncodeMemo, MessageHandle, Network, SignalHandle};
use crate::device::{DeviceError, RxGuard, TxMessage};
use crate::frame::CanFrame;

/// Pack sensor readings that replace the plant's truth in `PLANT_PackSense` (plant-side sensor
/// faults); `None` sends the truth.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorOverride {
    /// `PackCurrentSensed`, A (positive = discharge).
    pub pack_current_a: Option<f64>,
    /// `PackTempSensed`, degC.
    pub pack_temp_c: Option<f64>,
}

/// The driveline part of the plant's command, as the HCU sent it.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct DrivelineCommand {
    /// Gear request (0 neutral, 1..3).
    pub gear: u8,
    /// Engine clutch engaged.
    pub clutch_engage: bool,
    /// Clutch torque while slipping; 0 = full capacity.
    pub clutch_torque_limit_nm: f64,
    /// Sun brake engaged.
    pub sun_brake_engage: bool,
    /// Ring brake engaged.
    pub ring_brake_engage: bool,
    /// Friction brake torque at the wheels.
    pub friction_brake_nm: f64,
}

/// The handles the node uses at every step besides those in its [`EncodeMemo`]s.
#[derive(Clone, Copy, Debug)]
struct Signals {
    pack_v: SignalHandle,
    pack_i: SignalHandle,
    pack_t: SignalHandle,
    link_v: SignalHandle,
    c_gear: SignalHandle,
    c_clutch: SignalHandle,
    c_sun: SignalHandle,
    c_ring: SignalHandle,
    c_friction: SignalHandle,
    c_clutch_limit: SignalHandle,
    contactor: SignalHandle,
}

/// The PLANT node. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct PlantNode {
    cmd_guard: RxGuard,
    bms_state_guard: RxGuard,
    /// What the coils are told (from `BMS_State`).
    told: MainContactor,
    /// The contacts' position: `told` under [`PlantNode::set_contact_fault`]'s fault.
    contactor: MainContactor,
    contact_fault: Option<ContactFault>,
    /// The weld's state ([`plant_rt::hv_bus::contacts`]).
    fused: bool,
    sig: Signals,
    vehicle: TxMessage,
    shafts: TxMessage,
    pack: TxMessage,
    steps: u64,
    cmd: DrivelineCommand,
    sensed: SensorOverride,
    /// `PLANT_Vehicle`: speed, accelerator, brake, gear, clutch, sun brake, ring brake, grade.
    vehicle_memo: EncodeMemo<8>,
    /// `PLANT_Shafts`: sun, ring, carrier.
    shafts_memo: EncodeMemo<3>,
}

fn row_state(r: RowState) -> u8 {
    match r {
        RowState::Open => 0,
        RowState::Slipping => 1,
        RowState::Locked => 2,
    }
}

impl PlantNode {
    /// Resolves every handle (set-up; may allocate). `start_gear` is the plant's start gear.
    pub fn new(start_gear: u8, net: &Network) -> Result<Self, DeviceError> {
        let v = net.message("PLANT_Vehicle")?;
        let sh = net.message("PLANT_Shafts")?;
        let p = net.message("PLANT_PackSense")?;
        let c = net.message("HCU_DrivelineCmd")?;
        let bms = net.message("BMS_State")?;
        let sig = Signals {
            pack_v: p.signal("PackVoltageSensed")?,
            pack_i: p.signal("PackCurrentSensed")?,
            pack_t: p.signal("PackTempSensed")?,
            link_v: p.signal("LinkVoltageSensed")?,
            c_gear: c.signal("GearCmd")?,
            c_clutch: c.signal("ClutchEngageCmd")?,
            c_sun: c.signal("SunBrakeEngageCmd")?,
            c_ring: c.signal("RingBrakeEngageCmd")?,
            c_friction: c.signal("FrictionBrakeTorqueCmd")?,
            c_clutch_limit: c.signal("ClutchTorqueLimitCmd")?,
            contactor: bms.signal("ContactorState")?,
        };
        Ok(PlantNode {
            cmd_guard: RxGuard::new(c)?,
            bms_state_guard: RxGuard::new(bms)?,
            told: MainContactor::Open,
            contactor: MainContactor::Open,
            contact_fault: None,
            fused: false,
            sig,
            vehicle_memo: EncodeMemo::new([
                v.signal("VehicleSpeed")?,
                v.signal("AccelPedalPos")?,
                v.signal("BrakePedalPos")?,
                v.signal("GearActual")?,
                v.signal("ClutchState")?,
                v.signal("SunBrakeState")?,
                v.signal("RingBrakeState")?,
                v.signal("RoadGrade")?,
            ]),
            shafts_memo: EncodeMemo::new([
                sh.signal("SunSpeed")?,
                sh.signal("RingSpeed")?,
                sh.signal("CarrierSpeed")?,
            ]),
            vehicle: TxMessage::new(net, "PLANT_Vehicle")?,
            shafts: TxMessage::new(net, "PLANT_Shafts")?,
            pack: TxMessage::new(net, "PLANT_PackSense")?,
            steps: 0,
            cmd: DrivelineCommand {
                gear: start_gear,
                sun_brake_engage: true,
                ..DrivelineCommand::default()
            },
            sensed: SensorOverride::default(),
        })
    }

    /// What the pack sensors read from the next step on instead of the truth (a plant-side
    /// sensor fault); `SensorOverride::default()` restores the truth. No allocation.
    pub fn set_sensor_override(&mut self, sensed: SensorOverride) {
        self.sensed = sensed;
    }

    /// The sensor readings in force.
    pub fn sensor_override(&self) -> SensorOverride {
        self.sensed
    }

    /// The driveline command in force.
    pub fn driveline_command(&self) -> DrivelineCommand {
        self.cmd
    }

    /// The messages the node reads: `HCU_DrivelineCmd` and `BMS_State`.
    pub fn received_messages(&self) -> [MessageHandle; 2] {
        [self.cmd_guard.handle, self.bms_state_guard.handle]
    }

    /// The main contactor's position, the contacts' (what the plant follows).
    pub fn main_contactor(&self) -> MainContactor {
        self.contactor
    }

    /// What the contactor's coils are told (from `BMS_State.ContactorState`).
    pub fn contactor_command(&self) -> MainContactor {
        self.told
    }

    /// The contacts' fault from now on (`None`: they do what they are told). No allocation.
    pub fn set_contact_fault(&mut self, fault: Option<ContactFault>) {
        self.contact_fault = fault;
        self.contactor = contacts(self.told, fault, &mut self.fused);
    }

    /// The HCU and the BMS were powered up again (a key-on): their rolling counters start
    /// again, so the next `HCU_DrivelineCmd` and `BMS_State` are taken as the first (without
    /// it the key-on's Precharge report, out of sequence, would be rejected). The bench knows
    /// the key-on: it holds the ignition.
    pub fn devices_powered_up(&mut self) {
        self.cmd_guard.resync();
        self.bms_state_guard.resync();
    }

    /// Counter/checksum statistics of the received driveline commands.
    pub fn command_guard(&self) -> &RxGuard {
        &self.cmd_guard
    }

    /// The plant's whole command: the driveline command from the HCU, the motor torque the MCU
    /// applies, whether its inverter switches (see [`crate::mcu::inverter_switching`]) and
    /// whether its discharge resistor is on ([`crate::mcu::Mcu::active_discharge`]), and the
    /// engine command of the ECU.
    pub fn command(
        &self,
        motor_torque_nm: f64,
        inverter_switching: bool,
        active_discharge: bool,
        engine: EngineCommand,
    ) -> HybridCommand {
        let c = self.cmd;
        HybridCommand {
            motor_torque_nm,
            motor_enable: inverter_switching,
            engine,
            gear: c.gear,
            clutch_engage: c.clutch_engage,
            clutch_torque_limit_nm: c.clutch_torque_limit_nm,
            sun_brake_engage: c.sun_brake_engage,
            ring_brake_engage: c.ring_brake_engage,
            friction_brake_nm: c.friction_brake_nm,
            main_contactor: self.contactor,
            active_discharge,
        }
    }

    /// One 10 ms step: takes `HCU_DrivelineCmd` and `BMS_State` from `rx`, sends the sensor
    /// messages due.
    pub fn step(
        &mut self,
        sensors: &HybridSensors,
        pedals: Pedals,
        rx: &[CanFrame],
        tx: &mut impl FnMut(CanFrame),
    ) {
        let s = &self.sig;
        for frame in rx {
            if self.cmd_guard.accepts(frame) {
                let d = frame.payload();
                self.cmd = DrivelineCommand {
                    gear: decode(d, s.c_gear) as u8,
                    clutch_engage: decode(d, s.c_clutch) >= 0.5,
                    clutch_torque_limit_nm: decode(d, s.c_clutch_limit),
                    sun_brake_engage: decode(d, s.c_sun) >= 0.5,
                    ring_brake_engage: decode(d, s.c_ring) >= 0.5,
                    friction_brake_nm: decode(d, s.c_friction),
                };
            } else if self.bms_state_guard.accepts(frame) {
                use ContactorState::*;
                self.told =
                    match ContactorState::from_dbc(decode(frame.payload(), s.contactor) as u8) {
                        Some(Open | Welded | Fault) => MainContactor::Open,
                        Some(Precharge) => MainContactor::Precharge,
                        Some(Closed) => MainContactor::Closed,
                        None => self.told,
                    };
                self.contactor = contacts(self.told, self.contact_fault, &mut self.fused);
            }
        }
        let step = self.steps;
        if self.vehicle.due(step) {
            // The gear and the rows' states go through `encode` when they change: the same bytes
            // as `encode_integer` (its documentation).
            let gear = if sensors.in_gear { sensors.gear } else { 0 };
            let mut d = self.vehicle_memo.payload([
                m_s_to_kmh(sensors.vehicle_speed_m_s),
                100.0 * pedals.accelerator,
                100.0 * pedals.brake,
                f64::from(gear),
                f64::from(row_state(sensors.clutch)),
                f64::from(row_state(sensors.sun_brake)),
                f64::from(row_state(sensors.ring_brake)),
                sensors.grade_pct,
            ]);
            tx(self.vehicle.frame(&mut d));
        }
        if self.shafts.due(step) {
            let mut d = self.shafts_memo.payload([
                rad_s_to_rpm(sensors.sun_speed_rad_s),
                rad_s_to_rpm(sensors.ring_speed_rad_s),
                rad_s_to_rpm(sensors.carrier_speed_rad_s),
            ]);
            tx(self.shafts.frame(&mut d));
        }
        if self.pack.due(step) {
            // Not through an `EncodeMemo`: the pack's voltage, current and temperature change at
            // every step, standing still too.
            let mut d = [0u8; 8];
            encode(&mut d, s.pack_v, sensors.battery_voltage_v);
            let o = self.sensed;
            encode(
                &mut d,
                s.pack_i,
                o.pack_current_a.unwrap_or(sensors.battery_current_a),
            );
            encode(
                &mut d,
                s.pack_t,
                o.pack_temp_c.unwrap_or(sensors.battery_temp_c),
            );
            encode(&mut d, s.link_v, sensors.hv_link_voltage_v);
            tx(self.pack.frame(&mut d));
        }
        self.steps += 1;
    }
}
