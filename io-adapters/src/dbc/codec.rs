//! Signal encoding and decoding from precomputed [`SignalHandle`]s: no string look-up and no
//! allocation, so it runs inside the 1 kHz tick.

/// Byte order of a signal in the payload (`@1` Intel, `@0` Motorola in DBC syntax).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ByteOrder {
    /// Little endian (Intel, `@1`): the start bit is the least significant bit.
    Intel,
    /// Big endian (Motorola, `@0`): the start bit is the most significant bit, in the DBC's
    /// "sawtooth" bit numbering.
    Motorola,
}

/// Everything needed to encode or decode one signal, computed once at set-up.
///
/// The payload is viewed as one 64-bit word (little-endian word for Intel signals, big-endian
/// word for Motorola ones); the signal is the field `(word >> shift) & mask`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalHandle {
    pub(crate) shift: u8,
    pub(crate) bit_len: u8,
    pub(crate) byte_order: ByteOrder,
    pub(crate) signed: bool,
    /// Factor 1 and offset 0: [`encode_integer`] writes a whole number in range as it is. Formed
    /// once here instead of two float comparisons per call (2.3 M calls a NEDC).
    plain_integer: bool,
    /// The signal's `bit_len` low bits set (see [`mask`](SignalHandle::mask)), formed once here:
    /// every encode and decode uses it.
    field_mask: u64,
    pub(crate) factor: f64,
    pub(crate) offset: f64,
    /// Smallest raw value allowed (signal range intersected with the field range).
    pub(crate) raw_lo: f64,
    /// Largest raw value allowed.
    pub(crate) raw_hi: f64,
}

/// What [`encode`] had to do to fit a physical value into the signal.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Clamp {
    /// The value was inside the range; only rounded to the resolution.
    None,
    /// The value was below the signal's minimum; the minimum was sent.
    Low,
    /// The value was above the signal's maximum; the maximum was sent.
    High,
    /// The value was NaN; zero (clamped into the range) was sent.
    NotANumber,
}

impl Clamp {
    /// Whether the sent value differs from the requested one by more than rounding.
    pub fn is_clamped(self) -> bool {
        self != Clamp::None
    }
}

impl SignalHandle {
    /// Builds a handle; `start_bit` in DBC numbering. Checks the field fits in 8 bytes.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        start_bit: u32,
        bit_len: u32,
        byte_order: ByteOrder,
        signed: bool,
        factor: f64,
        offset: f64,
        min_physical: f64,
        max_physical: f64,
    ) -> Result<Self, &'static str> {
        if bit_len == 0 || bit_len > 64 {
            return Err("length must be 1..=64 bits");
        }
        if factor == 0.0 || !factor.is_finite() || !offset.is_finite() {
            return Err("factor must be finite and non-zero, offset finite");
        }
        let shift = match byte_order {
            ByteOrder::Intel => {
                if start_bit + bit_len > 64 {
                    return Err("Intel signal runs past byte 7");
                }
                start_bit
            }
            ByteOrder::Motorola => {
                if start_bit > 63 {
                    return Err("start bit past byte 7");
                }
                let msb = (7 - start_bit / 8) * 8 + start_bit % 8;
                if msb + 1 < bit_len {
                    return Err("Motorola signal runs past byte 7");
                }
                msb + 1 - bit_len
            }
        };
        let (field_lo, field_hi) = if signed {
            (
                -(2f64.powi(bit_len as i32 - 1)),
                2f64.powi(bit_len as i32 - 1) - 1.0,
            )
        } else {
            (0.0, 2f64.powi(bit_len as i32) - 1.0)
        };
        let (mut raw_lo, mut raw_hi) = (field_lo, field_hi);
        // DBC convention: [0|0] means "no range given".
        if !(min_physical == 0.0 && max_physical == 0.0) {
            let a = (min_physical - offset) / factor;
            let b = (max_physical - offset) / factor;
            let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
            // A tolerance so that 300 / 0.1 = 2999.9999999999995 still admits raw 3000.
            raw_lo = raw_lo.max((lo - 1e-6).ceil());
            raw_hi = raw_hi.min((hi + 1e-6).floor());
        }
        if raw_lo > raw_hi {
            return Err("range [min|max] holds no raw value of the field");
        }
        Ok(SignalHandle {
            shift: shift as u8,
            bit_len: bit_len as u8,
            byte_order,
            signed,
            plain_integer: factor == 1.0 && offset == 0.0,
            // One shift without a branch: `bit_len` is 1..=64 (checked above), so the shift is
            // 0..=63.
            field_mask: u64::MAX >> (64 - bit_len),
            factor,
            offset,
            raw_lo,
            raw_hi,
        })
    }

    /// The signal's `bit_len` low bits set (formed in `new`).
    fn mask(self) -> u64 {
        self.field_mask
    }

    /// Physical value of one raw step (the factor's magnitude).
    pub fn resolution(self) -> f64 {
        self.factor.abs()
    }

    /// Smallest physical value the signal can carry (after range and field limits).
    pub fn min_physical(self) -> f64 {
        let a = self.raw_lo * self.factor + self.offset;
        let b = self.raw_hi * self.factor + self.offset;
        a.min(b)
    }

    /// Largest physical value the signal can carry (after range and field limits).
    pub fn max_physical(self) -> f64 {
        let a = self.raw_lo * self.factor + self.offset;
        let b = self.raw_hi * self.factor + self.offset;
        a.max(b)
    }

    /// Length of the signal in bits.
    pub fn bit_len(self) -> u8 {
        self.bit_len
    }

    /// Byte order of the signal.
    pub fn byte_order(self) -> ByteOrder {
        self.byte_order
    }

    /// Whether the raw value is two's complement.
    pub fn is_signed(self) -> bool {
        self.signed
    }

    fn read_word(self, data: &[u8; 8]) -> u64 {
        match self.byte_order {
            ByteOrder::Intel => u64::from_le_bytes(*data),
            ByteOrder::Motorola => u64::from_be_bytes(*data),
        }
    }

    fn write_word(self, data: &mut [u8; 8], word: u64) {
        *data = match self.byte_order {
            ByteOrder::Intel => word.to_le_bytes(),
            ByteOrder::Motorola => word.to_be_bytes(),
        };
    }
}

