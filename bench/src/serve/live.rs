//! The live side of a run: the [`RunTap`] the worker hands to the runner ([`ServeTap`]), and
//! what the I/O side reads and writes while it runs ([`Live`]): decimated samples, events and
//! the operator's overrides (`PUT /signals/{name}`, as the ASAM XIL "write variable").
//!
//! # Why rings and atomics (nothing in the tick locks, waits or allocates)
//!
//! - Samples and events leave the tick through preallocated SPSC rings
//!   ([`plant_rt::executive::spsc_ring`]): the tick pushes a fixed-size [`Row`] every
//!   [`DECIMATE_TICKS`] ticks (50 Hz of simulated time) and an event when one happens; a full
//!   ring drops and counts, it never waits. The consumer end sits inside [`Live`]'s mutex, which
//!   only I/O threads take (the registry's drain thread every 20 ms, and readers before they
//!   read), so there is one consumer at a time as SPSC needs, and the tick never sees the lock.
//!   A snapshot behind `try_lock` would also never wait, but would lose every sample a reader
//!   holds the lock over and give late joiners nothing: the ring keeps every 20 ms sample and the
//!   I/O side builds the history from it.
//! - Overrides go the other way as one `AtomicU64` per writable signal (the `f64` bits, or
//!   [`NO_OVERRIDE`]): the tick reads them with relaxed loads every tick, the server stores them.
//!   The fields are independent, so no cross-field consistency is needed and no lock either.
//! - The stop request is an `AtomicBool` the tap reads every simulated second.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use io_adapters::telemetry::signals::{engine_state_code, row_state_code};
use plant_rt::driveline::RowState;
use plant_rt::executive::{spsc_ring, RingReceiver, RingSender};
use scenarios::checks::{CheckResult, Sample, PLANT_SIGNALS};
use scenarios::scenario::Scenario;
use scenarios::tap::{FaultSwitches, Overrides, RunEvent, RunTap};
use serde_json::{json, Value};

/// One decimated sample is kept every this many ticks (1 ms each): 50 Hz of simulated time.
pub const DECIMATE_TICKS: u64 = 20;
/// The highest rate a telemetry stream gives, samples per simulated second.
pub const MAX_HZ: u32 = 50;
/// Rows the tick can queue before the I/O side drains them (at 300x real time about 270 ms of
/// wall time; the drain runs every 20 ms).
const ROW_RING: usize = 4096;
/// Events the tick can queue.
const EVENT_RING: usize = 256;
/// Decimated rows a run keeps for streams that join late (20 min of simulated time at 50 Hz,
/// about 20 MB); older rows are dropped first.
pub const HISTORY_ROWS: usize = 60_000;
/// Events a run keeps.
const HISTORY_EVENTS: usize = 10_000;
/// `f64` bits that mean "no override" (a NaN payload no validated value has).
pub const NO_OVERRIDE: u64 = u64::MAX;

/// Signals the server adds to [`PLANT_SIGNALS`]: name, unit, description. A code (a state, a
/// mode) has no unit, as `gear` and `main_contactor` and the loggers' columns (docs/telemetry.md,
/// "One name and unit per quantity").
pub const EXTRA_SIGNALS: &[(&str, &str, &str)] = &[
    (
        "engine_state",
        "",
        "engine: 0 stopped, 1 cranking, 2 running",
    ),
    ("clutch_state", "", "clutch: 0 open, 1 slipping, 2 locked"),
    (
        "sun_brake_state",
        "",
        "sun brake: 0 open, 1 slipping, 2 locked",
    ),
    (
        "ring_brake_state",
        "",
        "ring brake: 0 open, 1 slipping, 2 locked",
    ),
    (
        "driveline_mode",
        "",
        "the mode as the plant's clutch and brakes show it: 0 electric (sun braked, clutch \
         open), 1 hybrid (clutch locked, brakes open), 2 engine only (clutch and ring brake \
         locked), 3 in transition",
    ),
    (
        "ambient_c",
        "degC",
        "ambient temperature the plant sees (the scenario's, or the override)",
    ),
    (
        "can_frames",
        "frames",
        "CAN frames seen on the bus so far (0 on the direct loop)",
    ),
];

