//! `pickfleet check kernels`: runs, at the configured widths, what the learner and the actors ask
//! of libtorch's CPU kernels for every policy variant — a gradient in each memory layout, a
//! learner update, an inference — and fails unless every loss and output is finite and the
//! weight gradient of every 1×1 projection of the trainable stream (the ResNet shortcuts,
//! strided or not), run at its input's shape in the network, computed channels-last equals the
//! channels-first one within [`GRADIENT_TOLERANCE`]. (Compared layer by layer: through a whole
//! untrained network, rounding-level differences flip ReLUs and move the gradients by more.)
//!
//! oneDNN picks its kernels by the CPU it runs on, so one machine tests another's kernels only
//! under `ONEDNN_MAX_CPU_ISA` (a cap: `AVX2`, `AVX`, …). The end-to-end test runs this command
//! in a subprocess per cap with `ONEDNN_VERBOSE=1` and reads the ISA oneDNN reports.

use super::bench::train::one_step_batch;
use crate::common_args::CommonArgs;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use pickfleet_actor::policy::pick_obs;
use pickfleet_config::{Config, PolicyVariant, Precision};
use pickfleet_learner::ac::Trainer;
use pickfleet_nets::device::supported_precision;
use pickfleet_nets::fold::{ConvBn, Exec};
use pickfleet_nets::policy_io::to_channels_last;
use pickfleet_nets::{PolicyInput, PolicyNet, PolicySpec};
use pickfleet_sim::{Env, Obs, Split};
use std::time::Instant;
use tch::{Kind, Tensor};

/// Largest difference allowed between a projection's weight gradient computed channels-last and
/// channels-first, relative to the largest magnitude of the channels-first one (f32 rounding in
/// another summation order is ~1e-6; the kernel fault this guards against was off by 600×).
pub const GRADIENT_TOLERANCE: f64 = 1e-4;

#[derive(Debug, Args)]
pub struct CheckCmd {
    #[command(subcommand)]
    what: CheckWhat,
}

#[derive(Debug, Subcommand)]
enum CheckWhat {
    /// Gradients, a learner update and an inference of every policy variant at the configured
    /// widths: finite, and the same in both memory layouts.
    Kernels(KernelsArgs),
}

#[derive(Debug, Args)]
struct KernelsArgs {
    /// Variants to check, comma-separated (default: all six).
    #[arg(long, value_delimiter = ',', value_name = "VARIANT")]
    variants: Vec<String>,
    /// Observations per batch (the paper's widths at 256² fit a batch of 1).
    #[arg(long, default_value_t = 2)]
    batch: usize,
    #[command(flatten)]
    common: CommonArgs,
}

impl CheckCmd {
    pub fn run(self) -> Result<()> {
        match self.what {
            CheckWhat::Kernels(args) => args.run(),
        }
    }
}

impl KernelsArgs {
    fn run(self) -> Result<()> {
        let mut config = self.common.load_config()?;
        let variants = parse_variants(&self.variants)?;
        if self.batch == 0 {
            bail!("--batch must be at least 1");
        }
        tch::set_num_threads(config.learner.threads as i32);
        pickfleet_nets::device::flush_denormals();
        // An untrained CODs stream is written to a folder of the check's own.
        let scratch = tempfile::tempdir().context("creating a scratch folder")?;
        config.checkpoint.dir = scratch.path().join("checkpoints");
        config.learner.batch_steps = self.batch;
        config.learner.minibatch_steps = self.batch;
        config.learner.epochs = 1;
        let cods = pickfleet_learner::process::resolve_cods_weights(&config)?;
        let obs = observations(&config, self.batch)?;
        let mut reports = Vec::new();
        let mut failures = Vec::new();
        for variant in variants {
            config.policy.variant = variant;
            let report = check_variant(&config, &cods, &obs)
                .with_context(|| format!("checking variant {}", variant.name()))?;
            tracing::info!("check kernels: {report}");
            if let Some(why) = report["failure"].as_str() {
                failures.push(format!("{}: {why}", variant.name()));
            }
            reports.push(report);
        }
        self.common.emit_json(&serde_json::json!({
            "resolution": config.sim.camera.resolution,
            "depth_width": config.policy.depth_width,
            "decoder_width": config.policy.decoder_width,
            "batch": self.batch,
            "variants": reports,
            "passed": failures.is_empty(),
        }));
        if !failures.is_empty() {
            bail!("kernel check failed: {}", failures.join("; "));
        }
        Ok(())
    }
}

