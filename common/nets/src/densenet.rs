//! The VPG baseline's network (Zeng et al., "Learning Synergies between Pushing and Grasping";
//! paper §Baselines): a DenseNet-121 fully convolutional trunk on RGB-D, upsampling convs to
//! the action map, and two fully connected layers on the pooled bottleneck for the value.
//!
//! DenseNet-121 is built here, not taken from `tch::vision::densenet` (which is fixed to three
//! input channels and ends in a classifier): the same blocks (6, 12, 24, 16 dense layers; bn
//! size 4; growth 32 and 64 initial features at width 1.0, both scaled by `width`) and
//! torchvision's parameter names under `features.` (`conv0`, `norm0`,
//! `denseblock1.denselayer1.norm1`, …, `transition1.conv`, `norm5`). Dense layers are
//! pre-activation (norm, ReLU, conv), so each norm runs on its own (`fold::NormLayer`): batch norm on
//! its running statistics, like the rest of the trainable policy, or group norm.

use crate::fold::{Exec, Norm, NormLayer, to_kind};
use crate::resnet::scaled_channels;
use tch::nn;
use tch::{Kind, Tensor};

/// Dense layers per block of DenseNet-121.
const BLOCKS: [usize; 4] = [6, 12, 24, 16];
/// Bottleneck width of a dense layer, in multiples of the growth rate.
const BN_SIZE: i64 = 4;

/// A pre-activation norm: [`NormLayer`] then ReLU.
#[derive(Debug)]
struct Norm2d(NormLayer);

impl Norm2d {
    fn new(path: nn::Path, channels: i64, norm: Norm) -> Self {
        Self(NormLayer::new(path, channels, norm))
    }

    /// Normalized `xs`, then ReLU, in `exec.kind()`.
    fn forward_relu(&self, xs: &Tensor, exec: Exec) -> Tensor {
        self.0.forward(xs, exec).relu()
    }
}

/// A bias-free conv run in `kind`.
fn conv(xs: &Tensor, conv: &nn::Conv2D, stride: i64, padding: i64, kind: Kind) -> Tensor {
    let bias = conv.bs.as_ref().map(|b| to_kind(b, kind));
    xs.conv2d(
        &to_kind(&conv.ws, kind),
        bias.as_ref(),
        [stride, stride],
        [padding, padding],
        [1, 1],
        1,
    )
}

fn conv2d(
    path: nn::Path,
    c_in: i64,
    c_out: i64,
    kernel: i64,
    stride: i64,
    bias: bool,
) -> nn::Conv2D {
    let config = nn::ConvConfig { stride, padding: kernel / 2, bias, ..Default::default() };
    nn::conv2d(path, c_in, c_out, kernel, config)
}

/// norm → ReLU → 1×1 conv → norm → ReLU → 3×3 conv; the output is appended to the input.
#[derive(Debug)]
struct DenseLayer {
    norm1: Norm2d,
    conv1: nn::Conv2D,
    norm2: Norm2d,
    conv2: nn::Conv2D,
}

impl DenseLayer {
    fn new(path: &nn::Path, c_in: i64, growth: i64, norm: Norm) -> Self {
        let inter = BN_SIZE * growth;
        Self {
            norm1: Norm2d::new(path / "norm1", c_in, norm),
            conv1: conv2d(path / "conv1", c_in, inter, 1, 1, false),
            norm2: Norm2d::new(path / "norm2", inter, norm),
            conv2: conv2d(path / "conv2", inter, growth, 3, 1, false),
        }
    }

    fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        let kind = exec.kind();
        let ys = conv(&self.norm1.forward_relu(xs, exec), &self.conv1, 1, 0, kind);
        let ys = conv(&self.norm2.forward_relu(&ys, exec), &self.conv2, 1, 1, kind);
        Tensor::cat(&[xs, &ys], 1)
    }
}

/// norm → ReLU → 1×1 conv halving the channels → 2×2 average pool.
#[derive(Debug)]
struct Transition {
    norm: Norm2d,
    conv: nn::Conv2D,
}

/// The DenseNet-121 trunk: `[N, C, H, W]` → `[N, channels, H/32, W/32]` (after `norm5` + ReLU).
#[derive(Debug)]
pub struct DenseNetTrunk {
    conv0: nn::Conv2D,
    norm0: Norm2d,
    blocks: Vec<Vec<DenseLayer>>,
    transitions: Vec<Transition>,
    norm5: Norm2d,
    channels: i64,
}

