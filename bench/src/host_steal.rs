//! The hypervisor's share of our CPUs ("steal" in `/proc/stat`) during a real-time run, sampled
//! beside it, so that each timing window can say how much of its CPU the host took. On a virtual
//! machine most overruns come from there; a result that does not say so blames the bench.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use plant_rt::executive::monotonic_ns;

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
}
