//! The picking policy network (after the reference `ResUNet4.py`): a frozen CODs
//! ResNet34-8s stream (RGB-D, loaded from its weights file, SHA-256 recorded) and a trainable
//! depth ResNet34-8s stream. The paper's baselines reuse the parts: `shao` has one trainable
//! stream on RGB-D (`rgbd.*`) and no CODs; `direct_cods` feeds the CODs network's descriptors
//! to a trainable stream (`descriptors.*`) whose levels alone are merged; `vpg` is a DenseNet-121
//! on RGB-D instead of the U-Net ([`crate::densenet`]). At each of the five levels (conv1, layer1–4) the streams' features
//! are concatenated and reduced by a 3×3 conv + BN + ReLU; a U-Net decoder turns them into
//! action-map logits and a value head at the bottleneck gives V(s). The dilated levels
//! (layer2–4) share one resolution, so the decoder merges them without upsampling.
//!
//! Batch norm of the trainable part always runs with its running statistics (`train = false`),
//! in the actors and in the learner alike: the learner's log-probabilities then equal the
//! actors' for the same weights, which the clipped ratio relies on. With `policy.norm = "group"`
//! the trainable part uses group norm instead (per-sample statistics: equal in both too).
//!
//! Parameters live in two var stores: `frozen` (the CODs stream, names as in its weights file)
//! and `trainable` (`depth.*` or the baselines' stream, `merge.N.*`, `decoder.*`, `value.*`, `logits.*`,
//! with `policy.safety_head` the safety head's `safety.*`, with `policy.position_branch` the
//! position branch's `position.*`) — only the latter is optimized, broadcast and checkpointed.
//! The safety head reads the decoder's last features, as the logits conv does, and gives one
//! "unsafe" logit per cell (trained on the planner's labels by the learner; acting, the cells it
//! predicts unsafe leave the valid mask: `act.rs`). The position branch reads them too, with each
//! cell's image coordinates, and adds to the logits.

use super::cods::{CodsNet, CodsNetSpec, InputMode};
use super::densenet::VpgNet;
use super::fold::{ConvBn, ConvShape, Exec, Norm, to_kind};
use super::policy_io::PolicyInput;
use super::resnet::scaled_channels;
use super::weights::{self, WeightsError};
use pickfleet_config::{PolicyNorm, PolicyVariant, Precision, StreamInput};
use sha2::{Digest, Sha256};
use std::path::Path;
use tch::nn;
use tch::{Device, Kind, Tensor};

/// Names of the safety head's parameters start with this.
pub const SAFETY_HEAD_PREFIX: &str = "safety.";
/// Names of the position branch's parameters start with this.
pub const POSITION_BRANCH_PREFIX: &str = "position.";
/// Hidden units of the position branch.
const POSITION_HIDDEN: i64 = 16;

/// Channels of the five levels at full width (conv1, layer1–4 of ResNet34).
const LEVEL_BASE: [i64; 5] = [64, 64, 128, 256, 512];

/// Everything that fixes the policy's parameter shapes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicySpec {
    pub variant: PolicyVariant,
    /// Shape of the frozen CODs stream (must match its weights file).
    pub cods: CodsNetSpec,
    /// Width multiplier of the trainable stream (depth, or a baseline's).
    pub depth_width: f64,
    /// Width multiplier of the merge convs and the decoder.
    pub decoder_width: f64,
    /// Hidden units of the value MLP.
    pub value_hidden: i64,
    /// Action map `(height, width)` (the simulator's `action_size()`).
    pub action_size: (i64, i64),
    /// Normalization of the trainable part.
    pub norm: PolicyNorm,
    /// The learned safety head (`safety.*`, [`SafetyHead`]): one "unsafe" logit per cell.
    pub safety_head: bool,
    /// Acting with the head, the cells predicted unsafe with at least this probability leave
    /// the valid mask ([`crate::policy_io::safety_mask`]). Not a shape: outside the hash.
    pub safety_threshold: f64,
    /// The position branch (`position.*`, [`PositionBranch`]): a per-cell logit term from the
    /// decoder's last features and the cell's image coordinates.
    pub position_branch: bool,
}