const N_PLANT: usize = PLANT_SIGNALS.len();
/// Columns of a [`Row`]: every plant signal, then [`EXTRA_SIGNALS`].
pub const N_COLS: usize = N_PLANT + EXTRA_SIGNALS.len();
const COL_ENGINE: usize = N_PLANT;
const COL_CLUTCH: usize = N_PLANT + 1;
const COL_SUN: usize = N_PLANT + 2;
const COL_RING: usize = N_PLANT + 3;
const COL_MODE: usize = N_PLANT + 4;
const COL_AMBIENT: usize = N_PLANT + 5;
const COL_FRAMES: usize = N_PLANT + 6;

/// A signal an operator may write (an [`Overrides`] field).
#[derive(Clone, Copy, Debug)]
pub struct Writable {
    /// Signal name (also the read name where the plant reports it).
    pub name: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// Accepted range, inclusive.
    pub min: f64,
    /// Accepted range, inclusive.
    pub max: f64,
    /// What writing it does.
    pub what: &'static str,
}

/// The writable signals, in [`Live::overrides`] order.
pub const WRITABLE: [Writable; 4] = [
    Writable {
        name: "grade_pct",
        unit: "%",
        min: -40.0,
        max: 40.0,
        what: "road grade instead of the scenario's profile",
    },
    Writable {
        name: "ambient_c",
        unit: "degC",
        min: -40.0,
        max: 60.0,
        what: "ambient temperature",
    },
    Writable {
        name: "battery_temp_c",
        unit: "degC",
        min: -40.0,
        max: 90.0,
        what: "battery pack temperature, held every tick (the BMS derates on it)",
    },
    Writable {
        name: "motor_winding_temp_c",
        unit: "degC",
        min: -40.0,
        max: 250.0,
        what: "motor winding temperature, held every tick (the motor derates on it)",
    },
];

/// Every readable signal: name, unit, description (empty for plant signals).
pub fn signals() -> impl Iterator<Item = (usize, &'static str, &'static str, &'static str)> {
    PLANT_SIGNALS
        .iter()
        .map(|p| (p.name, p.unit, ""))
        .chain(EXTRA_SIGNALS.iter().copied())
        .enumerate()
        .map(|(i, (n, u, d))| (i, n, u, d))
}

/// Column of signal `name`.
pub fn column(name: &str) -> Option<usize> {
    signals().find(|s| s.1 == name).map(|s| s.0)
}

/// Index into [`WRITABLE`] of signal `name`.
pub fn writable(name: &str) -> Option<usize> {
    WRITABLE.iter().position(|w| w.name == name)
}

/// The known name closest to `name` among `names`: the first that contains `name` when a few
/// do (`plant_rt::params::part_of_few`: `speed` -> `vehicle_speed_kmh`), else the one at the
/// smallest edit distance, however far (the API always proposes a name).
pub fn closest<'a>(name: &str, names: impl Iterator<Item = &'a str>) -> Option<&'a str> {
    let names: Vec<&'a str> = names.collect();
    plant_rt::params::part_of_few(name, &names).or_else(|| {
        names
            .into_iter()
            .min_by_key(|n| plant_rt::params::edit_distance(name, n))
    })
}

/// One decimated sample: every column of [`signals`].
#[derive(Clone, Copy, Debug)]
pub struct Row(pub [f64; N_COLS]);

impl Row {
    /// Simulated time, s.
    pub fn t_s(&self) -> f64 {
        self.0[0]
    }
}

