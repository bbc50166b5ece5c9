//! The hybrid minibus plant (paper Fig. 1 and Fig. 8): engine -> clutch -> sun; PM motor -> 3.8
//! reducer -> ring; carrier -> three-speed gearbox -> main reducer -> wheels; brakes on sun and
//! ring; friction brakes at the wheels; the NiMH pack on the motor's DC side.
//!
//! Pure model: no I/O. One call to [`HybridPlant::step`] advances it by the fixed step.

use nalgebra::SVector;

use crate::battery::Battery;
use crate::driveline::{Driveline, RowKind, RowState, ShaftVector, ROWS};
use crate::energy::{ChassisStep, EnergyLedger};
use crate::engine::{Engine, EngineCommand, EngineState};
use crate::friction_brake::FrictionBrake;
use crate::gearbox::{Gearbox, ShiftPhase};
use crate::hv_bus::{self, MainContactor};
use crate::motor::{self, Motor};
use crate::params::HybridParams;
use crate::road_load;

/// Shaft indices of the hybrid driveline.
pub mod shaft {
    /// Engine crankshaft.
    pub const ENGINE: usize = 0;
    /// Sun gear (clutch output).
    pub const SUN: usize = 1;
    /// Ring gear (motor through the reducer).
    pub const RING: usize = 2;
    /// Carrier (gearbox input).
    pub const CARRIER: usize = 3;
    /// Road wheels (vehicle mass as m r^2).
    pub const WHEEL: usize = 4;
}

/// Constraint rows of the hybrid driveline.
pub mod row {
    /// Planetary kinematics (always).
    pub const PLANETARY: usize = 0;
    /// Engine clutch: engine to sun.
    pub const CLUTCH: usize = 1;
    /// Sun brake: sun to ground.
    pub const SUN_BRAKE: usize = 2;
    /// Ring brake: ring to ground.
    pub const RING_BRAKE: usize = 3;
    /// Gearbox and main reducer: carrier to wheel.
    pub const GEAR: usize = 4;
    /// Rolling resistance and friction brakes: wheel to ground.
    pub const WHEEL_HOLD: usize = 5;
    /// A stopped engine's own friction: crankshaft to ground.
    pub const ENGINE_HOLD: usize = 6;
}

/// Actuator commands to the hybrid plant (what the HCU, MCU and ECU decide).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HybridCommand {
    /// Motor shaft torque request (positive drives forward).
    pub motor_torque_nm: f64,
    /// Motor controller enabled (inverter switching).
    pub motor_enable: bool,
    /// Engine start/stop and torque request.
    pub engine: EngineCommand,
    /// Gear request: 0 neutral, 1 = 1.26 (climbing), 2 = 0.352 (0-80 km/h), 3 = 0.26 (80-100).
    pub gear: u8,
    /// Engine clutch engaged.
    pub clutch_engage: bool,
    /// Torque the clutch may transmit while it slips (launch control); 0 = its full capacity.
    pub clutch_torque_limit_nm: f64,
    /// Sun brake engaged.
    pub sun_brake_engage: bool,
    /// Ring brake engaged.
    pub ring_brake_engage: bool,
    /// Friction-brake torque asked for at the wheels; the brake follows it through its lag
    /// ([`crate::friction_brake`]).
    pub friction_brake_nm: f64,
    /// Main contactor position ([`crate::hv_bus`]); closed by default (no BMS).
    pub main_contactor: MainContactor,
    /// The inverter's active discharge is on: its resistor across the DC link
    /// ([`crate::hv_bus`], "Active discharge"). Off by default.
    pub active_discharge: bool,
}

/// Conditions outside the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Environment {
    /// Road grade, percent (positive uphill).
    pub grade_pct: f64,
    /// Ambient temperature.
    pub ambient_c: f64,
}

impl Default for Environment {
    fn default() -> Self {
        Environment {
            grade_pct: 0.0,
            ambient_c: 25.0,
        }
    }
}

/// Initial state of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HybridInit {
    /// Battery state of charge, 0..1.
    pub soc: f64,
    /// Battery temperature.
    pub battery_temp_c: f64,
    /// Vehicle speed (the plant starts in pure electric operation, sun brake locked).
    pub speed_m_s: f64,
    /// Gear engaged at the start.
    pub gear: u8,
    /// Friction-brake torque applied at the start, at the wheels: a vehicle held on the brake
    /// (the brake then follows its commands with its lag, [`crate::friction_brake`]).
    pub friction_brake_nm: f64,
    /// The main contactor is closed and the DC link at the pack's voltage. `false` is a key-on:
    /// the contactor open and the link discharged (0 V), for a BMS to precharge and close it
    /// ([`crate::hv_bus`]).
    pub main_contactor_closed: bool,
}

