//! The bits of a classic CAN frame on the wire (ISO 11898-1): CRC-15, bit stuffing, length.

use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};

/// CRC-15/CAN generator polynomial x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1.
pub const CRC15_POLY: u16 = 0x4599;

/// Bits after the CRC sequence, never stuffed: CRC delimiter 1, ACK slot 1, ACK delimiter 1,
/// end of frame 7, interframe space 3.
pub const TRAILER_BITS: u32 = 1 + 1 + 1 + 7 + 3;

/// One pass over a frame's bits from SOF to the end of the CRC sequence: the CRC is computed as
/// the bits go by, and the stuff bits are counted on the same stream (no bit buffer).
#[derive(Default)]
struct Scan {
    crc: u16,
    len: u32,
    stuff: u32,
    run: u32,
    last: Option<bool>,
}

impl Scan {
    fn bit(&mut self, bit: bool, into_crc: bool) {
        self.len += 1;
        if into_crc {
            let top = (self.crc >> 14) & 1 == 1;
            self.crc = (self.crc << 1) & 0x7FFF;
            if bit ^ top {
                self.crc ^= CRC15_POLY;
            }
        }
        // One stuff bit after every five equal consecutive bits; it starts a new run.
        if Some(bit) == self.last {
            self.run += 1;
        } else {
            self.last = Some(bit);
            self.run = 1;
        }
        if self.run == 5 {
            self.stuff += 1;
            self.last = Some(!bit);
            self.run = 1;
        }
    }

    fn field(&mut self, value: u64, width: u32) {
        for i in (0..width).rev() {
            self.bit((value >> i) & 1 == 1, true);
        }
    }

    fn of(frame: &CanFrame) -> Scan {
        let mut b = Scan::default();
        let dlc = u64::from(frame.len.min(8));
        let data_bytes = if frame.rtr { 0 } else { frame.len.min(8) };
        b.field(0, 1); // SOF, dominant
        if frame.extended {
            let id = u64::from(frame.id & EXTENDED_ID_MAX);
            b.field(id >> 18, 11); // base identifier
            b.field(1, 1); // SRR, recessive
            b.field(1, 1); // IDE, recessive
            b.field(id & 0x3FFFF, 18); // identifier extension
            b.field(u64::from(frame.rtr), 1);
            b.field(0, 2); // r1, r0
        } else {
            b.field(u64::from(frame.id & STANDARD_ID_MAX), 11);
            b.field(u64::from(frame.rtr), 1);
            b.field(0, 1); // IDE, dominant
            b.field(0, 1); // r0
        }
        b.field(dlc, 4);
        for &byte in &frame.data[..usize::from(data_bytes)] {
            b.field(u64::from(byte), 8);
        }
        let crc = b.crc;
        for i in (0..15).rev() {
            b.bit((crc >> i) & 1 == 1, false);
        }
        b
    }
}

/// CRC-15/CAN over a sequence of bits (initial value 0, as ISO 11898-1 section 10.4.2.6).
pub fn crc15(bits: impl IntoIterator<Item = bool>) -> u16 {
    let mut scan = Scan::default();
    for bit in bits {
        scan.bit(bit, true);
    }
    scan.crc
}

/// Bits of the frame before stuffing, SOF to interframe space (111 for an 8-byte standard data
/// frame, 131 for an 8-byte extended one).
pub fn unstuffed_bits(frame: &CanFrame) -> u32 {
    Scan::of(frame).len + TRAILER_BITS
}

/// Stuff bits the transmitter inserts: one after every five equal consecutive bits from SOF to
/// the end of the CRC sequence (a stuff bit counts towards the next run).
pub fn stuff_bits(frame: &CanFrame) -> u32 {
    Scan::of(frame).stuff
}

/// Bits the frame occupies on the bus: stuffed SOF..CRC plus delimiter, ACK, EOF and
/// interframe space. Allocation free, one pass.
pub fn frame_bits(frame: &CanFrame) -> u32 {
    let scan = Scan::of(frame);
    scan.len + scan.stuff + TRAILER_BITS
}

/// Upper bound of [`frame_bits`] for `data_len` bytes: `n + floor((n - 1) / 4)` over the
/// stuffed region of `n` bits (Davis et al. 2007, "CAN schedulability analysis refuted").
pub fn worst_case_frame_bits(extended: bool, data_len: u8) -> u32 {
    let n = if extended { 54 } else { 34 } + 8 * u32::from(data_len.min(8));
    n + (n - 1) / 4 + TRAILER_BITS
}
