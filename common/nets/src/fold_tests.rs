//! Tests of the optimized forward passes: the folded f32 forward (batch norm folded into the
//! convs, no descriptor heads) equals the plain conv + batch norm forward within 1e-5 in outputs
//! and gradients, with batch-norm statistics far from their 0/1 initialization; reused folds
//! follow weight changes; bf16 stays close to f32 and trains f32 parameters; the trainable
//! tensors keep the names and shapes checkpoints written before these changes hold; a merge
//! conv run as one conv per part equals the conv of the concatenation, and gives the frozen part
//! no gradient.

use super::cods::{CodsNet, CodsNetSpec, InputMode};
use super::policy::{PolicyNet, PolicySpec};
use super::policy_io::{PickObs, PolicyInput, masked_log_probs};
use super::policy_tests::spec;
use super::weights;
use pickfleet_config::{PolicyVariant, Precision};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor, nn};

/// Gives every batch norm of `vs` statistics and affine parameters far from 0/1 (so a wrong
/// fold shows), drawn from `seed`.
fn perturb_batch_norms(vs: &nn::VarStore, seed: u64) {
    super::seed::seeded(seed, || {
        tch::no_grad(|| {
            let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
            // Named order: the same draws for the same tensors in every run.
            vars.sort_by(|a, b| a.0.cmp(&b.0));
            for (name, mut t) in vars {
                let n = t.size()[0];
                let u = Tensor::rand([n], (Kind::Float, Device::Cpu));
                let value = if name.ends_with("running_mean") {
                    u * 0.4 - 0.2
                } else if name.ends_with("running_var") {
                    u * 1.5 + 0.5
                } else if name.contains(".bn.")
                    || name.contains("bn1")
                    || name.contains("bn2")
                    || name.contains("downsample.1")
                {
                    if name.ends_with("weight") { u + 0.5 } else { u * 0.4 - 0.2 }
                } else {
                    continue;
                };
                t.copy_(&value);
            }
        })
    });
}

/// A CODs file of `spec` with perturbed batch norms.
fn write_cods(dir: &Path, spec: CodsNetSpec) -> PathBuf {
    let (vs, _net) = CodsNet::seeded(spec, 2);
    perturb_batch_norms(&vs, 3);
    let path = dir.join("cods.safetensors");
    weights::save_var_store(&vs, &path).unwrap();
    path
}

fn frames(n: usize, size: usize, map: usize) -> Vec<(Vec<u8>, Vec<f32>, Vec<bool>)> {
    (0..n)
        .map(|k| {
            let rgb = (0..size * size * 3).map(|i| ((i * 37 + k * 11) % 256) as u8).collect();
            let depth =
                (0..size * size)
                    .map(|i| {
                        if (i + k) % 17 == 0 {
                            0.0
                        } else {
                            0.4 + ((i * 13 + k) % 97) as f32 * 1e-3
                        }
                    })
                    .collect();
            let valid = (0..map * map).map(|i| (i + k) % 3 != 0).collect();
            (rgb, depth, valid)
        })
        .collect()
}