impl HybridInit {
    /// This start, held on the brake at `brake_nm` (at least) when it is from rest: a driver's
    /// foot at standstill ([`crate::driver::Driver::standstill_brake_nm`]).
    pub fn held_on_brake(self, brake_nm: f64) -> Self {
        if self.speed_m_s == 0.0 {
            HybridInit {
                friction_brake_nm: self.friction_brake_nm.max(brake_nm),
                ..self
            }
        } else {
            self
        }
    }
}

impl Default for HybridInit {
    fn default() -> Self {
        HybridInit {
            soc: 0.65,
            battery_temp_c: 25.0,
            speed_m_s: 0.0,
            gear: 2,
            friction_brake_nm: 0.0,
            main_contactor_closed: true,
        }
    }
}

/// Everything measurable on the hybrid plant after a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct HybridSensors {
    /// Simulated time.
    pub t_s: f64,
    /// Vehicle speed.
    pub vehicle_speed_m_s: f64,
    /// Longitudinal acceleration.
    pub acceleration_m_s2: f64,
    /// Distance travelled.
    pub distance_m: f64,
    /// Engine speed.
    pub engine_speed_rad_s: f64,
    /// Sun speed.
    pub sun_speed_rad_s: f64,
    /// Ring speed.
    pub ring_speed_rad_s: f64,
    /// Carrier speed.
    pub carrier_speed_rad_s: f64,
    /// Motor shaft speed (3.8 x ring).
    pub motor_speed_rad_s: f64,
    /// Wheel speed.
    pub wheel_speed_rad_s: f64,
    /// Engine brake torque.
    pub engine_torque_nm: f64,
    /// Engine state.
    pub engine_state: EngineState,
    /// Fuel rate.
    pub fuel_rate_kg_s: f64,
    /// Motor shaft torque.
    pub motor_torque_nm: f64,
    /// Motor torque limit (envelope, voltage and temperature).
    pub motor_torque_limit_nm: f64,
    /// Motor DC power.
    pub motor_dc_power_w: f64,
    /// Motor winding temperature.
    pub motor_winding_temp_c: f64,
    /// Inverter temperature.
    pub motor_inverter_temp_c: f64,
    /// Battery terminal voltage.
    pub battery_voltage_v: f64,
    /// DC-link voltage, what the inverter sees ([`crate::hv_bus`]): the terminal voltage with the
    /// main contactor closed.
    pub hv_link_voltage_v: f64,
    /// Main contactor position.
    pub main_contactor: MainContactor,
    /// Battery current (positive discharging).
    pub battery_current_a: f64,
    /// Battery state of charge (truth).
    pub battery_soc: f64,
    /// Battery temperature.
    pub battery_temp_c: f64,
    /// The battery could not deliver the power asked of it.
    pub battery_power_clipped: bool,
    /// Gear engaged or being engaged.
    pub gear: u8,
    /// A gear is engaged and locked.
    pub in_gear: bool,
    /// Clutch state.
    pub clutch: RowState,
    /// Sun brake state.
    pub sun_brake: RowState,
    /// Ring brake state.
    pub ring_brake: RowState,
    /// Driveline torque at the wheels (after gear losses).
    pub wheel_drive_torque_nm: f64,
    /// Friction-brake torque applied at the wheels.
    pub friction_brake_nm: f64,
    /// Road grade.
    pub grade_pct: f64,
    /// Planetary constraint residual w1 + kp w2 - (1 + kp) w3, rad/s.
    pub planetary_residual_rad_s: f64,
}

/// Smooth sign for loss torques: linear within +-0.5 rad/s so that losses vanish smoothly at rest.
pub(crate) fn smooth_sign(x: f64) -> f64 {
    // x / 0.5, written as x * 2.0: dividing by a power of two is exact, so the two are the same
    // value, without the division's latency.
    (x * 2.0).clamp(-1.0, 1.0)
}

/// Engagement of a clutch or brake: moves 0 -> 1 over the engage time.
pub(crate) fn ramp(x: f64, engage: bool, rate_per_s: f64, dt_s: f64) -> f64 {
    let target = if engage { 1.0 } else { 0.0 };
    let step = rate_per_s * dt_s;
    x + (target - x).clamp(-step, step)
}

/// The grade-dependent road loads at the wheel, rolling resistance `F_f r` and grade `F_g r`
/// (section 4.1: [`road_load::rolling_force_n`], [`road_load::grade_force_n`]), kept for the
/// last grade: the grade changes seldom and each needs an `atan` and a `cos` or `sin`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RoadLoadAtGrade {
    /// The grade (bits) the loads were computed for; NaN's bits before the first use.
    grade_bits: u64,
    rolling_nm: f64,
    grade_nm: f64,
}

impl Default for RoadLoadAtGrade {
    fn default() -> Self {
        RoadLoadAtGrade {
            grade_bits: f64::NAN.to_bits(),
            rolling_nm: f64::NAN,
            grade_nm: f64::NAN,
        }
    }
}

