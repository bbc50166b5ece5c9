//! Guards issue 8 (first part): `bench serve`, the HTTP/JSON control API, driven over raw TCP
//! as a CI job would: health, the library, a run by name to its result and artifacts, inline
//! TOML errors with file:line:column, path traversal, oversize and malformed bodies, the token
//! rule, stopping a run, the OpenAPI document and a clean exit on SIGTERM.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn library() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/library")
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Server {
    child: Child,
    port: u16,
    token: Option<String>,
    out: PathBuf,
}

impl Server {
    fn start(tag: &str, token: Option<&str>) -> Server {
        let port = free_port();
        let out = std::env::temp_dir().join(format!("issue8_{tag}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let mut cmd = Command::new(tests::bench_binary());
        cmd.args([
            "serve",
            "--bind",
            &format!("127.0.0.1:{port}"),
            "--scenarios",
        ])
        .arg(library())
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
        if let Some(t) = token {
            cmd.args(["--token", t]);
        }
        let mut s = Server {
            child: cmd.spawn().expect("start bench serve"),
            port,
            token: token.map(str::to_string),
            out,
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(Some(status)) = s.child.try_wait() {
                panic!("bench serve exited early: {status}");
            }
            if let Ok(r) = s.request("GET", "/health", None) {
                if r.status == 200 {
                    return s;
                }
            }
            assert!(Instant::now() < deadline, "no /health within 20 s");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn request(&self, method: &str, path: &str, body: Option<&[u8]>) -> std::io::Result<Reply> {
        let auth = self
            .token
            .as_ref()
            .map(|t| format!("Authorization: Bearer {t}\r\n"))
            .unwrap_or_default();
        raw_request(self.port, method, path, &auth, body)
    }

    fn get(&self, path: &str) -> Reply {
        self.request("GET", path, None).expect("request")
    }

    fn post_json(&self, path: &str, body: &serde_json::Value) -> Reply {
        self.request("POST", path, Some(body.to_string().as_bytes()))
            .expect("request")
    }

    fn sigterm_and_wait(mut self) -> (Option<i32>, String) {
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(20);
        let status = loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                break st;
            }
            assert!(Instant::now() < deadline, "no exit within 20 s of SIGTERM");
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut err = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_string(&mut err);
        }
        (status.code(), err)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

struct Reply {
    status: u16,
    headers: String,
    body: Vec<u8>,
}

impl Reply {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }
}

/// One HTTP/1.1 request on its own connection (`Connection: close`); reads the whole reply.
fn raw_request(
    port: u16,
    method: &str,
    path: &str,
    extra_headers: &str,
    body: Option<&[u8]>,
) -> std::io::Result<Reply> {
    let mut s = TcpStream::connect(("127.0.0.1", port))?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    let mut head = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n{extra_headers}"
    );
    if let Some(b) = body {
        head.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes())?;
    if let Some(b) = body {
        // The server may answer (413) and close before reading all of it.
        let _ = s.write_all(b);
    }
    let mut raw = Vec::new();
    let mut buf = [0u8; 8192];
    loop {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => raw.extend_from_slice(&buf[..n]),
            Err(e) if !raw.is_empty() && e.kind() == std::io::ErrorKind::ConnectionReset => break,
            Err(e) => return Err(e),
        }
    }
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| std::io::Error::other("no end of headers"))?;
    let headers = String::from_utf8_lossy(&raw[..split]).into_owned();
    let status = headers
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| std::io::Error::other("no status"))?;
    let mut body = raw[split + 4..].to_vec();
    if headers
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        body = dechunk(&body);
    }
    Ok(Reply {
        status,
        headers,
        body,
    })
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(eol) = b.windows(2).position(|w| w == b"\r\n") {
        let size_text = String::from_utf8_lossy(&b[..eol]);
        let size = usize::from_str_radix(size_text.split(';').next().unwrap().trim(), 16).unwrap();
        if size == 0 {
            break;
        }
        out.extend_from_slice(&b[eol + 2..eol + 2 + size]);
        b = &b[eol + 2 + size + 2..];
    }
    out
}

