//! Runs a validated scenario on the CAN loop ([`CanLoop`]) in lockstep: the drive feeds the
//! driver of the PLANT node, the scenario's CAN faults act on the frames crossing the virtual
//! bus ([`FaultEngine`]), `over_temperature` acts on the plant, pack sensor faults
//! ([`SensorFaults`]) change what the PLANT node sends in PLANT_PackSense, contactor faults
//! ([`crate::runner::contact_fault`]) what the contacts do, a listen-only
//! monitor node records every frame on the bus (`can.log`, candump format) and feeds the bus checks
//! ([`CanEvaluator`]); the plant checks read the same [`Sample`] as on the direct loop, with
//! the BMS's own DCL/CCL as the limits.
//!
//! [`crate::runner::run`] chooses this loop when a scenario has a CAN fault or a bus check.

use io_adapters::dbc::Network;
use io_adapters::hcu::node::HcuTestSwitches;
use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::hybrid::{Environment, HybridInit};

use crate::can_checks::CanEvaluator;
use crate::can_loop::CanLoop;
use crate::checks::{Evaluator, RunEnd, Sample, ViolationWatch};
use crate::direct::TICK_S;
use crate::faults::{FaultEngine, SensorFaults};
use crate::report::ScenarioResult;
use crate::run_logs::RunLogs;
use crate::runner::{contact_fault, held_temperatures};
use crate::runner::{RunOutput, RunRecord};
use crate::scenario::{Clock, Pos, Scenario, ScenarioError, ScenarioErrors};
use crate::tap::{FaultWindows, FrameOrigin, RunEvent, RunTap, TickTiming};

/// Deliberate defects of the reference controllers, for negative-control tests only ("a check
/// must be able to fail"). [`Default`] is the reference controller as shipped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TestSwitches {
    /// HCU defects.
    pub hcu: HcuTestSwitches,
    /// The MCU's watchdog never trips.
    pub mcu_ignore_watchdog: bool,
    /// The MCU never discharges the DC link.
    pub mcu_no_active_discharge: bool,
    /// The ignition never reaches the devices: a `key_off` segment changes nothing.
    pub ignition_unwired: bool,
    /// The BMS forgets a weld over the key cycle (it precharges and closes again).
    pub bms_forgets_weld: bool,
}

/// The interface name in `can.log`.
pub const LOG_INTERFACE: &str = "can0";

fn runtime_error(s: &Scenario, message: String) -> ScenarioErrors {
    ScenarioErrors(vec![ScenarioError {
        file: s.file.clone(),
        pos: Pos::START,
        message,
        hint: "a bug in the bench: please report it with the scenario".into(),
    }])
}

/// Timing of a real-time run, for the result (lockstep runs have none).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunTiming {
    /// Ticks whose deadline passed before they could start.
    pub overruns: u64,
}

/// How a real-time tick started (see [`CanRun::tick`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RtTickStart {
    /// Wake-up minus deadline, ns.
    pub wake_latency_ns: u64,
    /// Wake-up time, CLOCK_MONOTONIC ns.
    pub wake_ns: u64,
    /// Overruns so far.
    pub overruns: u64,
}

/// A scenario on the CAN loop, tick by tick: the state both clocks share. The lockstep runner
/// ([`run_can`]) calls [`CanRun::tick`] in a plain loop; the real-time runner
/// ([`crate::realtime_runner`]) calls the same method from an executive task. `tick` writes into
/// the buffers reserved in [`CanRun::new`], and hands `can.log` and `faults.log` to a writer
/// thread ([`RunLogs`]).
pub struct CanRun<'s> {
    s: &'s Scenario,
    /// The loop.
    pub sim: CanLoop,
    env: Environment,
    src: crate::drive::DriveSource<'s>,
    cycle: Option<&'s crate::cycles::DriveCycle>,
    /// Ticks of the scenario's time bound.
    pub max_ticks: u64,
    evals: Vec<Option<Evaluator>>,
    bus_evals: Vec<Option<CanEvaluator>>,
    violations: ViolationWatch,
    /// Telemetry rows, ticks run, top speed and the last tick's sample.
    record: RunRecord,
    /// `can.log` and `faults.log`, written off the tick.
    logs: RunLogs,
    windows: FaultWindows,
    sensor_faults: SensorFaults,
    /// The scenario has a `contactor_open` or `contactor_welded` fault.
    contact_faults: bool,
    external: Vec<usize>,
    /// Test switch: the ignition never reaches the devices.
    ignition_unwired: bool,
}

