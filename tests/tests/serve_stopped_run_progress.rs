//! `bench serve`: a stopped run's `progress` is the share of its time bound that ran, and
//! `DELETE /runs/{id}` of a run that already ended is 409 (nothing to stop). Until stop 22 a run
//! stopped at 3 of 40 s showed progress 1, and a second DELETE answered 202 as if accepted.

mod issue_8_common;

use std::time::Duration;

use issue_8_common::Server;

#[test]
fn a_stopped_run_shows_what_ran_and_an_ended_run_cannot_be_stopped_again() {
    let s = Server::start("stopped_progress", &[]);
    // 10 h simulated (minutes of CPU): DELETE cuts it short.
    let long = "name = \"long_crawl\"\n[output]\ntelemetry_period_ms = 10000\n[drive]\n\
                [[drive.segment]]\nkind = \"hold\"\nspeed_kmh = 10.0\nduration_s = 36000.0\n";
    let id = s.start_inline(long);
    s.wait_running(&id);
    std::thread::sleep(Duration::from_millis(300));
    s.stop_run(&id);
    let v = s.wait_until_ended(&id);
    assert_eq!(v["state"], "stopped", "{v}");
    let end_t_s = v["result"]["summary"]["end_t_s"].as_f64().unwrap();
    let progress = v["progress"].as_f64().unwrap();
    assert!(end_t_s < 36_000.0, "{v}");
    assert!(
        (progress - end_t_s / 36_000.0).abs() < 1e-9,
        "progress {progress} for {end_t_s} of 36000 s"
    );
    assert!(progress < 1.0, "{v}");

    let again = s.request("DELETE", &format!("/runs/{id}"), None).unwrap();
    assert_eq!(again.status, 409, "{}", again.text());
    assert!(
        again.json()["error"]
            .as_str()
            .unwrap()
            .contains("already ended (stopped)"),
        "{}",
        again.text()
    );

    // A run that ran to its end: progress 1, and DELETE has nothing to stop either.
    let short = "name = \"short\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 2.0\n";
    let id = s.start_inline(short);
    let v = s.wait_until_ended(&id);
    assert_eq!(v["state"], "finished", "{v}");
    assert_eq!(v["progress"], 1.0, "{v}");
    let r = s.request("DELETE", &format!("/runs/{id}"), None).unwrap();
    assert_eq!(r.status, 409, "{}", r.text());
    assert!(
        r.text().contains("already ended (finished)"),
        "{}",
        r.text()
    );
    assert_eq!(s.request("DELETE", "/runs/nope", None).unwrap().status, 404);
}
