//! Issue 4: the emulated motor controller accepts only enabled, valid and fresh torque commands,
//! ramps to zero on a watchdog trip and latches until re-enabled, and enforces the envelope, the
//! DC voltage window and the DC current limit.

use io_adapters::dbc::{checksum, decode, encode, Network};
use io_adapters::device::STEP_PERIOD_NS;
use io_adapters::mcu::{Mcu, McuParams, McuState};
use io_adapters::CanFrame;
use plant_rt::motor::{electrical_power_w, torque_limit_nm};

const MS: u64 = 1_000_000;

struct Cmd {
    torque_nm: f64,
    enable: bool,
    direction: u8,
    discharge_a: f64,
    charge_a: f64,
}

impl Cmd {
    fn fwd(torque_nm: f64) -> Self {
        Cmd {
            torque_nm,
            enable: true,
            direction: 1,
            discharge_a: 300.0,
            charge_a: 300.0,
        }
    }
}

/// The MCU's peers on the bus: the HCU's commands and the BMS's `BMS_State`, each sealed with
/// its next rolling counter.
struct Hcu {
    net: Network,
    counter: u8,
    bms_counter: u8,
}

impl Hcu {
    fn new() -> Self {
        Hcu {
            net: Network::minibus().unwrap(),
            counter: 0,
            bms_counter: 0,
        }
    }

    /// A `BMS_State` with `ContactorState` = `state`.
    fn bms_state(&mut self, state: u8) -> CanFrame {
        let m = self.net.message("BMS_State").unwrap();
        let mut d = [0u8; 8];
        encode(
            &mut d,
            m.signal("ContactorState").unwrap(),
            f64::from(state),
        );
        m.protection.unwrap().seal(m.id(), &mut d, self.bms_counter);
        self.bms_counter = checksum::next_counter(self.bms_counter);
        m.handle.frame(&d)
    }

    /// A sealed HCU_MotorCmd with the next counter.
    fn frame(&mut self, c: &Cmd) -> CanFrame {
        let f = self.frame_with_counter(c, self.counter);
        self.counter = checksum::next_counter(self.counter);
        f
    }

    fn frame_with_counter(&self, c: &Cmd, counter: u8) -> CanFrame {
        let m = self.net.message("HCU_MotorCmd").unwrap();
        let mut d = [0u8; 8];
        encode(&mut d, m.signal("MotorTorqueCmd").unwrap(), c.torque_nm);
        encode(
            &mut d,
            m.signal("MotorEnableCmd").unwrap(),
            f64::from(u8::from(c.enable)),
        );
        encode(
            &mut d,
            m.signal("MotorDirectionCmd").unwrap(),
            f64::from(c.direction),
        );
        encode(
            &mut d,
            m.signal("McuDischargeCurrentLimit").unwrap(),
            c.discharge_a,
        );
        encode(
            &mut d,
            m.signal("McuChargeCurrentLimit").unwrap(),
            c.charge_a,
        );
        m.protection.unwrap().seal(m.id(), &mut d, counter);
        m.handle.frame(&d)
    }
}

/// The default MCU, except that it enables at once: the tests that use it are about what an
/// enabled inverter does. The 20 ms enable time has its own tests (`default_mcu`).
fn mcu(net: &Network) -> Mcu {
    mcu_with(
        net,
        McuParams {
            enable_time_ms: 0,
            ..McuParams::default()
        },
    )
}

fn default_mcu(net: &Network) -> Mcu {
    mcu_with(net, McuParams::default())
}

fn mcu_with(net: &Network, params: McuParams) -> Mcu {
    let mut m = Mcu::new(params, net).unwrap();
    m.set_measurements(100.0, 320.0, 0.0, 60.0, 60.0);
    m
}

fn step(m: &mut Mcu, t_ns: u64, rx: &[CanFrame]) -> Vec<CanFrame> {
    let mut out = Vec::new();
    m.step(t_ns, rx, &mut |f| out.push(f));
    out
}