impl<'s> CanRun<'s> {
    /// Sets up `s` on the CAN loop with the reference controllers broken as `switches` says
    /// (`TestSwitches::default()` for a real run).
    pub fn new(s: &'s Scenario, switches: TestSwitches) -> Result<Self, ScenarioErrors> {
        let net = Network::minibus().map_err(|e| runtime_error(s, e.to_string()))?;
        let init = HybridInit {
            soc: s.initial.soc,
            battery_temp_c: s.initial.battery_temp_c,
            ..HybridInit::default()
        };
        let mut sim = CanLoop::new(s.params.clone(), init, StrategyParams::default())
            .map_err(|e| runtime_error(s, e.to_string()))?;
        sim.attach_monitor()
            .map_err(|e| runtime_error(s, e.to_string()))?;
        let engine = FaultEngine::new(&s.faults, &net, s.seed).map_err(|e| runtime_error(s, e))?;
        sim.faults = Some(engine);
        sim.hcu.set_test_switches(switches.hcu);
        sim.mcu
            .set_ignore_watchdog_for_test(switches.mcu_ignore_watchdog);
        sim.mcu
            .set_no_active_discharge_for_test(switches.mcu_no_active_discharge);
        sim.bms.set_forget_weld_for_test(switches.bms_forgets_weld);
        // A key-on restarts the devices as set up here, test switches included.
        sim.keep_power_on_image(s.drive.key_off_count());

        let env = Environment {
            grade_pct: 0.0,
            ambient_c: s.initial.ambient_c,
        };
        let src = s.drive.source();
        let cycle = s.drive.cycle();
        let max_s = s
            .max_duration_s()
            .expect("validation guarantees a time bound");
        let max_ticks = (max_s / TICK_S).round() as u64;
        let mut evals: Vec<Option<Evaluator>> = Vec::new();
        let mut bus_evals: Vec<Option<CanEvaluator>> = Vec::new();
        for c in &s.checks {
            match CanEvaluator::new(c, &s.faults, &net) {
                Some(e) => {
                    bus_evals.push(Some(e));
                    evals.push(None);
                }
                None => {
                    bus_evals.push(None);
                    evals.push(Some(Evaluator::new(c)));
                }
            }
        }
        let logs = RunLogs::spawn(
            LOG_INTERFACE,
            s.faults.iter().map(|f| f.kind.name()).collect(),
            // About 40 bytes a tick, at most 256 MB up front: the writer thread grows it beyond
            // (off the tick), so a long run does not ask for its whole log before it starts.
            (max_ticks as usize).saturating_mul(40).min(256 << 20),
        )
        .map_err(|e| runtime_error(s, format!("cannot start the can.log writer: {e}")))?;
        let first = Sample {
            s: *sim.plant.sensors(),
            ..Sample::default()
        };
        let record = RunRecord::new(s, max_ticks, sim.plant.battery().soc(), first);
        Ok(CanRun {
            s,
            sim,
            env,
            src,
            cycle,
            max_ticks,
            violations: ViolationWatch::new(evals.len()),
            evals,
            bus_evals,
            record,
            logs,
            windows: FaultWindows::new(s.faults.len()),
            sensor_faults: SensorFaults::new(&s.faults),
            contact_faults: s.faults.iter().any(|f| f.kind.is_contactor()),
            external: Vec::new(),
            ignition_unwired: switches.ignition_unwired,
        })
    }

    /// Makes the devices `nodes` (indices of [`crate::can_loop::NODE_NAMES`]) external: their
    /// emulation is not stepped and [`Sample::external_silent_ms`] watches them.
    pub fn set_external(&mut self, nodes: &[usize]) {
        for &n in nodes {
            self.sim.set_external(n, true);
        }
        self.external = nodes.to_vec();
    }

    /// Real-time runs: `can.log` entries the writer has no room for are dropped and counted,
    /// never waited for in the tick.
    pub(crate) fn never_wait_for_the_logs(&mut self) {
        self.logs.drop_when_full();
    }

    /// Entries of `can.log` and `faults.log` dropped so far because the writer had no room
    /// (real-time runs only; lockstep ones wait).
    pub fn log_entries_lost(&self) -> u64 {
        self.logs.lost()
    }

