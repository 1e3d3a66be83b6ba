//! `pickfleet pipeline [--name N] [--from-scratch]`: the paper's whole job as one resumable
//! command, every output under `{pipeline.runs_dir}/N/` (default `runs/default/`):
//!
//! 1. `dataset/` — the CODs multi-view dataset (`pipeline.dataset_scenes` × `dataset_views`),
//! 2. `cods/` — CODs training (`pipeline.cods_iterations`; `cods/weights.safetensors`),
//! 3. `cods-eval.json` — its matching error on the test and novel splits,
//! 4. `checkpoints/` — fleet training (`launch --resume`) until the learner has received
//!    `pipeline.fleet_env_steps` env steps,
//! 5. `eval.json`, `eval.md` — the evaluation table of the newest checkpoint on `eval.cells`
//!    (`pipeline.eval_episodes` episodes each, the rows of `pickfleet eval`).
//!
//! A stage whose output exists and is whole is skipped ([`stages`] keeps a record of each
//! finished stage with the budget it met); an interrupted stage resumes (the dataset writer and
//! CODs training resume by themselves, the fleet from its newest checkpoint). With
//! `policy.cods_weights` naming an existing file, stages 1–3 are skipped unless
//! `--from-scratch`. Ctrl-C stops the stage in progress; running the command again resumes.

mod stages;

use crate::cmd::progress::Progress;
use crate::common_args::CommonArgs;
use anyhow::{Context, Result, bail};
use clap::Args;
use pickfleet_config::Config;
use stages::{RunDir, Whole};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Debug, Args)]
pub struct PipelineCmd {
    /// Run name: everything goes to `{pipeline.runs_dir}/NAME/`.
    #[arg(long, default_value = "default")]
    name: String,
    /// Build the dataset and train CODs even when policy.cods_weights names a trained model.
    #[arg(long)]
    from_scratch: bool,
    #[command(flatten)]
    common: CommonArgs,
}

