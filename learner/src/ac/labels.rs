//! The planner's labels of a batch as the tensors the safety terms read: which valid cells are
//! unsafe and how much each counts, which are safe, which rows count, and what the safety head
//! is scored on. A chunk labels every valid cell of its steps, or a sample of them
//! (`TrajectoryChunk::labelled`: the policy's top cells and a uniform sample of the rest, each
//! sampled cell weighed by [`label_weight`]).

use super::batch::Batch;
use pickfleet_nets::policy_io::PickObs;
use pickfleet_transport::wire::{TrajectoryChunk, label_weight};
use tch::{Device, Tensor};

/// `[N, cells]` the weight of each valid cell labelled unsafe in the estimate of p_unsafe (1, or
/// a sampled cell's [`label_weight`]; 0 for every other cell), the valid cells labelled unsafe
/// and those labelled safe (bool), `[N]` which rows count for the policy's terms (labels with a
/// valid cell labelled safe among them), and for the safety head `[N, cells]` the cells it is
/// scored on (the height-valid cells of a fully labelled row — the acted mask and the cells the
/// policy left out of it — or a sampled row's labelled cells) and which of them are unsafe.
#[derive(Debug)]
pub(super) struct SafetyLabels {
    pub unsafe_weight: Tensor,
    pub unsafe_cells: Tensor,
    pub safe_cells: Tensor,
    pub labelled: Tensor,
    pub head_scored: Tensor,
    pub head_unsafe: Tensor,
}

impl SafetyLabels {
    /// The rows `index` (`[k]` int64).
    pub fn select(&self, index: &Tensor) -> Self {
        let rows = |t: &Tensor| t.index_select(0, index);
        Self {
            unsafe_weight: rows(&self.unsafe_weight),
            unsafe_cells: rows(&self.unsafe_cells),
            safe_cells: rows(&self.safe_cells),
            labelled: rows(&self.labelled),
            head_scored: rows(&self.head_scored),
            head_unsafe: rows(&self.head_unsafe),
        }
    }

