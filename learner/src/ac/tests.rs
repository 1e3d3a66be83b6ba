//! Tests of the update on a real (tiny) two-stream policy: the frozen CODs stream stays bit for
//! bit, the depth stream moves; checkpoints restore the trainer exactly.

use super::batch::{Batch, Batcher};
use super::run::LearnerLoop;
use super::update::{Trainer, UpdateStats};
use pickfleet_config::Config;
use pickfleet_config::PolicyVariant;
use pickfleet_nets::{CodsNet, CodsNetSpec, InputMode, PolicyNet, PolicySpec, weights};
use pickfleet_transport::wire::{ImageDims, StepRecord, TrajectoryChunk};
use std::path::Path;
use tch::{Device, nn};

const CODS: CodsNetSpec = CodsNetSpec { input: InputMode::Rgbd, width: 0.0625, descriptor_dim: 8 };

fn policy(dir: &Path) -> PolicyNet {
    policy_of(dir, PolicyVariant::CodsDepth)
}

fn policy_of(dir: &Path, variant: PolicyVariant) -> PolicyNet {
    policy_with(dir, variant, false)
}

fn policy_with(dir: &Path, variant: PolicyVariant, safety_head: bool) -> PolicyNet {
    let path = dir.join("cods.safetensors");
    if !path.exists() {
        let (vs, _net) = CodsNet::seeded(CODS, 2);
        weights::save_var_store(&vs, &path).unwrap();
    }
    let spec = PolicySpec {
        variant,
        cods: CODS,
        depth_width: 0.0625,
        decoder_width: 0.0625,
        value_hidden: 8,
        action_size: (16, 16),
        norm: pickfleet_config::PolicyNorm::Batch,
        safety_head,
        safety_threshold: 0.5,
        position_branch: false,
    };
    PolicyNet::new(spec, &path, Device::Cpu, 1).unwrap()
}

/// A chunk of `steps` random 32² observations, rewards alternating ±0.1, the last one terminal.
fn chunk(steps: usize, seed: u64) -> TrajectoryChunk {
    let mut state = seed;
    let mut next = || {
        // A 64-bit LCG: test data only.
        state =
            state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        state >> 17
    };
    let dims = ImageDims { height: 32, width: 32, map_height: 16, map_width: 16 };
    let records = (0..steps)
        .map(|i| StepRecord {
            episode_id: seed,
            action_x: (next() % 16) as u32,
            action_y: (next() % 16) as u32,
            behaviour_log_prob: -(256f32.ln()),
            value: 0.0,
            reward: if i % 2 == 0 { 0.1 } else { -0.1 },
            done: i + 1 == steps,
        })
        .collect();
    let rgb = (0..steps * 32 * 32 * 3).map(|_| (next() % 256) as u8).collect();
    let depth = (0..steps * 32 * 32).map(|_| 0.4 + (next() % 100) as f32 * 1e-3).collect();
    TrajectoryChunk::new(0, 0, dims, records, rgb, depth, vec![true; steps * 256]).unwrap()
}

fn batch(seed: u64) -> super::Batch {
    let mut b = Batcher::new(0.3, 1.0, 4);
    b.offer(chunk(6, seed), 0);
    b.offer(chunk(4, seed + 1), 0);
    b.take(8).unwrap()
}

/// The stats of a first update on `batch` and of the last of `more` updates after it.
fn first_and_last(trainer: &mut Trainer, batch: &Batch, more: usize) -> (UpdateStats, UpdateStats) {
    let first = trainer.update(batch);
    let mut last = first;
    for _ in 0..more {
        last = trainer.update(batch);
    }
    (first, last)
}

fn snapshot(vs: &nn::VarStore) -> Vec<(String, tch::Tensor)> {
    weights::named_variables(vs).into_iter().map(|(n, t)| (n, t.copy())).collect()
}

#[test]
fn training_changes_the_depth_stream_and_never_the_cods_stream() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default().learner;
    let mut trainer = Trainer::new(policy(dir.path()), &config, 1);
    let frozen_before = snapshot(trainer.policy.frozen());
    let trainable_before = snapshot(trainer.policy.trainable());
    for seed in 0..2 {
        let stats = trainer.update(&batch(seed * 10));
        assert!(stats.policy_loss.is_finite() && stats.value_loss.is_finite());
        assert_eq!(stats.minibatches, config.epochs * 10usize.div_ceil(config.minibatch_steps));
    }
    for (name, before) in &frozen_before {
        let now = &trainer.policy.frozen().variables()[name];
        assert!(before.equal(now), "frozen CODs tensor `{name}` changed");
    }
    let moved = |prefix: &str| {
        trainable_before
            .iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .any(|(n, before)| !before.equal(&trainer.policy.trainable().variables()[n]))
    };
    assert!(moved("depth."), "the depth stream did not change");
    assert!(moved("decoder.") && moved("value."));
}

