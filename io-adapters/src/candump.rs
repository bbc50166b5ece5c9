//! The can-utils `candump -l` log format: read and write.
//!
//! One frame per line, as `candump -l` (and `-L`, which is the same without the file) writes it:
//!
//! ```text
//! (1609779922.655421) can0 123#DEADBEEF        standard id: 3 hex digits
//! (1609779922.655500) can0 1BADC0DE#0102       extended id: 8 hex digits
//! (1609779922.655600) can0 123#R               remote frame (an optional DLC digit may follow)
//! (1609779922.655700) can0 20000004#0004000000000000   error frame (CAN_ERR_FLAG in the id)
//! (1609779922.655800) can0 123##1DEADBEEF      CAN FD: the nibble after `##` is the FD flags
//! ```
//!
//! Hex digits are written uppercase and read in either case. The bench runs classic CAN only: FD
//! lines are parsed (so a log taken on an FD bus reads without error) into [`LogFrame::Fd`], and
//! [`LogEntry::classic`] reports them as unsupported.

use std::io::{self, BufRead, Write};

use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};

/// SocketCAN's error-frame flag in the identifier word (`CAN_ERR_FLAG`).
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// The error class bits of an error frame's identifier (`CAN_ERR_MASK`).
pub const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;
/// Longest CAN FD payload.
pub const FD_MAX_LEN: usize = 64;
/// Longest interface name SocketCAN allows (`IFNAMSIZ - 1`).
pub const IFACE_MAX_LEN: usize = 15;

/// A CAN FD frame read from a log. The bench cannot put it on its bus, but it keeps it intact.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FdFrame {
    /// 11-bit or 29-bit identifier.
    pub id: u32,
    /// 29-bit identifier format.
    pub extended: bool,
    /// FD flags nibble (`CANFD_BRS` = 1, `CANFD_ESI` = 2, `CANFD_FDF` = 4).
    pub flags: u8,
    /// Payload length, 0..=64 (one of the FD lengths).
    pub len: u8,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; FD_MAX_LEN],
}

impl FdFrame {
    /// The payload bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }
}

/// A frame of a log line: classic CAN (data, remote or error frame) or CAN FD.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogFrame {
    /// A classic frame, as the bench uses it. Error frames have `error` set and the error class
    /// in `id` (without [`CAN_ERR_FLAG`]).
    Classic(CanFrame),
    /// A CAN FD frame (not supported by the bench's bus).
    Fd(FdFrame),
}

/// One line of a candump log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogEntry {
    /// Receive time in ns since the Unix epoch (the log has microsecond resolution).
    pub t_ns: u64,
    /// Interface name, e.g. `can0`.
    pub interface: String,
    /// The frame.
    pub frame: LogFrame,
}

impl LogEntry {
    /// A classic-CAN entry.
    pub fn new(t_ns: u64, interface: &str, frame: CanFrame) -> Self {
        LogEntry {
            t_ns,
            interface: interface.to_owned(),
            frame: LogFrame::Classic(frame),
        }
    }

    /// The classic frame, or [`CandumpError::FdUnsupported`] for a CAN FD frame.
    pub fn classic(&self) -> Result<CanFrame, CandumpError> {
        match self.frame {
            LogFrame::Classic(f) => Ok(f),
            LogFrame::Fd(_) => Err(CandumpError::FdUnsupported),
        }
    }
}

