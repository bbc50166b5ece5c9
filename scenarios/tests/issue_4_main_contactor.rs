//! Issue 4 (BMS contactor state): on the CAN loop the plant's main contactor follows the BMS's
//! `BMS_State.ContactorState`. At key-on it is open and the pack gives nothing; the BMS's precharge
//! charges the DC link through the resistor; only once it is closed do the loads draw. Without
//! a BMS on the bus it never closes.

use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::driver::Pedals;
use plant_rt::engine::EngineState;
use plant_rt::hv_bus::MainContactor;
use plant_rt::hybrid::{Environment, HybridInit};
use plant_rt::params::HybridParams;
use scenarios::can_loop::CanLoop;
use scenarios::direct::DriverInput;

const FLOORED: DriverInput = DriverInput::Pedals(Pedals {
    accelerator: 1.0,
    brake: 0.0,
});

fn key_on() -> CanLoop {
    CanLoop::new(
        HybridParams::minibus(),
        HybridInit::default(),
        StrategyParams::default(),
    )
    .unwrap()
}

#[test]
fn the_bms_precharges_the_link_and_closes_the_contactor_before_the_loads_draw() {
    let mut sim = key_on();
    let p = HybridParams::minibus().hv_bus;
    let env = Environment::default();
    let emf_v = sim.plant.battery().emf_v();
    let (mut precharge_from, mut closed_at) = (None, None);
    let mut link_before_v = 0.0;
    let mut cranked_before_closing = false;
    for k in 0..3000u64 {
        let t = (k + 1) as f64 * 1e-3;
        sim.step(FLOORED, &env);
        let s = *sim.plant.sensors();
        if closed_at.is_none() && s.engine_state != EngineState::Stopped {
            cranked_before_closing = true;
        }
        match s.main_contactor {
            MainContactor::Open => {
                assert!(precharge_from.is_none(), "opened again at {t} s");
                assert_eq!(
                    s.battery_current_a, 0.0,
                    "pack current with the contactor open"
                );
                assert!(
                    s.hv_link_voltage_v < 1e-9,
                    "{t} s: link {} V",
                    s.hv_link_voltage_v
                );
            }
            MainContactor::Precharge => {
                assert!(closed_at.is_none(), "precharge after closing, at {t} s");
                precharge_from.get_or_insert(t);
                // The RC charging current: at most e / R_pre, decaying; no load draws.
                let i_max = emf_v / p.precharge_resistance_ohm;
                assert!(
                    s.battery_current_a > 0.0 && s.battery_current_a <= i_max,
                    "{t} s: {} A",
                    s.battery_current_a
                );
                assert!(s.hv_link_voltage_v > link_before_v, "the link charges");
                assert_eq!(
                    s.motor_torque_nm, 0.0,
                    "the inverter waits for the contactor"
                );
            }
            MainContactor::Closed => {
                if closed_at.is_none() {
                    // The BMS closes on the link voltage (stop 23): 95 % of the pack's.
                    assert!(
                        link_before_v >= 0.95 * (emf_v - 1.0),
                        "closed onto a link at {link_before_v} V, EMF {emf_v} V"
                    );
                }
                let at = *closed_at.get_or_insert(t);
                // The precharged link is within 0.3 % of the pack: the small inrush settles it
                // in a few steps (`plant_rt::hv_bus`), and from then it is the terminal voltage.
                if t > at + 0.01 {
                    assert_eq!(s.hv_link_voltage_v, s.battery_voltage_v, "at {t} s");
                }
            }
        }
        link_before_v = s.hv_link_voltage_v;
    }
    let from = precharge_from.expect("the BMS precharged");
    let closed = closed_at.expect("the BMS closed the contactor");
    // The BMS's first BMS_State, seen within one PLANT step.
    assert!(from <= 0.02, "precharge from {from} s");
    // Since stop 23 the BMS closes when the sensed link is at 95 % of the pack: 3 time constants
    // of the precharge, (R_pre + r) C with the pack's r of about 0.46 ohm. It sees the link
    // through PLANT_PackSense (10 ms) and sends BMS_State at once; the PLANT node reads it at
    // its next step: 0 to 30 ms later. (Until stop 23: a 300 ms timer.)
    let three_tau_s =
        |r_ohm: f64| 3.0 * (p.precharge_resistance_ohm + r_ohm) * p.link_capacitance_f;
    let precharge_s = closed - from;
    assert!(
        precharge_s >= three_tau_s(0.0) && precharge_s <= three_tau_s(1.0) + 0.03,
        "precharge {precharge_s} s"
    );
    let s = sim.plant.sensors();
    assert!(
        s.vehicle_speed_m_s > 1.0,
        "drives once closed: {} m/s",
        s.vehicle_speed_m_s
    );
    let l = sim.plant.ledger();
    assert!(l.closure_error() < 1e-9, "{}", l.closure_error());
    // An RC charge to the fraction f draws C e^2 f from the source (half stored, half burnt);
    // about 6 time constants give f = 0.997, less the pack's own share of the heat.
    let c_e2 = p.link_capacitance_f * emf_v * emf_v;
    assert!(
        l.link_charge_j > 0.97 * c_e2 && l.link_charge_j < c_e2,
        "{} J against C e^2 = {c_e2} J",
        l.link_charge_j
    );
    // The 12 V battery carried the auxiliaries until the contactor closed, and the starter if
    // the HCU cranked the engine before (a floored accelerator with DCL = 0 asks for it).
    let params = HybridParams::minibus();
    let aux_j = params.auxiliary.power_w * closed;
    let starter_j = if cranked_before_closing {
        params.engine.starter_power_w * closed
    } else {
        0.0
    };
    assert!(
        l.low_voltage_battery_j >= aux_j - 1.0 && l.low_voltage_battery_j <= aux_j + starter_j + 1.0,
        "12 V battery {} J until {closed} s (auxiliaries {aux_j} J, cranked: {cranked_before_closing})",
        l.low_voltage_battery_j
    );
}

