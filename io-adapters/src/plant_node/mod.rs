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
//! - **Sensor faults** ([`PlantNode::set_sensor_override`]): `PLANT_PackSense` carries what the
//!   pack current and temperature sensors read; by default the plant's truth, under a plant-side
//!   sensor fault (offset, stuck) the faulty reading the scenario runner computes. The BMS senses
//!   the pack only through this message, so it (and through its SOC and limits the HCU) reacts
//!   as to a bad sensor.

use plant_rt::driveline::RowState;
use plant_rt::driver::Pedals;
use plant_rt::engine::EngineCommand;
use plant_rt::hybrid::{HybridCommand, HybridSensors};
use plant_rt::units::{m_s_to_kmh, rad_s_to_rpm};

use crate::dbc::{decode, encode, ByteOrder, Network, SignalHandle};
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

#[derive(Clone, Copy, Debug)]
struct Signals {
    speed: SignalHandle,
    accel: SignalHandle,
    brake: SignalHandle,
    gear: SignalHandle,
    clutch: SignalHandle,
    sun_brake: SignalHandle,
    ring_brake: SignalHandle,
    grade: SignalHandle,
    sun: SignalHandle,
    ring: SignalHandle,
    carrier: SignalHandle,
    pack_v: SignalHandle,
    pack_i: SignalHandle,
    pack_t: SignalHandle,
    c_gear: SignalHandle,
    c_clutch: SignalHandle,
    c_sun: SignalHandle,
    c_ring: SignalHandle,
    c_friction: SignalHandle,
    c_clutch_limit: SignalHandle,
}

/// The payload bytes a signal's field covers.
fn field_bytes(s: SignalHandle) -> [u8; 8] {
    let field = (u64::MAX >> (64 - u32::from(s.bit_len()))) << s.shift;
    match s.byte_order() {
        ByteOrder::Intel => field.to_le_bytes(),
        ByteOrder::Motorola => field.to_be_bytes(),
    }
}

/// Whether no two of `signals` share a payload bit.
fn fields_disjoint(signals: &[SignalHandle]) -> bool {
    let mut covered = [0u8; 8];
    for &s in signals {
        let f = field_bytes(s);
        if covered.iter().zip(&f).any(|(c, b)| c & b != 0) {
            return false;
        }
        for (c, b) in covered.iter_mut().zip(f) {
            *c |= b;
        }
    }
    true
}

/// The values last encoded into `N` signals of a sent message (as bits) and the payload they
/// gave, so that a signal whose value has the same bits as at the last send is not encoded again:
/// [`encode`] is a pure function of the value, and its field already holds that encoding. Only
/// while the message's fields are disjoint (checked once, at set-up; the minibus network's are):
/// then every payload bit belongs to one signal at most, and the payload is bit for bit the one
/// of encoding every signal into zeros. Most sensing values repeat at standstill, the grade and
/// the unused pedal while driving.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EncodeMemo<const N: usize> {
    signals: [SignalHandle; N],
    value_bits: [u64; N],
    payload: [u8; 8],
    /// A payload has been formed (the memo holds values).
    filled: bool,
    /// The message's signal fields are disjoint (else every signal is encoded every time).
    disjoint: bool,
}

impl<const N: usize> EncodeMemo<N> {
    /// A memo for all the signals of a message, encoded in this order.
    pub(crate) fn new(signals: [SignalHandle; N]) -> Self {
        EncodeMemo {
            signals,
            value_bits: [0; N],
            payload: [0; 8],
            filled: false,
            disjoint: fields_disjoint(&signals),
        }
    }

    /// The payload of `values` encoded into the signals in order, into zeros (the bytes of
    /// [`encode`] at every signal).
    #[inline]
    pub(crate) fn payload(&mut self, values: [f64; N]) -> [u8; 8] {
        if !self.disjoint || !self.filled {
            let mut d = [0u8; 8];
            for (&s, v) in self.signals.iter().zip(values) {
                encode(&mut d, s, v);
            }
            self.value_bits = values.map(f64::to_bits);
            self.payload = d;
            self.filled = true;
            return d;
        }
        let mut d = self.payload;
        // By index: the handle (40 bytes) is read only for a signal that is encoded.
        for (j, v) in values.into_iter().enumerate() {
            if v.to_bits() != self.value_bits[j] {
                encode(&mut d, self.signals[j], v);
                self.value_bits[j] = v.to_bits();
            }
        }
        self.payload = d;
        d
    }
}

