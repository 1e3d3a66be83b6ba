//! Contrastive training of the descriptor network: batch 1 (one image pair),
//! Adam with L2 weight decay, learning rate ×`lr_decay` every `lr_decay_every` iterations.
//! Checkpoints (`OUT/checkpoint/`: weights, Adam moments, iteration and random-stream state)
//! are replaced atomically, so an interrupted run resumes exactly where the last one ended.

use super::CodsError;
use super::correspond::{SampleCounts, sample_pair};
use super::data::{Split, pair_input};
use super::loss::contrastive_loss;
use pickfleet_config::CodsConfig;
use pickfleet_nets::adam::AdamConfig;
use pickfleet_nets::device::flush_denormals;
use pickfleet_nets::{Adam, CodsNet, CodsNetSpec, InputMode, weights};
use pickfleet_stats::SplitMix64;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::nn::{self, ModuleT};

/// Where a run reads and writes.
#[derive(Debug, Clone)]
pub struct TrainPaths {
    /// The dataset root (its `train` split is used).
    pub data: PathBuf,
    /// The run folder: `weights.safetensors` (latest weights) and `checkpoint/`.
    pub out: PathBuf,
}

/// Reported after every iteration.
#[derive(Debug, Clone, Copy)]
pub struct TrainProgress {
    /// Iterations done (including those of resumed runs).
    pub iteration: u64,
    /// Iterations the run will do in all.
    pub total: u64,
    /// This iteration's loss.
    pub loss: f64,
    /// Matches found for this pair.
    pub matches: usize,
    /// Learning rate used.
    pub lr: f64,
}

/// What a finished run did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Iteration the run started from (0 unless resumed).
    pub started_at: u64,
    /// Iterations done in all.
    pub iterations: u64,
    /// Mean loss of the last (up to) 100 iterations.
    pub final_loss: f64,
    /// Wall time of this run, seconds.
    pub seconds: f64,
    /// Iterations per second of this run.
    pub iterations_per_s: f64,
    /// The final weights.
    pub weights: PathBuf,
}

/// `checkpoint/state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CheckpointState {
    iteration: u64,
    rng_state: u64,
    input: InputMode,
    width: f64,
    descriptor_dim: i64,
}

/// Learning rate at `iteration` (0-based).
pub fn learning_rate(config: &CodsConfig, iteration: u64) -> f64 {
    let t = &config.train;
    t.lr * t.lr_decay.powi((iteration / t.lr_decay_every) as i32)
}

fn adam_config(config: &CodsConfig) -> AdamConfig {
    AdamConfig {
        lr: config.train.lr,
        weight_decay: config.train.weight_decay,
        ..Default::default()
    }
}

/// A freshly initialized network ([`CodsNet::seeded`]: the same seed gives the same weights). With `zero_init_residual` every residual block starts as the identity: its
/// last batch-norm scale (`layer*.*.bn2.weight`) is 0.
pub fn new_network(
    spec: CodsNetSpec,
    seed: u64,
    zero_init_residual: bool,
) -> (nn::VarStore, CodsNet) {
    let (vs, net) = CodsNet::seeded(spec, seed);
    if zero_init_residual {
        tch::no_grad(|| {
            for (name, mut tensor) in vs.variables() {
                if name.starts_with("layer") && name.ends_with(".bn2.weight") {
                    let _ = tensor.zero_();
                }
            }
        });
    }
    (vs, net)
}

fn checkpoint_dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// Writes the checkpoint into a temporary folder and swaps it in.
fn save_checkpoint(
    out: &Path,
    vs: &nn::VarStore,
    adam: &Adam,
    state: &CheckpointState,
) -> Result<(), CodsError> {
    let io = |path: &Path, e: std::io::Error| CodsError::Io { path: path.to_path_buf(), source: e };
    let tmp = out.join(".checkpoint.tmp");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
    weights::save_var_store(vs, &tmp.join("weights.safetensors"))?;
    adam.save(&tmp.join("adam.safetensors"))?;
    let state_path = tmp.join("state.json");
    std::fs::write(&state_path, serde_json::to_string_pretty(state).expect("state serializes"))
        .map_err(|e| io(&state_path, e))?;
    let current = checkpoint_dir(out);
    let old = out.join(".checkpoint.old");
    if current.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
        }
        std::fs::rename(&current, &old).map_err(|e| io(&current, e))?;
    }
    std::fs::rename(&tmp, &current).map_err(|e| io(&current, e))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
    }
    weights::save_var_store(vs, &out.join("weights.safetensors"))?;
    Ok(())
}

