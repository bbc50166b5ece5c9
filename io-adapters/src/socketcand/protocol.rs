//! The socketcand protocol (linux-can/socketcand `doc/protocol.md`): pure parser and encoder.
//!
//! Every message is one element `< word args... >`. The parser takes bytes as they come off a
//! stream, in pieces of any size, and hands out whole elements; it never holds more than
//! [`MAX_ELEMENT_LEN`] bytes, so a client that sends garbage or an endless element costs a bounded
//! amount of memory and gets an error for it.
//!
//! Formats written, byte for byte as socketcand writes them (python-can's client compares some of
//! them exactly):
//! - `< hi >`, `< ok >`, `< echo >`, each alone;
//! - `< frame ID SEC.USEC DATA >`: ID is 3 hex digits (standard) or 8 (extended), DATA the payload
//!   as contiguous uppercase hex bytes (empty for DLC 0, leaving two spaces before `>`);
//! - `< error ID SEC.USEC DATA >` for an error frame, ID the 8-digit `CAN_ERR_FLAG | class`;
//! - `< error TEXT >` for a refused command.
//!
//! Read: `< open BUS >`, `< rawmode >`, `< bcmmode >`, `< controlmode >`, `< isotpmode >`,
//! `< echo >`, `< send ID DLC B0 .. >` (bytes as 1 or 2 hex digits, either case, as python-can
//! sends them) from clients; `< hi >`, `< ok >`, `< echo >`, `< frame .. >`, `< error .. >` from
//! servers.

use std::io::Write;

use crate::candump::{CAN_ERR_FLAG, CAN_ERR_MASK};
use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};

/// Longest element accepted, from `<` to `>` inclusive. The longest legal raw-mode element,
/// `< send 1FFFFFFF 8 FF FF FF FF FF FF FF FF >`, is 41 bytes; room is left for long error texts.
pub const MAX_ELEMENT_LEN: usize = 256;
/// Longest bus name socketcand accepts.
pub const MAX_BUS_NAME_LEN: usize = 16;

/// The greeting a server sends on connect.
pub const HI: &[u8] = b"< hi >";
/// The positive reply.
pub const OK: &[u8] = b"< ok >";
/// The reply to `< echo >` (and the request itself).
pub const ECHO: &[u8] = b"< echo >";

/// What was wrong with the byte stream or an element.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    /// Bytes outside `< ... >` that are not whitespace.
    #[error("garbage outside an element")]
    Garbage,
    /// An element longer than [`MAX_ELEMENT_LEN`]; it is skipped up to its `>`.
    #[error("element longer than 256 bytes")]
    Overlong,
    /// A byte that is not printable ASCII inside an element.
    #[error("non-ASCII byte in an element")]
    NotAscii,
    /// `<` inside an element.
    #[error("'<' inside an element")]
    NestedOpen,
    /// An empty element `< >`.
    #[error("empty element")]
    Empty,
    /// A command word this side does not know.
    #[error("unknown command")]
    UnknownCommand,
    /// A known command with wrong arguments.
    #[error("bad arguments: {0}")]
    BadArguments(&'static str),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    Outside,
    Inside,
    Skipping,
    Garbage,
}

/// Incremental element splitter over a byte stream, with a bounded buffer.
#[derive(Debug)]
pub struct ElementParser {
    buf: Vec<u8>,
    state: State,
}

impl Default for ElementParser {
    fn default() -> Self {
        Self::new()
    }
}

impl ElementParser {
    /// A parser with its buffer allocated once ([`MAX_ELEMENT_LEN`] bytes).
    pub fn new() -> Self {
        ElementParser {
            buf: Vec::with_capacity(MAX_ELEMENT_LEN),
            state: State::Outside,
        }
    }

    /// Bytes held for an unfinished element (never more than [`MAX_ELEMENT_LEN`]).
    pub fn buffered_len(&self) -> usize {
        self.buf.len()
    }

