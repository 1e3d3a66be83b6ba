//! The `[cods]` config section: the descriptor network's shape, the multi-view dataset writer,
//! contrastive training and matching evaluation (paper values noted per field).

use crate::InvalidValue;
use serde::{Deserialize, Serialize};

/// Which image channels the network sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputMode {
    /// Colour and depth: 4 channels (R, G, B, depth).
    Rgbd,
    /// Colour only: 3 channels.
    Rgb,
    /// Depth only: 1 channel.
    Depth,
}

impl InputMode {
    /// Number of input channels.
    pub fn channels(self) -> i64 {
        match self {
            InputMode::Rgbd => 4,
            InputMode::Rgb => 3,
            InputMode::Depth => 1,
        }
    }

    /// The name used in config files (`rgbd`, `rgb`, `depth`).
    pub fn name(self) -> &'static str {
        match self {
            InputMode::Rgbd => "rgbd",
            InputMode::Rgb => "rgb",
            InputMode::Depth => "depth",
        }
    }
}

/// The shape of a CODs network: what must match for a weights file to load.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CodsNetSpec {
    /// Input channels.
    pub input: InputMode,
    /// Width multiplier of every ResNet stage (1.0 = ResNet34's 64/128/256/512).
    pub width: f64,
    /// Descriptor channels D (the paper uses 8).
    pub descriptor_dim: i64,
}

/// `[cods]`: dense object descriptors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CodsConfig {
    /// Threads torch may use (`tch::set_num_threads`). Default 1: at the default sizes one
    /// thread ran 15-20× faster than two on this 2-core machine while other work kept the
    /// cores busy (README, CODs).
    pub threads: usize,
    /// `[cods.net]`: the ResNet34-8s.
    pub net: CodsNetConfig,
    /// `[cods.dataset]`: what `pickfleet dataset` writes.
    pub dataset: CodsDatasetConfig,
    /// `[cods.train]`: `pickfleet cods train`.
    pub train: CodsTrainConfig,
    /// `[cods.eval]`: `pickfleet cods eval`.
    pub eval: CodsEvalConfig,
}

impl Default for CodsConfig {
    fn default() -> Self {
        Self {
            threads: 1,
            net: CodsNetConfig::default(),
            dataset: CodsDatasetConfig::default(),
            train: CodsTrainConfig::default(),
            eval: CodsEvalConfig::default(),
        }
    }
}

/// `[cods.net]`: the descriptor network's input and size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CodsNetConfig {
    /// Input channels: `rgbd`, `rgb` or `depth`. Default `rgbd` (*paper*).
    pub input: InputMode,
    /// Width multiplier of every ResNet34 stage (1.0 = 64/128/256/512 channels, *paper*).
    /// Default 0.25 (CPU-sized).
    pub width: f64,
    /// Descriptor channels D. Default 8 (*paper*).
    pub descriptor_dim: i64,
}

impl Default for CodsNetConfig {
    fn default() -> Self {
        Self { input: InputMode::Rgbd, width: 0.25, descriptor_dim: 8 }
    }
}

impl CodsNetConfig {
    /// The network shape these values describe.
    pub fn spec(&self) -> CodsNetSpec {
        CodsNetSpec { input: self.input, width: self.width, descriptor_dim: self.descriptor_dim }
    }
}

/// `[cods.dataset]`: static multi-view scenes with exact correspondences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CodsDatasetConfig {
    /// Scenes per split when `--scenes` is not given. Default 170 (*paper*).
    pub scenes: usize,
    /// Views per scene when `--views` is not given. Default 80 (*paper*; at 128² a split of
    /// 170 × 80 views takes about 2 minutes and 3 GB).
    pub views: usize,
    /// Image width and height of the views in pixels (the intrinsics follow
    /// `sim.camera.fov_deg`). Default 128 (*paper*: 256): at 64² the output-stride-8
    /// descriptor map is 8 × 8 cells and most objects cover less than one.
    pub resolution: usize,
    /// Share of scenes with a single object. Default 0.118 (*paper*: 20 of 170).
    pub single_object_fraction: f64,
    /// Fewest objects of a multi-object scene. Default 2 (*paper*).
    pub min_objects: usize,
    /// Most objects of a multi-object scene. Default 15 (*paper*).
    pub max_objects: usize,
    /// Re-randomize every texture before every view. Default true (*paper*).
    pub randomize_textures: bool,
}

impl Default for CodsDatasetConfig {
    fn default() -> Self {
        Self {
            scenes: 170,
            views: 80,
            resolution: 128,
            single_object_fraction: 0.118,
            min_objects: 2,
            max_objects: 15,
            randomize_textures: true,
        }
    }
}

