//! The DBC: the single source of truth for frames and signals, and the codec driven by it.
//!
//! The DBC text is parsed once at set-up (crate `can-dbc`) into a [`Network`]. Look-ups by name
//! return small `Copy` handles ([`MessageHandle`], [`SignalHandle`]); [`encode`] and [`decode`]
//! then work from the handle alone, with no string look-up and no allocation, inside the tick.
//!
//! ```
//! use io_adapters::dbc::{decode, encode, Network};
//! let net = Network::minibus().unwrap();
//! let cmd = net.message("HCU_MotorCmd").unwrap();
//! let torque = cmd.signal("MotorTorqueCmd").unwrap();
//! let mut data = [0u8; 8];
//! encode(&mut data, torque, 123.4);
//! let frame = cmd.handle.frame(&data);
//! assert!((decode(frame.payload(), torque) - 123.4).abs() < 0.05);
//! ```

pub mod checksum;
mod codec;
pub mod doc;
mod memo;

pub use checksum::checksum;
pub use codec::{
    decode, decode_raw, encode, encode_integer, encode_raw, ByteOrder, Clamp, SignalHandle,
};
pub(crate) use memo::EncodeMemo;

use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};

/// The project's DBC (`io-adapters/dbc/minibus.dbc`), embedded at build time.
pub const MINIBUS_DBC: &str = include_str!("../../dbc/minibus.dbc");

/// Bit rate used when the DBC has no `Baudrate` attribute.
pub const DEFAULT_BITRATE_BPS: u32 = 500_000;

/// Errors from loading a DBC or looking names up in it.
#[derive(Debug, thiserror::Error)]
pub enum DbcError {
    /// The text is not valid DBC syntax.
    #[error("DBC syntax error: {0}")]
    Parse(#[from] can_dbc::DbcError),
    /// No message of that name.
    #[error("no message `{name}` in the DBC; near names: {near}")]
    UnknownMessage {
        /// The name asked for.
        name: String,
        /// Comma-separated near names (or all names when none is near).
        near: String,
    },
    /// No signal of that name in the message.
    #[error("no signal `{name}` in message `{message}`; near names: {near}")]
    UnknownSignal {
        /// The message searched.
        message: String,
        /// The name asked for.
        name: String,
        /// Comma-separated near names (or all signals of the message when none is near).
        near: String,
    },
    /// A signal the codec cannot handle (layout outside the payload, zero factor, ...).
    #[error("signal `{message}.{signal}`: {reason}")]
    InvalidSignal {
        /// Message of the signal.
        message: String,
        /// Signal name.
        signal: String,
        /// What is wrong.
        reason: String,
    },
    /// A message the network cannot hold (identifier out of range, DLC > 8, duplicate).
    #[error("message `{message}`: {reason}")]
    InvalidMessage {
        /// Message name.
        message: String,
        /// What is wrong.
        reason: String,
    },
}

/// Small `Copy` reference to one message: what a device needs to build and recognise frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MessageHandle {
    /// Index in [`Network::messages`].
    pub index: u16,
    /// Identifier (11 or 29 bits, see `extended`).
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Data length code of the message.
    pub dlc: u8,
}

impl MessageHandle {
    /// A data frame of this message carrying the first `dlc` bytes of `data`.
    pub fn frame(self, data: &[u8; 8]) -> CanFrame {
        CanFrame::data_frame(self.id, self.extended, self.dlc, data)
    }

    /// Whether `frame` carries this message (identifier and format match).
    pub fn matches(self, frame: &CanFrame) -> bool {
        frame.id == self.id && frame.extended == self.extended && !frame.rtr && !frame.error
    }
}

/// One entry of a signal's value table (`VAL_`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ValueName {
    /// Raw value.
    pub raw: i64,
    /// Its name.
    pub name: String,
}

/// Everything the DBC says about one signal.
#[derive(Clone, Debug, PartialEq)]
pub struct SignalInfo {
    /// Signal name.
    pub name: String,
    /// Start bit in DBC numbering.
    pub start_bit: u32,
    /// Length in bits.
    pub bit_len: u32,
    /// Byte order.
    pub byte_order: ByteOrder,
    /// Two's complement raw value.
    pub signed: bool,
    /// `physical = raw * factor + offset`.
    pub factor: f64,
    /// `physical = raw * factor + offset`.
    pub offset: f64,
    /// Minimum physical value in the DBC.
    pub min_physical: f64,
    /// Maximum physical value in the DBC.
    pub max_physical: f64,
    /// Unit text.
    pub unit: String,
    /// Receiving nodes.
    pub receivers: Vec<String>,
    /// `CM_` comment, empty when none.
    pub comment: String,
    /// Value table (`VAL_`), sorted by raw value; empty when none.
    pub value_table: Vec<ValueName>,
    /// Precomputed codec handle.
    pub handle: SignalHandle,
}