fn wait_until_ended(s: &Server, id: &str) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let r = s.get(&format!("/runs/{id}"));
        assert_eq!(r.status, 200, "{}", r.text());
        let v = r.json();
        if !matches!(v["state"].as_str(), Some("queued" | "running")) {
            return v;
        }
        assert!(
            Instant::now() < deadline,
            "run {id} not ended in 120 s: {v}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn health_library_and_openapi() {
    let s = Server::start("lib", None);
    let h = s.get("/health").json();
    assert_eq!(h["status"], "ok");

    let list = s.get("/scenarios").json();
    let names: Vec<&str> = list["scenarios"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["name"].as_str().unwrap())
        .collect();
    assert!(
        names.contains(&"accel_0_60") && names.contains(&"nedc_hybrid"),
        "{names:?}"
    );

    let one = s.get("/scenarios/accel_0_60");
    assert_eq!(one.status, 200);
    let one = one.json();
    assert_eq!(one["runnable"], true);
    assert!(one["toml"].as_str().unwrap().contains("time_0_60"));
    assert_eq!(s.get("/scenarios/no_such_one").status, 404);

    let doc = s.get("/openapi.json").json();
    assert_eq!(doc["openapi"], "3.1.0");
    for (path, method) in [
        ("/health", "get"),
        ("/scenarios/{name}", "get"),
        ("/runs", "post"),
        ("/runs/{id}", "delete"),
        ("/runs/{id}/artifacts/{file}", "get"),
    ] {
        assert!(doc["paths"][path][method].is_object(), "{method} {path}");
    }
}

