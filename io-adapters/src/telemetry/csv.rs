//! CSV telemetry log: one header line with units, one line per sample.

use std::io::{self, Write};

use super::signals::{TelemetrySample, SIGNALS};

/// The header columns: `seq`, `wall_ns [ns]`, `t_s [s]`, then every [`SIGNALS`] entry as
/// `name [unit]` (`name` alone when the signal has no unit).
pub fn header_columns() -> Vec<String> {
    let mut cols = vec![
        "seq".to_owned(),
        "wall_ns [ns]".to_owned(),
        "t_s [s]".to_owned(),
    ];
    cols.extend(SIGNALS.iter().map(|s| {
        if s.unit.is_empty() {
            s.name.to_owned()
        } else {
            format!("{} [{}]", s.name, s.unit)
        }
    }));
    cols
}

/// Writes telemetry samples as CSV (wrap files in a `BufWriter`).
pub struct CsvWriter<W: Write> {
    out: W,
}

impl<W: Write> CsvWriter<W> {
    /// A writer onto `out`; writes the header line.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(out, "{}", header_columns().join(","))?;
        Ok(CsvWriter { out })
    }

    /// One line: the shortest decimal that reads back as the same `f64`; NaN as `NaN`.
    pub fn write_sample(&mut self, s: &TelemetrySample) -> io::Result<()> {
        write!(self.out, "{},{},{}", s.seq, s.wall_ns, s.t_s)?;
        for sig in SIGNALS {
            write!(self.out, ",{}", (sig.get)(s))?;
        }
        writeln!(self.out)
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
