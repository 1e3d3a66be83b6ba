//! The batcher: trajectory chunks in, update batches out. A chunk whose weights lag the learner
//! by more than `max_policy_lag` versions is dropped (and counted); an accepted chunk gets its
//! GAE advantages and returns at once (from the actors' value estimates), so the batch only
//! needs images and these numbers.
//!
//! A chunk that ends mid-episode cannot bootstrap from the next observation (it is in the next
//! chunk): its last step serves only as the bootstrap value V(s_T) and is not trained on.

use pickfleet_transport::wire::TrajectoryChunk;

/// GAE over one chunk: for every step t, δ_t = r_t + γ·V_{t+1}·(1 − done_t) − V_t and
/// A_t = δ_t + γλ·(1 − done_t)·A_{t+1}; returns R_t = A_t + V_t. When the last step is not
/// terminal it only bootstraps, so the outputs have one element fewer than the inputs.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    gamma: f64,
    lambda: f64,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    let trained = if dones.last().copied().unwrap_or(true) { n } else { n - 1 };
    let mut advantages = vec![0f32; trained];
    let mut next_advantage = 0f64;
    let mut next_value = if trained < n { f64::from(values[n - 1]) } else { 0.0 };
    for t in (0..trained).rev() {
        let live = if dones[t] { 0.0 } else { 1.0 };
        let delta = f64::from(rewards[t]) + gamma * next_value * live - f64::from(values[t]);
        next_advantage = delta + gamma * lambda * live * next_advantage;
        advantages[t] = next_advantage as f32;
        next_value = f64::from(values[t]);
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    (advantages, returns)
}

/// An accepted chunk with its per-step training targets.
#[derive(Debug)]
pub struct PreparedChunk {
    pub chunk: TrajectoryChunk,
    /// GAE advantage of each trained step.
    pub advantages: Vec<f32>,
    /// Value target of each trained step.
    pub returns: Vec<f32>,
}

impl PreparedChunk {
    /// Steps that are trained on (all, or all but a bootstrap-only last one).
    pub fn trained_steps(&self) -> usize {
        self.advantages.len()
    }
}

/// One update's data: whole chunks, at least `batch_steps` trained steps.
#[derive(Debug, Default)]
pub struct Batch {
    pub chunks: Vec<PreparedChunk>,
}

impl Batch {
    /// `(chunk, step)` of every trained step.
    pub fn samples(&self) -> Vec<(usize, usize)> {
        self.chunks
            .iter()
            .enumerate()
            .flat_map(|(c, chunk)| (0..chunk.trained_steps()).map(move |s| (c, s)))
            .collect()
    }

    /// Number of trained steps.
    pub fn len(&self) -> usize {
        self.chunks.iter().map(PreparedChunk::trained_steps).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What [`Batcher::offer`] did with a chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    /// Queued; this many steps will be trained on.
    Accepted { trained_steps: usize },
    /// Dropped: its weights were `lag` versions behind.
    TooOld { lag: u64 },
}

/// Collects chunks into batches.
#[derive(Debug)]
pub struct Batcher {
    gamma: f64,
    lambda: f64,
    max_policy_lag: u64,
    pending: Vec<PreparedChunk>,
    pending_steps: usize,
    /// Chunks dropped for lag so far.
    pub dropped_chunks: u64,
    /// Steps in the dropped chunks.
    pub dropped_steps: u64,
}

impl Batcher {
    pub fn new(gamma: f64, lambda: f64, max_policy_lag: u64) -> Self {
        Self {
            gamma,
            lambda,
            max_policy_lag,
            pending: Vec::new(),
            pending_steps: 0,
            dropped_chunks: 0,
            dropped_steps: 0,
        }
    }

    /// Accepts `chunk` unless its weights lag `learner_version` by more than the limit.
    pub fn offer(&mut self, chunk: TrajectoryChunk, learner_version: u64) -> Offer {
        let lag = learner_version.saturating_sub(chunk.policy_version);
        if lag > self.max_policy_lag {
            self.dropped_chunks += 1;
            self.dropped_steps += chunk.len() as u64;
            return Offer::TooOld { lag };
        }
        let rewards: Vec<f32> = chunk.steps.iter().map(|s| s.reward).collect();
        let values: Vec<f32> = chunk.steps.iter().map(|s| s.value).collect();
        let dones: Vec<bool> = chunk.steps.iter().map(|s| s.done).collect();
        let (advantages, returns) = gae(&rewards, &values, &dones, self.gamma, self.lambda);
        let prepared = PreparedChunk { chunk, advantages, returns };
        let trained_steps = prepared.trained_steps();
        self.pending_steps += trained_steps;
        if trained_steps > 0 {
            self.pending.push(prepared);
        }
        Offer::Accepted { trained_steps }
    }

