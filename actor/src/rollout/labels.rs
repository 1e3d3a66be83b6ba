//! Which cells of a step the planner labels when it labels a sample of them
//! (`sim.grasp.label_top`, `sim.grasp.label_sample`): the cells the policy gave the most
//! probability, where the safety term's gradient is, and a uniform sample of the rest, which the
//! learner weighs by (cells of the rest) / (cells sampled) (`TrajectoryChunk::label_sampled`).

use pickfleet_sim::SimRng;

/// The cells of one step to label: `top` (exact, weight 1) and `sampled` (drawn uniformly from
/// the other eligible cells).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct LabelSample {
    pub top: Vec<usize>,
    pub sampled: Vec<usize>,
}

impl LabelSample {
    /// Up to `top` cells of `eligible` with the highest `probs` (ties: the lower cell; without
    /// `probs`, none), then up to `sample` of the remaining eligible cells drawn uniformly
    /// without replacement from `rng` (all of them when there are no more).
    pub fn choose(
        eligible: &[bool],
        probs: Option<&[f32]>,
        top: usize,
        sample: usize,
        rng: &mut SimRng,
    ) -> Self {
        let mut rest: Vec<usize> = (0..eligible.len()).filter(|&c| eligible[c]).collect();
        let mut chosen_top = Vec::new();
        if let Some(probs) = probs.filter(|p| p.len() == eligible.len())
            && top > 0
        {
            let by_prob = |a: &usize, b: &usize| probs[*b].total_cmp(&probs[*a]).then(a.cmp(b));
            if rest.len() > top {
                rest.select_nth_unstable_by(top - 1, by_prob);
            }
            let n = top.min(rest.len());
            chosen_top = rest.drain(..n).collect();
            chosen_top.sort_by(by_prob);
            rest.sort_unstable();
        }
        // A partial Fisher–Yates shuffle: the first `n` of `rest` become the sample.
        let n = sample.min(rest.len());
        for i in 0..n {
            let j = i + rng.below(rest.len() - i);
            rest.swap(i, j);
        }
        rest.truncate(n);
        Self { top: chosen_top, sampled: rest }
    }

    /// Every cell chosen: the top ones, then the sampled ones.
    pub fn cells(&self) -> Vec<usize> {
        self.top.iter().chain(&self.sampled).copied().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_most_likely_eligible_cells_then_a_uniform_sample_of_the_rest() {
        let eligible = [true, true, false, true, true, true, true, true];
        let probs = [0.05, 0.3, 0.9, 0.3, 0.1, 0.0, 0.2, 0.05];
        let mut rng = SimRng::new(7);
        let s = LabelSample::choose(&eligible, Some(&probs), 3, 2, &mut rng);
        // Cell 2 is the likeliest but not eligible; 1 and 3 tie (the lower first), then 6.
        assert_eq!(s.top, [1, 3, 6]);
        assert_eq!(s.sampled.len(), 2);
        assert!(s.sampled.iter().all(|c| [0, 4, 5, 7].contains(c)), "{:?}", s.sampled);
        assert_ne!(s.sampled[0], s.sampled[1]);
        // More asked than there are: every eligible cell once.
        let s = LabelSample::choose(&eligible, Some(&probs), 3, 50, &mut rng);
        let mut all = s.cells();
        all.sort_unstable();
        assert_eq!(all, [0, 1, 3, 4, 5, 6, 7]);
        // Without probabilities there is no top: all of it is sampled.
        let s = LabelSample::choose(&eligible, None, 3, 2, &mut rng);
        assert!(s.top.is_empty() && s.sampled.len() == 2);
    }

    #[test]
    fn every_remaining_cell_is_sampled_equally_often() {
        let eligible = vec![true; 10];
        let probs: Vec<f32> = (0..10).map(|c| c as f32).collect();
        let mut rng = SimRng::new(11);
        let mut counts = [0usize; 10];
        let draws = 20_000;
        for _ in 0..draws {
            let s = LabelSample::choose(&eligible, Some(&probs), 2, 3, &mut rng);
            assert_eq!(s.top, [9, 8]);
            for c in s.sampled {
                counts[c] += 1;
            }
        }
        // Each of the 8 others is drawn with probability 3/8.
        for (c, &n) in counts[..8].iter().enumerate() {
            let share = n as f64 / draws as f64;
            assert!((share - 3.0 / 8.0).abs() < 0.02, "cell {c}: {share}");
        }
        assert_eq!(counts[8] + counts[9], 0);
    }
}
