//! The run registry: every run the server accepted, its state, progress and result. Lockstep runs
//! execute on a fixed pool of worker threads (they queue for a free worker); real-time runs on
//! one dedicated thread with the bench's ports ([`RtBench`]), beside the pool. The bench's ports
//! are exclusive, so there is a single real-time slot: a second real-time run while one is
//! queued or running is refused (409).

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use io_adapters::candump::LogEntry;
use plant_rt::executive::StopHandle;
use scenarios::can_runner::{self, TestSwitches};
use scenarios::realtime_runner::{self, LiveSnapshot};
use scenarios::report::{self, ScenarioResult};
use scenarios::runner::{self, RunOutput};
use scenarios::scenario::{Clock, Scenario};

use crate::run_rt::RtBench;

use super::live::{Live, ServeTap};

/// Ended runs that keep their decimated samples for late streams; older ones free them.
const ENDED_KEEPING_ROWS: usize = 4;

/// The files a finished run leaves in its folder (the only names `artifacts/{file}` serves).
pub const ARTIFACTS: [&str; 6] = [
    "result.json",
    "junit.xml",
    "telemetry.csv",
    "can.log",
    "faults.log",
    "report.html",
];

/// Where a run is in its life.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    /// Waiting for a worker.
    Queued,
    /// Executing.
    Running,
    /// Ran to its end; `result` holds the verdicts.
    Finished,
    /// Stopped by `DELETE /runs/{id}` or shutdown; what ran is judged and written.
    Stopped,
    /// The runner or writing the files failed; `error` says why.
    Failed,
}

impl RunState {
    /// The lowercase name the API shows (as in JSON): `queued`, `running`, `finished`, ...
    pub fn name(self) -> &'static str {
        match self {
            RunState::Queued => "queued",
            RunState::Running => "running",
            RunState::Finished => "finished",
            RunState::Stopped => "stopped",
            RunState::Failed => "failed",
        }
    }
}

impl std::fmt::Display for RunState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One run as the API shows it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunView {
    /// Run id (also its folder name under `--out`).
    pub id: String,
    /// The scenario's `name`.
    pub scenario: String,
    /// `lockstep` or `realtime`.
    pub clock: Clock,
    /// Life-cycle state.
    pub state: RunState,
    /// Fraction done, 0..1.
    pub progress: f64,
    /// The result (`result.json`) once finished or stopped.
    pub result: Option<ScenarioResult>,
    /// Why it failed.
    pub error: Option<String>,
    /// Artifact file names that can be fetched.
    pub artifacts: Vec<&'static str>,
}

struct Entry {
    view: RunView,
    stop: Arc<AtomicBool>,
    progress_bits: Arc<AtomicU64>,
    live: Arc<Live>,
}

struct Job {
    id: String,
    scenario: Scenario,
    stop: Arc<AtomicBool>,
    progress_bits: Arc<AtomicU64>,
    live: Arc<Live>,
    tap: ServeTap,
    /// Frames to replay onto the bus (`POST /runs`'s `replay`); empty: none.
    replay: Vec<LogEntry>,
}

/// Why a run was not accepted.
#[derive(Debug, PartialEq, Eq)]
pub enum Refused {
    /// A real-time run is already active.
    RealtimeBusy(String),
    /// The server is shutting down.
    ShuttingDown,
}

/// Where accepted runs wait: the lockstep pool's queue and the real-time thread's.
struct Queues {
    lockstep: Sender<Job>,
    realtime: Sender<Job>,
}

/// The registry and its workers.
pub struct Registry {
    runs: Mutex<BTreeMap<String, Entry>>,
    next: AtomicU64,
    out: PathBuf,
    queue: Mutex<Option<Queues>>,
    workers: Mutex<Vec<JoinHandle<()>>>,
    /// Ended runs still holding their rows, oldest first.
    ended: Mutex<VecDeque<Arc<Live>>>,
    closing: AtomicBool,
    /// Lockstep runs executing now, and the wake-up for workers waiting for a slot.
    lockstep_running: Mutex<usize>,
    slot_freed: Condvar,
    /// The pool's size.
    jobs: usize,
    /// A real-time run is executing: the pool gives up one worker for it.
    realtime_active: AtomicBool,
}