    /// Feeds `input` and calls `on` with each whole element's inner text (between `<` and `>`,
    /// trimmed) or with an error, in stream order. A run of garbage gives one error.
    pub fn feed(&mut self, input: &[u8], mut on: impl FnMut(Result<&str, ProtocolError>)) {
        for &b in input {
            match self.state {
                State::Outside | State::Garbage => {
                    if b == b'<' {
                        self.buf.clear();
                        self.buf.push(b);
                        self.state = State::Inside;
                    } else if !b.is_ascii_whitespace() && self.state == State::Outside {
                        self.state = State::Garbage;
                        on(Err(ProtocolError::Garbage));
                    }
                }
                State::Skipping => {
                    if b == b'>' {
                        self.state = State::Outside;
                    }
                }
                State::Inside => {
                    if b == b'>' {
                        self.state = State::Outside;
                        let inner = &self.buf[1..];
                        // Checked byte by byte on the way in: all printable ASCII.
                        let text = std::str::from_utf8(inner).unwrap_or("").trim();
                        if text.is_empty() {
                            on(Err(ProtocolError::Empty));
                        } else {
                            on(Ok(text));
                        }
                        self.buf.clear();
                    } else if b == b'<' {
                        on(Err(ProtocolError::NestedOpen));
                        self.buf.clear();
                        self.buf.push(b);
                    } else if !(b.is_ascii_graphic() || b == b' ' || b == b'\t') {
                        on(Err(ProtocolError::NotAscii));
                        self.buf.clear();
                        self.state = State::Skipping;
                    } else if self.buf.len() + 1 >= MAX_ELEMENT_LEN {
                        on(Err(ProtocolError::Overlong));
                        self.buf.clear();
                        self.state = State::Skipping;
                    } else {
                        self.buf.push(b);
                    }
                }
            }
        }
    }
}

/// A command from a client to a server.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClientCommand<'a> {
    /// `< open BUS >`.
    Open(&'a str),
    /// `< rawmode >`.
    RawMode,
    /// `< bcmmode >` (not supported by the bench).
    BcmMode,
    /// `< controlmode >` (not supported by the bench).
    ControlMode,
    /// `< isotpmode >` (not supported by the bench).
    IsoTpMode,
    /// `< echo >`.
    Echo,
    /// `< send ID DLC B0 .. >`.
    Send(CanFrame),
}

/// A message from a server to a client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ServerMessage<'a> {
    /// `< hi >`.
    Hi,
    /// `< ok >`.
    Ok,
    /// `< echo >`.
    Echo,
    /// `< frame ID SEC.USEC DATA >` or `< error ID SEC.USEC DATA >`, with the time in ns
    /// since the epoch.
    Frame {
        /// The frame (an error frame for `< error ID ... >`).
        frame: CanFrame,
        /// Time stamp sent by the server, in ns since the Unix epoch.
        t_ns: u64,
    },
    /// `< error TEXT >`: a refused command.
    Error(&'a str),
}

fn parse_hex(s: &str) -> Option<u32> {
    if s.is_empty() || s.len() > 8 || !s.bytes().all(|c| c.is_ascii_hexdigit()) {
        return None;
    }
    u32::from_str_radix(s, 16).ok()
}

fn parse_id(s: &str) -> Result<(u32, bool), ProtocolError> {
    if s.len() > 8 && s.bytes().all(|c| c.is_ascii_hexdigit()) {
        return Err(ProtocolError::BadArguments(
            "id has more than 8 hex digits (an extended id is at most 1FFFFFFF)",
        ));
    }
    let id = parse_hex(s).ok_or(ProtocolError::BadArguments("id is not hex"))?;
    if s.len() == 8 {
        if id > EXTENDED_ID_MAX {
            return Err(ProtocolError::BadArguments("extended id above 1FFFFFFF"));
        }
        Ok((id, true))
    } else if s.len() <= 3 {
        if id > STANDARD_ID_MAX {
            return Err(ProtocolError::BadArguments("standard id above 7FF"));
        }
        Ok((id, false))
    } else {
        Err(ProtocolError::BadArguments(
            "id must be 3 (standard) or 8 (extended) hex digits",
        ))
    }
}

