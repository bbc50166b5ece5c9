//! The bits of a classic CAN frame on the wire (ISO 11898-1): CRC-15, bit stuffing, length.

use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};

/// CRC-15/CAN generator polynomial x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1.
pub const CRC15_POLY: u16 = 0x4599;

/// Bits after the CRC sequence, never stuffed: CRC delimiter 1, ACK slot 1, ACK delimiter 1,
/// end of frame 7, interframe space 3.
pub const TRAILER_BITS: u32 = 1 + 1 + 1 + 7 + 3;

/// Largest number of bits an unstuffed region of a frame can have (extended, 8 bytes, CRC).
const MAX_STUFFED_REGION: usize = 1 + 11 + 1 + 1 + 18 + 1 + 2 + 4 + 64 + 15;

/// A frame's bit stream from SOF to the end of the CRC sequence, before stuffing.
struct RawBits {
    bits: [bool; MAX_STUFFED_REGION],
    len: usize,
}

impl RawBits {
    fn new() -> Self {
        RawBits {
            bits: [false; MAX_STUFFED_REGION],
            len: 0,
        }
    }

    fn push(&mut self, value: u64, width: u32) {
        for i in (0..width).rev() {
            self.bits[self.len] = (value >> i) & 1 == 1;
            self.len += 1;
        }
    }
}

/// CRC-15/CAN over a sequence of bits (initial value 0, as ISO 11898-1 section 10.4.2.6).
pub fn crc15(bits: impl IntoIterator<Item = bool>) -> u16 {
    let mut crc: u16 = 0;
    for bit in bits {
        let top = (crc >> 14) & 1 == 1;
        crc = (crc << 1) & 0x7FFF;
        if bit ^ top {
            crc ^= CRC15_POLY;
        }
    }
    crc
}

fn raw_bits(frame: &CanFrame) -> RawBits {
    let mut b = RawBits::new();
    let dlc = u64::from(frame.len.min(8));
    let data_bytes = if frame.rtr { 0 } else { frame.len.min(8) };
    b.push(0, 1); // SOF, dominant
    if frame.extended {
        let id = u64::from(frame.id & EXTENDED_ID_MAX);
        b.push(id >> 18, 11); // base identifier
        b.push(1, 1); // SRR, recessive
        b.push(1, 1); // IDE, recessive
        b.push(id & 0x3FFFF, 18); // identifier extension
        b.push(u64::from(frame.rtr), 1);
        b.push(0, 2); // r1, r0
    } else {
        b.push(u64::from(frame.id & STANDARD_ID_MAX), 11);
        b.push(u64::from(frame.rtr), 1);
        b.push(0, 1); // IDE, dominant
        b.push(0, 1); // r0
    }
    b.push(dlc, 4);
    for &byte in &frame.data[..usize::from(data_bytes)] {
        b.push(u64::from(byte), 8);
    }
    let crc = crc15(b.bits[..b.len].iter().copied());
    b.push(u64::from(crc), 15);
    b
}

/// Bits of the frame before stuffing, SOF to interframe space (111 for an 8-byte standard data
/// frame, 131 for an 8-byte extended one).
pub fn unstuffed_bits(frame: &CanFrame) -> u32 {
    raw_bits(frame).len as u32 + TRAILER_BITS
}

/// Stuff bits the transmitter inserts: one after every five equal consecutive bits from SOF to
/// the end of the CRC sequence (a stuff bit counts towards the next run).
pub fn stuff_bits(frame: &CanFrame) -> u32 {
    let raw = raw_bits(frame);
    let mut count = 0;
    let mut run = 0;
    let mut last = None;
    for &bit in &raw.bits[..raw.len] {
        if Some(bit) == last {
            run += 1;
        } else {
            last = Some(bit);
            run = 1;
        }
        if run == 5 {
            count += 1;
            last = Some(!bit); // the stuff bit starts a new run of length 1
            run = 1;
        }
    }
    count
}

/// Bits the frame occupies on the bus: stuffed SOF..CRC plus delimiter, ACK, EOF and
/// interframe space. Allocation free.
pub fn frame_bits(frame: &CanFrame) -> u32 {
    unstuffed_bits(frame) + stuff_bits(frame)
}

/// Upper bound of [`frame_bits`] for `data_len` bytes: `n + floor((n - 1) / 4)` over the
/// stuffed region of `n` bits (Davis et al. 2007, "CAN schedulability analysis refuted").
pub fn worst_case_frame_bits(extended: bool, data_len: u8) -> u32 {
    let n = if extended { 54 } else { 34 } + 8 * u32::from(data_len.min(8));
    n + (n - 1) / 4 + TRAILER_BITS
}