impl SignalInfo {
    /// The name of a raw value in the value table.
    pub fn value_name(&self, raw: i64) -> Option<&str> {
        self.value_table
            .iter()
            .find(|v| v.raw == raw)
            .map(|v| v.name.as_str())
    }

    /// The raw value of a named entry of the value table.
    pub fn value_of(&self, name: &str) -> Option<i64> {
        self.value_table
            .iter()
            .find(|v| v.name == name)
            .map(|v| v.raw)
    }
}

/// Everything the DBC says about one message.
#[derive(Clone, Debug, PartialEq)]
pub struct MessageInfo {
    /// Message name.
    pub name: String,
    /// Copy handle (id, format, dlc).
    pub handle: MessageHandle,
    /// Sending node (empty when none).
    pub sender: String,
    /// `GenMsgCycleTime` in ms; `None` when not cyclic (0 or absent).
    pub cycle_time_ms: Option<u32>,
    /// `CM_` comment, empty when none.
    pub comment: String,
    /// Signals in file order.
    pub signals: Vec<SignalInfo>,
    /// `RollingCounter` and `Checksum` signals, when the message carries both.
    pub protection: Option<Protection>,
}

impl MessageInfo {
    /// Identifier of the message.
    pub fn id(&self) -> u32 {
        self.handle.id
    }

    /// Data length code.
    pub fn dlc(&self) -> u8 {
        self.handle.dlc
    }

    /// Union of the receivers of all signals, in node order of first appearance.
    pub fn receivers(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for s in &self.signals {
            for r in &s.receivers {
                if !out.contains(r) {
                    out.push(r.clone());
                }
            }
        }
        out
    }

    /// Signal metadata by name, with a helpful error.
    pub fn signal_info(&self, name: &str) -> Result<&SignalInfo, DbcError> {
        self.signals
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| DbcError::UnknownSignal {
                message: self.name.clone(),
                name: name.to_string(),
                near: near_names(name, self.signals.iter().map(|s| s.name.as_str())),
            })
    }

    /// Codec handle of a signal by name.
    pub fn signal(&self, name: &str) -> Result<SignalHandle, DbcError> {
        self.signal_info(name).map(|s| s.handle)
    }
}

/// The rolling counter and checksum of a protected message (see [`checksum`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Protection {
    /// The 4-bit `RollingCounter` signal.
    pub counter: SignalHandle,
    /// The 8-bit `Checksum` signal in byte 7.
    pub checksum: SignalHandle,
}

impl Protection {
    /// Writes `counter` (mod 16) and then the checksum over the result.
    pub fn seal(&self, id: u32, data: &mut [u8; 8], counter: u8) {
        encode_raw(
            data,
            self.counter,
            u64::from(counter % checksum::COUNTER_MODULO),
        );
        checksum::seal(id, data);
    }

    /// The counter of a received payload and whether its checksum is right.
    pub fn check(&self, id: u32, data: &[u8; 8]) -> (u8, bool) {
        (
            decode_raw(data, self.counter) as u8,
            checksum::verify(id, data),
        )
    }
}

/// A parsed DBC: nodes, bit rate and messages with precomputed codec handles.
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    nodes: Vec<String>,
    bitrate_bps: u32,
    messages: Vec<MessageInfo>,
    /// Indices into `messages`, sorted by (extended, id), for frame look-up.
    by_id: Vec<(bool, u32, u16)>,
}

impl Network {
    /// The project's network (the embedded `minibus.dbc`).
    pub fn minibus() -> Result<Network, DbcError> {
        Network::from_dbc_str(MINIBUS_DBC)
    }

