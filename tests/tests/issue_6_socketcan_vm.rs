//! Issue 6: the SocketCAN transport on a real kernel CAN stack. This machine's kernel has no
//! AF_CAN, so `tests/vm/run-in-vm.sh` boots a throw-away VM (qemu, Debian kernel, vcan0/vcan1,
//! can-utils) and runs the `socketcan_conformance` binary in it: the conformance suite on vcan0
//! and interop with `cansend` and `candump`. Needs what `.ci/setup` installs.

use std::path::PathBuf;
use std::process::Command;

#[test]
fn socketcan_transport_conforms_inside_the_vm() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let script = root.join("vm/run-in-vm.sh");
    let program = env!("CARGO_BIN_EXE_socketcan_conformance");
    let out = Command::new("bash")
        .arg(&script)
        .arg(program)
        // Below nextest's terminate-after (4 x 30 s), so a hung VM fails with its console shown.
        .env("VM_TIMEOUT", "100")
        .output()
        .expect("bash must be installed");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let code = out.status.code();
    assert_ne!(
        code,
        Some(124),
        "the VM timed out; console:\n{stdout}\n{stderr}"
    );
    assert_ne!(
        code,
        Some(125),
        "the VM could not be prepared or run (run .ci/setup?):\n{stderr}\n{stdout}"
    );
    assert!(
        out.status.success(),
        "SocketCAN checks failed in the VM (exit {code:?}):\n{stdout}\n{stderr}"
    );
    for check in [
        "PASS conformance round_trip_both_directions",
        "PASS conformance error_frames",
        "PASS cansend frame received by our port",
        "PASS our frame seen by candump -L",
        "socketcan_conformance: 0 failed",
    ] {
        assert!(stdout.contains(check), "missing '{check}' in:\n{stdout}");
    }
}
