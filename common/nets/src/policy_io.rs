//! What goes into and comes out of the picking policy: observations → a normalized RGB-D batch
//! and a valid mask; logits → the masked categorical over valid pixels (log-probabilities,
//! entropy, sampled or greedy actions). It knows nothing of the network: [`crate::policy`]
//! reads it, and `PolicyNet::act` (in `act.rs`) joins the two.
//!
//! Inputs are normalized by [`crate::input`], the function CODs training uses too.

use crate::InputMode;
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

/// A batch ready for the policy's forward pass (`PolicyNet::forward`).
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
            crate::input::normalized_rgbd(o.rgb, o.depth, &mut data);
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

    /// The channels a stream of input `mode` sees, `[N, C, H, W]`; stored channels-last
    /// (channel fastest, NHWC in memory) when `channels_last`, which every op after it keeps.
    pub fn for_mode(&self, mode: InputMode, channels_last: bool) -> Tensor {
        let planes = match mode {
            InputMode::Rgbd => self.rgbd.shallow_clone(),
            InputMode::Rgb => self.rgbd.narrow(1, 0, 3),
            InputMode::Depth => self.rgbd.narrow(1, 3, 1),
        };
        if channels_last { to_channels_last(&planes) } else { planes }
    }
}

/// `xs` (`[N, C, H, W]`) with the same shape and values, stored channel fastest. On the CPU
/// oneDNN's convolutions work in this layout, so a network fed it converts nothing between layers
/// (fed `[N, C, H, W]` order, every conv reorders its input and output).
/// Written out with its strides set (a permuted copy would keep the source's strides where a
/// dimension has size 1, and one depth image of one channel would stay in `[N, C, H, W]` order).
pub fn to_channels_last(xs: &Tensor) -> Tensor {
    let size = xs.size();
    let (c, w) = (size[1], size[3]);
    let strides = [c * size[2] * w, 1, w * c, c];
    let mut out = Tensor::empty_strided(&size, strides, (xs.kind(), xs.device()));
    out.copy_(xs);
    out
}

/// Rows `index` of `xs` (`[N, C, H, W]`), stored as `xs` is: channels-last stays channels-last
/// (an index select alone writes `[N, C, H, W]` order).
pub fn select_rows(xs: &Tensor, index: &Tensor) -> Tensor {
    if xs.size()[1] > 1 && xs.stride()[1] == 1 {
        xs.permute([0, 2, 3, 1]).index_select(0, index).permute([0, 3, 1, 2])
    } else {
        xs.index_select(0, index)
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

/// The acting rule of the safety head: the cells of `valid` whose predicted probability of
/// being unsafe (`p_unsafe`, one per cell) is below `threshold`; when that leaves none, `valid`
/// itself (the policy must still choose; the head is then no help). Every network policy acts
/// on this mask ([`crate::PolicyNet::act_masked`]).
pub fn safety_mask(valid: &[bool], p_unsafe: &[f32], threshold: f64) -> Vec<bool> {
    assert_eq!(valid.len(), p_unsafe.len(), "one p_unsafe per cell");
    let kept: Vec<bool> =
        valid.iter().zip(p_unsafe).map(|(&v, &p)| v && f64::from(p) < threshold).collect();
    if kept.iter().any(|&k| k) { kept } else { valid.to_vec() }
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
