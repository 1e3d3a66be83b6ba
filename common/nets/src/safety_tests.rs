//! Tests of the safety head: its shapes and parameter names, that a network without it is the
//! network it always was (weights, hash), the warm start from a checkpoint without it, and the
//! acting rule.

use super::policy::{PolicyNet, PolicySpec, SAFETY_HEAD_PREFIX};
use super::policy_io::{PickObs, PolicyInput, safety_mask};
use super::policy_tests::{CODS, spec, write_cods};
use super::weights;
use pickfleet_config::PolicyVariant;
use std::collections::HashMap;
use std::path::Path;
use tch::{Device, Tensor};

fn with_head(variant: PolicyVariant) -> PolicySpec {
    PolicySpec { safety_head: true, ..spec(variant, (16, 16)) }
}

fn net(spec: PolicySpec, cods: &Path) -> PolicyNet {
    PolicyNet::new(spec, cods, Device::Cpu, 1).unwrap()
}

struct Frame {
    rgb: Vec<u8>,
    depth: Vec<f32>,
    valid: Vec<bool>,
}

fn frame(seed: u32) -> Frame {
    let rgb = (0..32 * 32 * 3).map(|i| ((i as u32 * 7 + seed * 13) % 256) as u8).collect();
    let depth = (0..32 * 32).map(|i| 0.4 + ((i as u32 + seed) % 17) as f32 * 1e-3).collect();
    let valid = (0..256).map(|i| i % 4 != 1).collect();
    Frame { rgb, depth, valid }
}

fn obs(f: &Frame) -> PickObs<'_> {
    PickObs { width: 32, height: 32, rgb: &f.rgb, depth: &f.depth, valid: &f.valid }
}

fn trainable(net: &PolicyNet) -> HashMap<String, Tensor> {
    weights::named_variables(net.trainable()).into_iter().collect()
}

#[test]
fn the_head_gives_one_logit_per_cell_under_stable_names() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let frames = [frame(0), frame(1)];
    let input = PolicyInput::from_obs(&[obs(&frames[0]), obs(&frames[1])], Device::Cpu);
    for variant in PolicyVariant::ALL.into_iter().filter(|v| *v != PolicyVariant::Vpg) {
        let head = net(with_head(variant), &cods);
        let out = head.forward(&input);
        let unsafe_logits = out.unsafe_logits.expect("the head's logits");
        assert_eq!(unsafe_logits.size(), vec![2, 256], "{variant:?}");
        assert!(bool::try_from(unsafe_logits.isfinite().all()).unwrap());
        let mut names: Vec<(String, Vec<i64>)> = trainable(&head)
            .into_iter()
            .filter(|(n, _)| n.starts_with(SAFETY_HEAD_PREFIX))
            .map(|(n, t)| (n, t.size()))
            .collect();
        names.sort();
        let c = 4; // level 0 at decoder width 0.0625: 64 / 16
        let want = [
            ("safety.0.bias", vec![c]),
            ("safety.0.weight", vec![c, c, 1, 1]),
            ("safety.1.bias", vec![1]),
            ("safety.1.weight", vec![1, c, 1, 1]),
        ];
        let want: Vec<(String, Vec<i64>)> =
            want.into_iter().map(|(n, s)| (n.to_string(), s)).collect();
        assert_eq!(names, want, "{variant:?}");
        let plain = net(spec(variant, (16, 16)), &cods);
        assert!(plain.forward(&input).unsafe_logits.is_none());
        // The rest of the network draws the same weights with or without the head.
        let (with, without) = (trainable(&head), trainable(&plain));
        assert_eq!(with.len(), without.len() + 4);
        for (name, t) in &without {
            assert!(t.equal(&with[name]), "{variant:?}: `{name}` differs with the head");
        }
    }
    // The head's hash differs; without it the hash is the one before the head existed.
    assert_ne!(
        with_head(PolicyVariant::CodsDepth).sha256(),
        spec(PolicyVariant::CodsDepth, (16, 16)).sha256()
    );
    let threshold =
        PolicySpec { safety_threshold: 0.9, ..spec(PolicyVariant::CodsDepth, (16, 16)) };
    assert_eq!(threshold.sha256(), spec(PolicyVariant::CodsDepth, (16, 16)).sha256());
}

