//! The update: a batch → `epochs` passes of shuffled minibatches, each one clipped actor-critic
//! loss, backward, global gradient-norm clip, one Adam step on the trainable part of the policy.
//! Also the trainer's checkpoint form (weights, Adam moments, counters, RNG).

use super::batch::Batch;
use super::labels::SafetyLabels;
use super::loss::{
    HeadCounts, LossWeights, clip_grad_norm, clipped_loss, normalize_advantages, safety_head_loss,
    safety_loss, safety_margin_loss,
};
use pickfleet_config::LearnerConfig;
use pickfleet_nets::adam::{Adam, AdamConfig};
use pickfleet_nets::checkpoint::NamedTensor;
use pickfleet_nets::policy::CodsLevels;
use pickfleet_nets::policy_io::{PickObs, PolicyInput, masked_entropy, masked_log_probs};
use pickfleet_nets::{PolicyNet, weights};
use pickfleet_stats::SplitMix64;
use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use tch::{Device, Kind, Tensor};

/// Means over the minibatches of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct UpdateStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub clip_fraction: f64,
    pub approx_kl: f64,
    /// The safety term (`learner.safety_coef`), before its weight.
    pub safety_loss: f64,
    /// Probability given to the cells the planner labelled unsafe, over the labelled samples
    /// (0 when the batch has no labels).
    pub unsafe_mass: f64,
    /// Share of the labelled samples whose most likely unsafe cell is within
    /// `learner.safety_margin` nats of their most likely safe one (0 when the batch has no labels):
    /// how often a greedy pick there is unsafe or close to it.
    pub margin_inside: f64,
    /// The safety head's loss (`learner.safety_head_coef`, before its weight; 0 without the
    /// head or without labels).
    pub safety_head_loss: f64,
    /// Of the height-valid cells the head predicts unsafe (p ≥ `policy.safety_threshold`), the
    /// share the planner labels unsafe, over the update's minibatches (0 when it predicts none).
    pub safety_head_precision: f64,
    /// Of the height-valid cells the planner labels unsafe, the share the head predicts unsafe
    /// (0 when there are none).
    pub safety_head_recall: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Steps in the batch.
    pub samples: usize,
    /// Optimizer steps taken.
    pub minibatches: usize,
}

/// A batch's inputs and targets as tensors, one row per trained step.
#[derive(Debug)]
struct BatchTensors {
    input: PolicyInput,
    /// `[N]` int64 index of the taken action in the action map.
    actions: Tensor,
    old_log_probs: Tensor,
    advantages: Tensor,
    returns: Tensor,
    /// The planner's labels, when some chunk of the batch has them.
    labels: Option<SafetyLabels>,
}

impl BatchTensors {
    /// The rows `index` (`[k]` int64).
    fn select(&self, index: &Tensor) -> Self {
        let rows = |t: &Tensor| t.index_select(0, index);
        Self {
            input: PolicyInput { rgbd: rows(&self.input.rgbd), valid: rows(&self.input.valid) },
            actions: rows(&self.actions),
            old_log_probs: rows(&self.old_log_probs),
            advantages: rows(&self.advantages),
            returns: rows(&self.returns),
            labels: self.labels.as_ref().map(|l| l.select(index)),
        }
    }
}

/// The learner's trainable state: the policy and its optimizer.
#[derive(Debug)]
pub struct Trainer {
    pub policy: PolicyNet,
    adam: Adam,
    config: LearnerConfig,
    rng: u64,
}

impl Trainer {
    /// Adam over the policy's trainable part with `config.lr`; `seed` drives minibatch shuffling.
    pub fn new(policy: PolicyNet, config: &LearnerConfig, seed: u64) -> Self {
        let adam =
            Adam::new(policy.trainable(), AdamConfig { lr: config.lr, ..Default::default() });
        Self { policy, adam, config: config.clone(), rng: seed }
    }

