//! The runner: determinism, a check that must fail, refusal of what needs the CAN loop, and the
//! plant-side faults acting.

use std::path::Path;

use scenarios::report;
use scenarios::runner::{refusals, run};
use scenarios::scenario::{load, parse, Scenario};

fn library(name: &str) -> Scenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("library")
        .join(name);
    load(&p).unwrap_or_else(|e| panic!("{e}"))
}

fn scenario(text: &str) -> Scenario {
    parse("t.toml", text, Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn same_scenario_same_result_bytes() {
    let s = library("accel_0_60.toml");
    let a = run(&s, &|_| {}).unwrap();
    let b = run(&s, &|_| {}).unwrap();
    assert_eq!(
        report::result_json(&a.result),
        report::result_json(&b.result)
    );
    assert_eq!(report::junit(&[&a.result]), report::junit(&[&b.result]));
    assert_eq!(a.telemetry_csv, b.telemetry_csv);
    assert!(a.result.pass, "{:#?}", a.result.checks);
    let t = a.result.summary.end_t_s;
    assert!((18.0..=24.0).contains(&t), "0-60 in {t} s");
    assert_eq!(a.result.summary.end_reason, "end condition");
}

#[test]
fn a_check_that_must_fail_fails_with_its_measured_value() {
    let s = scenario(
        "name = \"neg\"\n[drive]\ncycle = \"ece15\"\n[[check]]\nname = \"fuel\"\nkind = \"fuel_max\"\nmax_l_per_100km = 0.01\nsoc_corrected = false\n[[check]]\nname = \"trace\"\nkind = \"speed_trace\"\ntolerance_kmh = 0.01\n",
    );
    let out = run(&s, &|_| {}).unwrap();
    assert!(!out.result.pass);
    let fuel = &out.result.checks[0];
    assert!(!fuel.pass);
    assert!(
        fuel.measured > 0.01 && fuel.measured.is_finite(),
        "{fuel:?}"
    );
    assert!(fuel.message.contains("allowed 0.01"), "{}", fuel.message);
    let trace = &out.result.checks[1];
    assert!(!trace.pass && trace.measured > 0.01, "{trace:?}");
    let junit = report::junit(&[&out.result]);
    assert!(junit.contains("failures=\"2\""), "{junit}");
    assert!(
        junit.contains(&format!("measured {:.3} l/100km", fuel.measured)),
        "{junit}"
    );
}

#[test]
fn can_level_items_run_on_the_can_loop_and_unimplemented_ones_are_refused_not_ignored() {
    // Issue 5: CAN faults and bus checks now run, on the CAN loop.
    let s = scenario(
        "name = \"can\"\n[drive]\ncycle = \"ece15\"\n[[fault]]\nkind = \"drop\"\nmessage = \"BMS_Limits\"\nat = 5\n[[check]]\nname = \"ss\"\nkind = \"safe_state_within\"\nwithin_ms = 100\n[end]\ntime_s = 8\n",
    );
    assert!(refusals(&s).is_empty(), "{:?}", refusals(&s));
    let out = run(&s, &|_| {}).unwrap();
    assert_eq!(out.result.loop_kind, "can");
    assert!(!out.can_log.is_empty());
    assert!(out.fault_log.contains("kind=drop action=dropped"));
    // What no loop runs yet is refused, each with its position: a port target (ports come with
    // external devices) and the real-time clock. Reorder and sensor faults now run.
    let s = scenario(
        "name = \"no\"\nclock = \"realtime\"\n[drive]\ncycle = \"ece15\"\n[[fault]]\nkind = \"reorder\"\nnode = \"BMS\"\nat = 5\ndepth = 4\n\
         [[fault]]\nkind = \"drop\"\nport = \"can0\"\nat = 5\n\
         [[fault]]\nkind = \"sensor_offset\"\nsensor = \"pack_current\"\nat = 5\nvalue = 3\n",
    );
    let r = refusals(&s);
    assert_eq!(r.len(), 2, "{r:?}");
    assert_eq!(r[0].pos.line, 2);
    assert!(r[0].message.contains("`clock = \"realtime\"`"), "{}", r[0]);
    assert_eq!(r[1].pos.line, 10);
    assert!(
        r[1].message
            .contains("fault `drop` on port `can0` needs a real-time run with that bench port"),
        "{}",
        r[1]
    );
    let e = run(&s, &|_| {}).unwrap_err();
    assert_eq!(e.0.len(), 2);
}

#[test]
fn plant_faults_act_within_their_windows() {
    let s = scenario(
        "name = \"pf\"\n[drive]\n[[drive.segment]]\nkind = \"hold\"\nspeed_kmh = 60\nduration_s = 20\n\
         [[fault]]\nkind = \"over_temperature\"\ncomponent = \"motor\"\nfrom = 10\nto = 15\ntemp_c = 170\n\
         [[fault]]\nkind = \"sensor_stuck\"\nsensor = \"pack_temp\"\nfrom = 2\nvalue = 99\n\
         [[fault]]\nkind = \"sensor_offset\"\nsensor = \"pack_current\"\nfrom = 1\nto = 2\nvalue = 40\n\
         [[check]]\nname = \"hot\"\nkind = \"signal_range\"\nsignal = \"motor_winding_temp_c\"\nfrom = 10.001\nto = 15\nmin = 169.9\n\
         [[check]]\nname = \"cool\"\nkind = \"signal_range\"\nsignal = \"motor_winding_temp_c\"\nto = 10\nmax = 100\n\
         [[check]]\nname = \"stuck\"\nkind = \"signal_range\"\nsignal = \"battery_temp_sensed_c\"\nfrom = 2\nmin = 99\nmax = 99\n\
         [[check]]\nname = \"truth\"\nkind = \"signal_range\"\nsignal = \"battery_temp_c\"\nmax = 40\n\
         [output]\ntelemetry_period_ms = 500\n",
    );
    let out = run(&s, &|_| {}).unwrap();
    for c in &out.result.checks {
        assert!(c.pass, "{c:?}");
    }
    // The offset shows between truth and sensed current only inside its window.
    let mut lines = out.telemetry_csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| h.starts_with(name)).unwrap();
    let (t, i, i_sensed) = (
        col("t_s "),
        col("battery_current_a "),
        col("battery_current_sensed_a "),
    );
    let mut inside = 0;
    for line in lines {
        let f: Vec<f64> = line
            .split(',')
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        let d = f[i_sensed] - f[i];
        if (1.0..2.0).contains(&f[t]) {
            assert!((d - 40.0).abs() < 1e-9, "t {} d {d}", f[t]);
            inside += 1;
        } else {
            assert_eq!(d, 0.0, "t {}", f[t]);
        }
    }
    assert_eq!(inside, 2);
}