/// `[cods.train]`: pixelwise contrastive training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CodsTrainConfig {
    /// Training iterations (one image pair each, batch 1). Default 16000 (the CPU budget of the
    /// README's Table I, about 25 minutes on one core; the paper trains far longer).
    pub iterations: u64,
    /// Adam learning rate. Default 3e-3 (with batch statistics it learned faster than 1e-3 and
    /// 3e-4 in 3000 iterations, README CODs; the paper prints 1e-1, which diverges with Adam).
    pub lr: f64,
    /// Adam L2 weight decay. Default 1e-4 (*paper*).
    pub weight_decay: f64,
    /// Learning-rate factor applied every `lr_decay_every` iterations. Default 0.9 (*paper*).
    pub lr_decay: f64,
    /// Iterations between learning-rate decays. Default 5000 (*paper*).
    pub lr_decay_every: u64,
    /// Matches sampled per image pair. Default 100 (*paper*).
    pub matches: usize,
    /// Non-matches per pair of each kind (object–object, object–background,
    /// background–background). Default 1500 (*paper*).
    pub non_matches: usize,
    /// Non-match margin M of the hinge loss. Default 0.5 (*paper*).
    pub margin: f64,
    /// Save weights and optimizer state every this many iterations. Default 500.
    pub checkpoint_every: u64,
    /// Batch norm normalizes with the statistics of each training pair, both views together,
    /// and updates its running statistics, which evaluation and the policy use (true); or it
    /// always uses the running statistics, which then keep their initial 0/1, so batch norm is
    /// a learned per-channel affine map (false). Default true: at 128² it reached 0.156 test
    /// error in 3000 iterations where false reached 0.186 (README, CODs).
    pub batch_statistics: bool,
    /// Start every residual block as the identity: the last batch-norm scale of each block
    /// (`layer*.*.bn2.weight`) starts at 0 (Goyal et al. 2017), so the from-scratch network
    /// starts as a shallow one and deepens as it trains; it learned faster than tch's default
    /// initialization (README, CODs). Default true.
    pub zero_init_residual: bool,
}

impl Default for CodsTrainConfig {
    fn default() -> Self {
        Self {
            iterations: 16000,
            lr: 3e-3,
            weight_decay: 1e-4,
            lr_decay: 0.9,
            lr_decay_every: 5000,
            matches: 100,
            non_matches: 1500,
            margin: 0.5,
            checkpoint_every: 500,
            batch_statistics: true,
            zero_init_residual: true,
        }
    }
}

/// `[cods.eval]`: matching error and accuracy (paper Table I).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CodsEvalConfig {
    /// Image pairs evaluated. Default 1000.
    pub pairs: usize,
    /// Matched points per pair. Default 100.
    pub points: usize,
}

impl Default for CodsEvalConfig {
    fn default() -> Self {
        Self { pairs: 1000, points: 100 }
    }
}

impl CodsConfig {
    /// Checks ranges; keys are relative to `[cods]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.threads == 0 {
            return Err(InvalidValue::new("threads", "must be at least 1"));
        }
        if !(self.net.width > 0.0 && self.net.width <= 4.0) {
            return Err(InvalidValue::new("net.width", "must be in (0, 4]"));
        }
        if self.net.descriptor_dim < 1 {
            return Err(InvalidValue::new("net.descriptor_dim", "must be at least 1"));
        }
        let d = &self.dataset;
        if d.scenes == 0 || d.views < 2 {
            let key = if d.scenes == 0 { "dataset.scenes" } else { "dataset.views" };
            return Err(InvalidValue::new(key, "needs at least 1 scene and 2 views"));
        }
        if d.resolution < 16 {
            return Err(InvalidValue::new("dataset.resolution", "must be at least 16 pixels"));
        }
        if !(0.0..=1.0).contains(&d.single_object_fraction) {
            return Err(InvalidValue::new("dataset.single_object_fraction", "must be in [0, 1]"));
        }
        if d.min_objects < 1 || d.max_objects < d.min_objects {
            return Err(InvalidValue::new(
                "dataset.max_objects",
                "needs 1 <= min_objects <= max_objects",
            ));
        }
        let t = &self.train;
        if !(t.lr > 0.0 && t.lr.is_finite()) {
            return Err(InvalidValue::new("train.lr", "must be positive"));
        }
        if t.weight_decay.is_nan() || t.weight_decay < 0.0 {
            return Err(InvalidValue::new("train.weight_decay", "must be >= 0"));
        }
        if !(t.lr_decay > 0.0 && t.lr_decay <= 1.0) {
            return Err(InvalidValue::new("train.lr_decay", "must be in (0, 1]"));
        }
        if t.lr_decay_every == 0 {
            return Err(InvalidValue::new("train.lr_decay_every", "must be at least 1"));
        }
        if t.matches == 0 {
            return Err(InvalidValue::new("train.matches", "must be at least 1"));
        }
        if t.margin.is_nan() || t.margin <= 0.0 {
            return Err(InvalidValue::new("train.margin", "must be positive"));
        }
        if self.eval.pairs == 0 || self.eval.points == 0 {
            let key = if self.eval.pairs == 0 { "eval.pairs" } else { "eval.points" };
            return Err(InvalidValue::new(key, "must be at least 1"));
        }
        Ok(())
    }
}