    /// The last tick's sample (before the first tick: the initial state).
    pub fn sample(&self) -> &Sample {
        &self.record.last
    }

    /// Ticks run so far.
    pub fn ticks(&self) -> u64 {
        self.record.ticks
    }

    /// Inside a tick, after the bus step: the longest any external device has gone without a
    /// frame on the ports, ms (from the start of the run when it never sent one); the tick being
    /// run counts.
    fn external_silent_ms(&self) -> f64 {
        let now_ns = (self.record.ticks + 1) * 1_000_000;
        self.external
            .iter()
            .map(|&n| {
                let last = self.sim.external_last_ns(n).unwrap_or(0);
                now_ns.saturating_sub(last) as f64 * 1e-6
            })
            .fold(0.0, f64::max)
    }

    /// Replays a candump log onto the bus at its recorded times (the first entry at t = 0; CAN
    /// FD and error frames are skipped). Set-up; returns the frames it will replay.
    pub fn set_replay(
        &mut self,
        entries: &[io_adapters::candump::LogEntry],
    ) -> Result<usize, ScenarioErrors> {
        let t0 = entries.iter().map(|e| e.t_ns).min().unwrap_or(0);
        let frames: Vec<(u64, io_adapters::CanFrame)> = entries
            .iter()
            .filter_map(|e| {
                e.classic()
                    .ok()
                    .filter(|f| !f.error)
                    .map(|f| (e.t_ns - t0, f))
            })
            .collect();
        let n = frames.len();
        self.sim
            .attach_replay(frames)
            .map_err(|e| runtime_error(self.s, e.to_string()))?;
        Ok(n)
    }

    /// Before the first tick: the start event.
    pub fn start(&mut self, tap: &mut dyn RunTap) {
        tap.event(0.0, RunEvent::Start);
    }

