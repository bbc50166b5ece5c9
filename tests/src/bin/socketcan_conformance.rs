//! Runs inside the SocketCAN VM (`tests/vm/run-in-vm.sh`, from `tests/tests/issue_6_socketcan_vm.rs`):
//! the transport conformance suite on `vcan0`, interop with can-utils in both directions, and the
//! errors for a missing and a down interface. Prints one line per check; exits non-zero on any
//! failure.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use io_adapters::candump::parse_line;
use io_adapters::conformance::{run_all, socketcan_harness, CASES};
use io_adapters::socketcan_port::{SocketCanError, SocketCanPort};
use io_adapters::{CanFrame, Transport};

fn check(name: &str, r: Result<(), String>, failed: &mut u32) {
    match r {
        Ok(()) => println!("PASS {name}"),
        Err(why) => {
            println!("FAIL {name}: {why}");
            *failed += 1;
        }
    }
}

fn cansend_is_received() -> Result<(), String> {
    let mut port = SocketCanPort::open("vcan0").map_err(|e| e.to_string())?;
    let st = Command::new("cansend")
        .args(["vcan0", "123#DEADBEEF"])
        .status()
        .map_err(|e| format!("cansend: {e}"))?;
    if !st.success() {
        return Err(format!("cansend failed: {st}"));
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match port.try_recv().map_err(|e| e.to_string())? {
            Some(f) if f.frame == CanFrame::standard(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]) => {
                return Ok(())
            }
            Some(f) => return Err(format!("unexpected frame {:?}", f.frame)),
            None if Instant::now() > deadline => return Err("cansend's frame never arrived".into()),
            None => std::thread::sleep(Duration::from_millis(1)),
        }
    }
}

fn candump_sees_our_frame() -> Result<(), String> {
    let mut port = SocketCanPort::open("vcan0").map_err(|e| e.to_string())?;
    let child = Command::new("candump")
        .args(["-L", "-n", "1", "-T", "5000", "vcan0"])
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| format!("candump: {e}"))?;
    // Give candump time to bind its socket; resend until it has one frame.
    let mut f = CanFrame::standard(0, &[0x01, 0x02]);
    f.id = 0x1BAD_C0DE;
    f.extended = true;
    std::thread::sleep(Duration::from_millis(500));
    port.send(&f).map_err(|e| e.to_string())?;
    let out = child.wait_with_output().map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().next().ok_or("candump printed nothing")?;
    let entry = parse_line(line).map_err(|e| format!("our parser refuses '{line}': {e}"))?;
    if entry.interface != "vcan0" || entry.classic().ok() != Some(f) {
        return Err(format!(
            "candump saw '{line}', expected vcan0 1BADC0DE#0102"
        ));
    }
    if !line.ends_with("vcan0 1BADC0DE#0102") {
        return Err(format!("candump line '{line}' is not as expected"));
    }
    Ok(())
}

fn interface_errors() -> Result<(), String> {
    match SocketCanPort::open("vcan9") {
        Err(SocketCanError::NoInterface(n)) if n == "vcan9" => {}
        other => return Err(format!("missing vcan9 gave {other:?}")),
    }
    let st = Command::new("ip")
        .args(["link", "set", "vcan1", "down"])
        .status()
        .map_err(|e| e.to_string())?;
    if !st.success() {
        return Err("ip link set vcan1 down failed".into());
    }
    match SocketCanPort::open("vcan1") {
        Err(e @ SocketCanError::InterfaceDown(_)) => {
            println!("  (error reads: {e})");
            Ok(())
        }
        other => Err(format!("down vcan1 gave {other:?}")),
    }
}

fn main() {
    let mut failed = 0;
    let failures = run_all(&mut || socketcan_harness("vcan0").expect("open vcan0"));
    for case in CASES {
        let r = match failures.iter().find(|(n, _)| *n == case.name) {
            Some((_, why)) => Err(why.clone()),
            None => Ok(()),
        };
        check(&format!("conformance {}", case.name), r, &mut failed);
    }
    check(
        "cansend frame received by our port",
        cansend_is_received(),
        &mut failed,
    );
    check(
        "our frame seen by candump -L",
        candump_sees_our_frame(),
        &mut failed,
    );
    check(
        "missing and down interfaces",
        interface_errors(),
        &mut failed,
    );
    println!("socketcan_conformance: {failed} failed");
    std::process::exit(if failed == 0 { 0 } else { 1 });
}