impl RoadLoadAtGrade {
    /// `(F_f r, F_g r)` at `grade_pct`, Nm at the wheel: recomputed when the grade differs in
    /// any bit from the last call's, so the values are those of the two functions.
    pub(crate) fn at(&mut self, p: &crate::road_load::VehicleParams, grade_pct: f64) -> (f64, f64) {
        if grade_pct.to_bits() != self.grade_bits {
            let radius = p.wheel_radius_m;
            self.rolling_nm = road_load::rolling_force_n(p, grade_pct) * radius;
            self.grade_nm = road_load::grade_force_n(p, grade_pct) * radius;
            self.grade_bits = grade_pct.to_bits();
        }
        (self.rolling_nm, self.grade_nm)
    }
}

/// The hybrid minibus plant.
#[derive(Clone)]
pub struct HybridPlant {
    params: HybridParams,
    dt_s: f64,
    driveline: Driveline,
    engine: Engine,
    motor: Motor,
    battery: Battery,
    gearbox: Gearbox,
    friction_brake: FrictionBrake,
    clutch_x: f64,
    sun_brake_x: f64,
    ring_brake_x: f64,
    /// Engagement rate of clutch and brakes, 1 / engage time (the parameters do not change).
    engage_rate_per_s: f64,
    /// Road load at the wheel for the grade of the last step: see [`RoadLoadAtGrade`].
    road_load: RoadLoadAtGrade,
    /// The gear whose ratio the driveline's gear row holds (0: the zero row of a start in
    /// neutral); only the step sets that row.
    gear_geometry: u8,
    battery_voltage_v: f64,
    /// DC-link voltage at the end of the last step.
    hv_link_voltage_v: f64,
    /// Main contactor position in the last step.
    main_contactor: MainContactor,
    /// The contactor is closed and the link at the terminal voltage (no inrush flowing).
    hv_link_settled: bool,
    /// Steps taken; the time is `steps x dt` (summing dt drifted: 13.99999999999768 s after
    /// 14 s of 1 ms steps, so a window ending at 14 s missed its last tick).
    steps: u64,
    t_s: f64,
    distance_m: f64,
    ledger: EnergyLedger,
    sensors: HybridSensors,
}

impl HybridPlant {
    /// A plant at rest (or at `init.speed_m_s`), engine stopped, sun brake and `init.gear`
    /// locked, stepping at `dt_s`.
    pub fn new(params: HybridParams, init: HybridInit, dt_s: f64) -> Self {
        let p = &params;
        let kp = p.planetary.kp;
        let r_m = p.planetary.motor_reducer_ratio;
        let inertia = [
            p.engine.inertia_kg_m2,
            p.planetary.sun_inertia_kg_m2,
            p.planetary.ring_inertia_kg_m2 + p.motor.rotor_inertia_kg_m2 * r_m * r_m,
            p.planetary.carrier_inertia_kg_m2,
            p.vehicle.mass_inertia_kg_m2()
                + p.vehicle.wheel_inertia_kg_m2
                + p.gearbox.output_inertia_kg_m2
                    * p.gearbox.main_reducer_ratio
                    * p.gearbox.main_reducer_ratio,
        ];
        let e = |i: usize| {
            let mut v = ShaftVector::zeros();
            v[i] = 1.0;
            v
        };
        let planetary = SVector::from([0.0, 1.0, kp, -(1.0 + kp), 0.0]);
        let gearbox = Gearbox::new(p.gearbox.clone(), init.gear);
        let gear_row = if init.gear == 0 {
            ShaftVector::zeros()
        } else {
            e(shaft::CARRIER) - e(shaft::WHEEL) * p.gearbox.overall_ratio(init.gear)
        };
        let rows: [(ShaftVector, RowKind); ROWS] = [
            (planetary, RowKind::Rigid),
            (e(shaft::ENGINE) - e(shaft::SUN), RowKind::Friction),
            (e(shaft::SUN), RowKind::Friction),
            (e(shaft::RING), RowKind::Friction),
            (gear_row, RowKind::Friction),
            (e(shaft::WHEEL), RowKind::Friction),
            (e(shaft::ENGINE), RowKind::Friction),
        ];
        let mut driveline = Driveline::new(inertia, rows);
        let battery = Battery::new(p.battery.clone(), init.soc, init.battery_temp_c);
        let battery_voltage_v = battery.emf_v();
        // Initial motion: pure electric, sun held.
        let wheel = init.speed_m_s / p.vehicle.wheel_radius_m;
        let carrier = if init.gear == 0 {
            0.0
        } else {
            wheel * p.gearbox.overall_ratio(init.gear)
        };
        let ring = (1.0 + kp) / kp * carrier;
        driveline.set_friction(row::SUN_BRAKE, true, p.shift_elements.sun_brake_capacity_nm);
        driveline.set_friction(row::ENGINE_HOLD, true, 1.0);
        if init.gear != 0 {
            driveline.set_friction(row::GEAR, true, crate::gearbox::LOCKED_GEAR_CAPACITY_NM);
        }
        driveline.set_speeds(SVector::from([0.0, 0.0, ring, carrier, wheel]));
        // A zero-length step locks the engaged elements that do not slip.
        driveline.step(&ShaftVector::zeros(), 0.0);
        let mut plant = HybridPlant {
            engine: Engine::new(p.engine.clone(), dt_s),
            motor: Motor::new(p.motor.clone(), dt_s),
            battery,
            gearbox,
            friction_brake: FrictionBrake::new(&p.shift_elements, dt_s, init.friction_brake_nm),
            clutch_x: 0.0,
            sun_brake_x: 1.0,
            ring_brake_x: 0.0,
            engage_rate_per_s: 1.0 / p.shift_elements.engage_time_s,
            road_load: RoadLoadAtGrade::default(),
            gear_geometry: init.gear,
            battery_voltage_v,
            hv_link_voltage_v: if init.main_contactor_closed {
                battery_voltage_v
            } else {
                0.0
            },
            hv_link_settled: init.main_contactor_closed,
            main_contactor: if init.main_contactor_closed {
                MainContactor::Closed
            } else {
                MainContactor::Open
            },
            steps: 0,
            t_s: 0.0,
            distance_m: 0.0,
            ledger: EnergyLedger::default(),
            sensors: HybridSensors::default(),
            driveline,
            dt_s,
            params,
        };
        plant.reset_sensors(0.0);
        plant
    }

