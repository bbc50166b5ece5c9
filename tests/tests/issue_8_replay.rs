//! Guards `POST /runs`'s `replay` (issue 8 with issue 6's replay): a candump log sent with the
//! request is replayed onto the run's bus, and a log that does not parse is refused.

mod issue_8_common;

use issue_8_common::Server;
use serde_json::json;

/// `POST /runs` with `replay` (a candump log's text) puts the log's frames on the run's bus at
/// their recorded times, as `bench run --replay` does; a log that does not parse is a 400 naming
/// its line, a log without a classic frame is a 400 too, and nothing runs.
#[test]
fn a_replay_in_the_request_goes_onto_the_runs_bus() {
    let s = Server::start("replay", &[]);
    let toml = "name = \"replayed\"\n[[drive.segment]]\nkind = \"idle\"\nduration_s = 1.0\n";
    let log = "(1609779922.000000) can0 7F0#0102\n\
               (1609779922.250000) can0 7F1#03\n\
               (1609779922.500000) can0 7F0#0405\n";
    let r = s.send_json("POST", "/runs", &json!({ "toml": toml, "replay": log }));
    assert_eq!(r.status, 201, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();
    let v = s.wait_until_ended(&id);
    assert_eq!(v["state"], "finished", "{v}");
    let can_log = s.get(&format!("/runs/{id}/artifacts/can.log")).text();
    let replayed: Vec<&str> = can_log
        .lines()
        .filter_map(|l| l.split_whitespace().nth(2))
        .filter(|f| f.starts_with("7F"))
        .collect();
    assert_eq!(replayed, ["7F0#0102", "7F1#03", "7F0#0405"], "{can_log}");

    // A replay puts the run on the CAN loop; the same run without one is on the direct loop,
    // with no bus and none of the frames.
    assert_eq!(v["result"]["loop"], "can", "{v}");
    let plain = s.start_inline(toml);
    let p = s.wait_until_ended(&plain);
    assert_eq!(p["result"]["loop"], "direct", "{p}");
    let r = s.get(&format!("/runs/{plain}/artifacts/can.log"));
    assert!(r.status == 404 || !r.text().contains(" 7F"), "{}", r.text());

    let runs_before = s.get("/runs").json()["runs"].as_array().unwrap().len();
    let bad = "(1609779922.000000) can0 7F0#0102\nnot a candump line\n";
    let r = s.send_json("POST", "/runs", &json!({ "toml": toml, "replay": bad }));
    assert_eq!(r.status, 400, "{}", r.text());
    let msg = r.json()["error"].as_str().unwrap().to_string();
    assert!(msg.contains("replay: line 2"), "{msg}");
    // A log without a classic frame would run as if no replay had been asked for.
    for empty in ["", "(1609779922.000000) can0 123##1DEADBEEF\n"] {
        let r = s.send_json("POST", "/runs", &json!({ "toml": toml, "replay": empty }));
        assert_eq!(r.status, 400, "{}", r.text());
        let msg = r.json()["error"].as_str().unwrap().to_string();
        assert!(msg.contains("replay: no frame to replay"), "{msg}");
    }
    assert_eq!(
        s.get("/runs").json()["runs"].as_array().unwrap().len(),
        runs_before,
        "a refused request runs nothing"
    );
}
