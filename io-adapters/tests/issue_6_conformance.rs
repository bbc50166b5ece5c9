//! Issue 6: the one transport conformance suite (`io_adapters::conformance`), instantiated for
//! every transport that runs on this machine. SocketCAN runs it in the VM
//! (`tests/tests/issue_6_socketcan_vm.rs`).

use io_adapters::conformance::{run_all, socketcand_loopback_harness, virtual_harness, CASES};

fn report(transport: &str, failures: Vec<(&'static str, String)>) {
    assert!(
        failures.is_empty(),
        "{transport}: {} of {} conformance cases failed:\n{}",
        failures.len(),
        CASES.len(),
        failures
            .iter()
            .map(|(c, why)| format!("  {c}: {why}"))
            .collect::<Vec<_>>()
            .join("\n")
    );
}

#[test]
fn virtual_port_conforms() {
    report("virtual://", run_all(&mut virtual_harness));
}

#[test]
fn socketcand_server_and_client_over_loopback_conform() {
    report("socketcand", run_all(&mut socketcand_loopback_harness));
}
