//! Guards issue 5: CAN fault injection, the pack sensor faults and the bus monitor allocate
//! nothing in the CAN loop's tick, with every fault kind and option open at once (counting
//! allocator; this binary holds only this test). Faults on the BMS make the HCU toggle in and
//! out of limp home, a path that allocated before (a driveline topology built for a new lock
//! combination; plant-rt's `Driveline::build_topology` now uses a fixed array).

use io_adapters::dbc::Network;
use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::driver::DriverParams;
use plant_rt::hybrid::{Environment, HybridInit};
use plant_rt::params::HybridParams;
use scenarios::can_loop::CanLoop;
use scenarios::cycles::DriveCycle;
use scenarios::direct::DriverInput;
use scenarios::faults::{FaultEngine, SensorFaults};
use scenarios::scenario::parse;

mod common;

const FAULTS: &str = r#"
name = "every_fault"
seed = 3
[drive]
cycle = "nedc"
[[fault]]
kind = "corrupt"
message = "MCU_Status"
probability = 0.5
from = 200.0
[[fault]]
kind = "corrupt"
node = "BMS"
valid_checksum = true
bits = 2
probability = 0.2
from = 200.0
[[fault]]
kind = "delay"
message = "ECU_Status"
delay_ms = 15.0
jitter_ms = 8.0
from = 200.0
[[fault]]
kind = "duplicate"
message = "PLANT_Shafts"
count = 2
from = 200.0
[[fault]]
kind = "dlc"
message = "MCU_Thermal"
dlc = 1
from = 200.0
[[fault]]
kind = "signal_override"
signal = "PLANT_PackSense.PackTempSensed"
value = 30.0
from = 200.0
[[fault]]
kind = "checksum"
message = "HCU_EngineCmd"
from = 200.0
[[fault]]
kind = "babble"
node = "ECU"
id = 1
period_ms = 0.5
from = 200.0
[[fault]]
kind = "babble"
node = "PLANT"
id = 2
load_pct = 10.0
from = 200.0
[[fault]]
kind = "counter"
message = "HCU_EngineCmd"
mode = "skip"
from = 200.0
[[fault]]
kind = "freeze"
message = "MCU_Electrical"
from = 200.0
[[fault]]
kind = "reorder"
message = "BMS_Limits"
depth = 3
from = 205.0
to = 230.0
[[fault]]
kind = "counter"
message = "BMS_State"
mode = "freeze"
from = 240.0
to = 260.0
[[fault]]
kind = "bus_off"
node = "ECU"
recovery = false
from = 250.0
to = 300.0
[[fault]]
kind = "bus_off"
node = "BMS"
from = 270.0
to = 280.0
[[fault]]
kind = "drop"
node = "PLANT"
probability = 0.1
from = 200.0
[[fault]]
kind = "drop"
message = "BMS_Limits"
every = 3
from = 290.0
[[fault]]
kind = "silence"
node = "HCU"
from = 380.0
[[fault]]
kind = "sensor_offset"
sensor = "pack_current"
value = 5.0
from = 200.0
[[fault]]
kind = "sensor_stuck"
sensor = "pack_temp"
from = 300.0
"#;

#[test]
fn fault_injection_and_the_monitor_allocate_nothing_in_the_tick() {
    let s = parse("every_fault.toml", FAULTS, std::path::Path::new(".")).unwrap();
    let nedc = DriveCycle::named("nedc").unwrap();
    let mut sim = CanLoop::new(
        HybridParams::minibus(),
        HybridInit::default(),
        StrategyParams::default(),
    )
    .unwrap();
    sim.attach_monitor().unwrap();
    sim.faults = Some(FaultEngine::new(&s.faults, &Network::minibus().unwrap(), s.seed).unwrap());
    let env = Environment::default();
    let preview = DriverParams::default().preview_s;
    let input = |t: f64| DriverInput::Track {
        target_m_s: nedc.speed_m_s(t),
        target_ahead_m_s: nedc.speed_m_s(t + preview),
    };
    let mut sensor_faults = SensorFaults::new(&s.faults);
    let mut limp_home_entries = 0u32;
    let mut step = |sim: &mut CanLoop, k: u64| {
        let valid = sim.hcu.bms_valid();
        let now = *sim.plant.sensors();
        let o = sensor_faults.apply(
            k as f64 * 1e-3,
            now.battery_current_a,
            now.battery_temp_c,
            Default::default(),
        );
        sim.plant_node.set_sensor_override(o);
        sim.step(input(k as f64 * 1e-3), &env);
        if valid && !sim.hcu.bms_valid() && k >= 195_000 {
            limp_home_entries += 1;
        }
        sim.clear_seen();
        if let Some(f) = sim.faults.as_mut() {
            f.clear_touched();
        }
    };
    for k in 0..195_000u64 {
        step(&mut sim, k);
    }
    let ((), allocations) = common::allocations_during(|| {
        for k in 195_000..390_000u64 {
            step(&mut sim, k);
        }
    });
    assert!(
        limp_home_entries >= 3,
        "the BMS faults put the HCU in limp home ({limp_home_entries} times)"
    );
    let o = sim.plant_node.sensor_override();
    assert!(
        o.pack_current_a.is_some() && o.pack_temp_c.is_some(),
        "the sensor faults act: {o:?}"
    );
    let fe = sim.faults.as_ref().unwrap();
    for (i, f) in s.faults.iter().enumerate().filter(|(_, f)| f.kind.is_can()) {
        assert!(
            fe.touched_by(i) > 0,
            "fault `{}` touched no frame",
            f.kind.name()
        );
    }
    assert_eq!(
        allocations, 0,
        "allocations in the CAN loop tick with faults"
    );
}