/// Restores weights, optimizer and state from `OUT/checkpoint` (or the previous one when a save
/// was interrupted between its renames).
fn load_checkpoint(
    out: &Path,
    vs: &mut nn::VarStore,
    adam: &mut Adam,
    spec: CodsNetSpec,
) -> Result<CheckpointState, CodsError> {
    let mut dir = checkpoint_dir(out);
    if !dir.exists() && out.join(".checkpoint.old").exists() {
        dir = out.join(".checkpoint.old");
    }
    let state_path = dir.join("state.json");
    let text = std::fs::read_to_string(&state_path)
        .map_err(|e| CodsError::Io { path: state_path.clone(), source: e })?;
    let state: CheckpointState = serde_json::from_str(&text).map_err(|e| {
        CodsError::BadCheckpoint { path: state_path.clone(), reason: e.to_string() }
    })?;
    if (state.input, state.width, state.descriptor_dim)
        != (spec.input, spec.width, spec.descriptor_dim)
    {
        return Err(CodsError::BadCheckpoint {
            path: state_path,
            reason: format!(
                "it was trained with input {}, width {}, D {}; the config says input {}, width {}, D {}",
                state.input.name(),
                state.width,
                state.descriptor_dim,
                spec.input.name(),
                spec.width,
                spec.descriptor_dim
            ),
        });
    }
    weights::load_var_store(vs, &dir.join("weights.safetensors"))?;
    adam.load(&dir.join("adam.safetensors"))?;
    Ok(state)
}

/// One iteration: a random pair, its samples, forward, loss, backward, Adam step. Returns the
/// loss, the number of matches and the learning rate; `None` (and no update) when the pair has
/// no match.
fn train_step(
    net: &CodsNet,
    adam: &mut Adam,
    split: &mut Split,
    rng: &mut SplitMix64,
    config: &CodsConfig,
    iteration: u64,
) -> Result<Option<(f64, usize, f64)>, CodsError> {
    let counts =
        SampleCounts { matches: config.train.matches, non_matches: config.train.non_matches };
    let (a, b) = split.random_pair(rng)?;
    let samples = sample_pair(&a, &b, counts, rng);
    if samples.matches.is_empty() {
        return Ok(None);
    }
    let input = pair_input(&a, &b, net.spec().input);
    let descriptors = net.forward_t(&input, config.train.batch_statistics);
    let parts =
        contrastive_loss(&descriptors.get(0), &descriptors.get(1), &samples, config.train.margin);
    let lr = learning_rate(config, iteration);
    adam.set_lr(lr);
    adam.zero_grad();
    parts.total.backward();
    adam.step();
    Ok(Some((parts.total.double_value(&[]), samples.matches.len(), lr)))
}

/// Times `iterations` training iterations (after 2 warm-up iterations) on `data/train` with a
/// fresh network of the config's shape; nothing is written. Returns seconds per iteration.
pub fn bench(
    config: &CodsConfig,
    seed: u64,
    data: &Path,
    iterations: usize,
) -> Result<Vec<f64>, CodsError> {
    flush_denormals();
    let mut split = Split::open(data, "train")?;
    let (vs, net) = new_network(config.net.spec(), seed, config.train.zero_init_residual);
    let mut adam = Adam::new(&vs, adam_config(config));
    let mut rng = SplitMix64::new(seed);
    let mut times = Vec::with_capacity(iterations);
    let mut tries = 0;
    while times.len() < iterations {
        let clock = Instant::now();
        let stepped = train_step(&net, &mut adam, &mut split, &mut rng, config, 0)?.is_some();
        tries += 1;
        if tries > 1000 + iterations {
            return Err(CodsError::NoMatches(split.dir().to_path_buf()));
        }
        if stepped && tries > 2 {
            times.push(clock.elapsed().as_secs_f64());
        }
    }
    Ok(times)
}

