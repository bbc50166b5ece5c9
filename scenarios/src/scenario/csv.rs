//! Drive cycles from CSV: a header `time_s,speed_kmh` or `time_s,speed_m_s`, then one
//! breakpoint a line (linear in between). Lines starting with `#` and blank lines are skipped.

use plant_rt::units::kmh_to_m_s;

use super::{Pos, ScenarioError};
use crate::cycles::DriveCycle;

fn err(file: &str, line: usize, column: usize, message: String, hint: &str) -> ScenarioError {
    ScenarioError {
        file: file.to_string(),
        pos: Pos { line, column },
        message,
        hint: hint.to_string(),
    }
}

/// Parses a CSV cycle; `file` names it in errors (line and column of the bad field).
/// A leading UTF-8 byte order mark (Excel writes one) is skipped.
pub fn parse_csv_cycle(file: &str, name: &str, text: &str) -> Result<DriveCycle, ScenarioError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let Some((hline, header)) = lines.next() else {
        return Err(err(
            file,
            1,
            1,
            "empty cycle file".into(),
            "start with the header `time_s,speed_kmh` or `time_s,speed_m_s`",
        ));
    };
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let factor = match cols.as_slice() {
        ["time_s", "speed_kmh"] => kmh_to_m_s(1.0),
        ["time_s", "speed_m_s"] => 1.0,
        _ => {
            return Err(err(
                file,
                hline,
                1,
                format!("header `{header}` does not state the columns and units"),
                "the header must be `time_s,speed_kmh` or `time_s,speed_m_s`",
            ))
        }
    };
    let mut points: Vec<(f64, f64)> = Vec::new();
    for (n, line) in lines {
        let mut fields = Vec::with_capacity(2);
        let mut col = 1;
        for f in line.split(',') {
            fields.push((col, f));
            col += f.chars().count() + 1;
        }
        if fields.len() != 2 {
            return Err(err(
                file,
                n,
                1,
                format!("expected 2 fields, found {}", fields.len()),
                "one breakpoint a line: time, speed",
            ));
        }
        let mut vals = [0.0; 2];
        for (k, (col, f)) in fields.iter().enumerate() {
            let lead = f.len() - f.trim_start().len();
            vals[k] = f.trim().parse::<f64>().map_err(|_| {
                err(
                    file,
                    n,
                    col + lead,
                    format!("`{}` is not a number", f.trim()),
                    "write a decimal number such as 12.5",
                )
            })?;
            if !vals[k].is_finite() {
                return Err(err(file, n, col + lead, "not a finite number".into(), ""));
            }
        }
        let (t, v) = (vals[0], vals[1]);
        if let Some(&(tp, _)) = points.last() {
            if t <= tp {
                return Err(err(
                    file,
                    n,
                    1,
                    format!("time {t} s does not increase (previous {tp} s)"),
                    "breakpoint times must increase strictly",
                ));
            }
        } else if t != 0.0 {
            return Err(err(
                file,
                n,
                1,
                format!("the first breakpoint is at {t} s"),
                "the cycle starts at time 0",
            ));
        }
        if v < 0.0 {
            let c = fields[1].0;
            return Err(err(
                file,
                n,
                c,
                format!("negative speed {v}"),
                "speeds are forward, >= 0",
            ));
        }
        points.push((t, v * factor));
    }
    if points.len() < 2 {
        return Err(err(
            file,
            hline,
            1,
            "a cycle needs at least two breakpoints".into(),
            "add lines `time, speed` after the header",
        ));
    }
    Ok(DriveCycle::from_points(name, &points))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_kmh_and_m_s() {
        let c = parse_csv_cycle("c.csv", "c", "# climb\ntime_s,speed_kmh\n0,0\n10, 36\n").unwrap();
        assert!((c.speed_m_s(10.0) - 10.0).abs() < 1e-12);
        assert!((c.speed_m_s(5.0) - 5.0).abs() < 1e-12);
        let c = parse_csv_cycle("c.csv", "c", "time_s,speed_m_s\n0,0\n10,10\n").unwrap();
        assert_eq!(c.duration_s(), 10.0);
    }

    #[test]
    fn a_leading_byte_order_mark_is_skipped() {
        let c =
            parse_csv_cycle("c.csv", "c", "\u{feff}time_s,speed_kmh\r\n0,0\r\n10,36\r\n").unwrap();
        assert_eq!(c.duration_s(), 10.0);
        // Columns on the first line count from after the mark.
        let e = parse_csv_cycle("c.csv", "c", "\u{feff}time_s,speed_kmh\n0,0\n5,x\n").unwrap_err();
        assert_eq!((e.pos.line, e.pos.column), (3, 3), "{e}");
    }

    #[test]
    fn bad_lines_name_line_and_column() {
        let e = parse_csv_cycle("c.csv", "c", "time_s,speed_kmh\n0,0\n5, x1\n").unwrap_err();
        assert_eq!((e.pos.line, e.pos.column), (3, 4), "{e}");
        assert!(
            e.to_string().starts_with("c.csv:3:4: `x1` is not a number"),
            "{e}"
        );
        let e = parse_csv_cycle("c.csv", "c", "time,speed\n0,0\n").unwrap_err();
        assert_eq!(e.pos.line, 1);
        assert!(e.hint.contains("speed_kmh"));
        let e = parse_csv_cycle("c.csv", "c", "time_s,speed_kmh\n0,0\n5,1\n5,2\n").unwrap_err();
        assert_eq!(e.pos.line, 4);
    }
}