fn status_torque(net: &Network, frames: &[CanFrame]) -> f64 {
    let st = net.message("MCU_Status").unwrap();
    let f = frames.iter().find(|f| st.handle.matches(f)).unwrap();
    decode(f.payload(), st.signal("MotorTorqueActual").unwrap())
}

#[test]
fn accepts_a_valid_command_and_applies_it() {
    let mut hcu = Hcu::new();
    let mut m = default_mcu(&hcu.net);
    assert_eq!(m.state(), McuState::Off);
    // Enabling takes the enable time (20 ms): Ready and no torque until then.
    assert_eq!(McuParams::default().enable_time_ms, 20);
    for t_ms in [0, 10] {
        let out = step(&mut m, t_ms * MS, &[hcu.frame(&Cmd::fwd(100.0))]);
        assert_eq!(m.torque_output_nm(), 0.0, "torque at {t_ms} ms");
        assert_eq!(m.state(), McuState::Ready);
        assert_eq!(status_torque(&hcu.net, &out), 0.0);
    }
    let out = step(&mut m, 20 * MS, &[hcu.frame(&Cmd::fwd(100.0))]);
    assert!((m.torque_output_nm() - 100.0).abs() < 0.05);
    assert_eq!(m.state(), McuState::Running);
    assert!((status_torque(&hcu.net, &out) - 100.0).abs() < 0.05);
    // Reverse negates a positive command.
    let mut c = Cmd::fwd(80.0);
    c.direction = 2;
    step(&mut m, 30 * MS, &[hcu.frame(&c)]);
    assert!((m.torque_output_nm() + 80.0).abs() < 0.05);
    // Neutral gives no torque.
    c.direction = 0;
    step(&mut m, 40 * MS, &[hcu.frame(&c)]);
    assert_eq!(m.torque_output_nm(), 0.0);
    assert_eq!(m.state(), McuState::Ready);
    // Neutral keeps the inverter enabled: Forward gives torque at once.
    c.direction = 1;
    step(&mut m, 50 * MS, &[hcu.frame(&c)]);
    assert!((m.torque_output_nm() - 80.0).abs() < 0.05);
    // Disabled, the enable time starts again from the next command with the bit high.
    c.enable = false;
    step(&mut m, 60 * MS, &[hcu.frame(&c)]);
    assert_eq!(m.torque_output_nm(), 0.0);
    assert_eq!(m.state(), McuState::Ready);
    c.enable = true;
    for t_ms in [70, 80] {
        step(&mut m, t_ms * MS, &[hcu.frame(&c)]);
        assert_eq!(m.torque_output_nm(), 0.0, "torque at {t_ms} ms");
    }
    step(&mut m, 90 * MS, &[hcu.frame(&c)]);
    assert!((m.torque_output_nm() - 80.0).abs() < 0.05);
}

#[test]
fn an_enable_time_of_zero_gives_torque_with_the_first_command() {
    let mut hcu = Hcu::new();
    let mut m = mcu(&hcu.net);
    step(&mut m, 0, &[hcu.frame(&Cmd::fwd(100.0))]);
    assert!((m.torque_output_nm() - 100.0).abs() < 0.05);
    assert_eq!(m.state(), McuState::Running);
}

#[test]
fn rejects_bad_checksum_and_sets_the_fault_after_three() {
    let mut hcu = Hcu::new();
    let mut m = mcu(&hcu.net);
    step(&mut m, 0, &[hcu.frame(&Cmd::fwd(50.0))]);
    for k in 1..=3u64 {
        let mut bad = hcu.frame(&Cmd::fwd(150.0));
        bad.data[7] ^= 0x5A;
        step(&mut m, k * 10 * MS, &[bad]);
        assert!((m.torque_output_nm() - 50.0).abs() < 0.05, "bad frame used");
        assert_eq!(m.faults().checksum, k >= 3);
    }
    assert_eq!(m.command_guard().rejected_checksum(), 3);
    // A payload copied under another identifier fails too.
    let mut other = hcu.frame(&Cmd::fwd(150.0));
    other.id = 0x111;
    step(&mut m, 40 * MS, &[other]);
    assert!((m.torque_output_nm() - 50.0).abs() < 0.05);
    // The next good frame (counter follows the last good one, 0 -> 1) is accepted and clears it.
    let good = hcu.frame_with_counter(&Cmd::fwd(150.0), 1);
    step(&mut m, 50 * MS, &[good]);
    assert!((m.torque_output_nm() - 150.0).abs() < 0.05);
    assert!(!m.faults().checksum);
}