    /// Parameters.
    pub fn params(&self) -> &HybridParams {
        &self.params
    }

    /// Step size.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The measurements after the last step.
    pub fn sensors(&self) -> &HybridSensors {
        &self.sensors
    }

    /// The energy bookkeeping so far.
    pub fn ledger(&self) -> &EnergyLedger {
        &self.ledger
    }

    /// The battery (for its SOC, EMF and resistance).
    pub fn battery(&self) -> &Battery {
        &self.battery
    }

    /// Mutable battery, for plant-side faults (over-temperature) and scenario set-up.
    pub fn battery_mut(&mut self) -> &mut Battery {
        &mut self.battery
    }

    /// Mutable motor, for plant-side faults (over-temperature).
    pub fn motor_mut(&mut self) -> &mut Motor {
        &mut self.motor
    }

    /// Holds the motor winding and / or the pack at a temperature (plant-side over-temperature
    /// faults): sets the state and the sensors' reading of it. Called before a step (the step
    /// derates from the held value) and after it (the step's thermal model moved it by its
    /// heating and cooling, and a held temperature must read exactly what was held).
    pub fn hold_temperatures(&mut self, winding_c: Option<f64>, battery_c: Option<f64>) {
        if let Some(t) = winding_c {
            self.motor.set_winding_temp_c(t);
            self.sensors.motor_winding_temp_c = t;
        }
        if let Some(t) = battery_c {
            self.battery.set_temp_c(t);
            self.sensors.battery_temp_c = t;
        }
    }

    /// The generalised force a driveline row applied in the last step ([`row`] indices): the
    /// sun torque for the planetary row, the holding torque of a locked clutch or brake, the
    /// carrier torque for the gear row.
    pub fn row_force_nm(&self, row: usize) -> f64 {
        self.driveline.row_force(row)
    }

    /// Kinetic energy of every rotating part and the vehicle.
    pub fn kinetic_energy_j(&self) -> f64 {
        self.driveline.kinetic_energy_j()
    }

    /// Degrees of freedom left by the clutch, brakes and gear: 2 in hybrid operation, 1 with a
    /// brake locked (with the gear engaged and the wheels rolling).
    pub fn degrees_of_freedom(&mut self) -> usize {
        self.driveline.degrees_of_freedom()
    }

    /// Rotating-mass factor delta_b (section 4.1) of the present motion: total kinetic energy over
    /// the vehicle's translational kinetic energy; computed from the component inertias and the
    /// engaged ratios, so it changes with gear and mode.
    pub fn rotating_mass_factor(&self) -> f64 {
        let v = self.driveline.speeds()[shaft::WHEEL] * self.params.vehicle.wheel_radius_m;
        let translational = 0.5 * self.params.vehicle.mass_kg * v * v;
        if translational < 1e-9 {
            return 1.0;
        }
        self.driveline.kinetic_energy_j() / translational
    }