fn input(frames: &[(Vec<u8>, Vec<f32>, Vec<bool>)], size: usize) -> PolicyInput {
    let obs: Vec<PickObs<'_>> = frames
        .iter()
        .map(|(rgb, depth, valid)| PickObs { width: size, height: size, rgb, depth, valid })
        .collect();
    PolicyInput::from_obs(&obs, Device::Cpu)
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

/// A policy at the test sizes, every batch norm (frozen and trainable) perturbed.
fn policy(dir: &Path, variant: PolicyVariant) -> PolicyNet {
    let spec = PolicySpec {
        cods: CodsNetSpec { input: InputMode::Rgbd, width: 0.125, descriptor_dim: 8 },
        depth_width: 0.125,
        decoder_width: 0.125,
        ..spec(variant, (16, 16))
    };
    let cods = write_cods(dir, spec.cods);
    let net = PolicyNet::new(spec, &cods, Device::Cpu, 1).unwrap();
    perturb_batch_norms(net.trainable(), 4);
    net
}

fn grads(net: &PolicyNet) -> Vec<(String, Tensor)> {
    let mut out: Vec<(String, Tensor)> = net
        .trainable()
        .variables()
        .into_iter()
        .filter(|(_, t)| t.requires_grad())
        .map(|(name, t)| {
            let g = t.grad();
            (name, if g.defined() { g.copy() } else { t.zeros_like() })
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn zero_grads(net: &PolicyNet) {
    for mut t in net.trainable().trainable_variables() {
        t.zero_grad();
    }
}

#[test]
fn the_folded_f32_forward_equals_the_plain_one_within_1e_5() {
    let dir = tempfile::tempdir().unwrap();
    for variant in PolicyVariant::ALL {
        let net = policy(dir.path(), variant);
        let input = input(&frames(3, 32, 16), 32);
        let plain = net.forward_reference(&input);
        let folded = net.forward(&input);
        let inference = net.forward_inference(&input);
        let scale = plain.logits.abs().max().double_value(&[]);
        assert!(scale > 1e-2, "{variant:?}: logits too small to test anything ({scale})");
        let value_scale = plain.value.abs().max().double_value(&[]);
        for (what, out) in [("folded", &folded), ("inference", &inference)] {
            let d = max_diff(&plain.logits, &out.logits);
            eprintln!("{variant:?} {what}: logits differ by {d:.3e} (largest |logit| {scale:.3})");
            assert!(d < 1e-5 * scale.max(1.0), "{variant:?} {what}: logits differ by {d}");
            let d = max_diff(&plain.value, &out.value);
            eprintln!(
                "{variant:?} {what}: values differ by {d:.3e} (largest |value| {value_scale:.3})"
            );
            assert!(d < 1e-5 * value_scale.max(1.0), "{variant:?} {what}: values differ by {d}");
        }
        assert_eq!(folded.logits.kind(), Kind::Float);

        // The same gradients reach every trainable tensor (batch-norm affines included).
        let loss = |out: &super::policy::PolicyOutput| {
            masked_log_probs(&out.logits, &input.valid).select(1, 5).sum(Kind::Float)
                + out.value.sum(Kind::Float)
        };
        zero_grads(&net);
        loss(&net.forward_reference(&input)).backward();
        let reference = grads(&net);
        zero_grads(&net);
        loss(&net.forward(&input)).backward();
        // Relative to the largest gradient of the network (at least 1): f32 rounding grows with
        // it, and the perturbed statistics make unnormalized streams' outputs large.
        let largest =
            reference.iter().map(|(_, g)| g.abs().max().double_value(&[])).fold(1.0f64, f64::max);
        for ((name, want), (_, got)) in reference.iter().zip(grads(&net)) {
            let d = max_diff(want, &got);
            assert!(
                d < 1e-5 * largest,
                "{variant:?}: gradient of `{name}` differs by {d} (largest gradient {largest})"
            );
        }
    }
}

#[test]
fn the_channels_last_forward_equals_the_channels_first_one_within_1e_5() {
    let dir = tempfile::tempdir().unwrap();
    for variant in PolicyVariant::ALL {
        let mut net = policy(dir.path(), variant);
        assert!(net.channels_last(), "{variant:?}: channels-last is the CPU's default");
        let input = input(&frames(3, 32, 16), 32);
        let planes = input.for_mode(InputMode::Rgbd, true);
        assert_eq!((planes.size(), planes.stride()), (vec![3, 4, 32, 32], vec![4096, 1, 128, 4]));
        let one =
            PolicyInput { rgbd: input.rgbd.narrow(0, 0, 1), valid: input.valid.narrow(0, 0, 1) };
        let depth = one.for_mode(InputMode::Depth, true);
        assert_eq!(depth.stride(), vec![1024, 1, 32, 1], "one depth image, channels-last");
        let rows = super::policy_io::select_rows(&planes, &Tensor::from_slice(&[2i64, 0]));
        assert_eq!(rows.stride(), vec![4096, 1, 128, 4], "selected rows stay channels-last");
        assert!(
            max_diff(&rows, &input.rgbd.index_select(0, &Tensor::from_slice(&[2i64, 0]))) == 0.0
        );
        let loss = |out: &super::policy::PolicyOutput| {
            masked_log_probs(&out.logits, &input.valid).select(1, 5).sum(Kind::Float)
                + out.value.sum(Kind::Float)
        };
        let mut runs = Vec::new();
        for channels_last in [false, true] {
            net.set_channels_last(channels_last);
            zero_grads(&net);
            let out = net.forward(&input);
            loss(&out).backward();
            runs.push((out, grads(&net)));
        }
        let ((first, first_grads), (last, last_grads)) = (&runs[0], &runs[1]);
        let scale = first.logits.abs().max().double_value(&[]).max(1.0);
        let d = max_diff(&first.logits, &last.logits);
        assert!(d < 1e-5 * scale, "{variant:?}: logits differ by {d}");
        let d = max_diff(&first.value, &last.value);
        assert!(d < 1e-5 * first.value.abs().max().double_value(&[]).max(1.0));
        let largest =
            first_grads.iter().map(|(_, g)| g.abs().max().double_value(&[])).fold(1.0, f64::max);
        for ((name, want), (_, got)) in first_grads.iter().zip(last_grads) {
            let d = max_diff(want, got);
            assert!(d < 1e-5 * largest, "{variant:?}: gradient of `{name}` differs by {d}");
        }
    }
}

#[test]
fn reused_folds_follow_every_weight_change() {
    let dir = tempfile::tempdir().unwrap();
    let mut net = policy(dir.path(), PolicyVariant::CodsDepth);
    let input = input(&frames(2, 32, 16), 32);
    let before = net.forward_inference(&input);
    // An in-place step on every trainable tensor (as Adam's), then an import of other weights.
    tch::no_grad(|| {
        for mut t in net.trainable().trainable_variables() {
            let _ = t.g_mul_scalar_(0.9);
        }
    });
    let stepped = net.forward_inference(&input);
    assert!(max_diff(&before.logits, &stepped.logits) > 1e-4, "a stale fold was reused");
    assert!(max_diff(&stepped.logits, &net.forward_reference(&input).logits) < 1e-5);
    let cods = dir.path().join("cods.safetensors");
    let other = PolicyNet::new(net.spec(), &cods, Device::Cpu, 9).unwrap();
    net.import_trainable(&other.export_trainable().unwrap()).unwrap();
    let imported = net.forward_inference(&input);
    assert!(max_diff(&imported.logits, &net.forward_reference(&input).logits) < 1e-5);
}

#[test]
fn bf16_stays_close_to_f32_and_trains_f32_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let mut net = policy(dir.path(), PolicyVariant::CodsDepth);
    let input = input(&frames(2, 32, 16), 32);
    let f32_out = net.forward(&input);
    net.set_precision(Precision::Bf16);
    let bf16_out = net.forward(&input);
    assert_eq!(bf16_out.logits.kind(), Kind::Float);
    assert_eq!(bf16_out.value.kind(), Kind::Float);
    let p32 = masked_log_probs(&f32_out.logits, &input.valid).exp();
    let p16 = masked_log_probs(&bf16_out.logits, &input.valid).exp();
    // Total variation distance between the two action distributions, per observation.
    let tv = (&p32 - &p16).abs().sum_dim_intlist(-1, false, Kind::Float) * 0.5;
    let tv = tv.max().double_value(&[]);
    assert!(tv < 0.05, "bf16 moves the action distribution by {tv}");
    let scale = f32_out.value.abs().max().double_value(&[]).max(1.0);
    assert!(max_diff(&f32_out.value, &bf16_out.value) < 0.05 * scale);
    let inference = net.forward_inference(&input);
    assert!(max_diff(&inference.logits, &bf16_out.logits) < 1e-3 * scale.max(1.0) + 1e-2);

    zero_grads(&net);
    bf16_out.logits.select(1, 3).sum(Kind::Float).backward();
    let grad = net.trainable().variables()["depth.layer1.0.conv1.weight"].grad();
    assert_eq!(grad.kind(), Kind::Float);
    assert!(grad.abs().sum(Kind::Float).double_value(&[]) > 0.0);
    assert!(net.trainable().variables().values().all(|t| t.kind() == Kind::Float));
}

#[test]
fn trainable_names_and_shapes_are_those_of_earlier_checkpoints() {
    // SHA-256 of the sorted "name:[shape]" lines of weights.safetensors in a checkpoint that
    // `pickfleet train --config config/smoke.toml` wrote before batch norm was folded and the
    // descriptor heads were cut (258 tensors): such checkpoints keep loading.
    const BEFORE: &str = "e5243d0cfe93c3da32fa68dbf9e28ac88385bb77ce863a1d38e0356d1ba79d8c";
    let dir = tempfile::tempdir().unwrap();
    let smoke = PolicySpec {
        cods: CodsNetSpec { input: InputMode::Rgbd, width: 0.125, descriptor_dim: 8 },
        ..spec(PolicyVariant::CodsDepth, (16, 16))
    };
    let cods = super::policy_tests::write_cods(dir.path(), smoke.cods);
    let net = PolicyNet::new(smoke, &cods, Device::Cpu, 1).unwrap();
    let mut lines: Vec<String> = net
        .trainable()
        .variables()
        .into_iter()
        .map(|(name, t)| format!("{name}:{:?}\n", t.size()))
        .collect();
    lines.sort();
    assert_eq!(lines.len(), 258);
    let digest = Sha256::digest(lines.concat().as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(hex, BEFORE);
}

#[test]
fn a_group_normed_policy_computes_each_sample_alike_in_actor_and_learner() {
    let dir = tempfile::tempdir().unwrap();
    let spec = PolicySpec {
        cods: CodsNetSpec { input: InputMode::Rgbd, width: 0.125, descriptor_dim: 8 },
        depth_width: 0.125,
        decoder_width: 0.125,
        norm: pickfleet_config::PolicyNorm::Group,
        ..spec(PolicyVariant::CodsDepth, (16, 16))
    };
    let cods = write_cods(dir.path(), spec.cods);
    let net = PolicyNet::new(spec, &cods, Device::Cpu, 1).unwrap();
    let vars = net.trainable().variables();
    assert!(vars.contains_key("depth.bn1.weight") && vars.contains_key("merge.0.bn.bias"));
    assert!(!vars.keys().any(|k| k.contains("running_")), "group norm keeps no running statistics");
    let all = frames(3, 32, 16);
    let batch = input(&all, 32);
    let learner = net.forward(&batch);
    let actor = net.forward_inference(&batch);
    let scale = learner.logits.abs().max().double_value(&[]).max(1.0);
    assert!(max_diff(&learner.logits, &actor.logits) < 1e-5 * scale);
    assert!(max_diff(&learner.value, &actor.value) < 1e-5 * scale);
    // Per-sample statistics: a sample's output does not depend on the rest of its batch.
    let alone = net.forward_inference(&input(&all[1..2], 32));
    let d = max_diff(&alone.logits, &actor.logits.narrow(0, 1, 1));
    assert!(d < 1e-5 * scale, "sample 1 alone differs from sample 1 in a batch by {d}");
    // Gradients reach the group norms' scales.
    let loss = masked_log_probs(&learner.logits, &batch.valid).select(1, 5).sum(Kind::Float)
        + learner.value.sum(Kind::Float);
    loss.backward();
    let g = vars["depth.layer1.0.bn2.weight"].grad();
    assert!(g.abs().sum(Kind::Float).double_value(&[]) > 0.0);
}

#[test]
fn a_conv_of_parts_equals_the_conv_of_their_concatenation_without_a_gradient_for_frozen_parts() {
    use super::fold::{ConvBn, ConvShape, Exec};
    let vs = nn::VarStore::new(Device::Cpu);
    let shape = ConvShape { c_in: 12, c_out: 6, kernel: 3, stride: 1, padding: 2, dilation: 2 };
    let conv = ConvBn::new(vs.root() / "conv", vs.root() / "bn", shape);
    perturb_batch_norms(&vs, 9);
    tch::manual_seed(3);
    let frozen = Tensor::randn([2, 8, 9, 9], (Kind::Float, Device::Cpu));
    let trained = Tensor::randn([2, 4, 9, 9], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let exec = Exec::Folded { kind: Kind::Float, reuse: false };
    let parts = [frozen.shallow_clone(), trained.shallow_clone()];

    let whole = conv.forward(&Tensor::cat(&parts, 1), exec);
    whole.square().sum(Kind::Float).backward();
    let want: Vec<Tensor> = vs.trainable_variables().iter().map(|t| t.grad().copy()).collect();
    let want_input = trained.grad().copy();
    for mut t in vs.trainable_variables() {
        t.zero_grad();
    }
    let mut trained_grad = trained.grad();
    let _ = trained_grad.zero_();

    let split = conv.forward_parts(&parts, exec);
    let scale = whole.abs().max().double_value(&[]);
    assert!(scale > 1e-2, "outputs too small to test anything ({scale})");
    assert!(max_diff(&whole, &split) < 1e-5 * scale.max(1.0), "outputs differ");
    split.square().sum(Kind::Float).backward();
    for (want, t) in want.iter().zip(vs.trainable_variables()) {
        let d = max_diff(want, &t.grad());
        assert!(d < 1e-5 * want.abs().max().double_value(&[]).max(1.0), "gradients differ by {d}");
    }
    assert!(max_diff(&want_input, &trained.grad()) < 1e-4, "input gradients differ");
    assert!(!frozen.grad().defined(), "the frozen part got a gradient");
}
