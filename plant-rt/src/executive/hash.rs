//! Hashing the world for determinism checks: FNV-1a over the exact bits of the state.

use std::hash::Hasher;

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// A 64-bit FNV-1a hasher. Floating-point values are hashed by their bits (`f64::to_bits`), so
/// two states hash equal only when they are bit-identical. Allocation-free; also usable as a
/// [`std::hash::Hasher`] for `#[derive(Hash)]` types.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Self::new()
    }
}

impl Fnv1a {
    /// A hasher at the FNV-1a offset basis.
    pub const fn new() -> Self {
        Self(FNV_OFFSET)
    }

    /// Hashes raw bytes.
    #[inline]
    pub fn write_bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
    }

    /// Hashes the bits of an `f64` (little-endian), so `0.0` and `-0.0` differ, as do NaN payloads.
    #[inline]
    pub fn write_f64_bits(&mut self, value: f64) {
        self.write_bytes(&value.to_bits().to_le_bytes());
    }

    /// Hashes the bits of an `f32` (little-endian).
    #[inline]
    pub fn write_f32_bits(&mut self, value: f32) {
        self.write_bytes(&value.to_bits().to_le_bytes());
    }

    /// The hash so far.
    #[inline]
    pub const fn value(&self) -> u64 {
        self.0
    }
}

impl Hasher for Fnv1a {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        self.write_bytes(bytes);
    }

    fn write_u64(&mut self, i: u64) {
        self.write_bytes(&i.to_le_bytes());
    }
}

/// A state that can be hashed bit for bit, for determinism checks: two runs are bit-identical
/// when the hash of the world after every tick is the same.
///
/// Implement [`StateHash::hash_state`] by feeding every field that matters, in a fixed order;
/// hash floats by their bits ([`Fnv1a::write_f64_bits`], or the `f64` impl here).
pub trait StateHash {
    /// Feeds the state into `hasher`. Must not allocate (it may run in every tick).
    fn hash_state(&self, hasher: &mut Fnv1a);

    /// The FNV-1a hash of the state.
    fn state_hash(&self) -> u64 {
        let mut h = Fnv1a::new();
        self.hash_state(&mut h);
        h.value()
    }
}

impl StateHash for f64 {
    fn hash_state(&self, hasher: &mut Fnv1a) {
        hasher.write_f64_bits(*self);
    }
}

impl StateHash for f32 {
    fn hash_state(&self, hasher: &mut Fnv1a) {
        hasher.write_f32_bits(*self);
    }
}

macro_rules! int_state_hash {
    ($($t:ty),*) => {$(
        impl StateHash for $t {
            fn hash_state(&self, hasher: &mut Fnv1a) {
                hasher.write_bytes(&self.to_le_bytes());
            }
        }
    )*};
}
int_state_hash!(u8, u16, u32, u64, i8, i16, i32, i64);

impl StateHash for bool {
    fn hash_state(&self, hasher: &mut Fnv1a) {
        hasher.write_bytes(&[u8::from(*self)]);
    }
}

impl<T: StateHash> StateHash for [T] {
    fn hash_state(&self, hasher: &mut Fnv1a) {
        for x in self {
            x.hash_state(hasher);
        }
    }
}

impl<T: StateHash, const N: usize> StateHash for [T; N] {
    fn hash_state(&self, hasher: &mut Fnv1a) {
        self.as_slice().hash_state(hasher);
    }
}

impl<T: StateHash> StateHash for Vec<T> {
    fn hash_state(&self, hasher: &mut Fnv1a) {
        self.as_slice().hash_state(hasher);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_reference_vectors() {
        // Reference values of 64-bit FNV-1a.
        let mut h = Fnv1a::new();
        assert_eq!(h.value(), 0xcbf2_9ce4_8422_2325);
        h.write_bytes(b"a");
        assert_eq!(h.value(), 0xaf63_dc4c_8601_ec8c);
        let mut h = Fnv1a::new();
        h.write_bytes(b"foobar");
        assert_eq!(h.value(), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn float_hash_sees_every_bit() {
        assert_ne!(0.0f64.state_hash(), (-0.0f64).state_hash());
        assert_ne!(
            1.0f64.state_hash(),
            f64::from_bits(1.0f64.to_bits() + 1).state_hash()
        );
        assert_eq!([1.0f64, 2.0].state_hash(), vec![1.0f64, 2.0].state_hash());
    }
}