/// What was wrong with a log line or a frame to write.
#[derive(Debug, thiserror::Error)]
pub enum CandumpError {
    /// A line did not parse; `line` counts from 1.
    #[error("line {line}: {what}")]
    Parse {
        /// Line number, from 1.
        line: usize,
        /// What was wrong.
        what: &'static str,
    },
    /// A CAN FD frame where a classic frame is needed: the bench runs classic CAN only.
    #[error("CAN FD frames are not supported by the bench")]
    FdUnsupported,
    /// A frame that cannot be written (identifier out of range, DLC above 8).
    #[error("frame cannot be logged: {0}")]
    InvalidFrame(&'static str),
    /// Reading or writing the log failed.
    #[error("I/O error: {0}")]
    Io(#[from] io::Error),
    /// Reading line `line` (from 1) failed: not UTF-8 text, or not a file.
    #[error("line {line}: cannot read: {error}")]
    Read {
        /// Line number, from 1.
        line: usize,
        /// What the read reported.
        error: io::Error,
    },
}

const HEX: &[u8; 16] = b"0123456789ABCDEF";

fn push_hex(out: &mut Vec<u8>, value: u32, digits: u32) {
    for i in (0..digits).rev() {
        out.push(HEX[((value >> (4 * i)) & 0xF) as usize]);
    }
}

/// Formats the `ID#DATA` part of a line (what `cansend` takes) into `out`.
pub fn format_frame(out: &mut Vec<u8>, frame: &LogFrame) -> Result<(), CandumpError> {
    match frame {
        LogFrame::Classic(f) => {
            if f.len > 8 {
                return Err(CandumpError::InvalidFrame("DLC above 8"));
            }
            if f.error {
                push_hex(out, (f.id & CAN_ERR_MASK) | CAN_ERR_FLAG, 8);
            } else if f.extended {
                if f.id > EXTENDED_ID_MAX {
                    return Err(CandumpError::InvalidFrame("extended id above 0x1FFFFFFF"));
                }
                push_hex(out, f.id, 8);
            } else {
                if f.id > STANDARD_ID_MAX {
                    return Err(CandumpError::InvalidFrame("standard id above 0x7FF"));
                }
                push_hex(out, f.id, 3);
            }
            out.push(b'#');
            if f.rtr && !f.error {
                out.push(b'R');
                if f.len > 0 {
                    out.push(HEX[usize::from(f.len)]);
                }
            } else {
                for b in f.payload() {
                    push_hex(out, u32::from(*b), 2);
                }
            }
        }
        LogFrame::Fd(f) => {
            if usize::from(f.len) > FD_MAX_LEN {
                return Err(CandumpError::InvalidFrame("FD length above 64"));
            }
            push_hex(out, f.id, if f.extended { 8 } else { 3 });
            out.extend_from_slice(b"##");
            out.push(HEX[usize::from(f.flags & 0xF)]);
            for b in f.payload() {
                push_hex(out, u32::from(*b), 2);
            }
        }
    }
    Ok(())
}

/// Writes log lines to any [`Write`]; reuses one line buffer, so writing allocates only at first.
#[derive(Debug)]
pub struct CandumpWriter<W: Write> {
    out: W,
    line: Vec<u8>,
}

impl<W: Write> CandumpWriter<W> {
    /// A writer onto `out` (wrap files in a `BufWriter`).
    pub fn new(out: W) -> Self {
        CandumpWriter {
            out,
            line: Vec::with_capacity(200),
        }
    }

    /// Writes one line: `(SEC.USEC) IFACE ID#DATA`.
    pub fn write_entry(&mut self, entry: &LogEntry) -> Result<(), CandumpError> {
        self.write_frame(entry.t_ns, &entry.interface, &entry.frame)
    }

    /// Writes one line for `frame` received at `t_ns` (ns since the epoch) on `interface`.
    pub fn write_frame(
        &mut self,
        t_ns: u64,
        interface: &str,
        frame: &LogFrame,
    ) -> Result<(), CandumpError> {
        self.line.clear();
        let t_us = t_ns / 1_000;
        write!(
            self.line,
            "({}.{:06}) {} ",
            t_us / 1_000_000,
            t_us % 1_000_000,
            interface
        )?;
        format_frame(&mut self.line, frame)?;
        self.line.push(b'\n');
        self.out.write_all(&self.line)?;
        Ok(())
    }

    /// Flushes the underlying writer.
    pub fn flush(&mut self) -> Result<(), CandumpError> {
        Ok(self.out.flush()?)
    }

    /// The underlying writer.
    pub fn into_inner(self) -> W {
        self.out
    }
}

fn hex_val(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

fn parse_hex_u32(s: &str) -> Option<u32> {
    if s.is_empty() || s.len() > 8 {
        return None;
    }
    s.bytes()
        .try_fold(0u32, |acc, c| Some((acc << 4) | u32::from(hex_val(c)?)))
}

/// Parses hex bytes (optionally separated by `.` as `cansend` allows) into `out`; returns the count.
fn parse_data(s: &str, out: &mut [u8]) -> Result<usize, &'static str> {
    let mut n = 0;
    let mut hi: Option<u8> = None;
    for c in s.bytes() {
        if c == b'.' {
            if hi.is_some() {
                return Err("a data byte needs two hex digits");
            }
            continue;
        }
        let v = hex_val(c).ok_or("data is not hex")?;
        match hi.take() {
            None => hi = Some(v),
            Some(h) => {
                if n == out.len() {
                    return Err("too many data bytes");
                }
                out[n] = (h << 4) | v;
                n += 1;
            }
        }
    }
    if hi.is_some() {
        return Err("odd number of hex digits in data");
    }
    Ok(n)
}

/// Parses the `ID#DATA` part of a line (what `cansend` takes).
pub fn parse_frame(s: &str) -> Result<LogFrame, &'static str> {
    let hash = s.find('#').ok_or("no '#' between id and data")?;
    let (id_s, rest) = (&s[..hash], &s[hash + 1..]);
    let raw_id = parse_hex_u32(id_s).ok_or("id is not 1 to 8 hex digits")?;
    let extended = match id_s.len() {
        3 => false,
        8 => true,
        _ => return Err("id must be 3 (standard) or 8 (extended) hex digits"),
    };
    if let Some(fd) = rest.strip_prefix('#') {
        let flags_c = fd
            .bytes()
            .next()
            .ok_or("CAN FD frame without flags nibble")?;
        let flags = hex_val(flags_c).ok_or("CAN FD flags are not a hex digit")?;
        let mut data = [0u8; FD_MAX_LEN];
        let len = parse_data(&fd[1..], &mut data)?;
        if raw_id & CAN_ERR_FLAG != 0 || (extended && raw_id > EXTENDED_ID_MAX) {
            return Err("CAN FD id out of range");
        }
        if !extended && raw_id > STANDARD_ID_MAX {
            return Err("standard id above 0x7FF");
        }
        return Ok(LogFrame::Fd(FdFrame {
            id: raw_id,
            extended,
            flags,
            len: len as u8,
            data,
        }));
    }
    let error = extended && raw_id & CAN_ERR_FLAG != 0;
    if extended && !error && raw_id > EXTENDED_ID_MAX {
        return Err("extended id above 0x1FFFFFFF");
    }
    if !extended && raw_id > STANDARD_ID_MAX {
        return Err("standard id above 0x7FF");
    }
    let mut frame = CanFrame {
        id: if error { raw_id & CAN_ERR_MASK } else { raw_id },
        extended: extended && !error,
        rtr: false,
        error,
        len: 0,
        data: [0; 8],
    };
    if let Some(r) = rest.strip_prefix(['R', 'r']) {
        if error {
            return Err("an error frame cannot be a remote frame");
        }
        frame.rtr = true;
        frame.len = match r.as_bytes() {
            [] => 0,
            [d] => match hex_val(*d) {
                Some(v) if v <= 8 => v,
                _ => return Err("remote frame DLC must be 0..8"),
            },
            _ => return Err("garbage after remote frame DLC"),
        };
        return Ok(LogFrame::Classic(frame));
    }
    // `_X` after 8 bytes is the raw DLC 9..F of a classic frame; the bench keeps DLC 8.
    let data_s = match rest.find('_') {
        Some(u) => {
            let dlc = &rest[u + 1..];
            if dlc.len() != 1 || hex_val(dlc.as_bytes()[0]).is_none_or(|v| v < 9) {
                return Err("raw DLC after '_' must be one hex digit 9..F");
            }
            &rest[..u]
        }
        None => rest,
    };
    let len = parse_data(data_s, &mut frame.data)?;
    frame.len = len as u8;
    Ok(LogFrame::Classic(frame))
}

/// Parses one log line (without its line ending).
pub fn parse_line(line: &str) -> Result<LogEntry, &'static str> {
    let line = line.trim_end();
    let rest = line
        .strip_prefix('(')
        .ok_or("line does not start with '('")?;
    let close = rest.find(')').ok_or("no ')' after the timestamp")?;
    let t_ns = parse_timestamp_ns(&rest[..close])?;
    let mut fields = rest[close + 1..].split_ascii_whitespace();
    let interface = fields.next().ok_or("no interface name")?;
    if interface.len() > IFACE_MAX_LEN {
        return Err("interface name longer than 15 characters");
    }
    let frame = parse_frame(fields.next().ok_or("no frame after the interface")?)?;
    // Newer can-utils may append a direction flag (`R` or `T`); nothing else is allowed.
    match fields.next() {
        None | Some("R") | Some("T") => {}
        Some(_) => return Err("unexpected text after the frame"),
    }
    if fields.next().is_some() {
        return Err("unexpected text after the frame");
    }
    Ok(LogEntry {
        t_ns,
        interface: interface.to_owned(),
        frame,
    })
}