#[test]
fn library_run_by_name_to_result_and_artifacts() {
    let s = Server::start("run", None);
    let r = s.post_json("/runs", &serde_json::json!({ "scenario": "accel_0_60" }));
    assert_eq!(r.status, 201, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();

    let v = wait_until_ended(&s, &id);
    assert_eq!(v["state"], "finished", "{v}");
    assert_eq!(v["progress"], 1.0);
    assert_eq!(v["result"]["pass"], true, "{v}");
    let checks = v["result"]["checks"].as_array().unwrap();
    assert!(checks
        .iter()
        .any(|c| c["name"] == "time_0_60" && c["pass"] == true));

    let runs = s.get("/runs").json();
    assert!(runs["runs"]
        .as_array()
        .unwrap()
        .iter()
        .any(|r| r["id"] == id));

    let art = s.get(&format!("/runs/{id}/artifacts/result.json"));
    assert_eq!(art.status, 200);
    let result = art.json();
    assert_eq!(result["name"], "accel_0_60");
    assert_eq!(result, v["result"]);
    let on_disk = std::fs::read(s.out.join(&id).join("result.json")).unwrap();
    assert_eq!(art.body, on_disk);
    let junit = s.get(&format!("/runs/{id}/artifacts/junit.xml"));
    assert!(junit.text().contains("<testsuite name=\"accel_0_60\""));
    // Every run of the server writes its report too (issue 9).
    let html = s.get(&format!("/runs/{id}/artifacts/report.html"));
    assert_eq!(html.status, 200);
    assert!(html.text().contains("<svg"));
    // The fault log too (empty: accel_0_60 has no CAN fault), as written on disk.
    let faults = s.get(&format!("/runs/{id}/artifacts/faults.log"));
    assert_eq!(faults.status, 200);
    assert_eq!(
        faults.body,
        std::fs::read(s.out.join(&id).join("faults.log")).unwrap()
    );
    assert_eq!(
        s.get(&format!("/runs/{id}/artifacts/..%2Fresult.json"))
            .status,
        404
    );
    assert_eq!(s.get("/runs/nope/artifacts/result.json").status, 404);

    let (code, err) = s.sigterm_and_wait();
    assert_eq!(code, Some(0), "{err}");
}

#[test]
fn bad_input_gets_4xx_with_a_message_never_a_crash() {
    let s = Server::start("bad", None);
    // Unknown key in an inline scenario: the CLI's file:line:column message.
    let toml = "name = \"inline\"\nbogus_key = 1\n\n[drive]\ncycle = \"nedc\"\n";
    let r = s.post_json("/runs", &serde_json::json!({ "toml": toml }));
    assert_eq!(r.status, 400, "{}", r.text());
    let msg = r.json()["error"].as_str().unwrap().to_string();
    assert!(msg.contains("request.toml:2:1:"), "{msg}");
    assert!(msg.contains("bogus_key"), "{msg}");

    // An inline scenario naming a file outside the library.
    let toml = "name = \"x\"\nvehicle = \"../../../../etc/passwd\"\n[drive]\ncycle = \"nedc\"\n";
    let r = s.post_json("/runs", &serde_json::json!({ "toml": toml }));
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(r.text().contains("request.toml:2:11:"), "{}", r.text());
    assert!(!r.text().contains("root:"), "{}", r.text());

    // Path traversal on the library: refused, never the file.
    for path in [
        "/scenarios/..%2F..%2Fetc%2Fpasswd",
        "/scenarios/../../etc/passwd",
        "/scenarios/%2e%2e",
        "/scenarios/..",
    ] {
        let r = s.get(path);
        assert!(matches!(r.status, 400 | 404), "{path}: {}", r.status);
        assert!(!r.text().contains("root:"), "{path}: {}", r.text());
    }
    let r = s.post_json("/runs", &serde_json::json!({ "scenario": "../top_speed" }));
    assert_eq!(r.status, 400, "{}", r.text());

    // Malformed JSON, wrong shapes.
    for body in [
        &b"{not json"[..],
        b"",
        b"[1,2]",
        b"{\"scenario\": 5}",
        b"{\"x\": 1}",
    ] {
        let r = s.request("POST", "/runs", Some(body)).unwrap();
        assert_eq!(
            r.status,
            400,
            "{}: {}",
            String::from_utf8_lossy(body),
            r.text()
        );
        assert!(r.json()["error"].is_string());
    }
    let r = s.post_json(
        "/runs",
        &serde_json::json!({ "scenario": "top_speed", "toml": "x" }),
    );
    assert_eq!(r.status, 400);
    let r = s.post_json("/runs", &serde_json::json!({ "toml": "name = [" }));
    assert_eq!(r.status, 400);
    assert!(r.json()["error"]
        .as_str()
        .unwrap()
        .contains("request.toml:1:"));

    // A scenario the runner refuses: the same refusal as `bench run`, with its position (a
    // real-time run with an external device, on a server without a port for it).
    let toml = "name = \"rt\"\nclock = \"realtime\"\n[devices]\nhcu = \"external\"\n\
                [drive]\ncycle = \"nedc\"\n";
    let r = s.post_json("/runs", &serde_json::json!({ "toml": toml }));
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(r.text().contains("request.toml:3:"), "{}", r.text());
    assert!(r.text().contains("no bench port"), "{}", r.text());
    let r = s.post_json("/runs", &serde_json::json!({ "scenario": "nosuch" }));
    assert_eq!(r.status, 404);

    // Oversize body.
    let big = vec![b' '; 1024 * 1024];
    let r = s.request("POST", "/runs", Some(&big)).unwrap();
    assert_eq!(r.status, 413, "{}", r.text());

    // Still alive and well after all that.
    assert_eq!(s.get("/health").status, 200);
    assert_eq!(s.get("/no/such/endpoint").status, 404);
    let (code, err) = s.sigterm_and_wait();
    assert_eq!(code, Some(0), "{err}");
}

#[test]
fn delete_stops_a_run_and_writes_its_files() {
    let s = Server::start("stop", None);
    // A long crawl (10 h simulated, minutes of CPU) that DELETE cuts short.
    let toml = "name = \"long_crawl\"\n[output]\ntelemetry_period_ms = 10000\n[drive]\n\
                [[drive.segment]]\nkind = \"hold\"\nspeed_kmh = 10.0\nduration_s = 36000.0\n";
    let r = s.post_json("/runs", &serde_json::json!({ "toml": toml }));
    assert_eq!(r.status, 201, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();
    std::thread::sleep(Duration::from_millis(300));
    let d = s.request("DELETE", &format!("/runs/{id}"), None).unwrap();
    assert_eq!(d.status, 202, "{}", d.text());
    let v = wait_until_ended(&s, &id);
    assert_eq!(v["state"], "stopped", "{v}");
    assert_eq!(v["result"]["summary"]["end_reason"], "stopped");
    assert!(v["result"]["summary"]["end_t_s"].as_f64().unwrap() < 36000.0);
    let csv = s.get(&format!("/runs/{id}/artifacts/telemetry.csv"));
    assert_eq!(csv.status, 200);
    assert!(csv.text().lines().count() > 1);
    assert_eq!(s.request("DELETE", "/runs/nope", None).unwrap().status, 404);
}

#[test]
fn token_is_required_when_set_and_off_loopback() {
    // Non-loopback without a token: refused at start.
    let o = Command::new(tests::bench_binary())
        .args(["serve", "--bind", "0.0.0.0:0", "--scenarios"])
        .arg(library())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--token"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    let s = Server::start("token", Some("s3cret"));
    let r = raw_request(s.port, "GET", "/health", "", None).unwrap();
    assert_eq!(r.status, 401);
    assert!(r
        .headers
        .to_ascii_lowercase()
        .contains("www-authenticate: bearer"));
    let r = raw_request(
        s.port,
        "GET",
        "/scenarios",
        "Authorization: Bearer wrong\r\n",
        None,
    )
    .unwrap();
    assert_eq!(r.status, 401);
    let r = raw_request(
        s.port,
        "POST",
        "/runs",
        "",
        Some(br#"{"scenario":"accel_0_60"}"#),
    )
    .unwrap();
    assert_eq!(r.status, 401);
    assert_eq!(s.get("/scenarios").status, 200);
    let (code, err) = s.sigterm_and_wait();
    assert_eq!(code, Some(0), "{err}");
}
