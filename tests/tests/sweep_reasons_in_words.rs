//! A sweep's `reasons` say in words why a design misses a requirement, in sweep.csv, sweep.json
//! and sweep.html. Stop 22 made a figure that is not finite an empty cell / `null`, but a 0-60
//! km/h never reached still read "0-60 km/h NaN s > 25 s" in the reasons of all three files.

use std::process::Command;

#[test]
fn a_0_60_never_reached_is_said_in_words_in_every_sweep_file() {
    let dir = std::env::temp_dir().join(format!("sweep_reasons_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("mr1.toml");
    // A main reducer of 1.0: the minibus tops out near 55 km/h, so 60 km/h is never reached.
    std::fs::write(
        &file,
        "name = \"mr1\"\n[parameters]\nmain_reducer_ratio = [1.0]\n",
    )
    .unwrap();
    let out = dir.join("out");
    let o = Command::new(tests::bench_binary())
        .arg("sweep")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.code().is_some(),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    let design = &json["designs"][0];
    assert!(design["accel_0_60_s"].is_null(), "{design}");
    let top = design["top_speed_kmh"].as_f64().unwrap();
    let expected = format!("0-60 km/h not reached in 60 s (top speed {top:.1} km/h)");
    let reasons: Vec<&str> = design["reasons"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_str().unwrap())
        .collect();
    assert!(reasons.contains(&expected.as_str()), "{reasons:?}");
    for name in ["sweep.csv", "sweep.json", "sweep.html"] {
        let text = std::fs::read_to_string(out.join(name)).unwrap();
        assert!(text.contains(&expected), "{name}: {text}");
        assert!(!text.contains("NaN"), "{name}: {text}");
    }
}
