//! The CODs descriptor network: ResNet34-8s — a ResNet34 whose layer3 and layer4
//! keep stride 1 with dilation 2 and 4 (output stride 8), a 1×1 conv (`descriptor`) to D
//! descriptor channels and bilinear upsampling back to the input size. Its forward pass also
//! returns the conv1 and layer1–4 features; the picking policy reuses only those
//! ([`CodsNet::levels`], without the descriptor head).

use super::fold::{ConvBn, Exec, Norm, to_kind};
use super::resnet::{Layer, LayerShape, Stem, scaled_channels};
use super::seed::seeded;
pub use pickfleet_config::{CodsNetSpec, InputMode};
use tch::Tensor;
use tch::nn::{self, ModuleT};

/// Block counts of ResNet34's four layers.
const RESNET34_BLOCKS: [usize; 4] = [3, 4, 6, 3];

/// The outputs of one forward pass.
#[derive(Debug)]
pub struct CodsFeatures {
    /// `[N, D, H, W]` descriptors at the input resolution.
    pub descriptors: Tensor,
    /// Stem output (after conv1, bn1, ReLU), stride 2.
    pub conv1: Tensor,
    /// layer1 output, stride 4.
    pub layer1: Tensor,
    /// layer2 output, stride 8.
    pub layer2: Tensor,
    /// layer3 output (dilation 2), stride 8.
    pub layer3: Tensor,
    /// layer4 output (dilation 4), stride 8.
    pub layer4: Tensor,
}

/// ResNet34-8s with a descriptor head.
#[derive(Debug)]
pub struct CodsNet {
    spec: CodsNetSpec,
    stem: Stem,
    layers: [Layer; 4],
    descriptor: nn::Conv2D,
    channels: [i64; 5],
}

impl CodsNet {
    /// A network of `spec` in a new CPU var store, its weights drawn from `seed` ([`seeded`]:
    /// the same seed gives the same weights, whatever other threads draw).
    pub fn seeded(spec: CodsNetSpec, seed: u64) -> (nn::VarStore, Self) {
        seeded(seed, || {
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let net = Self::new(&vs.root(), spec);
            (vs, net)
        })
    }

    /// Builds the network's parameters under `path` (`conv1`, `bn1`, `layer1.0.conv1`, …,
    /// `descriptor`), with batch norm.
    pub fn new(path: &nn::Path, spec: CodsNetSpec) -> Self {
        Self::with_norm(path, spec, Norm::Batch)
    }

    /// Like [`Self::new`], every conv followed by `norm` (the policy's trainable depth stream).
    pub fn with_norm(path: &nn::Path, spec: CodsNetSpec, norm: Norm) -> Self {
        Self::with_input_channels(path, spec, spec.input.channels(), norm)
    }

    /// Like [`Self::with_norm`], reading `in_channels` channels instead of `spec.input`'s (a
    /// stream over another network's output: the Direct CODs baseline).
    pub fn with_input_channels(
        path: &nn::Path,
        spec: CodsNetSpec,
        in_channels: i64,
        norm: Norm,
    ) -> Self {
        let stem_channels = scaled_channels(64, spec.width);
        let stage = [64, 128, 256, 512].map(|c| scaled_channels(c, spec.width));
        let shapes = [
            LayerShape { stride: 1, first_dilation: 1, dilation: 1 },
            LayerShape { stride: 2, first_dilation: 1, dilation: 1 },
            LayerShape { stride: 1, first_dilation: 1, dilation: 2 },
            LayerShape { stride: 1, first_dilation: 2, dilation: 4 },
        ];
        let inputs = [stem_channels, stage[0], stage[1], stage[2]];
        let layers = std::array::from_fn(|i| {
            Layer::new(
                &(path / format!("layer{}", i + 1)),
                inputs[i],
                stage[i],
                RESNET34_BLOCKS[i],
                shapes[i],
                norm,
            )
        });
        let head = nn::ConvConfig { bias: true, ..Default::default() };
        Self {
            spec,
            stem: Stem::new(path, in_channels, stem_channels, norm),
            layers,
            descriptor: nn::conv2d(path / "descriptor", stage[3], spec.descriptor_dim, 1, head),
            channels: [stem_channels, stage[0], stage[1], stage[2], stage[3]],
        }
    }

    /// The shape this network was built with.
    pub fn spec(&self) -> CodsNetSpec {
        self.spec
    }

    /// Channels of the conv1, layer1, layer2, layer3 and layer4 features.
    pub fn feature_channels(&self) -> [i64; 5] {
        self.channels
    }

    /// Runs the network on `[N, C, H, W]` input; `train` selects batch statistics in batch norm.
    pub fn forward_features(&self, xs: &Tensor, train: bool) -> CodsFeatures {
        let size = xs.size();
        let (height, width) = (size[2], size[3]);
        let [conv1, layer1, layer2, layer3, layer4] = self.levels(xs, Exec::Plain { train });
        let descriptors =
            layer4.apply(&self.descriptor).upsample_bilinear2d([height, width], false, None, None);
        CodsFeatures { descriptors, conv1, layer1, layer2, layer3, layer4 }
    }

    /// The conv1 and layer1–4 features of `[N, C, H, W]` input, without the descriptor head,
    /// in `exec.kind()` (the input is cast to it).
    pub fn levels(&self, xs: &Tensor, exec: Exec) -> [Tensor; 5] {
        let conv1 = self.stem.forward(&to_kind(xs, exec.kind()), exec);
        let pooled = conv1.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        let layer1 = self.layers[0].forward(&pooled, exec);
        let layer2 = self.layers[1].forward(&layer1, exec);
        let layer3 = self.layers[2].forward(&layer2, exec);
        let layer4 = self.layers[3].forward(&layer3, exec);
        [conv1, layer1, layer2, layer3, layer4]
    }
}