    /// Parses DBC text and precomputes every handle.
    pub fn from_dbc_str(text: &str) -> Result<Network, DbcError> {
        let dbc = can_dbc::Dbc::try_from(text)?;
        let bitrate_bps = dbc
            .attribute_values_database
            .iter()
            .find(|a| a.name == "Baudrate")
            .map(|a| &a.value)
            .or_else(|| dbc.attribute_default("Baudrate"))
            .and_then(attr_u32)
            .unwrap_or(DEFAULT_BITRATE_BPS);
        let nodes = dbc.nodes.iter().map(|n| n.0.clone()).collect();
        let mut messages = Vec::with_capacity(dbc.messages.len());
        for (index, m) in dbc.messages.iter().enumerate() {
            messages.push(build_message(&dbc, m, index)?);
        }
        let mut by_id: Vec<(bool, u32, u16)> = messages
            .iter()
            .map(|m| (m.handle.extended, m.handle.id, m.handle.index))
            .collect();
        by_id.sort_unstable();
        for w in by_id.windows(2) {
            if w[0].0 == w[1].0 && w[0].1 == w[1].1 {
                return Err(DbcError::InvalidMessage {
                    message: messages[usize::from(w[1].2)].name.clone(),
                    reason: format!("identifier 0x{:X} used twice", w[1].1),
                });
            }
        }
        tracing::debug!(
            messages = messages.len(),
            bitrate_bps,
            "DBC loaded into a network"
        );
        Ok(Network {
            nodes,
            bitrate_bps,
            messages,
            by_id,
        })
    }

    /// Node names (`BU_`).
    pub fn nodes(&self) -> &[String] {
        &self.nodes
    }

    /// Bus bit rate from the `Baudrate` attribute (default 500 kbit/s).
    pub fn bitrate_bps(&self) -> u32 {
        self.bitrate_bps
    }

    /// All messages in file order.
    pub fn messages(&self) -> &[MessageInfo] {
        &self.messages
    }

    /// Message metadata by name, with near names in the error.
    pub fn message(&self, name: &str) -> Result<&MessageInfo, DbcError> {
        self.messages
            .iter()
            .find(|m| m.name == name)
            .ok_or_else(|| DbcError::UnknownMessage {
                name: name.to_string(),
                near: near_names(name, self.messages.iter().map(|m| m.name.as_str())),
            })
    }

    /// Copy handle of a message by name.
    pub fn message_handle(&self, name: &str) -> Result<MessageHandle, DbcError> {
        self.message(name).map(|m| m.handle)
    }

    /// Metadata behind a handle.
    pub fn info(&self, message: MessageHandle) -> &MessageInfo {
        &self.messages[usize::from(message.index)]
    }

    /// The message a received frame carries, if the DBC knows its identifier. Binary search,
    /// no allocation: usable in the tick.
    pub fn message_for_frame(&self, frame: &CanFrame) -> Option<&MessageInfo> {
        self.by_id
            .binary_search_by(|&(ext, id, _)| (ext, id).cmp(&(frame.extended, frame.id)))
            .ok()
            .map(|i| &self.messages[usize::from(self.by_id[i].2)])
    }
}

fn attr_u32(v: &can_dbc::AttributeValue) -> Option<u32> {
    match v {
        can_dbc::AttributeValue::Uint(u) => u32::try_from(*u).ok(),
        can_dbc::AttributeValue::Int(i) => u32::try_from(*i).ok(),
        can_dbc::AttributeValue::Double(d) if *d >= 0.0 => Some(*d as u32),
        _ => None,
    }
}

fn numeric(v: &can_dbc::NumericValue) -> f64 {
    match *v {
        can_dbc::NumericValue::Uint(u) => u as f64,
        can_dbc::NumericValue::Int(i) => i as f64,
        can_dbc::NumericValue::Double(d) => d,
    }
}

fn real_node(name: &str) -> bool {
    !name.is_empty() && name != "Vector__XXX"
}

