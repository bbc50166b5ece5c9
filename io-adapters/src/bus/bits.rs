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

/// The CRC-15 register after one byte and then `j` zero bytes, from a zero register:
/// `CRC15_AFTER[j][byte]` (row 0 is [`CRC15_TABLE`]). The CRC is linear over GF(2), so the
/// register after a header and `n` data bytes is the register after the header and `n` zero
/// bytes (kept in the [`Header`]) xor `CRC15_AFTER[n - 1 - k][data[k]]` over the bytes: eight
/// independent look-ups instead of a chain of eight dependent ones.
const CRC15_AFTER: [[u16; 256]; 8] = {
    let mut table = [[0u16; 256]; 8];
    table[0] = CRC15_TABLE;
    let mut j = 1;
    while j < 8 {
        let mut b = 0;
        while b < 256 {
            let c = table[j - 1][b];
            // One zero byte through the register (`crc15_byte(c, 0)`).
            table[j][b] = ((c << 8) ^ CRC15_TABLE[((c >> 7) & 0xFF) as usize]) & 0x7FFF;
            b += 1;
        }
        j += 1;
    }
    table
};

/// Stuffing state between bytes: the last bit on the wire (0/1) and the length of its run
/// (1..=4), or the start of the frame; encoded `last * 5 + run` (run 0 = start).
const STUFF_STATES: usize = 10;

/// Rows of the stuffing tables: the [`STUFF_STATES`] states and six rows of zeros that no entry
/// leads to (every state in the tables is below 10, tested). With 16 rows a state taken from an
/// entry by `& 0x0F` indexes a table without a bounds check: two instructions a data byte.
const STUFF_ROWS: usize = 16;

/// The stuff bits inserted in the `bits` low bits of `chunk` (MSB first), entered in stuffing
/// state `state`, and the state after them, packed as `count << 4 | state`.
const fn stuff_step(state: usize, chunk: usize, bits: usize) -> u8 {
    let mut last = state / 5;
    let mut run = state % 5;
    let mut count = 0;
    let mut k = 0;
    while k < bits {
        let bit = (chunk >> (bits - 1 - k)) & 1;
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
    ((count as u8) << 4) | (last * 5 + run) as u8
}

/// For each state and byte (MSB first): the stuff bits inserted and the state after it, packed as
/// `count << 4 | state`.
const STUFF_TABLE: [[u8; 256]; STUFF_ROWS] = {
    let mut table = [[0u8; 256]; STUFF_ROWS];
    let mut state = 0;
    while state < STUFF_STATES {
        let mut byte = 0;
        while byte < 256 {
            table[state][byte] = stuff_step(state, byte, 8);
            byte += 1;
        }
        state += 1;
    }
    table
};

/// The first `r` bits of a frame (`r` = 0..=7, the part of its length beyond whole bytes), from
/// the start state: `STUFF_HEAD[r][chunk]`, packed as in [`STUFF_TABLE`]. With it the rest of the
/// stream is whole bytes.
const STUFF_HEAD: [[u8; 128]; 8] = {
    let mut table = [[0u8; 128]; 8];
    let mut r = 0;
    while r < 8 {
        let mut chunk = 0;
        while chunk < (1 << r) {
            table[r][chunk] = stuff_step(0, chunk, r);
            chunk += 1;
        }
        r += 1;
    }
    table
};

/// The last 7 bits of the CRC sequence (15 = 8 + 7), entered in any state:
/// `STUFF_7[state][chunk]`, packed as in [`STUFF_TABLE`].
const STUFF_7: [[u8; 128]; STUFF_ROWS] = {
    let mut table = [[0u8; 128]; STUFF_ROWS];
    let mut state = 0;
    while state < STUFF_STATES {
        let mut chunk = 0;
        while chunk < 128 {
            table[state][chunk] = stuff_step(state, chunk, 7);
            chunk += 1;
        }
        state += 1;
    }
    table
};

/// The wire state after a frame's header (SOF, arbitration field, control field up to the
/// DLC): what the CRC-15 register and the stuffing state are when the data field starts. It
/// depends only on the identifier, its format, RTR and the DLC, which a cyclic message keeps
/// from frame to frame, so the bus keeps it per memo slot ([`Header::of`] runs once per
/// identifier) and a frame whose data changed costs only its data bytes and the CRC
/// ([`Header::frame_bits`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// CRC-15 register after the header's bits and then `data_bytes` zero bytes: the data's own
    /// part is xored in by [`CRC15_AFTER`].
    crc_zero_data: u16,
    /// Stuffing state after them (as in [`STUFF_TABLE`]).
    stuff_state: u8,
    /// Stuff bits inserted in them.
    stuff: u8,
    /// Unstuffed bits of the header (19 standard, 39 extended).
    header_bits: u8,
    /// Data bytes on the wire (0 for a remote frame).
    data_bytes: u8,
}

