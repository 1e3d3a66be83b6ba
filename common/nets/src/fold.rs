//! A convolution followed by batch norm, and the two ways it runs ([`Exec`]): as built (conv,
//! then batch norm) or with batch norm's running statistics folded into the convolution — one
//! conv with a bias, optionally in bfloat16. Folding is exact algebra
//! (`γ·(W∗x − μ)/√(σ²+ε) + β = (W·s)∗x + (β − μ·s)`, `s = γ/√(σ²+ε)`): only rounding differs.
//!
//! The folded weights are computed from the live parameters, inside the autograd graph, so
//! gradients reach the f32 conv and batch-norm parameters through the fold (and through the cast
//! to bf16: fp32 master weights, low-precision arithmetic). Under no-grad they may be reused
//! ([`Exec::Folded`] `reuse`): each pair keeps its last fold and refolds only when a parameter's
//! version counter moved (every in-place write — Adam's step, a weights import — bumps it).
//!
//! Parameter names and initialization order are those of a `nn::conv2d` at `conv_path` followed
//! by a `nn::batch_norm2d` at `bn_path`, so checkpoints and seeded weights do not change.
//!
//! A pair may normalize with group norm instead ([`Norm::Group`]): statistics of each sample, so
//! a network in inference computes what it computes in training, and there is nothing to fold
//! (the conv and the group norm run as they are, in the exec's arithmetic type).

use std::cell::RefCell;
use tch::{Kind, Tensor, nn};

/// tch's default batch-norm epsilon, which every batch norm of this crate uses.
const BN_EPS: f64 = 1e-5;

/// How the conv + batch-norm pairs of a network run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exec {
    /// Conv, then batch norm: batch statistics when `train`, else the running ones. CODs
    /// training runs this way; it is also the reference the folded form is tested against.
    Plain {
        /// Batch statistics (and running-statistics updates) instead of the running ones.
        train: bool,
    },
    /// Running statistics folded into the conv, computed in `kind` (`Float` or `BFloat16`).
    Folded {
        /// Arithmetic type of convs and activations.
        kind: Kind,
        /// Reuse the last fold while the parameters are unchanged. Only under no-grad: a
        /// reused fold carries no graph.
        reuse: bool,
    },
}

impl Exec {
    /// The arithmetic type activations run in.
    pub fn kind(self) -> Kind {
        match self {
            Exec::Plain { .. } => Kind::Float,
            Exec::Folded { kind, .. } => kind,
        }
    }
}

/// The normalization after a conv.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Norm {
    /// Batch norm: batch or running statistics ([`Exec::Plain`]), or folded ([`Exec::Folded`]).
    #[default]
    Batch,
    /// Group norm over groups of about [`GROUP_CHANNELS`] channels, with a learnt per-channel
    /// scale and shift (`weight`, `bias` under the batch norm's path).
    Group,
}

/// Channels per group of [`Norm::Group`] (fewer groups when the channel count is not divisible).
pub const GROUP_CHANNELS: i64 = 4;

/// Groups of a [`Norm::Group`] over `channels`: the most groups of at least [`GROUP_CHANNELS`]
/// channels that divide `channels` evenly (at least one).
pub fn group_count(channels: i64) -> i64 {
    let most = (channels / GROUP_CHANNELS).max(1);
    (1..=most).rev().find(|g| channels % g == 0).unwrap_or(1)
}

/// A normalization layer: the one after a [`ConvBn`]'s conv, or one that runs on its own (the
/// pre-activation norms of [`crate::densenet`]).
#[derive(Debug)]
pub(crate) enum NormLayer {
    Batch(nn::BatchNorm),
    Group(nn::GroupNorm),
}

impl NormLayer {
    /// `norm` over `channels` under `path` (batch norm: `weight`, `bias`, `running_mean`,
    /// `running_var`; group norm: `weight`, `bias`).
    pub(crate) fn new(path: nn::Path, channels: i64, norm: Norm) -> Self {
        match norm {
            Norm::Batch => NormLayer::Batch(nn::batch_norm2d(path, channels, Default::default())),
            Norm::Group => NormLayer::Group(nn::group_norm(
                path,
                group_count(channels),
                channels,
                Default::default(),
            )),
        }
    }

    /// `xs` normalized, in `exec.kind()`: batch norm on batch or running statistics
    /// ([`Exec::Plain`]) or as the per-channel affine map of its running statistics
    /// ([`Exec::Folded`]); group norm either way.
    pub(crate) fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        match (self, exec) {
            (NormLayer::Batch(bn), Exec::Plain { train }) => xs.apply_t(bn, train),
            (NormLayer::Batch(bn), Exec::Folded { kind, .. }) => {
                let (scale, shift) = batch_scale_shift(bn);
                let (scale, shift) = (scale.view([1, -1, 1, 1]), shift.view([1, -1, 1, 1]));
                xs * to_kind(&scale, kind) + to_kind(&shift, kind)
            }
            (NormLayer::Group(gn), exec) => group_norm(gn, xs, exec.kind()),
        }
    }
}

