//! ResNet building blocks (basic blocks, layers of blocks, the stem) as small tch builder
//! functions. Parameter names follow torchvision (`conv1`, `bn1`, `layer1.0.conv1`,
//! `layer1.0.downsample.0`, …) so checkpoints keep loading and map onto PyTorch models. Every
//! forward takes an [`Exec`]: conv + batch norm as built, or folded (and optionally bf16). Every
//! builder takes the [`Norm`] its convs are followed by.

use crate::fold::{ConvBn, ConvShape, Exec, Norm};
use tch::Tensor;
use tch::nn::{self, ModuleT};

/// Channels of a ResNet stage of full width `base`, scaled by `width` (at least 1).
pub fn scaled_channels(base: i64, width: f64) -> i64 {
    ((base as f64 * width).round() as i64).max(1)
}

fn shape(
    c_in: i64,
    c_out: i64,
    kernel: i64,
    stride: i64,
    padding: i64,
    dilation: i64,
) -> ConvShape {
    ConvShape { c_in, c_out, kernel, stride, padding, dilation }
}

/// A ResNet basic block (two 3×3 convs with batch norm and a residual connection); a 1×1
/// projection (`downsample.0`/`downsample.1`) when the shape changes.
#[derive(Debug)]
pub struct BasicBlock {
    first: ConvBn,
    second: ConvBn,
    downsample: Option<ConvBn>,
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
        (first_dilation, dilation): (i64, i64),
        norm: Norm,
    ) -> Self {
        // Creation order (projection first) fixes the seeded initial weights: keep it.
        let downsample = (stride != 1 || c_in != c_out).then(|| {
            ConvBn::with_norm(
                path / "downsample" / "0",
                path / "downsample" / "1",
                shape(c_in, c_out, 1, stride, 0, 1),
                norm,
            )
        });
        Self {
            first: ConvBn::with_norm(
                path / "conv1",
                path / "bn1",
                shape(c_in, c_out, 3, stride, first_dilation, first_dilation),
                norm,
            ),
            second: ConvBn::with_norm(
                path / "conv2",
                path / "bn2",
                shape(c_out, c_out, 3, 1, dilation, dilation),
                norm,
            ),
            downsample,
        }
    }

    /// The block's output for `xs`.
    pub fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        let out = self.first.forward_relu(xs, exec);
        let out = self.second.forward(&out, exec);
        let shortcut = match &self.downsample {
            Some(projection) => projection.forward(xs, exec),
            None => xs.shallow_clone(),
        };
        match exec {
            Exec::Plain { .. } => (out + shortcut).relu(),
            // The second conv's output is not saved by any backward: add and clamp in place.
            Exec::Folded { .. } => {
                let mut out = out;
                let _ = out.g_add_(&shortcut);
                out.relu_()
            }
        }
    }
}

impl BasicBlock {
    /// The 1×1 projection of the shortcut, when the block has one.
    pub fn downsample(&self) -> Option<&ConvBn> {
        self.downsample.as_ref()
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.forward(xs, Exec::Plain { train })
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
    pub fn new(
        path: &nn::Path,
        c_in: i64,
        c_out: i64,
        blocks: usize,
        shape: LayerShape,
        norm: Norm,
    ) -> Self {
        let blocks = (0..blocks)
            .map(|i| {
                let block_path = path / i;
                if i == 0 {
                    BasicBlock::new(
                        &block_path,
                        c_in,
                        c_out,
                        shape.stride,
                        (shape.first_dilation, shape.dilation),
                        norm,
                    )
                } else {
                    BasicBlock::new(
                        &block_path,
                        c_out,
                        c_out,
                        1,
                        (shape.dilation, shape.dilation),
                        norm,
                    )
                }
            })
            .collect();
        Self { blocks }
    }

    /// The layer's output for `xs`.
    pub fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        self.blocks.iter().fold(xs.shallow_clone(), |x, block| block.forward(&x, exec))
    }
}

impl Layer {
    /// The layer's blocks, in order.
    pub fn blocks(&self) -> &[BasicBlock] {
        &self.blocks
    }
}

impl ModuleT for Layer {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.forward(xs, Exec::Plain { train })
    }
}

/// The ResNet stem: 7×7 conv with stride 2 (`conv1`), batch norm (`bn1`), ReLU. The 3×3 max
/// pool that follows it in a ResNet is applied by the caller, so the stem's output can be
/// returned as the `conv1` feature.
#[derive(Debug)]
pub struct Stem {
    conv: ConvBn,
}

impl Stem {
    /// Builds the stem under `path` for `c_in` input channels.
    pub fn new(path: &nn::Path, c_in: i64, c_out: i64, norm: Norm) -> Self {
        let shape = shape(c_in, c_out, 7, 2, 3, 1);
        Self { conv: ConvBn::with_norm(path / "conv1", path / "bn1", shape, norm) }
    }

    /// The stem's output for `xs`.
    pub fn forward(&self, xs: &Tensor, exec: Exec) -> Tensor {
        self.conv.forward_relu(xs, exec)
    }
}

impl ModuleT for Stem {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.forward(xs, Exec::Plain { train })
    }
}
