//! Issue 5, the fault options end to end on the CAN loop: each new option acts on the bus (in
//! `can.log`, what a logger sees), is logged in `faults.log`, and the nodes react; plant-side
//! sensor faults reach the BMS through PLANT_PackSense. Short ECE-15 runs, each with a bus check
//! so that the fault-free reference runs on the CAN loop too.

use std::path::Path;

use io_adapters::bus::bits::frame_bits;
use io_adapters::dbc::checksum;
use io_adapters::CanFrame;
use scenarios::checks::CheckResult;
use scenarios::runner::{run, RunOutput};
use scenarios::scenario::{parse, Scenario};

/// A scenario on ECE-15 to `end_s` with `extra` (faults, checks) and a BMS_Limits rate check
/// (so it runs on the CAN loop even without a CAN fault).
fn scenario(extra: &str, end_s: f64, seed: u64) -> Scenario {
    let text = format!(
        "name = \"t\"\nseed = {seed}\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = {end_s}\n\
         [[check]]\nname = \"on_the_bus\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\nto = 1.0\nmin_hz = 0.0\n\
         {extra}"
    );
    parse("t.toml", &text, Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

fn go(extra: &str, end_s: f64, seed: u64) -> RunOutput {
    let out = run(&scenario(extra, end_s, seed), &|_| {}).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(out.result.loop_kind, "can");
    out
}

/// (time s, identifier, payload) of every frame in a candump log.
fn frames(log: &[u8]) -> Vec<(f64, u32, Vec<u8>)> {
    String::from_utf8_lossy(log)
        .lines()
        .map(|l| {
            let (ts, rest) = l.split_once(") can0 ").unwrap();
            let t: f64 = ts.trim_start_matches('(').parse().unwrap();
            let (id, data) = rest.split_once('#').unwrap();
            let data = (0..data.len() / 2)
                .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).unwrap())
                .collect();
            (t, u32::from_str_radix(id, 16).unwrap(), data)
        })
        .collect()
}

fn of(frames: &[(f64, u32, Vec<u8>)], id: u32) -> Vec<(f64, Vec<u8>)> {
    frames
        .iter()
        .filter(|f| f.1 == id)
        .map(|f| (f.0, f.2.clone()))
        .collect()
}

fn check<'a>(out: &'a RunOutput, name: &str) -> &'a CheckResult {
    out.result
        .checks
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no check `{name}`"))
}

fn logged<'a>(out: &'a RunOutput, action: &str) -> Vec<&'a str> {
    out.fault_log
        .lines()
        .filter(|l| l.ends_with(&format!("action={action}")))
        .collect()
}

const BMS_LIMITS: u32 = 0x100;
const HCU_MOTOR_CMD: u32 = 0x110;

fn counter(data: &[u8]) -> u8 {
    data[6] & 0x0F
}

#[test]
fn drop_every_nth_loses_exactly_every_nth_frame_of_the_window() {
    let fault =
        "[[fault]]\nkind = \"drop\"\nmessage = \"BMS_Limits\"\nevery = 4\nfrom = 5.0\nto = 10.0\n";
    let base = of(&frames(&go("", 12.0, 0).can_log), BMS_LIMITS);
    let out = go(fault, 12.0, 0);
    let hit = of(&frames(&out.can_log), BMS_LIMITS);
    let in_window = base.iter().filter(|f| (5.0..10.0).contains(&f.0)).count();
    let dropped = logged(&out, "dropped");
    assert_eq!(
        dropped.len(),
        in_window / 4,
        "{in_window} frames in the window"
    );
    assert_eq!(hit.len(), base.len() - in_window / 4);
    // The counters missing are every fourth of the window's.
    let base_c: Vec<u8> = base
        .iter()
        .filter(|f| (5.0..10.0).contains(&f.0))
        .map(|f| counter(&f.1))
        .collect();
    let hit_c: Vec<u8> = hit
        .iter()
        .filter(|f| (5.0..10.0).contains(&f.0))
        .map(|f| counter(&f.1))
        .collect();
    let expected: Vec<u8> = base_c
        .iter()
        .enumerate()
        .filter(|(i, _)| (i + 1) % 4 != 0)
        .map(|(_, c)| *c)
        .collect();
    assert_eq!(hit_c, expected);
}