impl Header {
    /// The header of `frame`: its bits as one integer (MSB first, zero above), the CRC a byte at
    /// a time by table with zeros in front (a zero-initialised CRC ignores leading zeros), the
    /// stuff count over the leading `n mod 8` bits by [`STUFF_HEAD`] and whole bytes after.
    pub fn of(frame: &CanFrame) -> Header {
        let mut v: u64 = 0;
        let mut n: u32 = 0;
        let mut push = |value: u64, width: u32| {
            v = (v << width) | (value & ((1u64 << width) - 1));
            n += width;
        };
        push(0, 1); // SOF, dominant
        if frame.extended {
            let id = u64::from(frame.id & EXTENDED_ID_MAX);
            push(id >> 18, 11); // base identifier
            push(1, 1); // SRR, recessive
            push(1, 1); // IDE, recessive
            push(id & 0x3FFFF, 18); // identifier extension
            push(u64::from(frame.rtr), 1);
            push(0, 2); // r1, r0
        } else {
            push(u64::from(frame.id & STANDARD_ID_MAX), 11);
            push(u64::from(frame.rtr), 1);
            push(0, 1); // IDE, dominant
            push(0, 1); // r0
        }
        push(u64::from(frame.len.min(8)), 4); // DLC
        let mut crc: u16 = 0;
        let mut left = n.div_ceil(8) * 8;
        while left > 0 {
            crc = crc15_byte(crc, ((v >> (left - 8)) & 0xFF) as u8);
            left -= 8;
        }
        let data_bytes = if frame.rtr { 0 } else { frame.len.min(8) };
        let crc_zero_data = (0..data_bytes).fold(crc, |crc, _| crc15_byte(crc, 0));
        let head = n % 8;
        let mut left = n - head;
        let e = STUFF_HEAD[head as usize][((v >> left) & 0x7F) as usize];
        let mut stuff = e >> 4;
        let mut state = e & 0x0F;
        while left >= 8 {
            let e = STUFF_TABLE[usize::from(state)][((v >> (left - 8)) & 0xFF) as usize];
            stuff += e >> 4;
            state = e & 0x0F;
            left -= 8;
        }
        Header {
            crc_zero_data,
            stuff_state: state,
            stuff,
            header_bits: n as u8,
            data_bytes,
        }
    }

    /// Whether frames `a` and `b` have the same header (identifier, format, RTR, DLC), so that
    /// the [`Header`] of one is that of the other.
    pub fn same_header(a: &CanFrame, b: &CanFrame) -> bool {
        a.id == b.id && a.extended == b.extended && a.rtr == b.rtr && a.len == b.len
    }

    /// Stuff bits of a frame with this header and `frame`'s data, SOF to the end of the CRC
    /// sequence, and the unstuffed bits in the same span: the data bytes through the CRC and
    /// stuffing tables from the header's state, then the CRC's 15 bits (7 by [`STUFF_7`], 8 by
    /// [`STUFF_TABLE`]).
    fn stuff_and_bits(self, frame: &CanFrame) -> (u32, u32) {
        let (stuff, unstuffed, _) = self.stuff_bits_crc(frame);
        (stuff, unstuffed)
    }

    /// [`stuff_and_bits`](Self::stuff_and_bits) and the CRC-15 of the frame.
    fn stuff_bits_crc(self, frame: &CanFrame) -> (u32, u32, u16) {
        let n = usize::from(self.data_bytes);
        let mut crc = self.crc_zero_data;
        let mut state = usize::from(self.stuff_state & 0x0F);
        let mut stuff = u32::from(self.stuff);
        // Byte `k` of `n` is followed by `n - 1 - k` bytes: its row of `CRC15_AFTER`.
        for (&byte, after) in frame.data[..n].iter().zip(CRC15_AFTER[..n].iter().rev()) {
            crc ^= after[usize::from(byte)];
            let e = STUFF_TABLE[state][usize::from(byte)];
            stuff += u32::from(e >> 4);
            state = usize::from(e & 0x0F);
        }
        let e = STUFF_7[state][usize::from((crc >> 8) & 0x7F)];
        stuff += u32::from(e >> 4);
        let e = STUFF_TABLE[usize::from(e & 0x0F)][usize::from(crc & 0xFF)];
        stuff += u32::from(e >> 4);
        let unstuffed = u32::from(self.header_bits) + 8 * u32::from(self.data_bytes) + 15;
        (stuff, unstuffed, crc)
    }

