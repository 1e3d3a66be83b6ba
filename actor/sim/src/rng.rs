//! The simulator's seeded random numbers: a small PCG-XSH-RR generator owned here so that an
//! episode depends only on its seed (no global state, no thread-dependent draws), seeded through
//! SplitMix64.

use pickfleet_stats::GOLDEN_GAMMA;

/// A 64-bit-state PCG32 stream. `SimRng::new(seed)` is the whole state of an episode's draws.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimRng {
    state: u64,
    increment: u64,
}

impl SimRng {
    /// A generator whose whole sequence is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut rng = Self { state: 0, increment: (splitmix(seed ^ 0x5851_f42d) << 1) | 1 };
        rng.next_u32();
        rng.state = rng.state.wrapping_add(splitmix(seed));
        rng.next_u32();
        rng
    }

    /// An independent stream derived from this seed and a stream label (e.g. object index).
    pub fn derive(seed: u64, stream: u64) -> Self {
        Self::new(splitmix(seed ^ splitmix(stream.wrapping_add(GOLDEN_GAMMA))))
    }

    /// The next 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        let old = self.state;
        self.state = old.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(self.increment);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        xorshifted.rotate_right(rot)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        (u64::from(self.next_u32()) << 32) | u64::from(self.next_u32())
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in [0, n); `n` must be positive.
    pub fn below(&mut self, n: usize) -> usize {
        ((u64::from(self.next_u32()) * n as u64) >> 32) as usize
    }

    /// A standard normal draw (Box–Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = self.unit().max(1e-7);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}

/// The SplitMix64 seed mixer every stream is seeded through (`pickfleet-stats`).
pub use pickfleet_stats::splitmix;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_seeds_differ() {
        let a: Vec<u32> = (0..8)
            .map({
                let mut r = SimRng::new(7);
                move |_| r.next_u32()
            })
            .collect();
        let b: Vec<u32> = (0..8)
            .map({
                let mut r = SimRng::new(7);
                move |_| r.next_u32()
            })
            .collect();
        let c: Vec<u32> = (0..8)
            .map({
                let mut r = SimRng::new(8);
                move |_| r.next_u32()
            })
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    /// The values the streams gave before SplitMix64 moved to pickfleet-stats: every episode,
    /// object and sampler seeded from them stays the same.
    #[test]
    fn the_streams_keep_their_known_values() {
        let mut r = SimRng::new(7);
        let got: Vec<u32> = (0..4).map(|_| r.next_u32()).collect();
        assert_eq!(got, [3_588_876_358, 3_652_475_679, 1_230_234, 3_053_796_825]);
        let mut r = SimRng::derive(3, 5);
        let got: Vec<u32> = (0..4).map(|_| r.next_u32()).collect();
        assert_eq!(got, [3_862_456_877, 2_535_722_534, 1_533_705_668, 2_880_409_122]);
        assert_eq!(splitmix(7), 7_191_089_600_892_374_487);
    }

    #[test]
    fn unit_and_below_stay_in_range() {
        let mut r = SimRng::new(1);
        for _ in 0..10_000 {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
            assert!(r.below(7) < 7);
        }
    }
}
