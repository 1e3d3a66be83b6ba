//! SplitMix64 (Steele, Lea, Flood 2014): a stream whose whole state is one `u64` (so a
//! checkpoint can save it and a resumed run draws the same sequence), and its output function
//! as a seed mixer. Every seeded draw in pickfleet that is not the simulator's PCG32 comes from
//! here, and the simulator seeds its PCG32 streams with [`splitmix`].

/// The stream's increment: 2⁶⁴ divided by the golden ratio, odd.
pub const GOLDEN_GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// The output function (Stafford's variant 13): spreads `z` over all 64 bits, a bijection.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The first output of the stream seeded with `x`: `mix64(x + γ)`.
pub fn splitmix(x: u64) -> u64 {
    mix64(x.wrapping_add(GOLDEN_GAMMA))
}

/// The SplitMix64 stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A stream from `seed`; the same seed gives the same stream.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The whole state (pass it to [`SplitMix64::new`] to continue the stream).
    pub fn state(&self) -> u64 {
        self.state
    }

    /// The next 64 bits: the state advances by [`GOLDEN_GAMMA`] and is mixed.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix64(self.state)
    }

    /// Uniform in `0..n` (`n > 0`), by the high half of a 128-bit product.
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// A uniformly chosen element of a non-empty slice.
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference outputs of SplitMix64 seeded with 0 and with 1234567 (the values of the
    /// published reference implementation); every stream in pickfleet is one of these forms.
    #[test]
    fn the_stream_gives_the_reference_values() {
        let mut rng = SplitMix64::new(0);
        let got: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(got, [0xe220_a839_7b1d_cdaf, 0x6e78_9e6a_a1b9_65f4, 0x06c4_5d18_8009_454f]);
        let mut rng = SplitMix64::new(1_234_567);
        let got: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(
            got,
            [6_457_827_717_110_365_317, 3_203_168_211_198_807_973, 9_817_491_932_198_370_423]
        );
        assert_eq!(rng.state(), 1_234_567u64.wrapping_add(3u64.wrapping_mul(GOLDEN_GAMMA)));
    }

    #[test]
    fn splitmix_is_the_first_output_and_mix64_the_finaliser() {
        for seed in [0u64, 1, 42, u64::MAX] {
            assert_eq!(splitmix(seed), SplitMix64::new(seed).next_u64());
            assert_eq!(splitmix(seed), mix64(seed.wrapping_add(GOLDEN_GAMMA)));
        }
        assert_eq!(mix64(0), 0);
    }

    #[test]
    fn below_stays_in_range_and_covers_it() {
        let mut rng = SplitMix64::new(3);
        let mut seen = [0usize; 5];
        for _ in 0..5000 {
            seen[rng.below(5)] += 1;
        }
        assert!(seen.iter().all(|&c| c > 800), "{seen:?}");
        assert_eq!(*SplitMix64::new(9).pick(&[7]), 7);
    }
}
