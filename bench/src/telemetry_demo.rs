//! `bench telemetry-demo` (hidden): the direct loop on the NEDC with one telemetry sample
//! published per tick and run start/stop events, so that the loggers can be tested end to end
//! before the CAN loop publishes telemetry itself.

use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::Context;
use io_adapters::dbc::{encode, MessageHandle, Network, SignalHandle};
use io_adapters::telemetry::{
    direction, fill_sample, wall_ns, BridgeCapacity, CanSample, EventKind, EventSample,
    TelemetryBridge, TelemetryConfig, TelemetryInputs, TickTiming,
};
use plant_rt::executive::{monotonic_ns, Clock, ExecutiveBuilder, RtConfig, Task};
use scenarios::cycles::DriveCycle;
use scenarios::direct::{CycleWorld, DirectLoopTask, TICK_S};

use crate::rt_args::stop_on_signals;

#[derive(clap::Args)]
pub struct Args {
    /// Simulated seconds to run.
    #[arg(long, value_name = "N", default_value_t = 5.0)]
    seconds: f64,
    /// Service name prefix (services PREFIX/telemetry, PREFIX/can, PREFIX/events).
    #[arg(long, value_name = "P", default_value = "minibus")]
    prefix: String,
    /// Run in lockstep (as fast as the CPU allows: a logger may lose samples) instead of at
    /// wall-clock 1 kHz.
    #[arg(long)]
    lockstep: bool,
}

/// The direct loop and the telemetry publisher as one task: it times the loop's step itself
/// (the executive keeps its timing statistics to itself).
struct PublishingLoop {
    publisher: TelemetryBridge,
    first_wake_ns: Option<u64>,
    last_tick: Option<u64>,
    overruns: u64,
    last_exec_us: f64,
    realtime: bool,
    published: u64,
    published_attempts: u64,
    motor_cmd: MessageHandle,
    motor_torque: SignalHandle,
    /// Set at stop: telemetry samples queued, and samples dropped because a ring was full.
    report: Arc<[AtomicU64; 2]>,
}

impl Task<CycleWorld> for PublishingLoop {
    fn name(&self) -> &str {
        "direct-loop+telemetry"
    }

    fn start(&mut self, _w: &mut CycleWorld) {
        self.publisher.publish_event(EventSample::new(
            0,
            EventKind::RunStart,
            0,
            "telemetry-demo nedc_100",
        ));
    }

    fn step(&mut self, tick: u64, w: &mut CycleWorld) {
        let t0 = monotonic_ns();
        let first = *self.first_wake_ns.get_or_insert(t0);
        if let Some(last) = self.last_tick {
            self.overruns += tick.saturating_sub(last + 1);
        }
        self.last_tick = Some(tick);
        DirectLoopTask.step(tick, w);
        let sim = &w.sim;
        let timing = TickTiming {
            // Relative to the first tick's wake-up (the executive's deadlines are its own).
            wake_latency_us: if self.realtime {
                (t0 as f64 - (first + tick * 1_000_000) as f64) * 1e-3
            } else {
                f64::NAN
            },
            exec_time_us: self.last_exec_us,
            overruns: self.overruns,
        };
        let limits = sim.limits;
        let sample = fill_sample(&TelemetryInputs {
            seq: self.published_attempts,
            wall_ns: wall_ns(),
            sensors: sim.plant.sensors(),
            strategy: sim.outputs(),
            mode: sim.mode(),
            pedals: sim.pedals(),
            cycle_target_m_s: w.cycle.speed_m_s(tick as f64 * TICK_S),
            bms: None,
            direct_loop_limits_a: (limits.discharge_a, limits.charge_a),
            wheel_radius_m: sim.plant.params().vehicle.wheel_radius_m,
            timing,
        });
        self.published_attempts += 1;
        self.published += u64::from(self.publisher.publish_telemetry(&sample));
        // Every 10 ms, the motor torque command as the HCU would send it (no protection bytes:
        // a sample frame for the CAN loggers, not a frame a device would accept).
        if tick.is_multiple_of(10) {
            let mut data = [0u8; 8];
            encode(
                &mut data,
                self.motor_torque,
                sim.outputs().command.motor_torque_nm,
            );
            let frame = self.motor_cmd.frame(&data);
            let mut c = CanSample::from_frame(tick * 1_000_000, 0, direction::TX, &frame);
            c.wall_ns = sample.wall_ns;
            self.publisher.publish_can(c);
        }
        self.last_exec_us = (monotonic_ns() - t0) as f64 * 1e-3;
    }

    fn stop(&mut self, w: &mut CycleWorld) {
        let t_ns = (w.sim.plant.sensors().t_s * 1e9) as u64;
        self.publisher.publish_event(EventSample::new(
            t_ns,
            EventKind::RunStop,
            0,
            "telemetry-demo",
        ));
        self.report[0].store(self.published, Ordering::Relaxed);
        self.report[1].store(self.publisher.dropped(), Ordering::Relaxed);
        tracing::info!(
            published = self.published,
            dropped = self.publisher.dropped(),
            "telemetry-demo stopped"
        );
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let stop = stop_on_signals()?;
    let cfg = TelemetryConfig::with_prefix(&args.prefix);
    // The tick queues samples; the bridge's I/O thread publishes them (iceoryx2 allocates per
    // loan, which must not happen in the tick).
    let publisher =
        TelemetryBridge::spawn(&cfg, BridgeCapacity::default()).context("setting up telemetry")?;
    let cleaned = publisher.cleaned_dead_nodes();
    let net = Network::minibus().context("loading the DBC")?;
    let cmd = net.message("HCU_MotorCmd").context("HCU_MotorCmd")?;
    let motor_torque = cmd.signal("MotorTorqueCmd").context("MotorTorqueCmd")?;
    let cycle = DriveCycle::named("nedc_100").expect("nedc_100 is a named cycle");
    let clock = if args.lockstep {
        Clock::Lockstep
    } else {
        Clock::RealTime(RtConfig {
            lock_memory: false,
            ..RtConfig::default()
        })
    };
    let report: Arc<[AtomicU64; 2]> = Arc::default();
    let mut exec = ExecutiveBuilder::new(CycleWorld::minibus(cycle))
        .task(PublishingLoop {
            publisher,
            first_wake_ns: None,
            last_tick: None,
            overruns: 0,
            last_exec_us: f64::NAN,
            realtime: !args.lockstep,
            published: 0,
            published_attempts: 0,
            motor_cmd: cmd.handle,
            motor_torque,
            report: report.clone(),
        })
        .clock(clock)
        .duration_s(args.seconds)
        .stop_handle(stop)
        .build()
        .context("building the executive")?;
    tracing::info!(prefix = %args.prefix, seconds = args.seconds, "telemetry-demo publishing");
    let summary = exec.run().context("telemetry-demo run")?;
    outln!(
        "{}",
        serde_json::json!({
            "ticks_run": summary.ticks_run,
            "ticks_skipped": summary.ticks_skipped,
            "overruns": summary.overruns,
            "cleaned_dead_nodes": cleaned,
            "published": report[0].load(Ordering::Relaxed),
            "dropped_in_ring": report[1].load(Ordering::Relaxed),
            "stop_reason": summary.stop_reason,
        })
    );
    Ok(ExitCode::SUCCESS)
}
