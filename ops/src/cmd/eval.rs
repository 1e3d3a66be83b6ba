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
//! is the same rows on `eval.cells`, for `pickfleet pipeline`.

mod table;

pub use table::markdown_table;

use crate::common_args::CommonArgs;
use crate::plots::heatmap;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use pickfleet_actor::policy::NetworkPolicy;
use pickfleet_config::{Config, EvalBins, EvalCell, SimConfig};
use pickfleet_nets::checkpoint::{LoadedPolicy, load_policy};
use pickfleet_sim::oracle::{OracleConfig, evaluate_oracle};
use pickfleet_sim::policy::{Heuristic, RandomPolicy, stream};
use pickfleet_sim::{Env, EvalSpec, Policy, SimRng, Split, evaluate};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum HeuristicKind {
    /// Lowest depth variance in a cup-sized window.
    Flattest,
    /// Nearest the camera.
    Highest,
}

#[derive(Debug, Args)]
pub struct EvalCmd {
    /// `random` (random valid pixel), `heuristic`, `oracle` (privileged: it queries the
    /// simulator, not the observation alone — the upper bound), or a checkpoint directory.
    #[arg(long)]
    policy: String,
    /// Which heuristic `--policy heuristic` runs.
    #[arg(long, value_enum, default_value = "flattest")]
    heuristic: HeuristicKind,
    /// Object split.
    #[arg(long, default_value = "test")]
    split: String,
    /// Objects per episode (default: sim.num_objects).
    #[arg(long)]
    objects: Option<usize>,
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
    #[command(flatten)]
    common: CommonArgs,
}

/// Builds the policy of one row; `greedy` matters to checkpoints only.
type MakePolicy = Box<dyn Fn(bool) -> Result<Box<dyn Policy>>>;

/// The policy `--policy` names, and what the report says about it.
struct Chosen {
    /// Builds the policy for one row (`greedy` matters to checkpoints only); `None` for the
    /// oracle, whose rows also carry its diagnostics.
    make: Option<MakePolicy>,
    /// Fields added to every row.
    about: serde_json::Value,
    /// Whether greedy and sampled differ (a checkpoint).
    stochastic: bool,
}

impl EvalCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        let split: Split = self.split.parse()?;
        let objects = self.objects.unwrap_or(config.sim.num_objects);
        let episodes = self.episodes.unwrap_or(config.eval.episodes);
        let bins = config.eval_bins(episodes)?;
        tracing::info!("{}", describe_bins(&bins, episodes));
        let chosen = self.choose(&config, &bins, split, objects)?;
        let spec = |split, objects| EvalSpec { split, objects, episodes, seed: bins.first_seed };
        let mut rows = Vec::new();
        if self.matrix {
            let modes: &[bool] = match (self.greedy, chosen.stochastic) {
                (true, _) => &[true],
                (false, true) => &[false, true],
                (false, false) => &[false],
            };
            for split in Split::ALL {
                for objects in [20, 30] {
                    for &greedy in modes {
                        rows.push(row(&chosen, &bins, spec(split, objects), greedy, &mut || {})?);
                    }
                }
            }
        } else {
            rows.push(row(&chosen, &bins, spec(split, objects), self.greedy, &mut || {})?);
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

    fn choose(
        &self,
        config: &Config,
        bins: &EvalBins,
        split: Split,
        objects: usize,
    ) -> Result<Chosen> {
        fn fixed<P: Policy + Copy + 'static>(policy: P) -> Chosen {
            Chosen {
                make: Some(Box::new(move |_| Ok(Box::new(policy)))),
                about: serde_json::json!({ "policy": policy.name() }),
                stochastic: false,
            }
        }
        Ok(match self.policy.as_str() {
            "random" => fixed(RandomPolicy),
            "oracle" => Chosen {
                make: None,
                about: serde_json::json!({ "policy": "oracle" }),
                stochastic: false,
            },
            "heuristic" => fixed(match self.heuristic {
                HeuristicKind::Flattest => Heuristic::Flattest,
                HeuristicKind::Highest => Heuristic::Highest,
            }),
            dir if Path::new(dir).is_dir() => {
                self.checkpoint(config, bins, Path::new(dir), split, objects)?
            }
            other => {
                bail!("--policy `{other}`: not random, heuristic, oracle or a checkpoint directory")
            }
        })
    }

    /// A checkpoint policy: loaded once per row (so greedy and sampled rows are independent),
    /// with the heatmap of its first decision written first when asked.
    fn checkpoint(
        &self,
        config: &Config,
        bins: &EvalBins,
        dir: &Path,
        split: Split,
        objects: usize,
    ) -> Result<Chosen> {
        tch::set_num_threads(config.learner.threads as i32);
        let loaded = load_checkpoint(dir)?;
        check_fits(&bins.sim, &loaded)?;
        tracing::info!(
            "checkpoint {} (version {}, {} env steps): {}",
            loaded.path.display(),
            loaded.state.version,
            loaded.state.env_steps,
            loaded.policy.describe()
        );
        if let Some(path) = &self.heatmap {
            let mut env = Env::new(&bins.sim, split)?;
            let obs = env.reset_with(bins.first_seed, objects);
            let u = f64::from(SimRng::derive(bins.first_seed, stream::EVAL_POLICY).unit());
            let d = heatmap::write(&loaded.policy, &obs, self.greedy, u, path)?;
            tracing::info!(
                "heatmap of the pick at ({}, {}) written to {}",
                d.x,
                d.y,
                path.display()
            );
        }
        Ok(checkpoint_chosen(&loaded))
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
    Chosen {
        make: Some(Box::new(move |greedy| {
            let net = load_checkpoint(&path)?.policy;
            Ok(Box::new(NetworkPolicy::new(net, greedy, path.display().to_string())))
        })),
        about,
        stochastic: true,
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
            row(&chosen, &bins, spec, config.eval.greedy, &mut *on_episode)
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
/// checkpoint), the bins ([`bins_json`]) and what `chosen` says about the policy.
fn row(
    chosen: &Chosen,
    bins: &EvalBins,
    spec: EvalSpec,
    greedy: bool,
    on_episode: &mut dyn FnMut(),
) -> Result<serde_json::Value> {
    let context = || format!("evaluating on {} with {} objects", spec.split, spec.objects);
    let (m, diagnostics) = match &chosen.make {
        Some(make) => {
            let mut policy = make(greedy)?;
            let m = evaluate(policy.as_mut(), &bins.sim, &spec, |_, _| on_episode());
            (m.with_context(context)?, None)
        }
        None => {
            let oracle = OracleConfig::default();
            let (m, d) = evaluate_oracle(&bins.sim, &spec, oracle, |_, _| on_episode())
                .with_context(context)?;
            (m, Some(serde_json::to_value(d)?))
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
