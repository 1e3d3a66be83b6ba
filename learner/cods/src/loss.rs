//! The pixelwise contrastive loss: match loss = mean squared descriptor distance
//! over the matches; for each non-match kind, Σ max(0, M − d)² divided by the number of non-zero
//! terms (the hard negatives; 0 when there are none). The total is the match loss plus the three
//! non-match losses.

use super::correspond::PairSamples;
use tch::{Device, Kind, Tensor};

/// Keeps the gradient of the distance finite at d = 0.
const DISTANCE_EPS: f64 = 1e-12;

/// The loss and its parts for one image pair.
#[derive(Debug)]
pub struct LossParts {
    /// Scalar to minimize.
    pub total: Tensor,
    /// Mean squared distance over the matches.
    pub matched: f64,
    /// Non-match losses: object–object, object–background, background–background.
    pub non_matched: [f64; 3],
    /// Hard negatives (d < M) per non-match kind.
    pub hard_negatives: [i64; 3],
}

fn index_tensor(pixels: impl Iterator<Item = usize>, device: Device) -> Tensor {
    let v: Vec<i64> = pixels.map(|p| p as i64).collect();
    Tensor::from_slice(&v).to_device(device)
}

/// Descriptors `[N, D]` of the A and B pixels of `pairs`, from `[D, H·W]` descriptor maps.
fn gather(desc_a: &Tensor, desc_b: &Tensor, pairs: &[(usize, usize)]) -> (Tensor, Tensor) {
    let device = desc_a.device();
    let ia = index_tensor(pairs.iter().map(|p| p.0), device);
    let ib = index_tensor(pairs.iter().map(|p| p.1), device);
    (desc_a.index_select(1, &ia).transpose(0, 1), desc_b.index_select(1, &ib).transpose(0, 1))
}

/// Σ max(0, M − d)² / #(non-zero terms), and that count.
fn hinge(desc_a: &Tensor, desc_b: &Tensor, pairs: &[(usize, usize)], margin: f64) -> (Tensor, i64) {
    if pairs.is_empty() {
        return (Tensor::zeros([], (Kind::Float, desc_a.device())), 0);
    }
    let (a, b) = gather(desc_a, desc_b, pairs);
    let d = ((a - b).square().sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
        + DISTANCE_EPS)
        .sqrt();
    let terms = (-d + margin).clamp_min(0.0);
    let hard = terms.gt(0.0).sum(Kind::Int64).int64_value(&[]);
    let loss = terms.square().sum(Kind::Float) / (hard.max(1) as f64);
    (loss, hard)
}

/// The loss of one pair from `[D, H, W]` (or `[D, H·W]`) descriptor maps of views A and B.
pub fn contrastive_loss(
    desc_a: &Tensor,
    desc_b: &Tensor,
    samples: &PairSamples,
    margin: f64,
) -> LossParts {
    let dim = desc_a.size()[0];
    let (desc_a, desc_b) = (desc_a.reshape([dim, -1]), desc_b.reshape([dim, -1]));
    let matched = if samples.matches.is_empty() {
        Tensor::zeros([], (Kind::Float, desc_a.device()))
    } else {
        let (a, b) = gather(&desc_a, &desc_b, &samples.matches);
        (a - b).square().sum_dim_intlist([1i64].as_slice(), false, Kind::Float).mean(Kind::Float)
    };
    let kinds =
        [&samples.object_object, &samples.object_background, &samples.background_background];
    let parts = kinds.map(|pairs| hinge(&desc_a, &desc_b, pairs, margin));
    let total = &matched + &parts[0].0 + &parts[1].0 + &parts[2].0;
    LossParts {
        matched: matched.double_value(&[]),
        non_matched: std::array::from_fn(|k| parts[k].0.double_value(&[])),
        hard_negatives: std::array::from_fn(|k| parts[k].1),
        total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// D = 2 descriptors of 4 pixels, given per pixel, as a `[2, 4]` map.
    fn map(pixels: [[f32; 2]; 4]) -> Tensor {
        let flat: Vec<f32> = pixels.iter().flatten().copied().collect();
        Tensor::from_slice(&flat).reshape([4, 2]).transpose(0, 1).contiguous()
    }

    #[test]
    fn hand_made_descriptors_give_the_known_losses() {
        let a = map([[0.0, 0.0], [1.0, 0.0], [0.0, 0.3], [5.0, 5.0]]);
        let b = map([[0.0, 0.4], [1.0, 0.0], [0.0, 0.0], [0.3, 0.4]]);
        let samples = PairSamples {
            // distances² 0.16 and 0 → mean 0.08
            matches: vec![(0, 0), (1, 1)],
            // d = 0.4 → (0.5 − 0.4)² = 0.01; d = |(0,0)−(1,0)| = 1 → 0 (not hard). Loss 0.01 / 1.
            object_object: vec![(0, 0), (1, 0)],
            // d = 0.3 → 0.04; d = 0.5 → exactly 0, not hard; d = |(0,.3)−(.3,.4)| = √0.1 →
            // (0.5 − 0.31623)² = 0.033795. Loss (0.04 + 0.033795) / 2.
            object_background: vec![(2, 2), (0, 3), (2, 3)],
            // nothing within the margin: 0.
            background_background: vec![(3, 1)],
        };
        let parts = contrastive_loss(&a, &b, &samples, 0.5);
        assert!((parts.matched - 0.08).abs() < 1e-6, "{}", parts.matched);
        assert!((parts.non_matched[0] - 0.01).abs() < 1e-6, "{:?}", parts.non_matched);
        let expected = (0.04 + (0.5 - 0.1f64.sqrt()).powi(2)) / 2.0;
        assert!((parts.non_matched[1] - expected).abs() < 1e-6, "{:?}", parts.non_matched);
        assert_eq!(parts.non_matched[2], 0.0);
        assert_eq!(parts.hard_negatives, [1, 2, 0]);
        let total = parts.total.double_value(&[]);
        assert!((total - (0.08 + 0.01 + expected)).abs() < 1e-6);
    }

    #[test]
    fn identical_non_matches_cost_the_margin_squared_and_have_finite_gradients() {
        let a = map([[0.2, 0.2]; 4]).set_requires_grad(true);
        let b = map([[0.2, 0.2]; 4]);
        let samples = PairSamples { object_object: vec![(0, 1), (2, 3)], ..Default::default() };
        let parts = contrastive_loss(&a, &b, &samples, 0.5);
        // (M − ε)² with ε = √1e-12 = 1e-6.
        assert!((parts.non_matched[0] - 0.25).abs() < 2e-6, "{:?}", parts.non_matched);
        assert_eq!(parts.matched, 0.0);
        parts.total.backward();
        let grad = Vec::<f32>::try_from(a.grad().reshape([-1])).unwrap();
        assert!(grad.iter().all(|g| g.is_finite()), "{grad:?}");
    }

    #[test]
    fn the_loss_accepts_image_shaped_maps() {
        let a = Tensor::zeros([3, 2, 2], (Kind::Float, Device::Cpu));
        let b = Tensor::ones([3, 2, 2], (Kind::Float, Device::Cpu));
        let samples = PairSamples { matches: vec![(0, 3), (1, 2)], ..Default::default() };
        let parts = contrastive_loss(&a, &b, &samples, 0.5);
        assert!((parts.matched - 3.0).abs() < 1e-6);
    }
}
