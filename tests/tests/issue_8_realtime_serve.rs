//! Guards issue 8's real-time part (and `bench serve --socketcand`, issue 6): `POST /runs` of a
//! `clock = "realtime"` scenario runs on the wall clock to `finished` with the `realtime` section
//! in result.json; a second real-time run while one is active gets 409 naming it, while a
//! lockstep run is accepted and finishes beside it; `PUT /signals` reaches the real-time run;
//! DELETE and SIGTERM stop a long real-time run with its files written; a socketcand client of
//! the server's `--socketcand` (bound once at start) gets the bus's frames of one real-time run
//! after another, and its frames reach the bus. No wall-clock timing is asserted: waits have
//! generous timeouts only.

mod issue_8_common;

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use issue_8_common::{read_all, rt, Server};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

/// A real-time hold at 20 km/h of `duration_s`.
fn realtime_toml(name: &str, duration_s: f64) -> String {
    format!(
        "name = \"{name}\"\nclock = \"realtime\"\n[output]\ntelemetry_period_ms = 100\n\
         [[drive.segment]]\nkind = \"hold\"\nspeed_kmh = 20.0\nduration_s = {duration_s:.1}\n"
    )
}

/// A server that does not ask the OS for locked memory (the tests may run unprivileged).
fn start(tag: &str, extra: &[&str]) -> Server {
    let mut args = vec!["--no-mlock"];
    args.extend_from_slice(extra);
    Server::start(tag, &args)
}