impl PolicySpec {
    /// The policy a config describes; its action map is the simulator's
    /// (`SimConfig::action_map`).
    pub fn from_config(config: &pickfleet_config::Config) -> Self {
        let (h, w) = config.sim.action_map();
        let action_size = (h as i64, w as i64);
        Self {
            variant: config.policy.variant,
            cods: config.cods.net.spec(),
            depth_width: config.policy.depth_width,
            decoder_width: config.policy.decoder_width,
            value_hidden: config.policy.value_hidden,
            action_size,
            norm: config.policy.norm,
            safety_head: config.policy.safety_head,
            safety_threshold: config.policy.safety_threshold,
            position_branch: config.policy.position_branch,
        }
    }
}

impl PolicySpec {
    /// SHA-256 (hex) of a canonical text of every field: two processes whose specs differ in
    /// anything that shapes the parameters have different hashes (the fleet's handshake
    /// compares them). Floats are written in Rust's shortest round-trip form. A spec without
    /// the safety head or the position branch hashes as before they existed.
    pub fn sha256(&self) -> String {
        let mut text = format!(
            "pickfleet-policy-spec/1 variant={} cods.input={:?} cods.width={} \
             cods.descriptor_dim={} depth_width={} decoder_width={} value_hidden={} action={}x{} \
             norm={}",
            self.variant.name(),
            self.cods.input,
            self.cods.width,
            self.cods.descriptor_dim,
            self.depth_width,
            self.decoder_width,
            self.value_hidden,
            self.action_size.0,
            self.action_size.1,
            self.norm.name(),
        );
        if self.safety_head {
            text.push_str(" safety_head=true");
        }
        if self.position_branch {
            text.push_str(" position_branch=true");
        }
        Sha256::digest(text.as_bytes()).iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Why a policy could not be built or given weights.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The CODs weights file does not fit the CODs stream (or cannot be read).
    #[error("CODs stream: {0}")]
    CodsWeights(WeightsError),
    /// The CODs weights file cannot be hashed.
    #[error("cannot read CODs weights file {path}: {reason}")]
    CodsRead { path: std::path::PathBuf, reason: String },
    /// A weights file or message does not fit the trainable part.
    #[error("trainable weights: {0}")]
    Weights(WeightsError),
    /// A weights message does not fit the trainable part.
    #[error("weights message: {0}")]
    WeightsMessage(String),
}

/// 3×3 conv (no bias) + batch norm + ReLU.
#[derive(Debug)]
struct ConvBnRelu(ConvBn);

impl ConvBnRelu {
    fn new(path: &nn::Path, c_in: i64, c_out: i64, norm: Norm) -> Self {
        let shape = ConvShape { c_in, c_out, kernel: 3, stride: 1, padding: 1, dilation: 1 };
        Self(ConvBn::with_norm(path / "conv", path / "bn", shape, norm))
    }

    fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        self.0.forward_relu(xs, exec)
    }

    /// Of the channel concatenation of `parts` ([`ConvBn::forward_parts`]).
    fn forward_parts(&self, parts: &[Tensor], exec: Exec) -> Tensor {
        self.0.forward_parts_relu(parts, exec)
    }
}

/// The U-Net "double conv": two [`ConvBnRelu`].
#[derive(Debug)]
struct DoubleConv(ConvBnRelu, ConvBnRelu);

impl DoubleConv {
    fn new(path: &nn::Path, c_in: i64, c_out: i64, norm: Norm) -> Self {
        Self(
            ConvBnRelu::new(&(path / "0"), c_in, c_out, norm),
            ConvBnRelu::new(&(path / "1"), c_out, c_out, norm),
        )
    }

    fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        self.1.forward(&self.0.forward(xs, exec), exec)
    }
}

/// The value head: conv, global average pool, two-layer MLP (the MLP in f32).
#[derive(Debug)]
struct ValueHead {
    conv: ConvBnRelu,
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl ValueHead {
    fn new(path: &nn::Path, c_in: i64, hidden: i64, norm: Norm) -> Self {
        Self {
            conv: ConvBnRelu::new(&(path / "conv"), c_in, hidden, norm),
            fc1: nn::linear(path / "fc1", hidden, hidden, Default::default()),
            fc2: nn::linear(path / "fc2", hidden, 1, Default::default()),
        }
    }

    fn forward(&self, bottleneck: &Tensor, exec: Exec) -> Tensor {
        let pooled = self.conv.forward(bottleneck, exec).adaptive_avg_pool2d([1, 1]).flatten(1, -1);
        to_kind(&pooled, Kind::Float).apply(&self.fc1).relu().apply(&self.fc2).squeeze_dim(1)
    }
}

/// The safety head: a 1×1 conv + ReLU and a 1×1 conv to one channel on the decoder's last
/// features (those the logits conv reads), `safety.0.*` and `safety.1.*`: per cell, the logit
/// that the arm cannot pick there safely.
#[derive(Debug)]
struct SafetyHead {
    hidden: nn::Conv2D,
    out: nn::Conv2D,
}

impl SafetyHead {
    fn new(path: &nn::Path, c_in: i64) -> Self {
        Self {
            hidden: nn::conv2d(path / "0", c_in, c_in, 1, Default::default()),
            out: nn::conv2d(path / "1", c_in, 1, 1, Default::default()),
        }
    }

