//! The hypervisor's share of our CPUs ("steal" in `/proc/stat`) during a real-time run, sampled
//! beside it, so that each timing window can say how much of its CPU the host took. On a virtual
//! machine most overruns come from there; a result that does not say so blames the bench.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use plant_rt::executive::{monotonic_ns, RunSummary, TimingWindow};

/// How often the sampler reads `/proc/stat`.
const SAMPLE_PERIOD: Duration = Duration::from_millis(250);

/// Steal and total jiffies of one CPU line of `/proc/stat`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CpuJiffies {
    pub steal: u64,
    pub total: u64,
}

/// One reading: its time on CLOCK_MONOTONIC and the `cpu` line (index 0) then `cpu0`, `cpu1`...
#[derive(Clone, Debug, PartialEq, Eq)]
struct Reading {
    monotonic_ns: u64,
    cpus: Vec<CpuJiffies>,
}

/// Parses the `cpu` lines of `/proc/stat`: all CPUs first, then each in order. Fields: user
/// nice system idle iowait irq softirq steal (guest time is inside user). `None` when a line
/// has fewer than eight numbers.
pub fn parse_proc_stat(text: &str) -> Option<Vec<CpuJiffies>> {
    let mut cpus = Vec::new();
    for line in text.lines().take_while(|l| l.starts_with("cpu")) {
        let fields: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .take(8)
            .map(|f| f.parse().ok())
            .collect::<Option<_>>()?;
        if fields.len() < 8 {
            return None;
        }
        cpus.push(CpuJiffies {
            steal: fields[7],
            total: fields.iter().sum(),
        });
    }
    (!cpus.is_empty()).then_some(cpus)
}

/// The readings of a finished sampler.
#[derive(Clone, Debug, Default)]
pub struct StealLog {
    readings: Vec<Reading>,
}

impl StealLog {
    /// The host's share of `cpu` (`None`: all CPUs) over `t0_ns .. t1_ns`, in %, measured
    /// between the readings that bracket it (the last at or before `t0_ns`, the first at or
    /// after `t1_ns`: a span up to 250 ms wider on each side). `None` when no reading brackets
    /// it or for an unknown CPU.
    pub fn steal_pct(&self, cpu: Option<usize>, t0_ns: u64, t1_ns: u64) -> Option<f64> {
        let index = cpu.map_or(0, |c| c + 1);
        let first = self
            .readings
            .iter()
            .rev()
            .find(|r| r.monotonic_ns <= t0_ns)?
            .cpus
            .get(index)?;
        let last = self
            .readings
            .iter()
            .find(|r| r.monotonic_ns >= t1_ns)?
            .cpus
            .get(index)?;
        let total = last.total.checked_sub(first.total)?;
        let steal = last.steal.checked_sub(first.steal)?;
        (total > 0).then(|| 100.0 * steal as f64 / total as f64)
    }
}

/// A thread that reads `/proc/stat` every 250 ms until finished.
pub struct StealSampler {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<StealLog>>,
}

impl StealSampler {
    /// Starts sampling; `None` (and a warning) where `/proc/stat` cannot be read.
    pub fn start() -> Option<Self> {
        if let Err(e) = read_now() {
            tracing::warn!("host steal not measured: /proc/stat: {e}");
            return None;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let stop_thread = stop.clone();
        let thread = std::thread::Builder::new()
            .name("host-steal".into())
            .spawn(move || {
                let mut log = StealLog::default();
                loop {
                    if let Ok(reading) = read_now() {
                        log.readings.push(reading);
                    }
                    if stop_thread.load(Ordering::Acquire) {
                        return log;
                    }
                    std::thread::sleep(SAMPLE_PERIOD);
                }
            })
            .ok()?;
        Some(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops the thread (after one last reading) and returns what it read.
    pub fn finish(mut self) -> StealLog {
        self.stop.store(true, Ordering::Release);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

fn read_now() -> std::io::Result<Reading> {
    let text = std::fs::read_to_string("/proc/stat")?;
    let cpus = parse_proc_stat(&text).ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidData, "no cpu lines parsed")
    })?;
    Ok(Reading {
        monotonic_ns: monotonic_ns(),
        cpus,
    })
}

/// One timing window and the host's steal during it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct WindowFigures {
    #[serde(flatten)]
    pub window: TimingWindow,
    /// The hypervisor's share of the tick's CPU in the window, % (`/proc/stat` steal); `None`
    /// where it was not measured.
    pub host_steal_pct: Option<f64>,
}

/// Windows whose host steal was under [`QUIET_STEAL_PCT`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct QuietWindows {
    /// The steal threshold, %.
    pub steal_below_pct: f64,
    /// Windows under it.
    pub windows: usize,
    /// Their ticks.
    pub ticks: u64,
    /// Their overruns.
    pub overruns: u64,
    /// The median of their wake-up latency p99s, us.
    pub wake_latency_us_p99_median: f64,
    /// Their largest wake-up latency, us.
    pub wake_latency_us_max: f64,
}

/// Steal below which a window counts as quiet, %.
pub const QUIET_STEAL_PCT: f64 = 1.0;