/// Trains on `paths.data/train` for `config.train.iterations` iterations in all. With `resume`,
/// continues from `paths.out/checkpoint`; without it, refuses a run folder that has one.
pub fn train(
    config: &CodsConfig,
    seed: u64,
    paths: &TrainPaths,
    resume: bool,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainSummary, CodsError> {
    flush_denormals();
    let mut split = Split::open(&paths.data, "train")?;
    let spec = config.net.spec();
    let (mut vs, net) = new_network(spec, seed, config.train.zero_init_residual);
    let mut adam = Adam::new(&vs, adam_config(config));
    std::fs::create_dir_all(&paths.out)
        .map_err(|e| CodsError::Io { path: paths.out.clone(), source: e })?;
    let has_checkpoint =
        checkpoint_dir(&paths.out).exists() || paths.out.join(".checkpoint.old").exists();
    let (mut iteration, mut rng) = if has_checkpoint {
        if !resume {
            return Err(CodsError::RunExists(paths.out.clone()));
        }
        let state = load_checkpoint(&paths.out, &mut vs, &mut adam, spec)?;
        tracing::info!(
            iteration = state.iteration,
            "resuming CODs training from {}",
            paths.out.display()
        );
        (state.iteration, SplitMix64::new(state.rng_state))
    } else {
        (0, SplitMix64::new(seed ^ 0xC0D5))
    };
    let started_at = iteration;
    let total = config.train.iterations;
    let clock = Instant::now();
    let mut recent = std::collections::VecDeque::with_capacity(100);
    let mut pairs_without_matches = 0;
    let state = |iteration, rng: &SplitMix64| CheckpointState {
        iteration,
        rng_state: rng.state(),
        input: spec.input,
        width: spec.width,
        descriptor_dim: spec.descriptor_dim,
    };
    while iteration < total {
        let Some(step) = train_step(&net, &mut adam, &mut split, &mut rng, config, iteration)?
        else {
            pairs_without_matches += 1;
            if pairs_without_matches >= 1000 {
                return Err(CodsError::NoMatches(split.dir().to_path_buf()));
            }
            continue;
        };
        pairs_without_matches = 0;
        let (loss, matches, lr) = step;
        iteration += 1;
        if recent.len() == 100 {
            recent.pop_front();
        }
        recent.push_back(loss);
        progress(&TrainProgress { iteration, total, loss, matches, lr });
        let every = config.train.checkpoint_every;
        if (every > 0 && iteration % every == 0) || iteration == total {
            save_checkpoint(&paths.out, &vs, &adam, &state(iteration, &rng))?;
        }
    }
    if iteration == started_at {
        // Nothing to do (already trained that far): still leave the weights file in place.
        save_checkpoint(&paths.out, &vs, &adam, &state(iteration, &rng))?;
    }
    let seconds = clock.elapsed().as_secs_f64();
    let done = iteration - started_at;
    Ok(TrainSummary {
        started_at,
        iterations: iteration,
        final_loss: if recent.is_empty() {
            f64::NAN
        } else {
            recent.iter().sum::<f64>() / recent.len() as f64
        },
        seconds,
        iterations_per_s: if seconds > 0.0 { done as f64 / seconds } else { 0.0 },
        weights: paths.out.join("weights.safetensors"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::tests::write_plane_dataset;
    use pickfleet_nets::seed::seeded;
    use tch::Device;

    fn tiny_config(iterations: u64) -> CodsConfig {
        let mut config = CodsConfig::default();
        config.net.width = 0.0625;
        config.train.iterations = iterations;
        config.train.matches = 20;
        config.train.non_matches = 40;
        config.train.checkpoint_every = 2;
        config.train.lr = 1e-3;
        config
    }

    #[test]
    fn zero_init_residual_starts_every_block_as_the_identity() {
        let spec = CodsNetSpec { input: InputMode::Rgbd, width: 0.125, descriptor_dim: 8 };
        let (vs, net) = new_network(spec, 3, true);
        let vars = vs.variables();
        let zeroed = vars.keys().filter(|n| n.ends_with(".bn2.weight")).count();
        assert_eq!(zeroed, 16);
        for (name, tensor) in vars.iter().filter(|(n, _)| n.contains("bn") && n.ends_with("weight"))
        {
            let zero = tensor.abs().max().double_value(&[]) == 0.0;
            assert_eq!(zero, name.starts_with("layer") && name.ends_with(".bn2.weight"), "{name}");
        }
        // A block without projection passes its input through unchanged (ReLU of a ReLU
        // output): layer1 output equals the max-pooled stem output.
        let xs = seeded(1, || tch::Tensor::randn([1, 4, 32, 32], (tch::Kind::Float, Device::Cpu)));
        let f = net.forward_features(&xs, false);
        let pooled = f.conv1.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        assert!(f.layer1.allclose(&pooled, 1e-6, 1e-6, false));
        let (vs, _) = new_network(spec, 3, false);
        // (tch starts batch-norm scales uniform in [0, 1].)
        assert!(vs.variables()["layer1.0.bn2.weight"].abs().max().double_value(&[]) > 0.0);
    }

    #[test]
    fn learning_rate_decays_stepwise() {
        let mut config = CodsConfig::default();
        config.train.lr = 1.0;
        config.train.lr_decay_every = 10;
        assert_eq!(learning_rate(&config, 9), 1.0);
        assert!((learning_rate(&config, 10) - 0.9).abs() < 1e-12);
        assert!((learning_rate(&config, 25) - 0.81).abs() < 1e-12);
    }

    #[test]
    fn interrupted_and_resumed_training_equals_one_straight_run() {
        let dir = tempfile::tempdir().unwrap();
        write_plane_dataset(dir.path(), "train", 2, 3, 16);
        let paths =
            |name: &str| TrainPaths { data: dir.path().to_path_buf(), out: dir.path().join(name) };
        let straight = train(&tiny_config(4), 5, &paths("straight"), false, &mut |_| {}).unwrap();
        assert_eq!(straight.iterations, 4);
        assert!(straight.final_loss.is_finite());

        let mut seen = Vec::new();
        train(&tiny_config(2), 5, &paths("split"), false, &mut |p| seen.push(p.iteration)).unwrap();
        // Without --resume an existing run is refused.
        let refused = train(&tiny_config(4), 5, &paths("split"), false, &mut |_| {}).unwrap_err();
        assert!(matches!(refused, CodsError::RunExists(_)), "{refused}");
        let resumed =
            train(&tiny_config(4), 5, &paths("split"), true, &mut |p| seen.push(p.iteration))
                .unwrap();
        assert_eq!(resumed.started_at, 2);
        assert_eq!(seen, vec![1, 2, 3, 4]);
        let a = weights::read(&dir.path().join("straight/weights.safetensors")).unwrap();
        let b = weights::read(&dir.path().join("split/weights.safetensors")).unwrap();
        for (name, tensor) in &a {
            assert!(tensor.allclose(&b[name], 1e-6, 1e-7, false), "{name} differs after resume");
        }
    }

    #[test]
    fn batch_statistics_training_saves_the_updated_running_statistics() {
        let dir = tempfile::tempdir().unwrap();
        write_plane_dataset(dir.path(), "train", 1, 2, 16);
        let paths = TrainPaths { data: dir.path().to_path_buf(), out: dir.path().join("run") };
        let mut config = tiny_config(2);
        config.train.batch_statistics = true;
        train(&config, 1, &paths, false, &mut |_| {}).unwrap();
        let saved = weights::read(&paths.out.join("weights.safetensors")).unwrap();
        let mean = saved["bn1.running_mean"].abs().max().double_value(&[]);
        assert!(mean > 0.0, "bn1.running_mean kept 0");
        let var = &saved["layer4.2.bn2.running_var"];
        assert!((var - 1.0).abs().max().double_value(&[]) > 1e-4, "running_var kept 1");
        // Without batch statistics they stay 0 and 1.
        config.train.batch_statistics = false;
        let paths = TrainPaths { data: dir.path().to_path_buf(), out: dir.path().join("fixed") };
        train(&config, 1, &paths, false, &mut |_| {}).unwrap();
        let saved = weights::read(&paths.out.join("weights.safetensors")).unwrap();
        assert_eq!(saved["bn1.running_mean"].abs().max().double_value(&[]), 0.0);
    }

    #[test]
    fn resuming_with_another_network_shape_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        write_plane_dataset(dir.path(), "train", 1, 2, 16);
        let paths = TrainPaths { data: dir.path().to_path_buf(), out: dir.path().join("run") };
        train(&tiny_config(2), 1, &paths, false, &mut |_| {}).unwrap();
        let mut other = tiny_config(4);
        other.net.input = InputMode::Depth;
        let error = train(&other, 1, &paths, true, &mut |_| {}).unwrap_err().to_string();
        assert!(error.contains("state.json") && error.contains("input rgbd"), "{error}");
    }
}
