//! The bits of a classic CAN frame on the wire (ISO 11898-1): CRC-15, bit stuffing, length.

use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};

/// CRC-15/CAN generator polynomial x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1.
pub const CRC15_POLY: u16 = 0x4599;

/// Bits after the CRC sequence, never stuffed: CRC delimiter 1, ACK slot 1, ACK delimiter 1,
/// end of frame 7, interframe space 3.
pub const TRAILER_BITS: u32 = 1 + 1 + 1 + 7 + 3;

/// The bit-by-bit reference: one pass over a frame's bits from SOF to the end of the CRC
/// sequence, the CRC computed as the bits go by and the stuff bits counted on the same stream.
/// The table-driven [`frame_bits`] is tested against it.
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

    #[cfg(test)]
    fn field(&mut self, value: u64, width: u32) {
        for i in (0..width).rev() {
            self.bit((value >> i) & 1 == 1, true);
        }
    }

    #[cfg(test)]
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

/// CRC-15 byte table (MSB first): `CRC15_TABLE[i]` is the register after shifting byte `i` in
/// from a zero register.
const CRC15_TABLE: [u16; 256] = {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = (i as u16) << 7;
        let mut k = 0;
        while k < 8 {
            c = if c & 0x4000 != 0 {
                ((c << 1) ^ CRC15_POLY) & 0x7FFF
            } else {
                (c << 1) & 0x7FFF
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// Stuffing state between bytes: the last bit on the wire (0/1) and the length of its run
/// (1..=4), or the start of the frame; encoded `last * 5 + run` (run 0 = start).
const STUFF_STATES: usize = 10;

/// For each state and byte (MSB first): the stuff bits inserted and the state after it, packed as
/// `count << 4 | state`.
const STUFF_TABLE: [[u8; 256]; STUFF_STATES] = {
    let mut table = [[0u8; 256]; STUFF_STATES];
    let mut state = 0;
    while state < STUFF_STATES {
        let mut byte = 0;
        while byte < 256 {
            let mut last = state / 5;
            let mut run = state % 5;
            let mut count = 0;
            let mut k = 0;
            while k < 8 {
                let bit = (byte >> (7 - k)) & 1;
                if run > 0 && bit == last {
                    run += 1;
                } else {
                    last = bit;
                    run = 1;
                }
                if run == 5 {
                    count += 1;
                    last = 1 - bit;
                    run = 1;
                }
                k += 1;
            }
            table[state][byte] = ((count as u8) << 4) | (last * 5 + run) as u8;
            byte += 1;
        }
        state += 1;
    }
    table
};

/// The frame from SOF to the end of the CRC sequence as one integer, MSB first, and its length.
fn stream(frame: &CanFrame) -> (u128, u32) {
    let mut v: u128 = 0;
    let mut n: u32 = 0;
    let mut push = |value: u64, width: u32| {
        v = (v << width) | u128::from(value & ((1u64 << width) - 1));
        n += width;
    };
    let dlc = u64::from(frame.len.min(8));
    let data_bytes = if frame.rtr { 0 } else { frame.len.min(8) };
    push(0, 1);
    if frame.extended {
        let id = u64::from(frame.id & EXTENDED_ID_MAX);
        push(id >> 18, 11);
        push(1, 1);
        push(1, 1);
        push(id & 0x3FFFF, 18);
        push(u64::from(frame.rtr), 1);
        push(0, 2);
    } else {
        push(u64::from(frame.id & STANDARD_ID_MAX), 11);
        push(u64::from(frame.rtr), 1);
        push(0, 1);
        push(0, 1);
    }
    push(dlc, 4);
    for &byte in &frame.data[..usize::from(data_bytes)] {
        push(u64::from(byte), 8);
    }
    // CRC-15 over the n bits: whole bytes by table, the rest bit by bit.
    let mut crc: u16 = 0;
    let mut left = n;
    while left >= 8 {
        let byte = ((v >> (left - 8)) & 0xFF) as u16;
        crc = ((crc << 8) ^ CRC15_TABLE[usize::from(((crc >> 7) ^ byte) & 0xFF)]) & 0x7FFF;
        left -= 8;
    }
    while left > 0 {
        let bit = ((v >> (left - 1)) & 1) as u16;
        let top = (crc >> 14) & 1;
        crc = (crc << 1) & 0x7FFF;
        if bit ^ top == 1 {
            crc ^= CRC15_POLY;
        }
        left -= 1;
    }
    ((v << 15) | u128::from(crc), n + 15)
}

/// Stuff bits in the first `n` bits of `v` (MSB first), by table a byte at a time.
fn count_stuff(v: u128, n: u32) -> u32 {
    let mut state = 0usize;
    let mut count = 0u32;
    let mut left = n;
    while left >= 8 {
        let byte = ((v >> (left - 8)) & 0xFF) as usize;
        let e = STUFF_TABLE[state][byte];
        count += u32::from(e >> 4);
        state = usize::from(e & 0x0F);
        left -= 8;
    }
    // The last bits: as the table would, bit by bit.
    let (mut last, mut run) = (state / 5, state % 5);
    while left > 0 {
        let bit = ((v >> (left - 1)) & 1) as usize;
        if run > 0 && bit == last {
            run += 1;
        } else {
            last = bit;
            run = 1;
        }
        if run == 5 {
            count += 1;
            last = 1 - bit;
            run = 1;
        }
        left -= 1;
    }
    count
}

/// Bits of the frame before stuffing, SOF to interframe space (111 for an 8-byte standard data
/// frame, 131 for an 8-byte extended one).
pub fn unstuffed_bits(frame: &CanFrame) -> u32 {
    stream(frame).1 + TRAILER_BITS
}

/// Stuff bits the transmitter inserts: one after every five equal consecutive bits from SOF to
/// the end of the CRC sequence (a stuff bit counts towards the next run).
pub fn stuff_bits(frame: &CanFrame) -> u32 {
    let (v, n) = stream(frame);
    count_stuff(v, n)
}

/// Bits the frame occupies on the bus: stuffed SOF..CRC plus delimiter, ACK, EOF and
/// interframe space. Allocation free; table-driven CRC and stuff count.
pub fn frame_bits(frame: &CanFrame) -> u32 {
    let (v, n) = stream(frame);
    n + count_stuff(v, n) + TRAILER_BITS
}

/// Upper bound of [`frame_bits`] for `data_len` bytes: `n + floor((n - 1) / 4)` over the
/// stuffed region of `n` bits (Davis et al. 2007, "CAN schedulability analysis refuted").
pub fn worst_case_frame_bits(extended: bool, data_len: u8) -> u32 {
    let n = if extended { 54 } else { 34 } + 8 * u32::from(data_len.min(8));
    n + (n - 1) / 4 + TRAILER_BITS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_driven_length_equals_the_bit_by_bit_reference() {
        // A deterministic spread of frames: ids, lengths, data patterns with long runs.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for k in 0..20_000u32 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let extended = k % 3 == 0;
            let id = if extended {
                (x as u32) & EXTENDED_ID_MAX
            } else {
                (x as u32) & STANDARD_ID_MAX
            };
            let len = (k % 9) as u8;
            let mut data = [0u8; 8];
            for (i, d) in data.iter_mut().enumerate() {
                *d = match k % 4 {
                    0 => 0,
                    1 => 0xFF,
                    _ => (x >> (8 * i)) as u8,
                };
            }
            let frame = CanFrame {
                id,
                extended,
                rtr: k % 17 == 0,
                error: false,
                len,
                data,
            };
            let reference = Scan::of(&frame);
            assert_eq!(
                frame_bits(&frame),
                reference.len + reference.stuff + TRAILER_BITS,
                "{frame:?}"
            );
            assert_eq!(stuff_bits(&frame), reference.stuff);
        }
    }
}