#[test]
fn delay_with_jitter_holds_each_frame_delay_to_delay_plus_jitter_and_follows_the_seed() {
    let fault = "[[fault]]\nkind = \"delay\"\nmessage = \"BMS_Limits\"\ndelay_ms = 5.0\njitter_ms = 10.0\nfrom = 5.0\nto = 10.0\n";
    let base = of(&frames(&go("", 11.0, 1).can_log), BMS_LIMITS);
    let a = go(fault, 11.0, 1);
    let hit = of(&frames(&a.can_log), BMS_LIMITS);
    assert_eq!(hit.len(), base.len(), "delayed, not lost");
    // A 10 ms spread on a 20 ms period keeps the order: the k-th frames correspond.
    let lat_ms: Vec<f64> = base
        .iter()
        .zip(&hit)
        .filter(|(b, _)| (5.0..10.0).contains(&b.0))
        .map(|(b, h)| {
            assert_eq!(counter(&b.1), counter(&h.1));
            (h.0 - b.0) * 1e3
        })
        .collect();
    let (lo, hi) = lat_ms
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
            (l.min(*x), h.max(*x))
        });
    // Released on the 1 ms tick after the due time.
    // (Arbitration behind other frames shifts either run's frame by a fraction of a ms.)
    assert!(lo >= 4.5 && hi <= 16.5, "latency {lo} .. {hi} ms");
    assert!(
        hi - lo > 7.0,
        "the jitter spreads the delays: {lo} .. {hi} ms"
    );
    assert_eq!(logged(&a, "delayed").len(), lat_ms.len());
    assert_eq!(a.can_log, go(fault, 11.0, 1).can_log, "same seed, same bus");
    assert_ne!(
        a.can_log,
        go(fault, 11.0, 2).can_log,
        "another seed, other delays"
    );
}

#[test]
fn corrupt_with_a_valid_checksum_gets_past_the_mcu_and_without_it_does_not() {
    // HCU_MotorCmd from 5 s to 6 s (standing still: the torque command is 0, so a flipped bit
    // cannot hurt), two bits per frame.
    let fault = |valid: bool| {
        format!(
            "[[fault]]\nkind = \"corrupt\"\nmessage = \"HCU_MotorCmd\"\nbits = 2\nvalid_checksum = {valid}\nfrom = 5.0\nto = 6.0\n\
             [[check]]\nname = \"checksum_fault\"\nkind = \"signal_range\"\nsignal = \"MCU_Status.McuFaultChecksum\"\nmax = 0.0\n"
        )
    };
    let sealed = go(&fault(true), 7.0, 3);
    assert!(
        check(&sealed, "checksum_fault").pass,
        "{}",
        check(&sealed, "checksum_fault").message
    );
    let cmds = of(&frames(&sealed.can_log), HCU_MOTOR_CMD);
    let in_window: Vec<_> = cmds.iter().filter(|f| (5.0..6.0).contains(&f.0)).collect();
    assert!(in_window.len() >= 99);
    for (_, d) in &in_window {
        let data: [u8; 8] = d.as_slice().try_into().unwrap();
        assert!(checksum::verify(HCU_MOTOR_CMD, &data), "re-sealed");
    }
    assert_eq!(logged(&sealed, "changed").len(), in_window.len());
    let plain = go(&fault(false), 7.0, 3);
    let c = check(&plain, "checksum_fault");
    assert!(
        !c.pass && c.message.contains("outside <= 0"),
        "{}",
        c.message
    );
}

#[test]
fn babble_at_a_bus_load_takes_that_share_of_the_bus() {
    let fault = "[[fault]]\nkind = \"babble\"\nnode = \"ECU\"\nid = 1\nload_pct = 40.0\nfrom = 5.0\nto = 7.0\n";
    let out = go(fault, 8.0, 0);
    let babble = CanFrame::standard(1, &[0xA5; 8]);
    let frame_s = f64::from(frame_bits(&babble)) / 500e3;
    let on_bus = of(&frames(&out.can_log), 1).len() as f64;
    let load = on_bus * frame_s / 2.0;
    assert!((load - 0.40).abs() < 0.002, "babble load {load}");
    assert_eq!(logged(&out, "injected").len() as f64, on_bus);
}

#[test]
fn bus_off_without_recovery_keeps_the_node_off_to_the_window_end() {
    let fault = |recovery: bool| {
        format!("[[fault]]\nkind = \"bus_off\"\nnode = \"BMS\"\nrecovery = {recovery}\nfrom = 5.0\nto = 8.0\n")
    };
    let held = go(&fault(false), 10.0, 0);
    assert_eq!(logged(&held, "bus_off").len(), 1);
    assert_eq!(logged(&held, "recovery").len(), 1);
    let limits = of(&frames(&held.can_log), BMS_LIMITS);
    assert!(
        !limits.iter().any(|f| (5.01..8.0).contains(&f.0)),
        "silent while held off"
    );
    let back = limits.iter().find(|f| f.0 >= 8.0).unwrap().0;
    // Recovery requested at 8 s, rejoins after 128 x 11 recessive bits (2.816 ms).
    assert!(
        (8.002816..8.03).contains(&back),
        "first frame back at {back}"
    );
    // With automatic recovery the node rejoins every few ms and is taken off again.
    let auto = go(&fault(true), 10.0, 0);
    assert!(logged(&auto, "bus_off").len() > 100);
    assert!(logged(&auto, "recovery").is_empty());
}