#[test]
fn every_variant_and_baseline_trains_its_trainable_part_only() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default().learner;
    for variant in PolicyVariant::ALL {
        let mut trainer = Trainer::new(policy_of(dir.path(), variant), &config, 1);
        let frozen_before = snapshot(trainer.policy.frozen());
        assert_eq!(frozen_before.is_empty(), !variant.has_cods(), "{variant:?}");
        let trainable_before = snapshot(trainer.policy.trainable());
        let stats = trainer.update(&batch(3));
        assert!(stats.policy_loss.is_finite() && stats.value_loss.is_finite(), "{variant:?}");
        for (name, before) in &frozen_before {
            let now = &trainer.policy.frozen().variables()[name];
            assert!(before.equal(now), "{variant:?}: frozen CODs tensor `{name}` changed");
        }
        let moved = |prefix: &str| {
            trainable_before
                .iter()
                .filter(|(n, _)| n.starts_with(prefix))
                .any(|(n, before)| !before.equal(&trainer.policy.trainable().variables()[n]))
        };
        if let Some(stream) = variant.trainable_stream() {
            let prefix = format!("{}.", stream.prefix());
            assert!(moved(&prefix), "{variant:?}: the trainable stream did not change");
        }
        let heads: &[&str] = if variant == PolicyVariant::Vpg {
            &["densenet.", "head.", "logits.", "value."]
        } else {
            &["merge.", "decoder.", "logits.", "value."]
        };
        for prefix in heads {
            assert!(moved(prefix), "{variant:?}: `{prefix}*` did not change");
        }
    }
}

#[test]
fn a_checkpoint_restores_the_trainer_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = Config::default();
    config.checkpoint.dir = dir.path().join("ckpt");
    config.learner.epochs = 1;
    let mut learner =
        LearnerLoop::new(Trainer::new(policy(dir.path()), &config.learner, 3), &config);
    learner.trainer.update(&batch(0));
    learner.checkpoint().unwrap();
    let a = learner.trainer.update(&batch(5));

    let mut resumed =
        LearnerLoop::new(Trainer::new(policy(dir.path()), &config.learner, 99), &config);
    assert!(resumed.resume().unwrap().is_some());
    assert_eq!(resumed.trainer.optimizer_steps(), 1);
    let b = resumed.trainer.update(&batch(5));
    assert_eq!(a, b, "the resumed trainer took a different step");
    for (name, t) in learner.trainer.policy.trainable().variables() {
        assert!(t.equal(&resumed.trainer.policy.trainable().variables()[&name]), "{name}");
    }
}

#[test]
fn an_update_stopped_before_its_first_minibatch_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default().learner;
    let mut trainer = Trainer::new(policy(dir.path()), &config, 1);
    let before = snapshot(trainer.policy.trainable());
    let stop = std::sync::atomic::AtomicBool::new(true);
    assert!(trainer.update_until(&batch(0), &stop).is_none(), "a stopped update reported stats");
    assert_eq!(trainer.optimizer_steps(), 0);
    for (name, t) in &before {
        assert!(t.equal(&trainer.policy.trainable().variables()[name]), "{name} changed");
    }
    stop.store(false, std::sync::atomic::Ordering::Relaxed);
    assert!(trainer.update_until(&batch(0), &stop).is_some());
    assert!(trainer.optimizer_steps() > 0);
}