#[test]
fn a_checkpoint_without_the_head_warm_starts_a_network_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let old =
        PolicyNet::new(spec(PolicyVariant::CodsDepth, (16, 16)), &cods, Device::Cpu, 5).unwrap();
    let file = dir.path().join("old.safetensors");
    old.save_trainable(&file).unwrap();
    // The old network's file loads as it always did into a network without the head...
    let mut plain = net(spec(PolicyVariant::CodsDepth, (16, 16)), &cods);
    plain.load_trainable(&file).unwrap();
    // ...and not whole into one with it (the head's tensors are missing)...
    let mut head = net(with_head(PolicyVariant::CodsDepth), &cods);
    let error = head.load_trainable(&file).unwrap_err().to_string();
    assert!(error.contains("safety."), "{error}");
    // ...but warm-starts it: everything but the head copied, the head as initialized.
    let fresh = trainable(&head);
    let source = weights::read(&file).unwrap();
    let mut kept = head.warm_start(&file, &source).unwrap();
    kept.sort();
    assert_eq!(kept, ["safety.0.bias", "safety.0.weight", "safety.1.bias", "safety.1.weight"]);
    for (name, t) in trainable(&head) {
        let want =
            if name.starts_with(SAFETY_HEAD_PREFIX) { &fresh[&name] } else { &source[&name] };
        assert!(t.equal(want), "`{name}`");
    }
    // A network of another shape is refused, naming the tensor.
    let mut wider =
        net(PolicySpec { depth_width: 0.125, ..with_head(PolicyVariant::CodsDepth) }, &cods);
    let error = wider.warm_start(&file, &source).unwrap_err().to_string();
    assert!(error.contains("depth.") && error.contains("old.safetensors"), "{error}");
    // So is a source that lacks a tensor other than the head's.
    let partial: HashMap<String, Tensor> = source
        .iter()
        .filter(|(n, _)| *n != "value.fc2.bias")
        .map(|(n, t)| (n.clone(), t.shallow_clone()))
        .collect();
    let error = head.warm_start(&file, &partial).unwrap_err().to_string();
    assert!(error.contains("value.fc2.bias"), "{error}");
}

#[test]
fn the_acting_rule_leaves_out_cells_predicted_unsafe_unless_none_would_remain() {
    let valid = [true, true, false, true];
    let p = [0.2f32, 0.5, 0.1, 0.9];
    assert_eq!(safety_mask(&valid, &p, 0.5), [true, false, false, false]);
    assert_eq!(safety_mask(&valid, &p, 0.95), [true, true, false, true]);
    // Every valid cell predicted unsafe: the whole valid mask.
    assert_eq!(safety_mask(&valid, &[0.6, 0.7, 0.0, 0.8], 0.5), valid);
}

#[test]
fn acting_draws_from_the_cells_the_head_predicts_safe_and_says_which() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let f = frame(3);
    let input = PolicyInput::from_obs(&[obs(&f)], Device::Cpu);
    let probe = net(with_head(PolicyVariant::CodsDepth), &cods);
    let p =
        Vec::<f32>::try_from(probe.forward(&input).unsafe_logits.unwrap().sigmoid().flatten(0, -1))
            .unwrap();
    // A threshold that leaves out about half the valid cells.
    let mut valid_p: Vec<f32> =
        p.iter().zip(&f.valid).filter(|(_, v)| **v).map(|(p, _)| *p).collect();
    valid_p.sort_by(f32::total_cmp);
    let k = valid_p.len() / 2;
    let threshold = f64::from(valid_p[k - 1] + valid_p[k]) / 2.0;
    let head = net(
        PolicySpec { safety_threshold: threshold, ..with_head(PolicyVariant::CodsDepth) },
        &cods,
    );
    let want = safety_mask(&f.valid, &p, threshold);
    assert!(want != f.valid && want.iter().any(|&k| k));
    for greedy in [false, true] {
        for u in [0.0, 0.4, 0.999] {
            let acted = head.act_masked(&[obs(&f)], greedy, &[u]);
            assert_eq!(acted.masks[0].as_deref(), Some(&want[..]));
            let d = acted.decisions[0];
            assert!(want[(d.y * 16 + d.x) as usize], "drew a cell predicted unsafe");
            // The probabilities are those of the narrowed mask.
            let probs = Vec::<f32>::try_from(acted.probs.get(0)).unwrap();
            assert!(probs.iter().zip(&want).all(|(p, k)| *k || *p == 0.0));
        }
    }
    // Without the head nothing is narrowed.
    let plain = net(spec(PolicyVariant::CodsDepth, (16, 16)), &cods);
    assert_eq!(plain.act_masked(&[obs(&f)], false, &[0.3]).masks, vec![None]);
}