/// A batch norm's running statistics as a per-channel affine map: `(s, β − μ·s)`, `s =
/// γ/√(σ²+ε)`, from the live parameters (in the graph when grad is on).
fn batch_scale_shift(bn: &nn::BatchNorm) -> (Tensor, Tensor) {
    let gamma = bn.ws.as_ref().expect("batch norms of this crate are affine");
    let beta = bn.bs.as_ref().expect("batch norms of this crate are affine");
    let scale = gamma * (&bn.running_var + BN_EPS).rsqrt();
    let shift = beta - &bn.running_mean * &scale;
    (scale, shift)
}

/// Group norm of `xs` in `kind` (the learnt scale and shift cast to it).
fn group_norm(gn: &nn::GroupNorm, xs: &Tensor, kind: Kind) -> Tensor {
    let gamma = gn.ws.as_ref().map(|t| to_kind(t, kind));
    let beta = gn.bs.as_ref().map(|t| to_kind(t, kind));
    xs.group_norm(gn.num_groups, gamma.as_ref(), beta.as_ref(), BN_EPS, false)
}

/// The last fold of a pair and what it was computed from.
#[derive(Debug)]
struct Fold {
    kind: Kind,
    versions: [i64; 5],
    weight: Tensor,
    bias: Tensor,
}

/// A bias-free convolution and the normalization (batch norm unless built with
/// [`ConvBn::with_norm`]) after it.
///
/// A strided 1×1 convolution (a ResNet shortcut) runs as a subsample of its input followed by
/// a stride-1 convolution: the same products and sums, and oneDNN never runs its own strided
/// 1×1 path. That path's weight-gradient kernel writes past its workspace on AVX2 CPUs when the
/// input is channels-last with fewer channels than the ISA's block (8), corrupting the heap and
/// the gradients (oneDNN issue #6035; `pickfleet check kernels` and docs/architecture.md).
#[derive(Debug)]
pub struct ConvBn {
    conv: nn::Conv2D,
    norm: NormLayer,
    shape: ConvShape,
    last: RefCell<Option<Fold>>,
}

/// Shape of a [`ConvBn`]'s convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    pub c_in: i64,
    pub c_out: i64,
    pub kernel: i64,
    pub stride: i64,
    pub padding: i64,
    pub dilation: i64,
}

impl ConvBn {
    /// The conv's `weight` under `conv_path`, then the batch norm's `weight`, `bias`,
    /// `running_mean`, `running_var` under `bn_path`.
    pub fn new(conv_path: nn::Path, bn_path: nn::Path, shape: ConvShape) -> Self {
        Self::with_norm(conv_path, bn_path, shape, Norm::Batch)
    }

    /// Like [`Self::new`], normalized by `norm` (group norm: `weight`, `bias` under `bn_path`).
    pub fn with_norm(conv_path: nn::Path, bn_path: nn::Path, shape: ConvShape, norm: Norm) -> Self {
        let ConvShape { c_in, c_out, kernel, stride, padding, dilation } = shape;
        let config =
            nn::ConvConfig { stride, padding, dilation, bias: false, ..Default::default() };
        let conv = nn::conv2d(conv_path, c_in, c_out, kernel, config);
        let norm = NormLayer::new(bn_path, c_out, norm);
        Self { conv, norm, shape, last: RefCell::new(None) }
    }

    /// The conv's shape.
    pub fn shape(&self) -> ConvShape {
        self.shape
    }

    /// The conv's weight (`[c_out, c_in, k, k]`, the parameter the optimizer updates).
    pub fn weight(&self) -> &Tensor {
        &self.conv.ws
    }

    /// The conv of `xs` with `weight` (and `bias`): this pair's stride, padding and dilation,
    /// a strided 1×1 conv as a subsample then a stride-1 conv ([`ConvBn`]).
    fn conv(&self, xs: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Tensor {
        let ConvShape { kernel, stride: s, padding: p, dilation: d, .. } = self.shape;
        if kernel == 1 && p == 0 && s > 1 {
            let sampled = xs.slice(2, 0, None, s).slice(3, 0, None, s);
            return sampled.conv2d(weight, bias, [1, 1], [0, 0], [1, 1], 1);
        }
        xs.conv2d(weight, bias, [s, s], [p, p], [d, d], 1)
    }

    /// Conv and batch norm of `xs` (no activation).
    pub fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        let bn = match &self.norm {
            NormLayer::Batch(bn) => bn,
            NormLayer::Group(gn) => return self.group_normed(gn, xs, exec.kind()),
        };
        match exec {
            Exec::Plain { train } => self.conv(xs, &self.conv.ws, None).apply_t(bn, train),
            Exec::Folded { kind, reuse } => {
                let (weight, bias) = if reuse { self.reused_fold(kind) } else { self.fold(kind) };
                self.conv(xs, &weight, Some(&bias))
            }
        }
    }