    /// Advances the plant by one step.
    pub fn step(&mut self, cmd: &HybridCommand, env: &Environment) {
        let dt = self.dt_s;
        let p = &self.params;
        let se = &p.shift_elements;
        let r_m = p.planetary.motor_reducer_ratio;
        let w = *self.driveline.speeds();

        // Clutch and brakes: capacity ramps with engagement.
        let rate = self.engage_rate_per_s;
        self.clutch_x = ramp(self.clutch_x, cmd.clutch_engage, rate, dt);
        self.sun_brake_x = ramp(self.sun_brake_x, cmd.sun_brake_engage, rate, dt);
        self.ring_brake_x = ramp(self.ring_brake_x, cmd.ring_brake_engage, rate, dt);
        let mut clutch_capacity = self.clutch_x * se.clutch_capacity_nm;
        if cmd.clutch_torque_limit_nm > 0.0 {
            clutch_capacity = clutch_capacity.min(cmd.clutch_torque_limit_nm);
        }
        self.driveline
            .set_friction(row::CLUTCH, self.clutch_x > 0.0, clutch_capacity);
        self.driveline.set_friction(
            row::SUN_BRAKE,
            self.sun_brake_x > 0.0,
            self.sun_brake_x * se.sun_brake_capacity_nm,
        );
        self.driveline.set_friction(
            row::RING_BRAKE,
            self.ring_brake_x > 0.0,
            self.ring_brake_x * se.ring_brake_capacity_nm,
        );

        // Gearbox.
        let gear_row = self.gearbox.step(cmd.gear, dt);
        let ratio = if gear_row.gear == 0 {
            0.0
        } else {
            p.gearbox.overall_ratio(gear_row.gear)
        };
        // The row already holds this gear's geometry when the gear is the one it was set for
        // (the same vector, so `set_row_geometry` would change nothing); a NaN ratio, which
        // never compares equal, is set every step as before.
        if gear_row.gear != 0 && (gear_row.gear != self.gear_geometry || ratio.is_nan()) {
            let mut a = ShaftVector::zeros();
            a[shaft::CARRIER] = 1.0;
            a[shaft::WHEEL] = -ratio;
            self.driveline.set_row_geometry(row::GEAR, a);
            self.gear_geometry = gear_row.gear;
        }
        self.driveline
            .set_friction(row::GEAR, gear_row.engaged, gear_row.capacity_nm);

        // Engine.
        let engine_out = self.engine.step(cmd.engine, w[shaft::ENGINE]);
        let stopped = self.engine.state() == EngineState::Stopped;
        self.driveline
            .set_friction(row::ENGINE_HOLD, stopped, self.engine.static_friction_nm());

        // Motor, on the DC link's voltage. With the main contactor closed the pack feeds it;
        // otherwise the inverter switches on the link capacitor alone while the link is inside
        // its window, its torque cut to the DC power the capacitor can give or take in this step
        // ([`crate::hv_bus`]).
        let hv_closed = cmd.main_contactor == MainContactor::Closed;
        let link_v = self.hv_link_voltage_v;
        let (v_min, v_max) = (p.motor.cutoff_voltage_min_v, p.motor.cutoff_voltage_max_v);
        let inverter_on = hv_closed || (link_v > v_min && link_v < v_max);
        let motor_enable = cmd.motor_enable && inverter_on;
        let motor_speed = r_m * w[shaft::RING];
        let motor_cmd = if motor_enable {
            cmd.motor_torque_nm
        } else {
            0.0
        };
        let mut motor_out = self.motor.step_torque(motor_cmd, motor_speed, link_v);
        if !hv_closed {
            // Gated off (outside the window, or disabled) the inverter carries no current: no
            // torque at once, not through the torque response.
            let (motoring_nm, generating_nm) = if motor_enable {
                let overshoot_v = hv_bus::PROTECTION_OVERSHOOT_V;
                let (give_w, take_w) = hv_bus::link_power_window_w(
                    &p.hv_bus,
                    link_v,
                    v_min - overshoot_v,
                    v_max + overshoot_v,
                    dt,
                );
                motor::torque_within_dc_power_nm(&p.motor, motor_speed, give_w, take_w)
            } else {
                (0.0, 0.0)
            };
            motor_out = self
                .motor
                .cut_torque(motor_out, motor_speed, motoring_nm, generating_nm);
        }

        // Wheels: rolling resistance and friction brake as one friction hold.
        let radius = p.vehicle.wheel_radius_m;
        let brake_nm = self.friction_brake.step(cmd.friction_brake_nm);
        let (rolling_nm, grade_nm) = self.road_load.at(&p.vehicle, env.grade_pct);
        self.driveline
            .set_friction(row::WHEEL_HOLD, true, rolling_nm + brake_nm);

        // External torques, with losses from the last step's transmitted torques.
        let v = w[shaft::WHEEL] * radius;
        let aero_nm = road_load::aero_force_n(&p.vehicle, v) * radius;
        let sun_torque = self.driveline.row_force(row::PLANETARY);
        let mesh_loss = (1.0 - p.planetary.mesh_efficiency) * sun_torque.abs();
        let mesh_dir = smooth_sign(w[shaft::SUN] - w[shaft::CARRIER]);
        let gear_eff = if gear_row.gear == 0 {
            1.0
        } else {
            p.gearbox.overall_efficiency(gear_row.gear)
        };
        let gear_wheel_nm = -ratio * self.driveline.row_force(row::GEAR);
        let gear_loss = (1.0 - gear_eff) * gear_wheel_nm.abs();
        let ring_motor_nm = r_m * motor_out.torque_nm;
        let reducer_loss = (1.0 - p.planetary.motor_reducer_efficiency) * ring_motor_nm.abs();
        let drag = p.planetary.drag_nm_s_rad;

        let t_engine = engine_out.torque_nm;
        let t_mesh_sun = -mesh_loss * mesh_dir;
        let t_mesh_carrier = mesh_loss * mesh_dir;
        let t_reducer = -reducer_loss * smooth_sign(w[shaft::RING]);
        let t_gear_loss = -gear_loss * smooth_sign(w[shaft::WHEEL]);
        let t_drag = [
            -drag * w[shaft::SUN],
            -drag * w[shaft::RING],
            -drag * w[shaft::CARRIER],
        ];
        let mut tau = ShaftVector::zeros();
        tau[shaft::ENGINE] = t_engine;
        tau[shaft::SUN] = t_mesh_sun + t_drag[0];
        tau[shaft::RING] = ring_motor_nm + t_reducer + t_drag[1];
        tau[shaft::CARRIER] = t_mesh_carrier + t_drag[2];
        tau[shaft::WHEEL] = t_gear_loss - aero_nm - grade_nm;

        let ke_before = self.driveline.kinetic_energy_j();
        let work = self.driveline.step(&tau, dt);
        let mid = work.mid_rad_s;

        // Electrical side: the motor's DC power at the mid-step speed, starter, auxiliaries.
        // P_dc = T w + P_loss as `motor::electrical_power_w`, written out so that the loss (with
        // its square root) is computed once for both the DC power and the motor's heating.
        let motor_mid_rad_s = r_m * mid[shaft::RING];
        let motor_loss_w =
            motor::loss_w(&p.motor, motor_out.torque_nm, motor_mid_rad_s, motor_enable);
        let motor_dc_w = motor_out.torque_nm * motor_mid_rad_s + motor_loss_w;
        let motor_shaft_j = ring_motor_nm * mid[shaft::RING] * dt;
        // The 12 V net (auxiliaries, starter) is on the pack through the DC/DC converter only with
        // the contactor closed; otherwise the 12 V battery carries it.
        let low_voltage_w = engine_out.starter_power_w + p.auxiliary.power_w;
        // The active-discharge resistor on a link the pack holds up (contacts closed: welded, or
        // a controller that discharges a connected link), at the step's start voltage.
        let motor_dc_w = if cmd.active_discharge && hv_closed {
            motor_dc_w + hv_bus::discharge_power_w(&p.hv_bus, link_v)
        } else {
            motor_dc_w
        };
        // The power asked of the pack, the part of it that charges the DC link, and the link's
        // voltage at the step's end (`None`: the terminal voltage).
        let loads_w = motor_dc_w + low_voltage_w;
        let (dc_w, link_w, link_to_v) = match cmd.main_contactor {
            MainContactor::Closed if self.hv_link_settled => (loads_w, 0.0, None),
            MainContactor::Closed => {
                // Closed onto a link not at the pack's voltage: the inrush through the pack's
                // resistance, on top of the loads' current; at the terminals u i = (e - i r) i.
                let (e, r) = (self.battery.emf_v(), self.battery.resistance_ohm());
                let load_a = self.battery.solve_power(loads_w).current_a;
                let from_v = self.hv_link_voltage_v;
                let to_v = hv_bus::charged_v(&p.hv_bus, from_v, e - r * load_a, r, dt);
                let i = load_a + hv_bus::charging_current_a(&p.hv_bus, from_v, to_v, dt);
                let w = (e - i * r) * i;
                (w, w - loads_w, Some(to_v))
            }
            MainContactor::Precharge => {
                // The precharge current at the pack's terminals, u i = (e - i r) i.
                let (e, r) = (self.battery.emf_v(), self.battery.resistance_ohm());
                let from_v = self.hv_link_voltage_v;
                let to_v = hv_bus::precharged_v(&p.hv_bus, from_v, e, r, dt);
                let i = hv_bus::charging_current_a(&p.hv_bus, from_v, to_v, dt);
                let w = (e - i * r) * i;
                (w, w, Some(to_v))
            }
            MainContactor::Open => (0.0, 0.0, Some(hv_bus::bled_v(&p.hv_bus, link_v, dt))),
        };
        // With the contactor not closed, the inverter's DC power comes out of the link
        // capacitor (`link_gave_j`; at most what it holds).
        let (link_to_v, link_gave_j) = match link_to_v {
            Some(v) if !hv_closed => {
                let (v, gave_j) = hv_bus::drained_v(&p.hv_bus, v, motor_dc_w, dt);
                let v = if cmd.active_discharge {
                    hv_bus::discharged_v(&p.hv_bus, v, dt)
                } else {
                    v
                };
                (Some(v), gave_j)
            }
            v => (v, 0.0),
        };
        let (solution, battery_heat_w, emf) = self.battery.solve_and_step(dc_w, env.ambient_c, dt);
        self.battery_voltage_v = solution.voltage_v;
        self.hv_link_voltage_v = link_to_v.unwrap_or(solution.voltage_v);
        self.hv_link_settled = hv_closed
            && (self.hv_link_voltage_v - solution.voltage_v).abs() < hv_bus::LINK_SETTLED_V;
        self.main_contactor = cmd.main_contactor;
        self.motor.step_thermal(motor_loss_w, dt);

        // Energy bookkeeping (every term is a torque times its mid-step speed).
        let drive_nm = -ratio * self.driveline.row_force(row::GEAR) + t_gear_loss;
        let kinetic_gain_j = self.driveline.kinetic_energy_j() - ke_before;
        let l = &mut self.ledger;
        l.book_engine(
            engine_out.fuel_rate_kg_s * dt,
            p.engine.fuel_lhv_j_kg,
            engine_out.starter_power_w * dt,
            t_engine * mid[shaft::ENGINE] * dt,
        );
        l.battery_chemical_j += emf * solution.current_a * dt;
        l.battery_loss_j += battery_heat_w * dt;
        l.motor_loss_j += motor_dc_w * dt - motor_shaft_j;
        l.auxiliary_j += p.auxiliary.power_w * dt;
        if hv_closed {
            l.battery_shortfall_j += (dc_w - solution.power_w) * dt;
            l.link_charge_j += link_w * dt;
        } else {
            l.low_voltage_battery_j += low_voltage_w * dt;
            l.link_charge_j += solution.power_w * dt - link_gave_j;
            l.battery_shortfall_j += motor_dc_w * dt - link_gave_j;
        }
        l.driveline_loss_j -= (t_mesh_sun * mid[shaft::SUN]
            + t_mesh_carrier * mid[shaft::CARRIER]
            + t_reducer * mid[shaft::RING]
            + t_gear_loss * mid[shaft::WHEEL]
            + t_drag[0] * mid[shaft::SUN]
            + t_drag[1] * mid[shaft::RING]
            + t_drag[2] * mid[shaft::CARRIER])
            * dt;
        l.book_chassis(ChassisStep {
            work: &work,
            wheel_hold_row: row::WHEEL_HOLD,
            rolling_nm,
            brake_nm,
            aero_j: aero_nm * mid[shaft::WHEEL] * dt,
            grade_j: grade_nm * mid[shaft::WHEEL] * dt,
            kinetic_gain_j,
            wheel_drive_j: drive_nm * mid[shaft::WHEEL] * dt,
        });

        if self.gearbox.phase() == ShiftPhase::Synchronizing
            && self.driveline.row_state(row::GEAR) == RowState::Locked
        {
            self.gearbox.synchronized();
        }

        // Sensors.
        self.steps += 1;
        self.t_s = self.steps as f64 * dt;
        self.distance_m += mid[shaft::WHEEL] * radius * dt;
        // Written into `self.sensors` field by field: every field is set here or in
        // `write_state_sensors` (a struct built aside and copied in cost 37 instructions a step).
        // The state's motor torque limit and battery voltage are those of this step: the
        // battery voltage was set above, the limit is the motor's (the state sensors' own
        // evaluation of `motor::torque_limit_nm`, overwritten before, is not made).
        self.write_state_sensors(env.grade_pct);
        let sensors = &mut self.sensors;
        sensors.acceleration_m_s2 = (sensors.vehicle_speed_m_s - v) / dt;
        sensors.engine_torque_nm = t_engine;
        sensors.fuel_rate_kg_s = engine_out.fuel_rate_kg_s;
        sensors.motor_torque_nm = motor_out.torque_nm;
        sensors.motor_torque_limit_nm = motor_out.torque_limit_nm;
        sensors.motor_dc_power_w = motor_dc_w;
        sensors.battery_voltage_v = solution.voltage_v;
        sensors.battery_current_a = solution.current_a;
        sensors.battery_power_clipped = solution.clipped;
        sensors.wheel_drive_torque_nm = drive_nm;
        sensors.friction_brake_nm = brake_nm;
    }

