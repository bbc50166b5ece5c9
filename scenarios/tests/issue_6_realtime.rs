//! Issue 6: the real-time runner. Short runs (about 2 s of wall time each); nothing about wall
//! time is asserted, only what is logically forced: every tick that ran reported its timing
//! before its samples, the overruns in the result are the executive's, a stop request ends the
//! run with its files, a silent external device is reported missing and the check on
//! `external_silent_ms` judges it, lockstep with an external device is refused with the reason,
//! a port fault that silences the device makes it missing, and frames with its identifier that
//! are not its DBC message do not make it present.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use io_adapters::bus::gateway::Gateway;
use io_adapters::{CanFrame, TimestampedFrame, Transport, TransportError};
use scenarios::can_runner::TestSwitches;
use scenarios::checks::Sample;
use scenarios::realtime_runner::{run_realtime, RealtimeOptions};
use scenarios::runner::{refusals_for, RunClock};
use scenarios::scenario::{parse, Scenario};
use scenarios::tap::{RunEvent, RunTap, TickTiming};

fn scenario(extra: &str, seconds: f64) -> Scenario {
    let text = format!(
        "name = \"rt\"\n{extra}\n[end]\ntime_s = {seconds}\n\n\
         [[drive.segment]]\nkind = \"hold\"\nspeed_kmh = 20.0\nduration_s = 60.0\n\n\
         [[check]]\nname = \"overruns\"\nkind = \"no_overruns\"\nmax = 1000000\n\n\
         [[check]]\nname = \"present\"\nkind = \"signal_range\"\nsignal = \"external_silent_ms\"\n\
         max = 500.0\n"
    );
    parse("rt.toml", &text, Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

#[derive(Default)]
struct Recorder {
    timings: Vec<(u64, TickTiming)>,
    ticks: Vec<u64>,
    /// A tick whose timing was not reported just before it.
    out_of_order: Option<u64>,
    events: Vec<RunEvent>,
    stop_after_ticks: Option<u64>,
}

impl RunTap for Recorder {
    fn tick_timing(&mut self, k: u64, t: TickTiming) {
        self.timings.push((k, t));
    }
    fn tick(&mut self, k: u64, _s: &Sample) {
        if self.timings.last().map(|(j, _)| *j) != Some(k) && self.out_of_order.is_none() {
            self.out_of_order = Some(k);
        }
        self.ticks.push(k);
    }
    fn event(&mut self, _t: f64, e: RunEvent) {
        self.events.push(e);
    }
    fn stop_requested(&mut self) -> bool {
        self.stop_after_ticks
            .is_some_and(|n| self.ticks.len() as u64 >= n)
    }
}

#[test]
fn a_real_time_run_reports_each_ticks_timing_and_the_executives_overruns() {
    let s = scenario("clock = \"realtime\"", 1.5);
    assert!(refusals_for(&s, RunClock::Realtime { ports: 0 }, &[]).is_empty());
    let mut tap = Recorder {
        timings: Vec::with_capacity(4000),
        ticks: Vec::with_capacity(4000),
        ..Recorder::default()
    };
    let out = run_realtime(
        &s,
        TestSwitches::default(),
        RealtimeOptions::default(),
        &mut tap,
    )
    .unwrap();
    let r = &out.result;
    assert_eq!(r.summary.end_reason, "time");
    assert_eq!(r.summary.ticks, 1500);
    assert_eq!(r.loop_kind, "can");
    assert_eq!(serde_json::to_value(r).unwrap()["clock"], "realtime");
    let rt = r.realtime.as_ref().expect("a real-time result has timing");
    assert_eq!(rt.overruns, r.summary.overruns);
    assert_eq!(rt.wake_latency.count, rt.exec.count);
    // Every tick reported its timing right before its samples, in order.
    assert_eq!(tap.out_of_order, None);
    assert_eq!(tap.ticks.len(), 1500);
    assert_eq!(tap.timings.len(), 1500);
    assert!(tap.timings.iter().all(|(_, t)| t.exec_ns > 0));
    let last = tap.timings.last().unwrap().1;
    assert!(last.overruns <= rt.overruns);
    assert_eq!(tap.events.first(), Some(&RunEvent::Start));
    assert_eq!(tap.events.last(), Some(&RunEvent::Stop { reason: "time" }));
    // No external device: nothing silent, the check passes.
    assert!(rt.external.is_empty() && rt.external_ok && rt.gateway.is_none());
    assert!(r.checks.iter().find(|c| c.name == "present").unwrap().pass);
    assert!(out.telemetry_csv.lines().count() > 10);
    assert!(!out.can_log.is_empty());
}

#[test]
fn a_stop_request_ends_the_run_with_its_results() {
    let s = scenario("clock = \"realtime\"", 60.0);
    // From the tap (asked every simulated second)...
    let mut tap = Recorder {
        stop_after_ticks: Some(500),
        ..Recorder::default()
    };
    let out = run_realtime(
        &s,
        TestSwitches::default(),
        RealtimeOptions::default(),
        &mut tap,
    )
    .unwrap();
    assert_eq!(out.result.summary.end_reason, "stopped");
    assert_eq!(out.result.summary.ticks, 1000);
    // ...and from outside (a signal handler's flag), looked at every tick.
    let opts = RealtimeOptions::default();
    let stop = opts.stop.clone();
    let t = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(700));
        stop.request_stop();
    });
    let out = run_realtime(
        &s,
        TestSwitches::default(),
        opts,
        &mut scenarios::tap::NoTap,
    )
    .unwrap();
    t.join().unwrap();
    assert_eq!(out.result.summary.end_reason, "stopped");
    assert!(out.result.summary.ticks > 0 && out.result.summary.ticks < 60_000);
}

