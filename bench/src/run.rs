//! `bench run FILE...|DIR`: load every scenario (any error: print all, exit 2, run nothing), run
//! the lockstep ones in parallel over the cores with a progress bar on stderr and the real-time
//! ones (`clock = "realtime"` or `--realtime`) one after another with a live status line, write
//! the result files and report.html, print the summary table (or `--json`), exit 0 / 1 / 2.
//!
//! Real-time runs may join real controllers: `--external hcu` (several allowed) with the port
//! they are on (`--socketcand ADDR:PORT` serves the bench's bus, `--port URI` joins a SocketCAN
//! interface or a remote socketcand); see docs/hil.md. SIGINT/SIGTERM end a real-time run
//! cleanly: its files are written from what ran.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::Context;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use scenarios::report::{self, ScenarioResult};
use scenarios::runner::{self, RunOutput};
use scenarios::scenario::{self, Scenario, ScenarioErrors};

use crate::rt_args::{HilArgs, RtArgs};

/// `bench run` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario files, or directories of `*.toml` scenario files.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    /// Output directory (default `runs/<timestamp>-<name>/`); one folder per scenario inside.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the results as JSON on stdout instead of the table.
    #[arg(long)]
    json: bool,
    /// Parallel runs, at least 1 (default: the number of cores).
    #[arg(long, value_parser = crate::rt_args::worker_count)]
    jobs: Option<usize>,
    /// Publish the run on the telemetry services (PREFIX/telemetry, PREFIX/can, PREFIX/events)
    /// for `bench log`; in lockstep the run waits for the loggers, so nothing is lost. One
    /// scenario at a time.
    #[arg(long)]
    pub(crate) publish: bool,
    /// Service name prefix for `--publish`.
    #[arg(long, value_name = "P", default_value = "minibus")]
    pub(crate) prefix: String,
    /// Run every scenario in real time (1 kHz on the wall clock), as `clock = "realtime"` does.
    #[arg(long)]
    pub(crate) realtime: bool,
    #[command(flatten)]
    pub(crate) hil: HilArgs,
    /// Replay this candump log (`candump -l` format) onto the bus at its recorded times, the
    /// first frame at t = 0, in every scenario (which then runs on the CAN loop).
    #[arg(long, value_name = "FILE")]
    pub(crate) replay: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) rt: RtArgs,
}

/// Reads a `--replay` log; an error names the file and line. A log without a frame the bench
/// can replay is an error (it would run as if no `--replay` were given); CAN FD and error frames,
/// which the replay skips, are counted on stderr.
pub(crate) fn read_replay(
    path: &std::path::Path,
) -> anyhow::Result<Vec<io_adapters::candump::LogEntry>> {
    let f = std::fs::File::open(path).with_context(|| format!("--replay {}", path.display()))?;
    let entries = io_adapters::candump::CandumpReader::new(std::io::BufReader::new(f))
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("--replay {}", path.display()))?;
    let skipped =
        replayable(&entries).map_err(|e| anyhow::anyhow!("--replay {}: {e}", path.display()))?;
    if skipped > 0 {
        errln!(
            "warning: --replay {}: {skipped} CAN FD or error frame(s) of {} are not replayed \
             (the bench runs classic CAN)",
            path.display(),
            entries.len()
        );
    }
    Ok(entries)
}

/// How many of a replay log's `entries` the replay skips (CAN FD and error frames), or why the
/// log cannot be a replay: with no classic frame it would run as if no replay were asked for.
pub(crate) fn replayable(entries: &[io_adapters::candump::LogEntry]) -> Result<usize, String> {
    let skipped = entries
        .iter()
        .filter(|e| e.classic().map_or(true, |f| f.error))
        .count();
    if skipped == entries.len() {
        Err(format!(
            "no frame to replay ({} line(s) of CAN FD or error frames, which the bench skips); \
             give a candump -l log of classic CAN frames",
            entries.len()
        ))
    } else {
        Ok(skipped)
    }
}