    /// [`Self::forward`] of the channel concatenation of `parts`. Folded, the conv runs as one
    /// conv per part over its slice of the weight, summed: the same sums in another order,
    /// without the concatenation's copy, and where a part needs no gradient (the frozen CODs
    /// levels beside the trainable stream's) without its input gradient. Actor and learner both
    /// run it this way, so their log-probabilities stay equal in bf16 too.
    pub fn forward_parts(&self, parts: &[Tensor], exec: Exec) -> Tensor {
        match (exec, &self.norm) {
            _ if parts.len() == 1 => self.forward(&parts[0], exec),
            (Exec::Folded { kind, reuse }, NormLayer::Batch(_)) => {
                let (weight, bias) = if reuse { self.reused_fold(kind) } else { self.fold(kind) };
                let mut start = 0;
                let mut sum: Option<Tensor> = None;
                for part in parts {
                    let channels = part.size()[1];
                    let slice = weight.narrow(1, start, channels);
                    start += channels;
                    sum = Some(match sum {
                        None => self.conv(part, &slice, Some(&bias)),
                        Some(acc) => acc + self.conv(part, &slice, None),
                    });
                }
                sum.expect("at least two parts")
            }
            _ => self.forward(&Tensor::cat(parts, 1), exec),
        }
    }

    /// [`Self::forward_parts`] then ReLU (in place under [`Exec::Folded`], as
    /// [`Self::forward_relu`]).
    pub fn forward_parts_relu(&self, parts: &[Tensor], exec: Exec) -> Tensor {
        match exec {
            Exec::Plain { .. } => self.forward_parts(parts, exec).relu(),
            Exec::Folded { .. } => self.forward_parts(parts, exec).relu_(),
        }
    }

    /// [`Self::forward`] then ReLU (in place where the graph allows: the conv's output is not
    /// needed by its backward).
    pub fn forward_relu(&self, xs: &Tensor, exec: Exec) -> Tensor {
        match exec {
            Exec::Plain { .. } => self.forward(xs, exec).relu(),
            Exec::Folded { .. } => self.forward(xs, exec).relu_(),
        }
    }

    /// Conv then group norm, both in `kind` (the learnt scale and shift cast to it).
    fn group_normed(&self, gn: &nn::GroupNorm, xs: &Tensor, kind: Kind) -> Tensor {
        let weight = to_kind(&self.conv.ws, kind);
        let ys = self.conv(xs, &weight, None);
        group_norm(gn, &ys, kind)
    }

    /// The batch norm (folding is only ever asked of batch-normed pairs).
    fn bn(&self) -> &nn::BatchNorm {
        match &self.norm {
            NormLayer::Batch(bn) => bn,
            NormLayer::Group(_) => unreachable!("group-normed pairs are never folded"),
        }
    }

    fn affine(&self) -> (&Tensor, &Tensor) {
        let bn = self.bn();
        let weight = bn.ws.as_ref().expect("batch norms of this crate are affine");
        let bias = bn.bs.as_ref().expect("batch norms of this crate are affine");
        (weight, bias)
    }

    /// `(W·s, β − μ·s)` in `kind`, from the live parameters (in the graph when grad is on).
    fn fold(&self, kind: Kind) -> (Tensor, Tensor) {
        let (scale, bias) = batch_scale_shift(self.bn());
        let weight = &self.conv.ws * scale.view([-1, 1, 1, 1]);
        (weight.to_kind(kind), bias.to_kind(kind))
    }

    fn versions(&self) -> [i64; 5] {
        let (gamma, beta) = self.affine();
        let bn = self.bn();
        [&self.conv.ws, gamma, beta, &bn.running_mean, &bn.running_var]
            .map(Tensor::internal_version)
    }

    fn reused_fold(&self, kind: Kind) -> (Tensor, Tensor) {
        let versions = self.versions();
        let mut last = self.last.borrow_mut();
        match last.as_ref() {
            Some(f) if f.kind == kind && f.versions == versions => {}
            _ => {
                let (weight, bias) = tch::no_grad(|| self.fold(kind));
                *last = Some(Fold { kind, versions, weight, bias });
            }
        }
        let f = last.as_ref().expect("just folded");
        (f.weight.shallow_clone(), f.bias.shallow_clone())
    }
}

/// `xs` in `kind` (a no-op when it already is).
pub fn to_kind(xs: &Tensor, kind: Kind) -> Tensor {
    if xs.kind() == kind { xs.shallow_clone() } else { xs.to_kind(kind) }
}