/// A 1×1 projection of a network (a ResNet shortcut) and the input it sees.
#[derive(Debug)]
pub struct Projection<'a> {
    /// Its parameters' path below the network's (`layer2.0.downsample`).
    pub name: String,
    pub conv: &'a ConvBn,
    /// `[C, H, W]` of its input for a network input of the given size.
    pub input: [i64; 3],
}

impl CodsNet {
    /// Every 1×1 projection of the network and its input's shape for an `height` × `width`
    /// network input (what `pickfleet check kernels` runs in both memory layouts).
    pub fn projections(&self, height: i64, width: i64) -> Vec<Projection<'_>> {
        // A 3×3 conv padded by its dilation, the 7×7 stem (padding 3) and the 3×3 max pool
        // (padding 1) all map a side `s` to `(s - 1) / stride + 1`.
        let down = |side: i64, stride: i64| (side - 1) / stride + 1;
        let (mut h, mut w) = (down(down(height, 2), 2), down(down(width, 2), 2));
        let mut out = Vec::new();
        for (i, layer) in self.layers.iter().enumerate() {
            for (j, block) in layer.blocks().iter().enumerate() {
                if let Some(conv) = block.downsample() {
                    let shape = conv.shape();
                    out.push(Projection {
                        name: format!("layer{}.{j}.downsample", i + 1),
                        conv,
                        input: [shape.c_in, h, w],
                    });
                    (h, w) = (down(h, shape.stride), down(w, shape.stride));
                }
            }
        }
        out
    }

    /// The descriptors of `[N, C, H, W]` input (`[N, D, H, W]`, bilinear to the input size),
    /// in `exec.kind()`.
    pub fn descriptors(&self, xs: &Tensor, exec: Exec) -> Tensor {
        let size = xs.size();
        let [.., layer4] = self.levels(xs, exec);
        let kind = exec.kind();
        let bias = self.descriptor.bs.as_ref().map(|b| to_kind(b, kind));
        let weight = to_kind(&self.descriptor.ws, kind);
        layer4.conv2d(&weight, bias.as_ref(), [1, 1], [0, 0], [1, 1], 1).upsample_bilinear2d(
            [size[2], size[3]],
            false,
            None,
            None,
        )
    }
}

impl ModuleT for CodsNet {
    /// Descriptors only, `[N, D, H, W]`.
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.forward_features(xs, train).descriptors
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn spec(input: InputMode, width: f64) -> CodsNetSpec {
        CodsNetSpec { input, width, descriptor_dim: 8 }
    }

    #[test]
    fn projections_name_the_shortcuts_and_the_shape_of_their_input() {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = CodsNet::new(&vs.root(), spec(InputMode::Rgbd, 0.25));
        let xs = Tensor::zeros([1, 4, 30, 33], (Kind::Float, Device::Cpu));
        let features = net.forward_features(&xs, false);
        let projections = net.projections(30, 33);
        let names: Vec<&str> = projections.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["layer2.0.downsample", "layer3.0.downsample", "layer4.0.downsample"]);
        // Each projection reads the previous layer's output.
        let inputs = [&features.layer1, &features.layer2, &features.layer3];
        for (p, x) in projections.iter().zip(inputs) {
            let size = x.size();
            assert_eq!(p.input, [size[1], size[2], size[3]], "{}", p.name);
            assert_eq!(
                vs.variables()[&format!("{}.0.weight", p.name)].size(),
                p.conv.weight().size()
            );
        }
        assert_eq!(projections[0].conv.shape().stride, 2);
    }

    #[test]
    fn forward_shapes_follow_output_stride_8() {
        let (_vs, net) = CodsNet::seeded(spec(InputMode::Rgbd, 0.125), 1);
        let xs = seeded(1, || Tensor::randn([2, 4, 64, 48], (Kind::Float, Device::Cpu)));
        let f = net.forward_features(&xs, false);
        assert_eq!(f.descriptors.size(), vec![2, 8, 64, 48]);
        assert_eq!(f.conv1.size(), vec![2, 8, 32, 24]);
        assert_eq!(f.layer1.size(), vec![2, 8, 16, 12]);
        assert_eq!(f.layer2.size(), vec![2, 16, 8, 6]);
        assert_eq!(f.layer3.size(), vec![2, 32, 8, 6]);
        assert_eq!(f.layer4.size(), vec![2, 64, 8, 6]);
        assert_eq!(net.feature_channels(), [8, 8, 16, 32, 64]);
    }

    #[test]
    fn parameter_names_follow_torchvision() {
        let (vs, _net) = CodsNet::seeded(spec(InputMode::Depth, 1.0), 1);
        let vars = vs.variables();
        for name in [
            "conv1.weight",
            "bn1.running_mean",
            "layer1.0.conv1.weight",
            "layer2.0.downsample.0.weight",
            "layer3.5.bn2.bias",
            "layer4.2.conv2.weight",
            "descriptor.weight",
            "descriptor.bias",
        ] {
            assert!(vars.contains_key(name), "missing {name}");
        }
        assert_eq!(vars["conv1.weight"].size(), vec![64, 1, 7, 7]);
        assert_eq!(vars["layer4.2.conv2.weight"].size(), vec![512, 512, 3, 3]);
        // layer1 keeps 64 channels and stride 1: no projection.
        assert!(!vars.contains_key("layer1.0.downsample.0.weight"));
        // ResNet34 without its fc head (21,284,672), with a 1-channel conv1, plus the head.
        let trainable: i64 = vs.trainable_variables().iter().map(|t| t.numel() as i64).sum();
        assert_eq!(trainable, 21_284_672 - 64 * 2 * 49 + 512 * 8 + 8);
    }
}
