//! `pickfleet train --bench N`: times the two costs of training at the configured sizes —
//! policy inference per environment step (one observation, no-grad, as the actors run it, in
//! `actor.precision`) and learner throughput (samples/s of full updates: `learner.epochs` passes
//! of minibatches, in `learner.precision`). The observations are real: episodes of the
//! simulator's train split with random valid picks.

use anyhow::{Context, Result};
use pickfleet_actor::policy::pick_obs;
use pickfleet_config::Config;
use pickfleet_learner::ac::{Batch, Batcher, Trainer};
use pickfleet_nets::PolicyNet;
use pickfleet_nets::device::supported_precision;
use pickfleet_sim::{Env, Obs, SimRng, Split, heuristics};
use pickfleet_stats::median;
use pickfleet_transport::wire::{ImageDims, StepRecord, TrajectoryChunk};
use std::time::Instant;

use super::common::thread_cpu_secs;

/// `steps` observations from random-valid episodes, as one chunk per observation.
fn observations(config: &Config, steps: usize) -> Result<Vec<Obs>> {
    let mut env = Env::new(&config.sim, Split::Train)?;
    let mut rng = SimRng::new(config.seed);
    let mut out = Vec::with_capacity(steps);
    let mut obs = env.reset(config.seed);
    while out.len() < steps {
        out.push(obs.clone());
        let step = env.step(heuristics::random_valid(&obs, &mut rng))?;
        obs = if step.done { env.reset(rng.next_u64()) } else { step.obs };
    }
    Ok(out)
}

/// A batch of one-step episodes, one chunk per frame, their actions spread over the action map
/// (shifted by `round`) and their rewards mixed: what the learner benchmark and `check kernels`
/// update on.
pub(crate) fn one_step_batch(config: &Config, frames: &[Obs], round: usize) -> Result<Batch> {
    let (map_h, map_w) = config.sim.action_map();
    let dims = ImageDims {
        height: frames[0].height as u32,
        width: frames[0].width as u32,
        map_height: map_h as u32,
        map_width: map_w as u32,
    };
    let mut batcher = Batcher::new(config.learner.gamma, config.learner.gae_lambda, u64::MAX);
    for (i, obs) in frames.iter().enumerate() {
        let step = StepRecord {
            episode_id: i as u64,
            action_x: ((i * 7 + round) % map_w) as u32,
            action_y: ((i * 3) % map_h) as u32,
            behaviour_log_prob: -((map_w * map_h) as f32).ln(),
            value: 0.0,
            reward: if i % 3 == 0 { 0.1 } else { -0.1 },
            done: true,
        };
        let chunk = TrajectoryChunk::new(
            0,
            0,
            dims,
            vec![step],
            obs.rgb.clone(),
            obs.depth.clone(),
            obs.valid.clone(),
        )?;
        batcher.offer(chunk, 0);
    }
    batcher.take(frames.len()).context("a batch of every frame")
}

/// Runs the benchmark and returns its JSON report.
pub fn run(mut policy: PolicyNet, config: &Config, iterations: usize) -> Result<serde_json::Value> {
    let batch_steps = config.learner.batch_steps;
    let device = policy.trainable().device();
    let inference_precision = supported_precision(config.actor.precision, device, "inference");
    let learner_precision = supported_precision(config.learner.precision, device, "learner");
    policy.set_precision(inference_precision);
    let frames = observations(config, batch_steps.max(iterations))?;
    let mut infer_ms = Vec::with_capacity(iterations);
    let mut infer_cpu_ms = Vec::with_capacity(iterations);
    let _ = policy.act(&[pick_obs(&frames[0])], false, &[0.5]); // warm-up
    for (i, obs) in frames.iter().take(iterations).enumerate() {
        let (started, cpu) = (Instant::now(), thread_cpu_secs());
        let _ = policy.act(&[pick_obs(obs)], false, &[(i as f64 * 0.37) % 1.0]);
        infer_ms.push(started.elapsed().as_secs_f64() * 1e3);
        infer_cpu_ms.push((thread_cpu_secs() - cpu) * 1e3);
    }
    let (map_h, map_w) = config.sim.action_map();
    policy.set_precision(learner_precision);
    let mut trainer = Trainer::new(policy, &config.learner, config.seed);
    let mut samples_per_s = Vec::new();
    let mut samples_per_cpu_s = Vec::new();
    for round in 0..3 {
        let batch = one_step_batch(config, &frames[..batch_steps], round)?;
        let (started, cpu) = (Instant::now(), thread_cpu_secs());
        let stats = trainer.update(&batch);
        samples_per_s.push(stats.samples as f64 / started.elapsed().as_secs_f64());
        samples_per_cpu_s.push(stats.samples as f64 / (thread_cpu_secs() - cpu));
    }
    Ok(serde_json::json!({
        "variant": config.policy.variant.name(),
        "resolution": config.sim.camera.resolution,
        "action_map": [map_h, map_w],
        "trainable_parameters": trainer.policy.trainable_parameters(),
        "frozen_parameters": trainer.policy.frozen_parameters(),
        "threads": config.learner.threads,
        "inference_precision": inference_precision.name(),
        "learner_precision": learner_precision.name(),
        "inference_ms_median": median(&mut infer_ms),
        "inference_cpu_ms_median": median(&mut infer_cpu_ms),
        "inference_iterations": iterations,
        "learner_samples_per_s_median": median(&mut samples_per_s),
        "learner_samples_per_cpu_s_median": median(&mut samples_per_cpu_s),
        "learner_epochs": config.learner.epochs,
        "learner_batch_steps": batch_steps,
    }))
}