#[test]
fn rejects_repeated_or_skipped_counter() {
    let hcu = Hcu::new();
    let mut m = mcu(&hcu.net);
    step(&mut m, 0, &[hcu.frame_with_counter(&Cmd::fwd(50.0), 0)]);
    // Repeated counter 0: rejected.
    step(
        &mut m,
        10 * MS,
        &[hcu.frame_with_counter(&Cmd::fwd(150.0), 0)],
    );
    assert!((m.torque_output_nm() - 50.0).abs() < 0.05);
    // Skipped (0 -> 2): rejected.
    step(
        &mut m,
        20 * MS,
        &[hcu.frame_with_counter(&Cmd::fwd(150.0), 2)],
    );
    assert!((m.torque_output_nm() - 50.0).abs() < 0.05);
    assert!(!m.faults().counter);
    // Third in a row (2 -> 2): the counter fault is set.
    step(
        &mut m,
        30 * MS,
        &[hcu.frame_with_counter(&Cmd::fwd(150.0), 2)],
    );
    assert!(m.faults().counter);
    assert_eq!(m.command_guard().rejected_counter(), 3);
    // In sequence again (2 -> 3): accepted.
    step(
        &mut m,
        40 * MS,
        &[hcu.frame_with_counter(&Cmd::fwd(150.0), 3)],
    );
    assert!((m.torque_output_nm() - 150.0).abs() < 0.05);
    assert!(!m.faults().counter);
}

#[test]
fn disabled_command_gives_no_torque() {
    let mut hcu = Hcu::new();
    let mut m = mcu(&hcu.net);
    let mut c = Cmd::fwd(100.0);
    c.enable = false;
    step(&mut m, 0, &[hcu.frame(&c)]);
    assert_eq!(m.torque_output_nm(), 0.0);
    assert_eq!(m.state(), McuState::Ready);
    step(&mut m, 10 * MS, &[hcu.frame(&Cmd::fwd(100.0))]);
    assert!((m.torque_output_nm() - 100.0).abs() < 0.05);
    step(&mut m, 20 * MS, &[hcu.frame(&c)]);
    assert_eq!(m.torque_output_nm(), 0.0, "disable cuts torque at once");
}