impl Args {
    /// The clock `s` runs on.
    fn clock_of(&self, s: &Scenario) -> runner::RunClock {
        if self.realtime || s.clock == scenario::Clock::Realtime {
            runner::RunClock::Realtime {
                ports: self.hil.port_count(),
            }
        } else {
            runner::RunClock::Lockstep
        }
    }
}

/// Now in UTC as `YYYYMMDD-HHMMSS` (run folder names).
pub(crate) fn timestamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    // UTC, YYYYMMDD-HHMMSS (civil-from-days, H. Hinnant).
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// `Ok` if the runner can execute `s`, else what it refuses (with file:line:column); `bench run`
/// and `bench serve` give the same messages.
pub(crate) fn runnable(s: &Scenario) -> Result<(), ScenarioErrors> {
    let refused = runner::refusals(s);
    if refused.is_empty() {
        Ok(())
    } else {
        Err(ScenarioErrors(refused))
    }
}

fn load_all(args: &Args) -> Result<Vec<Scenario>, Vec<ScenarioErrors>> {
    let extra = match args.hil.external_devices() {
        Ok(e) => e,
        Err(message) => {
            return Err(vec![ScenarioErrors(vec![scenario::ScenarioError {
                file: "<command line>".into(),
                pos: scenario::Pos { line: 1, column: 1 },
                message,
                hint: "e.g. --external hcu".into(),
            }])])
        }
    };
    let mut files = Vec::new();
    let mut errors = Vec::new();
    for p in &args.paths {
        match scenario::collect_files(p) {
            Ok(f) if f.is_empty() => errors.push(ScenarioErrors(vec![scenario::ScenarioError {
                file: p.display().to_string(),
                pos: scenario::Pos { line: 1, column: 1 },
                message: "no *.toml scenario files in this directory".into(),
                hint: "give scenario files or a directory holding them".into(),
            }])),
            Ok(f) => files.extend(f),
            Err(e) => errors.push(ScenarioErrors(vec![scenario::ScenarioError {
                file: p.display().to_string(),
                pos: scenario::Pos { line: 1, column: 1 },
                message: format!("cannot read: {e}"),
                hint: "check the path".into(),
            }])),
        }
    }
    let mut loaded: Vec<Scenario> = Vec::new();
    for f in &files {
        // External devices are judged by `refusals_for` against the clock the run uses (the
        // file's or `--realtime`).
        match scenario::load(f) {
            Ok(s) => {
                let mut refused = runner::refusals_for(&s, args.clock_of(&s), &extra);
                if args.replay.is_some() && refused.is_empty() {
                    // A replay runs on the CAN loop: what it refuses there.
                    // (A port count of 1 so that external devices are not what it refuses.)
                    refused =
                        runner::refusals_for(&s, runner::RunClock::Realtime { ports: 1 }, &extra);
                }
                if matches!(args.clock_of(&s), runner::RunClock::Realtime { ports } if ports > 0) {
                    // Port fault names against the command line's ports, now: a bad one found
                    // when its scenario's turn came refused it after others had run.
                    refused.extend(scenarios::realtime_runner::port_refusals(
                        &s,
                        &args.hil.port_names(),
                    ));
                }
                if !refused.is_empty() {
                    errors.push(ScenarioErrors(refused));
                } else if let Some(other) = loaded.iter().find(|o| o.name == s.name) {
                    errors.push(ScenarioErrors(vec![scenario::ScenarioError {
                        file: s.file.clone(),
                        pos: scenario::Pos { line: 1, column: 1 },
                        message: format!(
                            "scenario name `{}` is also used by {}",
                            s.name, other.file
                        ),
                        hint: "names must be unique in one run (they name the output folders)"
                            .into(),
                    }]));
                } else {
                    loaded.push(s);
                }
            }
            Err(e) => errors.push(e),
        }
    }
    if errors.is_empty() {
        Ok(loaded)
    } else {
        Err(errors)
    }
}

