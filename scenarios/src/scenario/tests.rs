//! Every error kind names file:line:column with a hint; valid files load.

use std::path::Path;

use super::*;

fn errors(text: &str) -> Vec<ScenarioError> {
    parse("s.toml", text, Path::new(".")).unwrap_err().0
}

fn one(text: &str) -> ScenarioError {
    let e = errors(text);
    assert_eq!(e.len(), 1, "{e:?}");
    e.into_iter().next().unwrap()
}

const BASE: &str = "name = \"t\"\n[drive]\ncycle = \"ece15\"\n";

#[test]
fn unknown_key_has_position_and_closest_key() {
    let e = one(&format!(
        "{BASE}[[check]]\nname = \"f\"\nkind = \"fuel_max\"\nmax_l_per_100kn = 3\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (7, 1), "{e}");
    assert!(e.message.contains("unknown key `max_l_per_100kn`"), "{e}");
    assert_eq!(e.hint, "did you mean `max_l_per_100km`?");
    assert!(e.to_string().starts_with("s.toml:7:1: unknown key"), "{e}");
}

#[test]
fn wrong_type_has_position() {
    let e = one("name = \"t\"\n[initial]\nsoc = \"high\"\n[drive]\ncycle = \"ece15\"\n");
    assert_eq!((e.pos.line, e.pos.column), (3, 7), "{e}");
    assert!(e.message.starts_with("wrong type"), "{e}");
    assert!(!e.hint.is_empty());
}

#[test]
fn unknown_dbc_names_have_position_and_hint() {
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"drop\"\nmessage = \"BMS_Limit\"\nat = 1\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (6, 11), "{e}");
    assert!(e.message.contains("unknown DBC message `BMS_Limit`"), "{e}");
    assert_eq!(e.hint, "did you mean `BMS_Limits`?");
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"signal_override\"\nsignal = \"BMS_Limits.DischargeCurentLimit\"\nvalue = 10\nat = 1\n"
    ));
    assert_eq!(e.pos.line, 6, "{e}");
    assert!(e.hint.contains("DischargeCurrentLimit"), "{e}");
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"silence\"\nnode = \"BMZ\"\nat = 1\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (6, 8), "{e}");
    assert_eq!(e.hint, "did you mean `BMS`?");
}

#[test]
fn window_ending_before_it_starts() {
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"sensor_offset\"\nsensor = \"pack_current\"\nvalue = 5\nfrom = 10\nto = 4\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (9, 6), "{e}");
    assert!(
        e.message.contains("ends at 4 s, before it starts at 10 s"),
        "{e}"
    );
}

#[test]
fn ranges_kinds_and_keys_per_kind() {
    let e = errors(&format!(
        "{BASE}[[fault]]\nkind = \"drop\"\nmessage = \"BMS_Limits\"\nprobability = 1.5\ndlc = 3\n[[check]]\nname = \"x\"\nkind = \"speed_trase\"\n"
    ));
    assert_eq!(e.len(), 3, "{e:?}");
    assert_eq!(e[0].pos.line, 8);
    assert!(e[0].message.contains("does not take `dlc`"), "{}", e[0]);
    assert_eq!(e[1].pos.line, 7);
    assert!(e[1].message.contains("outside 0 ..= 1"), "{}", e[1]);
    assert_eq!(e[2].hint, "did you mean `speed_trace`?");
}

#[test]
fn a_reaction_time_is_a_bms_current_limit_key_between_0_and_5_s() {
    let e = one(&format!(
        "{BASE}[[check]]\nname = \"x\"\nkind = \"bms_current_limit\"\nreaction_ms = -1\n"
    ));
    assert_eq!(e.pos.line, 7, "{e}");
    assert!(
        e.message
            .contains("`reaction_ms` = -1 is outside 0 ..= 5000"),
        "{e}"
    );
    let e = one(&format!(
        "{BASE}[[check]]\nname = \"x\"\nkind = \"speed_trace\"\nreaction_ms = 100\n"
    ));
    assert!(e.message.contains("does not take `reaction_ms`"), "{e}");
    let s = parse(
        "s.toml",
        &format!(
            "{BASE}[[check]]\nname = \"x\"\nkind = \"bms_current_limit\"\nreaction_ms = 100\n"
        ),
        Path::new("."),
    )
    .unwrap();
    assert_eq!(
        s.checks[0].spec,
        CheckSpec::BmsCurrentLimit {
            margin_a: 0.0,
            reaction_ms: 100.0
        }
    );
}