impl Registry {
    /// A registry writing run folders into `out`, with `jobs` worker threads for lockstep runs
    /// and one thread for real-time runs on `bench`'s ports.
    pub fn new(out: PathBuf, jobs: usize, bench: Arc<RtBench>) -> Arc<Registry> {
        let (tx, rx) = std::sync::mpsc::channel::<Job>();
        let (rt_tx, rt_rx) = std::sync::mpsc::channel::<Job>();
        let reg = Arc::new(Registry {
            runs: Mutex::new(BTreeMap::new()),
            next: AtomicU64::new(1),
            out,
            queue: Mutex::new(Some(Queues {
                lockstep: tx,
                realtime: rt_tx,
            })),
            workers: Mutex::new(Vec::new()),
            ended: Mutex::new(VecDeque::new()),
            closing: AtomicBool::new(false),
            lockstep_running: Mutex::new(0),
            slot_freed: Condvar::new(),
            jobs: jobs.max(1),
            realtime_active: AtomicBool::new(false),
        });
        let rx = Arc::new(Mutex::new(rx));
        let mut workers = reg.workers.lock().expect("not poisoned");
        for i in 0..jobs.max(1) {
            let (reg2, rx) = (Arc::clone(&reg), Arc::clone(&rx));
            workers.push(
                std::thread::Builder::new()
                    .name(format!("serve-run-{i}"))
                    .spawn(move || worker(&reg2, &rx))
                    .expect("spawn a run worker"),
            );
        }
        let reg2 = Arc::clone(&reg);
        workers.push(
            std::thread::Builder::new()
                .name("serve-realtime".into())
                .spawn(move || realtime_worker(&reg2, &rt_rx, &bench))
                .expect("spawn the real-time run thread"),
        );
        // The drain: moves what every active run's tick queued into its history every 20 ms,
        // so the rings never fill while nobody streams.
        let reg2 = Arc::clone(&reg);
        workers.push(
            std::thread::Builder::new()
                .name("serve-drain".into())
                .spawn(move || {
                    while !reg2.closing.load(Ordering::Relaxed) {
                        for (_, live) in reg2.active() {
                            live.drain();
                        }
                        std::thread::sleep(std::time::Duration::from_millis(20));
                    }
                })
                .expect("spawn the drain thread"),
        );
        drop(workers);
        reg
    }

    /// Accepts `scenario` (already validated and runnable) with the frames to `replay` onto its
    /// bus (none: empty) and queues it; returns the run id.
    pub fn submit(&self, scenario: Scenario, replay: Vec<LogEntry>) -> Result<String, Refused> {
        let queue = self.queue.lock().expect("not poisoned");
        let Some(queues) = queue.as_ref() else {
            return Err(Refused::ShuttingDown);
        };
        let mut runs = self.runs.lock().expect("not poisoned");
        if scenario.clock == Clock::Realtime {
            if let Some(busy) = runs.values().find(|e| {
                e.view.clock == Clock::Realtime
                    && matches!(e.view.state, RunState::Queued | RunState::Running)
            }) {
                return Err(Refused::RealtimeBusy(busy.view.id.clone()));
            }
        }
        let n = self.next.fetch_add(1, Ordering::Relaxed);
        let id = format!("{}-{n}", crate::run::timestamp());
        let stop = Arc::new(AtomicBool::new(false));
        let progress_bits = Arc::new(AtomicU64::new(0f64.to_bits()));
        let (live, tap) = Live::new(&scenario, Arc::clone(&stop));
        runs.insert(
            id.clone(),
            Entry {
                view: RunView {
                    id: id.clone(),
                    scenario: scenario.name.clone(),
                    clock: scenario.clock,
                    state: RunState::Queued,
                    progress: 0.0,
                    result: None,
                    error: None,
                    artifacts: Vec::new(),
                },
                stop: Arc::clone(&stop),
                progress_bits: Arc::clone(&progress_bits),
                live: Arc::clone(&live),
            },
        );
        let tx = match scenario.clock {
            Clock::Lockstep => &queues.lockstep,
            Clock::Realtime => &queues.realtime,
        };
        tx.send(Job {
            id: id.clone(),
            scenario,
            stop,
            progress_bits,
            live,
            tap,
            replay,
        })
        .expect("workers live while the queue is open");
        Ok(id)
    }