#[test]
fn reorder_reverses_each_group_and_loses_nothing() {
    let fault = "[[fault]]\nkind = \"reorder\"\nmessage = \"BMS_Limits\"\ndepth = 3\nfrom = 5.0\nto = 5.5\n";
    let base_frames = of(&frames(&go("", 7.0, 0).can_log), BMS_LIMITS);
    let n = base_frames
        .iter()
        .filter(|f| (5.0..5.5).contains(&f.0))
        .count();
    let base: Vec<u8> = base_frames.iter().map(|f| counter(&f.1)).collect();
    let out = go(fault, 7.0, 0);
    let hit: Vec<u8> = of(&frames(&out.can_log), BMS_LIMITS)
        .iter()
        .map(|f| counter(&f.1))
        .collect();
    assert_eq!(hit.len(), base.len(), "nothing lost");
    // Same frames, with blocks of (at most) three reversed.
    let (mut i, mut groups) = (0, 0);
    while i < base.len() {
        if hit[i] == base[i] {
            i += 1;
            continue;
        }
        let g = (2..=3)
            .find(|g| i + g <= base.len() && hit[i..i + g].iter().eq(base[i..i + g].iter().rev()))
            .unwrap_or_else(|| panic!("no reversed group at frame {i}: {:?}", &hit[i..]));
        groups += 1;
        i += g;
    }
    // Whole groups of three, and the partial one flushed (reversed) at the close: a pair shows
    // as one more reversed group, a single frame in its place.
    assert_eq!(
        groups,
        n / 3 + usize::from(n % 3 == 2),
        "{n} frames in the window"
    );
    assert_eq!(logged(&out, "reordered").len(), n);
}

/// The end-of-run value of a telemetry column.
fn last(out: &RunOutput, column: &str) -> f64 {
    let mut lines = out.telemetry_csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = header
        .iter()
        .position(|h| h.starts_with(&format!("{column} ")))
        .unwrap();
    lines
        .last()
        .unwrap()
        .split(',')
        .nth(i)
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn a_pack_current_offset_reaches_the_bms_through_plant_packsense() {
    // +30 A sensed from 10 s: the BMS counts 30 A of discharge that does not happen.
    let offset = "[[fault]]\nkind = \"sensor_offset\"\nsensor = \"pack_current\"\nfrom = 10.0\nvalue = 30.0\n";
    let drift = |out: &RunOutput| last(out, "bms_soc_estimate") - last(out, "battery_soc");
    let clean = go("", 60.0, 0);
    let faulty = go(offset, 60.0, 0);
    // 30 A over 50 s of a 15 Ah pack: 0.0278.
    let extra = drift(&clean) - drift(&faulty);
    assert!((0.025..0.031).contains(&extra), "extra drift {extra}");
    let pack = of(&frames(&faulty.can_log), 0x202);
    let clean_pack = of(&frames(&clean.can_log), 0x202);
    let sensed = |d: &[u8]| f64::from(i16::from_le_bytes([d[2], d[3]])) * 0.1;
    // The first PackSense after 10 s in both runs (the plant is the same up to there).
    let k = clean_pack.iter().position(|f| f.0 >= 10.0).unwrap();
    let diff = sensed(&pack[k].1) - sensed(&clean_pack[k].1);
    assert!(
        (diff - 30.0).abs() < 0.15,
        "PackCurrentSensed offset {diff} A"
    );
}

#[test]
fn a_pack_temperature_stuck_hot_makes_the_bms_cut_its_limits_and_the_hcu_the_motor() {
    // 70 degC sensed from 20 s: the BMS's over-temperature (above 60 degC for 1 s) sets both
    // limits to 0; the HCU gives the strategy and the MCU 0 A, so the motor stops.
    let stuck = "[[fault]]\nkind = \"sensor_stuck\"\nsensor = \"pack_temp\"\nfrom = 20.0\nvalue = 70.0\n\
                 [[check]]\nname = \"dcl_cut\"\nkind = \"signal_range\"\nsignal = \"BMS_Limits.DischargeCurrentLimit\"\nfrom = 21.2\nmax = 0.0\n\
                 [[check]]\nname = \"motor_off\"\nkind = \"signal_range\"\nsignal = \"motor_torque_nm\"\nfrom = 21.3\nmin = -0.5\nmax = 0.5\n\
                 [[check]]\nname = \"sensed\"\nkind = \"signal_range\"\nsignal = \"battery_temp_sensed_c\"\nfrom = 20.0\nmin = 70.0\nmax = 70.0\n\
                 [[check]]\nname = \"truth\"\nkind = \"signal_range\"\nsignal = \"battery_temp_c\"\nmax = 40.0\n";
    let out = go(stuck, 60.0, 0);
    for c in &out.result.checks {
        assert!(c.pass, "{}", c.message);
    }
    // Without the fault the same checks fail: the limits and the motor are the sensor's doing.
    let s = scenario(stuck, 60.0, 0);
    let mut s2 = s.clone();
    s2.faults.clear();
    let clean = run(&s2, &|_| {}).unwrap();
    for name in ["dcl_cut", "motor_off", "sensed"] {
        assert!(!check(&clean, name).pass, "{name} passes without the fault");
    }
}
