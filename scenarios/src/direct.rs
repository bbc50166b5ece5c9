//! The direct loop: driver, reference strategy and plant joined by function calls (no CAN), one
//! 1 ms tick at a time. The controllers run every 10 ms, as they do on the bus.

use io_adapters::bms::BmsParams;
use io_adapters::hcu::strategy::{
    reference_strategy, Calibration, Mode, StrategyInputs, StrategyOutputs, StrategyParams,
    StrategyState,
};
use plant_rt::conventional::{ConventionalPlant, ManualShiftControl};
use plant_rt::driveline::RowState;
use plant_rt::driver::{Driver, DriverParams, Pedals};
use plant_rt::engine::EngineState;
use plant_rt::hybrid::{Environment, HybridCommand, HybridInit, HybridPlant};
use plant_rt::params::{ConventionalParams, HybridParams};

/// The plant tick.
pub const TICK_S: f64 = 1e-3;
/// Controller period in ticks (10 ms).
pub const CONTROL_PERIOD_TICKS: u64 = 10;

/// Where the driver's target comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriverInput {
    /// Track a speed (now and the preview ahead), m/s.
    Track {
        /// Target now.
        target_m_s: f64,
        /// Target `preview_s` ahead.
        target_ahead_m_s: f64,
    },
    /// Fixed pedals (full-load tests).
    Pedals(Pedals),
}

/// Battery limits the strategy obeys in the direct loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatteryLimits {
    /// Discharge current limit.
    pub discharge_a: f64,
    /// Charge current limit.
    pub charge_a: f64,
}

impl BatteryLimits {
    /// The BMS's own limits ([`BmsParams::limits_a`]: SOC and temperature tables and the voltage
    /// taper) at the plant's true SOC and temperature: the one definition the CAN loop's BMS
    /// publishes too, so both loops give the strategy the same limits.
    pub fn from_bms(bms: &BmsParams, soc: f64, temp_c: f64) -> Self {
        let (discharge_a, charge_a) = bms.limits_a(soc, temp_c);
        BatteryLimits {
            discharge_a,
            charge_a,
        }
    }
}

/// The hybrid minibus with its driver and reference controller, joined by function calls.
#[derive(Clone)]
pub struct HybridDirectLoop {
    /// The plant.
    pub plant: HybridPlant,
    driver: Driver,
    strategy_params: StrategyParams,
    calibration: Calibration,
    state: StrategyState,
    outputs: StrategyOutputs,
    pedals: Pedals,
    command: HybridCommand,
    tick: u64,
    /// Battery limits given to the strategy at its last step.
    pub limits: BatteryLimits,
    /// The BMS whose limit tables the direct loop applies.
    pub bms: BmsParams,
}

impl HybridDirectLoop {
    /// A loop over the given vehicle, start state and strategy tuning.
    pub fn new(params: HybridParams, init: HybridInit, strategy_params: StrategyParams) -> Self {
        let calibration = Calibration::from_params(&params);
        let driver = Driver::new(
            DriverParams::default(),
            params.vehicle.clone(),
            strategy_params.pedal_map,
        );
        let init = init.held_on_brake(driver.standstill_brake_nm());
        let plant = HybridPlant::new(params, init, TICK_S);
        HybridDirectLoop {
            plant,
            driver,
            strategy_params,
            calibration,
            state: StrategyState::default(),
            outputs: StrategyOutputs::default(),
            pedals: Pedals::default(),
            command: HybridCommand {
                gear: init.gear,
                sun_brake_engage: true,
                ..HybridCommand::default()
            },
            tick: 0,
            limits: BatteryLimits::from_bms(&BmsParams::default(), init.soc, init.battery_temp_c),
            bms: BmsParams::default(),
        }
    }

    /// The strategy's inputs from the plant's sensors (what the HCU would read on the bus).
    pub fn strategy_inputs(&self) -> StrategyInputs {
        let s = self.plant.sensors();
        StrategyInputs {
            pedals: self.pedals,
            vehicle_speed_m_s: s.vehicle_speed_m_s,
            grade_pct: s.grade_pct,
            engine_speed_rad_s: s.engine_speed_rad_s,
            engine_torque_nm: s.engine_torque_nm,
            engine_running: s.engine_state == EngineState::Running,
            ring_speed_rad_s: s.ring_speed_rad_s,
            carrier_speed_rad_s: s.carrier_speed_rad_s,
            motor_torque_limit_nm: s.motor_torque_limit_nm,
            soc: s.battery_soc,
            dc_voltage_v: s.battery_voltage_v,
            discharge_limit_a: self.limits.discharge_a,
            charge_limit_a: self.limits.charge_a,
            gear: s.gear,
            in_gear: s.in_gear,
            clutch_locked: s.clutch == RowState::Locked,
            sun_brake_locked: s.sun_brake == RowState::Locked,
            ring_brake_locked: s.ring_brake == RowState::Locked,
            ring_brake_open: s.ring_brake == RowState::Open,
            sun_brake_open: s.sun_brake == RowState::Open,
            limp_home: false,
        }
    }