    /// Sets the sensors to the measurements that follow from the state alone (speeds,
    /// temperatures, SOC, the open-circuit voltage, element states, the motor torque limit);
    /// the rest zero (a step fills them in).
    fn reset_sensors(&mut self, grade_pct: f64) {
        self.sensors = HybridSensors::default();
        self.write_state_sensors(grade_pct);
        let p = &self.params;
        let s = self.driveline.speeds();
        self.sensors.motor_torque_limit_nm = motor::torque_limit_nm(
            &p.motor,
            p.planetary.motor_reducer_ratio * s[shaft::RING],
            self.hv_link_voltage_v,
            self.motor.winding_temp_c(),
        );
    }

    /// Writes the measurements that follow from the state alone, except the motor torque
    /// limit, into `self.sensors`; the other fields are left as they are.
    fn write_state_sensors(&mut self, grade_pct: f64) {
        let p = &self.params;
        let r_m = p.planetary.motor_reducer_ratio;
        let s = *self.driveline.speeds();
        let out = &mut self.sensors;
        out.t_s = self.t_s;
        out.vehicle_speed_m_s = s[shaft::WHEEL] * p.vehicle.wheel_radius_m;
        out.distance_m = self.distance_m;
        out.engine_speed_rad_s = s[shaft::ENGINE];
        out.sun_speed_rad_s = s[shaft::SUN];
        out.ring_speed_rad_s = s[shaft::RING];
        out.carrier_speed_rad_s = s[shaft::CARRIER];
        out.motor_speed_rad_s = r_m * s[shaft::RING];
        out.wheel_speed_rad_s = s[shaft::WHEEL];
        out.engine_state = self.engine.state();
        out.motor_winding_temp_c = self.motor.winding_temp_c();
        out.motor_inverter_temp_c = self.motor.inverter_temp_c();
        out.battery_voltage_v = self.battery_voltage_v;
        out.hv_link_voltage_v = self.hv_link_voltage_v;
        out.main_contactor = self.main_contactor;
        out.battery_soc = self.battery.soc();
        out.battery_temp_c = self.battery.temp_c();
        out.gear = self.gearbox.gear();
        out.in_gear = self.gearbox.in_gear();
        out.clutch = self.driveline.row_state(row::CLUTCH);
        out.sun_brake = self.driveline.row_state(row::SUN_BRAKE);
        out.ring_brake = self.driveline.row_state(row::RING_BRAKE);
        out.grade_pct = grade_pct;
        out.planetary_residual_rad_s = crate::planetary::constraint_residual(
            p.planetary.kp,
            s[shaft::SUN],
            s[shaft::RING],
            s[shaft::CARRIER],
        );
    }
}