#[test]
fn watchdog_ramps_to_zero_and_latches_until_re_enabled() {
    let mut hcu = Hcu::new();
    let mut m = default_mcu(&hcu.net);
    m.set_measurements(50.0, 320.0, 40.0, 60.0, 60.0);
    let mut t = 0;
    for _ in 0..10 {
        step(&mut m, t, &[hcu.frame(&Cmd::fwd(240.0))]);
        t += STEP_PERIOD_NS;
    }
    let last_cmd = t - STEP_PERIOD_NS;
    assert!((m.torque_output_nm() - 240.0).abs() < 0.05);
    // Commands stop. Up to the 50 ms watchdog time the last command holds.
    let mut trace = Vec::new();
    while t <= last_cmd + 200 * MS {
        step(&mut m, t, &[]);
        trace.push((t - last_cmd, m.torque_output_nm(), m.faults().watchdog));
        t += STEP_PERIOD_NS;
    }
    for &(age, torque, wd) in &trace {
        if age <= 50 * MS {
            assert!((torque - 240.0).abs() < 0.05 && !wd, "{age} {torque}");
        }
        if age >= 160 * MS {
            assert_eq!(torque, 0.0, "still {torque} Nm at {} ms", age / MS);
            assert!(wd);
        }
    }
    // A ramp, not a cut: some step in between has torque strictly between 0 and 240.
    assert!(trace
        .iter()
        .any(|&(_, tq, wd)| wd && tq > 1.0 && tq < 239.0));
    // Ramp rate: 240 Nm in 0.1 s -> 24 Nm per 10 ms step.
    let ramp: Vec<f64> = trace.iter().filter(|s| s.2).map(|s| s.1).collect();
    assert!((ramp[0] - 216.0).abs() < 0.1, "{ramp:?}");
    assert_eq!(m.state(), McuState::Fault);

    // Fresh enabled commands do not clear the latch.
    for _ in 0..5 {
        step(&mut m, t, &[hcu.frame(&Cmd::fwd(240.0))]);
        t += STEP_PERIOD_NS;
        assert_eq!(m.torque_output_nm(), 0.0);
        assert!(m.faults().watchdog);
    }
    // Enable low clears it; enable high brings torque back after the 20 ms enable time.
    let mut off = Cmd::fwd(240.0);
    off.enable = false;
    step(&mut m, t, &[hcu.frame(&off)]);
    t += STEP_PERIOD_NS;
    assert!(!m.faults().watchdog);
    assert_eq!(m.torque_output_nm(), 0.0);
    for _ in 0..2 {
        step(&mut m, t, &[hcu.frame(&Cmd::fwd(240.0))]);
        t += STEP_PERIOD_NS;
        assert_eq!(m.torque_output_nm(), 0.0);
        assert_eq!(m.state(), McuState::Ready);
    }
    step(&mut m, t, &[hcu.frame(&Cmd::fwd(240.0))]);
    assert!((m.torque_output_nm() - 240.0).abs() < 0.05);
    assert_eq!(m.state(), McuState::Running);
}

#[test]
fn envelope_and_thermal_derating_from_the_motor_model() {
    let mut hcu = Hcu::new();
    let mut m = mcu(&hcu.net);
    let p = McuParams::default().motor;
    // Above base speed the 75 kW limit holds: 75000 / 600 = 125 Nm.
    m.set_measurements(600.0, 320.0, 0.0, 60.0, 60.0);
    step(&mut m, 0, &[hcu.frame(&Cmd::fwd(240.0))]);
    assert!((m.torque_output_nm() - 125.0).abs() < 0.05);
    assert!((m.torque_output_nm() - torque_limit_nm(&p, 600.0, 320.0, 60.0)).abs() < 1e-9);
    step(&mut m, 10 * MS, &[hcu.frame(&Cmd::fwd(-240.0))]);
    assert!(
        (m.torque_output_nm() + 125.0).abs() < 0.05,
        "both directions"
    );
    // Hot winding: derated to the 30 kW continuous rating -> 100 Nm at 300 rad/s.
    m.set_measurements(300.0, 320.0, 0.0, 160.0, 80.0);
    step(&mut m, 20 * MS, &[hcu.frame(&Cmd::fwd(240.0))]);
    assert!((m.torque_output_nm() - 100.0).abs() < 0.05);
    assert_eq!(m.state(), McuState::Derating);
    assert!((m.limited_torque_pct() - 100.0 * 100.0 / 240.0).abs() < 0.1);
    // Over-temperature: torque off and the fault bit.
    m.set_measurements(300.0, 320.0, 0.0, 175.0, 80.0);
    step(&mut m, 30 * MS, &[hcu.frame(&Cmd::fwd(240.0))]);
    assert_eq!(m.torque_output_nm(), 0.0);
    assert!(m.faults().over_temperature);
}