impl DenseNetTrunk {
    /// DenseNet-121 at `width` (growth 32·width, 64·width initial features) reading `c_in`
    /// channels, under `path / "features"`.
    pub fn new(path: &nn::Path, c_in: i64, width: f64, norm: Norm) -> Self {
        let features = path / "features";
        let growth = scaled_channels(32, width);
        let mut channels = scaled_channels(64, width);
        let conv0 = conv2d(&features / "conv0", c_in, channels, 7, 2, false);
        let norm0 = Norm2d::new(&features / "norm0", channels, norm);
        let (mut blocks, mut transitions) = (Vec::new(), Vec::new());
        for (i, &layers) in BLOCKS.iter().enumerate() {
            let block_path = &features / format!("denseblock{}", i + 1);
            let block = (0..layers as i64)
                .map(|l| {
                    let layer_path = &block_path / format!("denselayer{}", l + 1);
                    DenseLayer::new(&layer_path, channels + l * growth, growth, norm)
                })
                .collect();
            blocks.push(block);
            channels += layers as i64 * growth;
            if i + 1 < BLOCKS.len() {
                let t = &features / format!("transition{}", i + 1);
                transitions.push(Transition {
                    norm: Norm2d::new(&t / "norm", channels, norm),
                    conv: conv2d(&t / "conv", channels, channels / 2, 1, 1, false),
                });
                channels /= 2;
            }
        }
        let norm5 = Norm2d::new(&features / "norm5", channels, norm);
        Self { conv0, norm0, blocks, transitions, norm5, channels }
    }

    /// Channels of the trunk's output.
    pub fn channels(&self) -> i64 {
        self.channels
    }

    /// The trunk's output for `xs` (cast to `exec.kind()`), stride 32.
    pub fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        let kind = exec.kind();
        let x = conv(&to_kind(xs, kind), &self.conv0, 2, 3, kind);
        let mut x =
            self.norm0.forward_relu(&x, exec).max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        for (i, block) in self.blocks.iter().enumerate() {
            x = block.iter().fold(x, |x, layer| layer.forward(&x, exec));
            if let Some(t) = self.transitions.get(i) {
                x = conv(&t.norm.forward_relu(&x, exec), &t.conv, 1, 0, kind).avg_pool2d(
                    [2, 2],
                    [2, 2],
                    [0, 0],
                    false,
                    true,
                    None::<i64>,
                );
            }
        }
        self.norm5.forward_relu(&x, exec)
    }
}

/// The VPG policy: trunk, a 3×3 conv + norm + ReLU and a 1×1 conv to one logit per cell,
/// bilinear to the action map; the value from two fully connected layers on the pooled trunk.
#[derive(Debug)]
pub struct VpgNet {
    trunk: DenseNetTrunk,
    head_conv: nn::Conv2D,
    head_norm: Norm2d,
    logits: nn::Conv2D,
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl VpgNet {
    /// Under `path`: `densenet.features.*`, `head.conv`, `head.norm`, `logits`, `value.fc1`,
    /// `value.fc2`. `hidden` sizes the head conv and the value MLP.
    pub fn new(path: &nn::Path, c_in: i64, width: f64, hidden: i64, norm: Norm) -> Self {
        let trunk = DenseNetTrunk::new(&(path / "densenet"), c_in, width, norm);
        let c = trunk.channels();
        let head = path / "head";
        Self {
            head_conv: conv2d(&head / "conv", c, hidden, 3, 1, false),
            head_norm: Norm2d::new(&head / "norm", hidden, norm),
            logits: conv2d(path / "logits", hidden, 1, 1, 1, true),
            fc1: nn::linear(path / "value" / "fc1", c, hidden, Default::default()),
            fc2: nn::linear(path / "value" / "fc2", hidden, 1, Default::default()),
            trunk,
        }
    }

    /// `([N, h·w] logits, [N] values)` for `xs` (normalized RGB-D), action map `(h, w)`.
    pub fn forward(&self, xs: &Tensor, action: (i64, i64), exec: Exec) -> (Tensor, Tensor) {
        let kind = exec.kind();
        let bottleneck = self.trunk.forward(xs, exec);
        let x = conv(&bottleneck, &self.head_conv, 1, 1, kind);
        let x = self.head_norm.forward_relu(&x, exec);
        let logits = conv(&x, &self.logits, 1, 0, kind)
            .upsample_bilinear2d([action.0, action.1], false, None, None)
            .flatten(1, -1);
        let pooled = bottleneck.adaptive_avg_pool2d([1, 1]).flatten(1, -1);
        let value = to_kind(&pooled, Kind::Float).apply(&self.fc1).relu().apply(&self.fc2);
        (to_kind(&logits, Kind::Float), value.squeeze_dim(1))
    }
}