/// Parses one element's inner text as a client command.
pub fn parse_client_command(text: &str) -> Result<ClientCommand<'_>, ProtocolError> {
    let mut words = text.split_ascii_whitespace();
    let cmd = words.next().ok_or(ProtocolError::Empty)?;
    let no_more = |mut w: std::str::SplitAsciiWhitespace<'_>, c| match w.next() {
        None => Ok(c),
        Some(_) => Err(ProtocolError::BadArguments("unexpected argument")),
    };
    match cmd {
        "open" => {
            let bus = words
                .next()
                .ok_or(ProtocolError::BadArguments("open needs a bus name"))?;
            if bus.len() > MAX_BUS_NAME_LEN {
                return Err(ProtocolError::BadArguments("bus name longer than 16"));
            }
            no_more(words, ClientCommand::Open(bus))
        }
        "rawmode" => no_more(words, ClientCommand::RawMode),
        "bcmmode" => no_more(words, ClientCommand::BcmMode),
        "controlmode" => no_more(words, ClientCommand::ControlMode),
        "isotpmode" => no_more(words, ClientCommand::IsoTpMode),
        "echo" => no_more(words, ClientCommand::Echo),
        "send" => {
            let (id, extended) = parse_id(
                words
                    .next()
                    .ok_or(ProtocolError::BadArguments("send needs an id"))?,
            )?;
            let dlc = words
                .next()
                .and_then(parse_hex)
                .filter(|d| *d <= 8)
                .ok_or(ProtocolError::BadArguments("send needs a DLC 0..8"))?
                as u8;
            let mut frame = CanFrame::standard(0, &[]);
            frame.id = id;
            frame.extended = extended;
            frame.len = dlc;
            for i in 0..usize::from(dlc) {
                let b = words
                    .next()
                    .ok_or(ProtocolError::BadArguments("fewer data bytes than DLC"))?;
                if b.len() > 2 {
                    return Err(ProtocolError::BadArguments(
                        "data byte is not 1-2 hex digits",
                    ));
                }
                frame.data[i] =
                    parse_hex(b).ok_or(ProtocolError::BadArguments("data byte is not hex"))? as u8;
            }
            if words.next().is_some() {
                return Err(ProtocolError::BadArguments("more data bytes than DLC"));
            }
            Ok(ClientCommand::Send(frame))
        }
        _ => Err(ProtocolError::UnknownCommand),
    }
}

fn parse_time_ns(s: &str) -> Option<u64> {
    let (sec, usec) = s.split_once('.')?;
    if sec.is_empty() || sec.len() > 11 || usec.is_empty() || usec.len() > 9 {
        return None;
    }
    if !sec.bytes().chain(usec.bytes()).all(|c| c.is_ascii_digit()) {
        return None;
    }
    let frac: u64 = usec.parse().ok()?;
    Some(sec.parse::<u64>().ok()? * 1_000_000_000 + frac * 10u64.pow(9 - usec.len() as u32))
}

fn parse_contiguous_hex(s: &str, out: &mut [u8; 8]) -> Option<u8> {
    if !s.len().is_multiple_of(2) || s.len() > 16 {
        return None;
    }
    for (i, pair) in s.as_bytes().chunks(2).enumerate() {
        out[i] = parse_hex(std::str::from_utf8(pair).ok()?)? as u8;
    }
    Some((s.len() / 2) as u8)
}