    fn view_of(e: &Entry) -> RunView {
        let mut v = e.view.clone();
        if v.state == RunState::Running {
            v.progress = f64::from_bits(e.progress_bits.load(Ordering::Relaxed));
        }
        v
    }

    /// Every run, oldest first.
    pub fn list(&self) -> Vec<RunView> {
        let runs = self.runs.lock().expect("not poisoned");
        runs.values().map(Self::view_of).collect()
    }

    /// One run.
    pub fn get(&self, id: &str) -> Option<RunView> {
        let runs = self.runs.lock().expect("not poisoned");
        runs.get(id).map(Self::view_of)
    }

    /// One run and its live state.
    pub fn live(&self, id: &str) -> Option<(RunView, Arc<Live>)> {
        let runs = self.runs.lock().expect("not poisoned");
        runs.get(id)
            .map(|e| (Self::view_of(e), Arc::clone(&e.live)))
    }

    /// The queued and running runs with their live state, oldest first.
    pub fn active(&self) -> Vec<(RunView, Arc<Live>)> {
        let runs = self.runs.lock().expect("not poisoned");
        runs.values()
            .filter(|e| matches!(e.view.state, RunState::Queued | RunState::Running))
            .map(|e| (Self::view_of(e), Arc::clone(&e.live)))
            .collect()
    }

    /// Asks run `id` to stop (a queued run will not start): `Ok` with its view; `Err` with its
    /// view when it had already ended (nothing to stop); `None` if there is no such run.
    pub fn stop(&self, id: &str) -> Option<Result<RunView, RunView>> {
        let runs = self.runs.lock().expect("not poisoned");
        let e = runs.get(id)?;
        if !matches!(e.view.state, RunState::Queued | RunState::Running) {
            return Some(Err(Self::view_of(e)));
        }
        e.stop.store(true, Ordering::Relaxed);
        Some(Ok(Self::view_of(e)))
    }

    /// The folder of run `id`'s files.
    pub fn dir(&self, id: &str) -> PathBuf {
        self.out.join(id)
    }

    /// Refuses new runs and asks every run to stop (they end and write their files on their
    /// threads; their streams then close).
    pub fn stop_all(&self) {
        self.queue.lock().expect("not poisoned").take();
        for e in self.runs.lock().expect("not poisoned").values() {
            e.stop.store(true, Ordering::Relaxed);
        }
    }

    /// Stops every run, refuses new ones and waits for the workers (files written).
    pub fn shutdown(&self) {
        self.stop_all();
        self.closing.store(true, Ordering::Relaxed);
        let workers = std::mem::take(&mut *self.workers.lock().expect("not poisoned"));
        for w in workers {
            let _ = w.join();
        }
    }

    /// Lockstep runs allowed at once now: the pool's size, one fewer while a real-time run
    /// executes (so that it has a core to itself when the machine has as many as `--jobs`).
    fn lockstep_limit(&self) -> usize {
        if self.realtime_active.load(Ordering::Relaxed) {
            (self.jobs - 1).max(1)
        } else {
            self.jobs
        }
    }

