//! [`EncodeMemo`]: a message's payload formed again only where a signal's value changed (the
//! emulated devices send most of their values unchanged from one cycle to the next).

use super::codec::{encode, encode_raw, SignalHandle};

/// The payload bytes a signal's field covers: its raw bits all set, into zeros.
fn field_bytes(s: SignalHandle) -> [u8; 8] {
    let mut d = [0u8; 8];
    encode_raw(&mut d, s, u64::MAX);
    d
}

/// Whether no two of `signals` share a payload bit.
fn fields_disjoint(signals: &[SignalHandle]) -> bool {
    let mut covered = [0u8; 8];
    for &s in signals {
        let f = field_bytes(s);
        if covered.iter().zip(&f).any(|(c, b)| c & b != 0) {
            return false;
        }
        for (c, b) in covered.iter_mut().zip(f) {
            *c |= b;
        }
    }
    true
}

/// The values last encoded into `N` signals of a sent message (as bits) and the payload they
/// gave, so that a signal whose value has the same bits as at the last send is not encoded again:
/// [`encode`] is a pure function of the value, and its field already holds that encoding. Only
/// while the message's fields are disjoint (checked once, at set-up; the minibus network's are):
/// then every payload bit belongs to one signal at most, and the payload is bit for bit the one
/// of encoding every signal into zeros. Most sensing values repeat at standstill, the grade and
/// the unused pedal while driving.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EncodeMemo<const N: usize> {
    signals: [SignalHandle; N],
    value_bits: [u64; N],
    payload: [u8; 8],
    /// A payload has been formed (the memo holds values).
    filled: bool,
    /// The message's signal fields are disjoint (else every signal is encoded every time).
    disjoint: bool,
}

impl<const N: usize> EncodeMemo<N> {
    /// A memo for all the signals of a message, encoded in this order.
    pub(crate) fn new(signals: [SignalHandle; N]) -> Self {
        EncodeMemo {
            signals,
            value_bits: [0; N],
            payload: [0; 8],
            filled: false,
            disjoint: fields_disjoint(&signals),
        }
    }

    /// The payload of `values` encoded into the signals in order, into zeros (the bytes of
    /// [`encode`] at every signal).
    #[inline]
    pub(crate) fn payload(&mut self, values: [f64; N]) -> [u8; 8] {
        if !self.disjoint || !self.filled {
            let mut d = [0u8; 8];
            for (&s, v) in self.signals.iter().zip(values) {
                encode(&mut d, s, v);
            }
            self.value_bits = values.map(f64::to_bits);
            self.payload = d;
            self.filled = true;
            return d;
        }
        let mut d = self.payload;
        // By index: the handle (40 bytes) is read only for a signal that is encoded.
        for (j, v) in values.into_iter().enumerate() {
            if v.to_bits() != self.value_bits[j] {
                encode(&mut d, self.signals[j], v);
                self.value_bits[j] = v.to_bits();
            }
        }
        self.payload = d;
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dbc::Network;
    use plant_rt::test_rng::Xorshift64;

    /// A value for a signal: now and then the previous one again (the memo's case), a NaN, or
    /// one out of range; otherwise anything in a wide range.
    fn next_value(rng: &mut Xorshift64, previous: f64) -> f64 {
        let r = rng.next_u64();
        match r % 8 {
            0..=3 => previous,
            4 => f64::NAN,
            5 => 1e9,
            _ => ((r >> 11) as f64 / (1u64 << 53) as f64 - 0.3) * 400.0,
        }
    }

    #[test]
    fn memo_payload_is_bit_for_bit_encoding_every_signal_into_zeros() {
        let net = Network::minibus().expect("minibus network");
        let v = net.message("PLANT_Vehicle").expect("PLANT_Vehicle");
        let names = [
            "VehicleSpeed",
            "AccelPedalPos",
            "BrakePedalPos",
            "GearActual",
            "ClutchState",
            "SunBrakeState",
            "RingBrakeState",
            "RoadGrade",
        ];
        let signals = names.map(|n| v.signal(n).expect("signal"));
        let mut memo = EncodeMemo::new(signals);
        assert!(memo.disjoint);
        // Two signals on the same bits: no memo, and still the plain encoding in order.
        let overlapping = [signals[0], signals[0], signals[7]];
        let mut plain_memo = EncodeMemo::new(overlapping);
        assert!(!plain_memo.disjoint);
        let mut rng = Xorshift64::new(0x2545_F491_4F6C_DD1D);
        let mut values = [0.0; 8];
        for k in 0..20_000 {
            for x in &mut values {
                *x = next_value(&mut rng, *x);
            }
            let mut want = [0u8; 8];
            for (&s, &x) in signals.iter().zip(&values) {
                encode(&mut want, s, x);
            }
            assert_eq!(memo.payload(values), want, "{k}: {values:?}");
            let three = [values[0], values[1], values[7]];
            let mut want = [0u8; 8];
            for (&s, &x) in overlapping.iter().zip(&three) {
                encode(&mut want, s, x);
            }
            assert_eq!(plain_memo.payload(three), want, "{k}: {three:?}");
        }
    }
}
