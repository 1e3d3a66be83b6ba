//! What goes into and comes out of the picking policy: observations → a normalized RGB-D batch
//! and a valid mask; logits → the masked categorical over valid pixels (log-probabilities,
//! entropy, sampled or greedy actions); trainable weights ↔ the wire's weights messages.
//!
//! Input normalization matches the CODs training input (`learner/src/cods/data.rs`): RGB as
//! (x/255 − 0.5)/0.25, depth relative to the mean depth of the pixels that hit something, in
//! units of 10 cm (0 where nothing was hit).

use super::policy::{PolicyError, PolicyNet};
use crate::nets::InputMode;
use crate::wire::{WeightsBuffer, WeightsBuilder, WeightsView};
use tch::{Device, Kind, Tensor};

/// Logit given to invalid pixels: finite, so `p · log p` stays 0 rather than NaN.
const MASKED_LOGIT: f64 = -1e9;

/// One observation, borrowed (from the simulator or from a trajectory chunk).
#[derive(Debug, Clone, Copy)]
pub struct PickObs<'a> {
    pub width: usize,
    pub height: usize,
    /// `[H × W × 3]` RGB bytes.
    pub rgb: &'a [u8],
    /// `[H × W]` depth in metres (0 = no hit).
    pub depth: &'a [f32],
    /// `[h × w]` valid-action mask of the action map, row-major.
    pub valid: &'a [bool],
}

/// A batch ready for [`PolicyNet::forward`].
#[derive(Debug)]
pub struct PolicyInput {
    /// `[N, 4, H, W]` normalized R, G, B, depth.
    pub rgbd: Tensor,
    /// `[N, h·w]` bool valid mask; a row with no valid pixel is all true (the policy must still
    /// return a distribution; the simulator ends such episodes).
    pub valid: Tensor,
}

impl PolicyInput {
    /// Normalizes and stacks `obs` (all of one size) onto `device`.
    pub fn from_obs(obs: &[PickObs<'_>], device: Device) -> Self {
        let (h, w) = (obs[0].height, obs[0].width);
        let pixels = h * w;
        let mut data = Vec::with_capacity(obs.len() * 4 * pixels);
        let mut valid = Vec::with_capacity(obs.len() * obs[0].valid.len());
        for o in obs {
            assert_eq!((o.height, o.width), (h, w), "observations of one batch differ in size");
            for c in 0..3 {
                data.extend((0..pixels).map(|p| (o.rgb[3 * p + c] as f32 / 255.0 - 0.5) / 0.25));
            }
            let (sum, hits) = o
                .depth
                .iter()
                .filter(|d| **d > 0.0)
                .fold((0.0f64, 0usize), |(s, n), d| (s + f64::from(*d), n + 1));
            let mean = if hits > 0 { (sum / hits as f64) as f32 } else { 0.0 };
            data.extend(o.depth.iter().map(|&d| if d > 0.0 { (d - mean) / 0.1 } else { 0.0 }));
            if o.valid.iter().any(|v| *v) {
                valid.extend_from_slice(o.valid);
            } else {
                valid.extend(std::iter::repeat_n(true, o.valid.len()));
            }
        }
        let n = obs.len() as i64;
        let rgbd = Tensor::from_slice(&data).reshape([n, 4, h as i64, w as i64]).to_device(device);
        let valid = Tensor::from_slice(&valid).reshape([n, -1]).to_device(device);
        Self { rgbd, valid }
    }

    /// The channels a stream of input `mode` sees.
    pub fn for_mode(&self, mode: InputMode) -> Tensor {
        match mode {
            InputMode::Rgbd => self.rgbd.shallow_clone(),
            InputMode::Rgb => self.rgbd.narrow(1, 0, 3),
            InputMode::Depth => self.rgbd.narrow(1, 3, 1),
        }
    }
}

/// `[N, A]` log-probabilities of the categorical over valid pixels (invalid ones ≈ −1e9).
pub fn masked_log_probs(logits: &Tensor, valid: &Tensor) -> Tensor {
    logits.masked_fill(&valid.logical_not(), MASKED_LOGIT).log_softmax(-1, Kind::Float)
}

/// `[N]` entropy of the masked categorical (invalid pixels contribute 0).
pub fn masked_entropy(log_probs: &Tensor, valid: &Tensor) -> Tensor {
    let p_log_p = (log_probs.exp() * log_probs).masked_fill(&valid.logical_not(), 0.0);
    -p_log_p.sum_dim_intlist(-1, false, Kind::Float)
}

/// Index drawn from `probs` (summing to about 1) by inverse CDF at `u` ∈ [0, 1). Zero-probability
/// entries are never drawn; rounding at the top end falls back to the last positive entry.
pub fn sample_index(probs: &[f32], u: f64) -> usize {
    let mut acc = 0.0f64;
    let mut last_positive = 0;
    for (i, &p) in probs.iter().enumerate() {
        if p > 0.0 {
            acc += f64::from(p);
            last_positive = i;
            if u < acc {
                return i;
            }
        }
    }
    last_positive
}

/// One chosen action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// Column of the action map.
    pub x: u32,
    /// Row of the action map.
    pub y: u32,
    /// Log-probability of the action under the policy that chose it.
    pub log_prob: f32,
    /// V(s) of the observation.
    pub value: f32,
}