fn driveline_mode(clutch: RowState, sun: RowState, ring: RowState) -> f64 {
    use RowState::{Locked, Open};
    match (clutch, sun, ring) {
        (Open, Locked, Open) => 0.0,
        (Locked, Open, Open) => 1.0,
        (Locked, Open, Locked) => 2.0,
        _ => 3.0,
    }
}

/// What streams and `/signals` read, filled by [`Live::drain`].
struct History {
    rows_rx: RingReceiver<Row>,
    events_rx: RingReceiver<(f64, RunEvent)>,
    rows: VecDeque<Row>,
    /// Sequence number of `rows[0]` (rows are numbered from 0 in the order the tick made them).
    first_seq: u64,
    latest: Option<Row>,
    events: Vec<Value>,
    /// Rows dropped because the history was trimmed after the run ended.
    rows_forgotten: bool,
    /// The run ended and everything it produced is here.
    done: bool,
    /// The run's end state (`finished`, `stopped`, `failed`) once done.
    end_state: &'static str,
}

/// The live state of one run, shared by its worker (through [`ServeTap`]) and the I/O side.
pub struct Live {
    /// Override per [`WRITABLE`] entry: `f64` bits or [`NO_OVERRIDE`].
    overrides: [AtomicU64; WRITABLE.len()],
    /// The scenario's ambient temperature (what `ambient_c` reads without an override).
    ambient_default_c: f64,
    /// For fault events: each fault's kind name and target.
    faults: Vec<(&'static str, Value)>,
    /// For check-violation events: each check's name.
    checks: Vec<String>,
    /// Faults switched by hand (`PUT /signals/fault_N`): held active, held inactive.
    fault_on: AtomicU64,
    fault_off: AtomicU64,
    /// Rows the tick dropped on a full ring (set when the tap is dropped).
    rows_dropped: AtomicU64,
    history: Mutex<History>,
}

/// A batch of decimated rows for one stream.
pub struct Batch {
    /// The rows, as their chosen columns (`cols` of [`Live::rows_since`]): `t_s` first.
    pub columns: Vec<Vec<f64>>,
    /// Rows the stream missed because the history no longer had them.
    pub missed: u64,
}

impl Live {
    /// The live state for a run of `s`, and the tap its worker gives the runner.
    pub fn new(s: &Scenario, stop: Arc<AtomicBool>) -> (Arc<Live>, ServeTap) {
        let (rows_tx, rows_rx) = spsc_ring(ROW_RING);
        let (events_tx, events_rx) = spsc_ring(EVENT_RING);
        let live = Arc::new(Live {
            overrides: std::array::from_fn(|_| AtomicU64::new(NO_OVERRIDE)),
            ambient_default_c: s.initial.ambient_c,
            faults: s
                .faults
                .iter()
                .map(|f| {
                    (
                        f.kind.name(),
                        serde_json::to_value(&f.target).unwrap_or(Value::Null),
                    )
                })
                .collect(),
            checks: s.checks.iter().map(|c| c.name.clone()).collect(),
            fault_on: AtomicU64::new(0),
            fault_off: AtomicU64::new(0),
            rows_dropped: AtomicU64::new(0),
            history: Mutex::new(History {
                rows_rx,
                events_rx,
                rows: VecDeque::new(),
                first_seq: 0,
                latest: None,
                events: Vec::new(),
                rows_forgotten: false,
                done: false,
                end_state: "",
            }),
        });
        let tap = ServeTap {
            live: Arc::clone(&live),
            rows: rows_tx,
            events: events_tx,
            stop,
            frames: 0,
        };
        (live, tap)
    }

    fn lock(&self) -> MutexGuard<'_, History> {
        // A panic while holding it leaves plain data behind: keep serving it.
        self.history.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Moves what the tick queued into the history (I/O threads only).
    pub fn drain(&self) {
        let mut h = self.lock();
        self.drain_locked(&mut h);
    }