/// What is wrong with the real-time flags `typed` (as typed, e.g. `--port`) when none of
/// `scenarios` runs in real time: they would be ignored, and a lockstep run that looks like a
/// bench test with a port (`--port socketcan://can0` opening nothing) must not pass for one.
fn realtime_flags_unused(args: &Args, scenarios: &[Scenario], typed: &[&str]) -> Option<String> {
    let realtime = scenarios
        .iter()
        .any(|s| args.clock_of(s) != runner::RunClock::Lockstep);
    if realtime || typed.is_empty() {
        return None;
    }
    Some(format!(
        "{} need{} a real-time run, and every scenario here runs in lockstep: add --realtime \
         (or run a scenario with `clock = \"realtime\"`), or leave {} out",
        typed.join(", "),
        if typed.len() == 1 { "s" } else { "" },
        if typed.len() == 1 { "it" } else { "them" },
    ))
}

/// Runs `bench run`; `typed` are the real-time flags given on its command line
/// ([`crate::rt_args::realtime_flags_given`]).
pub fn run(args: Args, typed: &[&str]) -> anyhow::Result<ExitCode> {
    let scenarios = match load_all(&args) {
        Ok(s) => s,
        Err(errors) => {
            for e in errors {
                errln!("error: {e}");
            }
            errln!("nothing was run");
            return Ok(ExitCode::from(2));
        }
    };
    if let Some(e) = realtime_flags_unused(&args, &scenarios, typed) {
        errln!("error: {e}");
        errln!("nothing was run");
        return Ok(ExitCode::from(2));
    }
    let out_root = args.out.clone().unwrap_or_else(|| {
        let name = if scenarios.len() == 1 {
            scenarios[0].name.clone()
        } else {
            "batch".into()
        };
        PathBuf::from("runs").join(format!("{}-{name}", timestamp()))
    });
    let replay = match &args.replay {
        Some(p) => match read_replay(p) {
            Ok(r) => r,
            Err(e) => {
                errln!("error: {}", crate::error_text::error_text(e.as_ref()));
                errln!("nothing was run");
                return Ok(ExitCode::from(2));
            }
        },
        None => Vec::new(),
    };
    if args.publish && scenarios.len() != 1 {
        errln!(
            "error: --publish publishes one run at a time: give one scenario (got {})",
            scenarios.len()
        );
        return Ok(ExitCode::from(2));
    }
    // Before anything runs: a run's files must not be lost to an output folder that cannot be
    // made (an existing file, no permission), least of all after a long real-time run.
    if let Err(e) = std::fs::create_dir_all(&out_root) {
        errln!(
            "error: --out {}: cannot create the folder: {e}",
            out_root.display()
        );
        errln!("nothing was run");
        return Ok(ExitCode::from(2));
    }
    let (rt_scenarios, scenarios): (Vec<Scenario>, Vec<Scenario>) = scenarios
        .into_iter()
        .partition(|s| args.clock_of(s) != runner::RunClock::Lockstep);
    let mut rt_outputs = Vec::new();
    let mut scenarios = scenarios;
    if !rt_scenarios.is_empty() {
        let stop = crate::rt_args::stop_on_signals()?;
        // One socketcand server for every real-time scenario: its clients stay connected.
        let bench = crate::run_rt::RtBench::new(&args.hil, &args.rt)?;
        for s in &rt_scenarios {
            if stop.is_stop_requested() {
                break;
            }
            rt_outputs.push(crate::run_rt::run_one(&args, &bench, s, &stop, &replay)?);
        }
        drop(bench);
        if stop.is_stop_requested() && !scenarios.is_empty() {
            errln!("stopped: the lockstep scenarios were not run");
            scenarios.clear();
        }
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, scenarios.len().max(1));

    // Set up before anything runs, so that a busy prefix is an error, not a failed run (a
    // real-time run sets up its own publisher in `run_rt::run_one`).
    let tap = match (args.publish, scenarios.first()) {
        (true, Some(s)) => Some(crate::publish::lockstep_tap(&args.prefix, s)?),
        _ => None,
    };
    let tap = Mutex::new(tap);
    let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
    let style = ProgressStyle::with_template("{prefix:>20} [{bar:30}] {percent:>3}%")
        .expect("template")
        .progress_chars("=> ");
    let bars: Vec<ProgressBar> = scenarios
        .iter()
        .map(|s| {
            let b = multi.add(ProgressBar::new(1000));
            b.set_style(style.clone());
            b.set_prefix(s.name.clone());
            b
        })
        .collect();
    let next = AtomicUsize::new(0);
    let outputs: Mutex<Vec<Option<Result<RunOutput, ScenarioErrors>>>> =
        Mutex::new((0..scenarios.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(s) = scenarios.get(i) else { break };
                let bar = &bars[i];
                let progress = |f: f64| bar.set_position((f * 1000.0) as u64);
                // Only `--publish` has a tap, and then there is one scenario: take it out so
                // that no lock is held while the scenarios run in parallel.
                let mut taken = tap.lock().expect("no panics while holding").take();
                let mut no_tap = scenarios::tap::NoTap;
                let run_tap: &mut dyn scenarios::tap::RunTap = match taken.as_mut() {
                    Some(t) => t,
                    None => &mut no_tap,
                };
                let r = if replay.is_empty() {
                    runner::run_tapped(s, &progress, run_tap)
                } else {
                    scenarios::can_runner::run_can_replay(
                        s,
                        scenarios::can_runner::TestSwitches::default(),
                        &replay,
                        &progress,
                        run_tap,
                    )
                };
                if taken.is_some() {
                    *tap.lock().expect("no panics while holding") = taken;
                }
                bar.finish();
                outputs.lock().expect("no panics while holding")[i] = Some(r);
            });
        }
    });
    let _ = multi.clear();
    let published = tap
        .into_inner()
        .expect("threads joined")
        .map(crate::publish::PublishTap::finish);
    let mut results: Vec<RunOutput> = Vec::new();
    let mut runtime_error = false;
    for r in rt_outputs {
        match r {
            Ok(o) => {
                if o.result.summary.end_reason == "overrun limit" {
                    errln!(
                        "error: {}: the run halted on its overrun limit (--overrun)",
                        o.result.name
                    );
                    runtime_error = true;
                }
                results.push(o)
            }
            Err(e) => {
                errln!("error: {e}");
                runtime_error = true;
            }
        }
    }
    for r in outputs.into_inner().expect("threads joined") {
        match r.expect("every scenario ran") {
            Ok(o) => results.push(o),
            Err(e) => {
                errln!("error: {e}");
                runtime_error = true;
            }
        }
    }
    if let (Some((counts, _)), Some(o)) = (published, results.first_mut()) {
        o.result.telemetry = Some(counts);
    }
    if let Some(path) = &args.replay {
        // Every scenario of the command ran with the replay (lockstep and real time alike).
        let skipped = replayable(&replay).unwrap_or(0);
        let recorded = report::Replay {
            file: path.display().to_string(),
            frames: (replay.len() - skipped) as u64,
            skipped: skipped as u64,
        };
        for o in &mut results {
            o.result.replay = Some(recorded.clone());
        }
    }
    for o in &results {
        let dir = out_root.join(&o.result.name);
        report::write_outputs(&dir, o).with_context(|| format!("writing {}", dir.display()))?;
        // Built from the files just written, so `bench report` rebuilds the same bytes.
        crate::report::write_report(&dir)?;
    }
    let all: Vec<&ScenarioResult> = results.iter().map(|o| &o.result).collect();
    std::fs::write(out_root.join("junit.xml"), report::junit(&all))
        .with_context(|| format!("writing {}", out_root.display()))?;
    let combined = serde_json::to_string_pretty(&all)? + "\n";
    std::fs::write(out_root.join("results.json"), &combined)?;
    if args.json {
        out!("{combined}");
    } else {
        out!("{}", report::summary_table(&all));
        let failed = all.iter().filter(|r| !r.pass).count();
        outln!(
            "{} scenario(s), {} failed; results in {}",
            all.len(),
            failed,
            out_root.display()
        );
    }
    Ok(if runtime_error {
        ExitCode::from(2)
    } else if all.iter().all(|r| r.pass) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