/// A port on which nothing ever arrives; it counts what the bench sends.
struct SilentPort(Arc<AtomicBool>);

impl Transport for SilentPort {
    fn send(&mut self, _f: &CanFrame) -> Result<(), TransportError> {
        self.0.store(true, Ordering::Relaxed);
        Ok(())
    }
    fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError> {
        Ok(None)
    }
}

#[test]
fn a_silent_external_device_is_reported_missing_and_its_check_fails() {
    let s = scenario("clock = \"realtime\"\n[devices]\nhcu = \"external\"", 1.5);
    // Lockstep refuses it and says why; real time without a port too.
    let lock = refusals_for(&s, RunClock::Lockstep, &[]);
    assert!(
        lock.iter()
            .any(|e| e.message.contains("need the real-time clock")),
        "{lock:?}"
    );
    let no_port = refusals_for(&s, RunClock::Realtime { ports: 0 }, &[]);
    assert!(no_port[0].message.contains("no bench port"), "{no_port:?}");
    assert!(refusals_for(&s, RunClock::Realtime { ports: 1 }, &[]).is_empty());

    let sent = Arc::new(AtomicBool::new(false));
    let opts = RealtimeOptions {
        ports: vec![Gateway::port(
            "silent",
            Box::new(SilentPort(Arc::clone(&sent))),
        )],
        ..RealtimeOptions::default()
    };
    let out = run_realtime(
        &s,
        TestSwitches::default(),
        opts,
        &mut scenarios::tap::NoTap,
    )
    .unwrap();
    let rt = out.result.realtime.as_ref().unwrap();
    assert_eq!(rt.external.len(), 1);
    let hcu = &rt.external[0];
    assert_eq!(hcu.device, "hcu");
    assert_eq!(hcu.frames, 0);
    assert_eq!(hcu.first_frame_s, None);
    // Missing from 0.5 s (no frame since the start) to the end.
    assert_eq!(hcu.missing.len(), 1, "{hcu:?}");
    assert!((hcu.missing[0].from_s - 0.5).abs() < 1e-9, "{hcu:?}");
    assert_eq!(hcu.missing[0].to_s, None);
    assert!(!rt.external_ok);
    let present = out
        .result
        .checks
        .iter()
        .find(|c| c.name == "present")
        .unwrap();
    assert!(!present.pass, "{present:?}");
    assert!(present.measured >= 1400.0, "{present:?}");
    // The emulated HCU was not stepped: no HCU_MotorCmd (0x110) on the bus.
    let log = String::from_utf8_lossy(&out.can_log);
    assert!(!log.contains(" 110#"), "the emulated HCU sent frames");
    assert!(log.contains(" 180#"), "the MCU still reports");
    // The bus's frames went out on the port.
    assert!(sent.load(Ordering::Relaxed));
    let gw = rt.gateway.as_ref().unwrap();
    assert!(
        gw.frames_to_ports > 100 && gw.frames_from_ports == 0,
        "{gw:?}"
    );
}

