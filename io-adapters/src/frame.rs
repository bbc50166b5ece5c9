//! The CAN frame as every part of the bench sees it (classic CAN, ISO 11898-1).

use serde::{Deserialize, Serialize};

/// Largest standard (11-bit) identifier.
pub const STANDARD_ID_MAX: u32 = 0x7FF;
/// Largest extended (29-bit) identifier.
pub const EXTENDED_ID_MAX: u32 = 0x1FFF_FFFF;

/// One classic CAN frame: identifier, flags and up to 8 data bytes.
///
/// Fixed size and `Copy`, so frames move through the 1 kHz tick and the SPSC rings without
/// allocating.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CanFrame {
    /// 11-bit or 29-bit identifier (see `extended`).
    pub id: u32,
    /// 29-bit identifier format.
    pub extended: bool,
    /// Remote transmission request (no data on the wire).
    pub rtr: bool,
    /// Error frame (the data bytes carry the error class, as SocketCAN does).
    pub error: bool,
    /// Data length code, 0..=8.
    pub len: u8,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; 8],
}

impl CanFrame {
    /// A data frame with a standard (`extended` false) or extended identifier carrying the
    /// first `len` (at most 8) bytes of `data`. The bytes past `len` are zeroed by one mask over
    /// the payload as a little-endian word (byte `i` is bits `8 i .. 8 i + 7`): the same frame
    /// as copying the first `len` bytes into zeros, without a copy of variable length (a
    /// `memcpy` call per frame on the hot path of every device).
    pub fn data_frame(id: u32, extended: bool, len: u8, data: &[u8; 8]) -> Self {
        let len = len.min(8);
        CanFrame {
            id: id
                & if extended {
                    EXTENDED_ID_MAX
                } else {
                    STANDARD_ID_MAX
                },
            extended,
            rtr: false,
            error: false,
            len,
            data: first_bytes(data, len),
        }
    }

    /// A data frame with a standard identifier. `data` longer than 8 bytes is cut to 8.
    pub fn standard(id: u32, data: &[u8]) -> Self {
        let len = data.len().min(8);
        let mut bytes = [0u8; 8];
        bytes[..len].copy_from_slice(&data[..len]);
        CanFrame {
            id: id & STANDARD_ID_MAX,
            extended: false,
            rtr: false,
            error: false,
            len: len as u8,
            data: bytes,
        }
    }

    /// The payload bytes that are on the wire.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }

    /// The [`payload`](Self::payload) in eight bytes, zeros past the DLC (whatever `data` holds
    /// there): what the codec reads from a shorter payload, as one array, so that each signal of
    /// a 2- to 7-byte message is decoded without first copying a slice of variable length into
    /// zeros (a `memcpy` call per signal: the HCU decodes 15 signals of such messages per step).
    pub fn payload_bytes(&self) -> [u8; 8] {
        first_bytes(&self.data, self.len.min(8))
    }
}

/// The first `len` (0..=8) bytes of `data`, zeros after: one mask over the bytes as a
/// little-endian word (byte `i` is bits `8 i .. 8 i + 7`), no copy of variable length.
fn first_bytes(data: &[u8; 8], len: u8) -> [u8; 8] {
    let keep = if len >= 8 {
        u64::MAX
    } else {
        (1u64 << (8 * u32::from(len))) - 1
    };
    (u64::from_le_bytes(*data) & keep).to_le_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_rt::test_rng::Xorshift64;

    #[test]
    fn payload_bytes_is_the_payload_in_zeros_whatever_lies_past_the_dlc() {
        let mut rng = Xorshift64::new(0xD1B5_4A32_D192_ED03);
        for k in 0..20_000u32 {
            // Any bytes, also past the DLC (a frame from a port need not zero them), DLCs above 8.
            let frame = CanFrame {
                len: (k % 11) as u8,
                data: rng.next_u64().to_le_bytes(),
                ..CanFrame::standard(0x123, &[])
            };
            let mut reference = [0u8; 8];
            reference[..frame.payload().len()].copy_from_slice(frame.payload());
            assert_eq!(frame.payload_bytes(), reference, "{frame:?}");
        }
    }
}