    fn forward(&self, features: &Tensor, kind: Kind) -> Tensor {
        let hidden = conv1x1(features, &self.hidden, kind).relu();
        conv1x1(&hidden, &self.out, kind)
    }
}

/// The position branch: per cell, a 1×1 conv of the decoder's last features plus one of the
/// cell's image coordinates (x and y in [−1, 1], one plane each), a ReLU, and a 1×1 conv to one
/// channel added to the logit (`position.features`, `position.coords`, `position.out`). The
/// output conv starts at zero, so the branch adds nothing until it is trained.
#[derive(Debug)]
struct PositionBranch {
    features: nn::Conv2D,
    coords: nn::Conv2D,
    out: nn::Conv2D,
}

impl PositionBranch {
    fn new(path: &nn::Path, c_in: i64) -> Self {
        let no_bias = nn::ConvConfig { bias: false, ..Default::default() };
        let zero = nn::ConvConfig {
            ws_init: nn::Init::Const(0.0),
            bs_init: nn::Init::Const(0.0),
            ..Default::default()
        };
        Self {
            features: nn::conv2d(path / "features", c_in, POSITION_HIDDEN, 1, no_bias),
            coords: nn::conv2d(path / "coords", 2, POSITION_HIDDEN, 1, Default::default()),
            out: nn::conv2d(path / "out", POSITION_HIDDEN, 1, 1, zero),
        }
    }

    /// The logit term for `features` (`[N, C, H, W]`): the coordinates' conv runs once on one
    /// `[1, 2, H, W]` plane pair and broadcasts over the batch.
    fn forward(&self, features: &Tensor, kind: Kind) -> Tensor {
        let size = features.size();
        let (h, w) = (size[2], size[3]);
        let line = |n: i64| Tensor::linspace(-1.0, 1.0, n, (Kind::Float, features.device()));
        let xs = line(w).view([1, 1, 1, w]).expand([1, 1, h, w], false);
        let ys = line(h).view([1, 1, h, 1]).expand([1, 1, h, w], false);
        let coords = to_kind(&Tensor::cat(&[xs, ys], 1), kind);
        let hidden =
            (conv1x1(features, &self.features, kind) + conv1x1(&coords, &self.coords, kind)).relu();
        conv1x1(&hidden, &self.out, kind)
    }
}

/// `xs` through the 1×1 conv `conv`, its weights cast to `kind`.
fn conv1x1(xs: &Tensor, conv: &nn::Conv2D, kind: Kind) -> Tensor {
    let bias = conv.bs.as_ref().map(|b| to_kind(b, kind));
    xs.conv2d(&to_kind(&conv.ws, kind), bias.as_ref(), [1, 1], [0, 0], [1, 1], 1)
}

/// The policy's outputs for a batch.
#[derive(Debug)]
pub struct PolicyOutput {
    /// `[N, h·w]` unmasked logits over the action map, row-major (index = y·w + x).
    pub logits: Tensor,
    /// `[N]` value estimates.
    pub value: Tensor,
    /// `[N, h·w]` the safety head's "unsafe" logits, cell by cell as `logits`; `None` without
    /// the head.
    pub unsafe_logits: Option<Tensor>,
}

/// What the frozen CODs network gives a batch, computed without a graph (in the policy's
/// precision): its five feature levels (conv1, layer1–4) for the variants that merge them, or
/// its descriptors (one `[N, D, H, W]` tensor) for `direct_cods`. The learner computes them
/// once per update and reuses them in every epoch.
#[derive(Debug)]
pub struct CodsLevels(pub Vec<Tensor>);

impl CodsLevels {
    /// The rows `index` (`[k]` int64) of every level.
    pub fn select(&self, index: &Tensor) -> Self {
        Self(self.0.iter().map(|t| super::policy_io::select_rows(t, index)).collect())
    }