    fn drain_locked(&self, h: &mut History) {
        let History {
            rows_rx,
            events_rx,
            rows,
            first_seq,
            latest,
            events,
            ..
        } = h;
        rows_rx.drain_into(usize::MAX, |r| {
            if rows.len() == HISTORY_ROWS {
                rows.pop_front();
                *first_seq += 1;
            }
            rows.push_back(r);
            *latest = Some(r);
        });
        events_rx.drain_into(usize::MAX, |(t_s, e)| {
            let v = match e {
                RunEvent::Start => json!({ "t_s": t_s, "kind": "start" }),
                RunEvent::Stop { reason } => {
                    json!({ "t_s": t_s, "kind": "stop", "reason": reason })
                }
                RunEvent::FaultOpen { fault } | RunEvent::FaultClose { fault } => {
                    let (kind, target) = self.faults.get(fault).cloned().unwrap_or_default();
                    json!({
                        "t_s": t_s,
                        "kind": if matches!(e, RunEvent::FaultOpen { .. }) { "fault_open" } else { "fault_close" },
                        "fault": fault,
                        "fault_kind": kind,
                        "target": target,
                    })
                }
                RunEvent::CheckViolation { check } => json!({
                    "t_s": t_s,
                    "kind": "check_violation",
                    "check": check,
                    "name": self.checks.get(check).cloned().unwrap_or_default(),
                }),
            };
            if events.len() < HISTORY_EVENTS {
                events.push(v);
            }
        });
    }

    /// The run ended (its tap is gone): drains the rest, adds each check's verdict as an event
    /// and marks the streams complete.
    pub fn finish(&self, state: &'static str, end_t_s: f64, checks: &[CheckResult]) {
        let mut h = self.lock();
        self.drain_locked(&mut h);
        for c in checks {
            h.events.push(json!({
                "t_s": c.at_s.unwrap_or(end_t_s),
                "kind": "check",
                "name": c.name,
                "pass": c.pass,
                "measured": c.measured,
                "unit": c.unit,
                "limit": c.limit,
                "message": c.message,
            }));
        }
        h.events
            .push(json!({ "t_s": end_t_s, "kind": "end", "state": state }));
        h.end_state = state;
        h.done = true;
        // The producers are gone and everything is drained: free the rings' buffers (the run
        // stays in the registry for as long as the server runs).
        h.rows_rx = spsc_ring(1).1;
        h.events_rx = spsc_ring(1).1;
    }

    /// Frees the rows of an ended run (its streams then send only the latest values).
    pub fn forget_rows(&self) {
        let mut h = self.lock();
        if h.done && !h.rows.is_empty() {
            h.first_seq += h.rows.len() as u64;
            h.rows = VecDeque::new();
            h.rows_forgotten = true;
        }
    }

    /// The newest decimated sample.
    pub fn latest(&self) -> Option<Row> {
        let mut h = self.lock();
        self.drain_locked(&mut h);
        h.latest
    }

    /// Whether the run ended and its streams are complete; its end state.
    pub fn done(&self) -> Option<&'static str> {
        let h = self.lock();
        h.done.then_some(h.end_state)
    }

    /// Rows dropped in the tick because the I/O side fell behind.
    pub fn rows_dropped(&self) -> u64 {
        self.rows_dropped.load(Ordering::Relaxed)
    }

