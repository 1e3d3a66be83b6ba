//! `pickfleet eval --policy random|heuristic|CKPT …`: runs episodes on a split through the
//! simulator's one `evaluate` loop and reports the paper's metrics (completion, avg_picked,
//! success_rate, with 95 % intervals) plus IK failures, collisions and objects lost, as a table
//! (or JSON with `--json`). The bins come from `[eval]`: the set (`eval.set`: validation, test
//! or legacy — its seeds and object instances, [`pickfleet_config::EvalSet`]), the episodes
//! (`eval.episodes`; `--episodes` overrides the count) and the offset `eval.seed`, so every
//! policy meets the same bins; every row names its set and first seed. A checkpoint policy is
//! rebuilt from the config stored with it (shape, CODs file); the simulator comes from this
//! command's config. `--matrix` runs the paper's table: train/test/novel × 20 and 30 objects
//! (× sampled and greedy for a checkpoint, greedy only with `--greedy`). [`checkpoint_table`]
//! is the same rows on `eval.cells`, for `pickfleet pipeline`. `--gallery DIR` writes the
//! picture of the step that ended every episode that did not complete, with an `index.md`
//! ([`gallery`]).

mod gallery;
mod table;

pub use table::markdown_table;

use crate::common_args::CommonArgs;
use crate::plots::heatmap;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use pickfleet_actor::policy::NetworkPolicy;
use pickfleet_config::{Config, EvalBins, EvalCell, SimConfig};
use pickfleet_nets::checkpoint::{LoadedPolicy, load_policy};
use pickfleet_sim::oracle::{Oracle, OracleConfig};
use pickfleet_sim::policy::{Heuristic, RandomPolicy, stream};
use pickfleet_sim::{Env, EvalObserver, EvalSpec, Policy, SimRng, Split, evaluate_observed};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum HeuristicKind {
    /// Lowest depth variance in a cup-sized window.
    Flattest,
    /// Nearest the camera.
    Highest,
}

/// The policy and the bins of an evaluation (`pickfleet eval`, `pickfleet replay`).
#[derive(Debug, Args)]
pub struct PolicyArgs {
    /// `random` (random valid pixel), `heuristic`, `oracle` (privileged: it queries the
    /// simulator, not the observation alone — the upper bound), or a checkpoint directory.
    #[arg(long)]
    pub policy: String,
    /// Which heuristic `--policy heuristic` runs.
    #[arg(long, value_enum, default_value = "flattest")]
    pub heuristic: HeuristicKind,
    /// Object split.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Objects per episode (default: sim.num_objects).
    #[arg(long)]
    pub objects: Option<usize>,
}

impl PolicyArgs {
    /// The split, the object count and the policy these arguments name, on `bins`.
    pub fn resolve(&self, config: &Config, bins: &EvalBins) -> Result<(Split, usize, Chosen)> {
        let split: Split = self.split.parse()?;
        let objects = self.objects.unwrap_or(config.sim.num_objects);
        Ok((split, objects, choose(&self.policy, self.heuristic, config, bins)?))
    }
}

#[derive(Debug, Args)]
pub struct EvalCmd {
    #[command(flatten)]
    what: PolicyArgs,
    /// Episodes (default: eval.episodes).
    #[arg(long)]
    episodes: Option<usize>,
    /// Checkpoint policies: take the most likely valid pixel instead of sampling.
    #[arg(long)]
    greedy: bool,
    /// Checkpoint policies: write a PNG of the first observation with the action heatmap and
    /// the chosen pixel.
    #[arg(long, value_name = "FILE")]
    heatmap: Option<PathBuf>,
    /// Every split × 20 and 30 objects (× sampled and greedy for a checkpoint; greedy only
    /// with --greedy).
    #[arg(long)]
    matrix: bool,
    /// Write the picture of the step that ended every episode that did not complete (the
    /// chosen cell marked, the cause written on it) and an index.md of them with their seeds to
    /// DIR; with --matrix, one folder per row.
    #[arg(long, value_name = "DIR")]
    gallery: Option<PathBuf>,
    #[command(flatten)]
    common: CommonArgs,
}