    /// Tick `k` (the `k`-th tick run: simulated time `k` ms). `Some(reason)` when the run ends
    /// here (`drive finished` before stepping, `end condition` after).
    ///
    /// Real-time runs pass `rt`, the tick's wake-up latency, wake-up time (CLOCK_MONOTONIC) and
    /// overruns so far: the tap gets them with [`RunTap::tick_timing`] just before
    /// [`RunTap::tick`], the execution time measured from the wake-up to that moment (all of
    /// the tick's bus, device and plant work).
    pub fn tick(
        &mut self,
        k: u64,
        tap: &mut dyn RunTap,
        rt: Option<RtTickStart>,
    ) -> Option<&'static str> {
        tap.tick_start(k);
        let s = self.s;
        let sim = &mut self.sim;
        let t = k as f64 * TICK_S;
        let ov = tap.overrides();
        self.windows.update(t, &s.faults, ov.faults, tap);
        if let Some(fe) = sim.faults.as_mut() {
            fe.switch(ov.faults);
        }
        let before = *sim.plant.sensors();
        let d = self.src.tick(t, before.vehicle_speed_m_s);
        if d.finished {
            return Some("drive finished");
        }
        let src = &self.src;
        self.env.grade_pct = ov
            .grade_pct
            .unwrap_or_else(|| src.grade_pct(t, before.distance_m));
        self.env.ambient_c = ov.ambient_c.unwrap_or(s.initial.ambient_c);
        let (winding_c, battery_c) = held_temperatures(&s.faults, &ov, t);
        sim.plant.hold_temperatures(winding_c, battery_c);
        if !self.sensor_faults.is_empty() {
            // What the PLANT node reads from the pack sensors at this tick.
            let o = self.sensor_faults.apply(
                t,
                before.battery_current_a,
                before.battery_temp_c,
                ov.faults,
            );
            sim.plant_node.set_sensor_override(o);
        }
        if self.contact_faults {
            let fault = contact_fault(&s.faults, ov.faults, t);
            sim.plant_node.set_contact_fault(fault);
        }
        sim.set_ignition(d.ignition || self.ignition_unwired);
        sim.step(d.input, &self.env);
        // The state the step ends in is held when the fault is open at the step's end (a window
        // from 10 s holds the state at 10.000 s, the sample the check window from 10 s sees).
        let (winding_c, battery_c) = held_temperatures(&s.faults, &ov, sim.plant.sensors().t_s);
        sim.plant.hold_temperatures(winding_c, battery_c);
        let (seen_frames, mut faults) = sim.seen_with_faults();
        for seen in seen_frames {
            let ts = seen.t_ns as f64 * 1e-9;
            let fault_injected = faults
                .as_mut()
                .is_some_and(|fe| fe.take_mark(seen.t_ns, &seen.frame));
            let origin = FrameOrigin {
                fault_injected,
                ..FrameOrigin::default()
            };
            tap.frame(seen.t_ns, &seen.frame, origin);
            for e in self.bus_evals.iter_mut().flatten() {
                e.observe_frame(ts, &seen.frame);
            }
            self.logs.frame(seen.t_ns, &seen.frame);
        }
        sim.clear_seen();
        if let Some(gw) = sim.gateway.as_mut() {
            let t_ns = k * 1_000_000;
            for p in gw.port_frames() {
                let origin = FrameOrigin {
                    port: u8::try_from(p.port + 1).unwrap_or(u8::MAX),
                    rx: p.rx,
                    fault_injected: false,
                };
                tap.frame(t_ns, &p.frame, origin);
            }
            gw.clear_port_frames();
        }
        if let Some(fe) = sim.faults.as_mut() {
            for touched in fe.touched() {
                self.logs.touched(
                    touched.t_ns,
                    &touched.frame,
                    touched.fault,
                    touched.action.log_text(),
                );
            }
            fe.clear_touched();
        }
        let silent_ms = self.external_silent_ms();
        let sim = &mut self.sim;
        let sensors = *sim.plant.sensors();
        let pedals = sim.pedals();
        let sensed = self.sensor_faults.apply(
            sensors.t_s,
            sensors.battery_current_a,
            sensors.battery_temp_c,
            ov.faults,
        );
        let sample = Sample {
            s: sensors,
            accelerator: pedals.accelerator,
            brake: pedals.brake,
            battery_current_sensed_a: sensed.pack_current_a.unwrap_or(sensors.battery_current_a),
            battery_temp_sensed_c: sensed.pack_temp_c.unwrap_or(sensors.battery_temp_c),
            discharge_limit_a: sim.bms.dcl_a(),
            charge_limit_a: sim.bms.ccl_a(),
            target_speed_m_s: d.target_m_s,
            fuel_kg: sim.plant.ledger().fuel_kg,
            bms_soc_estimate: sim.bms.soc_estimate().unwrap_or(f64::NAN),
            strategy: *sim.hcu.outputs(),
            external_silent_ms: silent_ms,
            ignition_off: !sim.ignition_on(),
        };
        let torque = sim.mcu.torque_output_nm();
        for (i, e) in self.evals.iter_mut().enumerate() {
            if let Some(e) = e {
                e.observe(&sample, self.cycle);
                self.violations.note(i, e, sensors.t_s, tap);
            }
        }
        for e in self.bus_evals.iter_mut().flatten() {
            e.observe_tick(sensors.t_s, torque);
        }
        if let Some(rt) = rt {
            let now_ns = plant_rt::executive::monotonic_ns();
            tap.tick_timing(
                k,
                TickTiming {
                    wake_latency_ns: rt.wake_latency_ns,
                    exec_ns: now_ns.saturating_sub(rt.wake_ns),
                    overruns: rt.overruns,
                    now_ns,
                },
            );
        }
        self.record
            .record(s, k, sample, tap)
            .then_some("end condition")
    }

    /// After the last tick: the stop event, the checks' verdicts and the output files.
    pub fn finish(
        mut self,
        end_reason: &'static str,
        timing: Option<RunTiming>,
        tap: &mut dyn RunTap,
    ) -> RunOutput {
        let overruns = timing.map_or(0, |t| t.overruns);
        let s = self.s;
        let sample = self.record.last;
        self.windows.close_all(sample.s.t_s, tap);
        tap.event(sample.s.t_s, RunEvent::Stop { reason: end_reason });
        if let Some(lost) = self
            .sim
            .faults
            .as_ref()
            .map(|fe| fe.marks_lost())
            .filter(|&n| n > 0)
        {
            tracing::warn!(
                lost,
                "fault marks lost: some touched frames are not flagged in the telemetry"
            );
        }
        let fault_frames = self.fault_frames();
        let lost: u64 = fault_frames.iter().map(|f| f.lost).sum();
        if lost > 0 {
            // Once, after the run (the tick does not log): the frames are in faults.log as
            // `action=lost` and in result.json's `fault_frames`.
            tracing::warn!(
                lost,
                held_at_most = crate::faults::DELAY_SLOTS,
                "delay line full: frames a `delay` fault could not hold were lost"
            );
        }
        let short = self
            .sim
            .faults
            .as_ref()
            .map_or(0, |fe| fe.short_corruptions());
        if short > 0 {
            // Once, after the run (the tick does not log).
            tracing::warn!(
                frames = short,
                "corrupt: frames with fewer bits than the fault's `bits`; all of theirs were flipped"
            );
        }
        if self.sim.seen_lost() > 0 {
            tracing::warn!(
                lost = self.sim.seen_lost(),
                "bus monitor lost frames: can.log is incomplete"
            );
        }
        if self.logs.lost() > 0 {
            tracing::warn!(
                lost = self.logs.lost(),
                "the can.log writer fell behind: can.log and faults.log are incomplete"
            );
        }
        let ledger = *self.sim.plant.ledger();
        let end = RunEnd {
            last: sample,
            battery_chemical_j: ledger.battery_chemical_j,
            fuel_density_kg_l: s.params.engine.fuel_density_kg_l,
            fuel_lhv_j_kg: s.params.engine.fuel_lhv_j_kg,
            overruns,
            clock: if timing.is_some() {
                Clock::Realtime
            } else {
                Clock::Lockstep
            },
        };
        let checks: Vec<_> = self
            .evals
            .iter()
            .zip(&self.bus_evals)
            .map(|(e, b)| match (e, b) {
                (Some(e), _) => e.finish(&end),
                (None, Some(b)) => b.finish(sample.s.t_s),
                (None, None) => unreachable!("every check has one evaluator"),
            })
            .collect();
        let pass = checks.iter().all(|c| c.pass);
        let summary = self.record.summary(end_reason, ledger.fuel_kg, overruns);
        let mut result = ScenarioResult::new(s, summary, checks, pass);
        result.loop_kind = "can".into();
        result.fault_frames = fault_frames;
        let (can_log, fault_log) = self.logs.finish();
        RunOutput {
            result,
            telemetry_csv: self.record.csv(),
            can_log,
            fault_log,
        }
    }
}