    /// One 1 ms tick: every 10 ms the driver and the strategy decide; the plant steps.
    pub fn step(&mut self, input: DriverInput, env: &Environment) {
        if self.tick.is_multiple_of(CONTROL_PERIOD_TICKS) {
            let dt = TICK_S * CONTROL_PERIOD_TICKS as f64;
            let v = self.plant.sensors().vehicle_speed_m_s;
            self.pedals = match input {
                DriverInput::Track {
                    target_m_s,
                    target_ahead_m_s,
                } => self
                    .driver
                    .step(target_m_s, target_ahead_m_s, v, env.grade_pct, dt),
                DriverInput::Pedals(p) => p,
            };
            let s = self.plant.sensors();
            self.limits = BatteryLimits::from_bms(&self.bms, s.battery_soc, s.battery_temp_c);
            let inputs = self.strategy_inputs();
            let (state, outputs) = reference_strategy(
                &self.strategy_params,
                &self.calibration,
                &self.state,
                &inputs,
                dt,
            );
            self.state = state;
            self.outputs = outputs;
            self.command = outputs.command;
        }
        self.plant.step(&self.command, env);
        self.tick += 1;
    }

    /// The pedals the driver is pressing.
    pub fn pedals(&self) -> Pedals {
        self.pedals
    }

    /// The strategy's last decision.
    pub fn outputs(&self) -> &StrategyOutputs {
        &self.outputs
    }

    /// Operating mode.
    pub fn mode(&self) -> Mode {
        self.state.mode
    }
}

/// The conventional minibus with its driver and manual-shift control.
#[derive(Clone)]
pub struct ConventionalDirectLoop {
    /// The plant.
    pub plant: ConventionalPlant,
    driver: Driver,
    control: ManualShiftControl,
    pedals: Pedals,
    command: plant_rt::conventional::ConventionalCommand,
    tick: u64,
}

impl ConventionalDirectLoop {
    /// A loop over the given vehicle, at rest with the engine idling; its pedals mean
    /// [`ManualShiftControl::pedal_map`].
    pub fn new(params: ConventionalParams) -> Self {
        let pedal_map = ManualShiftControl::pedal_map(&params);
        let driver = Driver::new(DriverParams::default(), params.vehicle.clone(), pedal_map);
        ConventionalDirectLoop {
            plant: ConventionalPlant::new(params, TICK_S)
                .held_on_brake(driver.standstill_brake_nm()),
            driver,
            control: ManualShiftControl::new(pedal_map),
            pedals: Pedals::default(),
            command: Default::default(),
            tick: 0,
        }
    }

    /// One 1 ms tick.
    pub fn step(&mut self, input: DriverInput, env: &Environment) {
        if self.tick.is_multiple_of(CONTROL_PERIOD_TICKS) {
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
            self.command = self.control.step(self.plant.params(), self.pedals, &s, dt);
        }
        self.plant.step(&self.command, env);
        self.tick += 1;
    }

    /// The pedals the driver is pressing.
    pub fn pedals(&self) -> Pedals {
        self.pedals
    }

    /// The command the shift control gave last (engine, gear, clutch, friction brake).
    pub fn command(&self) -> plant_rt::conventional::ConventionalCommand {
        self.command
    }
}

/// The world of a lockstep or real-time run of the direct loop: the minibus and its cycle.
pub struct CycleWorld {
    /// Driver, strategy and plant.
    pub sim: HybridDirectLoop,
    /// The cycle the driver follows.
    pub cycle: crate::cycles::DriveCycle,
    /// Road and weather.
    pub env: Environment,
}

impl CycleWorld {
    /// The paper's minibus on `cycle` (embedded parameters, default start state and strategy).
    pub fn minibus(cycle: crate::cycles::DriveCycle) -> Self {
        CycleWorld {
            sim: HybridDirectLoop::new(
                HybridParams::minibus(),
                HybridInit::default(),
                StrategyParams::default(),
            ),
            cycle,
            env: Environment::default(),
        }
    }
}

impl plant_rt::executive::StateHash for CycleWorld {
    fn hash_state(&self, h: &mut plant_rt::executive::Fnv1a) {
        self.sim.plant.hash_state(h);
    }
}

/// The direct loop as one executive task: every tick the driver reads the cycle, the strategy
/// decides every 10 ms, the plant steps 1 ms.
pub struct DirectLoopTask;

impl plant_rt::executive::Task<CycleWorld> for DirectLoopTask {
    fn name(&self) -> &str {
        "direct-loop"
    }

    fn step(&mut self, tick: u64, w: &mut CycleWorld) {
        let t = tick as f64 * TICK_S;
        let preview = DriverParams::default().preview_s;
        let input = DriverInput::Track {
            target_m_s: w.cycle.speed_m_s(t),
            target_ahead_m_s: w.cycle.speed_m_s(t + preview),
        };
        let env = w.env;
        w.sim.step(input, &env);
    }
}