    /// Up to `max` rows from sequence number `*cursor` on, one at most every `1/hz` simulated
    /// seconds (`*next_t` is the earliest time of the next one), as the columns `cols`; advances
    /// both. Also returns whether the run is done and everything has been given.
    pub fn rows_since(
        &self,
        cursor: &mut u64,
        next_t: &mut f64,
        cols: &[usize],
        hz: u32,
        max: usize,
    ) -> (Batch, bool) {
        let mut h = self.lock();
        self.drain_locked(&mut h);
        let mut missed = 0;
        if *cursor < h.first_seq {
            missed = h.first_seq - *cursor;
            *cursor = h.first_seq;
        }
        let start = (*cursor - h.first_seq) as usize;
        let mut columns: Vec<Vec<f64>> = vec![Vec::new(); cols.len() + 1];
        let period = 1.0 / f64::from(hz.clamp(1, MAX_HZ));
        // Half a decimation step of slack, so 50 Hz takes every row despite rounding.
        let slack = DECIMATE_TICKS as f64 * 0.5e-3;
        let mut taken = 0;
        for r in h.rows.iter().skip(start) {
            if taken == max {
                break;
            }
            *cursor += 1;
            let t = r.t_s();
            if t + slack < *next_t {
                continue;
            }
            *next_t = t + period;
            columns[0].push(t);
            for (c, &col) in columns[1..].iter_mut().zip(cols) {
                c.push(r.0[col]);
            }
            taken += 1;
        }
        let complete = h.done && *cursor == h.first_seq + h.rows.len() as u64;
        (Batch { columns, missed }, complete)
    }

    /// Events from index `*cursor` on; advances it. Also returns whether the run is done and
    /// every event has been given.
    pub fn events_since(&self, cursor: &mut usize) -> (Vec<Value>, bool) {
        let mut h = self.lock();
        self.drain_locked(&mut h);
        let new: Vec<Value> = h.events.get(*cursor..).unwrap_or_default().to_vec();
        *cursor += new.len();
        (new, h.done && *cursor == h.events.len())
    }

    /// Records an operator's write as an event at the run's latest simulated time.
    pub fn note_override(&self, name: &str, value: Option<f64>) {
        let mut h = self.lock();
        self.drain_locked(&mut h);
        let t_s = h.latest.map_or(0.0, |r| r.t_s());
        if h.events.len() < HISTORY_EVENTS && !h.done {
            h.events
                .push(json!({ "t_s": t_s, "kind": "override", "signal": name, "value": value }));
        }
    }

    /// The scenario's faults: (kind name, target) in the file's order.
    pub fn faults(&self) -> &[(&'static str, Value)] {
        &self.faults
    }

    /// Fault `i` (from 0) switched by hand: `Some(true)` held active, `Some(false)` held
    /// inactive, `None` left to its window.
    pub fn fault_switch(&self, i: usize) -> Option<bool> {
        self.switches().forced(i)
    }

    /// Holds fault `i` (< [`FaultSwitches::MAX`], checked by the caller) active or inactive, or
    /// with `None` gives it back to its window.
    pub fn set_fault_switch(&self, i: usize, active: Option<bool>) {
        let bit = 1u64 << i;
        let (on, off) = match active {
            Some(true) => (true, false),
            Some(false) => (false, true),
            None => (false, false),
        };
        for (cell, set) in [(&self.fault_on, on), (&self.fault_off, off)] {
            if set {
                cell.fetch_or(bit, Ordering::Relaxed);
            } else {
                cell.fetch_and(!bit, Ordering::Relaxed);
            }
        }
    }

    fn switches(&self) -> FaultSwitches {
        FaultSwitches {
            on: self.fault_on.load(Ordering::Relaxed),
            off: self.fault_off.load(Ordering::Relaxed),
        }
    }

    /// The override of [`WRITABLE`]`[i]`.
    pub fn override_of(&self, i: usize) -> Option<f64> {
        let bits = self.overrides[i].load(Ordering::Relaxed);
        (bits != NO_OVERRIDE).then(|| f64::from_bits(bits))
    }

    /// Sets (or with `None` clears) the override of [`WRITABLE`]`[i]`; the value is finite and
    /// in range (checked by the caller).
    pub fn set_override(&self, i: usize, value: Option<f64>) {
        let bits = value.map_or(NO_OVERRIDE, f64::to_bits);
        self.overrides[i].store(bits, Ordering::Relaxed);
    }
}

/// The tap a serve worker hands to [`scenarios::runner::run_tapped`] (the real-time thread: to
/// [`scenarios::realtime_runner::run_realtime`]). Owned by the run's thread; see the module docs
/// for why nothing here waits.
pub struct ServeTap {
    live: Arc<Live>,
    rows: RingSender<Row>,
    events: RingSender<(f64, RunEvent)>,
    stop: Arc<AtomicBool>,
    frames: u64,
}

impl Drop for ServeTap {
    fn drop(&mut self) {
        self.live
            .rows_dropped
            .store(self.rows.dropped(), Ordering::Relaxed);
    }
}

impl RunTap for ServeTap {
    fn tick(&mut self, k: u64, x: &Sample) {
        if !k.is_multiple_of(DECIMATE_TICKS) {
            return;
        }
        let mut row = [f64::NAN; N_COLS];
        for (v, p) in row.iter_mut().zip(PLANT_SIGNALS) {
            *v = (p.get)(x);
        }
        row[COL_ENGINE] = engine_state_code(x.s.engine_state);
        row[COL_CLUTCH] = row_state_code(x.s.clutch);
        row[COL_SUN] = row_state_code(x.s.sun_brake);
        row[COL_RING] = row_state_code(x.s.ring_brake);
        row[COL_MODE] = driveline_mode(x.s.clutch, x.s.sun_brake, x.s.ring_brake);
        row[COL_AMBIENT] = self
            .live
            .override_of(1)
            .unwrap_or(self.live.ambient_default_c);
        row[COL_FRAMES] = self.frames as f64;
        self.rows.push_or_drop(Row(row));
    }