    /// `parts` stacked along the batch dimension.
    pub fn cat(parts: &[CodsLevels]) -> Self {
        let len = parts.first().map_or(0, |p| p.0.len());
        Self(
            (0..len)
                .map(|i| {
                    let level: Vec<Tensor> = parts.iter().map(|p| p.0[i].shallow_clone()).collect();
                    Tensor::cat(&level, 0)
                })
                .collect(),
        )
    }
}

/// The two-stream picking policy.
#[derive(Debug)]
pub struct PolicyNet {
    spec: PolicySpec,
    frozen: nn::VarStore,
    trainable: nn::VarStore,
    cods: Option<CodsNet>,
    cods_hash: String,
    /// The trainable ResNet34-8s stream and what it reads.
    stream: Option<(StreamInput, CodsNet)>,
    /// Merges, decoder and heads of the U-Net variants.
    unet: Option<UNet>,
    /// The VPG baseline's DenseNet instead.
    vpg: Option<VpgNet>,
    precision: Precision,
    /// Inputs enter channels-last ([`Self::channels_last`]).
    channels_last: bool,
}

/// The merge convs, the U-Net decoder, the logits conv and the value head.
#[derive(Debug)]
struct UNet {
    merges: Vec<ConvBnRelu>,
    up: [DoubleConv; 4],
    logits: nn::Conv2D,
    value: ValueHead,
    safety: Option<SafetyHead>,
    position: Option<PositionBranch>,
}

impl UNet {
    /// Logits at the conv1 level's resolution, values and (with the head) unsafe logits at the
    /// logits' resolution, from the five levels of each stream (`streams[s][i]`: level i of
    /// stream s).
    fn forward(&self, streams: &[&[Tensor]], exec: Exec) -> (Tensor, Tensor, Option<Tensor>) {
        let kind = exec.kind();
        let merged: Vec<Tensor> = (0..5)
            .map(|i| {
                let parts: Vec<Tensor> = streams.iter().map(|l| to_kind(&l[i], kind)).collect();
                self.merges[i].forward_parts(&parts, exec)
            })
            .collect();
        let value = self.value.forward(&merged[4], exec);
        // Dilated levels 4, 3, 2 share one resolution: merge without upsampling.
        let mut x = self.up[0].forward(&Tensor::cat(&[&merged[4], &merged[3]], 1), exec);
        x = self.up[1].forward(&Tensor::cat(&[&x, &merged[2]], 1), exec);
        for (i, block) in [(1, &self.up[2]), (0, &self.up[3])] {
            let size = merged[i].size();
            let up = x.upsample_bilinear2d([size[2], size[3]], false, None, None);
            x = block.forward(&Tensor::cat(&[&up, &merged[i]], 1), exec);
        }
        let logits = conv1x1(&x, &self.logits, kind);
        let logits = match &self.position {
            Some(branch) => logits + branch.forward(&x, kind),
            None => logits,
        };
        let unsafe_logits = self.safety.as_ref().map(|head| head.forward(&x, kind));
        (logits, value, unsafe_logits)
    }
}

/// SHA-256 of a file, as lowercase hex.
pub fn file_sha256(path: &Path) -> Result<String, PolicyError> {
    let bytes = std::fs::read(path)
        .map_err(|e| PolicyError::CodsRead { path: path.to_path_buf(), reason: e.to_string() })?;
    let digest = Sha256::digest(&bytes);
    Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
}

impl PolicyNet {
    /// Builds the network on `device`. The CODs stream (for variants that have it) is loaded
    /// from `cods_weights` and frozen; the trainable part starts from torch's initialisation,
    /// drawn from `seed` (the same seed gives the same weights).
    pub fn new(
        spec: PolicySpec,
        cods_weights: &Path,
        device: Device,
        seed: u64,
    ) -> Result<Self, PolicyError> {
        super::seed::seeded(seed, || Self::build(spec, cods_weights, device))
    }