    /// Trained steps waiting.
    pub fn pending_steps(&self) -> usize {
        self.pending_steps
    }

    /// A batch of whole chunks once at least `batch_steps` steps wait.
    pub fn take(&mut self, batch_steps: usize) -> Option<Batch> {
        if self.pending_steps < batch_steps {
            return None;
        }
        self.pending_steps = 0;
        Some(Batch { chunks: std::mem::take(&mut self.pending) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pickfleet_transport::wire::{ImageDims, StepRecord};

    fn close(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn gae_matches_hand_computation() {
        // γ = 0.5, λ = 1: rewards 1, 0, 2 (terminal), values 0.5, 1, 1.
        //   δ2 = 2 − 1 = 1;           A2 = 1
        //   δ1 = 0 + 0.5·1 − 1 = −0.5; A1 = −0.5 + 0.5·1 = 0
        //   δ0 = 1 + 0.5·1 − 0.5 = 1;  A0 = 1 + 0.5·0 = 1
        let (a, r) = gae(&[1.0, 0.0, 2.0], &[0.5, 1.0, 1.0], &[false, false, true], 0.5, 1.0);
        assert!(close(&a, &[1.0, 0.0, 1.0]), "{a:?}");
        assert!(close(&r, &[1.5, 1.0, 2.0]), "{r:?}");

        // An episode boundary inside the chunk stops the recursion; a non-terminal last step
        // only bootstraps: rewards 1 (done), 0, 3 (not done), values 0, 2, 4, γ = 0.5, λ = 0.5.
        //   step 1: δ = 0 + 0.5·4 − 2 = 0, A1 = 0;  step 0: δ = 1 − 0 = 1, A0 = 1 (done).
        let (a, r) = gae(&[1.0, 0.0, 3.0], &[0.0, 2.0, 4.0], &[true, false, false], 0.5, 0.5);
        assert!(close(&a, &[1.0, 0.0]), "{a:?}");
        assert!(close(&r, &[1.0, 2.0]), "{r:?}");

        // λ < 1 discounts later TD errors: two steps, values 0, rewards 0 then 1 (done), γ=1, λ=0.5.
        let (a, _) = gae(&[0.0, 1.0], &[0.0, 0.0], &[false, true], 1.0, 0.5);
        assert!(close(&a, &[0.5, 1.0]), "{a:?}");
    }

    fn chunk(version: u64, steps: usize, last_done: bool) -> TrajectoryChunk {
        let dims = ImageDims { height: 2, width: 2, map_height: 1, map_width: 1 };
        let records = (0..steps)
            .map(|i| StepRecord {
                episode_id: 0,
                action_x: 0,
                action_y: 0,
                behaviour_log_prob: 0.0,
                value: 0.0,
                reward: 0.1,
                done: last_done && i + 1 == steps,
            })
            .collect();
        TrajectoryChunk::new(
            0,
            version,
            dims,
            records,
            vec![0; steps * 12],
            vec![0.5; steps * 4],
            vec![true; steps],
        )
        .unwrap()
    }

    #[test]
    fn lagging_chunks_are_dropped_and_batches_are_whole_chunks() {
        let mut b = Batcher::new(0.3, 1.0, 2);
        assert_eq!(b.offer(chunk(3, 4, true), 5), Offer::Accepted { trained_steps: 4 });
        assert_eq!(b.offer(chunk(2, 5, true), 5), Offer::TooOld { lag: 3 });
        assert_eq!((b.dropped_chunks, b.dropped_steps), (1, 5));
        assert!(b.take(6).is_none());
        assert_eq!(b.offer(chunk(5, 3, false), 5), Offer::Accepted { trained_steps: 2 });
        let batch = b.take(6).expect("6 steps wait");
        assert_eq!(batch.len(), 6);
        assert_eq!(batch.samples().len(), 6);
        assert_eq!(b.pending_steps(), 0);
        assert!(b.take(1).is_none());
    }
}