/// Parses one element's inner text as a server message.
pub fn parse_server_message(text: &str) -> Result<ServerMessage<'_>, ProtocolError> {
    let mut words = text.split_ascii_whitespace();
    match words.next().ok_or(ProtocolError::Empty)? {
        "hi" => Ok(ServerMessage::Hi),
        "ok" => Ok(ServerMessage::Ok),
        "echo" => Ok(ServerMessage::Echo),
        "frame" => {
            let id_s = words
                .next()
                .ok_or(ProtocolError::BadArguments("frame needs an id"))?;
            let (id, extended) = parse_id(id_s)?;
            let t_ns = words
                .next()
                .and_then(parse_time_ns)
                .ok_or(ProtocolError::BadArguments("frame needs SEC.USEC"))?;
            let mut frame = CanFrame::standard(0, &[]);
            frame.id = id;
            frame.extended = extended;
            // Data as socketcand sends it (contiguous), or as separate bytes.
            let mut n = 0usize;
            for w in words {
                let mut part = [0u8; 8];
                let k = usize::from(
                    parse_contiguous_hex(w, &mut part)
                        .ok_or(ProtocolError::BadArguments("frame data is not hex bytes"))?,
                );
                if n + k > 8 {
                    return Err(ProtocolError::BadArguments("more than 8 data bytes"));
                }
                frame.data[n..n + k].copy_from_slice(&part[..k]);
                n += k;
            }
            frame.len = n as u8;
            Ok(ServerMessage::Frame { frame, t_ns })
        }
        "error" => {
            let rest = text["error".len()..].trim();
            let mut w = rest.split_ascii_whitespace();
            let id = w.next().filter(|s| s.len() == 8).and_then(parse_hex);
            let t_ns = w.next().and_then(parse_time_ns);
            match (id, t_ns) {
                (Some(id), Some(t_ns)) => {
                    let mut frame = CanFrame::standard(0, &[]);
                    frame.id = id & CAN_ERR_MASK;
                    frame.error = true;
                    let mut n = 0usize;
                    for word in w {
                        let mut part = [0u8; 8];
                        let k = usize::from(parse_contiguous_hex(word, &mut part).ok_or(
                            ProtocolError::BadArguments("error frame data is not hex bytes"),
                        )?);
                        if n + k > 8 {
                            return Err(ProtocolError::BadArguments("more than 8 data bytes"));
                        }
                        frame.data[n..n + k].copy_from_slice(&part[..k]);
                        n += k;
                    }
                    frame.len = n as u8;
                    Ok(ServerMessage::Frame { frame, t_ns })
                }
                _ => Ok(ServerMessage::Error(rest)),
            }
        }
        _ => Err(ProtocolError::UnknownCommand),
    }
}

const HEX: &[u8; 16] = b"0123456789ABCDEF";

fn push_hex(out: &mut Vec<u8>, value: u32, digits: u32) {
    for i in (0..digits).rev() {
        out.push(HEX[((value >> (4 * i)) & 0xF) as usize]);
    }
}

fn push_id(out: &mut Vec<u8>, frame: &CanFrame) {
    if frame.error {
        push_hex(out, (frame.id & CAN_ERR_MASK) | CAN_ERR_FLAG, 8);
    } else if frame.extended {
        push_hex(out, frame.id & EXTENDED_ID_MAX, 8);
    } else {
        push_hex(out, frame.id & STANDARD_ID_MAX, 3);
    }
}

/// Appends `< frame ID SEC.USEC DATA >` (or `< error ... >` for an error frame) to `out`.
/// `t_ns` is the time stamp in ns since the Unix epoch.
pub fn encode_frame(out: &mut Vec<u8>, frame: &CanFrame, t_ns: u64) {
    out.extend_from_slice(if frame.error {
        b"< error "
    } else {
        b"< frame "
    });
    push_id(out, frame);
    let t_us = t_ns / 1_000;
    // Writing into a Vec cannot fail.
    let _ = write!(out, " {}.{:06} ", t_us / 1_000_000, t_us % 1_000_000);
    for b in frame.payload() {
        push_hex(out, u32::from(*b), 2);
    }
    out.extend_from_slice(b" >");
}

/// Appends `< send ID DLC B0 .. >` to `out` (what a client sends).
pub fn encode_send(out: &mut Vec<u8>, frame: &CanFrame) {
    out.extend_from_slice(b"< send ");
    push_id(out, frame);
    out.push(b' ');
    out.push(HEX[usize::from(frame.len.min(8))]);
    for b in frame.payload() {
        out.push(b' ');
        push_hex(out, u32::from(*b), 2);
    }
    out.extend_from_slice(b" >");
}

/// Appends `< open BUS >` to `out`.
pub fn encode_open(out: &mut Vec<u8>, bus: &str) {
    out.extend_from_slice(b"< open ");
    out.extend_from_slice(bus.as_bytes());
    out.extend_from_slice(b" >");
}

/// Appends `< error TEXT >` to `out`.
pub fn encode_error(out: &mut Vec<u8>, text: &str) {
    out.extend_from_slice(b"< error ");
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(b" >");
}

