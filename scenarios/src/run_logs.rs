//! A CAN-loop run's `can.log` and `faults.log`, formatted and kept off the tick.
//!
//! The tick only copies each frame the bus monitor saw (and each frame a fault touched) into a
//! preallocated SPSC ring; a writer thread formats the candump lines and keeps the text. So the
//! tick never allocates however much the bus carries: a babbling node doubles the traffic, and
//! an external controller through socketcand may send 8,000 frames/s. (Before, the text grew in
//! the tick, and a long real-time run with heavy traffic reallocated and copied megabytes of it
//! inside a 1 ms tick.) In lockstep the formatting also runs beside the tick, on the other core.
//!
//! Lockstep runs wait for room in a full ring (nothing is lost); real-time runs never wait: they
//! drop the entry and count it, and the run warns that the file is incomplete.

use std::thread::JoinHandle;
use std::time::Duration;

use io_adapters::candump::{format_frame, CandumpWriter, LogFrame};
use io_adapters::CanFrame;
use plant_rt::executive::{spsc_ring, RingReceiver, RingSender};

/// Entries the ring holds: about 18 s of the minibus network's ~900 frames/s, 2 s of a
/// saturated 1 Mbit/s bus.
const RING_ENTRIES: usize = 16_384;

/// How long the writer sleeps when the ring is empty.
const IDLE_SLEEP: Duration = Duration::from_micros(200);

#[derive(Clone, Copy)]
enum LogEntry {
    /// A frame on the bus, at its bus time.
    Frame { t_ns: u64, frame: CanFrame },
    /// A frame a fault touched: the `faults.log` line.
    Touched {
        t_ns: u64,
        frame: CanFrame,
        fault: usize,
        action: &'static str,
    },
}

/// What the writer kept.
struct Written {
    can_log: Vec<u8>,
    fault_log: String,
}

/// The tick's handle on the run's logs. See the module documentation.
pub(crate) struct RunLogs {
    tx: RingSender<LogEntry>,
    writer: Option<JoinHandle<Written>>,
    lossless: bool,
}

impl RunLogs {
    /// Starts the writer for a run whose faults have the kind names `fault_kinds` (by index),
    /// with `interface` as the candump interface name, reserving `can_log_bytes` of text.
    /// Lossless (lockstep) until [`drop_when_full`](Self::drop_when_full).
    pub(crate) fn spawn(
        interface: &'static str,
        fault_kinds: Vec<&'static str>,
        can_log_bytes: usize,
    ) -> std::io::Result<Self> {
        let (mut tx, mut rx) = spsc_ring::<LogEntry>(RING_ENTRIES);
        // Touch every slot now, so that the tick's first lap does not take page faults.
        let empty = LogEntry::Frame {
            t_ns: 0,
            frame: CanFrame::standard(0, &[]),
        };
        while tx.push(empty).is_ok() {}
        rx.drain_into(usize::MAX, |_| {});
        let writer = std::thread::Builder::new()
            .name("run-logs".into())
            .spawn(move || write_until_closed(rx, interface, &fault_kinds, can_log_bytes))?;
        Ok(RunLogs {
            tx,
            writer: Some(writer),
            lossless: true,
        })
    }

    /// Real-time runs: a full ring drops the entry (counted) instead of waiting.
    pub(crate) fn drop_when_full(&mut self) {
        self.lossless = false;
    }

    /// `frame` was on the bus at `t_ns`: one `can.log` line.
    #[inline]
    pub(crate) fn frame(&mut self, t_ns: u64, frame: &CanFrame) {
        self.push(LogEntry::Frame {
            t_ns,
            frame: *frame,
        });
    }

    /// Fault `fault` did `action` to `frame` at `t_ns`: one `faults.log` line.
    pub(crate) fn touched(
        &mut self,
        t_ns: u64,
        frame: &CanFrame,
        fault: usize,
        action: &'static str,
    ) {
        self.push(LogEntry::Touched {
            t_ns,
            frame: *frame,
            fault,
            action,
        });
    }

    #[inline]
    fn push(&mut self, entry: LogEntry) {
        if self.lossless {
            self.tx.push_or_wait(entry);
        } else {
            self.tx.push_or_drop(entry);
        }
    }