#[test]
fn without_a_bms_on_the_bus_the_contactor_stays_open_and_the_pack_gives_nothing() {
    let mut sim = key_on();
    sim.drop_bms_from_ns = Some(0);
    let env = Environment::default();
    for k in 0..3000u64 {
        sim.step(FLOORED, &env);
        let s = sim.plant.sensors();
        assert_eq!(s.main_contactor, MainContactor::Open, "at tick {k}");
        assert_eq!(s.battery_current_a, 0.0, "at tick {k}");
        assert_eq!(s.motor_torque_nm, 0.0, "at tick {k}");
        assert_eq!(s.hv_link_voltage_v, 0.0, "at tick {k}");
    }
    let l = sim.plant.ledger();
    assert_eq!(l.link_charge_j, 0.0);
    assert!(l.closure_error() < 1e-9, "{}", l.closure_error());
}

/// Runs the ECE-15 with `BMS_State.ContactorState` overridden to Open from 60 s (the cycle
/// accelerating on the motor), plus `faults`, and returns the checks' results.
fn opened_under_load(faults: &str) -> Vec<scenarios::checks::CheckResult> {
    let text = format!(
        "name = \"open_under_load\"\n[drive]\ncycle = \"ece15\"\n\
        [[fault]]\nkind = \"signal_override\"\nsignal = \"BMS_State.ContactorState\"\n\
        value = 0.0\nfrom = 60.0\n{faults}\
        [[check]]\nname = \"open\"\nkind = \"signal_range\"\nsignal = \"main_contactor\"\n\
        from = 60.2\nmax = 0.0\n\
        [[check]]\nname = \"no_pack_current\"\nkind = \"signal_range\"\n\
        signal = \"battery_current_a\"\nfrom = 60.2\nmin = 0.0\nmax = 0.0\n\
        [[check]]\nname = \"no_motor_torque\"\nkind = \"signal_range\"\n\
        signal = \"motor_torque_nm\"\nfrom = 60.2\nmin = 0.0\nmax = 0.0\n\
        [[check]]\nname = \"engine_held\"\nkind = \"signal_range\"\n\
        signal = \"engine_speed_rpm\"\nmax = 4100.0\n\
        [[check]]\nname = \"trace\"\nkind = \"speed_trace\"\ntolerance_kmh = 4.5\n"
    );
    let s = scenarios::scenario::parse("s.toml", &text, std::path::Path::new("."))
        .unwrap_or_else(|e| panic!("{e}"));
    scenarios::runner::run(&s, &|_| {})
        .unwrap_or_else(|e| panic!("{e}"))
        .result
        .checks
}

/// The contactor opens under load: the pack gives nothing from then on, the HCU sees high
/// voltage lost and goes to its engine-only limp home, and the minibus finishes the ECE-15 on its
/// engine. Until stop 23 the HCU did not read the contactor: it kept the planetary in hybrid
/// operation without the motor's reaction torque, the engine ran away to about 3900 rpm and the
/// minibus lost its drive.
#[test]
fn a_contactor_opened_under_load_sends_the_hcu_to_its_engine_only_limp_home() {
    let checks = opened_under_load("");
    for c in &checks {
        assert!(c.pass, "{}: {}", c.name, c.message);
    }
}

