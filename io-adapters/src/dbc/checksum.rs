//! The one checksum of the minibus network: CRC-8 SAE J1850 with the identifier folded in.
//!
//! Every message with a `Checksum` signal carries it in byte 7 (`SG_ Checksum : 56|8@1+`), and
//! a 4-bit `RollingCounter` in the low nibble of byte 6. The checksum is the CRC-8 of SAE J1850
//! (polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection) computed over
//! `[id & 0xFF, (id >> 8) & 0xFF, data[0], ..., data[6]]`. Folding the identifier in means a
//! payload copied under another identifier fails the check. The same text is in the DBC's `CM_`.

/// CRC-8 SAE J1850 polynomial (x^8 + x^4 + x^3 + x^2 + 1).
pub const J1850_POLY: u8 = 0x1D;
/// CRC-8 SAE J1850 initial value.
pub const J1850_INIT: u8 = 0xFF;
/// CRC-8 SAE J1850 final XOR.
pub const J1850_XOR_OUT: u8 = 0xFF;
/// Byte of the payload that holds the checksum.
pub const CHECKSUM_BYTE: usize = 7;
/// Number of payload bytes covered by the checksum (bytes 0..=6).
pub const COVERED_BYTES: usize = 7;
/// Name of the checksum signal in every protected message.
pub const CHECKSUM_SIGNAL: &str = "Checksum";
/// Name of the rolling-counter signal in every protected message.
pub const COUNTER_SIGNAL: &str = "RollingCounter";
/// The rolling counter counts 0..=15 and wraps.
pub const COUNTER_MODULO: u8 = 16;

/// Table for the J1850 polynomial, built at compile time.
const TABLE: [u8; 256] = {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ J1850_POLY
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

fn update(mut crc: u8, bytes: &[u8]) -> u8 {
    for &b in bytes {
        crc = TABLE[usize::from(crc ^ b)];
    }
    crc
}

/// Plain CRC-8 SAE J1850 of `bytes` (check value: `crc8_j1850(b"123456789") == 0x4B`).
pub fn crc8_j1850(bytes: &[u8]) -> u8 {
    update(J1850_INIT, bytes) ^ J1850_XOR_OUT
}

/// The network checksum of a payload sent under identifier `id` (bytes 0..=6 covered; byte 7,
/// where the checksum goes, is ignored).
pub fn checksum(id: u32, data: &[u8; 8]) -> u8 {
    let id_bytes = [(id & 0xFF) as u8, ((id >> 8) & 0xFF) as u8];
    let crc = update(J1850_INIT, &id_bytes);
    update(crc, &data[..COVERED_BYTES]) ^ J1850_XOR_OUT
}

/// Writes the checksum of `data` under `id` into byte 7.
pub fn seal(id: u32, data: &mut [u8; 8]) {
    data[CHECKSUM_BYTE] = checksum(id, data);
}

/// Whether byte 7 of `data` holds the right checksum for identifier `id`.
pub fn verify(id: u32, data: &[u8; 8]) -> bool {
    data[CHECKSUM_BYTE] == checksum(id, data)
}

/// The counter value that follows `counter` (4 bits, 15 wraps to 0).
pub fn next_counter(counter: u8) -> u8 {
    (counter + 1) % COUNTER_MODULO
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn j1850_check_value() {
        // Standard catalogue check value for CRC-8/SAE-J1850.
        assert_eq!(crc8_j1850(b"123456789"), 0x4B);
    }

    #[test]
    fn id_is_folded_in() {
        let data = [1, 2, 3, 4, 5, 6, 7, 0];
        assert_ne!(checksum(0x110, &data), checksum(0x111, &data));
        let mut sealed = data;
        seal(0x110, &mut sealed);
        assert!(verify(0x110, &sealed));
        assert!(!verify(0x111, &sealed));
        sealed[0] ^= 1;
        assert!(!verify(0x110, &sealed));
    }

    #[test]
    fn checksum_equals_crc_of_id_and_payload() {
        let data = [0xAA, 0x55, 0, 0xFF, 0x10, 0x20, 0x03, 0x99];
        let mut all = vec![0x10, 0x01];
        all.extend_from_slice(&data[..7]);
        assert_eq!(checksum(0x110, &data), crc8_j1850(&all));
    }

    #[test]
    fn counter_wraps() {
        assert_eq!(next_counter(14), 15);
        assert_eq!(next_counter(15), 0);
    }
}