fn parse_timestamp_ns(s: &str) -> Result<u64, &'static str> {
    let (sec, frac) = s.split_once('.').ok_or("timestamp has no '.'")?;
    if sec.starts_with('-') {
        return Err("timestamp is negative (candump times are seconds since 0 or the epoch)");
    }
    if sec.is_empty() || sec.len() > 11 || !sec.bytes().all(|c| c.is_ascii_digit()) {
        return Err("timestamp seconds are not a number");
    }
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|c| c.is_ascii_digit()) {
        return Err("timestamp fraction must be 1 to 9 digits");
    }
    let sec: u64 = sec
        .parse()
        .map_err(|_| "timestamp seconds are not a number")?;
    let frac_v: u64 = frac.parse().map_err(|_| "timestamp fraction is bad")?;
    let frac_ns = frac_v * 10u64.pow(9 - frac.len() as u32);
    sec.checked_mul(1_000_000_000)
        .and_then(|ns| ns.checked_add(frac_ns))
        .ok_or("timestamp is beyond what the bench can represent (year 2554)")
}

/// Reads a candump log line by line: an iterator of `Result<LogEntry, CandumpError>`.
///
/// Blank lines are skipped, and so is a UTF-8 byte order mark at the start (an editor may save
/// one). A bad line gives an error naming its number and what was wrong, and
/// reading goes on with the next line.
#[derive(Debug)]
pub struct CandumpReader<R: BufRead> {
    input: R,
    line: String,
    line_no: usize,
}