    fn build(spec: PolicySpec, cods_weights: &Path, device: Device) -> Result<Self, PolicyError> {
        let mut frozen = nn::VarStore::new(device);
        let (cods, cods_hash) = if spec.variant.has_cods() {
            let net = CodsNet::new(&frozen.root(), spec.cods);
            weights::load_var_store(&mut frozen, cods_weights).map_err(PolicyError::CodsWeights)?;
            frozen.freeze();
            (Some(net), file_sha256(cods_weights)?)
        } else {
            (None, String::new())
        };
        let trainable = nn::VarStore::new(device);
        let root = trainable.root();
        let channels_last = device == Device::Cpu;
        let norm = match spec.norm {
            PolicyNorm::Batch => Norm::Batch,
            PolicyNorm::Group => Norm::Group,
        };
        let stream = spec.variant.trainable_stream().map(|input| {
            let (mode, channels) = match input {
                StreamInput::Depth => (InputMode::Depth, 1),
                StreamInput::Rgbd => (InputMode::Rgbd, 4),
                StreamInput::Descriptors => (InputMode::Rgbd, spec.cods.descriptor_dim),
            };
            let stream_spec =
                CodsNetSpec { input: mode, width: spec.depth_width, descriptor_dim: 1 };
            let path = &root / input.prefix();
            (input, CodsNet::with_input_channels(&path, stream_spec, channels, norm))
        });
        let cods_ch = cods
            .as_ref()
            .filter(|_| spec.variant.merges_cods_levels())
            .map(|n| n.feature_channels());
        let stream_ch = stream.as_ref().map(|(_, n)| n.feature_channels());
        if spec.variant == PolicyVariant::Vpg {
            let vpg = VpgNet::new(&root, 4, spec.depth_width, spec.value_hidden, norm);
            let precision = Precision::F32;
            let (unet, vpg) = (None, Some(vpg));
            return Ok(Self {
                spec,
                frozen,
                trainable,
                cods,
                cods_hash,
                stream,
                unet,
                vpg,
                precision,
                channels_last,
            });
        }
        let level: [i64; 5] = LEVEL_BASE.map(|c| scaled_channels(c, spec.decoder_width));
        let merges = (0..5)
            .map(|i| {
                let c_in = cods_ch.map_or(0, |c| c[i]) + stream_ch.map_or(0, |c| c[i]);
                ConvBnRelu::new(&(&root / "merge" / i), c_in, level[i], norm)
            })
            .collect();
        let dec = &root / "decoder";
        let up = [
            DoubleConv::new(&(&dec / "up3"), level[4] + level[3], level[3], norm),
            DoubleConv::new(&(&dec / "up2"), level[3] + level[2], level[2], norm),
            DoubleConv::new(&(&dec / "up1"), level[2] + level[1], level[1], norm),
            DoubleConv::new(&(&dec / "up0"), level[1] + level[0], level[0], norm),
        ];
        let logits = nn::conv2d(&root / "logits", level[0], 1, 1, Default::default());
        let value = ValueHead::new(&(&root / "value"), level[4], spec.value_hidden, norm);
        // Built last: the rest of the network draws the same initial weights with or without it.
        let safety = spec.safety_head.then(|| SafetyHead::new(&(&root / "safety"), level[0]));
        let position =
            spec.position_branch.then(|| PositionBranch::new(&(&root / "position"), level[0]));
        let precision = Precision::F32;
        Ok(Self {
            spec,
            frozen,
            trainable,
            cods,
            cods_hash,
            stream,
            unet: Some(UNet { merges, up, logits, value, safety, position }),
            vpg: None,
            precision,
            channels_last,
        })
    }

    /// The shape this network was built with.
    pub fn spec(&self) -> PolicySpec {
        self.spec
    }

    /// SHA-256 of the CODs weights file (empty for `depth_only` and `shao`).
    pub fn cods_hash(&self) -> &str {
        &self.cods_hash
    }

    /// The var store of the trainable part (what the optimizer, the broadcast and checkpoints
    /// cover).
    pub fn trainable(&self) -> &nn::VarStore {
        &self.trainable
    }

    /// Mutable access to the trainable var store (loading weights).
    pub fn trainable_mut(&mut self) -> &mut nn::VarStore {
        &mut self.trainable
    }

    /// The var store of the frozen CODs stream (empty for `depth_only` and `shao`).
    pub fn frozen(&self) -> &nn::VarStore {
        &self.frozen
    }

    /// Number of trainable parameters (batch-norm statistics excluded).
    pub fn trainable_parameters(&self) -> i64 {
        count(&self.trainable.trainable_variables())
    }