    /// Waits until a lockstep run may start (or `stop` is set); the slot is held until the
    /// guard drops.
    fn lockstep_slot(&self, stop: &AtomicBool) -> LockstepSlot<'_> {
        let mut running = self.lockstep_running.lock().expect("not poisoned");
        while *running >= self.lockstep_limit() && !stop.load(Ordering::Relaxed) {
            // A timeout too: a stop request does not notify.
            running = self
                .slot_freed
                .wait_timeout(running, std::time::Duration::from_millis(50))
                .expect("not poisoned")
                .0;
        }
        *running += 1;
        LockstepSlot(self)
    }

    fn set_realtime_active(&self, active: bool) {
        // Under the lock, so that a waiting worker cannot miss the change.
        let _running = self.lockstep_running.lock().expect("not poisoned");
        self.realtime_active.store(active, Ordering::Relaxed);
        self.slot_freed.notify_all();
    }

    fn update(&self, id: &str, f: impl FnOnce(&mut RunView)) {
        if let Some(e) = self.runs.lock().expect("not poisoned").get_mut(id) {
            f(&mut e.view);
        }
    }

    /// Run `live` ended: it keeps its rows while it is among the last few ended runs.
    fn ended(&self, live: &Arc<Live>) {
        let mut ended = self.ended.lock().expect("not poisoned");
        ended.push_back(Arc::clone(live));
        while ended.len() > ENDED_KEEPING_ROWS {
            if let Some(old) = ended.pop_front() {
                old.forget_rows();
            }
        }
    }

    /// Marks the end of `live`'s streams with the run's state and checks.
    fn finish(&self, id: &str, live: &Arc<Live>) {
        let view = self.get(id);
        let (state, end_t_s, checks) = match &view {
            Some(v) => (
                match v.state {
                    RunState::Finished => "finished",
                    RunState::Stopped => "stopped",
                    _ => "failed",
                },
                v.result.as_ref().map_or(0.0, |r| r.summary.end_t_s),
                v.result
                    .as_ref()
                    .map(|r| r.checks.as_slice())
                    .unwrap_or(&[]),
            ),
            None => ("failed", 0.0, &[][..]),
        };
        live.finish(state, end_t_s, checks);
        self.ended(live);
    }
}

/// A lockstep run's place in the pool ([`Registry::lockstep_slot`]).
struct LockstepSlot<'r>(&'r Registry);

impl Drop for LockstepSlot<'_> {
    fn drop(&mut self) {
        *self.0.lockstep_running.lock().expect("not poisoned") -= 1;
        self.0.slot_freed.notify_all();
    }
}

fn worker(reg: &Registry, rx: &Mutex<Receiver<Job>>) {
    loop {
        let job = match rx.lock().expect("not poisoned").recv() {
            Ok(job) => job,
            Err(_) => return,
        };
        let _slot = reg.lockstep_slot(&job.stop);
        execute(reg, job, |scenario, replay, tap, progress_bits, _stop| {
            let progress = |f: f64| progress_bits.store(f.to_bits(), Ordering::Relaxed);
            if replay.is_empty() {
                runner::run_tapped(scenario, &progress, tap)
            } else {
                can_runner::run_can_replay(
                    scenario,
                    TestSwitches::default(),
                    replay,
                    &progress,
                    tap,
                )
            }
            .map_err(|e| e.to_string())
        });
    }
}

/// The real-time thread: one run at a time on the bench's ports, paced by the wall clock
/// (the executive applies `--rt-priority` and `--cpu` to this thread for the run).
fn realtime_worker(reg: &Registry, rx: &Receiver<Job>, bench: &RtBench) {
    while let Ok(job) = rx.recv() {
        reg.set_realtime_active(true);
        execute(reg, job, |scenario, replay, tap, progress_bits, stop| {
            // Progress is simulated time over the scenario's, from the monitor's 4 Hz status.
            let bits = Arc::clone(progress_bits);
            let status = move |snap: &LiveSnapshot| {
                if snap.max_s > 0.0 {
                    let f = (snap.t_s / snap.max_s).clamp(0.0, 1.0);
                    bits.store(f.to_bits(), Ordering::Relaxed);
                }
            };
            // DELETE and shutdown set the run's flag: the runner looks at it every tick.
            let stop = StopHandle::from_flag(Arc::clone(stop));
            let opts = bench
                .options(&stop, replay, Some(Box::new(status)))
                .map_err(|e| crate::error_text::error_text(e.as_ref()))?;
            realtime_runner::run_realtime(scenario, TestSwitches::default(), opts, tap)
                .map_err(|e| e.to_string())
        });
        reg.set_realtime_active(false);
    }
}