/// Builds the policy of one row; `greedy` matters to checkpoints only.
type MakePolicy = Box<dyn Fn(bool) -> Result<Box<dyn Policy>>>;

/// The policy `--policy` names, and what the report says about it.
pub struct Chosen {
    /// Builds the policy for one row (`greedy` matters to checkpoints only); `None` for the
    /// oracle, whose rows also carry its diagnostics.
    make: Option<MakePolicy>,
    /// Fields added to every row.
    about: serde_json::Value,
    /// Whether greedy and sampled differ (a checkpoint).
    pub stochastic: bool,
    /// The checkpoint directory of a network policy (its probability maps are drawn).
    pub checkpoint: Option<PathBuf>,
    /// The name pictures give the policy.
    pub label: String,
}

impl Chosen {
    /// The policy of one row: `greedy` (checkpoints) takes the most likely cell.
    pub fn policy(&self, greedy: bool) -> Result<Box<dyn Policy>> {
        match &self.make {
            Some(make) => make(greedy),
            None => Ok(Box::new(Oracle::new(OracleConfig::default()))),
        }
    }

    /// The checkpoint's network again, to draw its probability maps (`None` for other policies).
    pub fn probability_net(&self) -> Result<Option<pickfleet_nets::PolicyNet>> {
        self.checkpoint.as_deref().map(|dir| Ok(load_checkpoint(dir)?.policy)).transpose()
    }
}

/// The policy `--policy NAME` (and `--heuristic`) names, for evaluations on `bins`.
pub fn choose(
    name: &str,
    heuristic: HeuristicKind,
    config: &Config,
    bins: &EvalBins,
) -> Result<Chosen> {
    fn fixed<P: Policy + Copy + 'static>(policy: P) -> Chosen {
        Chosen {
            make: Some(Box::new(move |_| Ok(Box::new(policy)))),
            about: serde_json::json!({ "policy": policy.name() }),
            stochastic: false,
            checkpoint: None,
            label: policy.name(),
        }
    }
    Ok(match name {
        "random" => fixed(RandomPolicy),
        "oracle" => Chosen {
            make: None,
            about: serde_json::json!({ "policy": "oracle" }),
            stochastic: false,
            checkpoint: None,
            label: "oracle".into(),
        },
        "heuristic" => fixed(match heuristic {
            HeuristicKind::Flattest => Heuristic::Flattest,
            HeuristicKind::Highest => Heuristic::Highest,
        }),
        dir if Path::new(dir).is_dir() => {
            tch::set_num_threads(config.learner.threads as i32);
            let loaded = load_checkpoint(Path::new(dir))?;
            check_fits(&bins.sim, &loaded)?;
            tracing::info!(
                "checkpoint {} (version {}, {} env steps): {}",
                loaded.path.display(),
                loaded.state.version,
                loaded.state.env_steps,
                loaded.policy.describe()
            );
            checkpoint_chosen(&loaded)
        }
        other => {
            bail!("--policy `{other}`: not random, heuristic, oracle or a checkpoint directory")
        }
    })
}

