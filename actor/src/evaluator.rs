//! The evaluator process (`pickfleet evaluator --id K`, started by `pickfleet launch` when
//! `fleet.evaluators` > 0): it receives the learner's weights like an actor (the learner does not
//! count it as one), and every `eval.every_updates` versions runs `eval.train_episodes` episodes
//! of each cell of `eval.cells` through the simulator's one `evaluate` loop with the
//! [`NetworkPolicy`] (greedy unless `eval.greedy` is false), exporting the paper's metrics as
//! `pickfleet_eval_*{split,objects}` with the weights version they belong to, and writing them
//! to its file in `checkpoint.dir` (`eval.csv` for evaluator 0, beside the learner's
//! `curve.csv`; see [`pickfleet_metrics::curve`]). Every evaluation plays the same bins, those of
//! `eval.set` (validation by default: its own seeds and object instances), so versions are
//! compared on the same bins. A stop (SIGINT/SIGTERM) ends it within one policy decision: the
//! evaluation in progress is abandoned.

use crate::policy::{NetworkPolicy, WeightsSource};
use pickfleet_config::{Config, EvalBins, EvalCell};
use pickfleet_metrics::curve::{self, EvalLog, EvalRow};
use pickfleet_metrics::{EvalMetrics, MetricsServer};
use pickfleet_nets::{PolicyNet, PolicySpec};
use pickfleet_sim::metrics::Metrics;
use pickfleet_sim::policy::EvalError;
use pickfleet_sim::policy::{Decision, Policy, PolicyFailure};
use pickfleet_sim::{Env, EvalSpec, Obs, SimRng, Split, evaluate};
use pickfleet_transport::{ActorTransport, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use prometheus_client::registry::Registry;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why the evaluator could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum EvaluatorError {
    #[error(
        "policy.cods_weights is empty: an evaluator needs the fleet's CODs weights file (launch passes it on)"
    )]
    NoCodsWeights,
    #[error("eval.cells: {0}")]
    Cells(String),
    #[error("the bins of eval.set")]
    Bins(#[from] pickfleet_config::InvalidValue),
    #[error("metrics endpoint")]
    Metrics(#[from] pickfleet_metrics::ServeError),
    #[error("transport")]
    Transport(#[from] pickfleet_transport::TransportError),
    #[error("policy")]
    Policy(#[from] pickfleet_nets::PolicyError),
    #[error("evaluating {cell}")]
    Eval { cell: String, source: EvalError },
}

/// Totals of one evaluator's run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EvaluatorCounters {
    /// Evaluations finished (one per weights version evaluated).
    pub evaluations: u64,
    /// The weights version of the last one.
    pub version: Option<u64>,
}

/// The metrics port of evaluator `id`: `metrics.port + 1 + transport.max_actors + id` (after
/// every possible actor's), or any free port when `metrics.port` is 0.
pub fn metrics_port(config: &Config, id: u32) -> u16 {
    match config.metrics.port {
        0 => 0,
        base => base
            .saturating_add(1)
            .saturating_add(config.transport.max_actors as u16)
            .saturating_add(id as u16),
    }
}

/// A policy that fails once `stop` is set: how a stop interrupts the one `evaluate` loop
/// between two decisions.
struct UntilStopped<'a> {
    inner: &'a mut dyn Policy,
    stop: &'a AtomicBool,
}

#[derive(Debug, thiserror::Error)]
#[error("stopped")]
struct Stopped;

impl Policy for UntilStopped<'_> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn act(&mut self, obs: &Obs, env: &Env, rng: &mut SimRng) -> Result<Decision, PolicyFailure> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(Box::new(Stopped));
        }
        self.inner.act(obs, env, rng)
    }
}

/// The bins of `eval.set` and the cells of `eval.cells` as evaluation specs of
/// `eval.train_episodes` episodes each on them.
pub fn cell_specs(
    config: &Config,
) -> Result<(EvalBins, Vec<(EvalCell, EvalSpec)>), EvaluatorError> {
    let cells = config.eval.parsed_cells().map_err(|e| EvaluatorError::Cells(e.to_string()))?;
    let bins = config.eval_bins(config.eval.train_episodes)?;
    let specs = cells
        .into_iter()
        .map(|cell| {
            let split: Split = cell
                .split
                .parse()
                .map_err(|e: pickfleet_sim::SimError| EvaluatorError::Cells(e.to_string()))?;
            let spec = EvalSpec {
                split,
                objects: cell.objects,
                episodes: config.eval.train_episodes,
                seed: bins.first_seed,
            };
            Ok((cell, spec))
        })
        .collect::<Result<_, EvaluatorError>>()?;
    Ok((bins, specs))
}