impl PipelineCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        if self.name.is_empty() || self.name.contains(['/', '\\']) || self.name.starts_with('.') {
            bail!("--name `{}`: a plain folder name, please", self.name);
        }
        let run = RunDir::new(config.pipeline.runs_dir.join(&self.name))?;
        let stop = Arc::new(AtomicBool::new(false));
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(signal, Arc::clone(&stop))
                .context("installing a signal handler")?;
        }
        tracing::info!("pipeline run folder {}", run.root().display());
        let mut report = serde_json::Map::new();

        let given = &config.policy.cods_weights;
        // A trained model is configured (by default the shipped one); "untrained" means none.
        let shipped = given.as_os_str() != pickfleet_nets::model_card::UNTRAINED
            && !given.as_os_str().is_empty();
        if shipped && !self.from_scratch && !given.is_file() {
            bail!(
                "policy.cods_weights = {} does not exist (set it to \"untrained\", or pass --from-scratch to train CODs in the run folder)",
                given.display()
            );
        }
        let cods_weights = if shipped && !self.from_scratch {
            for stage in ["dataset", "cods-train", "cods-eval"] {
                tracing::info!("{stage}: skipped (policy.cods_weights = {})", given.display());
            }
            report.insert("cods_weights".into(), serde_json::json!(given));
            given.clone()
        } else {
            let p = &config.pipeline;
            let budget = serde_json::json!({
                "scenes": p.dataset_scenes,
                "views": p.dataset_views,
                "resolution": config.cods.dataset.resolution,
            });
            let ds = run.stage("dataset", budget, Whole::ByRecord, || {
                Ok((dataset(&config, &run, &stop)?, true))
            })?;
            report.insert("dataset".into(), ds.json());
            let budget = serde_json::json!({ "iterations": p.cods_iterations });
            let tr = run.stage("cods-train", budget, Whole::ByRecord, || {
                Ok((cods_train(&config, &run, &stop)?, true))
            })?;
            report.insert("cods_train".into(), tr.json());
            let weights = run.cods().join("weights.safetensors");
            let budget = serde_json::json!({
                "iterations": p.cods_iterations,
                "pairs": config.cods.eval.pairs,
                "points": config.cods.eval.points,
            });
            let ev = run.stage("cods-eval", budget, Whole::ByRecord, || {
                Ok((cods_eval(&config, &run, &weights)?, true))
            })?;
            report.insert("cods_eval".into(), ev.json());
            weights
        };

        // The fleet is whole when its newest checkpoint has the budget's env steps.
        let keep = config.checkpoint.keep;
        let budget = config.pipeline.fleet_env_steps;
        let reached = |steps: Option<(PathBuf, u64)>| steps.is_some_and(|(_, s)| s >= budget);
        let whole = if reached(stages::newest_checkpoint(&run.checkpoints(), keep)?) {
            Whole::Yes
        } else {
            Whole::No
        };
        let fl = run.stage(
            "fleet",
            serde_json::json!({ "env_steps": budget, "cods_weights": cods_weights }),
            whole,
            || {
                let result = self.fleet(&config, &run, &cods_weights)?;
                let finished = reached(stages::newest_checkpoint(&run.checkpoints(), keep)?);
                Ok((result, finished))
            },
        )?;
        report.insert("fleet".into(), fl.json());
        if !reached(stages::newest_checkpoint(&run.checkpoints(), keep)?) {
            interrupted("fleet");
        }

        let (newest, _) = stages::newest_checkpoint(&run.checkpoints(), keep)?
            .context("the fleet stage left no checkpoint")?;
        let budget = serde_json::json!({
            "cells": config.eval.cells,
            "set": config.eval.set.name(),
            "seed": config.eval.seed,
            "episodes": config.pipeline.eval_episodes,
            "checkpoint": newest.file_name().map(|n| n.to_string_lossy().to_string()),
        });
        let table = run.stage("eval-table", budget, Whole::ByRecord, || {
            Ok((eval_table(&config, &run, &newest, &stop)?, true))
        })?;
        report.insert("eval_table".into(), table.json());
        if let Some(md) = table.result["markdown"].as_str() {
            println!("{md}");
        }
        self.common.emit_json(&serde_json::Value::Object(report));
        Ok(())
    }

    /// Stage 4: the fleet, resumed from its newest checkpoint, until the learner has received
    /// `pipeline.fleet_env_steps` env steps (or Ctrl-C).
    fn fleet(
        &self,
        config: &Config,
        run: &RunDir,
        cods_weights: &std::path::Path,
    ) -> Result<serde_json::Value> {
        let quote = |p: &std::path::Path| format!("'{}'", p.display());
        let mut overrides = self.common.overrides.clone();
        overrides.extend([
            format!("checkpoint.dir={}", quote(&run.checkpoints())),
            format!("policy.cods_weights={}", quote(cods_weights)),
            format!("learner.total_env_steps={}", config.pipeline.fleet_env_steps),
            // The budget is env steps; a run may take several invocations.
            "learner.max_secs=0".to_string(),
        ]);
        let common = CommonArgs { overrides, json: false, ..self.common.clone() };
        let total = config.pipeline.fleet_env_steps;
        let bar = Arc::new(std::sync::Mutex::new(Progress::new("fleet env steps", total)));
        let shown = Arc::clone(&bar);
        let report = crate::cmd::processes::launch_fleet(
            &common,
            true,
            Box::new(move |status| {
                let mut bar = shown.lock().unwrap_or_else(|p| p.into_inner());
                let eval = status.eval.first().map_or(String::new(), |c| {
                    format!(" eval {} completion {:.2}", c.cell, c.completion)
                });
                bar.set(
                    status.env_steps.min(total),
                    &format!("v{} {:.1} steps/s{eval}", status.version, status.steps_per_s),
                );
            }),
        )?;
        bar.lock().unwrap_or_else(|p| p.into_inner()).finish();
        Ok(report.json())
    }
}

/// Says the pipeline stopped during `stage` and ends the process (success: a user's stop).
fn interrupted(stage: &str) -> ! {
    eprintln!("pickfleet pipeline: stopped during {stage}; run the same command again to resume");
    std::process::exit(0)
}

