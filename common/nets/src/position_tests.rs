//! Tests of the position branch: its parameter names, that it starts at zero (a warm start from
//! a network without it gives the same logits), that its folded forward is the plain one, that
//! it receives a gradient, and that the spec's hash tells the two networks apart.

use super::policy::{POSITION_BRANCH_PREFIX, PolicyNet, PolicySpec};
use super::policy_io::{PickObs, PolicyInput};
use super::policy_tests::{CODS, spec, write_cods};
use super::weights;
use pickfleet_config::PolicyVariant;
use tch::{Device, Tensor};

fn frame(seed: u32) -> (Vec<u8>, Vec<f32>, Vec<bool>) {
    let rgb = (0..32 * 32 * 3).map(|i| ((i as u32 * 5 + seed * 11) % 256) as u8).collect();
    let depth = (0..32 * 32).map(|i| 0.4 + ((i as u32 * 3 + seed) % 19) as f32 * 1e-3).collect();
    (rgb, depth, vec![true; 256])
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

#[test]
fn the_position_branch_starts_at_zero_warm_starts_and_learns() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let plain_spec = spec(PolicyVariant::CodsDepth, (16, 16));
    let with_spec = PolicySpec { position_branch: true, ..plain_spec };
    assert_ne!(plain_spec.sha256(), with_spec.sha256());
    let old = PolicyNet::new(plain_spec, &cods, Device::Cpu, 5).unwrap();
    let file = dir.path().join("old.safetensors");
    old.save_trainable(&file).unwrap();
    let mut net = PolicyNet::new(with_spec, &cods, Device::Cpu, 9).unwrap();
    let mut kept = net.warm_start(&file, &weights::read(&file).unwrap()).unwrap();
    kept.sort();
    assert_eq!(
        kept,
        [
            "position.coords.bias",
            "position.coords.weight",
            "position.features.weight",
            "position.out.bias",
            "position.out.weight"
        ]
    );
    let frames = [frame(0), frame(1)];
    let obs: Vec<PickObs<'_>> = frames
        .iter()
        .map(|(rgb, depth, valid)| PickObs { width: 32, height: 32, rgb, depth, valid })
        .collect();
    let input = PolicyInput::from_obs(&obs, Device::Cpu);
    // At zero the branch adds nothing: the warm-started network acts as the old one.
    let (before, after) = (old.forward(&input).logits, net.forward(&input).logits);
    assert!(max_diff(&before, &after) < 1e-6, "{}", max_diff(&before, &after));
    // It receives a gradient at zero (its output conv sees the hidden units)...
    let out = net.forward_with(&input, net.cods_levels(&input).as_ref());
    out.logits.select(1, 17).sum(tch::Kind::Float).backward();
    let vars = net.trainable().variables();
    let grad = vars["position.out.weight"].grad();
    assert!(grad.defined() && grad.abs().sum(tch::Kind::Float).double_value(&[]) > 0.0);
    // ...and once it is not zero, the folded forward is still the plain one, and the term
    // differs from cell to cell.
    tch::no_grad(|| {
        let mut w = vars["position.out.weight"].shallow_clone();
        w.copy_(&Tensor::ones_like(&w));
    });
    let (folded, plain) = (net.forward(&input).logits, net.forward_reference(&input).logits);
    let scale = plain.abs().max().double_value(&[]);
    assert!(max_diff(&folded, &plain) <= 1e-5 * scale.max(1.0), "{}", max_diff(&folded, &plain));
    assert!(max_diff(&folded, &before) > 1e-3, "the branch moved nothing");
    for name in vars.keys().filter(|n| n.starts_with(POSITION_BRANCH_PREFIX)) {
        assert!(kept.contains(name), "{name}");
    }
}