/// Writes the raw bits of `signal` into `data`, leaving the other bits alone.
#[inline]
pub fn encode_raw(data: &mut [u8; 8], signal: SignalHandle, raw: u64) {
    let mask = signal.mask();
    let shift = u32::from(signal.shift);
    let word = signal.read_word(data);
    let word = (word & !(mask << shift)) | ((raw & mask) << shift);
    signal.write_word(data, word);
}

/// The raw bits of `signal` in `data` (zero-extended); bytes past `data.len()` read as zero.
#[inline]
pub fn decode_raw(data: &[u8], signal: SignalHandle) -> u64 {
    // A whole 8-byte payload (6 of the minibus network's 13 messages, the HCU's busiest inputs)
    // is read as it is; a shorter one is copied into zeros first (a copy of variable length is a
    // call to memmove).
    let bytes = match <[u8; 8]>::try_from(data) {
        Ok(bytes) => bytes,
        Err(_) => {
            let mut bytes = [0u8; 8];
            let n = data.len().min(8);
            bytes[..n].copy_from_slice(&data[..n]);
            bytes
        }
    };
    (signal.read_word(&bytes) >> signal.shift) & signal.mask()
}

/// `x.round()` (half away from zero) without the call into libm that `f64::round` is on
/// x86-64 without SSE4.1: below 2^52 in magnitude `x` is its integer part plus an exactly
/// representable fraction, so truncating through `i64` and comparing the fraction with 1/2
/// gives the same integer. The sign of a zero result may differ (`-0.3` gives `+0.0`), which
/// [`encode`] does not see: it compares and converts the value to an integer. Above 2^52 every
/// float is an integer already; NaN is handled by the caller.
#[inline]
fn round_half_away(x: f64) -> f64 {
    const EXACT: f64 = 4_503_599_627_370_496.0; // 2^52
    if x.abs() < EXACT {
        let t = x as i64 as f64;
        let fraction = x - t;
        if fraction >= 0.5 {
            t + 1.0
        } else if fraction <= -0.5 {
            t - 1.0
        } else {
            t
        }
    } else {
        x
    }
}