impl CanRun<'_> {
    /// What each CAN fault of the scenario did, in the file's order.
    fn fault_frames(&self) -> Vec<crate::report::FaultFrames> {
        let Some(fe) = self.sim.faults.as_ref() else {
            return Vec::new();
        };
        self.s
            .faults
            .iter()
            .enumerate()
            .filter(|(_, f)| f.kind.is_can())
            .map(|(i, f)| crate::report::FaultFrames {
                fault: i + 1,
                kind: f.kind.name().into(),
                touched: fe.touched_by(i),
                lost: fe.lost_by(i),
            })
            .collect()
    }
}

/// Runs `s` on the CAN loop in lockstep with the reference controllers broken as `switches`
/// says (`TestSwitches::default()` for a real run). The caller has checked
/// [`crate::runner::refusals`].
pub fn run_can(
    s: &Scenario,
    switches: TestSwitches,
    progress: &(dyn Fn(f64) + Sync),
    tap: &mut dyn RunTap,
) -> Result<RunOutput, ScenarioErrors> {
    run_can_replay(s, switches, &[], progress, tap)
}

/// [`run_can`] with a candump log replayed onto the bus at its recorded times (`--replay`;
/// empty: nothing replayed).
pub fn run_can_replay(
    s: &Scenario,
    switches: TestSwitches,
    replay: &[io_adapters::candump::LogEntry],
    progress: &(dyn Fn(f64) + Sync),
    tap: &mut dyn RunTap,
) -> Result<RunOutput, ScenarioErrors> {
    let mut run = CanRun::new(s, switches)?;
    if !replay.is_empty() {
        run.set_replay(replay)?;
    }
    let max_ticks = run.max_ticks;
    let mut end_reason = "time";
    run.start(tap);
    for k in 0..max_ticks {
        if k % 1000 == 0 && tap.stop_requested() {
            end_reason = "stopped";
            break;
        }
        if let Some(reason) = run.tick(k, tap, None) {
            end_reason = reason;
            break;
        }
        if k % 20_000 == 0 {
            progress(k as f64 / max_ticks as f64);
        }
    }
    progress(1.0);
    Ok(run.finish(end_reason, None, tap))
}
