//! Tests of the picking policy: shapes of every variant, the CODs weights file (hash, refusal),
//! the masked categorical, acting, and the export/import of the trainable weights.

use super::cods::{CodsNet, CodsNetSpec, InputMode};
use super::policy::{PolicyNet, PolicySpec};
use super::policy_io::{PickObs, PolicyInput, masked_entropy, masked_log_probs, sample_index};
use super::weights;
use pickfleet_config::PolicyVariant;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

pub(crate) const CODS: CodsNetSpec =
    CodsNetSpec { input: InputMode::Rgbd, width: 0.0625, descriptor_dim: 8 };

/// Writes a randomly initialised CODs stream of `spec` to `dir/cods.safetensors`.
pub(crate) fn write_cods(dir: &Path, spec: CodsNetSpec) -> PathBuf {
    let (vs, _net) = CodsNet::seeded(spec, 2);
    let path = dir.join("cods.safetensors");
    weights::save_var_store(&vs, &path).unwrap();
    path
}

pub(crate) fn spec(variant: PolicyVariant, action: (i64, i64)) -> PolicySpec {
    PolicySpec {
        variant,
        cods: CODS,
        depth_width: 0.0625,
        decoder_width: 0.0625,
        value_hidden: 8,
        action_size: action,
        norm: pickfleet_config::PolicyNorm::Batch,
        safety_head: false,
        safety_threshold: 0.5,
        position_branch: false,
    }
}

struct Frame {
    rgb: Vec<u8>,
    depth: Vec<f32>,
    valid: Vec<bool>,
}

fn frame(size: usize, map: usize, seed: u64) -> Frame {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 33) as u32
    };
    let rgb = (0..size * size * 3).map(|_| (next() % 256) as u8).collect();
    let depth = (0..size * size).map(|_| 0.4 + (next() % 1000) as f32 * 1e-4).collect();
    let valid = (0..map * map).map(|i| i % 3 == 0).collect();
    Frame { rgb, depth, valid }
}

fn obs(f: &Frame, size: usize) -> PickObs<'_> {
    PickObs { width: size, height: size, rgb: &f.rgb, depth: &f.depth, valid: &f.valid }
}

#[test]
fn every_variant_gives_action_map_logits_and_a_value() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let frames: Vec<Frame> = (0..2).map(|s| frame(32, 16, s)).collect();
    let batch: Vec<PickObs<'_>> = frames.iter().map(|f| obs(f, 32)).collect();
    let input = PolicyInput::from_obs(&batch, Device::Cpu);
    for variant in PolicyVariant::ALL {
        let net = PolicyNet::new(spec(variant, (16, 16)), &cods, Device::Cpu, 1).unwrap();
        let out = net.forward(&input);
        assert_eq!(out.logits.size(), vec![2, 256], "{variant:?}");
        assert_eq!(out.value.size(), vec![2], "{variant:?}");
        assert!(bool::try_from(out.logits.isfinite().all()).unwrap());
        assert!(net.trainable_parameters() > 0);
        assert_eq!(net.frozen_parameters() > 0, variant.has_cods(), "{variant:?}");
        assert_eq!(net.cods_hash().len(), if variant.has_cods() { 64 } else { 0 });
        let names: Vec<String> = net.trainable().variables().into_keys().collect();
        assert_eq!(names.iter().any(|n| n.starts_with("depth.")), variant.has_depth());
        assert!(names.iter().all(|n| !n.starts_with("conv1")), "CODs tensors are not trainable");
    }
    // An action map other than half the image is reached by interpolation.
    let net =
        PolicyNet::new(spec(PolicyVariant::DepthOnly, (12, 20)), &cods, Device::Cpu, 1).unwrap();
    assert_eq!(net.forward(&input).logits.size(), vec![2, 240]);
}

#[test]
fn precomputed_cods_levels_give_the_same_outputs_row_for_row() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let net =
        PolicyNet::new(spec(PolicyVariant::CodsDepth, (16, 16)), &cods, Device::Cpu, 1).unwrap();
    let frames: Vec<Frame> = (0..3).map(|s| frame(32, 16, s)).collect();
    let all: Vec<PickObs<'_>> = frames.iter().map(|f| obs(f, 32)).collect();
    let levels = net.cods_levels(&PolicyInput::from_obs(&all, Device::Cpu)).unwrap();
    // Rows 2 and 0 of the cache, against a plain forward of those two frames.
    let picked = [obs(&frames[2], 32), obs(&frames[0], 32)];
    let input = PolicyInput::from_obs(&picked, Device::Cpu);
    let cached = levels.select(&tch::Tensor::from_slice(&[2i64, 0]));
    let (a, b) = (net.forward(&input), net.forward_with(&input, Some(&cached)));
    let max_diff = (a.logits - b.logits).abs().max().double_value(&[]);
    assert!(max_diff < 1e-5, "logits differ by {max_diff}");
    assert!((a.value - b.value).abs().max().double_value(&[]) < 1e-5);
}