fn wait_progress(s: &Server, id: &str) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let v = s.get(&format!("/runs/{id}")).json();
        // A run is `queued` until its thread has set up the real-time bench.
        assert!(v["state"] == "running" || v["state"] == "queued", "{v}");
        let p = v["progress"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&p), "{v}");
        if v["state"] == "running" && p > 0.0 {
            return;
        }
        assert!(Instant::now() < deadline, "no progress: {v}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn assert_files(s: &Server, id: &str) {
    for f in [
        "result.json",
        "junit.xml",
        "telemetry.csv",
        "can.log",
        "report.html",
    ] {
        let p = s.out.join(id).join(f);
        let len = std::fs::metadata(&p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .len();
        assert!(len > 0, "{} is empty", p.display());
    }
}

#[test]
fn a_realtime_run_via_post_finishes_with_its_realtime_section() {
    let s = start("rt_finish", &[]);
    let id = s.start_inline(&realtime_toml("rt_3s", 3.0));
    let v = s.wait_until_ended(&id);
    assert_eq!(v["state"], "finished", "{v}");
    assert_eq!(v["clock"], "realtime");
    assert_eq!(v["progress"], 1.0);
    let r = &v["result"];
    assert_eq!(r["clock"], "realtime", "{r}");
    assert_eq!(r["summary"]["end_reason"], "time", "{r}");
    assert_eq!(r["summary"]["ticks"], 3000, "{r}");
    assert!(r["realtime"]["wake_latency"]["p99_us"].is_number(), "{r}");
    assert_eq!(r["realtime"]["overruns"], r["summary"]["overruns"]);
    // The file as served is the file written.
    let served = s.get(&format!("/runs/{id}/artifacts/result.json"));
    assert_eq!(served.status, 200);
    assert!(served.json()["realtime"]["policy"].is_string());
    assert_files(&s, &id);
    let csv = std::fs::read_to_string(s.out.join(&id).join("telemetry.csv")).unwrap();
    // 3 s at one row every 100 ms, and the header.
    assert!(csv.lines().count() > 20, "{csv}");
}

#[test]
fn a_second_realtime_run_gets_409_while_lockstep_runs_beside_it() {
    let s = start("rt_busy", &[]);
    let rt = s.start_inline(&realtime_toml("rt_long", 300.0));
    s.wait_running(&rt);

    let r = s.send_json(
        "POST",
        "/runs",
        &json!({ "toml": realtime_toml("rt_other", 3.0) }),
    );
    assert_eq!(r.status, 409, "{}", r.text());
    assert!(
        r.json()["error"].as_str().unwrap().contains(&rt),
        "{}",
        r.text()
    );
    // A library scenario asked for in real time is the same second real-time run.
    let r = s.send_json(
        "POST",
        "/runs",
        &json!({ "scenario": "accel_0_60", "clock": "realtime" }),
    );
    assert_eq!(r.status, 409, "{}", r.text());

    // Lockstep runs go to the pool beside it.
    let r = s.send_json("POST", "/runs", &json!({ "scenario": "accel_0_60" }));
    assert_eq!(r.status, 201, "{}", r.text());
    let lockstep = r.json()["id"].as_str().unwrap().to_string();
    let v = s.wait_until_ended(&lockstep);
    assert_eq!(v["state"], "finished", "{v}");
    assert_eq!(v["clock"], "lockstep");
    assert!(v["result"]["realtime"].is_null(), "{v}");
    assert_eq!(
        s.get(&format!("/runs/{rt}")).json()["state"],
        "running",
        "the real-time run goes on"
    );

    // An operator's write reaches the real-time run's plant.
    let r = s.send_json(
        "PUT",
        &format!("/signals/grade_pct?run={rt}"),
        &json!({ "value": 8.0 }),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let v = s.get(&format!("/signals/grade_pct?run={rt}")).json();
        if v["value"] == 8.0 {
            break;
        }
        assert!(Instant::now() < deadline, "override never applied: {v}");
        std::thread::sleep(Duration::from_millis(50));
    }

    // Once it ended, the slot is free again.
    s.stop_run(&rt);
    assert_eq!(s.wait_until_ended(&rt)["state"], "stopped");
    let next = s.start_inline(&realtime_toml("rt_next", 1.0));
    assert_eq!(s.wait_until_ended(&next)["state"], "finished");
}

/// Follows `url` (a telemetry stream) in a thread: sends on the returned channel once the first
/// samples came; the thread returns every message until the close.
fn follow(
    url: String,
) -> (
    std::sync::mpsc::Receiver<()>,
    std::thread::JoinHandle<Vec<Value>>,
) {
    let (tx, rx) = std::sync::mpsc::channel();
    let t = std::thread::spawn(move || {
        rt().block_on(async move {
            let (mut ws, _) = tokio_tungstenite::connect_async(&url)
                .await
                .unwrap_or_else(|e| panic!("{url}: {e}"));
            let mut out = Vec::new();
            let deadline = tokio::time::Instant::now() + Duration::from_secs(180);
            loop {
                match tokio::time::timeout_at(deadline, ws.next())
                    .await
                    .expect("the stream ends with the run")
                {
                    Some(Ok(Message::Text(t))) => {
                        let v: Value = serde_json::from_str(&t).unwrap();
                        if v["type"] == "samples" {
                            let _ = tx.send(());
                        }
                        out.push(v);
                    }
                    Some(Ok(Message::Close(_))) | None => return out,
                    Some(Ok(_)) => {}
                    Some(Err(e)) => panic!("{url}: {e}"),
                }
            }
        })
    });
    (rx, t)
}

/// The `t_s` column of every samples message, in order.
fn times(msgs: &[Value]) -> Vec<f64> {
    msgs.iter()
        .filter(|m| m["type"] == "samples")
        .flat_map(|m| m["columns"][0].as_array().unwrap().clone())
        .map(|t| t.as_f64().unwrap())
        .collect()
}

#[test]
fn delete_stops_a_long_realtime_run_with_its_files() {
    let s = start("rt_delete", &[]);
    let id = s.start_inline(&realtime_toml("rt_600s", 600.0));
    wait_progress(&s, &id);
    // The events stream, live or replayed: the same list either way.
    let url = format!("ws://{}/runs/{id}/events", s.base());
    let events = std::thread::spawn(move || rt().block_on(read_all(&url)));
    let r = s.request("DELETE", &format!("/runs/{id}"), None).unwrap();
    assert_eq!(r.status, 202, "{}", r.text());
    let v = s.wait_until_ended(&id);
    assert_eq!(v["state"], "stopped", "{v}");
    let r = &v["result"];
    assert_eq!(r["summary"]["end_reason"], "stopped", "{r}");
    let ticks = r["summary"]["ticks"].as_u64().unwrap();
    assert!(ticks > 0 && ticks < 600_000, "{ticks}");
    assert!(r["realtime"]["wall_time_s"].is_number(), "{r}");
    assert_files(&s, &id);
    let events = events.join().unwrap();
    let kinds: Vec<&str> = events.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds.first(), Some(&"start"), "{kinds:?}");
    assert!(
        events
            .iter()
            .any(|e| e["kind"] == "stop" && e["reason"] == "stopped"),
        "{events:?}"
    );
    assert_eq!(events.last().unwrap()["state"], "stopped", "{events:?}");
}