#[test]
fn dc_voltage_window_derates_and_shuts_off() {
    let mut hcu = Hcu::new();
    let mut m = mcu(&hcu.net);
    let mut t = 0;
    let mut run = |m: &mut Mcu, hcu: &mut Hcu, v: f64, torque: f64| {
        m.set_measurements(100.0, v, 0.0, 60.0, 60.0);
        step(m, t, &[hcu.frame(&Cmd::fwd(torque))]);
        t += STEP_PERIOD_NS;
        m.torque_output_nm()
    };
    assert!((run(&mut m, &mut hcu, 320.0, 240.0) - 240.0).abs() < 0.05);
    assert!((run(&mut m, &mut hcu, 400.0, -240.0) + 240.0).abs() < 0.05);
    // 225 V: half way from the 250 V full-power edge to the 200 V cut-off -> 120 Nm.
    assert!((run(&mut m, &mut hcu, 225.0, 240.0) - 120.0).abs() < 0.05);
    assert_eq!(m.state(), McuState::Derating);
    // Below the cut-off: nothing, under-voltage fault.
    assert_eq!(run(&mut m, &mut hcu, 195.0, 240.0), 0.0);
    assert!(m.faults().under_voltage);
    assert_eq!(m.state(), McuState::Fault);
    // 440 V: regeneration derated to (450 - 440) / 50 = 20 % -> 48 Nm; motoring not.
    assert!((run(&mut m, &mut hcu, 440.0, -240.0) + 48.0).abs() < 0.05);
    assert!((run(&mut m, &mut hcu, 440.0, 240.0) - 240.0).abs() < 0.05);
    assert_eq!(run(&mut m, &mut hcu, 455.0, -240.0), 0.0);
    assert!(m.faults().over_voltage);
}

#[test]
fn dc_current_limit_by_command_in_both_directions() {
    let mut hcu = Hcu::new();
    let mut m = mcu(&hcu.net);
    let p = McuParams::default().motor;
    // The DC-link current, P_dc / V with the motor's losses in P_dc.
    let dc_a = |torque_nm: f64, speed_rad_s: f64| {
        electrical_power_w(&p, torque_nm, speed_rad_s, true) / 300.0
    };
    // 300 rad/s at 300 V with a 50 A discharge limit: the torque that draws exactly 50 A
    // (below the 50 Nm of shaft power alone, 50 x 300 / 300: the losses take their share).
    m.set_measurements(300.0, 300.0, 0.0, 60.0, 60.0);
    let mut c = Cmd::fwd(200.0);
    c.discharge_a = 50.0;
    c.charge_a = 20.0;
    step(&mut m, 0, &[hcu.frame(&c)]);
    let t = m.torque_output_nm();
    assert!(
        (dc_a(t, 300.0) - 50.0).abs() < 1e-6,
        "{t} Nm: {} A",
        dc_a(t, 300.0)
    );
    assert!(t > 40.0 && t < 50.0, "{t}");
    assert_eq!(m.state(), McuState::Derating);
    assert!(m.limited_torque_pct() < 25.0);
    // Regeneration: the torque that charges with exactly 20 A (more than 20 Nm: the losses
    // lower the charge current).
    c.torque_nm = -200.0;
    step(&mut m, 10 * MS, &[hcu.frame(&c)]);
    let t = m.torque_output_nm();
    assert!(
        (dc_a(t, 300.0) + 20.0).abs() < 1e-6,
        "{t} Nm: {} A",
        dc_a(t, 300.0)
    );
    assert!(t < -20.0 && t > -30.0, "{t}");
    // Turning backwards the signs swap: negative torque at negative speed is motoring.
    m.set_measurements(-300.0, 300.0, 0.0, 60.0, 60.0);
    step(&mut m, 20 * MS, &[hcu.frame(&c)]);
    let t = m.torque_output_nm();
    assert!(t < 0.0);
    assert!(
        (dc_a(t, -300.0) - 50.0).abs() < 1e-6,
        "{t} Nm: {} A",
        dc_a(t, -300.0)
    );
}