impl EvalCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        let episodes = self.episodes.unwrap_or(config.eval.episodes);
        let bins = config.eval_bins(episodes)?;
        tracing::info!("{}", describe_bins(&bins, episodes));
        let (split, objects, chosen) = self.what.resolve(&config, &bins)?;
        if let Some(path) = &self.heatmap {
            self.write_heatmap(&chosen, &bins, split, objects, path)?;
        }
        let spec = |split, objects| EvalSpec { split, objects, episodes, seed: bins.first_seed };
        let mut cells = Vec::new();
        if self.matrix {
            let modes: &[bool] = match (self.greedy, chosen.stochastic) {
                (true, _) => &[true],
                (false, true) => &[false, true],
                (false, false) => &[false],
            };
            for split in Split::ALL {
                for objects in [20, 30] {
                    for &greedy in modes {
                        cells.push((spec(split, objects), greedy));
                    }
                }
            }
        } else {
            cells.push((spec(split, objects), self.greedy));
        }
        let mut rows = Vec::new();
        let mut galleries = Vec::new();
        for (spec, greedy) in cells {
            let mut recorder = self.gallery.as_ref().map(|_| gallery::recorder());
            let observer: &mut dyn EvalObserver = match recorder.as_mut() {
                Some(r) => r,
                None => &mut (),
            };
            rows.push(row(&chosen, &bins, spec, greedy, observer, &mut || {})?);
            if let (Some(dir), Some(recorder)) = (&self.gallery, recorder) {
                let cell = gallery::Cell { bins: &bins, spec, greedy, chosen: &chosen };
                let folder = if self.matrix { dir.join(cell.name()) } else { dir.clone() };
                galleries.push(gallery::write(&cell, recorder.finished, &folder)?);
            }
        }
        if let (Some(dir), true) = (&self.gallery, self.matrix) {
            gallery::write_matrix_index(dir, &galleries)?;
        }
        if self.common.json {
            let report = if self.matrix {
                let mut report = bins_json(&bins);
                report["rows"] = serde_json::json!(rows);
                report
            } else {
                rows.remove(0)
            };
            self.common.emit_json(&report);
        } else {
            println!("{}\n\n{}", describe_bins(&bins, episodes), markdown_table(&rows));
        }
        Ok(())
    }

    /// `--heatmap FILE`: the picture of a checkpoint's first decision on the first bin.
    fn write_heatmap(
        &self,
        chosen: &Chosen,
        bins: &EvalBins,
        split: Split,
        objects: usize,
        path: &Path,
    ) -> Result<()> {
        let Some(net) = chosen.probability_net()? else {
            bail!(
                "--heatmap draws a network policy's probabilities: --policy must be a checkpoint"
            );
        };
        let mut env = Env::new(&bins.sim, split)?;
        let obs = env.reset_with(bins.first_seed, objects);
        let u = f64::from(SimRng::derive(bins.first_seed, stream::EVAL_POLICY).unit());
        let bin = format!("{split}-{objects} · eval.set {} seed {}", bins.set, bins.first_seed);
        let d = heatmap::write(&net, &obs, self.greedy, u, (&chosen.label, &bin), path)?;
        tracing::info!("heatmap of the pick at ({}, {}) written to {}", d.x, d.y, path.display());
        Ok(())
    }
}

fn load_checkpoint(dir: &Path) -> Result<LoadedPolicy> {
    // Every LoadError names the checkpoint itself.
    load_policy(dir, tch::Device::Cpu).context("loading the --policy checkpoint")
}

/// Refuses a checkpoint whose images or action map differ from those `sim` simulates (its
/// network cannot read them).
fn check_fits(sim: &SimConfig, loaded: &LoadedPolicy) -> Result<()> {
    let (trained, here) = (&loaded.config.sim, sim);
    if trained.camera.resolution != here.camera.resolution
        || trained.action_map() != here.action_map()
    {
        let (th, tw) = trained.action_map();
        let (h, w) = here.action_map();
        bail!(
            "checkpoint {} was trained on {} px images with a {th}x{tw} action map, this \
             evaluation simulates {} px with {h}x{w} (sim.camera.resolution, \
             sim.camera.action_stride): pass the checkpoint's own config, --config {}",
            loaded.path.display(),
            trained.camera.resolution,
            here.camera.resolution,
            loaded.path.join("config.toml").display()
        );
    }
    Ok(())
}

/// A loaded checkpoint as the policy of the rows (each row loads it again).
fn checkpoint_chosen(loaded: &LoadedPolicy) -> Chosen {
    let about = serde_json::json!({
        "policy": loaded.path,
        "version": loaded.state.version,
        "env_steps": loaded.state.env_steps,
    });
    let path = loaded.path.clone();
    let label = path.display().to_string();
    Chosen {
        make: Some(Box::new(move |greedy| {
            let net = load_checkpoint(&path)?.policy;
            Ok(Box::new(NetworkPolicy::new(net, greedy, path.display().to_string())))
        })),
        about,
        stochastic: true,
        checkpoint: Some(loaded.path.clone()),
        label,
    }
}

