//! `pickfleet cods train|eval|bench`: trains the CODs descriptor network on a dataset written by
//! `pickfleet dataset`, evaluates matching error and accuracy (with figures), and times training
//! iterations.

use crate::cmd::progress::Progress;
use crate::common_args::CommonArgs;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use pickfleet_cods::TrainPaths;
use pickfleet_cods::data::Split;
use pickfleet_stats::median;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct CodsCmd {
    #[command(subcommand)]
    action: CodsAction,
}

#[derive(Debug, Subcommand)]
enum CodsAction {
    /// Train on DIR/train; writes OUT/weights.safetensors and OUT/checkpoint/.
    Train(TrainArgs),
    /// Matching error and accuracy of weights (or of an untrained network) on a split.
    Eval(EvalArgs),
    /// Time training iterations at the configured sizes.
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
struct TrainArgs {
    /// Dataset folder (from `pickfleet dataset`).
    #[arg(long)]
    data: PathBuf,
    /// Run folder.
    #[arg(long)]
    out: PathBuf,
    /// Continue the run in --out from its checkpoint.
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Debug, Args)]
struct EvalArgs {
    /// Dataset folder.
    #[arg(long)]
    data: PathBuf,
    /// Weights file (safetensors) or a training run folder (its weights.safetensors).
    #[arg(long, required_unless_present = "untrained")]
    weights: Option<PathBuf>,
    /// Evaluate a freshly initialized network (seeded by `seed`) instead.
    #[arg(long, conflicts_with = "weights")]
    untrained: bool,
    /// `train`, `test` or `novel`.
    #[arg(long, default_value = "test")]
    split: String,
    /// Write descriptors.png and heatmap.png into this folder.
    #[arg(long)]
    figures: Option<PathBuf>,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Debug, Args)]
struct BenchArgs {
    /// Dataset folder (its train split is used; its resolution is the image size timed).
    #[arg(long)]
    data: PathBuf,
    /// Timed iterations.
    #[arg(long, default_value_t = 20)]
    iterations: usize,
    #[command(flatten)]
    common: CommonArgs,
}

impl CodsCmd {
    pub fn run(self) -> Result<()> {
        match self.action {
            CodsAction::Train(args) => args.run(),
            CodsAction::Eval(args) => args.run(),
            CodsAction::Bench(args) => args.run(),
        }
    }
}

impl TrainArgs {
    fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        tch::set_num_threads(config.cods.threads as i32);
        let paths = TrainPaths { data: self.data.clone(), out: self.out.clone() };
        let mut bar = Progress::new("cods train", config.cods.train.iterations);
        let summary =
            pickfleet_cods::train(&config.cods, config.seed, &paths, self.resume, &mut |p| {
                bar.set(
                    p.iteration,
                    &format!("loss {:.4} matches {} lr {:.2e}", p.loss, p.matches, p.lr),
                );
            })?;
        bar.finish();
        tracing::info!(
            iterations = summary.iterations,
            final_loss = summary.final_loss,
            seconds = summary.seconds,
            iterations_per_s = summary.iterations_per_s,
            "weights in {}",
            summary.weights.display()
        );
        let mut report = serde_json::to_value(&summary)?;
        report["input"] = serde_json::json!(config.cods.net.input.name());
        report["width"] = serde_json::json!(config.cods.net.width);
        self.common.emit_json(&report);
        Ok(())
    }
}

impl EvalArgs {
    fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        tch::set_num_threads(config.cods.threads as i32);
        let spec = config.cods.net.spec();
        let (_vs, net) = match &self.weights {
            Some(path) => {
                let file =
                    if path.is_dir() { path.join("weights.safetensors") } else { path.clone() };
                pickfleet_cods::load_network(spec, &file)?
            }
            None => {
                pickfleet_cods::new_network(spec, config.seed, config.cods.train.zero_init_residual)
            }
        };
        let mut split = Split::open(&self.data, &self.split)?;
        let report = pickfleet_cods::evaluate(&net, &mut split, &config.cods.eval, config.seed)?;
        tracing::info!(
            split = %self.split, matching_error = report.matching_error, accuracy = report.accuracy,
            pairs = report.pairs, points = report.points, "cods eval"
        );
        let mut json = serde_json::to_value(&report)?;
        if let Some(dir) = &self.figures {
            let files = pickfleet_cods::write_figures(
                &net,
                &mut split,
                dir,
                config.seed,
                config.cods.train.margin,
            )
            .with_context(|| format!("writing figures into {}", dir.display()))?;
            json["figures"] = serde_json::json!(files);
        }
        json["split"] = serde_json::json!(self.split);
        json["input"] = serde_json::json!(spec.input.name());
        json["weights"] = serde_json::json!(
            self.weights
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_else(|| "untrained".into())
        );
        if !self.common.json {
            println!(
                "matching_error {:.4}  median {:.4}  accuracy {:.4}  on background {:.4}  \
                 ({} pairs, {} points)",
                report.matching_error,
                report.median_error,
                report.accuracy,
                report.on_background,
                report.pairs,
                report.points
            );
        }
        self.common.emit_json(&json);
        Ok(())
    }
}

impl BenchArgs {
    fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        tch::set_num_threads(config.cods.threads as i32);
        anyhow::ensure!(self.iterations >= 1, "--iterations must be at least 1");
        let mut times =
            pickfleet_cods::bench(&config.cods, config.seed, &self.data, self.iterations)?;
        let median_s = median(&mut times);
        let split = Split::open(&self.data, "train")?;
        let (width, height) = split.image_size();
        let report = serde_json::json!({
            "iteration_s_median": median_s,
            "iterations_per_s": 1.0 / median_s,
            "iterations": self.iterations,
            "width_multiplier": config.cods.net.width,
            "input": config.cods.net.input.name(),
            "image": format!("{width}x{height}"),
            "threads": config.cods.threads,
        });
        if !self.common.json {
            println!(
                "{:.3} s/iteration median ({:.2} it/s) over {} iterations",
                median_s,
                1.0 / median_s,
                self.iterations
            );
        }
        self.common.emit_json(&report);
        Ok(())
    }
}