impl PolicyNet {
    /// Chooses one action per observation under no-grad: sampled by inverse CDF at `uniforms[i]`
    /// (so the caller's seeded RNG makes it reproducible), or the most likely valid pixel when
    /// `greedy`. Also returns the `[N, A]` probabilities (for heatmaps).
    pub fn act(
        &self,
        obs: &[PickObs<'_>],
        greedy: bool,
        uniforms: &[f64],
    ) -> (Vec<Decision>, Tensor) {
        assert_eq!(obs.len(), uniforms.len(), "one uniform per observation");
        tch::no_grad(|| {
            let device = self.trainable().device();
            let input = PolicyInput::from_obs(obs, device);
            let out = self.forward(&input);
            let log_probs = masked_log_probs(&out.logits, &input.valid).to_device(Device::Cpu);
            let probs = log_probs.exp();
            let values =
                Vec::<f32>::try_from(out.value.to_device(Device::Cpu)).expect("f32 values");
            let map_w = self.spec().action_size.1 as usize;
            let decisions = (0..obs.len())
                .map(|i| {
                    let row = log_probs.get(i as i64);
                    let index = if greedy {
                        row.argmax(0, false).int64_value(&[]) as usize
                    } else {
                        let p = Vec::<f32>::try_from(probs.get(i as i64)).expect("f32 probs");
                        sample_index(&p, uniforms[i])
                    };
                    Decision {
                        x: (index % map_w) as u32,
                        y: (index / map_w) as u32,
                        log_prob: row.double_value(&[index as i64]) as f32,
                        value: values[i],
                    }
                })
                .collect();
            (decisions, probs)
        })
    }

    /// The trainable weights as a wire message of `version` (f32, names of the var store).
    pub fn export_weights(&self, version: u64) -> Result<WeightsBuffer, PolicyError> {
        let mut builder = WeightsBuilder::new();
        for (name, tensor) in super::weights::named_variables(self.trainable()) {
            let shape: Vec<u64> = tensor.size().iter().map(|&d| d as u64).collect();
            let flat = tensor.detach().to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1);
            let values = Vec::<f32>::try_from(&flat)
                .map_err(|e| PolicyError::WeightsMessage(format!("tensor `{name}`: {e}")))?;
            builder
                .push_f32(&name, &shape, &values)
                .map_err(|e| PolicyError::WeightsMessage(e.to_string()))?;
        }
        Ok(builder.finish(version))
    }

    /// Copies a weights message into the trainable part; refuses (copying nothing) a message
    /// that lacks a tensor, has an extra one or a wrong shape.
    pub fn import_weights(&mut self, view: &WeightsView<'_>) -> Result<(), PolicyError> {
        let targets = super::weights::named_variables(self.trainable());
        if let Some(extra) =
            view.manifest.iter().find(|e| !targets.iter().any(|(n, _)| *n == e.name))
        {
            return Err(PolicyError::WeightsMessage(format!(
                "message has tensor `{}`, which the policy does not",
                extra.name
            )));
        }
        let mut staged = Vec::with_capacity(targets.len());
        for (name, target) in &targets {
            let mut values = vec![0f32; target.numel()];
            view.f32_into(name, &mut values)
                .map_err(|e| PolicyError::WeightsMessage(e.to_string()))?;
            let entry = view.entry(name).expect("f32_into found it");
            let shape: Vec<i64> = entry.shape.iter().map(|&d| d as i64).collect();
            if shape != target.size() {
                return Err(PolicyError::WeightsMessage(format!(
                    "tensor `{name}` has shape {shape:?}, the policy expects {:?}",
                    target.size()
                )));
            }
            staged.push(Tensor::from_slice(&values).reshape(&shape));
        }
        tch::no_grad(|| {
            for ((_, target), source) in targets.into_iter().zip(staged) {
                let mut target = target;
                target.copy_(&source.to_kind(target.kind()).to_device(target.device()));
            }
        });
        Ok(())
    }
}