    /// Number of frozen parameters of the CODs stream (batch-norm statistics excluded).
    pub fn frozen_parameters(&self) -> i64 {
        let vars = self.frozen.variables();
        count(
            &vars
                .iter()
                .filter(|(name, _)| !name.contains("running_") && !name.contains("num_batches"))
                .map(|(_, t)| t.shallow_clone())
                .collect::<Vec<_>>(),
        )
    }

    /// One line with the variant and the parameter counts.
    pub fn describe(&self) -> String {
        let frozen = match (self.frozen_parameters(), self.cods_hash.get(..12)) {
            (0, _) => "nothing frozen (no CODs stream)".to_string(),
            (n, Some(hash)) => format!("{n} frozen (CODs stream, sha256 {hash})"),
            (n, None) => format!("{n} frozen (CODs stream)"),
        };
        format!(
            "policy {}: {} trainable parameters, {frozen}",
            self.spec.variant.name(),
            self.trainable_parameters(),
        )
    }

    /// The arithmetic type of the forward passes (f32 unless [`Self::set_precision`] said
    /// otherwise). Parameters, gradients and outputs stay f32 whatever it is.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Whether inputs enter the network channels-last (channel fastest in memory; the same
    /// shapes and values). On by default on the CPU, where it spares oneDNN's convolutions a
    /// reorder of every input and output (the learner's update 1.4× as fast in bf16,
    /// docs/results/throughput.md); off on CUDA, where it was not measured.
    pub fn channels_last(&self) -> bool {
        self.channels_last
    }

    /// Feeds inputs channels-last (`true`) or in `[N, C, H, W]` order from now on. Outputs
    /// differ only by rounding.
    pub fn set_channels_last(&mut self, channels_last: bool) {
        self.channels_last = channels_last;
    }

    /// Runs convs and activations in `precision` from now on (the caller checks that the
    /// device supports it: [`crate::device::supported_precision`]).
    pub fn set_precision(&mut self, precision: Precision) {
        self.precision = precision;
    }

    fn folded(&self, reuse: bool) -> Exec {
        let kind = match self.precision {
            Precision::F32 => Kind::Float,
            Precision::Bf16 => Kind::BFloat16,
        };
        Exec::Folded { kind, reuse }
    }

    /// Logits and values for a batch. Gradients flow into the trainable part only; the CODs
    /// stream runs without building a graph. Batch norm is folded into the convs.
    pub fn forward(&self, input: &PolicyInput) -> PolicyOutput {
        let cods = self.cods_levels(input);
        self.forward_with(input, cods.as_ref())
    }

    /// Like [`Self::forward`], for inference only (under no-grad): the folded weights of the
    /// trainable part are reused until they change.
    pub fn forward_inference(&self, input: &PolicyInput) -> PolicyOutput {
        tch::no_grad(|| {
            let cods = self.cods_levels(input);
            self.forward_exec(input, cods.as_ref(), self.folded(true))
        })
    }

    /// The unoptimized forward pass: every conv followed by its batch norm (running
    /// statistics), in f32 — the reference the folded forward is tested against.
    pub fn forward_reference(&self, input: &PolicyInput) -> PolicyOutput {
        let exec = Exec::Plain { train: false };
        let cods = self.cods_exec(input, exec);
        self.forward_exec(input, cods.as_ref(), exec)
    }

    /// What the frozen CODs network gives `input` (no graph): [`CodsLevels`]; `None` without
    /// a CODs network.
    pub fn cods_levels(&self, input: &PolicyInput) -> Option<CodsLevels> {
        self.cods_exec(input, self.folded(true))
    }

    fn cods_exec(&self, input: &PolicyInput, exec: Exec) -> Option<CodsLevels> {
        self.cods.as_ref().map(|net| {
            let xs = input.for_mode(self.spec.cods.input, self.channels_last);
            tch::no_grad(|| {
                if self.spec.variant.merges_cods_levels() {
                    CodsLevels(net.levels(&xs, exec).into())
                } else {
                    CodsLevels(vec![net.descriptors(&xs, exec)])
                }
            })
        })
    }

    /// Like [`Self::forward`], with the CODs levels of `input` computed before (by
    /// [`Self::cods_levels`]; `None` for `depth_only` and `shao`).
    pub fn forward_with(&self, input: &PolicyInput, cods: Option<&CodsLevels>) -> PolicyOutput {
        self.forward_exec(input, cods, self.folded(false))
    }