#[test]
fn sigterm_stops_a_realtime_run_and_writes_its_files() {
    let mut s = start("rt_sigterm", &[]);
    let id = s.start_inline(&realtime_toml("rt_600s", 600.0));
    wait_progress(&s, &id);
    // A live telemetry stream: it gets the run's samples, then its end when the server stops.
    let (first, stream) = follow(format!(
        "ws://{}/runs/{id}/telemetry?signals=vehicle_speed_kmh&hz=10",
        s.base()
    ));
    first
        .recv_timeout(Duration::from_secs(60))
        .expect("samples from the running real-time run");
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(
        unsafe { libc::kill(s.child.id() as libc::pid_t, libc::SIGTERM) },
        0
    );
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(st) = s.child.try_wait().unwrap() {
            break st;
        }
        assert!(Instant::now() < deadline, "bench serve did not exit");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(status.code(), Some(0), "{status}");
    assert_files(&s, &id);
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(s.out.join(&id).join("result.json")).unwrap())
            .unwrap();
    assert_eq!(r["summary"]["end_reason"], "stopped", "{r}");
    assert!(r["realtime"].is_object(), "{r}");
    let msgs = stream.join().unwrap();
    let t = times(&msgs);
    assert!(!t.is_empty(), "{msgs:?}");
    assert!(t.windows(2).all(|w| w[0] < w[1]), "{t:?}");
    let end = msgs.last().unwrap();
    assert_eq!(end["type"], "end", "{msgs:?}");
    assert_eq!(end["state"], "stopped", "{end}");
}

/// A raw-mode socketcand client of `addr`.
struct Client {
    tcp: TcpStream,
    buf: String,
}

impl Client {
    fn connect(addr: &str) -> Client {
        let tcp = TcpStream::connect(addr).expect("connect to the socketcand server");
        tcp.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let mut c = Client {
            tcp,
            buf: String::new(),
        };
        c.expect("< hi >");
        c.send("< open can0 >");
        c.expect("< ok >");
        c.send("< rawmode >");
        c.expect("< ok >");
        c
    }

    fn send(&mut self, text: &str) {
        self.tcp.write_all(text.as_bytes()).unwrap();
    }

    /// Reads until `what` came (consuming everything up to it).
    fn expect(&mut self, what: &str) {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(i) = self.buf.find(what) {
                self.buf.drain(..i + what.len());
                return;
            }
            assert!(
                Instant::now() < deadline,
                "no `{what}` from the server; got {:?}",
                self.buf
            );
            self.read_some();
        }
    }

    fn read_some(&mut self) {
        let mut b = [0u8; 4096];
        match self.tcp.read(&mut b) {
            Ok(0) => panic!("the server closed the connection"),
            Ok(n) => self.buf.push_str(&String::from_utf8_lossy(&b[..n])),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => panic!("reading from the server: {e}"),
        }
    }

    /// Reads until `n` frames came; returns their identifiers.
    fn frames(&mut self, n: usize) -> Vec<String> {
        let mut ids = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        while ids.len() < n {
            while let Some(i) = self.buf.find("< frame ") {
                let Some(end) = self.buf[i..].find('>') else {
                    break;
                };
                let element: String = self.buf[i..i + end + 1].to_string();
                self.buf.drain(..i + end + 1);
                ids.push(element.split_whitespace().nth(2).unwrap().to_string());
            }
            assert!(
                Instant::now() < deadline,
                "{} of {n} frames from the server",
                ids.len()
            );
            self.read_some();
        }
        ids
    }

    /// Discards what came so far.
    fn clear(&mut self) {
        self.read_some();
        self.buf.clear();
    }
}

#[test]
fn socketcand_clients_get_the_bus_of_one_realtime_run_after_another() {
    let s = start("rt_socketcand", &["--socketcand", "127.0.0.1:0"]);
    let addr = s.get("/health").json()["socketcand"]
        .as_str()
        .expect("/health names the socketcand server")
        .to_string();
    // Connected before any run: the server is the bench's, not a run's.
    let mut c = Client::connect(&addr);

    let first = s.start_inline(&realtime_toml("rt_bus_1", 300.0));
    let ids = c.frames(200);
    // The emulated network's traffic (the HCU's motor command among it, docs/network.md).
    assert!(ids.iter().any(|id| id != &ids[0]), "{ids:?}");
    // A client's frames go onto the bus through the gateway.
    for _ in 0..5 {
        c.send("< send 7f0 2 01 02 >");
    }
    // Frames keep coming while the client sends (the run takes them in its ticks).
    c.frames(100);
    s.stop_run(&first);
    let v = s.wait_until_ended(&first);
    assert_eq!(v["state"], "stopped", "{v}");
    let gw = &v["result"]["realtime"]["gateway"];
    assert!(gw["ports"][0].as_str().unwrap().contains(&addr), "{gw}");
    assert!(gw["frames_to_ports"].as_u64().unwrap() >= 300, "{gw}");
    assert!(gw["frames_from_ports"].as_u64().unwrap() >= 1, "{gw}");

    // The next real-time run has the same server, and the same client gets its bus.
    c.clear();
    let second = s.start_inline(&realtime_toml("rt_bus_2", 2.0));
    c.frames(100);
    assert_eq!(s.wait_until_ended(&second)["state"], "finished");
    assert_eq!(s.get("/health").json()["socketcand"], addr.as_str());
}

