//! A deterministic pseudo-random generator for tests that compare a rewritten kernel with its
//! reference over many cases: xorshift64 (Marsaglia, "Xorshift RNGs", J. Stat. Softw. 8(14),
//! 2003; shifts 13, 7, 17). Not for anything statistical.

/// xorshift64 state; never zero (a zero state stays zero).
#[derive(Clone, Copy, Debug)]
pub struct Xorshift64(u64);

impl Xorshift64 {
    /// A generator from `seed` (a zero seed is replaced by a fixed non-zero one).
    pub fn new(seed: u64) -> Self {
        Xorshift64(if seed == 0 {
            0x9E37_79B9_7F4A_7C15
        } else {
            seed
        })
    }

    /// The next 64 bits.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.0 = x;
        x
    }
}