/// The PLANT node. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct PlantNode {
    cmd_guard: RxGuard,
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
        let sig = Signals {
            speed: v.signal("VehicleSpeed")?,
            accel: v.signal("AccelPedalPos")?,
            brake: v.signal("BrakePedalPos")?,
            gear: v.signal("GearActual")?,
            clutch: v.signal("ClutchState")?,
            sun_brake: v.signal("SunBrakeState")?,
            ring_brake: v.signal("RingBrakeState")?,
            grade: v.signal("RoadGrade")?,
            sun: sh.signal("SunSpeed")?,
            ring: sh.signal("RingSpeed")?,
            carrier: sh.signal("CarrierSpeed")?,
            pack_v: p.signal("PackVoltageSensed")?,
            pack_i: p.signal("PackCurrentSensed")?,
            pack_t: p.signal("PackTempSensed")?,
            c_gear: c.signal("GearCmd")?,
            c_clutch: c.signal("ClutchEngageCmd")?,
            c_sun: c.signal("SunBrakeEngageCmd")?,
            c_ring: c.signal("RingBrakeEngageCmd")?,
            c_friction: c.signal("FrictionBrakeTorqueCmd")?,
            c_clutch_limit: c.signal("ClutchTorqueLimitCmd")?,
        };
        Ok(PlantNode {
            cmd_guard: RxGuard::new(c)?,
            sig,
            vehicle_memo: EncodeMemo::new([
                sig.speed,
                sig.accel,
                sig.brake,
                sig.gear,
                sig.clutch,
                sig.sun_brake,
                sig.ring_brake,
                sig.grade,
            ]),
            shafts_memo: EncodeMemo::new([sig.sun, sig.ring, sig.carrier]),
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

    /// Counter/checksum statistics of the received driveline commands.
    pub fn command_guard(&self) -> &RxGuard {
        &self.cmd_guard
    }

    /// The plant's whole command: the driveline command from the HCU, the motor torque the MCU
    /// applies, whether its inverter switches (see [`crate::mcu::inverter_switching`]) and the
    /// engine command of the ECU.
    pub fn command(
        &self,
        motor_torque_nm: f64,
        inverter_switching: bool,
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
        }
    }

    /// One 10 ms step: takes `HCU_DrivelineCmd` from `rx`, sends the sensor messages due.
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
            tx(self.pack.frame(&mut d));
        }
        self.steps += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_rt::test_rng::Xorshift64;

    /// A value for a signal: now and then the previous one again (the memo's case), a NaN, or
    /// one out of range; otherwise anything in a wide range.
    fn next_value(rng: &mut Xorshift64, previous: f64) -> f64 {
        let r = rng.next_u64();
        match r % 8 {
            0..=3 => previous,
            4 => f64::NAN,
            5 => 1e9,
            _ => ((r >> 11) as f64 / (1u64 << 53) as f64 - 0.3) * 400.0,
        }
    }

    #[test]
    fn memo_payload_is_bit_for_bit_encoding_every_signal_into_zeros() {
        let net = Network::minibus().expect("minibus network");
        let v = net.message("PLANT_Vehicle").expect("PLANT_Vehicle");
        let names = [
            "VehicleSpeed",
            "AccelPedalPos",
            "BrakePedalPos",
            "GearActual",
            "ClutchState",
            "SunBrakeState",
            "RingBrakeState",
            "RoadGrade",
        ];
        let signals = names.map(|n| v.signal(n).expect("signal"));
        let mut memo = EncodeMemo::new(signals);
        assert!(memo.disjoint);
        // Two signals on the same bits: no memo, and still the plain encoding in order.
        let overlapping = [signals[0], signals[0], signals[7]];
        let mut plain_memo = EncodeMemo::new(overlapping);
        assert!(!plain_memo.disjoint);
        let mut rng = Xorshift64::new(0x2545_F491_4F6C_DD1D);
        let mut values = [0.0; 8];
        for k in 0..20_000 {
            for x in &mut values {
                *x = next_value(&mut rng, *x);
            }
            let mut want = [0u8; 8];
            for (&s, &x) in signals.iter().zip(&values) {
                encode(&mut want, s, x);
            }
            assert_eq!(memo.payload(values), want, "{k}: {values:?}");
            let three = [values[0], values[1], values[7]];
            let mut want = [0u8; 8];
            for (&s, &x) in overlapping.iter().zip(&three) {
                encode(&mut want, s, x);
            }
            assert_eq!(plain_memo.payload(three), want, "{k}: {three:?}");
        }
    }
}