/// Encodes `physical` into `data`: `raw = round((physical - offset) / factor)`, clamped to the
/// signal's `[min|max]` and to what its bits can hold. Returns what clamping was needed.
#[inline]
pub fn encode(data: &mut [u8; 8], signal: SignalHandle, physical: f64) -> Clamp {
    let (raw, clamp) = if physical.is_nan() {
        let zero = (-signal.offset / signal.factor).round();
        (zero.clamp(signal.raw_lo, signal.raw_hi), Clamp::NotANumber)
    } else {
        let raw = round_half_away((physical - signal.offset) / signal.factor);
        if raw < signal.raw_lo {
            let c = if signal.factor > 0.0 {
                Clamp::Low
            } else {
                Clamp::High
            };
            (signal.raw_lo, c)
        } else if raw > signal.raw_hi {
            let c = if signal.factor > 0.0 {
                Clamp::High
            } else {
                Clamp::Low
            };
            (signal.raw_hi, c)
        } else {
            (raw, Clamp::None)
        }
    };
    // `raw` is an integer in [raw_lo, raw_hi], inside the field's range as an f64. An unsigned
    // field of at most 62 bits holds at most 2^62 there (its top value 2^62 - 1 rounds up to
    // 2^62 as an f64), below 2^63, where `as i64` (one conversion instruction) is exactly
    // `as u64` (a branchy sequence for values up to 2^64 on x86-64). A 63-bit field's top is
    // 2^63, where the two differ, so it and 64-bit fields convert out of line, and the common
    // conversion is not computed beside the wide one and selected (as the compiler did when both
    // were inline).
    let bits = if signal.signed || signal.bit_len <= 62 {
        (raw as i64) as u64
    } else {
        unsigned_wide(raw)
    };
    encode_raw(data, signal, bits);
    clamp
}

/// `raw as u64`, for an unsigned field of 63 or 64 bits (none on the minibus network).
#[cold]
#[inline(never)]
fn unsigned_wide(raw: f64) -> u64 {
    raw as u64
}

/// [`encode`] of a small whole number (a flag, a state, a gear): the same bytes and the same
/// [`Clamp`]. For a plain integer signal (factor 1, offset 0) whose range holds `value`, that
/// encode is `raw = value` (`(v - 0) / 1` and the rounding are exact, nothing is clamped, and
/// `value` fits the field), so the raw bits are written at once, without the division,
/// rounding, clamps and conversions; any other signal or value goes through [`encode`].
#[inline]
pub fn encode_integer(data: &mut [u8; 8], signal: SignalHandle, value: u8) -> Clamp {
    let v = f64::from(value);
    if signal.plain_integer && signal.raw_lo <= v && v <= signal.raw_hi {
        encode_raw(data, signal, u64::from(value));
        Clamp::None
    } else {
        encode(data, signal, v)
    }
}