#[test]
fn cods_stream_is_frozen_and_its_file_checked() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let net =
        PolicyNet::new(spec(PolicyVariant::CodsDepth, (16, 16)), &cods, Device::Cpu, 1).unwrap();
    assert!(net.frozen().variables().values().all(|t| !t.requires_grad()));
    assert_eq!(net.cods_hash(), super::policy::file_sha256(&cods).unwrap());

    let f = frame(32, 16, 3);
    let input = PolicyInput::from_obs(&[obs(&f, 32)], Device::Cpu);
    net.forward(&input).logits.sum(Kind::Float).backward();
    for (name, t) in net.frozen().variables() {
        assert!(!t.grad().defined(), "frozen `{name}` got a gradient");
    }
    let grad = net.trainable().variables()["depth.conv1.weight"].grad();
    assert!(grad.defined() && grad.abs().sum(Kind::Float).double_value(&[]) > 0.0);

    // A CODs file of another width is refused, naming a tensor.
    let other = tempfile::tempdir().unwrap();
    let wide = write_cods(other.path(), CodsNetSpec { width: 0.125, ..CODS });
    let error = PolicyNet::new(spec(PolicyVariant::CodsDepth, (16, 16)), &wide, Device::Cpu, 1)
        .unwrap_err()
        .to_string();
    assert!(error.contains("CODs stream") && error.contains('`'), "{error}");
    let missing = PolicyNet::new(
        spec(PolicyVariant::CodsOnly, (16, 16)),
        Path::new("/nonexistent"),
        Device::Cpu,
        1,
    );
    assert!(missing.unwrap_err().to_string().contains("/nonexistent"));
}

#[test]
fn masked_categorical_matches_hand_values() {
    // Logits [0, ln 2, ln 3, 5] with the last pixel invalid: p = [1/6, 2/6, 3/6, 0].
    let logits = Tensor::from_slice(&[0.0f32, 2f32.ln(), 3f32.ln(), 5.0]).reshape([1, 4]);
    let valid = Tensor::from_slice(&[true, true, true, false]).reshape([1, 4]);
    let log_probs = masked_log_probs(&logits, &valid);
    let p = Vec::<f32>::try_from(log_probs.exp().flatten(0, -1)).unwrap();
    for (got, want) in p.iter().zip([1.0 / 6.0, 2.0 / 6.0, 3.0 / 6.0, 0.0]) {
        assert!((got - want).abs() < 1e-6, "{p:?}");
    }
    let h = masked_entropy(&log_probs, &valid).double_value(&[0]);
    let want: f64 = [1.0f64 / 6.0, 2.0 / 6.0, 3.0 / 6.0].iter().map(|p| -p * p.ln()).sum();
    assert!((h - want).abs() < 1e-6, "{h} vs {want}");

    assert_eq!(sample_index(&[0.0, 0.25, 0.0, 0.75], 0.0), 1);
    assert_eq!(sample_index(&[0.0, 0.25, 0.0, 0.75], 0.2499), 1);
    assert_eq!(sample_index(&[0.0, 0.25, 0.0, 0.75], 0.25), 3);
    assert_eq!(sample_index(&[0.0, 0.25, 0.75, 0.0], 0.99999999), 2);
}

#[test]
fn acting_picks_valid_pixels_and_greedy_picks_the_mode() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let net =
        PolicyNet::new(spec(PolicyVariant::CodsDepth, (16, 16)), &cods, Device::Cpu, 1).unwrap();
    let f = frame(32, 16, 5);
    let o = obs(&f, 32);
    for u in [0.0, 0.3, 0.7, 0.999] {
        let (d, _) = net.act(&[o], false, &[u]);
        assert!(f.valid[(d[0].y * 16 + d[0].x) as usize], "sampled an invalid pixel");
        assert!(d[0].log_prob <= 0.0 && d[0].log_prob > -20.0);
    }
    let (greedy, probs) = net.act(&[o], true, &[0.5]);
    let index = (greedy[0].y * 16 + greedy[0].x) as i64;
    let best = probs.get(0).argmax(0, false).int64_value(&[]);
    assert_eq!(index, best);
    assert!(f.valid[index as usize]);
    let total = probs.sum(Kind::Float).double_value(&[]);
    assert!((total - 1.0).abs() < 1e-4, "{total}");
}

#[test]
fn exported_weights_import_and_misfits_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cods = write_cods(dir.path(), CODS);
    let a =
        PolicyNet::new(spec(PolicyVariant::CodsDepth, (16, 16)), &cods, Device::Cpu, 1).unwrap();
    let mut b =
        PolicyNet::new(spec(PolicyVariant::CodsDepth, (16, 16)), &cods, Device::Cpu, 1).unwrap();
    let exported = a.export_trainable().unwrap();
    b.import_trainable(&exported).unwrap();
    for (name, t) in a.trainable().variables() {
        assert!(t.equal(&b.trainable().variables()[&name]), "{name} differs");
    }
    let mut c =
        PolicyNet::new(spec(PolicyVariant::DepthOnly, (16, 16)), &cods, Device::Cpu, 1).unwrap();
    let error = c.import_trainable(&exported).unwrap_err().to_string();
    assert!(error.contains('`'), "{error}");
}

#[test]
fn spec_hash_changes_with_every_shape_field() {
    let base = spec(PolicyVariant::CodsDepth, (16, 16));
    assert_eq!(base.sha256(), spec(PolicyVariant::CodsDepth, (16, 16)).sha256());
    assert_eq!(base.sha256().len(), 64);
    let mut variants =
        vec![spec(PolicyVariant::DepthOnly, (16, 16)), spec(PolicyVariant::CodsDepth, (24, 24))];
    let mut wider = base;
    wider.depth_width *= 2.0;
    variants.push(wider);
    let mut decoder = base;
    decoder.decoder_width *= 2.0;
    variants.push(decoder);
    let mut value = base;
    value.value_hidden += 1;
    variants.push(value);
    let mut cods = base;
    cods.cods.descriptor_dim += 1;
    variants.push(cods);
    for other in variants {
        assert_ne!(base.sha256(), other.sha256(), "{other:?}");
    }
}
