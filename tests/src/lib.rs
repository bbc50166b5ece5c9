//! End-to-end tests live in `tests/tests/`; this library holds what they share.

use std::path::PathBuf;

/// The `bench` binary built with the same profile as the running test (target/<profile>/bench).
pub fn bench_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("test binary lives in target/<profile>/deps");
    let bench = profile_dir.join("bench");
    assert!(
        bench.exists(),
        "{} not found: build it first (`cargo build -p bench` with the same profile, or run the \
         whole workspace: `cargo nextest run --workspace --release`)",
        bench.display()
    );
    bench
}

/// Starts `bench ARGS` (stdin closed, stdout and stderr piped, `RUST_LOG=info`, `NO_COLOR=1`)
/// and waits up to `timeout` for a line on its stderr in which `pick` finds something; returns
/// the process and what `pick` found. A thread goes on reading stderr afterwards, so the bench
/// never blocks on a full pipe. Kills the process and panics, naming the arguments, when no line
/// matched in time.
pub fn spawn_bench_picking(
    args: &[&str],
    timeout: std::time::Duration,
    pick: impl Fn(&str) -> Option<String> + Send + 'static,
) -> (std::process::Child, String) {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let mut child = Command::new(bench_binary())
        .args(args)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning bench");
    let stderr = child.stderr.take().expect("stderr is piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(found) = pick(&line) {
                let _ = tx.send(found);
            }
        }
    });
    match rx.recv_timeout(timeout) {
        Ok(found) => (child, found),
        Err(_) => {
            let _ = child.kill();
            panic!("bench {args:?}: no awaited line on stderr within {timeout:?}");
        }
    }
}

/// [`spawn_bench_picking`] until a stderr line contains `ready`.
pub fn spawn_bench_until(
    args: &[&str],
    ready: &str,
    timeout: std::time::Duration,
) -> std::process::Child {
    let wanted = ready.to_owned();
    spawn_bench_picking(args, timeout, move |line| {
        line.contains(&wanted).then(String::new)
    })
    .0
}

/// A `bench log` writing `format` to `out` from the services under `prefix` (and any `extra`
/// flags), returned once it has subscribed (within 30 s).
pub fn spawn_logger(
    format: &str,
    out: &std::path::Path,
    prefix: &str,
    extra: &[&str],
) -> std::process::Child {
    let out = out.to_str().expect("a UTF-8 path");
    let mut args = vec!["log", "--format", format, "--out", out, "--prefix", prefix];
    args.extend_from_slice(extra);
    spawn_bench_until(
        &args,
        "bench log subscribed",
        std::time::Duration::from_secs(30),
    )
}

/// Waits up to `timeout` for a `bench` started with [`spawn_bench_picking`] to exit with success,
/// and parses the one JSON object it printed on stdout. Kills it and panics when it is still
/// running then (a logger that never saw its run's end would otherwise hang the test).
pub fn json_stdout_within(
    mut child: std::process::Child,
    timeout: std::time::Duration,
) -> serde_json::Value {
    use std::io::Read;
    let mut stdout = child.stdout.take().expect("stdout is piped");
    let reader = std::thread::spawn(move || {
        let mut buf = Vec::new();
        let _ = stdout.read_to_end(&mut buf);
        buf
    });
    let deadline = std::time::Instant::now() + timeout;
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for bench") {
            break status;
        }
        if std::time::Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("bench (pid {}) did not exit within {timeout:?}", child.id());
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    let out = reader.join().expect("the stdout reader");
    assert!(
        status.success(),
        "bench exited with {status}: {}",
        String::from_utf8_lossy(&out)
    );
    serde_json::from_slice(&out).expect("one JSON object on stdout")
}