    fn frame(
        &mut self,
        _t_ns: u64,
        _frame: &io_adapters::CanFrame,
        origin: scenarios::tap::FrameOrigin,
    ) {
        // Frames on the bus; the bench's ports carry copies of them.
        if origin.port == 0 {
            self.frames += 1;
        }
    }

    fn event(&mut self, t_s: f64, event: RunEvent) {
        self.events.push_or_drop((t_s, event));
    }

    fn overrides(&mut self) -> Overrides {
        let l = &self.live;
        Overrides {
            grade_pct: l.override_of(0),
            ambient_c: l.override_of(1),
            battery_temp_c: l.override_of(2),
            motor_winding_temp_c: l.override_of(3),
            faults: l.switches(),
        }
    }

    fn stop_requested(&mut self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_rt::alloc_probe::CountingAllocator;

    #[global_allocator]
    static GLOBAL: CountingAllocator = CountingAllocator;

    fn scenario() -> Scenario {
        scenarios::scenario::parse(
            "x.toml",
            "name = \"x\"\n[drive]\ncycle = \"nedc\"\n",
            std::path::Path::new("."),
        )
        .unwrap()
    }

    #[test]
    fn the_tap_never_allocates_even_with_a_reader_draining_beside_it() {
        let (live, mut tap) = Live::new(&scenario(), Arc::new(AtomicBool::new(false)));
        live.set_override(0, Some(3.0));
        let done = Arc::new(AtomicBool::new(false));
        let reader = {
            let (live, done) = (Arc::clone(&live), Arc::clone(&done));
            std::thread::spawn(move || {
                let (mut cur, mut next) = (0, 0.0);
                while !done.load(Ordering::Relaxed) {
                    let _ = live.rows_since(&mut cur, &mut next, &[1, 2], 50, 1000);
                    live.set_override(2, Some(40.0));
                }
            })
        };
        let frame = io_adapters::CanFrame::standard(0x100, &[1, 2]);
        let mut x = Sample::default();
        let before = plant_rt::alloc_probe::calls_so_far();
        tap.event(0.0, RunEvent::Start);
        for k in 0..200_000u64 {
            x.s.t_s = (k + 1) as f64 * 1e-3;
            let ov = tap.overrides();
            assert_eq!(ov.grade_pct, Some(3.0));
            if k % 1000 == 0 {
                assert!(!tap.stop_requested());
                tap.event(x.s.t_s, RunEvent::FaultOpen { fault: 0 });
            }
            tap.frame(0, &frame, scenarios::tap::FrameOrigin::default());
            tap.tick(k, &x);
        }
        let allocations = plant_rt::alloc_probe::calls_so_far() - before;
        done.store(true, Ordering::Relaxed);
        reader.join().unwrap();
        assert_eq!(allocations, 0, "the tap allocated in the tick");
        drop(tap);
        live.drain();
        let row = live.latest().unwrap();
        assert_eq!(row.0[COL_FRAMES], (row.t_s() * 1e3).round());
        // Every decimated row is either held or counted as dropped (the ring never waits).
        let (b, _) = live.rows_since(&mut 0, &mut 0.0, &[], 50, usize::MAX);
        assert_eq!(b.columns[0].len() as u64 + live.rows_dropped(), 10_000);
    }

    #[test]
    fn signal_names_are_unique_and_writable_ones_are_readable() {
        let names: Vec<&str> = signals().map(|s| s.1).collect();
        let mut sorted = names.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), names.len());
        for w in WRITABLE {
            assert!(column(w.name).is_some(), "{}", w.name);
        }
        assert_eq!(signals().count(), N_COLS);
    }