fn build_message(
    dbc: &can_dbc::Dbc,
    m: &can_dbc::Message,
    index: usize,
) -> Result<MessageInfo, DbcError> {
    let invalid = |reason: String| DbcError::InvalidMessage {
        message: m.name.clone(),
        reason,
    };
    let (id, extended) = match m.id {
        can_dbc::MessageId::Standard(id) => (u32::from(id), false),
        can_dbc::MessageId::Extended(id) => (id, true),
    };
    if (!extended && id > STANDARD_ID_MAX) || id > EXTENDED_ID_MAX {
        return Err(invalid(format!("identifier 0x{id:X} out of range")));
    }
    if m.size > 8 {
        return Err(invalid(format!("DLC {} > 8 (classic CAN only)", m.size)));
    }
    let index = u16::try_from(index).map_err(|_| invalid("too many messages".into()))?;
    let cycle_time_ms = dbc
        .resolved_message_attribute(m.id, "GenMsgCycleTime")
        .and_then(attr_u32)
        .filter(|&ms| ms > 0);
    let mut signals = Vec::with_capacity(m.signals.len());
    for s in &m.signals {
        let bad = |reason: &str| DbcError::InvalidSignal {
            message: m.name.clone(),
            signal: s.name.clone(),
            reason: reason.to_string(),
        };
        if s.multiplexer_indicator != can_dbc::MultiplexIndicator::Plain {
            return Err(bad("multiplexed signals are not supported"));
        }
        let byte_order = match s.byte_order {
            can_dbc::ByteOrder::LittleEndian => ByteOrder::Intel,
            can_dbc::ByteOrder::BigEndian => ByteOrder::Motorola,
        };
        let signed = s.value_type == can_dbc::ValueType::Signed;
        let start_bit = u32::try_from(s.start_bit).map_err(|_| bad("start bit out of range"))?;
        let bit_len = u32::try_from(s.size).map_err(|_| bad("length out of range"))?;
        let (min_physical, max_physical) = (numeric(&s.min), numeric(&s.max));
        let handle = SignalHandle::new(
            start_bit,
            bit_len,
            byte_order,
            signed,
            s.factor,
            s.offset,
            min_physical,
            max_physical,
        )
        .map_err(bad)?;
        let last_byte = match byte_order {
            ByteOrder::Intel => (start_bit + bit_len - 1) / 8,
            ByteOrder::Motorola => 7 - u32::from(handle.shift) / 8,
        };
        if u64::from(last_byte) >= m.size {
            return Err(bad("signal runs past the message's DLC"));
        }
        let mut value_table: Vec<ValueName> = dbc
            .value_descriptions_for_signal(m.id, &s.name)
            .unwrap_or(&[])
            .iter()
            .map(|v| ValueName {
                raw: v.id,
                name: v.description.clone(),
            })
            .collect();
        value_table.sort_by_key(|v| v.raw);
        signals.push(SignalInfo {
            name: s.name.clone(),
            start_bit,
            bit_len,
            byte_order,
            signed,
            factor: s.factor,
            offset: s.offset,
            min_physical,
            max_physical,
            unit: s.unit.clone(),
            receivers: s
                .receivers
                .iter()
                .filter(|r| real_node(r))
                .cloned()
                .collect(),
            comment: dbc
                .signal_comment(m.id, &s.name)
                .unwrap_or_default()
                .to_string(),
            value_table,
            handle,
        });
    }
    let find = |name: &str| signals.iter().find(|s| s.name == name);
    let protection = match (
        find(checksum::COUNTER_SIGNAL),
        find(checksum::CHECKSUM_SIGNAL),
    ) {
        (Some(c), Some(k)) => {
            if k.byte_order != ByteOrder::Intel
                || k.start_bit != 56
                || k.bit_len != 8
                || m.size != 8
            {
                return Err(invalid(
                    "`Checksum` must be 56|8@1+ in an 8-byte message".to_string(),
                ));
            }
            if c.bit_len != 4 || c.start_bit + c.bit_len > 56 {
                return Err(invalid(
                    "`RollingCounter` must be 4 bits inside bytes 0..6".to_string(),
                ));
            }
            Some(Protection {
                counter: c.handle,
                checksum: k.handle,
            })
        }
        (None, None) => None,
        _ => {
            return Err(invalid(
                "has only one of `RollingCounter` and `Checksum`".to_string(),
            ))
        }
    };
    Ok(MessageInfo {
        name: m.name.clone(),
        handle: MessageHandle {
            index,
            id,
            extended,
            dlc: m.size as u8,
        },
        sender: m
            .transmitter
            .clone()
            .filter(|t| real_node(t))
            .unwrap_or_default(),
        cycle_time_ms,
        comment: dbc.message_comment(m.id).unwrap_or_default().to_string(),
        signals,
        protection,
    })
}

/// Levenshtein distance over lower-cased characters.
fn edit_distance(a: &str, b: &str) -> usize {
    plant_rt::params::edit_distance(&a.to_lowercase(), &b.to_lowercase())
}