    fn forward_exec(
        &self,
        input: &PolicyInput,
        cods: Option<&CodsLevels>,
        exec: Exec,
    ) -> PolicyOutput {
        let stream = self.stream.as_ref().map(|(what, net)| {
            let xs = match what {
                StreamInput::Depth => input.for_mode(InputMode::Depth, self.channels_last),
                StreamInput::Rgbd => input.for_mode(InputMode::Rgbd, self.channels_last),
                StreamInput::Descriptors => {
                    cods.expect("direct_cods has a CODs network").0[0].shallow_clone()
                }
            };
            net.levels(&xs, exec)
        });
        let merged_cods = cods.filter(|_| self.spec.variant.merges_cods_levels());
        let streams: Vec<&[Tensor]> = merged_cods
            .map(|l| &l.0[..])
            .into_iter()
            .chain(stream.as_ref().map(|l| &l[..]))
            .collect();
        let (logits, value, unsafe_logits) = match (&self.unet, &self.vpg) {
            (Some(unet), _) => unet.forward(&streams, exec),
            (None, Some(vpg)) => {
                let (logits, value) = vpg.forward(
                    &input.for_mode(InputMode::Rgbd, self.channels_last),
                    self.spec.action_size,
                    exec,
                );
                return PolicyOutput { logits, value, unsafe_logits: None };
            }
            (None, None) => unreachable!("a policy has a U-Net or a VPG body"),
        };
        let (h, w) = self.spec.action_size;
        let to_cells = |map: Tensor| {
            let size = map.size();
            let map = if size[2] != h || size[3] != w {
                map.upsample_bilinear2d([h, w], false, None, None)
            } else {
                map
            };
            to_kind(&map.flatten(1, -1), Kind::Float)
        };
        PolicyOutput { logits: to_cells(logits), value, unsafe_logits: unsafe_logits.map(to_cells) }
    }

    /// The 1×1 projections of the trainable stream (names under the trainable var store, e.g.
    /// `depth.layer2.0.downsample`) and their inputs' shapes for `height` × `width` observations;
    /// none for the variants without a trainable ResNet stream.
    pub fn projections(&self, height: i64, width: i64) -> Vec<crate::cods::Projection<'_>> {
        let Some((input, net)) = &self.stream else { return Vec::new() };
        let mut projections = net.projections(height, width);
        for p in &mut projections {
            p.name = format!("{}.{}", input.prefix(), p.name);
        }
        projections
    }

    /// Saves the trainable part to a safetensors file.
    pub fn save_trainable(&self, path: &Path) -> Result<(), PolicyError> {
        weights::save_var_store(&self.trainable, path).map_err(PolicyError::Weights)
    }

    /// Loads the trainable part from a safetensors file (names and shapes checked).
    pub fn load_trainable(&mut self, path: &Path) -> Result<(), PolicyError> {
        weights::load_var_store(&mut self.trainable, path).map_err(PolicyError::Weights)
    }

    /// Warm start: copies the trainable weights `source` (another network's, from `origin`,
    /// named in errors) into this network, which may have the safety head or the position
    /// branch `source` lacks: their `safety.*` and `position.*` tensors keep their initialization
    /// (the position branch's output starts at zero). Every other tensor must be in
    /// `source` with this network's shape, and `source` may hold nothing the network lacks (the
    /// error names the tensor). Returns the names left at their initialization.
    pub fn warm_start(
        &mut self,
        origin: &Path,
        source: &std::collections::HashMap<String, Tensor>,
    ) -> Result<Vec<String>, PolicyError> {
        let (mut loaded, kept): (Vec<_>, Vec<_>) =
            weights::named_variables(&self.trainable).into_iter().partition(|(name, _)| {
                source.contains_key(name)
                    || ![SAFETY_HEAD_PREFIX, POSITION_BRANCH_PREFIX]
                        .iter()
                        .any(|p| name.starts_with(p))
            });
        weights::assign_checked(origin, &mut loaded, source).map_err(PolicyError::Weights)?;
        Ok(kept.into_iter().map(|(name, _)| name).collect())
    }
}

fn count(tensors: &[Tensor]) -> i64 {
    tensors.iter().map(|t| t.numel() as i64).sum()
}