impl<R: BufRead> CandumpReader<R> {
    /// A reader over `input`.
    pub fn new(input: R) -> Self {
        CandumpReader {
            input,
            line: String::new(),
            line_no: 0,
        }
    }
}

impl<R: BufRead> Iterator for CandumpReader<R> {
    type Item = Result<LogEntry, CandumpError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            self.line.clear();
            match self.input.read_line(&mut self.line) {
                Ok(0) => return None,
                Ok(_) => {}
                Err(error) => {
                    return Some(Err(CandumpError::Read {
                        line: self.line_no + 1,
                        error,
                    }))
                }
            }
            self.line_no += 1;
            if self.line.trim().is_empty() {
                continue;
            }
            let line = self.line_no;
            let text = if line == 1 {
                self.line.strip_prefix('\u{feff}').unwrap_or(&self.line)
            } else {
                &self.line
            };
            return Some(parse_line(text).map_err(|what| CandumpError::Parse { line, what }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_each_kind_of_frame() {
        let e = parse_line("(1609779922.655421) can0 123#DEADBEEF").unwrap();
        assert_eq!(e.t_ns, 1_609_779_922_655_421_000);
        assert_eq!(e.interface, "can0");
        assert_eq!(
            e.classic().unwrap(),
            CanFrame::standard(0x123, &[0xDE, 0xAD, 0xBE, 0xEF])
        );
        let e = parse_line("(1.000000) vcan1 00000123#R").unwrap();
        let f = e.classic().unwrap();
        assert!(f.extended && f.rtr && f.id == 0x123 && f.len == 0);
        let f = parse_line("(1.000000) can0 20000004#0004000000000000")
            .unwrap()
            .classic()
            .unwrap();
        assert!(f.error && !f.extended && f.id == 4 && f.len == 8 && f.data[1] == 4);
        let e = parse_line("(1.000000) can0 123##1DEADBEEF").unwrap();
        assert!(matches!(e.classic(), Err(CandumpError::FdUnsupported)));
        match e.frame {
            LogFrame::Fd(fd) => {
                assert_eq!(
                    (fd.id, fd.flags, fd.payload()),
                    (0x123, 1, &[0xDE, 0xAD, 0xBE, 0xEF][..])
                )
            }
            LogFrame::Classic(_) => panic!("FD frame read as classic"),
        }
    }

    #[test]
    fn unreadable_lines_are_named() {
        let mut bytes = b"(1.000000) can0 123#00\n(2.000000) can0 123#".to_vec();
        bytes.extend_from_slice(&[0xFF, 0xFE, b'\n']);
        let e = CandumpReader::new(&bytes[..])
            .collect::<Result<Vec<_>, _>>()
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("line 2: cannot read:"), "{e}");
    }

    #[test]
    fn a_leading_byte_order_mark_is_skipped() {
        let text = "\u{feff}(1.000000) can0 123#00\r\n(2.000000) can0 124#01\r\n";
        let entries = CandumpReader::new(text.as_bytes())
            .collect::<Result<Vec<_>, _>>()
            .unwrap();
        assert_eq!(entries.len(), 2);
        assert_eq!(entries[0].t_ns, 1_000_000_000);
        // Only at the start of the file.
        let text = "(1.000000) can0 123#00\n\u{feff}(2.000000) can0 124#01\n";
        let e = CandumpReader::new(text.as_bytes())
            .collect::<Result<Vec<_>, _>>()
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("line 2:"), "{e}");
    }

    #[test]
    fn bad_lines_say_what_is_wrong() {
        for (line, what) in [
            ("1.0 can0 123#00", "line does not start with '('"),
            (
                "(1.0) can0 12#00",
                "id must be 3 (standard) or 8 (extended) hex digits",
            ),
            ("(1.0) can0 800#00", "standard id above 0x7FF"),
            ("(1.0) can0 123#0", "odd number of hex digits in data"),
            ("(1.0) can0 123#000102030405060708", "too many data bytes"),
            ("(1.0) can0 123#R9", "remote frame DLC must be 0..8"),
            ("(x.0) can0 123#00", "timestamp seconds are not a number"),
            (
                "(-1.000000) can0 123#00",
                "timestamp is negative (candump times are seconds since 0 or the epoch)",
            ),
            // 99999999999 s is 1e20 ns, beyond u64: it wrapped to a wrong time (release) or
            // panicked (debug).
            (
                "(99999999999.000000) can0 123#00",
                "timestamp is beyond what the bench can represent (year 2554)",
            ),
        ] {
            assert_eq!(parse_line(line).unwrap_err(), what, "{line}");
        }
    }
}
