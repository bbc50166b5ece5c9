//! Guards issue 8 (the WebSocket streams), from a Rust WebSocket client (tokio-tungstenite):
//! `/runs/{id}/telemetry` gives decimated samples of the chosen signals at the asked rate (at
//! most 50 per simulated second) and ends with the run; `/runs/{id}/events` gives the start, the
//! fault windows, the stop and the check verdicts, and an ended run replays them and closes;
//! bad queries are refused before the upgrade.

mod issue_8_common;

use issue_8_common::{crawl_toml, raw_request, read_all, rt, Server};
use serde_json::Value;
use tokio_tungstenite::tungstenite;

fn http_status(url: &str) -> u16 {
    let rt = rt();
    rt.block_on(async {
        match tokio_tungstenite::connect_async(url).await {
            Err(tungstenite::Error::Http(r)) => {
                let body = String::from_utf8_lossy(r.body().as_deref().unwrap_or_default());
                assert!(body.contains("\"error\""), "{body}");
                r.status().as_u16()
            }
            Err(e) => panic!("{url}: {e}"),
            Ok(_) => 101,
        }
    })
}

/// The rows of every `samples` message, as (t_s, values...).
fn rows(msgs: &[Value]) -> Vec<Vec<f64>> {
    let mut out = Vec::new();
    for m in msgs.iter().filter(|m| m["type"] == "samples") {
        let cols = m["columns"].as_array().unwrap();
        let n = cols[0].as_array().unwrap().len();
        for i in 0..n {
            out.push(
                cols.iter()
                    .map(|c| c[i].as_f64().unwrap_or(f64::NAN))
                    .collect(),
            );
        }
    }
    out
}