#[test]
fn the_safety_term_moves_probability_off_the_cells_labelled_unsafe() {
    let dir = tempfile::tempdir().unwrap();
    let config =
        pickfleet_config::LearnerConfig { safety_coef: 5.0, lr: 1e-2, ..Config::default().learner };
    let mut trainer = Trainer::new(policy(dir.path()), &config, 1);
    // The right half of the 16 × 16 action map is labelled unsafe in every step.
    let labelled = |c: TrajectoryChunk| {
        let safe = (0..c.valid.len()).map(|i| i % 16 < 8).collect();
        c.with_safe(safe).unwrap()
    };
    let mut b = Batcher::new(0.3, 1.0, 4);
    b.offer(labelled(chunk(6, 3)), 0);
    b.offer(labelled(chunk(4, 4)), 0);
    let batch = b.take(8).unwrap();
    let (first, last) = first_and_last(&mut trainer, &batch, 5);
    assert!((first.unsafe_mass - 0.5).abs() < 0.1, "untrained: about half, {}", first.unsafe_mass);
    assert!(
        last.unsafe_mass < first.unsafe_mass - 0.1,
        "{} → {}",
        first.unsafe_mass,
        last.unsafe_mass
    );
    assert!(last.safety_loss < first.safety_loss);
    // A batch without labels reports none.
    assert_eq!(trainer.update(&self::batch(0)).unsafe_mass, 0.0);
    // Nor does one whose labels leave no valid cell safe (a bin where nothing would pick, with
    // `sim.grasp.label_picks`): −log(1 − p_unsafe) would be a constant there, not a lesson.
    let mut b = Batcher::new(0.3, 1.0, 4);
    b.offer(chunk(6, 3).with_safe(vec![false; 6 * 256]).unwrap(), 0);
    let hopeless = trainer.update(&b.take(6).unwrap());
    assert_eq!((hopeless.safety_loss, hopeless.unsafe_mass), (0.0, 0.0));
}

#[test]
fn the_safety_head_learns_the_labels_over_the_height_valid_cells() {
    let dir = tempfile::tempdir().unwrap();
    // Three passes over each batch (the reference code's; the default is one), so that eight
    // updates of this small batch are enough to see the head learn.
    let config =
        pickfleet_config::LearnerConfig { lr: 1e-2, epochs: 3, ..Config::default().learner };
    let mut trainer =
        Trainer::new(policy_with(dir.path(), PolicyVariant::CodsDepth, true), &config, 1);
    // A cell is labelled unsafe where its depth pixel is far (something the head can see);
    // the policy acted on the first 12 columns only (the rest left out by its head), and the
    // head is scored on those too.
    let labelled = |c: TrajectoryChunk| {
        let safe: Vec<bool> = (0..c.valid.len())
            .map(|i| {
                let (step, cell) = (i / 256, i % 256);
                let pixel = step * 32 * 32 + (cell / 16) * 2 * 32 + (cell % 16) * 2;
                c.depth[pixel] < 0.45
            })
            .collect();
        let left_out: Vec<bool> = (0..c.valid.len()).map(|i| i % 16 >= 12).collect();
        let mut c = c;
        c.valid = left_out.iter().map(|m| !m).collect();
        for s in &mut c.steps {
            s.action_x %= 12;
        }
        c.with_safe(safe).unwrap().with_masked_out(left_out).unwrap()
    };
    let mut b = Batcher::new(0.3, 1.0, 4);
    b.offer(labelled(chunk(6, 3)), 0);
    b.offer(labelled(chunk(4, 4)), 0);
    let batch = b.take(8).unwrap();
    let head_before = snapshot(trainer.policy.trainable());
    let (first, last) = first_and_last(&mut trainer, &batch, 8);
    assert!(first.safety_head_loss > 0.3, "untrained: {}", first.safety_head_loss);
    assert!(
        last.safety_head_loss < first.safety_head_loss - 0.015,
        "{} → {}",
        first.safety_head_loss,
        last.safety_head_loss
    );
    for share in [last.safety_head_recall, last.safety_head_precision] {
        assert!((0.0..=1.0).contains(&share) && share > 0.0, "{last:?}");
    }
    let moved = head_before
        .iter()
        .filter(|(n, _)| n.starts_with("safety."))
        .all(|(n, t)| !t.equal(&trainer.policy.trainable().variables()[n]));
    assert!(moved, "the head did not train");
    // Without labels the head has nothing to learn and reports nothing.
    let unlabelled = trainer.update(&self::batch(0));
    assert_eq!((unlabelled.safety_head_loss, unlabelled.safety_head_recall), (0.0, 0.0));
    // With learner.safety_head_coef = 0 the head reports its loss but does not move.
    let frozen = pickfleet_config::LearnerConfig { safety_head_coef: 0.0, ..config };
    let mut still =
        Trainer::new(policy_with(dir.path(), PolicyVariant::CodsDepth, true), &frozen, 1);
    let before = snapshot(still.policy.trainable());
    assert!(still.update(&batch).safety_head_loss > 0.0);
    for (name, t) in before.iter().filter(|(n, _)| n.starts_with("safety.")) {
        assert!(t.equal(&still.policy.trainable().variables()[name]), "{name} moved");
    }
}