    /// The labels of every sample of `batch`, in `samples` order, beside their observations
    /// `obs` (`None` when no chunk has labels).
    pub fn of(
        batch: &Batch,
        samples: &[(usize, usize)],
        obs: &[PickObs<'_>],
        device: Device,
    ) -> Option<Self> {
        if batch.chunks.iter().all(|c| c.chunk.safe.is_empty()) {
            return None;
        }
        let cells = obs.first().map_or(0, |o| o.valid.len());
        let n = samples.len();
        let mut rows = Rows {
            unsafe_weight: Vec::with_capacity(n * cells),
            unsafe_cells: Vec::with_capacity(n * cells),
            safe_cells: Vec::with_capacity(n * cells),
            labelled: Vec::with_capacity(n),
            head_scored: Vec::with_capacity(n * cells),
            head_unsafe: Vec::with_capacity(n * cells),
        };
        for (&(c, s), o) in samples.iter().zip(obs) {
            rows.push(&batch.chunks[c].chunk, s * cells..(s + 1) * cells, o.valid);
        }
        let shape = [n as i64, cells as i64];
        let flags = |f: &[bool]| Tensor::from_slice(f).reshape(shape).to_device(device);
        Some(Self {
            unsafe_weight: Tensor::from_slice(&rows.unsafe_weight).reshape(shape).to_device(device),
            unsafe_cells: flags(&rows.unsafe_cells),
            safe_cells: flags(&rows.safe_cells),
            labelled: Tensor::from_slice(&rows.labelled).to_device(device),
            head_scored: flags(&rows.head_scored),
            head_unsafe: flags(&rows.head_unsafe),
        })
    }
}

/// The rows of [`SafetyLabels`] as plain vectors.
struct Rows {
    unsafe_weight: Vec<f32>,
    unsafe_cells: Vec<bool>,
    safe_cells: Vec<bool>,
    labelled: Vec<bool>,
    head_scored: Vec<bool>,
    head_unsafe: Vec<bool>,
}

impl Rows {
    /// The row of the step whose cells are `range` of `chunk`'s masks (`valid`: its valid mask).
    fn push(&mut self, chunk: &TrajectoryChunk, range: std::ops::Range<usize>, valid: &[bool]) {
        let cells = valid.len();
        if chunk.safe.is_empty() {
            self.unsafe_weight.extend(std::iter::repeat_n(0.0, cells));
            for flags in [
                &mut self.unsafe_cells,
                &mut self.safe_cells,
                &mut self.head_scored,
                &mut self.head_unsafe,
            ] {
                flags.extend(std::iter::repeat_n(false, cells));
            }
            self.labelled.push(false);
            return;
        }
        let safe = &chunk.safe[range.clone()];
        let sampled_row = !chunk.labelled.is_empty();
        let (labelled, sampled) = if sampled_row {
            (&chunk.labelled[range.clone()], &chunk.sampled[range.clone()])
        } else {
            (valid, &[][..])
        };
        let is_sampled = |i: usize| sampled.get(i).copied().unwrap_or(false);
        // A sampled cell stands for `weight` cells of the valid ones outside the top cells.
        let weight = if sampled_row {
            let top = (0..cells).filter(|&i| labelled[i] && !is_sampled(i)).count();
            let rest = valid.iter().filter(|v| **v).count().saturating_sub(top);
            label_weight(rest, sampled.iter().filter(|s| **s).count())
        } else {
            1.0
        };
        let mut has_safe_cell = false;
        for i in 0..cells {
            let known = valid[i] && labelled[i];
            let (is_safe, is_unsafe) = (known && safe[i], known && !safe[i]);
            has_safe_cell |= is_safe;
            self.safe_cells.push(is_safe);
            self.unsafe_cells.push(is_unsafe);
            let w = if is_sampled(i) { weight } else { 1.0 };
            self.unsafe_weight.push(if is_unsafe { w } else { 0.0 });
        }
        // A row counts for the policy's terms only when one of its labelled cells is safe: with
        // none, −log(1 − p_unsafe) is a constant (every cell unsafe) that teaches nothing.
        self.labelled.push(has_safe_cell);
        // The head: a fully labelled row is scored over its height-valid cells (those acted on
        // and those the policy left out, `masked_out`); a sampled one over its labelled cells.
        let masked_out = chunk.masked_out.get(range.clone());
        for i in 0..cells {
            let scored = if sampled_row {
                labelled[i]
            } else {
                valid[i] || masked_out.is_some_and(|m| m[i])
            };
            self.head_scored.push(scored);
            self.head_unsafe.push(scored && !safe[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pickfleet_stats::SplitMix64;
    use pickfleet_transport::wire::synthetic;

    /// A one-step chunk over a 4 × 4 action map with `valid` and the labels `safe`.
    fn chunk(valid: &[bool], safe: &[bool]) -> TrajectoryChunk {
        let mut chunk = synthetic::trajectory(0, 0, 8, 1);
        chunk.valid = valid.to_vec();
        chunk.with_safe(safe.into()).unwrap()
    }

    fn row(chunk: &TrajectoryChunk) -> Rows {
        let mut rows = Rows {
            unsafe_weight: vec![],
            unsafe_cells: vec![],
            safe_cells: vec![],
            labelled: vec![],
            head_scored: vec![],
            head_unsafe: vec![],
        };
        rows.push(chunk, 0..16, &chunk.valid);
        rows
    }

    #[test]
    fn a_fully_labelled_row_weighs_every_unsafe_valid_cell_once() {
        let valid: Vec<bool> = (0..16).map(|i| i < 10).collect();
        let safe: Vec<bool> = (0..16).map(|i| i % 3 == 0).collect();
        let r = row(&chunk(&valid, &safe));
        for i in 0..16 {
            let is_unsafe = i < 10 && i % 3 != 0;
            assert_eq!(r.unsafe_weight[i], if is_unsafe { 1.0 } else { 0.0 }, "cell {i}");
            assert_eq!(r.safe_cells[i], i < 10 && i % 3 == 0);
            assert_eq!(r.head_scored[i], i < 10);
        }
        assert_eq!(r.labelled, [true]);
    }

    #[test]
    fn sampled_cells_stand_for_the_rest_and_the_estimate_is_unbiased() {
        // Twelve valid cells with the policy's probabilities; cells 1, 4, 5, 8 and 11 unsafe.
        let valid: Vec<bool> = (0..16).map(|i| i < 12).collect();
        let probs: Vec<f64> = [
            0.3, 0.2, 0.1, 0.1, 0.05, 0.05, 0.04, 0.04, 0.04, 0.03, 0.03, 0.02, 0.0, 0.0, 0.0, 0.0,
        ]
        .into();
        let is_unsafe = |i: usize| [1, 4, 5, 8, 11].contains(&i);
        let truth: f64 = (0..12).filter(|&i| is_unsafe(i)).map(|i| probs[i]).sum();
        // The actor's rule: the top 2 cells (0 and 1) exact, 3 of the other 10 drawn uniformly.
        let mut rng = SplitMix64::new(5);
        let (draws, mut sum) = (20_000, 0.0);
        for _ in 0..draws {
            let mut rest: Vec<usize> = (2..12).collect();
            for i in 0..3 {
                let j = i + (rng.next_u64() % (rest.len() - i) as u64) as usize;
                rest.swap(i, j);
            }
            let labelled: Vec<bool> = (0..16).map(|i| i < 2 || rest[..3].contains(&i)).collect();
            let sampled: Vec<bool> = (0..16).map(|i| i >= 2 && labelled[i]).collect();
            let safe: Vec<bool> = (0..16).map(|i| labelled[i] && !is_unsafe(i)).collect();
            let c = chunk(&valid, &safe).with_label_sample(labelled.clone(), sampled).unwrap();
            let r = row(&c);
            for (i, &label) in labelled.iter().enumerate() {
                let want = match (label && is_unsafe(i), i < 2) {
                    (false, _) => 0.0,
                    (true, true) => 1.0,
                    (true, false) => 10.0 / 3.0,
                };
                assert!((r.unsafe_weight[i] - want).abs() < 1e-6, "cell {i}");
                assert_eq!(r.head_scored[i], label);
            }
            sum += (0..16).map(|i| probs[i] * f64::from(r.unsafe_weight[i])).sum::<f64>();
        }
        let mean = sum / draws as f64;
        assert!((mean - truth).abs() < 0.003, "mean estimate {mean} against {truth}");
    }
}