fn parse_variants(names: &[String]) -> Result<Vec<PolicyVariant>> {
    if names.is_empty() {
        return Ok(PolicyVariant::ALL.to_vec());
    }
    names
        .iter()
        .map(|name| {
            PolicyVariant::ALL.into_iter().find(|v| v.name() == name).with_context(|| {
                let known: Vec<&str> = PolicyVariant::ALL.iter().map(|v| v.name()).collect();
                format!(
                    "unknown variant `{name}` in --variants (expected one of {})",
                    known.join(", ")
                )
            })
        })
        .collect()
}

/// `n` observations of the train split (bins of consecutive seeds, their first view).
fn observations(config: &Config, n: usize) -> Result<Vec<Obs>> {
    let mut env = Env::new(&config.sim, Split::Train)?;
    Ok((0..n as u64).map(|i| env.reset(config.seed + i)).collect())
}

/// One variant's checks, as a JSON report; `failure` names what failed.
fn check_variant(
    config: &Config,
    cods: &std::path::Path,
    obs: &[Obs],
) -> Result<serde_json::Value> {
    let started = Instant::now();
    let spec = PolicySpec::from_config(config);
    let mut policy = PolicyNet::new(spec, cods, tch::Device::Cpu, config.seed)?;
    let input =
        PolicyInput::from_obs(&obs.iter().map(pick_obs).collect::<Vec<_>>(), tch::Device::Cpu);
    let mut failures = Vec::new();

    // Each 1×1 projection's weight gradient in both layouts, in f32, at its input's shape in
    // this network (the same code path as the network's own forward).
    policy.set_precision(Precision::F32);
    let (height, width) = (obs[0].height as i64, obs[0].width as i64);
    let mut projections = Vec::new();
    for p in policy.projections(height, width) {
        let [c, h, w] = p.input;
        tch::manual_seed(17);
        let xs = Tensor::randn([obs.len() as i64, c, h, w], (Kind::Float, tch::Device::Cpu));
        let first = projection_gradient(p.conv, &xs, false);
        let last = projection_gradient(p.conv, &xs, true);
        let scale = first.abs().max().double_value(&[]).max(f64::MIN_POSITIVE);
        let relative = (&last - &first).abs().max().double_value(&[]) / scale;
        if relative.is_nan() || relative > GRADIENT_TOLERANCE {
            failures.push(format!(
                "the weight gradient of {} differs between layouts by {relative:.3e} of its \
                 largest value (tolerance {GRADIENT_TOLERANCE:e})",
                p.name
            ));
        }
        let shape = p.conv.shape();
        projections.push(serde_json::json!({
            "name": p.name,
            "input": [obs.len() as i64, c, h, w],
            "c_out": shape.c_out,
            "stride": shape.stride,
            "max_abs": scale,
            "relative_difference": relative,
        }));
    }

    // A learner update and an inference, in the precision the learner and the actors would run.
    let precision = supported_precision(config.learner.precision, tch::Device::Cpu, "check");
    policy.set_precision(precision);
    let mut trainer = Trainer::new(policy, &config.learner, config.seed);
    let stats = trainer.update(&one_step_batch(config, obs, 0)?);
    let losses = [stats.policy_loss, stats.value_loss, stats.entropy, stats.grad_norm];
    if losses.iter().any(|l| !l.is_finite()) {
        failures.push(format!("the update's losses are not finite: {losses:?}"));
    }
    let out = trainer.policy.forward_inference(&input);
    let finite = |t: &Tensor| t.isfinite().all().int64_value(&[]) == 1;
    let inference_finite = finite(&out.logits) && finite(&out.value);
    if !inference_finite {
        failures.push("the inference's logits or values are not finite".into());
    }
    Ok(serde_json::json!({
        "variant": config.policy.variant.name(),
        "precision": precision.name(),
        "projections": projections,
        "update": stats,
        "inference_finite": inference_finite,
        "secs": started.elapsed().as_secs_f64(),
        "failure": (!failures.is_empty()).then(|| failures.join("; ")),
    }))
}

/// The weight gradient of `conv` (as the network runs it, batch norm folded) for a fixed random
/// output gradient, its input `xs` stored channels-last or channels-first.
fn projection_gradient(conv: &ConvBn, xs: &Tensor, channels_last: bool) -> Tensor {
    let xs = if channels_last { to_channels_last(xs) } else { xs.contiguous() };
    let mut grad = conv.weight().grad();
    if grad.defined() {
        let _ = grad.zero_();
    }
    let ys = conv.forward(&xs, Exec::Folded { kind: Kind::Float, reuse: false });
    tch::manual_seed(18);
    let dy = Tensor::randn(ys.size(), (Kind::Float, ys.device()));
    (ys * dy).sum(Kind::Float).backward();
    let out = conv.weight().grad().copy();
    let _ = conv.weight().grad().zero_();
    out
}
