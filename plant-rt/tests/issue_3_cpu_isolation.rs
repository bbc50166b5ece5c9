//! Issue 3: a real-time run pinned to a CPU moves the process's other threads off that CPU for
//! its duration (a helper that wakes on the tick's CPU delays the tick), and gives them their
//! affinity back afterwards.

use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::{mpsc, Arc};

use plant_rt::executive::{Clock, ExecutiveBuilder, RtConfig, Task};

fn affinity(tid: libc::pid_t) -> Vec<usize> {
    // SAFETY: cpu_set_t is plain data; the pointer and size are valid.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        assert_eq!(
            libc::sched_getaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &mut set),
            0
        );
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

/// Reads the helper's affinity during the run.
struct Look {
    helper: libc::pid_t,
    seen: Arc<std::sync::Mutex<Option<Vec<usize>>>>,
}

impl Task<()> for Look {
    fn name(&self) -> &str {
        "look"
    }
    fn step(&mut self, _tick: u64, _w: &mut ()) {
        // The first tick that runs: on a loaded machine the `skip` policy may drop any given one.
        let mut seen = self.seen.lock().unwrap();
        if seen.is_none() {
            *seen = Some(affinity(self.helper));
        }
    }
}

#[test]
fn the_other_threads_leave_the_ticks_cpu_for_the_run_only() {
    // SAFETY: gettid takes no argument.
    let before = affinity(unsafe { libc::gettid() });
    assert!(
        before.len() >= 2,
        "needs two CPUs to move a thread off one: {before:?}"
    );
    let tick_cpu = *before.last().unwrap();
    let helper_tid = Arc::new(AtomicI32::new(0));
    let (done_tx, done_rx) = mpsc::channel::<()>();
    let helper = {
        let helper_tid = helper_tid.clone();
        std::thread::spawn(move || {
            // SAFETY: as above.
            helper_tid.store(unsafe { libc::gettid() }, Ordering::SeqCst);
            let _ = done_rx.recv();
        })
    };
    while helper_tid.load(Ordering::SeqCst) == 0 {
        std::thread::yield_now();
    }
    let tid = helper_tid.load(Ordering::SeqCst);
    let helper_before = affinity(tid);
    assert!(helper_before.contains(&tick_cpu));

    let seen = Arc::new(std::sync::Mutex::new(None));
    let summary = ExecutiveBuilder::new(())
        .clock(Clock::RealTime(RtConfig {
            cpu: Some(tick_cpu),
            ..RtConfig::default()
        }))
        .end_tick(20)
        .task(Look {
            helper: tid,
            seen: seen.clone(),
        })
        .build()
        .unwrap()
        .run()
        .unwrap();
    let rt = summary.rt.unwrap();
    assert_eq!(
        rt.pinned_cpu,
        Some(tick_cpu),
        "pinning must be granted here"
    );
    assert!(rt.threads_moved_off_cpu >= 1, "{rt:?}");
    let during = seen.lock().unwrap().clone().expect("the task looked");
    assert!(
        !during.contains(&tick_cpu) && !during.is_empty(),
        "helper on {during:?} during a run pinned to CPU {tick_cpu}"
    );
    assert_eq!(affinity(tid), helper_before, "restored after the run");
    done_tx.send(()).unwrap();
    helper.join().unwrap();
}