#[test]
fn a_replayed_log_goes_on_the_bus_at_its_recorded_times() {
    use io_adapters::candump::{CandumpReader, LogEntry};
    let log = "(1609779922.000000) can0 7F0#0102\n\
               (1609779922.250000) can0 7F1#03\n\
               (1609779922.500000) can0 7F0#0405\n";
    let entries: Vec<LogEntry> = CandumpReader::new(log.as_bytes())
        .collect::<Result<_, _>>()
        .unwrap();
    let s = scenario("", 1.0);
    let out = scenarios::can_runner::run_can_replay(
        &s,
        TestSwitches::default(),
        &entries,
        &|_| {},
        &mut scenarios::tap::NoTap,
    )
    .unwrap();
    let can_log = String::from_utf8_lossy(&out.can_log);
    let times: Vec<(f64, &str)> = can_log
        .lines()
        .filter_map(|l| {
            let frame = l.split_whitespace().nth(2)?;
            frame.starts_with("7F").then(|| {
                let t: f64 = l[1..l.find(')').unwrap()].parse().unwrap();
                (t, frame)
            })
        })
        .collect();
    assert_eq!(times.len(), 3, "{times:?}");
    let want = [(0.0, "7F0#0102"), (0.25, "7F1#03"), (0.5, "7F0#0405")];
    for ((t, f), (wt, wf)) in times.iter().zip(want) {
        assert_eq!(*f, wf);
        // Queued at the end of the tick it falls in; on the bus within that millisecond.
        assert!(
            *t >= wt && *t < wt + 0.002,
            "{f} at {t} s, recorded at {wt} s"
        );
    }
    // Without a replay the same scenario has none of them (and is what it was).
    let plain = scenarios::can_runner::run_can(
        &s,
        TestSwitches::default(),
        &|_| {},
        &mut scenarios::tap::NoTap,
    )
    .unwrap();
    assert!(!String::from_utf8_lossy(&plain.can_log).contains(" 7F"));
}

#[test]
fn real_time_and_lockstep_share_one_tick_the_same_run_gives_the_same_bytes() {
    // No external device: nothing from the wall clock reaches the model, so a real-time run
    // (whatever its overruns: skipped ticks are not simulated) must produce exactly the lockstep
    // run's telemetry and bus log.
    let s = scenario("", 1.5);
    let lock = scenarios::can_runner::run_can(
        &s,
        TestSwitches::default(),
        &|_| {},
        &mut scenarios::tap::NoTap,
    )
    .unwrap();
    let rt = run_realtime(
        &s,
        TestSwitches::default(),
        RealtimeOptions::default(),
        &mut scenarios::tap::NoTap,
    )
    .unwrap();
    assert_eq!(lock.telemetry_csv, rt.telemetry_csv);
    assert_eq!(lock.can_log, rt.can_log);
    assert_eq!(lock.result.summary.ticks, rt.result.summary.ticks);
    assert_eq!(lock.result.checks.len(), rt.result.checks.len());
}

/// A port that delivers `frames` in turn, one each time the gateway polls it (once a tick).
struct SendingPort {
    frames: Vec<CanFrame>,
    next: usize,
    gave: bool,
}

impl SendingPort {
    fn boxed(frames: Vec<CanFrame>) -> Box<dyn Transport> {
        Box::new(SendingPort {
            frames,
            next: 0,
            gave: false,
        })
    }
}

