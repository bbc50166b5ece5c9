//! Issue 6 interop: python-can's `socketcand` interface (a strict client: it compares `< hi >`
//! and each `< ok >` exactly) talks to the bench's socketcand server, started in-process here with
//! this thread as the tick. The client must receive a frame the bench sent and send one back that
//! the bench receives. Needs `python3` with `python-can` (installed by `.ci/setup`).

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use io_adapters::socketcand::SocketcandServer;
use io_adapters::{CanFrame, Transport};

#[test]
fn python_can_socketcand_client_exchanges_frames_with_the_bench() {
    let (server, mut port) =
        SocketcandServer::bind("127.0.0.1:0".parse().unwrap(), "can0").expect("bind");
    let addr = server.local_addr();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("interop/socketcand_client.py");
    let mut child = Command::new("python3")
        .arg(&script)
        .arg(addr.ip().to_string())
        .arg(addr.port().to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 must be installed: run .ci/setup");

    let mut back = CanFrame::standard(0, &[1, 2, 3]);
    back.id = 0x1BAD_C0DE;
    back.extended = true;
    let mut received = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut next_send = Instant::now();
    // The tick: send the frame every 10 ms (a client only sees frames sent after it joined),
    // take what the client sends, until the client is done.
    let status = loop {
        if Instant::now() >= next_send {
            let _ = port.send(&CanFrame::standard(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]));
            next_send += Duration::from_millis(10);
        }
        while let Some(f) = port.try_recv().expect("port open") {
            received = Some(f.frame);
        }
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    // The last frame may still be on its way through the I/O thread.
    let settle = Instant::now() + Duration::from_secs(2);
    while received.is_none() && Instant::now() < settle {
        while let Some(f) = port.try_recv().expect("port open") {
            received = Some(f.frame);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_ne!(
        status.code(),
        Some(3),
        "python-can is not importable: run .ci/setup\n{stderr}"
    );
    assert!(
        status.success(),
        "python-can client failed ({status:?}):\n{stdout}\n{stderr}"
    );
    assert!(stdout.contains("received from bench"), "{stdout}");
    assert_eq!(
        received,
        Some(back),
        "the bench did not receive the client's frame"
    );
    assert!(
        server
            .stats()
            .frames_to_clients
            .load(std::sync::atomic::Ordering::Relaxed)
            > 0
    );
}
