//! Guards issue 8 (`/signals`): the current values of a running run, writing plant inputs while
//! it runs (the ASAM XIL "write variable") and seeing the plant follow, clearing them, the run
//! choice (`?run=ID`, 404 without a run, 409 with several) and the errors for unknown and
//! read-only names (with the closest name).

mod issue_8_common;

use std::time::{Duration, Instant};

use issue_8_common::{crawl_toml, Server};
use serde_json::{json, Value};

/// Polls `GET path` until `ok(signal)` holds; returns the signal.
fn wait_for(s: &Server, path: &str, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let r = s.get(path);
        assert_eq!(r.status, 200, "{path}: {}", r.text());
        let v = r.json();
        if ok(&v) {
            return v;
        }
        assert!(Instant::now() < deadline, "{what}: last {v}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn value(v: &Value) -> f64 {
    v["value"].as_f64().unwrap_or(f64::NAN)
}

/// One `GET /signals` snapshot once the crawl holds 10 km/h (not accelerating).
fn steady(s: &Server, what: &str) -> Value {
    wait_for(s, "/signals", what, |all| {
        let get = |n: &str| signal_of(all, n).unwrap_or(f64::NAN);
        (get("vehicle_speed_kmh") - 10.0).abs() < 0.5 && get("acceleration_m_s2").abs() < 0.05
    })
}

fn signal_of(all: &Value, name: &str) -> Option<f64> {
    all["signals"]
        .as_array()?
        .iter()
        .find(|x| x["name"] == name)?["value"]
        .as_f64()
}

/// Engine plus motor shaft power from one `GET /signals` snapshot, kW.
fn shaft_power_kw(all: &Value) -> f64 {
    let get = |n: &str| {
        all["signals"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["name"] == n)
            .and_then(|x| x["value"].as_f64())
            .unwrap_or_else(|| panic!("no value of {n}: {all}"))
    };
    let rpm = std::f64::consts::PI / 30.0;
    (get("engine_torque_nm") * get("engine_speed_rpm")
        + get("motor_torque_nm") * get("motor_speed_rpm"))
        * rpm
        / 1e3
}

#[test]
fn write_read_and_clear_plant_inputs_of_a_running_run() {
    let s = Server::start("signals", &["--jobs", "2"]);
    // No run yet: the catalogue, without values; a single signal needs a run.
    let cat = s.get("/signals").json();
    assert_eq!(cat["run"], Value::Null);
    let names: Vec<&str> = cat["signals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["name"].as_str().unwrap())
        .collect();
    for n in [
        "vehicle_speed_kmh",
        "battery_temp_c",
        "grade_pct",
        "ambient_c",
        "gear",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    let r = s.get("/signals/battery_temp_c");
    assert_eq!(r.status, 404, "{}", r.text());
    assert!(r.text().contains("no active run"), "{}", r.text());

    let id = s.start_inline(&crawl_toml("crawl_a", 36000.0));
    s.wait_running(&id);
    // Driving at 10 km/h on the flat.
    let speed = wait_for(
        &s,
        "/signals/vehicle_speed_kmh",
        "speed up to 10 km/h",
        |v| value(v) > 9.0,
    );
    assert_eq!(speed["run"], id.as_str());
    assert_eq!(speed["unit"], "km/h");
    assert_eq!(speed["writable"], false);
    let all = s.get("/signals").json();
    assert_eq!(all["run"], id.as_str());
    assert!(all["t_s"].as_f64().unwrap() > 0.0);
    let flat_kw = shaft_power_kw(&steady(&s, "steady at 10 km/h on the flat"));

    // Grade: the plant climbs 8 % and the motor works harder to hold 10 km/h.
    let r = s.send_json("PUT", "/signals/grade_pct", &json!({ "value": 8.0 }));
    assert_eq!(r.status, 200, "{}", r.text());
    wait_for(&s, "/signals/grade_pct", "grade 8 %", |v| {
        (value(v) - 8.0).abs() < 1e-6
    });
    // m g sin(a) v: about 2 kW a tonne at 8 % and 10 km/h (the strategy may climb on the engine).
    let hill = steady(&s, "steady at 10 km/h uphill");
    let hill_kw = shaft_power_kw(&hill);
    assert!(
        hill_kw > flat_kw + 5.0,
        "8 % uphill: {hill_kw} kW of engine and motor vs {flat_kw} kW flat"
    );

    // Battery temperature: held at the written value from the next tick on; the battery's
    // discharge limit derates on it.
    let dcl_before = value(&s.get("/signals/discharge_limit_a").json());
    let r = s.send_json("PUT", "/signals/battery_temp_c", &json!({ "value": 55.0 }));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["override"], 55.0);
    // (Held before each step; the sample is after one 1 ms step of heating.)
    wait_for(
        &s,
        "/signals/battery_temp_c",
        "battery held at 55 degC",
        |v| (value(v) - 55.0).abs() < 0.01,
    );
    std::thread::sleep(Duration::from_millis(100));
    let dcl_hot = value(&s.get("/signals/discharge_limit_a").json());
    assert!(
        dcl_hot < dcl_before,
        "DCL {dcl_before} A at 25 degC, {dcl_hot} A at 55 degC"
    );

    // Motor winding temperature: held while overridden (the motor derates power, which a crawl
    // does not reach), then cooling again once cleared.
    let winding = value(&s.get("/signals/motor_winding_temp_c").json());
    assert!(
        winding < 150.0,
        "winding at {winding} degC before the write"
    );
    let r = s.send_json(
        "PUT",
        "/signals/motor_winding_temp_c",
        &json!({ "value": 200.0 }),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    wait_for(
        &s,
        "/signals/motor_winding_temp_c",
        "winding at 200 degC",
        |v| (value(v) - 200.0).abs() < 0.1,
    );
    std::thread::sleep(Duration::from_millis(200));
    let held = value(&s.get("/signals/motor_winding_temp_c").json());
    assert!((held - 200.0).abs() < 0.1, "not held: {held} degC");
    let r = s
        .request("DELETE", "/signals/motor_winding_temp_c/override", None)
        .unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    wait_for(
        &s,
        "/signals/motor_winding_temp_c",
        "winding cooling",
        |v| value(v) < 199.0,
    );

    // Ambient: read back through ambient_c.
    let r = s.send_json("PUT", "/signals/ambient_c", &json!({ "value": -10.0 }));
    assert_eq!(r.status, 200, "{}", r.text());
    wait_for(&s, "/signals/ambient_c", "ambient -10", |v| {
        (value(v) + 10.0).abs() < 1e-9
    });

    // Clearing: the scenario's grade (0) comes back.
    let r = s
        .request("DELETE", "/signals/grade_pct/override", None)
        .unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["override"], Value::Null);
    wait_for(&s, "/signals/grade_pct", "flat again", |v| {
        value(v).abs() < 1e-6
    });
    let bt = s.get("/signals/battery_temp_c").json();
    assert_eq!(bt["override"], 55.0, "{bt}");

    // Errors: unknown names with the closest, read-only, range, bad bodies.
    let r = s.get("/signals/batery_temp_c");
    assert_eq!(r.status, 404);
    assert!(r.text().contains("`battery_temp_c`"), "{}", r.text());
    let r = s.send_json(
        "PUT",
        "/signals/vehicle_speed_kmh",
        &json!({ "value": 50.0 }),
    );
    assert_eq!(r.status, 405, "{}", r.text());
    assert!(r.text().contains("read-only"), "{}", r.text());
    assert!(r.text().contains("grade_pct"), "{}", r.text());
    assert!(r.headers.to_ascii_lowercase().contains("allow: get"));
    let r = s.send_json("PUT", "/signals/grade_pc", &json!({ "value": 1.0 }));
    assert_eq!(r.status, 404);
    assert!(r.text().contains("`grade_pct`"), "{}", r.text());
    let r = s.send_json("PUT", "/signals/grade_pct", &json!({ "value": 400.0 }));
    assert_eq!(r.status, 400);
    assert!(r.text().contains("out of range"), "{}", r.text());
    for body in [
        &b"{\"value\": \"hot\"}"[..],
        b"{}",
        b"nope",
        b"{\"value\": 1, \"x\": 2}",
    ] {
        let r = s.request("PUT", "/signals/grade_pct", Some(body)).unwrap();
        assert_eq!(
            r.status,
            400,
            "{}: {}",
            String::from_utf8_lossy(body),
            r.text()
        );
    }
    let r = s.request("DELETE", "/signals/gear/override", None).unwrap();
    assert_eq!(r.status, 405);

    // A second run: the run must be named.
    let id2 = s.start_inline(&crawl_toml("crawl_b", 36000.0));
    let r = s.get("/signals/battery_temp_c");
    assert_eq!(r.status, 409, "{}", r.text());
    assert!(
        r.text().contains(&id) && r.text().contains(&id2),
        "{}",
        r.text()
    );
    let r = s.get(&format!("/signals/battery_temp_c?run={id2}"));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["override"], Value::Null, "overrides are per run");
    assert_eq!(s.get("/signals/gear?run=nope").status, 404);

    // An ended run: readable, not writable.
    for run in [&id, &id2] {
        s.stop_run(run);
    }
    s.wait_until_ended(&id);
    s.wait_until_ended(&id2);
    let r = s.get(&format!("/signals/battery_temp_c?run={id}"));
    assert_eq!(r.status, 200);
    assert!((value(&r.json()) - 55.0).abs() < 0.01, "{}", r.text());
    let r = s.send_json(
        "PUT",
        &format!("/signals/grade_pct?run={id}"),
        &json!({ "value": 1.0 }),
    );
    assert_eq!(r.status, 409, "{}", r.text());
    assert_eq!(s.get("/health").status, 200);
}

/// A fault toggle (`PUT /signals/fault_N`): a battery over-temperature whose window is hours
/// away, switched on by hand, holds the pack at its temperature at once; switched off it stops
/// holding it; given back to its window (DELETE .../override) it is not active either. Values
/// other than 0/1 and faults the run does not have are refused with the reason.
#[test]
fn a_fault_is_switched_on_and_off_while_the_run_goes() {
    let s = Server::start("fault_switch", &["--jobs", "2"]);
    let toml = crawl_toml("crawl_fault", 36000.0)
        + "[[fault]]\nkind = \"over_temperature\"\ncomponent = \"battery\"\ntemp_c = 61.5\n\
           from = 30000.0\nto = 30001.0\n";
    let id = s.start_inline(&toml);
    s.wait_running(&id);
    let all = s.get("/signals").json();
    let faults = all["faults"].as_array().expect("the run's faults listed");
    assert_eq!(faults.len(), 1, "{all}");
    assert_eq!(faults[0]["name"], "fault_1");
    assert_eq!(faults[0]["kind"], "over_temperature");
    assert_eq!(faults[0]["override"], Value::Null);
    let temp = || value(&s.get("/signals/battery_temp_c").json());
    assert!(temp() < 40.0, "battery at {} degC before", temp());

    let r = s.send_json("PUT", "/signals/fault_1", &json!({ "value": 1 }));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["override"], 1.0);
    wait_for(
        &s,
        "/signals/battery_temp_c",
        "pack held at 61.5 degC",
        |v| (value(v) - 61.5).abs() < 0.01,
    );

    let r = s.send_json("PUT", "/signals/fault_1", &json!({ "value": 0 }));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(s.get("/signals/fault_1").json()["override"], 0.0);
    // No longer held: the pack's own thermal model moves it off 61.5 degC (it cools toward
    // the ambient with the current's heat on top).
    wait_for(&s, "/signals/battery_temp_c", "pack released", |v| {
        (value(v) - 61.5).abs() > 0.001
    });
    let r = s
        .request("DELETE", "/signals/fault_1/override", None)
        .unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["override"], Value::Null);

    let r = s.send_json("PUT", "/signals/fault_1", &json!({ "value": 0.5 }));
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(
        r.text().contains("1 (active) or 0 (inactive)"),
        "{}",
        r.text()
    );
    let r = s.send_json("PUT", "/signals/fault_2", &json!({ "value": 1 }));
    assert_eq!(r.status, 404, "{}", r.text());
    assert!(r.text().contains("fault_1 ..= fault_1"), "{}", r.text());
    s.stop_run(&id);
    s.wait_until_ended(&id);
    let r = s.send_json(
        "PUT",
        &format!("/signals/fault_1?run={id}"),
        &json!({ "value": 1 }),
    );
    assert_eq!(r.status, 409, "{}", r.text());
}