/// Runs evaluator `id` until `stop` is set.
pub fn run(
    config: &Config,
    id: u32,
    stop: &AtomicBool,
) -> Result<EvaluatorCounters, EvaluatorError> {
    tch::set_num_threads(config.actor.threads as i32);
    pickfleet_nets::device::flush_denormals();
    if config.policy.cods_weights.as_os_str().is_empty() {
        return Err(EvaluatorError::NoCodsWeights);
    }
    let (bins, cells) = cell_specs(config)?;
    let spec = PolicySpec::from_config(config);
    let net = PolicyNet::new(spec, &config.policy.cods_weights, tch::Device::Cpu, config.seed)?;
    let mut policy = NetworkPolicy::new(net, config.eval.greedy, format!("evaluator {id}"));

    let mut registry = Registry::default();
    let metrics = EvalMetrics::register(&mut registry);
    let transport_metrics = TransportMetrics::register(&mut registry);
    let _server: Option<MetricsServer> = pickfleet_metrics::serve_configured(
        registry,
        &config.metrics,
        metrics_port(config, id),
        &format!("evaluator {id}"),
    )?;
    let factory = TransportFactory::new(&config.transport, transport_metrics);
    let mut transport = factory.evaluator(id)?;

    let mut eval_log = Some(EvalLog::open(&config.checkpoint.dir.join(curve::eval_file(id))));
    let every = config.eval.every_updates;
    let mut counters = EvaluatorCounters::default();
    if every == 0 {
        tracing::info!("evaluator {id}: eval.every_updates = 0, nothing to evaluate");
    }
    tracing::info!(
        "evaluator {id}: every {every} weights versions, {} {} episodes on {} of the {} set \
         (seeds {}…)",
        config.eval.train_episodes,
        if config.eval.greedy { "greedy" } else { "sampled" },
        config.eval.cells.join(", "),
        bins.set,
        bins.first_seed
    );
    while !stop.load(Ordering::Relaxed) {
        // The first weights that come, then every `every` versions after the last evaluated.
        let newer_than = counters.version.map(|v| v + every.max(1) - 1);
        let version = match receive(transport.as_mut(), policy.net_mut(), newer_than) {
            Ok(Some(version)) => version,
            Ok(None) => continue,
            Err(_) if stop.load(Ordering::Relaxed) => break,
            Err(e) => return Err(e),
        };
        if every == 0 {
            continue;
        }
        let started = Instant::now();
        let mut results = Vec::with_capacity(cells.len());
        for (cell, spec) in &cells {
            let mut guarded = UntilStopped { inner: &mut policy, stop };
            match evaluate(&mut guarded, &bins.sim, spec, |_, _| {}) {
                Ok(m) => results.push((cell, m)),
                Err(_) if stop.load(Ordering::Relaxed) => {
                    tracing::info!(
                        "evaluator {id}: stopping; evaluation of version {version} abandoned"
                    );
                    return Ok(counters);
                }
                Err(source) => {
                    return Err(EvaluatorError::Eval { cell: cell.to_string(), source });
                }
            }
        }
        for (cell, m) in &results {
            record(&metrics, cell, m);
            tracing::info!(
                "evaluator {id}: version {version} {cell}: completion {:.3} avg_picked {:.2} success_rate {} ({} episodes)",
                m.completion,
                m.avg_picked,
                m.success_rate.map_or("n/a".to_string(), |r| format!("{r:.3}")),
                m.episodes
            );
        }
        let rows = results.iter().map(|(cell, m)| eval_row(version, cell, m)).collect();
        if let Some(Err(e)) = eval_log.as_mut().map(|log| log.record(rows)) {
            // The metrics endpoint still has every evaluation: the file is reported once.
            tracing::warn!("evaluator {id}: evaluations no longer written to a file: {e}");
            eval_log = None;
        }
        metrics.weight_version.set(version as i64);
        metrics.seconds.set(started.elapsed().as_secs_f64());
        metrics.runs.inc();
        counters.evaluations += 1;
        counters.version = Some(version);
    }
    Ok(counters)
}

/// Waits up to 200 ms for weights newer than `newer_than` and loads them into `net`.
fn receive(
    transport: &mut dyn ActorTransport,
    net: &mut PolicyNet,
    newer_than: Option<u64>,
) -> Result<Option<u64>, EvaluatorError> {
    let mut result = Ok(());
    let got = transport.recv_weights_with(newer_than, Duration::from_millis(200), &mut |view| {
        result = net.import_trainable(&WeightsSource(view));
    })?;
    result?;
    Ok(got)
}

/// One cell's metrics as a row of `eval.csv`.
fn eval_row(version: u64, cell: &EvalCell, m: &Metrics) -> EvalRow {
    EvalRow {
        version,
        split: cell.split.clone(),
        objects: cell.objects,
        episodes: m.episodes,
        completion: m.completion,
        avg_picked: m.avg_picked,
        success_rate_all: m.success_rate_all,
    }
}

/// One cell's metrics into the `pickfleet_eval_*` families.
fn record(metrics: &EvalMetrics, cell: &EvalCell, m: &Metrics) {
    let labels = EvalMetrics::cell(&cell.split, cell.objects);
    metrics.completion.get_or_create(&labels).set(m.completion);
    metrics.avg_picked.get_or_create(&labels).set(m.avg_picked);
    metrics.success_rate.get_or_create(&labels).set(m.success_rate.unwrap_or(f64::NAN));
    metrics.success_rate_all.get_or_create(&labels).set(m.success_rate_all);
}
