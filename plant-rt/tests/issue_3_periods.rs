//! Issue 3: task periods and phases are honoured, and tasks run in registration order.

use plant_rt::executive::{is_due, ExecError, ExecutiveBuilder, Task};

/// Ticks of the NEDC (1180 s at 1 ms).
const NEDC_TICKS: u64 = 1_180_000;
const LOG_TICKS: u64 = 250;

#[derive(Default)]
struct World {
    runs: [u64; 4],
    first_tick: [Option<u64>; 4],
    /// (tick, task id) for the first ticks, in the order the tasks ran.
    log: Vec<(u64, usize)>,
}

struct Periodic {
    id: usize,
    period: u32,
    phase: u32,
}

impl Task<World> for Periodic {
    fn name(&self) -> &str {
        "periodic"
    }
    fn period_ticks(&self) -> u32 {
        self.period
    }
    fn phase_ticks(&self) -> u32 {
        self.phase
    }
    fn step(&mut self, tick: u64, w: &mut World) {
        w.runs[self.id] += 1;
        w.first_tick[self.id].get_or_insert(tick);
        if tick < LOG_TICKS {
            w.log.push((tick, self.id));
        }
    }
}

#[test]
fn periods_and_phases_over_the_nedc() {
    let specs = [(100u32, 7u32), (1, 0), (10, 0), (10, 3)];
    let mut builder = ExecutiveBuilder::new(World {
        log: Vec::with_capacity(1024),
        ..World::default()
    })
    .end_tick(NEDC_TICKS);
    for (id, &(period, phase)) in specs.iter().enumerate() {
        builder = builder.task(Periodic { id, period, phase });
    }
    let mut exec = builder.build().unwrap();
    let summary = exec.run().unwrap();
    assert_eq!(summary.ticks_run, NEDC_TICKS);
    assert_eq!(summary.overruns, 0);
    let w = exec.world();

    // A 10 ms task runs exactly 118,000 times over 1,180,000 ticks, with or without a phase.
    assert_eq!(w.runs[2], 118_000);
    assert_eq!(w.runs[3], 118_000);
    assert_eq!(w.runs[1], NEDC_TICKS);
    assert_eq!(w.runs[0], 11_800);
    assert_eq!(w.first_tick, [Some(7), Some(0), Some(0), Some(3)]);

    // Exactly the predicted (tick, task) sequence: due tasks in registration order.
    let mut expected = Vec::new();
    for tick in 0..LOG_TICKS {
        for (id, &(period, phase)) in specs.iter().enumerate() {
            if is_due(period, phase, tick) {
                expected.push((tick, id));
            }
        }
    }
    assert_eq!(w.log, expected);
    assert!(w.log.contains(&(107, 0)) && !w.log.contains(&(100, 0)));
}

#[test]
fn zero_period_is_refused_with_the_task_name() {
    let err = ExecutiveBuilder::new(World::default())
        .task(Periodic {
            id: 0,
            period: 0,
            phase: 0,
        })
        .build()
        .err()
        .expect("a zero period must be refused");
    assert!(matches!(&err, ExecError::ZeroPeriod { task } if task == "periodic"));
    assert!(err.to_string().contains("periodic"));
}

#[test]
fn duration_is_rounded_to_whole_ticks() {
    let mut exec = ExecutiveBuilder::new(World::default())
        .tick_ns(500_000)
        .duration_s(1.5)
        .build()
        .unwrap();
    assert_eq!(exec.end_tick(), 3000);
    let s = exec.run().unwrap();
    assert_eq!(s.ticks_run, 3000);
    assert!((s.sim_time_s - 1.5).abs() < 1e-12);
    assert!(matches!(
        ExecutiveBuilder::new(World::default())
            .duration_s(-1.0)
            .build(),
        Err(ExecError::InvalidDuration { .. })
    ));
    assert!(matches!(
        ExecutiveBuilder::new(World::default()).tick_ns(0).build(),
        Err(ExecError::ZeroTick)
    ));
}

/// A task with a `preprocess` (read at registration): it runs at the start of each tick it is
/// due, before every task's `step`, even when the task is registered last.
struct Prefetching;

impl Task<World> for Prefetching {
    fn name(&self) -> &str {
        "prefetching"
    }
    fn period_ticks(&self) -> u32 {
        2
    }
    fn preprocesses(&self) -> bool {
        true
    }
    fn preprocess(&mut self, tick: u64, w: &mut World) {
        w.log.push((tick, 100));
    }
    fn step(&mut self, tick: u64, w: &mut World) {
        w.log.push((tick, 3));
    }
}

#[test]
fn preprocess_runs_first_in_the_ticks_its_task_is_due() {
    let mut exec = ExecutiveBuilder::new(World::default())
        .task(Periodic {
            id: 0,
            period: 1,
            phase: 0,
        })
        .task(Prefetching)
        .end_tick(3)
        .build()
        .unwrap();
    exec.run().unwrap();
    assert_eq!(
        exec.into_world().log,
        vec![(0, 100), (0, 0), (0, 3), (1, 0), (2, 100), (2, 0), (2, 3)]
    );
}