impl crate::executive::StateHash for HybridPlant {
    /// The measurable state and the fuel burnt, bit for bit (for determinism checks).
    fn hash_state(&self, h: &mut crate::executive::Fnv1a) {
        let s = &self.sensors;
        for x in [
            s.t_s,
            s.vehicle_speed_m_s,
            s.distance_m,
            s.engine_speed_rad_s,
            s.ring_speed_rad_s,
            s.carrier_speed_rad_s,
            s.engine_torque_nm,
            s.motor_torque_nm,
            s.battery_current_a,
            s.battery_voltage_v,
            s.hv_link_voltage_v,
            s.battery_soc,
            s.battery_temp_c,
            s.motor_winding_temp_c,
            self.ledger.fuel_kg,
        ] {
            x.hash_state(h);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gear_row_holds_the_engaged_gears_geometry_through_shifts() {
        // The step sets the gear row only when the gear differs from the one it holds: the row
        // must then always be the vector the step used to set every step, bit for bit.
        let params = HybridParams::minibus();
        let mut plant = HybridPlant::new(
            params.clone(),
            HybridInit {
                speed_m_s: 8.0,
                ..HybridInit::default()
            },
            1e-3,
        );
        let env = Environment::default();
        let mut last_set = None;
        for (k, gear) in [2u8, 3, 1, 0, 2, 2, 3, 0, 0, 1]
            .iter()
            .cycle()
            .take(40)
            .enumerate()
        {
            let cmd = HybridCommand {
                gear: *gear,
                sun_brake_engage: true,
                motor_enable: true,
                motor_torque_nm: 40.0,
                ..HybridCommand::default()
            };
            for _ in 0..(200 + 37 * k) {
                plant.step(&cmd, &env);
                let g = plant.gearbox.gear();
                if g != 0 {
                    last_set = Some(g);
                }
                let mut expected = ShaftVector::zeros();
                if let Some(g) = last_set {
                    expected[shaft::CARRIER] = 1.0;
                    expected[shaft::WHEEL] = -params.gearbox.overall_ratio(g);
                } else {
                    expected = plant.driveline.row_geometry(row::GEAR).clone_owned();
                }
                let held = plant.driveline.row_geometry(row::GEAR);
                for i in 0..5 {
                    assert_eq!(
                        held[i].to_bits(),
                        expected[i].to_bits(),
                        "gear {g}, shaft {i}"
                    );
                }
            }
        }
        assert!(last_set.is_some());
    }
}
