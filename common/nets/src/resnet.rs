//! ResNet building blocks (basic blocks, layers of blocks, the stem) as small tch builder
//! functions. Parameter names follow torchvision (`conv1`, `bn1`, `layer1.0.conv1`,
//! `layer1.0.downsample.0`, …) so checkpoints keep loading and map onto PyTorch models.

use tch::Tensor;
use tch::nn::{self, ModuleT};

/// Channels of a ResNet stage of full width `base`, scaled by `width` (at least 1).
pub fn scaled_channels(base: i64, width: f64) -> i64 {
    ((base as f64 * width).round() as i64).max(1)
}

fn conv3x3(path: nn::Path, c_in: i64, c_out: i64, stride: i64, dilation: i64) -> nn::Conv2D {
    let config =
        nn::ConvConfig { stride, padding: dilation, dilation, bias: false, ..Default::default() };
    nn::conv2d(path, c_in, c_out, 3, config)
}

fn conv1x1(path: nn::Path, c_in: i64, c_out: i64, stride: i64) -> nn::Conv2D {
    let config = nn::ConvConfig { stride, bias: false, ..Default::default() };
    nn::conv2d(path, c_in, c_out, 1, config)
}

/// A ResNet basic block (two 3×3 convs with batch norm and a residual connection); a 1×1
/// projection (`downsample.0`/`downsample.1`) when the shape changes.
#[derive(Debug)]
pub struct BasicBlock {
    conv1: nn::Conv2D,
    bn1: nn::BatchNorm,
    conv2: nn::Conv2D,
    bn2: nn::BatchNorm,
    downsample: Option<(nn::Conv2D, nn::BatchNorm)>,
}

impl BasicBlock {
    /// Builds the block under `path`. `dilation` applies to both 3×3 convs; `first_dilation` to
    /// the first one only (torchvision's `replace_stride_with_dilation` keeps the previous
    /// dilation in a layer's first block).
    pub fn new(
        path: &nn::Path,
        c_in: i64,
        c_out: i64,
        stride: i64,
        first_dilation: i64,
        dilation: i64,
    ) -> Self {
        let downsample = (stride != 1 || c_in != c_out).then(|| {
            (
                conv1x1(path / "downsample" / "0", c_in, c_out, stride),
                nn::batch_norm2d(path / "downsample" / "1", c_out, Default::default()),
            )
        });
        Self {
            conv1: conv3x3(path / "conv1", c_in, c_out, stride, first_dilation),
            bn1: nn::batch_norm2d(path / "bn1", c_out, Default::default()),
            conv2: conv3x3(path / "conv2", c_out, c_out, 1, dilation),
            bn2: nn::batch_norm2d(path / "bn2", c_out, Default::default()),
            downsample,
        }
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let out = xs.apply(&self.conv1).apply_t(&self.bn1, train).relu();
        let out = out.apply(&self.conv2).apply_t(&self.bn2, train);
        let shortcut = match &self.downsample {
            Some((conv, bn)) => xs.apply(conv).apply_t(bn, train),
            None => xs.shallow_clone(),
        };
        (out + shortcut).relu()
    }
}

/// A ResNet layer: `blocks` basic blocks; the first may stride or change the channel count.
#[derive(Debug)]
pub struct Layer {
    blocks: Vec<BasicBlock>,
}

/// How a layer reduces resolution: by stride, or (dilated ResNets) by not striding and dilating
/// its convolutions instead.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerShape {
    /// Stride of the first block.
    pub stride: i64,
    /// Dilation of the layer's first 3×3 conv.
    pub first_dilation: i64,
    /// Dilation of every other 3×3 conv of the layer.
    pub dilation: i64,
}

impl Layer {
    /// Builds `blocks` basic blocks under `path` (`path.0`, `path.1`, …).
    pub fn new(path: &nn::Path, c_in: i64, c_out: i64, blocks: usize, shape: LayerShape) -> Self {
        let blocks = (0..blocks)
            .map(|i| {
                let block_path = path / i;
                if i == 0 {
                    BasicBlock::new(
                        &block_path,
                        c_in,
                        c_out,
                        shape.stride,
                        shape.first_dilation,
                        shape.dilation,
                    )
                } else {
                    BasicBlock::new(&block_path, c_out, c_out, 1, shape.dilation, shape.dilation)
                }
            })
            .collect();
        Self { blocks }
    }
}

impl ModuleT for Layer {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.blocks.iter().fold(xs.shallow_clone(), |x, block| x.apply_t(block, train))
    }
}

/// The ResNet stem: 7×7 conv with stride 2 (`conv1`), batch norm (`bn1`), ReLU. The 3×3 max
/// pool that follows it in a ResNet is applied by the caller, so the stem's output can be
/// returned as the `conv1` feature.
#[derive(Debug)]
pub struct Stem {
    conv1: nn::Conv2D,
    bn1: nn::BatchNorm,
}

impl Stem {
    /// Builds the stem under `path` for `c_in` input channels.
    pub fn new(path: &nn::Path, c_in: i64, c_out: i64) -> Self {
        let config = nn::ConvConfig { stride: 2, padding: 3, bias: false, ..Default::default() };
        Self {
            conv1: nn::conv2d(path / "conv1", c_in, c_out, 7, config),
            bn1: nn::batch_norm2d(path / "bn1", c_out, Default::default()),
        }
    }
}

impl ModuleT for Stem {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        xs.apply(&self.conv1).apply_t(&self.bn1, train).relu()
    }
}