#[test]
fn sends_its_messages_at_their_rates_with_valid_protection() {
    let mut hcu = Hcu::new();
    let net = Network::minibus().unwrap();
    let mut m = mcu(&net);
    let st = net.message("MCU_Status").unwrap();
    let el = net.message("MCU_Electrical").unwrap();
    let th = net.message("MCU_Thermal").unwrap();
    let p = st.protection.unwrap();
    let mut frames = Vec::new();
    m.set_measurements(100.0, 321.5, 42.0, 75.0, 55.0);
    for k in 0..100u64 {
        let rx = [hcu.frame(&Cmd::fwd(60.0))];
        m.step(k * STEP_PERIOD_NS, &rx, &mut |f| frames.push(f));
    }
    let count = |h: io_adapters::dbc::MessageHandle| frames.iter().filter(|f| h.matches(f)).count();
    assert_eq!(count(st.handle), 100);
    assert_eq!(count(el.handle), 100);
    assert_eq!(count(th.handle), 10);
    let mut expected = 0u8;
    for f in frames.iter().filter(|f| st.handle.matches(f)) {
        assert_eq!(p.check(f.id, &f.data), (expected, true));
        expected = checksum::next_counter(expected);
    }
    let e = frames.iter().rev().find(|f| el.handle.matches(f)).unwrap();
    assert!((decode(e.payload(), el.signal("McuDcVoltage").unwrap()) - 321.5).abs() < 0.01);
    assert!((decode(e.payload(), el.signal("McuDcCurrent").unwrap()) - 42.0).abs() < 0.05);
    let s = frames.iter().rev().find(|f| st.handle.matches(f)).unwrap();
    let rpm = decode(s.payload(), st.signal("MotorSpeed").unwrap());
    assert!((rpm - 100.0 * 30.0 / std::f64::consts::PI).abs() < 1.0);
    let h = frames.iter().rev().find(|f| th.handle.matches(f)).unwrap();
    assert_eq!(decode(h.payload(), th.signal("MotorTemp").unwrap()), 75.0);
    assert_eq!(
        decode(h.payload(), th.signal("InverterTemp").unwrap()),
        55.0
    );
}

/// `ContactorState` values of `BMS_State`.
const OPEN: u8 = 0;
const PRECHARGE: u8 = 1;
const CLOSED: u8 = 2;
const FAULT: u8 = 4;

fn status_flag(net: &Network, frames: &[CanFrame], name: &str) -> f64 {
    let st = net.message("MCU_Status").unwrap();
    let f = frames.iter().find(|f| st.handle.matches(f)).unwrap();
    decode(f.payload(), st.signal(name).unwrap())
}

