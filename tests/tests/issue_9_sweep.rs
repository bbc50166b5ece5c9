//! Guards issue 9's sweep: shards are disjoint, their merge is byte-identical to the unsharded
//! run, the outputs are written, and bad files are refused with exit code 2.

use std::path::Path;
use std::process::Command;

const SWEEP: &str = r#"
name = "test_sweep"
[parameters]
electric_max_speed_kmh = [15.0, 17.0, 20.0]
[requirements]
fuel_improvement_pct_min = 0.0
"#;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(tests::bench_binary())
        .args(args)
        .output()
        .expect("run bench")
}

fn ok(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "bench failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn sharded_sweep_merges_to_the_unsharded_result() {
    let dir = tempdir();
    let file = dir.join("s.toml");
    std::fs::write(&file, SWEEP).unwrap();
    let f = file.to_str().unwrap();
    let d = |n: &str| dir.join(n).to_str().unwrap().to_string();
    ok(&bench(&["sweep", f, "--out", &d("whole")]));
    ok(&bench(&["sweep", f, "--shard", "0/2", "--out", &d("s0")]));
    ok(&bench(&["sweep", f, "--shard", "1/2", "--out", &d("s1")]));
    ok(&bench(&[
        "sweep",
        "merge",
        &d("s0/sweep.json"),
        &d("s1/sweep.json"),
        "--out",
        &d("merged"),
    ]));
    for name in ["sweep.json", "sweep.csv", "sweep.html"] {
        let a = std::fs::read(dir.join("whole").join(name)).unwrap();
        let b = std::fs::read(dir.join("merged").join(name)).unwrap();
        assert!(
            a == b,
            "{name} differs between the whole and the merged sweep"
        );
    }
    let whole: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("whole/sweep.json")).unwrap()).unwrap();
    let designs = whole["designs"].as_array().unwrap();
    assert_eq!(designs.len(), 3);
    let s0: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("s0/sweep.json")).unwrap()).unwrap();
    assert_eq!(
        s0["designs"].as_array().unwrap().len(),
        2,
        "indices 0 and 2"
    );
    // Merging one shard alone leaves a combination out and must fail.
    let partial = bench(&["sweep", "merge", &d("s1/sweep.json"), "--out", &d("bad")]);
    assert!(!partial.status.success());
    assert!(String::from_utf8_lossy(&partial.stderr).contains("missing"));
}

#[test]
fn bad_sweep_file_exits_2_naming_the_key() {
    let dir = tempdir();
    let file = dir.join("bad.toml");
    std::fs::write(&file, "name = \"x\"\n[parameters]\nmain_reducer = [4.0]\n").unwrap();
    let out = bench(&[
        "sweep",
        file.to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("main_reducer") && err.contains("bad.toml"),
        "{err}"
    );
}

fn tempdir() -> std::path::PathBuf {
    let base = std::env::temp_dir().join(format!(
        "bench-sweep-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos()
    ));
    std::fs::create_dir_all(&base).unwrap();
    assert!(Path::new(&base).exists());
    base
}