/// The text of a socketcand discovery beacon (UDP broadcast to port 42000).
pub fn beacon_text(name: &str, description: &str, url: &str, bus: &str) -> String {
    format!(
        "<CANBeacon name=\"{name}\" type=\"SocketCAN\" description=\"{description}\">\
         <URL>{url}</URL><Bus name=\"{bus}\"/></CANBeacon>"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn elements(input: &[&[u8]]) -> Vec<Result<String, ProtocolError>> {
        let mut p = ElementParser::new();
        let mut out = Vec::new();
        for chunk in input {
            p.feed(chunk, |e| out.push(e.map(str::to_owned)));
        }
        out
    }

    #[test]
    fn splits_elements_across_reads() {
        let got = elements(&[b"< open ca", b"n0 >< rawmode", b" >\r\n< send 123 2 de 0 >"]);
        assert_eq!(
            got,
            vec![
                Ok("open can0".to_owned()),
                Ok("rawmode".to_owned()),
                Ok("send 123 2 de 0".to_owned())
            ]
        );
        let f = match parse_client_command("send 123 2 de 0").unwrap() {
            ClientCommand::Send(f) => f,
            other => panic!("{other:?}"),
        };
        assert_eq!(f, CanFrame::standard(0x123, &[0xDE, 0]));
    }

    #[test]
    fn garbage_and_overlong_elements_are_errors_and_bounded() {
        let long = [b'a'; 1000];
        let got = elements(&[b"xyz< echo >", b"<", &long, b"> < echo >"]);
        assert_eq!(
            got,
            vec![
                Err(ProtocolError::Garbage),
                Ok("echo".to_owned()),
                Err(ProtocolError::Overlong),
                Ok("echo".to_owned())
            ]
        );
    }

    #[test]
    fn a_too_long_id_is_named_as_too_long_not_as_not_hex() {
        let bad = |text| match parse_client_command(text) {
            Err(ProtocolError::BadArguments(what)) => what,
            other => panic!("{text}: {other:?}"),
        };
        assert_eq!(
            bad("send 1FFFFFFFF 1 00"),
            "id has more than 8 hex digits (an extended id is at most 1FFFFFFF)"
        );
        assert_eq!(bad("send 20000000 1 00"), "extended id above 1FFFFFFF");
        assert_eq!(bad("send 12G 1 00"), "id is not hex");
    }

    #[test]
    fn encodes_like_socketcand() {
        let mut out = Vec::new();
        encode_frame(
            &mut out,
            &CanFrame::standard(0x123, &[0xDE, 0xAD]),
            1_609_779_922_655_421_999,
        );
        assert_eq!(out, b"< frame 123 1609779922.655421 DEAD >");
        out.clear();
        encode_frame(&mut out, &CanFrame::standard(0x7, &[]), 1_000_000_000);
        assert_eq!(out, b"< frame 007 1.000000  >");
        out.clear();
        let mut ext = CanFrame::standard(0, &[1]);
        ext.id = 0x1BAD_C0DE;
        ext.extended = true;
        encode_send(&mut out, &ext);
        assert_eq!(out, b"< send 1BADC0DE 1 01 >");
        let text = std::str::from_utf8(&out[1..out.len() - 1]).unwrap();
        assert_eq!(parse_client_command(text), Ok(ClientCommand::Send(ext)));
    }

    #[test]
    fn error_frames_and_error_replies_are_told_apart() {
        let mut out = Vec::new();
        let mut e = CanFrame::standard(0, &[0, 4, 0, 0, 0, 0, 0, 0]);
        e.id = 0x4;
        e.error = true;
        encode_frame(&mut out, &e, 2_000_000_000);
        assert_eq!(out, b"< error 20000004 2.000000 0004000000000000 >");
        let text = std::str::from_utf8(&out[1..out.len() - 1]).unwrap().trim();
        assert_eq!(
            parse_server_message(text),
            Ok(ServerMessage::Frame {
                frame: e,
                t_ns: 2_000_000_000
            })
        );
        assert_eq!(
            parse_server_message("error could not open bus"),
            Ok(ServerMessage::Error("could not open bus"))
        );
    }
}