    /// Entries dropped because the ring was full (real-time runs only).
    pub(crate) fn lost(&self) -> u64 {
        self.tx.dropped()
    }

    /// Waits for the writer to format everything queued; returns `can.log` and `faults.log`.
    pub(crate) fn finish(mut self) -> (Vec<u8>, String) {
        let writer = self.writer.take().expect("finish is called once");
        // Dropping the sender tells the writer that nothing more comes.
        drop(self);
        match writer.join() {
            Ok(w) => (w.can_log, w.fault_log),
            // The writer only formats into memory; if it panicked, say so in the files.
            Err(_) => (
                b"# the can.log writer failed\n".to_vec(),
                "# the faults.log writer failed\n".to_owned(),
            ),
        }
    }
}

fn write_until_closed(
    mut rx: RingReceiver<LogEntry>,
    interface: &'static str,
    fault_kinds: &[&'static str],
    can_log_bytes: usize,
) -> Written {
    use std::fmt::Write;
    let mut log = CandumpWriter::new(Vec::with_capacity(can_log_bytes));
    let mut fault_log = String::new();
    let mut line = Vec::with_capacity(64);
    loop {
        // Read before draining: everything queued before the sender left is drained below.
        let closed = rx.is_abandoned();
        let n = rx.drain_into(usize::MAX, |e| match e {
            LogEntry::Frame { t_ns, frame } => {
                // Writing into a Vec cannot fail; a frame the bus carried is valid.
                let _ = log.write_frame(t_ns, interface, &LogFrame::Classic(frame));
            }
            LogEntry::Touched {
                t_ns,
                frame,
                fault,
                action,
            } => {
                line.clear();
                let _ = format_frame(&mut line, &LogFrame::Classic(frame));
                let _ = writeln!(
                    fault_log,
                    "({}.{:06}) {interface} {} fault={} kind={} action={action}",
                    t_ns / 1_000_000_000,
                    (t_ns / 1_000) % 1_000_000,
                    String::from_utf8_lossy(&line),
                    fault + 1,
                    fault_kinds.get(fault).copied().unwrap_or("?"),
                );
            }
        });
        if closed && n == 0 {
            break;
        }
        if n == 0 {
            std::thread::sleep(IDLE_SLEEP);
        }
    }
    Written {
        can_log: log.into_inner(),
        fault_log,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn more_entries_than_the_ring_holds_are_all_written_in_order_when_lossless() {
        let mut logs = RunLogs::spawn("vcan0", vec!["drop"], 0).unwrap();
        let n = RING_ENTRIES as u64 * 3;
        for k in 0..n {
            let frame = CanFrame::standard(0x100, &k.to_le_bytes());
            logs.frame(k * 1000, &frame);
        }
        logs.touched(5_000_000, &CanFrame::standard(0x7, &[1]), 0, "dropped");
        let (can_log, fault_log) = logs.finish();
        let mut expected = CandumpWriter::new(Vec::new());
        for k in 0..n {
            let frame = CanFrame::standard(0x100, &k.to_le_bytes());
            expected
                .write_frame(k * 1000, "vcan0", &LogFrame::Classic(frame))
                .unwrap();
        }
        assert!(can_log == expected.into_inner(), "can.log differs");
        assert_eq!(
            fault_log,
            "(0.005000) vcan0 007#01 fault=1 kind=drop action=dropped\n"
        );
    }

    #[test]
    fn a_real_time_log_drops_and_counts_instead_of_waiting() {
        let mut logs = RunLogs::spawn("vcan0", Vec::new(), 0).unwrap();
        logs.drop_when_full();
        // Far more than the ring holds, faster than any writer: some are dropped, none waits.
        for k in 0..(RING_ENTRIES as u64 * 50) {
            logs.frame(k, &CanFrame::standard(0x1, &[]));
        }
        let lost = logs.lost();
        let (can_log, _) = logs.finish();
        let lines = can_log.iter().filter(|&&b| b == b'\n').count() as u64;
        assert_eq!(lines + lost, RING_ENTRIES as u64 * 50);
    }
}
