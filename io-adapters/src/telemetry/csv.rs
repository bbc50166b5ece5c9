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
    cols.extend(SIGNALS.iter().map(|s| header_cell(s.name, s.unit)));
    cols
}

/// One header cell: `name [unit]`, or `name` alone when the signal has no unit (codes). The
/// loggers' CSV and `bench run`'s `telemetry.csv` both use it.
pub fn header_cell(name: &str, unit: &str) -> String {
    if unit.is_empty() {
        name.to_owned()
    } else {
        format!("{name} [{unit}]")
    }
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

    /// One line: the shortest decimal that reads back as the same `f64`; a value that is not
    /// finite (NaN: no such quantity, e.g. no BMS) as an empty cell, as in `telemetry.csv`.
    pub fn write_sample(&mut self, s: &TelemetrySample) -> io::Result<()> {
        write!(self.out, "{},{},{}", s.seq, s.wall_ns, s.t_s)?;
        for sig in SIGNALS {
            let v = (sig.get)(s);
            if v.is_finite() {
                write!(self.out, ",{v}")?;
            } else {
                write!(self.out, ",")?;
            }
        }
        writeln!(self.out)
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