#[test]
fn a_busy_socketcand_address_is_a_startup_error() {
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let out = std::env::temp_dir().join(format!("issue8_rt_busy_addr_{}", std::process::id()));
    let o = std::process::Command::new(tests::bench_binary())
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--socketcand",
            &addr,
            "--scenarios",
        ])
        .arg(issue_8_common::library())
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("--socketcand {addr}")), "{stderr}");
}

/// The documented use (docs/api.md, "Real-time runs"): a real controller, the Python HCU of
/// docs/hil.md, joins `bench serve --socketcand 127.0.0.1:0 --external hcu` and drives a
/// real-time run started through the API. The scenario file's own `[devices]` is taken out, so
/// the server's `--external hcu` is what switches the emulated HCU off. Needs python3 with
/// python-can and cantools (.ci/setup).
#[test]
fn a_python_hcu_drives_a_realtime_run_started_through_the_api() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let s = start(
        "rt_python_hcu",
        &[
            "--socketcand",
            "127.0.0.1:0",
            "--external",
            "hcu",
            "--wait-external",
            "20",
        ],
    );
    let addr = s.get("/health").json()["socketcand"]
        .as_str()
        .unwrap()
        .to_string();
    let (host, port) = addr.rsplit_once(':').unwrap();
    let toml = std::fs::read_to_string(root.join("tests/interop/python_hcu_30s.toml")).unwrap();
    let without_devices = toml.replace("[devices]\nhcu = \"external\"\n", "");
    assert_ne!(without_devices, toml, "the scenario names its external HCU");
    let py = std::process::Command::new("python3")
        .arg(root.join("tests/interop/hcu_controller.py"))
        .args([host, port])
        .arg(root.join("io-adapters/dbc/minibus.dbc"))
        .arg(s.out.join("controller.csv"))
        .args(["--duration", "60"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3 must be installed: run .ci/setup");
    let id = s.start_inline(&without_devices);
    let py = py.wait_with_output().unwrap();
    let controller = format!(
        "{}\n{}",
        String::from_utf8_lossy(&py.stdout),
        String::from_utf8_lossy(&py.stderr)
    );
    assert_ne!(
        py.status.code(),
        Some(3),
        "python-can or cantools missing: run .ci/setup\n{controller}"
    );
    assert!(py.status.success(), "controller failed:\n{controller}");
    let v = s.wait_until_ended(&id);
    assert_eq!(v["state"], "finished", "{v}");
    let r = &v["result"];
    let hcu = &r["realtime"]["external"][0];
    assert_eq!(hcu["device"], "hcu", "{r}");
    assert!(hcu["frames"].as_u64().unwrap() > 1000, "{hcu}");
    assert_eq!(r["realtime"]["external_ok"], true, "{r}");
    // The scenario's checks: the HCU was there throughout, the battery inside the BMS limits.
    assert_eq!(r["pass"], true, "{r}");
    // Only the controller's torque moves it (the scenario holds 30 km/h).
    let max_kmh = r["summary"]["speed_max_kmh"].as_f64().unwrap();
    assert!(max_kmh > 25.0, "{max_kmh}");
}

#[test]
fn the_pool_gives_up_a_worker_while_a_realtime_run_executes() {
    let s = start("rt_pool", &["--jobs", "2"]);
    let rt = s.start_inline(&realtime_toml("rt_long", 300.0));
    s.wait_running(&rt);
    // Two long lockstep crawls: one runs, the other waits for the worker the real-time run has.
    let a = s.start_inline(&issue_8_common::crawl_toml("crawl_a", 80_000.0));
    s.wait_running(&a);
    let b = s.start_inline(&issue_8_common::crawl_toml("crawl_b", 80_000.0));
    for _ in 0..10 {
        assert_eq!(s.get(&format!("/runs/{b}")).json()["state"], "queued");
        std::thread::sleep(Duration::from_millis(100));
    }
    // The real-time run ends: the pool has both workers again.
    s.stop_run(&rt);
    assert_eq!(s.wait_until_ended(&rt)["state"], "stopped");
    s.wait_running(&b);
    assert_eq!(s.get(&format!("/runs/{a}")).json()["state"], "running");
    for id in [&a, &b] {
        s.stop_run(id);
        assert_eq!(s.wait_until_ended(id)["state"], "stopped");
    }
}