    #[test]
    fn closest_name_is_found() {
        let c = closest("batery_temp_c", signals().map(|s| s.1));
        assert_eq!(c, Some("battery_temp_c"));
        let c = closest("grade", WRITABLE.iter().map(|w| w.name));
        assert_eq!(c, Some("grade_pct"));
    }

    #[test]
    fn a_part_of_a_few_names_beats_edit_distance() {
        // By edit distance alone `speed` is nearest `gear`.
        let c = closest("speed", signals().map(|s| s.1));
        assert_eq!(c, Some("vehicle_speed_kmh"));
        let c = closest("soc", signals().map(|s| s.1));
        assert!(c.is_some_and(|n| n.contains("soc")), "{c:?}");
        // A part of many names says nothing: edit distance decides.
        let names = ["ab_1", "ab_2", "ab_3", "ab_4", "ab_5", "ab_6", "b"];
        assert_eq!(closest("ab", names.iter().copied()), Some("b"));
        assert_eq!(closest("ab", names[..5].iter().copied()), Some("ab_1"));
    }

    #[test]
    fn decimation_follows_hz_and_marks_completion() {
        let s = scenario();
        let (live, mut tap) = Live::new(&s, Arc::new(AtomicBool::new(false)));
        let mut x = Sample::default();
        for k in 0..1000u64 {
            x.s.t_s = (k + 1) as f64 * 1e-3;
            tap.tick(k, &x);
        }
        drop(tap);
        live.finish("finished", 1.0, &[]);
        let (mut cur, mut next) = (0, 0.0);
        let (b, done) = live.rows_since(&mut cur, &mut next, &[], 50, usize::MAX);
        assert_eq!(b.columns[0].len(), 50);
        assert!(done);
        let (mut cur, mut next) = (0, 0.0);
        let (b, _) = live.rows_since(&mut cur, &mut next, &[], 10, usize::MAX);
        assert_eq!(b.columns[0].len(), 10);
        let (ev, done) = live.events_since(&mut 0);
        assert_eq!(ev.last().unwrap()["kind"], "end");
        assert!(done);
    }

    #[test]
    fn overrides_reach_the_tap() {
        let s = scenario();
        let (live, mut tap) = Live::new(&s, Arc::new(AtomicBool::new(false)));
        assert_eq!(tap.overrides(), Overrides::default());
        live.set_override(2, Some(55.0));
        assert_eq!(tap.overrides().battery_temp_c, Some(55.0));
        live.set_override(2, None);
        assert_eq!(tap.overrides().battery_temp_c, None);
    }
}