/// Decodes the physical value of `signal` from `data`: `raw * factor + offset`.
#[inline]
pub fn decode(data: &[u8], signal: SignalHandle) -> f64 {
    let bits = decode_raw(data, signal);
    let raw = if signal.signed && signal.bit_len < 64 {
        let unused = 64 - u32::from(signal.bit_len);
        (((bits << unused) as i64) >> unused) as f64
    } else if signal.signed || signal.bit_len < 64 {
        // A signed 64-bit field as it is; an unsigned field of at most 63 bits holds less than
        // 2^63, where `i64` is the same integer and its conversion (one instruction) rounds it
        // as the `u64` one (a longer sequence on x86-64) does.
        bits as i64 as f64
    } else {
        bits as f64
    };
    raw * signal.factor + signal.offset
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_rt::test_rng::Xorshift64;

    #[test]
    fn round_half_away_is_f64_round_up_to_the_sign_of_zero() {
        let mut rng = Xorshift64::new(0x9E37_79B9_7F4A_7C15);
        let mut values = vec![
            0.5,
            -0.5,
            1.5,
            -2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            -4_503_599_627_370_497.0,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            0.0,
            -0.0,
        ];
        for k in 0..200_000i32 {
            let x = rng.next_u64();
            // Uniform bit patterns, and halves and near-halves of every magnitude.
            values.push(f64::from_bits(x));
            let scale = 2f64.powi(k % 60 - 4);
            let half = ((x % 10_000) as f64 + 0.5) * if k % 2 == 0 { 1.0 } else { -1.0 };
            values.push(half * scale);
            values.push(f64::from_bits(half.to_bits() + 1));
            values.push(f64::from_bits(half.to_bits() - 1));
        }
        for v in values.into_iter().filter(|v| !v.is_nan()) {
            let (ours, std) = (round_half_away(v), v.round());
            assert!(ours == std, "{v:e}: {ours:e} vs {std:e}");
        }
    }

    /// A field for case `k` of the random tests: every length 1..=64 in turn, both byte orders,
    /// at a start bit (from `r`) that leaves room for it, signed or not, with one of a few
    /// factors and offsets.
    struct RandomField {
        start: u32,
        bit_len: u32,
        order: ByteOrder,
        signed: bool,
        factor: f64,
        offset: f64,
    }

    // MSRV 1.85 has no `is_multiple_of`.
    #[allow(clippy::manual_is_multiple_of)]
    fn random_field(k: u32, r: u64) -> RandomField {
        let bit_len = 1 + k % 64;
        let order = if k % 2 == 0 {
            ByteOrder::Intel
        } else {
            ByteOrder::Motorola
        };
        let start = match order {
            ByteOrder::Intel => (r % u64::from(65 - bit_len)) as u32,
            // Motorola: the MSB at a bit that leaves room for the field below it.
            ByteOrder::Motorola => {
                let msb = bit_len - 1 + (r % u64::from(65 - bit_len)) as u32;
                (7 - msb / 8) * 8 + msb % 8
            }
        };
        RandomField {
            start,
            bit_len,
            order,
            signed: (r >> 40) & 1 == 0,
            factor: [1.0, 0.1, 0.5, -0.25, 0.01, 3.0][(r >> 41) as usize % 6],
            offset: [0.0, -40.0, 100.5][(r >> 44) as usize % 3],
        }
    }

    /// `encode` as it was before the branchless mask and the conversion through `i64`.
    fn encode_reference(data: &mut [u8; 8], signal: SignalHandle, physical: f64) -> Clamp {
        let reference_mask = if signal.bit_len == 64 {
            u64::MAX
        } else {
            (1u64 << signal.bit_len) - 1
        };
        let (raw, clamp) = if physical.is_nan() {
            let zero = (-signal.offset / signal.factor).round();
            (zero.clamp(signal.raw_lo, signal.raw_hi), Clamp::NotANumber)
        } else {
            let raw = ((physical - signal.offset) / signal.factor).round();
            if raw < signal.raw_lo {
                let low = signal.factor > 0.0;
                (signal.raw_lo, if low { Clamp::Low } else { Clamp::High })
            } else if raw > signal.raw_hi {
                let high = signal.factor > 0.0;
                (signal.raw_hi, if high { Clamp::High } else { Clamp::Low })
            } else {
                (raw, Clamp::None)
            }
        };
        let bits = if signal.signed {
            (raw as i64) as u64
        } else {
            raw as u64
        };
        let shift = u32::from(signal.shift);
        let word = signal.read_word(data);
        let word = (word & !(reference_mask << shift)) | ((bits & reference_mask) << shift);
        signal.write_word(data, word);
        clamp
    }

    /// `decode` as it was before the mask formed in `new` and the conversion through `i64`.
    fn decode_reference(data: &[u8], signal: SignalHandle) -> f64 {
        let mut bytes = [0u8; 8];
        let n = data.len().min(8);
        bytes[..n].copy_from_slice(&data[..n]);
        let mask = u64::MAX >> (64 - u32::from(signal.bit_len));
        let bits = (signal.read_word(&bytes) >> signal.shift) & mask;
        let raw = if signal.signed && signal.bit_len < 64 {
            let unused = 64 - u32::from(signal.bit_len);
            (((bits << unused) as i64) >> unused) as f64
        } else if signal.signed {
            bits as i64 as f64
        } else {
            bits as f64
        };
        raw * signal.factor + signal.offset
    }

    #[test]
    fn decode_is_the_reference_decode_for_every_length_order_and_sign() {
        // Every field length 1..=64 at random places, both orders, signed and unsigned, factors
        // and offsets; payloads of random bits (long runs of ones for the top of wide fields)
        // and of every length 0..=8: the same value in every bit, and the same mask as formed
        // per call.
        let mut rng = Xorshift64::new(0xBF58_476D_1CE4_E5B9);
        let mut next = || rng.next_u64();
        for k in 0..60_000u32 {
            let r = next();
            let RandomField {
                start,
                bit_len,
                order,
                signed,
                factor,
                offset,
            } = random_field(k, r);
            let s =
                SignalHandle::new(start, bit_len, order, signed, factor, offset, 0.0, 0.0).unwrap();
            assert_eq!(s.mask(), u64::MAX >> (64 - bit_len));
            assert_eq!(s.plain_integer, factor == 1.0 && offset == 0.0);
            let word = match (r >> 50) % 4 {
                0 => u64::MAX,
                1 => next() | 0xFF00_0000_0000_00FF,
                _ => next(),
            };
            let bytes = word.to_le_bytes();
            let len = if (r >> 52) % 3 == 0 {
                (r >> 54) as usize % 9
            } else {
                8
            };
            let (ours, reference) = (decode(&bytes[..len], s), decode_reference(&bytes[..len], s));
            assert_eq!(ours.to_bits(), reference.to_bits(), "{s:?} {word:#x} {len}");
        }
    }

    #[test]
    fn encode_is_the_reference_encode_for_every_length_order_and_sign() {
        // Every field length 1..=64 at random places, both orders, signed and unsigned, with and
        // without a range, values inside, at and beyond the limits, NaN.
        let mut rng = Xorshift64::new(0x9E37_79B9_7F4A_7C15);
        let mut next = || rng.next_u64();
        for k in 0..40_000u32 {
            let r = next();
            let RandomField {
                start,
                bit_len,
                order,
                signed,
                factor,
                offset,
            } = random_field(k, r);
            let (min, max) = if (r >> 46) % 3 == 0 {
                (-300.0, 250.0)
            } else {
                (0.0, 0.0)
            };
            let Ok(s) = SignalHandle::new(start, bit_len, order, signed, factor, offset, min, max)
            else {
                continue;
            };
            let span = 2f64.powi(bit_len as i32 + 1) * factor.abs();
            let u = (next() >> 11) as f64 / (1u64 << 53) as f64;
            let physical = match k % 7 {
                0 => f64::NAN,
                1 => s.min_physical(),
                2 => s.max_physical(),
                3 => (u - 0.5) * 1e30,
                _ => offset + (u - 0.5) * span,
            };
            let data = next().to_le_bytes();
            let (mut ours, mut reference) = (data, data);
            let clamp = encode(&mut ours, s, physical);
            let clamp_reference = encode_reference(&mut reference, s, physical);
            assert_eq!(
                (ours, clamp),
                (reference, clamp_reference),
                "{s:?} {physical:e}"
            );
        }
    }

    #[test]
    fn encode_integer_is_encode_of_the_whole_number() {
        // Plain and scaled signals, signed and unsigned, 1 to 16 bits, ranges that cut some
        // values off, every value 0..=255.
        let mut rng = Xorshift64::new(0xD1B5_4A32_D192_ED03);
        for k in 0..4_000u32 {
            let x = rng.next_u64();
            let bit_len = 1 + k % 16;
            let start = (x % u64::from(65 - bit_len)) as u32;
            let signed = (x >> 20) & 1 == 0;
            let factor = [1.0, 1.0, 0.5, -1.0, 2.0][(x >> 21) as usize % 5];
            let offset = [0.0, 0.0, 1.0][(x >> 24) as usize % 3];
            let (min, max) =
                [(0.0, 0.0), (0.0, 2.0), (1.0, 7.0), (-3.0, 100.0)][(x >> 26) as usize % 4];
            let order = if k % 2 == 0 {
                ByteOrder::Intel
            } else {
                ByteOrder::Motorola
            };
            let start = match order {
                ByteOrder::Intel => start,
                ByteOrder::Motorola => {
                    let msb = bit_len - 1 + start;
                    (7 - msb / 8) * 8 + msb % 8
                }
            };
            let Ok(s) = SignalHandle::new(start, bit_len, order, signed, factor, offset, min, max)
            else {
                continue;
            };
            for value in 0..=255u8 {
                let data = (x.rotate_left(u32::from(value))).to_le_bytes();
                let (mut ours, mut reference) = (data, data);
                let clamp = encode_integer(&mut ours, s, value);
                let clamp_reference = encode(&mut reference, s, f64::from(value));
                assert_eq!((ours, clamp), (reference, clamp_reference), "{s:?} {value}");
            }
        }
    }

    fn sig(start: u32, len: u32, order: ByteOrder, signed: bool) -> SignalHandle {
        SignalHandle::new(start, len, order, signed, 1.0, 0.0, 0.0, 0.0).unwrap()
    }

    #[test]
    fn intel_layout_matches_hand_packing() {
        let s = sig(4, 12, ByteOrder::Intel, false);
        let mut d = [0u8; 8];
        encode(&mut d, s, f64::from(0xABC));
        assert_eq!(d[..3], [0xC0, 0xAB, 0x00]);
        assert_eq!(decode(&d, s), f64::from(0xABC));
    }

    #[test]
    fn motorola_layout_matches_hand_packing() {
        // Motorola 12-bit signal, MSB at bit 7 of byte 0: byte 0 = bits 11..4, byte 1 high
        // nibble = bits 3..0 (start bit 7, as cantools and CANdb++ number it).
        let s = sig(7, 12, ByteOrder::Motorola, false);
        let mut d = [0u8; 8];
        encode(&mut d, s, f64::from(0xABC));
        assert_eq!(d[..2], [0xAB, 0xC0]);
        assert_eq!(decode(&d, s), f64::from(0xABC));
        // Starting mid-byte: MSB at bit 3 of byte 1, 8 bits: low nibble of byte 1, high of byte 2.
        let s = sig(11, 8, ByteOrder::Motorola, false);
        let mut d = [0u8; 8];
        encode(&mut d, s, f64::from(0x5A));
        assert_eq!(d[..3], [0x00, 0x05, 0xA0]);
    }

    #[test]
    fn signed_values_and_64_bit_fields() {
        let s = sig(3, 7, ByteOrder::Intel, true);
        let mut d = [0xFFu8; 8];
        encode(&mut d, s, -5.0);
        assert_eq!(decode(&d, s), -5.0);
        assert_eq!(d[0] & 0x07, 0x07, "neighbouring bits untouched");
        let s = sig(0, 64, ByteOrder::Intel, true);
        let mut d = [0u8; 8];
        encode(&mut d, s, -1.0);
        assert_eq!(d, [0xFF; 8]);
        assert_eq!(decode(&d, s), -1.0);
        let s = sig(7, 64, ByteOrder::Motorola, false);
        let mut d = [0u8; 8];
        encode_raw(&mut d, s, 0x0102_0304_0506_0708);
        assert_eq!(d, [1, 2, 3, 4, 5, 6, 7, 8]);
    }

    #[test]
    fn clamps_and_reports() {
        let s = SignalHandle::new(0, 16, ByteOrder::Intel, true, 0.1, 0.0, -300.0, 300.0).unwrap();
        let mut d = [0u8; 8];
        assert_eq!(encode(&mut d, s, 12.34), Clamp::None);
        assert!((decode(&d, s) - 12.3).abs() < 1e-9);
        assert_eq!(encode(&mut d, s, 400.0), Clamp::High);
        assert!((decode(&d, s) - 300.0).abs() < 1e-9);
        assert_eq!(encode(&mut d, s, -1e9), Clamp::Low);
        assert!((decode(&d, s) + 300.0).abs() < 1e-9);
        assert_eq!(encode(&mut d, s, f64::NAN), Clamp::NotANumber);
        assert_eq!(decode(&d, s), 0.0);
    }

    #[test]
    fn rejects_fields_outside_the_payload() {
        assert!(SignalHandle::new(60, 8, ByteOrder::Intel, false, 1.0, 0.0, 0.0, 0.0).is_err());
        assert!(SignalHandle::new(0, 2, ByteOrder::Motorola, false, 1.0, 0.0, 0.0, 0.0).is_ok());
        assert!(SignalHandle::new(56, 2, ByteOrder::Motorola, false, 1.0, 0.0, 0.0, 0.0).is_err());
        assert!(SignalHandle::new(0, 8, ByteOrder::Intel, false, 0.0, 0.0, 0.0, 0.0).is_err());
    }
}