/// Stop 26. The active discharge: nothing before the BMS has reported Closed (key-on, the
/// precharge); after Closed, an Open (or Fault) report switches the resistor on and the torque
/// off, until the link is at most 60 V; a link held up (welded contacts) ends it after 2 s with
/// `McuFaultActiveDischarge`, which Closed clears. The flags go out in `MCU_Status`.
#[test]
fn the_link_is_discharged_once_the_pack_is_disconnected() {
    let mut hcu = Hcu::new();
    let net = Network::minibus().unwrap();
    let mut m = mcu(&net);
    let mut t = 0;
    // Open and precharging at key-on, a link of 320 V: no discharge.
    for state in [OPEN, PRECHARGE] {
        let out = step(
            &mut m,
            t,
            &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(state)],
        );
        t += STEP_PERIOD_NS;
        assert!(!m.active_discharge(), "state {state}: not closed yet");
        assert_eq!(status_flag(&net, &out, "McuActiveDischarge"), 0.0);
    }
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(CLOSED)],
    );
    t += STEP_PERIOD_NS;
    assert!(!m.active_discharge());
    assert_eq!(m.torque_output_nm(), 50.0);
    // Opened: the resistor goes on, the torque off, at the step that reads it.
    let out = step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(FAULT)],
    );
    t += STEP_PERIOD_NS;
    assert!(m.active_discharge());
    assert_eq!(m.torque_output_nm(), 0.0, "no torque while discharging");
    assert_eq!(status_flag(&net, &out, "McuActiveDischarge"), 1.0);
    // Down to 60 V: it ends, without a fault.
    m.set_measurements(100.0, 60.0, 0.0, 60.0, 60.0);
    let out = step(&mut m, t, &[hcu.frame(&Cmd::fwd(50.0))]);
    t += STEP_PERIOD_NS;
    assert!(!m.active_discharge());
    assert!(!m.faults().active_discharge);
    assert_eq!(status_flag(&net, &out, "McuActiveDischarge"), 0.0);

    // Discharged once: the link rising again (a new precharge) does not start it again.
    m.set_measurements(100.0, 100.0, 0.0, 60.0, 60.0);
    step(&mut m, t, &[hcu.frame(&Cmd::fwd(50.0))]);
    t += STEP_PERIOD_NS;
    assert!(
        !m.active_discharge(),
        "discharged once; the link rises again"
    );
    // A new precharge and Closed; then Open with the link held at 320 V for good.
    m.set_measurements(100.0, 320.0, 0.0, 60.0, 60.0);
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(PRECHARGE)],
    );
    t += STEP_PERIOD_NS;
    assert!(!m.active_discharge(), "precharging: the resistor is off");
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(CLOSED)],
    );
    t += STEP_PERIOD_NS;
    assert_eq!(m.torque_output_nm(), 50.0, "closed again: torque again");
    let opened_at = t;
    let mut last = Vec::new();
    while t < opened_at + 2000 * MS {
        let rx = if t == opened_at {
            vec![hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(OPEN)]
        } else {
            vec![hcu.frame(&Cmd::fwd(50.0))]
        };
        last = step(&mut m, t, &rx);
        t += STEP_PERIOD_NS;
        assert!(
            m.active_discharge(),
            "{} ms after opening",
            (t - opened_at) / MS
        );
    }
    assert_eq!(status_flag(&net, &last, "McuFaultActiveDischarge"), 0.0);
    let out = step(&mut m, t, &[hcu.frame(&Cmd::fwd(50.0))]);
    t += STEP_PERIOD_NS;
    assert!(!m.active_discharge(), "2 s: the resistor goes off");
    assert!(m.faults().active_discharge);
    assert_eq!(status_flag(&net, &out, "McuFaultActiveDischarge"), 1.0);
    // Latched while the pack is reported disconnected, and no torque; Closed clears it.
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(OPEN)],
    );
    t += STEP_PERIOD_NS;
    assert!(m.faults().active_discharge && !m.active_discharge());
    assert_eq!(
        m.torque_output_nm(),
        0.0,
        "no torque on a pack reported disconnected (it was 50 Nm after the fault, found by review)"
    );
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(CLOSED)],
    );
    assert!(!m.faults().active_discharge);
    assert_eq!(m.torque_output_nm(), 50.0);
}

/// Stop 26, found by review: a precharge after a discharge, within its 2 s and after them. The
/// resistor stayed on against the precharge (the link stalled at 2/3 of the pack) and, later, the
/// 2 s timer latched `McuFaultActiveDischarge` during a normal precharge.
#[test]
fn a_precharge_after_a_discharge_is_not_discharged() {
    let mut hcu = Hcu::new();
    let net = Network::minibus().unwrap();
    let mut m = mcu(&net);
    let mut t = 0;
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(CLOSED)],
    );
    t += STEP_PERIOD_NS;
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(FAULT)],
    );
    t += STEP_PERIOD_NS;
    assert!(m.active_discharge());
    m.set_measurements(0.0, 30.0, 0.0, 60.0, 60.0);
    step(&mut m, t, &[hcu.frame(&Cmd::fwd(0.0))]);
    t += STEP_PERIOD_NS;
    assert!(!m.active_discharge() && !m.faults().active_discharge);
    // 0.5 s later, a precharge: the link at 100 V and rising.
    t += 500 * MS;
    m.set_measurements(0.0, 100.0, 0.0, 60.0, 60.0);
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(0.0)), hcu.bms_state(PRECHARGE)],
    );
    t += STEP_PERIOD_NS;
    assert!(!m.active_discharge(), "the resistor on during a precharge");
    // 3 s after the discharge began, still precharging.
    t += 3000 * MS;
    step(
        &mut m,
        t,
        &[hcu.frame(&Cmd::fwd(0.0)), hcu.bms_state(PRECHARGE)],
    );
    assert!(
        !m.faults().active_discharge,
        "McuFaultActiveDischarge latched during a precharge"
    );
}