impl Transport for SendingPort {
    fn send(&mut self, _f: &CanFrame) -> Result<(), TransportError> {
        Ok(())
    }
    fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError> {
        // One frame per poll: Some, then None to end the gateway's loop for this tick.
        self.gave = !self.gave;
        if !self.gave {
            return Ok(None);
        }
        let frame = self.frames[self.next % self.frames.len()];
        self.next += 1;
        Ok(Some(TimestampedFrame { t_ns: 0, frame }))
    }
}

fn run_with_port(s: &Scenario, frames: Vec<CanFrame>) -> scenarios::runner::RunOutput {
    let opts = RealtimeOptions {
        ports: vec![Gateway::port("sending", SendingPort::boxed(frames))],
        ..RealtimeOptions::default()
    };
    run_realtime(s, TestSwitches::default(), opts, &mut scenarios::tap::NoTap).unwrap()
}

#[test]
fn a_silence_fault_on_the_port_makes_the_external_device_missing() {
    let s = scenario(
        "clock = \"realtime\"\n[devices]\nhcu = \"external\"\n\n[[fault]]\nkind = \"silence\"\n\
         port = \"port1\"\nfrom = 0.5\nto = 1.5\n",
        2.5,
    );
    // A well-formed HCU_MotorCmd (standard 0x110, 8 bytes) every tick.
    let out = run_with_port(&s, vec![CanFrame::standard(0x110, &[0; 8])]);
    let rt = out.result.realtime.as_ref().unwrap();
    let hcu = &rt.external[0];
    // The port's wire is silent for 1 s: missing 500 ms after its last frame, back at 1.5 s.
    assert_eq!(hcu.missing.len(), 1, "{hcu:?}");
    let gap = hcu.missing[0];
    assert!((gap.from_s - 1.0).abs() < 0.01, "{hcu:?}");
    assert!(gap.to_s.is_some_and(|t| (t - 1.5).abs() < 0.01), "{hcu:?}");
    assert!(!rt.external_ok);
    let present = out
        .result
        .checks
        .iter()
        .find(|c| c.name == "present")
        .unwrap();
    assert!(!present.pass && present.measured >= 990.0, "{present:?}");
    // What the fault did is in faults.log; the frames after the window count again.
    assert!(out.fault_log.contains("kind=silence action=dropped"));
    assert!(hcu.frames > 500, "{hcu:?}");
}

#[test]
fn frames_with_the_devices_identifier_that_are_not_its_message_do_not_make_it_present() {
    let s = scenario("clock = \"realtime\"\n[devices]\nhcu = \"external\"", 1.5);
    // 0x110 is HCU_MotorCmd, a standard data frame of 8 bytes: an extended 0x00000110, a remote
    // frame 0x110 and a 2-byte 0x110 are not it.
    let extended = CanFrame::data_frame(0x110, true, 0, &[0; 8]);
    let mut remote = CanFrame::standard(0x110, &[]);
    remote.rtr = true;
    remote.len = 8;
    let short = CanFrame::standard(0x110, &[1, 2]);
    let out = run_with_port(&s, vec![extended, remote, short]);
    let rt = out.result.realtime.as_ref().unwrap();
    let hcu = &rt.external[0];
    assert_eq!(hcu.frames, 0, "{hcu:?}");
    assert_eq!(hcu.first_frame_s, None, "{hcu:?}");
    assert!(hcu.frames_not_counted > 100, "{hcu:?}");
    assert_eq!(
        hcu.first_not_counted.as_deref(),
        Some("00000110#"),
        "{hcu:?}"
    );
    assert_eq!(hcu.missing.len(), 1, "{hcu:?}");
    assert!((hcu.missing[0].from_s - 0.5).abs() < 1e-9, "{hcu:?}");
    assert!(!rt.external_ok);
    let present = out
        .result
        .checks
        .iter()
        .find(|c| c.name == "present")
        .unwrap();
    assert!(!present.pass, "{present:?}");
    // The gateway still carried them: the bus is the wire, whatever is on it.
    let log = String::from_utf8_lossy(&out.can_log);
    assert!(log.contains(" 00000110#") && log.contains(" 110#R8") && log.contains(" 110#0102"));
}