    /// [`frame_bits`] of `frame`, which must have this header ([`same_header`](Self::same_header)
    /// with the frame it was computed from).
    pub fn frame_bits(self, frame: &CanFrame) -> u32 {
        let (stuff, unstuffed) = self.stuff_and_bits(frame);
        unstuffed + stuff + TRAILER_BITS
    }
}

/// One byte (MSB first) into the CRC-15 register by [`CRC15_TABLE`], from any register value.
#[inline]
fn crc15_byte(crc: u16, byte: u8) -> u16 {
    ((crc << 8) ^ CRC15_TABLE[usize::from(((crc >> 7) ^ u16::from(byte)) & 0xFF)]) & 0x7FFF
}

/// Bits of the frame before stuffing, SOF to interframe space (111 for an 8-byte standard data
/// frame, 131 for an 8-byte extended one).
pub fn unstuffed_bits(frame: &CanFrame) -> u32 {
    Header::of(frame).stuff_and_bits(frame).1 + TRAILER_BITS
}

/// Stuff bits the transmitter inserts: one after every five equal consecutive bits from SOF to
/// the end of the CRC sequence (a stuff bit counts towards the next run).
pub fn stuff_bits(frame: &CanFrame) -> u32 {
    Header::of(frame).stuff_and_bits(frame).0
}

/// Bits the frame occupies on the bus: stuffed SOF..CRC plus delimiter, ACK, EOF and
/// interframe space. Allocation free; table-driven CRC and stuff count, a byte at a time.
pub fn frame_bits(frame: &CanFrame) -> u32 {
    Header::of(frame).frame_bits(frame)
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
    use plant_rt::test_rng::Xorshift64;

    #[test]
    fn every_stuffing_table_entry_leads_to_one_of_the_ten_states() {
        // The padding rows (10..16) are never entered, so their zeros are never read.
        let heads = STUFF_HEAD.iter().flat_map(|row| row.iter());
        let rows = STUFF_TABLE[..STUFF_STATES]
            .iter()
            .flat_map(|row| row.iter())
            .chain(STUFF_7[..STUFF_STATES].iter().flat_map(|row| row.iter()));
        for &e in heads.chain(rows) {
            assert!(usize::from(e & 0x0F) < STUFF_STATES, "{e:#x}");
        }
        // And the real rows are the computed ones.
        for state in 0..STUFF_STATES {
            for (byte, &e) in STUFF_TABLE[state].iter().enumerate() {
                assert_eq!(e, stuff_step(state, byte, 8));
            }
            for (chunk, &e) in STUFF_7[state].iter().enumerate() {
                assert_eq!(e, stuff_step(state, chunk, 7));
            }
        }
    }

    #[test]
    fn table_driven_length_equals_the_bit_by_bit_reference() {
        // A deterministic spread of frames: ids, lengths, data patterns with long runs.
        let mut rng = Xorshift64::new(0x9E37_79B9_7F4A_7C15);
        for k in 0..20_000u32 {
            let x = rng.next_u64();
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
            assert_eq!(Header::of(&frame).stuff_bits_crc(&frame).2, reference.crc);
            assert_eq!(stuff_bits(&frame), reference.stuff);
        }
    }

    #[test]
    fn a_header_of_one_frame_gives_the_reference_length_of_frames_with_other_data() {
        // The memo's use: the header state computed once, then frames that differ only in
        // their data (random bytes, and all-zero / all-one bytes for long runs across the
        // header's end and the CRC).
        let mut rng = Xorshift64::new(0xD1B5_4A32_D192_ED03);
        let mut next = || rng.next_u64();
        for k in 0..5_000u32 {
            let r = next();
            let extended = k % 2 == 0;
            let id = if extended {
                (r as u32) & EXTENDED_ID_MAX
            } else {
                (r as u32) & STANDARD_ID_MAX
            };
            let mut frame = CanFrame {
                id,
                extended,
                rtr: k % 11 == 0,
                error: false,
                len: ((r >> 40) % 9) as u8,
                data: [0; 8],
            };
            let header = Header::of(&frame);
            for j in 0..8u32 {
                let d = next();
                for (i, b) in frame.data.iter_mut().enumerate() {
                    *b = match j % 4 {
                        0 => 0,
                        1 => 0xFF,
                        2 => (d >> (8 * i)) as u8 & 0xF0,
                        _ => (d >> (8 * i)) as u8,
                    };
                }
                let reference = Scan::of(&frame);
                assert_eq!(
                    header.frame_bits(&frame),
                    reference.len + reference.stuff + TRAILER_BITS,
                    "{frame:?}"
                );
                assert_eq!(header.stuff_bits_crc(&frame).2, reference.crc, "{frame:?}");
                assert_eq!(unstuffed_bits(&frame), reference.len + TRAILER_BITS);
            }
        }
    }
}