/// Stop 27. Keyed off, the inverter gives no torque at once (whatever the HCU still asks), judges
/// no watchdog when the HCU falls silent, discharges the link when the BMS reports the contactor
/// open, and sleeps (sends nothing more) once 500 ms have passed and no discharge runs: with the
/// link held up, only after its 2 s.
#[test]
fn keyed_off_the_inverter_stops_discharges_and_then_sleeps() {
    for held_up in [false, true] {
        let mut hcu = Hcu::new();
        let net = Network::minibus().unwrap();
        let mut m = mcu(&net);
        let mut t = 0;
        for state in [PRECHARGE, CLOSED] {
            step(
                &mut m,
                t,
                &[hcu.frame(&Cmd::fwd(50.0)), hcu.bms_state(state)],
            );
            t += STEP_PERIOD_NS;
        }
        assert_eq!(m.torque_output_nm(), 50.0);
        m.set_ignition(false);
        let off_at = t;
        step(&mut m, t, &[hcu.frame(&Cmd::fwd(50.0))]);
        t += STEP_PERIOD_NS;
        assert_eq!(m.torque_output_nm(), 0.0, "keyed off: no torque");
        // The HCU falls silent; the BMS opens 50 ms after the key-off.
        while t < off_at + 50 * MS {
            step(&mut m, t, &[]);
            t += STEP_PERIOD_NS;
        }
        step(&mut m, t, &[hcu.bms_state(OPEN)]);
        t += STEP_PERIOD_NS;
        assert!(m.active_discharge(), "told Open: the discharge runs");
        if !held_up {
            m.set_measurements(0.0, 55.0, 0.0, 60.0, 60.0);
        }
        let mut slept_at = None;
        while t < off_at + 3000 * MS && slept_at.is_none() {
            let out = step(&mut m, t, &[]);
            assert!(!out.is_empty(), "awake: it reports");
            if m.asleep() {
                slept_at = Some(t - off_at);
            }
            t += STEP_PERIOD_NS;
        }
        assert!(!m.faults().watchdog, "no watchdog while keyed off");
        let slept_ms = slept_at.expect("it sleeps") / MS;
        if held_up {
            assert!(m.faults().active_discharge, "the held-up link faults it");
            assert_eq!(
                slept_ms, 2050,
                "at the end of its 2 s discharge, from 50 ms"
            );
        } else {
            assert!(!m.faults().active_discharge);
            assert_eq!(slept_ms, 500, "after its 500 ms after-run");
        }
        assert_eq!(m.torque_output_nm(), 0.0);
    }
}

/// Stop 27, found by review: keyed off in the precharge, before any Closed, the inverter still
/// discharges the link once the BMS reports it open (the link stayed at 150 V for seconds). Not
/// keyed off, an Open before any Closed still discharges nothing (the key-on's precharge).
#[test]
fn keyed_off_in_the_precharge_the_link_is_discharged_too() {
    let mut hcu = Hcu::new();
    let net = Network::minibus().unwrap();
    let mut m = mcu(&net);
    step(&mut m, 0, &[hcu.frame(&Cmd::fwd(0.0)), hcu.bms_state(OPEN)]);
    step(
        &mut m,
        STEP_PERIOD_NS,
        &[hcu.frame(&Cmd::fwd(0.0)), hcu.bms_state(PRECHARGE)],
    );
    step(
        &mut m,
        2 * STEP_PERIOD_NS,
        &[hcu.frame(&Cmd::fwd(0.0)), hcu.bms_state(OPEN)],
    );
    assert!(
        !m.active_discharge(),
        "keyed on: not before the first Closed"
    );
    m.set_ignition(false);
    step(&mut m, 3 * STEP_PERIOD_NS, &[hcu.bms_state(OPEN)]);
    assert!(m.active_discharge(), "keyed off: told Open, it discharges");
}
