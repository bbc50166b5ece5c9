//! Clocks: lockstep (virtual time) and real-time (absolute deadlines on CLOCK_MONOTONIC), and the
//! process settings a real-time run asks for (timer slack, SCHED_FIFO, mlockall, CPU pinning).

use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

/// How the executive paces its ticks. The tick code is the same in both modes.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Clock {
    /// Virtual time: ticks run back to back, as fast as the CPU allows; bit-for-bit reproducible.
    /// Never overruns, never sleeps. The default.
    #[default]
    Lockstep,
    /// Wall time: tick `k` starts at the absolute deadline `t0 + k * tick_ns` on CLOCK_MONOTONIC.
    RealTime(RtConfig),
}

/// Settings of a real-time run. Each one that the process is not permitted to apply (no
/// CAP_SYS_NICE, a container, a memlock limit) is reported once through `tracing` and the run
/// goes on without it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtConfig {
    /// SCHED_FIFO priority (1..=99) for the executive's thread during the run. Default: `None`
    /// (normal scheduling).
    pub priority: Option<u8>,
    /// Pin the executive's thread to this CPU during the run, and move the process's other
    /// threads (telemetry I/O, log writers, sockets) off it for as long, as `isolcpus` would:
    /// a helper that wakes on the tick's CPU delays the tick. Default: `None`.
    pub cpu: Option<usize>,
    /// Busy-spin this many microseconds before each deadline instead of sleeping through it
    /// (trades CPU for wake-up latency). Default: 0.
    pub spin_us: u32,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` for the run (undone after it). Default: `false`.
    pub lock_memory: bool,
    /// Timer slack (`PR_SET_TIMERSLACK`) for the thread during the run, in ns. Default: 1.
    pub timer_slack_ns: u64,
    /// Keep the timing figures of every window of this many ms as well as the run's totals
    /// ([`RunSummary::timing_windows`](super::RunSummary::timing_windows)). At least one tick.
    /// Default: `None` (totals only).
    pub timing_window_ms: Option<u64>,
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            priority: None,
            cpu: None,
            spin_us: 0,
            lock_memory: false,
            timer_slack_ns: 1,
            timing_window_ms: None,
        }
    }
}

/// What a real-time run actually got from the operating system.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtReport {
    /// Timer slack was set to the configured value.
    pub timer_slack_set: bool,
    /// The SCHED_FIFO priority in force, if one was asked for and granted.
    pub sched_fifo_priority: Option<u8>,
    /// The CPU the thread was pinned to, if asked for and granted.
    pub pinned_cpu: Option<usize>,
    /// Other threads of the process moved off the pinned CPU for the run.
    #[serde(default)]
    pub threads_moved_off_cpu: usize,
    /// Memory was locked with `mlockall`.
    pub memory_locked: bool,
    /// The busy-spin tail before each deadline, in µs.
    pub spin_us: u32,
}

/// Now on CLOCK_MONOTONIC, in ns. Allocation-free (vDSO).
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// What lockstep ticks are timed with. A lockstep tick reads it once (its time runs from the
/// end of the previous tick), and on these virtual machines `clock_gettime` costs about 50 ns a
/// read, a tenth of a tick of the CAN loop; the CPU's time-stamp counter costs about 20 ns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum TickCounter {
    /// The time-stamp counter (`rdtsc`), where it is invariant (CPUID 0x8000_0007 EDX bit 8:
    /// constant rate in every power state) and the kernel's own clock source is `tsc` (so the
    /// kernel found it synchronised across CPUs). Counts are converted to ns by the rate
    /// measured against CLOCK_MONOTONIC over the run ([`TickCounter::ns_per_count`]).
    Tsc,
    /// CLOCK_MONOTONIC itself, in ns.
    Monotonic,
}

impl TickCounter {
    /// The time-stamp counter where it qualifies, else CLOCK_MONOTONIC (set-up; reads sysfs).
    pub(crate) fn detect() -> Self {
        if invariant_tsc() && kernel_clock_source_is_tsc() {
            TickCounter::Tsc
        } else {
            TickCounter::Monotonic
        }
    }

    /// The counter now.
    #[inline(always)]
    pub(crate) fn read(self) -> u64 {
        match self {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `rdtsc` has no preconditions; `detect` chose it only where it exists.
            TickCounter::Tsc => unsafe { core::arch::x86_64::_rdtsc() },
            #[cfg(not(target_arch = "x86_64"))]
            TickCounter::Tsc => monotonic_ns(),
            TickCounter::Monotonic => monotonic_ns(),
        }
    }

    /// Nanoseconds per count, from the counter and CLOCK_MONOTONIC read together at
    /// `(start_ns, start_count)`: 1 for CLOCK_MONOTONIC. For the time-stamp counter the rate is
    /// measured over the run, and over at least [`TSC_CALIBRATION_NS`] (a shorter run waits out
    /// the rest), so that the two clocks' read-out spread (tens of ns) is at most 1e-4 of it.
    pub(crate) fn ns_per_count(self, start_ns: u64, start_count: u64) -> f64 {
        if self == TickCounter::Monotonic {
            return 1.0;
        }
        let mut now_ns = monotonic_ns();
        while now_ns.saturating_sub(start_ns) < TSC_CALIBRATION_NS {
            std::hint::spin_loop();
            now_ns = monotonic_ns();
        }
        let counts = self.read().saturating_sub(start_count).max(1);
        (now_ns - start_ns) as f64 / counts as f64
    }
}

/// The shortest interval over which the time-stamp counter's rate is measured: 1 ms.
pub(crate) const TSC_CALIBRATION_NS: u64 = 1_000_000;

#[cfg(target_arch = "x86_64")]
fn invariant_tsc() -> bool {
    use core::arch::x86_64::__cpuid;
    // Leaf 0x8000_0000 gives the highest extended leaf: 0x8000_0007 is queried only where it
    // exists.
    __cpuid(0x8000_0000).eax >= 0x8000_0007 && __cpuid(0x8000_0007).edx & (1 << 8) != 0
}

#[cfg(not(target_arch = "x86_64"))]
fn invariant_tsc() -> bool {
    false
}

fn kernel_clock_source_is_tsc() -> bool {
    std::fs::read_to_string("/sys/devices/system/clocksource/clocksource0/current_clocksource")
        .is_ok_and(|s| s.trim() == "tsc")
}

/// Sleeps until `deadline_ns` on CLOCK_MONOTONIC (`clock_nanosleep` with TIMER_ABSTIME, resumed
/// after signals), the last `spin_ns` of it spinning on the clock. Returns the wake-up time in ns.
#[inline]
pub fn sleep_until_ns(deadline_ns: u64, spin_ns: u64) -> u64 {
    let sleep_to = deadline_ns.saturating_sub(spin_ns);
    let mut now = monotonic_ns();
    if now < sleep_to {
        let ts = libc::timespec {
            tv_sec: (sleep_to / 1_000_000_000) as libc::time_t,
            tv_nsec: (sleep_to % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with
            // TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            if rc != libc::EINTR {
                break;
            }
        }
        now = monotonic_ns();
    }
    while now < deadline_ns {
        std::hint::spin_loop();
        now = monotonic_ns();
    }
    now
}

static WARNED_SLACK: AtomicBool = AtomicBool::new(false);
static WARNED_FIFO: AtomicBool = AtomicBool::new(false);
static WARNED_PIN: AtomicBool = AtomicBool::new(false);
static WARNED_MLOCK: AtomicBool = AtomicBool::new(false);

/// Logs a warning the first time in the process only.
fn warn_once(flag: &AtomicBool, what: &str, err: std::io::Error) {
    if !flag.swap(true, Ordering::Relaxed) {
        tracing::warn!("real-time: {what} not applied ({err}); running without it");
    }
}

/// Applies an [`RtConfig`] to the calling thread and undoes it on drop.
pub(crate) struct RtGuard {
    report: RtReport,
    old_slack_ns: Option<u64>,
    old_sched: Option<(libc::c_int, libc::sched_param)>,
    old_affinity: Option<libc::cpu_set_t>,
    /// Threads moved off the pinned CPU, with the affinity each had.
    moved_threads: Vec<(libc::pid_t, libc::cpu_set_t)>,
}

/// Moves every other thread of the process off `cpu` (threads allowed only on `cpu` stay) and
/// returns each moved thread with the affinity it had. Threads they start later inherit the
/// narrower set. Set-up work: reads `/proc/self/task` and allocates, outside the tick.
fn move_other_threads_off(cpu: usize) -> Vec<(libc::pid_t, libc::cpu_set_t)> {
    let size = std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: gettid takes no argument.
    let me = unsafe { libc::gettid() };
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    let mut moved = Vec::new();
    for tid in tasks
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse().ok())
    {
        if tid == me {
            continue;
        }
        // SAFETY: cpu_set_t is plain data; zeroed is the empty set; `cpu` < CPU_SETSIZE
        // (checked by the caller); the pointers and size are valid.
        unsafe {
            let mut old: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(tid, size, &mut old) != 0 || !libc::CPU_ISSET(cpu, &old) {
                continue;
            }
            let mut narrower = old;
            libc::CPU_CLR(cpu, &mut narrower);
            if libc::CPU_COUNT(&narrower) == 0 {
                continue;
            }
            if libc::sched_setaffinity(tid, size, &narrower) == 0 {
                moved.push((tid, old));
            }
        }
    }
    moved
}

impl RtGuard {
    /// Applies what is permitted, says once what is not.
    pub(crate) fn apply(cfg: &RtConfig) -> Self {
        let mut report = RtReport {
            spin_us: cfg.spin_us,
            ..RtReport::default()
        };
        let mut guard_old_slack = None;
        // Timer slack: per thread, always permitted on Linux.
        // SAFETY: PR_GET_TIMERSLACK takes no pointer argument.
        let old = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
        // SAFETY: PR_SET_TIMERSLACK takes the slack in ns as an unsigned long.
        let rc = unsafe {
            libc::prctl(
                libc::PR_SET_TIMERSLACK,
                cfg.timer_slack_ns.max(1) as libc::c_ulong,
                0,
                0,
                0,
            )
        };
        if rc == 0 {
            report.timer_slack_set = true;
            if old > 0 {
                guard_old_slack = Some(old as u64);
            }
        } else {
            warn_once(
                &WARNED_SLACK,
                "PR_SET_TIMERSLACK",
                std::io::Error::last_os_error(),
            );
        }

        let mut old_affinity = None;
        let mut moved_threads = Vec::new();
        if let Some(cpu) = cfg.cpu {
            // SAFETY: cpu_set_t is plain data; zeroed is the empty set.
            let mut old_set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
            // SAFETY: valid pointer and size for the calling thread (pid 0).
            let got = unsafe {
                libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut old_set)
            } == 0;
            let rc = if cpu < libc::CPU_SETSIZE as usize {
                // SAFETY: as above; CPU_SET is bounds-checked against CPU_SETSIZE here.
                unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(cpu, &mut set);
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
                }
            } else {
                -1
            };
            if rc == 0 {
                report.pinned_cpu = Some(cpu);
                if got {
                    old_affinity = Some(old_set);
                }
                moved_threads = move_other_threads_off(cpu);
                report.threads_moved_off_cpu = moved_threads.len();
            } else {
                let err = if cpu < libc::CPU_SETSIZE as usize {
                    std::io::Error::last_os_error()
                } else {
                    std::io::Error::from_raw_os_error(libc::EINVAL)
                };
                warn_once(&WARNED_PIN, &format!("pinning to CPU {cpu}"), err);
            }
        }

        let mut old_sched = None;
        if let Some(prio) = cfg.priority {
            // SAFETY: pid 0 is the calling thread; `param` is valid.
            unsafe {
                let old_policy = libc::sched_getscheduler(0);
                let mut old_param: libc::sched_param = std::mem::zeroed();
                let got = old_policy >= 0 && libc::sched_getparam(0, &mut old_param) == 0;
                let param = libc::sched_param {
                    sched_priority: libc::c_int::from(prio.clamp(1, 99)),
                };
                if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 {
                    report.sched_fifo_priority = Some(prio.clamp(1, 99));
                    if got {
                        old_sched = Some((old_policy, old_param));
                    }
                } else {
                    warn_once(
                        &WARNED_FIFO,
                        &format!(
                            "SCHED_FIFO priority {prio} (needs CAP_SYS_NICE or an rtprio limit)"
                        ),
                        std::io::Error::last_os_error(),
                    );
                }
            }
        }

        if cfg.lock_memory {
            // SAFETY: mlockall takes flags only.
            if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
                report.memory_locked = true;
            } else {
                warn_once(
                    &WARNED_MLOCK,
                    "mlockall (needs CAP_IPC_LOCK or a memlock limit)",
                    std::io::Error::last_os_error(),
                );
            }
        }

        tracing::debug!(?report, "real-time settings applied");
        Self {
            report,
            old_slack_ns: guard_old_slack,
            old_sched,
            old_affinity,
            moved_threads,
        }
    }

    /// What was granted.
    pub(crate) fn report(&self) -> &RtReport {
        &self.report
    }
}

impl Drop for RtGuard {
    fn drop(&mut self) {
        // SAFETY: each call restores a value read from the OS for the calling thread.
        unsafe {
            if self.report.memory_locked {
                libc::munlockall();
            }
            if let Some((policy, param)) = self.old_sched {
                libc::sched_setscheduler(0, policy, &param);
            }
            if let Some(set) = self.old_affinity {
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
            }
            // A thread that ended meanwhile fails with ESRCH, harmlessly.
            for (tid, set) in &self.moved_threads {
                libc::sched_setaffinity(*tid, std::mem::size_of::<libc::cpu_set_t>(), set);
            }
            if let Some(slack) = self.old_slack_ns {
                libc::prctl(libc::PR_SET_TIMERSLACK, slack as libc::c_ulong, 0, 0, 0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleep_until_never_wakes_early() {
        let t0 = monotonic_ns();
        for i in 1..=5u64 {
            let deadline = t0 + i * 200_000;
            let woke = sleep_until_ns(deadline, if i % 2 == 0 { 50_000 } else { 0 });
            assert!(woke >= deadline, "woke {woke} before deadline {deadline}");
        }
        // A deadline in the past returns at once (no sleep), still not before it.
        assert!(sleep_until_ns(t0, 0) >= t0);
    }
}
