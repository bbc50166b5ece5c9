//! Issue 4 interop: python-cantools loads the project DBC strictly and decodes, bit for bit,
//! frames that the bench encoded. Needs `python3` with `cantools` (installed by `.ci/setup`).

use std::path::PathBuf;
use std::process::Command;

use io_adapters::dbc::{decode, encode, Network};
use serde_json::{json, Map, Value};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

#[test]
fn cantools_decodes_frames_the_bench_encoded() {
    let net = Network::minibus().unwrap();
    let mut frames = Vec::new();
    // Three value sets per message: near the minimum, a middle value, near the maximum.
    for (case, fraction) in [0.03, 0.37, 0.91].into_iter().enumerate() {
        for msg in net.messages() {
            let mut data = [0u8; 8];
            for sig in &msg.signals {
                let v = sig.min_physical + (sig.max_physical - sig.min_physical) * fraction;
                encode(&mut data, sig.handle, v);
            }
            if let Some(p) = msg.protection {
                p.seal(msg.id(), &mut data, (case * 5) as u8);
            }
            let mut signals = Map::new();
            let mut resolution = Map::new();
            for sig in &msg.signals {
                signals.insert(sig.name.clone(), json!(decode(&data, sig.handle)));
                resolution.insert(sig.name.clone(), json!(sig.factor.abs()));
            }
            frames.push(json!({
                "message": msg.name,
                "id": msg.id(),
                "data": data[..usize::from(msg.dlc())].to_vec(),
                "signals": Value::Object(signals),
                "resolution": Value::Object(resolution),
                "protected": msg.protection.is_some(),
            }));
        }
    }
    let cases = json!({
        "dbc": root().join("io-adapters/dbc/minibus.dbc"),
        "frames": frames,
    });
    let path = std::env::temp_dir().join(format!("issue_4_cantools_{}.json", std::process::id()));
    std::fs::write(&path, serde_json::to_string_pretty(&cases).unwrap()).unwrap();

    let out = Command::new("python3")
        .arg(root().join("tests/interop/cantools_check.py"))
        .arg(&path)
        .output()
        .expect("python3 must be installed: run .ci/setup");
    let _ = std::fs::remove_file(&path);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_ne!(
        out.status.code(),
        Some(3),
        "python cantools is not importable: run .ci/setup\n{stderr}"
    );
    assert!(
        out.status.success(),
        "cantools check failed ({:?}):\n{stderr}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("re-encoded identically"));
}