#[test]
fn bad_csv_line_names_the_csv_file() {
    let dir = std::env::temp_dir().join(format!("scn_csv_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("c.csv"), "time_s,speed_kmh\n0,0\n5,abc\n").unwrap();
    let e = parse("s.toml", "name = \"t\"\n[drive]\ncsv = \"c.csv\"\n", &dir)
        .unwrap_err()
        .0;
    assert_eq!(e.len(), 1);
    assert!(e[0].file.ends_with("c.csv"), "{}", e[0]);
    assert_eq!((e[0].pos.line, e[0].pos.column), (3, 3));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn library_files_load() {
    let lib = Path::new(env!("CARGO_MANIFEST_DIR")).join("library");
    let mut n = 0;
    for f in collect_files(&lib).unwrap() {
        load(&f).unwrap_or_else(|e| panic!("{e}"));
        n += 1;
    }
    assert_eq!(n, 22);
}

#[test]
fn fault_options_load_and_are_checked() {
    let s = parse(
        "s.toml",
        &format!(
            "{BASE}[[fault]]\nkind = \"drop\"\nmessage = \"BMS_Limits\"\nevery = 3\nat = 1\n\
             [[fault]]\nkind = \"delay\"\nnode = \"BMS\"\ndelay_ms = 5\njitter_ms = 2.5\nat = 1\n\
             [[fault]]\nkind = \"corrupt\"\nmessage = \"HCU_MotorCmd\"\nvalid_checksum = true\nbits = 2\nat = 1\n\
             [[fault]]\nkind = \"babble\"\nnode = \"ECU\"\nid = 1\nload_pct = 80\nat = 1\n\
             [[fault]]\nkind = \"bus_off\"\nnode = \"BMS\"\nrecovery = false\nfrom = 1\nto = 2\n\
             [[fault]]\nkind = \"reorder\"\nmessage = \"BMS_Limits\"\ndepth = 3\nat = 1\n"
        ),
        Path::new("."),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let f = &s.faults;
    assert_eq!(f[0].every, Some(3));
    assert_eq!(f[1].jitter_ms, Some(2.5));
    assert_eq!((f[2].valid_checksum, f[2].bits), (Some(true), Some(2)));
    assert_eq!(f[3].load_pct, Some(80.0));
    assert_eq!(f[4].recovery, Some(false));
    assert_eq!(f[5].depth, Some(3));
    // Exclusive keys, a checksum to keep on an unprotected message, keys of other kinds.
    let e = errors(&format!(
        "{BASE}[[fault]]\nkind = \"drop\"\nmessage = \"BMS_Limits\"\nprobability = 0.5\nevery = 2\nat = 1\n\
         [[fault]]\nkind = \"babble\"\nnode = \"ECU\"\nid = 1\nperiod_ms = 1\nload_pct = 50\nat = 1\n\
         [[fault]]\nkind = \"corrupt\"\nmessage = \"PLANT_PackSense\"\nvalid_checksum = true\nat = 1\n\
         [[fault]]\nkind = \"silence\"\nnode = \"BMS\"\nrecovery = true\nat = 1\n"
    ));
    assert_eq!(e.len(), 4, "{e:?}");
    assert_eq!(e[0].pos.line, 8);
    assert!(
        e[0].message
            .contains("`probability` and `every` both given"),
        "{}",
        e[0]
    );
    assert_eq!(e[1].pos.line, 15);
    assert!(
        e[1].message
            .contains("`period_ms` and `load_pct` both given"),
        "{}",
        e[1]
    );
    assert_eq!(e[2].pos.line, 20);
    assert!(
        e[2].message.contains("no checksum to keep valid"),
        "{}",
        e[2]
    );
    assert_eq!(e[3].pos.line, 25);
    assert!(
        e[3].message.contains("does not take `recovery`"),
        "{}",
        e[3]
    );
}

#[test]
fn contactor_faults_take_only_the_main_contactor_and_not_the_conventional_minibus() {
    let s = parse(
        "s.toml",
        &format!(
            "{BASE}[[fault]]\nkind = \"contactor_open\"\ncomponent = \"main_contactor\"\nfrom = 1\nto = 2\n\
             [[fault]]\nkind = \"contactor_welded\"\ncomponent = \"main_contactor\"\nat = 1\n"
        ),
        Path::new("."),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.faults[0].kind, FaultKind::ContactorOpen);
    assert_eq!(
        s.faults[1].target,
        FaultTarget::Component(Component::MainContactor)
    );
    // They need the CAN loop: the direct loop has no BMS to drive the contactor.
    assert!(crate::runner::uses_can_loop(&s));
    // A contactor fault on the motor, heat on the contactor, a key of another kind.
    let e = errors(&format!(
        "{BASE}[[fault]]\nkind = \"contactor_open\"\ncomponent = \"motor\"\nat = 1\n\
         [[fault]]\nkind = \"over_temperature\"\ncomponent = \"main_contactor\"\ntemp_c = 90\nat = 1\n\
         [[fault]]\nkind = \"contactor_welded\"\ncomponent = \"main_contactor\"\nvalue = 1\nat = 1\n"
    ));
    assert_eq!(e.len(), 3, "{e:?}");
    assert_eq!((e[0].pos.line, e[0].pos.column), (6, 13), "{}", e[0]);
    assert!(e[0].hint.contains("main_contactor"), "{}", e[0]);
    assert_eq!(e[1].pos.line, 10, "{}", e[1]);
    assert!(
        e[1].hint.contains("motor") && e[1].hint.contains("battery"),
        "{}",
        e[1]
    );
    assert_eq!(e[2].pos.line, 16, "{}", e[2]);
    assert!(e[2].message.contains("does not take `value`"), "{}", e[2]);
    let conv = "name = \"c\"\nvehicle = \"minibus_conventional\"\n[drive]\ncycle = \"ece15\"\n";
    let e = one(&format!(
        "{conv}[[fault]]\nkind = \"contactor_open\"\ncomponent = \"main_contactor\"\nat = 1\n"
    ));
    assert!(
        e.message
            .contains("fault `contactor_open` cannot run on the conventional minibus"),
        "{e}"
    );
}

#[test]
fn the_conventional_vehicle_is_chosen_by_name_or_powertrain_and_refuses_what_it_lacks() {
    let conv = "name = \"c\"\nvehicle = \"minibus_conventional\"\n[drive]\ncycle = \"ece15\"\n";
    let s = parse("s.toml", conv, Path::new(".")).unwrap();
    assert_eq!(s.powertrain, Powertrain::Conventional);
    assert_eq!(s.vehicle, VehicleSource::MinibusConventional);
    assert!(s.conventional.is_some());
    // A parameter file needs `powertrain` to be read as a conventional one.
    let params = Path::new(env!("CARGO_MANIFEST_DIR")).join("../plant-rt/params");
    let file =
        "name = \"c\"\nvehicle = \"minibus_conventional.toml\"\n[drive]\ncycle = \"ece15\"\n";
    let e = parse("s.toml", file, &params).unwrap_err().0;
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(e[0].pos.line, 2);
    assert!(
        e[0].hint.contains("powertrain = \"conventional\""),
        "{}",
        e[0]
    );
    let s = parse(
        "s.toml",
        &file.replace("[drive]", "powertrain = \"conventional\"\n[drive]"),
        &params,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.powertrain, Powertrain::Conventional);
    assert!(matches!(s.vehicle, VehicleSource::File(_)));
    let e = one(&conv.replace("[drive]", "powertrain = \"hybrid\"\n[drive]"));
    assert_eq!(e.pos.line, 3);
    assert!(e.message.contains("contradicts"), "{e}");
    // No motor, battery or CAN nodes: each item refused where it is.
    let e = errors(&format!(
        "{conv}[end]\nsignal = \"battery_soc\"\nbelow = 0.3\n\
         [[fault]]\nkind = \"drop\"\nnode = \"BMS\"\nat = 1\n\
         [[fault]]\nkind = \"over_temperature\"\ncomponent = \"motor\"\ntemp_c = 150\nat = 1\n\
         [[check]]\nname = \"soc\"\nkind = \"soc_range\"\nmin = 0.5\n\
         [[check]]\nname = \"rate\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\nmin_hz = 1\n\
         [[check]]\nname = \"volts\"\nkind = \"signal_range\"\nsignal = \"battery_voltage_v\"\nmax = 400\n\
         [[check]]\nname = \"trace\"\nkind = \"speed_trace\"\n"
    ));
    let lines: Vec<usize> = e.iter().map(|x| x.pos.line).collect();
    assert_eq!(lines, [8, 12, 5, 17, 21, 26], "{e:?}");
    assert!(
        e[0].message
            .contains("fault `drop` cannot run on the conventional minibus"),
        "{}",
        e[0]
    );
    assert!(
        e[2].message.contains("end condition on `battery_soc`"),
        "{}",
        e[2]
    );
    assert!(
        e[5].message
            .contains("`battery_voltage_v` is a hybrid signal"),
        "{}",
        e[5]
    );
    assert!(e
        .iter()
        .all(|x| x.hint.contains("no motor, no battery and no CAN nodes")));
}

/// `nan` and `inf` are TOML floats: every comparison with NaN is false, so each of these was
/// accepted and ran (a window to NaN never closed, a NaN check bound never failed).
#[test]
fn non_finite_numbers_are_refused_at_their_position() {
    for (tail, line, key) in [
        (
            "[[fault]]\nkind = \"drop\"\nnode = \"BMS\"\nfrom = 1.0\nto = nan\n",
            8,
            "`to` = NaN",
        ),
        (
            "[[fault]]\nkind = \"sensor_offset\"\nsensor = \"pack_current\"\nvalue = nan\n",
            7,
            "`value` = NaN",
        ),
        (
            "[[fault]]\nkind = \"sensor_stuck\"\nsensor = \"pack_temp\"\nvalue = inf\n",
            7,
            "`value` = inf",
        ),
        (
            "[[check]]\nname = \"c\"\nkind = \"signal_range\"\nsignal = \"vehicle_speed_kmh\"\nmin = nan\n",
            8,
            "`min` = NaN",
        ),
        (
            "[[check]]\nname = \"c\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\nmin_hz = -5.0\n",
            8,
            "`min_hz` = -5",
        ),
        (
            "[end]\nsignal = \"vehicle_speed_kmh\"\nabove = nan\n",
            6,
            "`above` = NaN",
        ),
        (
            "[drive.grade]\npoints = [[0.0, 0.0], [nan, 4.0]]\n",
            5,
            "x is not a finite number",
        ),
        (
            "[drive.grade]\npoints = [[0.0, 0.0], [inf, 4.0]]\n",
            5,
            "x is not a finite number",
        ),
    ] {
        let e = one(&format!("{BASE}{tail}"));
        assert_eq!(e.pos.line, line, "{tail}: {e}");
        assert!(e.message.contains(key), "{tail}: {e}");
        assert!(!e.hint.is_empty(), "{e}");
    }
}

/// serde reads `[f64; 2]` from a longer list and drops the rest: a grade point with a third
/// number was accepted.
#[test]
fn a_grade_point_is_two_numbers() {
    let e = one(&format!(
        "{BASE}[drive.grade]\npoints = [[0.0, 0.0], [100.0, 2.0, 5.0]]\n"
    ));
    assert_eq!(e.pos.line, 5, "{e}");
    assert!(e.message.contains("grade point 2 has 3 number(s)"), "{e}");
}

/// A file that is not UTF-8 was reported at 1:1; now at its first bad byte.
#[test]
fn a_file_that_is_not_text_names_its_first_bad_byte() {
    let dir = std::env::temp_dir().join(format!("scn_utf8_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    let mut bytes = "name = \"é\"\n[drive]\ncy".as_bytes().to_vec();
    bytes.extend_from_slice(&[0xFF, b'\n']);
    std::fs::write(&path, bytes).unwrap();
    let e = load(&path).unwrap_err();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(e.0.len(), 1);
    let e = &e.0[0];
    assert_eq!((e.pos.line, e.pos.column), (3, 3), "{e}");
    assert!(e.message.contains("not UTF-8 text: byte 0xFF"), "{e}");
    assert!(!e.hint.is_empty(), "{e}");
}

#[test]
fn fuel_to_battery_efficiency_defaults_to_the_measured_one_and_is_range_checked() {
    let fuel = |extra: &str| {
        format!("{BASE}[[check]]\nname = \"f\"\nkind = \"fuel_max\"\nmax_l_per_100km = 14\n{extra}")
    };
    let s = parse("s.toml", &fuel(""), Path::new(".")).unwrap();
    let efficiency = |s: &Scenario| match &s.checks[0].spec {
        CheckSpec::FuelMax {
            fuel_to_battery_efficiency,
            ..
        } => *fuel_to_battery_efficiency,
        other => panic!("{other:?}"),
    };
    assert_eq!(
        efficiency(&s),
        crate::design_checks::SCENARIO_FUEL_TO_BATTERY_EFFICIENCY
    );
    let s = parse(
        "s.toml",
        &fuel("fuel_to_battery_efficiency = 0.39\n"),
        Path::new("."),
    )
    .unwrap();
    assert_eq!(efficiency(&s), 0.39);
    let e = one(&fuel("fuel_to_battery_efficiency = 0\n"));
    assert_eq!(e.pos.line, 8, "{e}");
    assert!(e.message.contains("fuel_to_battery_efficiency"), "{e}");
    // Only fuel_max takes it.
    let e = one(&format!(
        "{BASE}[[check]]\nname = \"t\"\nkind = \"speed_trace\"\nfuel_to_battery_efficiency = 0.3\n"
    ));
    assert!(e.message.contains("fuel_to_battery_efficiency"), "{e}");
}

#[test]
fn a_run_longer_than_the_bench_keeps_in_memory_is_refused_with_its_position() {
    // The newcomer's review: ten idle segments of 1e6 s aborted the process on a 37.6 GB
    // reservation (and a POST /runs of it killed `bench serve`).
    let segments = "[[drive.segment]]\nkind = \"idle\"\nduration_s = 1e6\n".repeat(10);
    let e = one(&format!("name = \"t\"\n[drive]\n{segments}"));
    assert_eq!(e.pos.line, 2, "{e}");
    assert!(
        e.message.contains("longer than a run may last (86400 s"),
        "{e}"
    );
    // `[end] time_s` above the limit is refused at its key.
    let e = one(&format!("{BASE}[end]\ntime_s = 1e7\n"));
    assert_eq!(e.pos.line, 5, "{e}");
    assert!(e.message.contains("time_s"), "{e}");
    // ... and cuts a long drive to a run that may be kept.
    let ok = format!("name = \"t\"\n[drive]\n{segments}[end]\ntime_s = 86400\n");
    assert!(parse("s.toml", &ok, Path::new(".")).is_ok());
    // Rows: a row every 1 ms for 8 h is too many; the error names the period and the least one.
    let e = one(&format!(
        "name = \"t\"\n[output]\ntelemetry_period_ms = 1\n[drive]\n{segments}[end]\ntime_s = 28800\n"
    ));
    assert_eq!(e.pos.line, 3, "{e}");
    assert!(e.message.contains("28800000 telemetry rows"), "{e}");
    assert!(e.hint.contains("at least 15"), "{e}");
    // The rows the longest run may keep fit in under 1 GB.
    assert!(
        MAX_TELEMETRY_ROWS as usize * std::mem::size_of::<crate::checks::Sample>() < 1 << 30,
        "{} bytes a row",
        std::mem::size_of::<crate::checks::Sample>()
    );
}

#[test]
fn a_csv_cycle_longer_than_a_run_may_last_is_refused() {
    let dir = std::env::temp_dir().join(format!("long_cycle_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("long.csv"), "time_s,speed_kmh\n0,0\n1e7,30\n").unwrap();
    let e = parse(
        "s.toml",
        "name = \"t\"\n[drive]\ncsv = \"long.csv\"\n",
        &dir,
    )
    .unwrap_err()
    .0;
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(e.len(), 1, "{e:?}");
    assert!(
        e[0].message.contains("longer than a run may last"),
        "{}",
        e[0]
    );
}

#[test]
fn frame_rate_max_below_min_is_refused_at_max_hz() {
    let e = one(&format!(
        "{BASE}[[check]]\nname = \"r\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\nmin_hz = 20\nmax_hz = 5\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (9, 10), "{e}");
    assert!(
        e.message.contains("`max_hz` = 5 is below `min_hz` = 20"),
        "{e}"
    );
    assert_eq!(e.hint, "swap them");
    // Equal bounds stay valid.
    parse(
        "s.toml",
        &format!(
            "{BASE}[[check]]\nname = \"r\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\nmin_hz = 10\nmax_hz = 10\n"
        ),
        Path::new("."),
    )
    .unwrap();
}

#[test]
fn a_fault_that_starts_after_the_run_ends_is_refused_at_its_start_key() {
    // ece15 lasts 195 s.
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"drop\"\nnode = \"BMS\"\nfrom = 5000\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (7, 8), "{e}");
    assert!(
        e.message.contains("fault #1 starts at 5000 s (`from`)"),
        "{e}"
    );
    assert!(e.message.contains("195 s"), "{e}");
    assert!(e.hint.contains("`from`"), "{e}");
    // `at`, the second fault, bounded by `[end] time_s`.
    let e = one(&format!(
        "{BASE}[end]\ntime_s = 30\n[[fault]]\nkind = \"drop\"\nnode = \"BMS\"\nat = 1\n\
         [[fault]]\nkind = \"drop\"\nnode = \"BMS\"\nat = 30\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (13, 6), "{e}");
    assert!(e.message.contains("fault #2 starts at 30 s (`at`)"), "{e}");
    // Inside the run is fine.
    parse(
        "s.toml",
        &format!("{BASE}[[fault]]\nkind = \"drop\"\nnode = \"BMS\"\nfrom = 194\n"),
        Path::new("."),
    )
    .unwrap();
}

#[test]
fn a_vehicle_file_error_names_the_file_line_column_and_the_typo() {
    let dir = std::env::temp_dir().join(format!("scn_vehicle_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let hybrid = plant_rt::params::MINIBUS_HYBRID_TOML;
    let cases = [
        (
            "p_typo.toml",
            hybrid.replace("mass_kg = 5000.0", "mass_kgs = 5000.0"),
            ":6:1: unknown key `vehicle.mass_kgs` (did you mean `vehicle.mass_kg`?)",
        ),
        (
            "p_neg.toml",
            hybrid.replace("mass_kg = 5000.0", "mass_kg = -5000"),
            ":6:11: key `vehicle.mass_kg` = -5000 is outside the allowed range 500 ..= 40000",
        ),
    ];
    for (name, text, expected) in cases {
        std::fs::write(dir.join(name), text).unwrap();
        let scenario = format!("name = \"v\"\nvehicle = \"{name}\"\n[drive]\ncycle = \"ece15\"\n");
        let e = parse("s.toml", &scenario, &dir).unwrap_err().0;
        assert_eq!(e.len(), 1, "{e:?}");
        assert_eq!(e[0].pos.line, 2);
        let shown = dir.join(name).display().to_string();
        assert_eq!(
            e[0].message,
            format!("vehicle parameters: {shown}{expected}"),
            "{}",
            e[0]
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_renamed_signal_is_refused_with_its_new_name() {
    let e = one(&format!(
        "{BASE}[[check]]\nname = \"c\"\nkind = \"signal_range\"\nsignal = \"brake\"\nmax = 1\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (7, 10), "{e}");
    assert_eq!(e.message, "signal `brake` was renamed");
    assert!(e.hint.starts_with("use `brake_pedal`"), "{e}");
    // The new name loads.
    let ok = format!(
        "{BASE}[[check]]\nname = \"c\"\nkind = \"signal_range\"\nsignal = \"brake_pedal\"\nmax = 1\n"
    );
    assert!(parse("s.toml", &ok, Path::new(".")).is_ok());
}

#[test]
fn a_name_longer_than_a_folder_name_should_be_is_refused_at_its_position() {
    let long = "a".repeat(300);
    let e = one(&format!("name = \"{long}\"\n[drive]\ncycle = \"ece15\"\n"));
    assert_eq!((e.pos.line, e.pos.column), (1, 8), "{e}");
    assert!(
        e.message.contains("300 characters long, more than 100"),
        "{e}"
    );
    assert!(e.hint.contains("folder name"), "{e}");
    let just = "a".repeat(super::validate::MAX_NAME_LEN);
    parse(
        "s.toml",
        &format!("name = \"{just}\"\n[drive]\ncycle = \"ece15\"\n"),
        Path::new("."),
    )
    .unwrap();
}

#[test]
fn corrupt_with_more_bits_than_the_frame_has_is_refused_at_bits() {
    // MCU_Thermal has 2 bytes: 16 bits.
    let fault = |target: &str, extra: &str| {
        format!("{BASE}[[fault]]\nkind = \"corrupt\"\n{target}\n{extra}from = 10.0\n")
    };
    let e = one(&fault("message = \"MCU_Thermal\"", "bits = 30\n"));
    assert_eq!((e.pos.line, e.pos.column), (7, 8), "{e}");
    assert!(
        e.message
            .contains("`bits` = 30 is more than the 16 payload bits `MCU_Thermal` has (2 bytes)"),
        "{e}"
    );
    assert_eq!(e.hint, "give `bits` between 1 and 16");
    parse(
        "s.toml",
        &fault("message = \"MCU_Thermal\"", "bits = 16\n"),
        Path::new("."),
    )
    .unwrap();
    // With `valid_checksum` only the bits the engine can re-seal count: 52 of 64.
    let e = one(&fault(
        "message = \"MCU_Status\"",
        "valid_checksum = true\nbits = 53\n",
    ));
    assert!(
        e.message
            .contains("more than the 52 bits it can flip and still re-seal"),
        "{e}"
    );
    parse(
        "s.toml",
        &fault(
            "message = \"MCU_Status\"",
            "valid_checksum = true\nbits = 52\n",
        ),
        Path::new("."),
    )
    .unwrap();
    // A node is held to its shortest frame.
    let e = one(&fault("node = \"MCU\"", "bits = 17\n"));
    assert!(e.message.contains("`MCU`'s shortest frame"), "{e}");
}

#[test]
fn fuel_max_on_the_conventional_claims_no_soc_correction() {
    let s = parse(
        "s.toml",
        "name = \"c\"\nvehicle = \"minibus_conventional\"\n[drive]\ncycle = \"ece15\"\n\
         [[check]]\nname = \"fuel\"\nkind = \"fuel_max\"\nmax_l_per_100km = 20\n",
        Path::new("."),
    )
    .unwrap();
    assert!(
        matches!(
            s.checks[0].spec,
            CheckSpec::FuelMax {
                soc_corrected: false,
                ..
            }
        ),
        "{:?}",
        s.checks[0].spec
    );
}

/// Stop 27. A `key_off` segment takes `duration_s` only and needs it; it runs on the CAN loop
/// (the ignition switches its devices), is refused on the conventional minibus at its position,
/// and with an external device (the bench has no ignition output for a real one).
#[test]
fn a_key_off_segment_needs_the_can_loop_and_emulated_devices() {
    let segs = "[[drive.segment]]\nkind = \"idle\"\nduration_s = 1\n\
                [[drive.segment]]\nkind = \"key_off\"\nduration_s = 2\n";
    let s = parse(
        "s.toml",
        &format!("name = \"t\"\n[drive]\n{segs}"),
        Path::new("."),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.drive.key_off_pos.map(|p| p.line), Some(6));
    assert!(crate::runner::uses_can_loop(&s));
    assert_eq!(s.max_duration_s(), Some(3.0));
    let lockstep = crate::runner::refusals_for(&s, crate::runner::RunClock::Lockstep, &[]);
    assert!(lockstep.is_empty(), "{lockstep:?}");
    let ext = crate::runner::refusals_for(
        &s,
        crate::runner::RunClock::Realtime { ports: 1 },
        &[crate::can_loop::BMS],
    );
    assert_eq!(ext.len(), 1, "{ext:?}");
    assert_eq!(ext[0].pos.line, 6, "{}", ext[0]);
    assert!(
        ext[0]
            .message
            .contains("`key_off` segment with external device(s) bms"),
        "{}",
        ext[0]
    );

    let e = one("name = \"t\"\n[drive]\n[[drive.segment]]\nkind = \"key_off\"\n");
    assert!(
        e.message.contains("a `key_off` segment needs `duration_s`"),
        "{e}"
    );
    let e = one(
        "name = \"t\"\n[drive]\n[[drive.segment]]\nkind = \"key_off\"\nduration_s = 1\nspeed_kmh = 3\n",
    );
    assert!(e.message.contains("does not take `speed_kmh`"), "{e}");
    let e = one(&format!(
        "name = \"c\"\nvehicle = \"minibus_conventional\"\n[drive]\n{segs}"
    ));
    assert_eq!(e.pos.line, 7, "{e}");
    assert!(
        e.message
            .contains("a `key_off` segment cannot run on the conventional minibus"),
        "{e}"
    );
}