/// `summary`'s timing windows (asked for as `window_ms` each) with the host's steal of the
/// run's pinned CPU (all CPUs when not pinned) during each.
pub fn window_figures(
    summary: &RunSummary,
    steal: &StealLog,
    window_ms: u64,
) -> Vec<WindowFigures> {
    // Whole ticks per window, as the executive counts them.
    let window_ticks = window_ms.saturating_mul(1_000_000) / summary.tick_ns.max(1);
    let window_ns = window_ticks * summary.tick_ns;
    let cpu = summary.rt.as_ref().and_then(|r| r.pinned_cpu);
    summary
        .timing_windows
        .iter()
        .map(|w| WindowFigures {
            window: *w,
            host_steal_pct: steal.steal_pct(
                cpu,
                w.start_monotonic_ns,
                w.start_monotonic_ns + window_ns,
            ),
        })
        .collect()
}

/// The windows with under [`QUIET_STEAL_PCT`] steal, summed; `None` when there are none.
pub fn quiet_windows(windows: &[WindowFigures]) -> Option<QuietWindows> {
    let quiet: Vec<&TimingWindow> = windows
        .iter()
        .filter(|w| w.host_steal_pct.is_some_and(|s| s < QUIET_STEAL_PCT))
        .map(|w| &w.window)
        .collect();
    if quiet.is_empty() {
        return None;
    }
    let mut p99: Vec<u64> = quiet.iter().map(|w| w.wake_latency_ns_p99).collect();
    p99.sort_unstable();
    let median = if p99.len() % 2 == 1 {
        p99[p99.len() / 2] as f64
    } else {
        (p99[p99.len() / 2 - 1] + p99[p99.len() / 2]) as f64 / 2.0
    };
    Some(QuietWindows {
        steal_below_pct: QUIET_STEAL_PCT,
        windows: quiet.len(),
        ticks: quiet.iter().map(|w| w.ticks_run).sum(),
        overruns: quiet.iter().map(|w| w.overruns).sum(),
        wake_latency_us_p99_median: median * 1e-3,
        wake_latency_us_max: quiet
            .iter()
            .map(|w| w.wake_latency_ns_max)
            .max()
            .unwrap_or(0) as f64
            * 1e-3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const STAT: &str = "cpu  100 0 50 800 0 0 0 50 0 0\n\
                        cpu0 60 0 20 400 0 0 0 20 0 0\n\
                        cpu1 40 0 30 400 0 0 0 30 0 0\n\
                        intr 12345\n";

    #[test]
    fn parses_all_cpus_then_each() {
        let cpus = parse_proc_stat(STAT).unwrap();
        assert_eq!(cpus.len(), 3);
        assert_eq!(
            cpus[0],
            CpuJiffies {
                steal: 50,
                total: 1000
            }
        );
        assert_eq!(cpus[2].steal, 30);
        assert_eq!(cpus[2].total, 500);
        assert_eq!(parse_proc_stat("cpu 1 2 3\n"), None);
        assert_eq!(parse_proc_stat("intr 1\n"), None);
    }

    #[test]
    fn steal_between_the_readings_inside_the_window() {
        let reading = |t, steal1, total1| Reading {
            monotonic_ns: t,
            cpus: vec![
                CpuJiffies {
                    steal: steal1,
                    total: total1 * 2,
                },
                CpuJiffies::default(),
                CpuJiffies {
                    steal: steal1,
                    total: total1,
                },
            ],
        };
        let log = StealLog {
            readings: vec![
                reading(0, 0, 0),
                reading(10, 10, 100),
                reading(20, 30, 200),
                reading(30, 30, 300),
            ],
        };
        // cpu1 over 10..=20: 20 of 100 jiffies.
        assert_eq!(log.steal_pct(Some(1), 10, 20), Some(20.0));
        // all CPUs over 10..=30: 20 of 400.
        assert_eq!(log.steal_pct(None, 10, 30), Some(5.0));
        // A window between readings is measured over the readings around it: 10..=30.
        assert_eq!(log.steal_pct(Some(1), 15, 25), Some(10.0));
        // Past the last reading, or an unknown CPU: not measured.
        assert_eq!(log.steal_pct(Some(1), 15, 35), None);
        assert_eq!(log.steal_pct(Some(7), 0, 30), None);
    }

    #[test]
    fn the_sampler_reads_this_machine() {
        let sampler = StealSampler::start().expect("/proc/stat is readable on Linux");
        std::thread::sleep(Duration::from_millis(300));
        let log = sampler.finish();
        assert!(log.readings.len() >= 2, "{} readings", log.readings.len());
        let (t0, t1) = (
            log.readings[0].monotonic_ns,
            log.readings.last().unwrap().monotonic_ns,
        );
        let pct = log.steal_pct(None, t0, t1).unwrap();
        assert!((0.0..=100.0).contains(&pct), "{pct}");
    }

    fn window(p99_ns: u64, overruns: u64, steal: Option<f64>) -> WindowFigures {
        WindowFigures {
            window: TimingWindow {
                ticks_run: 1000 - overruns,
                overruns,
                wake_latency_ns_p99: p99_ns,
                wake_latency_ns_max: 10 * p99_ns,
                ..TimingWindow::default()
            },
            host_steal_pct: steal,
        }
    }

    #[test]
    fn quiet_windows_are_those_the_host_left_alone() {
        let windows = [
            window(40_000, 0, Some(0.0)),
            window(60_000, 2, Some(0.5)),
            window(900_000, 50, Some(12.0)),
            window(80_000, 1, None),
        ];
        let q = quiet_windows(&windows).unwrap();
        assert_eq!((q.windows, q.ticks, q.overruns), (2, 1998, 2));
        assert_eq!(q.wake_latency_us_p99_median, 50.0);
        assert_eq!(q.wake_latency_us_max, 600.0);
        assert!(quiet_windows(&windows[2..]).is_none());
    }
}
