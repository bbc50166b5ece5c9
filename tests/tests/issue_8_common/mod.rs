//! What the issue 8 live tests share: a `bench serve` child on a free loopback port and plain
//! HTTP/1.1 requests over TCP.

#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;

pub fn library() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/library")
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub struct Server {
    pub child: Child,
    pub port: u16,
    pub out: PathBuf,
}

impl Server {
    pub fn start(tag: &str, extra: &[&str]) -> Server {
        let port = free_port();
        let out = std::env::temp_dir().join(format!("issue8_{tag}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let mut s = Server {
            child: Command::new(tests::bench_binary())
                .args([
                    "serve",
                    "--bind",
                    &format!("127.0.0.1:{port}"),
                    "--scenarios",
                ])
                .arg(library())
                .arg("--out")
                .arg(&out)
                .args(extra)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("start bench serve"),
            port,
            out,
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(Some(status)) = s.child.try_wait() {
                panic!("bench serve exited early: {status}");
            }
            if s.request("GET", "/health", None)
                // With `--token`, a 401 also says it is up.
                .is_ok_and(|r| r.status == 200 || r.status == 401)
            {
                return s;
            }
            assert!(Instant::now() < deadline, "no /health within 20 s");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn base(&self) -> String {
        format!("127.0.0.1:{}", self.port)
    }

    pub fn request(&self, method: &str, path: &str, body: Option<&[u8]>) -> std::io::Result<Reply> {
        raw_request(self.port, method, path, "", body)
    }

    pub fn get(&self, path: &str) -> Reply {
        self.request("GET", path, None).expect("request")
    }

    pub fn send_json(&self, method: &str, path: &str, body: &serde_json::Value) -> Reply {
        self.request(method, path, Some(body.to_string().as_bytes()))
            .expect("request")
    }

    /// Starts a run of inline `toml`; returns its id.
    pub fn start_inline(&self, toml: &str) -> String {
        let r = self.send_json("POST", "/runs", &serde_json::json!({ "toml": toml }));
        assert_eq!(r.status, 201, "{}", r.text());
        r.json()["id"].as_str().unwrap().to_string()
    }

    /// `DELETE /runs/{id}`: asks the run to stop (202).
    pub fn stop_run(&self, id: &str) {
        let r = self
            .request("DELETE", &format!("/runs/{id}"), None)
            .expect("DELETE /runs/{id}");
        assert_eq!(r.status, 202, "DELETE /runs/{id}: {}", r.text());
    }

    pub fn wait_until_ended(&self, id: &str) -> serde_json::Value {
        let deadline = Instant::now() + Duration::from_secs(180);
        loop {
            let v = self.get(&format!("/runs/{id}")).json();
            if !matches!(v["state"].as_str(), Some("queued" | "running")) {
                return v;
            }
            assert!(Instant::now() < deadline, "run {id} not ended: {v}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    pub fn wait_running(&self, id: &str) {
        let deadline = Instant::now() + Duration::from_secs(60);
        while self.get(&format!("/runs/{id}")).json()["state"] != "running" {
            assert!(Instant::now() < deadline, "run {id} never ran");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub struct Reply {
    pub status: u16,
    pub headers: String,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }
}

/// One HTTP/1.1 request on its own connection (`Connection: close`); reads the whole reply.
pub fn raw_request(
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
        let _ = s.write_all(b);
    }
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)?;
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

/// A 10 km/h crawl of `hours` simulated hours (minutes of CPU: long enough to act on it live).
pub fn crawl_toml(name: &str, duration_s: f64) -> String {
    format!(
        "name = \"{name}\"\n[output]\ntelemetry_period_ms = 10000\n[drive]\n\
         [[drive.segment]]\nkind = \"hold\"\nspeed_kmh = 10.0\nduration_s = {duration_s:.1}\n"
    )
}

/// Reads text messages until the server closes; returns them parsed.
pub async fn read_all(url: &str) -> Vec<Value> {
    let (mut ws, resp) = tokio_tungstenite::connect_async(url)
        .await
        .unwrap_or_else(|e| panic!("{url}: {e}"));
    assert_eq!(resp.status(), 101);
    let mut out = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(180);
    loop {
        let m = tokio::time::timeout_at(deadline, ws.next())
            .await
            .expect("the stream ends with the run");
        match m {
            Some(Ok(Message::Text(t))) => out.push(serde_json::from_str(&t).unwrap()),
            Some(Ok(Message::Close(frame))) => {
                let frame = frame.expect("a close frame with a reason");
                assert_eq!(frame.reason.as_str(), "run ended");
                let _ = ws.close(None).await;
                break;
            }
            Some(Ok(_)) => {}
            Some(Err(e)) => panic!("{url}: {e}"),
            None => panic!("{url}: closed without a close frame"),
        }
    }
    out
}

/// A runtime for the WebSocket clients.
pub fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}