#[test]
fn telemetry_is_decimated_to_the_asked_rate_and_ends_with_the_run() {
    let s = Server::start("telemetry", &[]);
    let id = s.start_inline(&crawl_toml("crawl_60", 60.0));
    let base = format!("ws://{}/runs/{id}/telemetry", s.base());
    let rt = rt();
    // Joined right after the start (or later: a run keeps its samples for late streams).
    let msgs = rt.block_on(read_all(&format!(
        "{base}?signals=vehicle_speed_kmh,battery_soc&hz=10"
    )));
    let header = &msgs[0];
    assert_eq!(header["type"], "header");
    let names: Vec<&str> = header["signals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["t_s", "vehicle_speed_kmh", "battery_soc"]);
    let end = msgs.last().unwrap();
    assert_eq!(end["type"], "end", "{end}");
    assert_eq!(end["state"], "finished");
    assert_eq!(end["missed"], 0);
    let r = rows(&msgs);
    // 60 s at 10 Hz.
    assert!((595..=601).contains(&r.len()), "{} rows", r.len());
    for w in r.windows(2) {
        let dt = w[1][0] - w[0][0];
        assert!(dt > 0.099 && dt < 0.101, "dt {dt} at {}", w[0][0]);
    }
    let last = r.last().unwrap();
    assert!(last[0] > 59.0, "{last:?}");
    assert!((last[1] - 10.0).abs() < 1.0, "speed {}", last[1]);
    assert!(last[2] > 0.0 && last[2] < 1.0, "soc {}", last[2]);

    // The same run, ended: the default 50 Hz of every signal, replayed, then closed.
    assert_eq!(s.wait_until_ended(&id)["state"], "finished");
    let msgs = rt.block_on(read_all(&base));
    let n_signals = msgs[0]["signals"].as_array().unwrap().len();
    assert!(n_signals > 30, "{n_signals} signals");
    let r = rows(&msgs);
    assert!(
        (2990..=3001).contains(&r.len()),
        "{} rows at 50 Hz",
        r.len()
    );
    assert!(r.iter().all(|row| row.len() == n_signals));
    for w in r.windows(2) {
        let dt = w[1][0] - w[0][0];
        assert!(dt > 0.0199 && dt < 0.0201, "dt {dt}");
    }

    // Refused before the upgrade, with a JSON error.
    assert_eq!(
        http_status(&format!("{base}?signals=vehicle_sped_kmh")),
        400
    );
    assert_eq!(http_status(&format!("{base}?hz=51")), 400);
    assert_eq!(http_status(&format!("{base}?hz=0")), 400);
    assert_eq!(http_status(&format!("{base}?hz=fast")), 400);
    assert_eq!(
        http_status(&format!("ws://{}/runs/nope/telemetry", s.base())),
        404
    );
    // Not a WebSocket request at all.
    let r = raw_request(s.port, "GET", &format!("/runs/{id}/telemetry"), "", None).unwrap();
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(r.json()["error"].as_str().unwrap().contains("WebSocket"));
    let r = raw_request(
        s.port,
        "GET",
        &format!("/runs/{id}/telemetry?signals=x"),
        "",
        None,
    )
    .unwrap();
    assert!(r.text().contains("did you mean"), "{}", r.text());
}

#[test]
fn events_stream_faults_stop_and_checks_and_replays_when_ended() {
    let s = Server::start("events", &[]);
    let toml = "name = \"bms_gap\"\n[output]\ntelemetry_period_ms = 1000\n[drive]\n\
                [[drive.segment]]\nkind = \"hold\"\nspeed_kmh = 10.0\nduration_s = 12.0\n\
                [[fault]]\nkind = \"drop\"\nnode = \"BMS\"\nfrom = 4.0\nto = 6.0\n\
                [[check]]\nname = \"bms_gone\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\n\
                from = 4.2\nto = 5.8\nmax_hz = 0.0\n\
                [[check]]\nname = \"impossible_speed\"\nkind = \"signal_range\"\n\
                signal = \"vehicle_speed_kmh\"\nmax = 5.0\n";
    let id = s.start_inline(toml);
    let url = format!("ws://{}/runs/{id}/events", s.base());
    let rt = rt();
    let live = rt.block_on(read_all(&url));
    let kinds: Vec<&str> = live.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(
        kinds,
        [
            "start",
            "check_violation",
            "fault_open",
            "fault_close",
            "stop",
            "check",
            "check",
            "end"
        ],
        "{live:?}"
    );
    // The speed check is announced while the run goes, when the minibus passes 5 km/h on its
    // way to 10 km/h (before the fault at 4 s).
    assert_eq!(live[1]["name"], "impossible_speed", "{}", live[1]);
    assert_eq!(live[1]["check"], 1, "{}", live[1]);
    let violated_at_s = live[1]["t_s"].as_f64().unwrap();
    assert!(violated_at_s > 0.0 && violated_at_s < 4.0, "{}", live[1]);
    assert!(
        (live[2]["t_s"].as_f64().unwrap() - 4.0).abs() < 1e-9,
        "{}",
        live[2]
    );
    assert_eq!(live[2]["fault_kind"], "drop");
    assert_eq!(live[2]["fault"], 0);
    assert!((live[3]["t_s"].as_f64().unwrap() - 6.0).abs() < 1e-9);
    assert_eq!(live[4]["reason"], "time");
    let gone = live.iter().find(|e| e["name"] == "bms_gone").unwrap();
    assert_eq!(gone["pass"], true, "{gone}");
    let speed = live
        .iter()
        .find(|e| e["name"] == "impossible_speed" && e["kind"] == "check")
        .unwrap();
    assert_eq!(speed["pass"], false, "a check that must fail: {speed}");
    assert_eq!(live[7]["state"], "finished");

    // Ended: the same events again, then the close.
    let replay = rt.block_on(read_all(&url));
    assert_eq!(replay, live);
    assert_eq!(
        http_status(&format!("ws://{}/runs/nope/events", s.base())),
        404
    );
}

#[test]
fn a_stopped_run_ends_its_streams_and_overrides_show_as_events() {
    let s = Server::start("stopstream", &[]);
    let id = s.start_inline(&crawl_toml("crawl_long", 36000.0));
    s.wait_running(&id);
    let r = s.send_json(
        "PUT",
        &format!("/signals/grade_pct?run={id}"),
        &serde_json::json!({ "value": 3.0 }),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let rt = rt();
    let ev_url = format!("ws://{}/runs/{id}/events", s.base());
    let tel_url = format!(
        "ws://{}/runs/{id}/telemetry?signals=grade_pct&hz=1",
        s.base()
    );
    let (events, telemetry) = rt.block_on(async {
        let ev = tokio::spawn(async move { read_all(&ev_url).await });
        let tel = tokio::spawn(async move { read_all(&tel_url).await });
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
        (ev, tel)
    });
    s.stop_run(&id);
    let (events, telemetry) =
        rt.block_on(async { (events.await.unwrap(), telemetry.await.unwrap()) });
    let ov = events
        .iter()
        .find(|e| e["kind"] == "override")
        .expect("override event");
    assert_eq!(ov["signal"], "grade_pct");
    assert_eq!(ov["value"], 3.0);
    let stop = events.iter().find(|e| e["kind"] == "stop").unwrap();
    assert_eq!(stop["reason"], "stopped");
    assert_eq!(events.last().unwrap()["state"], "stopped");
    assert_eq!(telemetry.last().unwrap()["state"], "stopped");
    let r = rows(&telemetry);
    assert!(!r.is_empty());
    // The grade written before the streams joined is in the samples after it.
    assert_eq!(r.last().unwrap()[1], 3.0);
}

#[test]
fn with_a_token_the_streams_take_it_in_the_query_and_nothing_else_does() {
    let s = Server::start("wstoken", &["--token", "s3cret"]);
    let auth = "Authorization: Bearer s3cret\r\n";
    let toml = crawl_toml("crawl_token", 5.0);
    let body = serde_json::json!({ "toml": toml }).to_string();
    let r = raw_request(s.port, "POST", "/runs", auth, Some(body.as_bytes())).unwrap();
    assert_eq!(r.status, 201, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();
    let base = format!("ws://{}/runs/{id}", s.base());
    assert_eq!(http_status(&format!("{base}/events")), 401);
    assert_eq!(
        http_status(&format!("{base}/events?access_token=wrong")),
        401
    );
    let rt = rt();
    let events = rt.block_on(read_all(&format!("{base}/events?access_token=s3cret")));
    assert_eq!(events.last().unwrap()["kind"], "end");
    let tel = rt.block_on(read_all(&format!(
        "{base}/telemetry?hz=1&signals=gear&access_token=s3cret"
    )));
    assert_eq!(tel.last().unwrap()["type"], "end");
    // The page and its files are public (no data in them); the API is not.
    for (path, status) in [("/", 200), ("/static/app.js", 200), ("/openapi.json", 401)] {
        let r = raw_request(s.port, "GET", path, "", None).unwrap();
        assert_eq!(r.status, status, "{path}");
    }
    // Only the two streams take it from the query.
    for path in [
        format!("/runs/{id}?access_token=s3cret"),
        "/signals?access_token=s3cret".to_string(),
        format!("/runs/{id}/artifacts/result.json?access_token=s3cret"),
    ] {
        let r = raw_request(s.port, "GET", &path, "", None).unwrap();
        assert_eq!(r.status, 401, "{path}");
    }
}