/// Stage 1: the dataset (resumes a partly written one).
fn dataset(config: &Config, run: &RunDir, stop: &AtomicBool) -> Result<serde_json::Value> {
    use pickfleet_sim::Split;
    use pickfleet_sim::dataset::{DatasetPlan, write_dataset};
    let plan = DatasetPlan {
        scenes: config.pipeline.dataset_scenes,
        views: config.pipeline.dataset_views,
        splits: Split::ALL.to_vec(),
        seed: config.seed,
    };
    let total = plan.splits.len() * plan.scenes * plan.views;
    let mut bar = Progress::new("dataset views", total as u64);
    let summary =
        write_dataset(&config.sim, &config.cods.dataset, &plan, &run.dataset(), &mut |p| {
            if stop.load(Ordering::Relaxed) {
                interrupted("dataset");
            }
            bar.set(p.done as u64, &format!("{} resumed", p.skipped));
        })?;
    bar.finish();
    Ok(serde_json::to_value(summary)?)
}

/// Stage 2: CODs training (resumes from its checkpoint).
fn cods_train(config: &Config, run: &RunDir, stop: &AtomicBool) -> Result<serde_json::Value> {
    tch::set_num_threads(config.cods.threads as i32);
    let mut cods = config.cods.clone();
    cods.train.iterations = config.pipeline.cods_iterations;
    let paths = pickfleet_cods::TrainPaths { data: run.dataset(), out: run.cods() };
    let mut bar = Progress::new("cods train", cods.train.iterations);
    let summary = pickfleet_cods::train(&cods, config.seed, &paths, true, &mut |p| {
        if stop.load(Ordering::Relaxed) {
            interrupted("cods-train (it resumes from its last checkpoint)");
        }
        bar.set(p.iteration, &format!("loss {:.4}", p.loss));
    })?;
    bar.finish();
    Ok(serde_json::to_value(summary)?)
}

/// Stage 3: matching error of the trained CODs weights on the test and novel splits.
fn cods_eval(
    config: &Config,
    run: &RunDir,
    weights: &std::path::Path,
) -> Result<serde_json::Value> {
    tch::set_num_threads(config.cods.threads as i32);
    let (_vs, net) = pickfleet_cods::load_network(config.cods.net.spec(), weights)?;
    let mut out = serde_json::Map::new();
    let mut bar = Progress::new("cods eval splits", 2);
    for (i, split) in ["test", "novel"].into_iter().enumerate() {
        let mut data = pickfleet_cods::data::Split::open(&run.dataset(), split)?;
        let report = pickfleet_cods::evaluate(&net, &mut data, &config.cods.eval, config.seed)?;
        tracing::info!(split, matching_error = report.matching_error, "cods eval");
        out.insert(split.into(), serde_json::to_value(report)?);
        bar.set(i as u64 + 1, split);
    }
    bar.finish();
    let json = serde_json::Value::Object(out);
    stages::write_json(&run.root().join("cods-eval.json"), &json)?;
    Ok(json)
}

/// Stage 5: the evaluation table of checkpoint `newest` on `eval.cells`.
fn eval_table(
    config: &Config,
    run: &RunDir,
    newest: &std::path::Path,
    stop: &AtomicBool,
) -> Result<serde_json::Value> {
    let cells = config.eval.parsed_cells()?;
    let episodes = config.pipeline.eval_episodes;
    let mut bar = Progress::new("eval episodes", (cells.len() * episodes) as u64);
    let mut done = 0;
    let rows = crate::cmd::eval::checkpoint_table(config, newest, &cells, episodes, &mut || {
        if stop.load(Ordering::Relaxed) {
            interrupted("eval-table");
        }
        done += 1;
        bar.set(done, "");
    })?;
    bar.finish();
    let markdown = crate::cmd::eval::markdown_table(&rows);
    stages::write_json(&run.root().join("eval.json"), &serde_json::json!(rows))?;
    std::fs::write(run.root().join("eval.md"), format!("{markdown}\n"))
        .with_context(|| format!("writing {}", run.root().join("eval.md").display()))?;
    Ok(serde_json::json!({ "rows": rows, "markdown": markdown }))
}