    /// Optimizer steps so far.
    pub fn optimizer_steps(&self) -> i64 {
        self.adam.steps()
    }

    fn shuffled(&mut self, n: usize) -> Vec<usize> {
        let (order, state) = shuffled(n, self.rng);
        self.rng = state;
        order
    }

    /// Trains on `batch`: `epochs` × minibatches of `minibatch_steps` steps.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        self.update_until(batch, &AtomicBool::new(false)).expect("never stopped")
    }

    /// [`Self::update`], abandoned between two minibatches once `stop` is set (`None`): the
    /// weights and optimizer are then part-way through the update, so a caller that stops keeps
    /// the state from before it (the learner checkpoints that).
    pub fn update_until(&mut self, batch: &Batch, stop: &AtomicBool) -> Option<UpdateStats> {
        let samples = batch.samples();
        let mut stats = UpdateStats { samples: samples.len(), ..Default::default() };
        let params: Vec<Tensor> = self.policy.trainable().trainable_variables();
        let weights = LossWeights {
            clip_epsilon: self.config.clip_epsilon,
            value_coef: self.config.value_coef,
            entropy_coef: self.config.entropy_coef,
        };
        // Nothing of the batch changes during an update: the normalized inputs, the targets and
        // the frozen stream's features are computed once, and every epoch's minibatches take
        // their rows.
        let all = self.batch_tensors(batch, &samples);
        let cods = self.cods_levels(&all.input);
        let device = self.policy.trainable().device();
        let mut head_counts = HeadCounts::default();
        for _ in 0..self.config.epochs {
            let order = self.shuffled(samples.len());
            for minibatch in order.chunks(self.config.minibatch_steps) {
                if stop.load(Ordering::Relaxed) {
                    return None;
                }
                let rows: Vec<i64> = minibatch.iter().map(|&i| i as i64).collect();
                let rows = Tensor::from_slice(&rows).to_device(device);
                let cods = cods.as_ref().map(|levels| levels.select(&rows));
                let (parts, counts) =
                    self.minibatch_loss(&all.select(&rows), cods.as_ref(), weights);
                head_counts.add(counts);
                self.adam.zero_grad();
                parts.total.backward();
                stats.grad_norm += clip_grad_norm(&params, self.config.max_grad_norm);
                self.adam.step();
                stats.policy_loss += parts.policy;
                stats.value_loss += parts.value;
                stats.entropy += parts.entropy;
                stats.clip_fraction += parts.clip_fraction;
                stats.approx_kl += parts.approx_kl;
                stats.safety_loss += parts.safety;
                stats.unsafe_mass += parts.unsafe_mass;
                stats.margin_inside += parts.margin_inside;
                stats.safety_head_loss += parts.safety_head;
                stats.minibatches += 1;
            }
        }
        let n = stats.minibatches.max(1) as f64;
        for v in [
            &mut stats.policy_loss,
            &mut stats.value_loss,
            &mut stats.entropy,
            &mut stats.clip_fraction,
            &mut stats.approx_kl,
            &mut stats.safety_loss,
            &mut stats.unsafe_mass,
            &mut stats.margin_inside,
            &mut stats.safety_head_loss,
            &mut stats.grad_norm,
        ] {
            *v /= n;
        }
        stats.safety_head_precision = head_counts.precision();
        stats.safety_head_recall = head_counts.recall();
        Some(stats)
    }

    /// Inputs and targets of every sample of `batch`, in `samples` order.
    fn batch_tensors(&self, batch: &Batch, samples: &[(usize, usize)]) -> BatchTensors {
        let mut obs = Vec::with_capacity(samples.len());
        let (mut actions, mut old, mut adv, mut ret) = (vec![], vec![], vec![], vec![]);
        for &(c, s) in samples {
            let prepared = &batch.chunks[c];
            let chunk = &prepared.chunk;
            let map_w = chunk.dims.map_width as usize;
            obs.push(step_obs(batch, c, s));
            let step = &chunk.steps[s];
            actions.push(i64::from(step.action_y) * map_w as i64 + i64::from(step.action_x));
            old.push(step.behaviour_log_prob);
            adv.push(prepared.advantages[s]);
            ret.push(prepared.returns[s]);
        }
        let device = self.policy.trainable().device();
        let to = |v: &[f32]| Tensor::from_slice(v).to_device(device);
        BatchTensors {
            input: PolicyInput::from_obs(&obs, device),
            actions: Tensor::from_slice(&actions).to_device(device),
            old_log_probs: to(&old),
            advantages: to(&adv),
            returns: to(&ret),
            labels: SafetyLabels::of(batch, samples, &obs, device),
        }
    }

    /// The CODs levels of every row of `input`, computed `minibatch_steps` rows at a time.
    fn cods_levels(&self, input: &PolicyInput) -> Option<CodsLevels> {
        let n = input.rgbd.size()[0];
        let step = self.config.minibatch_steps.max(1) as i64;
        let parts: Option<Vec<CodsLevels>> = (0..n)
            .step_by(step as usize)
            .map(|start| {
                let len = step.min(n - start);
                let part = PolicyInput {
                    rgbd: input.rgbd.narrow(0, start, len),
                    valid: input.valid.narrow(0, start, len),
                };
                self.policy.cods_levels(&part)
            })
            .collect();
        parts.map(|parts| CodsLevels::cat(&parts))
    }

    fn minibatch_loss(
        &self,
        rows: &BatchTensors,
        cods: Option<&CodsLevels>,
        weights: LossWeights,
    ) -> (super::loss::LossParts, HeadCounts) {
        let out = self.policy.forward_with(&rows.input, cods);
        let mut head_counts = HeadCounts::default();
        let log_probs = masked_log_probs(&out.logits, &rows.input.valid);
        let new_log_probs = log_probs.gather(1, &rows.actions.unsqueeze(1), false).squeeze_dim(1);
        let entropy = masked_entropy(&log_probs, &rows.input.valid);
        let mut advantages = rows.advantages.shallow_clone();
        if self.config.normalize_advantages {
            advantages = normalize_advantages(&advantages);
        }
        let mut parts = clipped_loss(
            &new_log_probs,
            &rows.old_log_probs,
            &advantages,
            &out.value,
            &rows.returns,
            &entropy,
            weights,
        );
        if let Some(labels) = &rows.labels {
            // Both terms are read for their statistics on every labelled minibatch; a term
            // joins the loss (and builds a graph) only when its weight is set.
            let weighted = |coef: f64, term: &dyn Fn() -> (Tensor, f64)| {
                if coef > 0.0 { term() } else { tch::no_grad(term) }
            };
            let (term, mass) = weighted(self.config.safety_coef, &|| {
                safety_loss(&log_probs, &labels.unsafe_weight, &labels.labelled)
            });
            parts.safety = term.double_value(&[]);
            parts.unsafe_mass = mass;
            if self.config.safety_coef > 0.0 {
                parts.total = &parts.total + term * self.config.safety_coef;
            }
            let (term, inside) = weighted(self.config.safety_margin_coef, &|| {
                safety_margin_loss(
                    &log_probs,
                    &labels.safe_cells,
                    &labels.unsafe_cells,
                    &labels.labelled,
                    self.config.safety_margin,
                )
            });
            parts.margin_inside = inside;
            if self.config.safety_margin_coef > 0.0 {
                parts.total = &parts.total + term * self.config.safety_margin_coef;
            }
            if let Some(unsafe_logits) = &out.unsafe_logits {
                let coef = self.config.safety_head_coef;
                let threshold = self.policy.spec().safety_threshold;
                let term = || {
                    safety_head_loss(
                        unsafe_logits,
                        &labels.head_unsafe,
                        &labels.head_scored,
                        threshold,
                    )
                };
                let (term, counts) = if coef > 0.0 { term() } else { tch::no_grad(term) };
                head_counts = counts;
                parts.safety_head = term.double_value(&[]);
                if coef > 0.0 {
                    parts.total = &parts.total + term * coef;
                }
            }
        }
        (parts, head_counts)
    }

    /// Trainable weights as plain tensors (for the checkpoint store).
    pub fn weights(&self) -> Vec<NamedTensor> {
        weights::named_variables(self.policy.trainable()).into_iter().map(named).collect()
    }

    /// Adam's moments as plain tensors; its step count goes in the counters (`adam_step`).
    pub fn optimizer_state(&self) -> (Vec<NamedTensor>, i64) {
        let tensors = self.adam.state_tensors().into_iter().filter(|(n, _)| n != "step").map(named);
        (tensors.collect(), self.adam.steps())
    }

    /// The shuffling RNG's state.
    pub fn rng_state(&self) -> u64 {
        self.rng
    }

    /// Restores weights, optimizer state and RNG saved by [`Self::weights`],
    /// [`Self::optimizer_state`] and [`Self::rng_state`]; `origin` names the checkpoint in errors.
    pub fn restore(
        &mut self,
        origin: &Path,
        weights: &[NamedTensor],
        optimizer: &[NamedTensor],
        adam_step: i64,
        rng: u64,
    ) -> Result<(), weights::WeightsError> {
        let source: HashMap<String, Tensor> = weights.iter().map(tensor).collect();
        let mut targets = weights::named_variables(self.policy.trainable());
        weights::assign_checked(origin, &mut targets, &source)?;
        let mut state: HashMap<String, Tensor> = optimizer.iter().map(tensor).collect();
        state.insert("step".into(), Tensor::from_slice(&[adam_step]));
        self.adam.restore_state(origin, &state)?;
        self.rng = rng;
        Ok(())
    }
}