/// Up to five candidates close to `name` (edit distance or substring), or all when none is.
fn near_names<'a>(name: &str, candidates: impl Iterator<Item = &'a str> + Clone) -> String {
    let lower = name.to_lowercase();
    let limit = (name.len() / 3).max(3);
    let mut scored: Vec<(usize, &str)> = candidates
        .clone()
        .filter_map(|c| {
            let d = edit_distance(name, c);
            let cl = c.to_lowercase();
            let sub = !lower.is_empty() && (cl.contains(&lower) || lower.contains(&cl));
            (d <= limit || sub).then_some((if sub { d.min(limit) } else { d }, c))
        })
        .collect();
    scored.sort();
    let names: Vec<&str> = if scored.is_empty() {
        candidates.collect()
    } else {
        scored.into_iter().take(5).map(|(_, c)| c).collect()
    };
    names.join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_rt::test_rng::Xorshift64;

    #[test]
    fn a_message_frame_is_the_standard_constructor_s_frame() {
        // The masked word against the copy of the first `dlc` bytes into zeros, every DLC,
        // both formats, random payloads.
        let mut rng = Xorshift64::new(0x2545_F491_4F6C_DD1D);
        for k in 0..20_000u32 {
            let x = rng.next_u64();
            let extended = k % 2 == 1;
            let handle = MessageHandle {
                index: 0,
                id: (x >> 35) as u32 & if extended { EXTENDED_ID_MAX } else { 0x7FF },
                extended,
                dlc: (k % 9) as u8,
            };
            let data = x.to_le_bytes();
            let mut reference = CanFrame::standard(handle.id, &data[..usize::from(handle.dlc)]);
            if extended {
                reference.id = handle.id & EXTENDED_ID_MAX;
                reference.extended = true;
            }
            assert_eq!(handle.frame(&data), reference, "{handle:?}");
        }
    }

    #[test]
    fn minibus_loads_with_metadata() {
        let net = Network::minibus().unwrap();
        assert_eq!(net.bitrate_bps(), 500_000);
        assert_eq!(net.nodes(), ["PLANT", "HCU", "MCU", "BMS", "ECU"]);
        let cmd = net.message("HCU_MotorCmd").unwrap();
        assert_eq!(cmd.id(), 0x110);
        assert_eq!(cmd.dlc(), 8);
        assert_eq!(cmd.sender, "HCU");
        assert_eq!(cmd.cycle_time_ms, Some(10));
        assert!(cmd.protection.is_some());
        let dir = cmd.signal_info("MotorDirectionCmd").unwrap();
        assert_eq!(dir.value_of("Reverse"), Some(2));
        assert_eq!(dir.value_name(1), Some("Forward"));
        assert_eq!(net.message("BMS_Limits").unwrap().cycle_time_ms, Some(20));
    }

    #[test]
    fn unknown_names_list_near_ones() {
        let net = Network::minibus().unwrap();
        let err = net.message("HCU_MotorCommand").unwrap_err().to_string();
        assert!(
            err.contains("HCU_MotorCommand") && err.contains("HCU_MotorCmd"),
            "{err}"
        );
        let msg = net.message("MCU_Status").unwrap();
        let err = msg.signal("MotorSpd").unwrap_err().to_string();
        assert!(
            err.contains("MCU_Status") && err.contains("MotorSpeed"),
            "{err}"
        );
    }

    #[test]
    fn frame_lookup_and_protection() {
        let net = Network::minibus().unwrap();
        let info = net.message("HCU_MotorCmd").unwrap();
        let p = info.protection.unwrap();
        let mut data = [0u8; 8];
        encode(&mut data, info.signal("MotorTorqueCmd").unwrap(), -42.0);
        p.seal(info.id(), &mut data, 17);
        assert_eq!(p.check(info.id(), &data), (1, true));
        let frame = info.handle.frame(&data);
        assert_eq!(net.message_for_frame(&frame).unwrap().name, "HCU_MotorCmd");
        assert!(net
            .message_for_frame(&CanFrame::standard(0x7FF, &[]))
            .is_none());
    }

    #[test]
    fn rejects_signal_past_dlc() {
        let text = "VERSION \"\"\nNS_ :\nBS_:\nBU_: A\nBO_ 1 M: 2 A\n SG_ S : 8|16@1+ (1,0) [0|0] \"\" A\n";
        let err = Network::from_dbc_str(text).unwrap_err().to_string();
        assert!(err.contains("M.S") && err.contains("DLC"), "{err}");
    }
}