/// Runs `job` with `run` (scenario, tap, progress, stop flag) and writes its files: the life
/// cycle every run has, whichever clock it runs on.
fn execute(
    reg: &Registry,
    job: Job,
    run: impl FnOnce(
        &Scenario,
        &[LogEntry],
        &mut ServeTap,
        &Arc<AtomicU64>,
        &Arc<AtomicBool>,
    ) -> Result<RunOutput, String>,
) {
    let Job {
        id,
        scenario,
        stop,
        progress_bits,
        live,
        mut tap,
        replay,
    } = job;
    if stop.load(Ordering::Relaxed) {
        reg.update(&id, |v| {
            v.state = RunState::Stopped;
            v.error = Some("stopped before it started".into());
        });
        drop(tap);
        reg.finish(&id, &live);
        return;
    }
    reg.update(&id, |v| v.state = RunState::Running);
    tracing::info!(id = %id, scenario = %scenario.name, clock = ?scenario.clock, "run started");
    // A panic in the runner fails this run only: the thread lives on for the next (the
    // real-time thread is the only one, and a run left `running` would hold its slot forever).
    let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run(&scenario, &replay, &mut tap, &progress_bits, &stop)
    }))
    .unwrap_or_else(|panic| {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| (*s).to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        tracing::error!(id = %id, "the runner panicked: {what}");
        Err(format!(
            "the runner panicked: {what} (a bug in the bench: please report)"
        ))
    });
    drop(tap);
    let dropped = live.rows_dropped();
    if dropped > 0 {
        tracing::warn!(id = %id, dropped, "live samples dropped: the I/O side fell behind");
    }
    let dir = reg.dir(&id);
    let stopped = stop.load(Ordering::Relaxed);
    match out {
        Ok(o) => {
            // The same files as `bench run`, report.html included.
            let written = report::write_outputs(&dir, &o)
                .map_err(|e| e.to_string())
                .and_then(|()| {
                    crate::report::write_report(&dir)
                        .map(|_| ())
                        .map_err(|e| crate::error_text::error_text(e.as_ref()))
                });
            // A stopped run's progress is how much of its bound ran, not 1 (stop 22).
            let progress = if o.result.summary.end_reason == "stopped" {
                ran_fraction(&scenario, o.result.summary.end_t_s, &progress_bits)
            } else {
                1.0
            };
            reg.update(&id, |v| {
                v.progress = progress;
                match written {
                    Ok(()) => {
                        v.state = if o.result.summary.end_reason == "stopped" {
                            RunState::Stopped
                        } else {
                            RunState::Finished
                        };
                        v.artifacts = ARTIFACTS.to_vec();
                    }
                    Err(e) => {
                        v.state = RunState::Failed;
                        v.error = Some(format!("writing {}: {e}", dir.display()));
                    }
                }
                v.result = Some(o.result);
            });
        }
        Err(e) => reg.update(&id, |v| {
            v.progress = f64::from_bits(progress_bits.load(Ordering::Relaxed));
            v.state = if stopped {
                RunState::Stopped
            } else {
                RunState::Failed
            };
            v.error = Some(e);
        }),
    }
    reg.finish(&id, &live);
    tracing::info!(id = %id, "run ended");
}

/// The share of `scenario`'s time bound that ran until `end_t_s`, 0..=1 (the last progress the
/// runner reported when the scenario has no bound).
fn ran_fraction(scenario: &Scenario, end_t_s: f64, progress_bits: &AtomicU64) -> f64 {
    match scenario.max_duration_s() {
        Some(max_s) if max_s > 0.0 && end_t_s.is_finite() => (end_t_s / max_s).clamp(0.0, 1.0),
        _ => f64::from_bits(progress_bits.load(Ordering::Relaxed)),
    }
}