/// The evaluation table of the checkpoint in `dir` (`pickfleet pipeline`'s last stage): for each
/// cell the row `pickfleet eval --policy DIR --split S --objects N --episodes E [--greedy]`
/// prints (greedy as `eval.greedy` says, on the bins of `eval.set`). `on_episode` is called
/// after every episode.
pub fn checkpoint_table(
    config: &Config,
    dir: &Path,
    cells: &[EvalCell],
    episodes: usize,
    on_episode: &mut dyn FnMut(),
) -> Result<Vec<serde_json::Value>> {
    tch::set_num_threads(config.learner.threads as i32);
    let bins = config.eval_bins(episodes)?;
    let loaded = load_checkpoint(dir)?;
    check_fits(&bins.sim, &loaded)?;
    let chosen = checkpoint_chosen(&loaded);
    cells
        .iter()
        .map(|cell| {
            let spec = EvalSpec {
                split: cell.split.parse()?,
                objects: cell.objects,
                episodes,
                seed: bins.first_seed,
            };
            row(&chosen, &bins, spec, config.eval.greedy, &mut (), &mut *on_episode)
        })
        .collect()
}

/// What a report says about its bins: the set, the first seed and the object family seed
/// (`null` for an imported object set).
fn bins_json(bins: &EvalBins) -> serde_json::Value {
    serde_json::json!({
        "set": bins.set.name(),
        "first_seed": bins.first_seed,
        "family_seed": bins.family_seed(),
    })
}

/// The bins in words, for the log and above the table.
fn describe_bins(bins: &EvalBins, episodes: usize) -> String {
    let last = bins.first_seed + episodes.saturating_sub(1) as u64;
    let objects = match bins.family_seed() {
        Some(seed) => format!("object instances of sim.objects.family_seed {seed}"),
        None => format!("imported objects of {}", bins.sim.objects.dir.display()),
    };
    format!("eval.set = {}: seeds {}–{last}, {objects}", bins.set, bins.first_seed)
}

/// One evaluation as a JSON row: the metrics, the split, the object count (and greedy, for a
/// checkpoint), the bins ([`bins_json`]) and what `chosen` says about the policy. `observer`
/// sees every step of the loop.
fn row(
    chosen: &Chosen,
    bins: &EvalBins,
    spec: EvalSpec,
    greedy: bool,
    observer: &mut dyn EvalObserver,
    on_episode: &mut dyn FnMut(),
) -> Result<serde_json::Value> {
    let context = || format!("evaluating on {} with {} objects", spec.split, spec.objects);
    let (m, diagnostics) = match &chosen.make {
        Some(make) => {
            let mut policy = make(greedy)?;
            let m =
                evaluate_observed(policy.as_mut(), &bins.sim, &spec, observer, |_, _| on_episode());
            (m.with_context(context)?, None)
        }
        None => {
            let mut oracle = Oracle::new(OracleConfig::default());
            let m = evaluate_observed(&mut oracle, &bins.sim, &spec, observer, |_, _| on_episode())
                .with_context(context)?;
            (m, Some(serde_json::to_value(oracle.diagnostics())?))
        }
    };
    tracing::info!(
        set = %bins.set, split = %spec.split, objects = spec.objects, greedy,
        completion = m.completion, avg_picked = m.avg_picked,
        success_rate = %m.success_rate.map_or("n/a".to_string(), |r| format!("{r:.4}")), "eval"
    );
    let mut value = serde_json::to_value(&m)?;
    for (k, v) in bins_json(bins).as_object().into_iter().flatten() {
        value[k] = v.clone();
    }
    value["split"] = serde_json::json!(spec.split.name());
    value["objects"] = serde_json::json!(spec.objects);
    if chosen.stochastic {
        value["greedy"] = serde_json::json!(greedy);
    }
    if let Some(d) = diagnostics {
        value["oracle"] = d;
    }
    if let Some(about) = chosen.about.as_object() {
        for (k, v) in about {
            value[k] = v.clone();
        }
    }
    Ok(value)
}