fn named((name, t): (String, Tensor)) -> NamedTensor {
    let shape = t.size().iter().map(|&d| d as usize).collect();
    let flat = t.detach().to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1);
    NamedTensor { name, shape, data: Vec::<f32>::try_from(&flat).expect("f32 tensor") }
}

fn tensor(t: &NamedTensor) -> (String, Tensor) {
    let shape: Vec<i64> = t.shape.iter().map(|&d| d as i64).collect();
    (t.name.clone(), Tensor::from_slice(&t.data).reshape(&shape))
}

/// The observation of step `s` of chunk `c`, borrowed from the chunk.
fn step_obs(batch: &Batch, c: usize, s: usize) -> PickObs<'_> {
    let chunk = &batch.chunks[c].chunk;
    let (h, w) = (chunk.dims.height as usize, chunk.dims.width as usize);
    let map = chunk.dims.map_height as usize * chunk.dims.map_width as usize;
    PickObs {
        width: w,
        height: h,
        rgb: &chunk.rgb[s * h * w * 3..(s + 1) * h * w * 3],
        depth: &chunk.depth[s * h * w..(s + 1) * h * w],
        valid: &chunk.valid[s * map..(s + 1) * map],
    }
}

/// `0..n` in a Fisher–Yates order drawn from the SplitMix64 stream at `state`, and the stream's
/// state after it (the trainer's minibatch order; the state is checkpointed).
fn shuffled(n: usize, state: u64) -> (Vec<usize>, u64) {
    let mut rng = SplitMix64::new(state);
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    (order, rng.state())
}

#[cfg(test)]
mod order_tests {
    /// The order and state the trainer's own SplitMix64 gave before it moved to pickfleet-stats
    /// (checkpoints store the state, so a resumed run must go on with the same stream).
    #[test]
    fn the_minibatch_order_keeps_its_known_values() {
        let (order, state) = super::shuffled(10, 42);
        assert_eq!(order, [0, 9, 5, 8, 6, 4, 7, 2, 1, 3]);
        assert_eq!(state, 10_372_713_005_361_028_327);
    }
}