/// The same with the engine stopped too (`HCU_EngineCmd.EngineStartStopReq` overridden to stop
/// from 60 s): the minibus has no drive left. The driver floors the accelerator and the speed
/// falls: `speed_trace` must judge that and fail (until stop 22 a floored accelerator was never
/// judged, and a minibus standing 100 s against a target of 50 km/h passed).
#[test]
fn a_minibus_without_any_drive_fails_the_speed_trace() {
    let checks = opened_under_load(
        "[[fault]]\nkind = \"signal_override\"\nsignal = \"HCU_EngineCmd.EngineStartStopReq\"\n\
         value = 2.0\nfrom = 60.0\n",
    );
    let by_name = |n: &str| checks.iter().find(|c| c.name == n).unwrap();
    assert!(by_name("open").pass, "{}", by_name("open").message);
    let pack = by_name("no_pack_current");
    assert!(pack.pass, "{}", pack.message);
    let trace = by_name("trace");
    assert!(!trace.pass, "{}", trace.message);
    assert!(trace.measured > 40.0, "{}", trace.message);
}

/// A BMS that skips the precharge (BMS_State.ContactorState overridden to Closed from key-on):
/// the pack charges the empty link through its own 0.46 ohm, an inrush of hundreds of amperes
/// that a current check sees (a real contactor would weld).
#[test]
fn closing_onto_an_empty_link_draws_the_inrush_through_the_pack() {
    let text = "name = \"no_precharge\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 1.0\n\
        [output]\ntelemetry_period_ms = 1\n\
        [[fault]]\nkind = \"signal_override\"\nsignal = \"BMS_State.ContactorState\"\n\
        value = 2.0\nat = 0.0\n\
        [[check]]\nname = \"current\"\nkind = \"signal_range\"\nsignal = \"battery_current_a\"\n\
        max = 50.0\n\
        [[check]]\nname = \"settled\"\nkind = \"signal_range\"\nsignal = \"hv_link_voltage_v\"\n\
        from = 0.05\nmin = 315.0\n";
    let s = scenarios::scenario::parse("s.toml", text, std::path::Path::new("."))
        .unwrap_or_else(|e| panic!("{e}"));
    let out = scenarios::runner::run(&s, &|_| {}).unwrap_or_else(|e| panic!("{e}"));
    let by_name = |n: &str| out.result.checks.iter().find(|c| c.name == n).unwrap();
    let current = by_name("current");
    assert!(!current.pass, "{}", current.message);
    // 1 mF charged by about 285 V in the first 1 ms step: a mean of about 290 A.
    assert!(
        current.measured > 200.0 && current.measured < 400.0,
        "{}",
        current.message
    );
    assert!(by_name("settled").pass, "{}", by_name("settled").message);
}

/// Stop 27, found by review: a key-on within the devices' after-runs (a key-off of 20 ms to
/// 1.3 s) must not leave a frame the old devices sent to be taken after it: the PLANT node then
/// rejected the new HCU's or BMS's first frame for its counter, and the contactor closed up to
/// 274 ms after the key-on instead of about 170 ms. Every such key-on now closes within 200 ms,
/// and the PLANT node rejects no driveline command.
#[test]
fn a_key_on_within_the_after_run_takes_the_new_devices_first_frames() {
    let env = Environment::default();
    let stand = DriverInput::Pedals(Pedals {
        accelerator: 0.0,
        brake: 0.3,
    });
    let mut worst_close_ms = 0;
    for key_off_ms in (20..1300u64).step_by(13) {
        let mut sim = key_on();
        for _ in 0..1000 {
            sim.step(stand, &env);
        }
        assert_eq!(sim.plant.sensors().main_contactor, MainContactor::Closed);
        sim.set_ignition(false);
        for _ in 0..key_off_ms {
            sim.step(stand, &env);
        }
        sim.set_ignition(true);
        // Closed again after the new precharge (the old BMS's Open may not have reached the
        // contactor before a key-on this quick).
        let (mut closed_ms, mut reopened) = (None, false);
        for ms in 1..=400u64 {
            sim.step(stand, &env);
            if sim.plant.sensors().main_contactor != MainContactor::Closed {
                reopened = true;
            } else if reopened {
                closed_ms.get_or_insert(ms);
            }
        }
        let closed_ms = closed_ms.unwrap_or(u64::MAX);
        worst_close_ms = worst_close_ms.max(closed_ms);
        assert!(
            closed_ms <= 200,
            "key-off {key_off_ms} ms: closed {closed_ms} ms after the key-on"
        );
        assert_eq!(
            sim.plant_node.command_guard().rejected_counter(),
            0,
            "key-off {key_off_ms} ms: a driveline command rejected"
        );
    }
    assert!(
        worst_close_ms >= 100,
        "the precharge takes its 100 ms at least"
    );
}
