//! Summary statistics shared by the benchmark subcommands and the evaluations.

use crate::splitmix::SplitMix64;

/// The median of `values`: the middle one, or the mean of the middle two of an even count; 0
/// when there are none. Sorts `values`.
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    let mid = values.len() / 2;
    if values.len() % 2 == 1 { values[mid] } else { (values[mid - 1] + values[mid]) / 2.0 }
}

/// The 95 % Wilson score interval of a proportion of `k` in `n` (`[0, 1]` when `n` is 0).
pub fn wilson_95(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (z, n_f) = (1.959_963_984_540_054_f64, n as f64);
    let p = k as f64 / n_f;
    let denominator = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denominator;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denominator;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// The 95 % percentile-bootstrap interval of the mean of `values`: `resamples` resamples with
/// replacement drawn from `seed` (SplitMix64), the 2.5th and 97.5th percentiles of their means.
pub fn bootstrap_mean_95(values: &[f64], resamples: usize, seed: u64) -> [f64; 2] {
    if values.is_empty() {
        return [0.0, 0.0];
    }
    let mut rng = SplitMix64::new(seed);
    let mut next = || rng.next_u64();
    let n = values.len();
    let mut means: Vec<f64> = (0..resamples.max(1))
        .map(|_| (0..n).map(|_| values[(next() % n as u64) as usize]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (means.len() - 1) as f64).round() as usize).min(means.len() - 1)];
    [at(0.025), at(0.975)]
}

#[cfg(test)]
mod tests {
    use super::{bootstrap_mean_95, median, wilson_95};

    #[test]
    fn wilson_intervals_match_hand_values() {
        // 45 of 50: 0.90, Wilson 95 % [0.786, 0.957].
        let [lo, hi] = wilson_95(45, 50);
        assert!((lo - 0.7864).abs() < 1e-3 && (hi - 0.9565).abs() < 1e-3, "{lo} {hi}");
        assert_eq!(wilson_95(0, 0), [0.0, 1.0]);
        let [lo, hi] = wilson_95(0, 50);
        assert!(lo.abs() < 1e-12 && (hi - 0.0713).abs() < 1e-3, "{lo} {hi}");
    }

    #[test]
    fn bootstrap_intervals_hold_the_mean_and_shrink_with_agreement() {
        let values: Vec<f64> = (0..50).map(|i| (i % 11) as f64).collect();
        let mean = values.iter().sum::<f64>() / 50.0;
        let [lo, hi] = bootstrap_mean_95(&values, 2000, 7);
        assert!(lo < mean && mean < hi && hi - lo < 3.0, "{lo} {mean} {hi}");
        assert_eq!(bootstrap_mean_95(&values, 2000, 7), [lo, hi], "seeded");
        assert_eq!(bootstrap_mean_95(&[4.0; 10], 100, 1), [4.0, 4.0]);
    }

    #[test]
    fn median_of_odd_even_and_empty_counts() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut []), 0.0);
    }
}
