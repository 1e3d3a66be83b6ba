//! The learner process (`pickfleet learner`, started by `pickfleet launch`): the learner loop of
//! [`crate::ac`] over the configured transport (shm or zenoh), with its Prometheus endpoint,
//! checkpoints, and a clean stop on SIGINT/SIGTERM (a final checkpoint is written).

use crate::ac::{LearnerCounters, LearnerError, LearnerLoop, Trainer};
use crate::eval::action_map;
use pickfleet_common::Config;
use pickfleet_common::checkpoint::CheckpointStore;
use pickfleet_common::metrics::{self, LearnerMetrics, MetricsServer};
use pickfleet_common::nets::{CodsNet, PolicyNet, PolicySpec, weights};
use pickfleet_common::transport::{TransportFactory, TransportMetrics};
use prometheus_client::registry::Registry;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// Why the learner process could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(
        "checkpoint.dir {0} already holds checkpoints: pass --resume to continue from them, or set another checkpoint.dir"
    )]
    CheckpointsExist(PathBuf),
    #[error("{0}")]
    Learner(#[from] LearnerError),
    #[error("metrics endpoint: {0}")]
    Metrics(#[from] metrics::ServeError),
    #[error("transport: {0}")]
    Transport(#[from] pickfleet_common::transport::TransportError),
    #[error("CODs weights: {0}")]
    Cods(String),
}

/// Options of one learner process.
#[derive(Debug, Clone, Copy, Default)]
pub struct LearnerOptions {
    /// Continue from the newest whole checkpoint in `checkpoint.dir`, if there is one.
    pub resume: bool,
}

/// The CODs weights file the fleet's frozen stream loads: `policy.cods_weights` when set (it
/// must exist), else an untrained CODs network of shape `[cods.net]` seeded from `seed`,
/// written once next to the checkpoints (`<checkpoint.dir>/cods-untrained.safetensors`) and
/// reused after. Every process of a fleet must use the same file (its hash is checked).
pub fn resolve_cods_weights(config: &Config) -> Result<PathBuf, ProcessError> {
    let given = &config.policy.cods_weights;
    if !given.as_os_str().is_empty() {
        if !given.is_file() {
            return Err(ProcessError::Cods(format!(
                "policy.cods_weights = {} does not exist (train one with `pickfleet cods train`)",
                given.display()
            )));
        }
        return Ok(given.clone());
    }
    let path = config.checkpoint.dir.join("cods-untrained.safetensors");
    if !path.is_file() {
        write_untrained_cods(config, &path)?;
    }
    Ok(path)
}

fn write_untrained_cods(config: &Config, path: &Path) -> Result<(), ProcessError> {
    let fail = |e: &dyn std::fmt::Display| ProcessError::Cods(format!("{}: {e}", path.display()));
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| fail(&e))?;
    }
    let (vs, _net) = CodsNet::seeded(config.cods.net.spec(), config.seed);
    weights::save_var_store(&vs, path).map_err(|e| fail(&e))
}

/// The learner's Prometheus families and its endpoint (kept alive while the process runs).
pub struct LearnerTelemetry {
    pub metrics: LearnerMetrics,
    pub transport: TransportMetrics,
    pub server: Option<MetricsServer>,
}

impl LearnerTelemetry {
    /// Registers the learner and transport families and serves them on `metrics.port`.
    pub fn start(config: &Config) -> Result<Self, ProcessError> {
        let mut registry = Registry::default();
        let metrics = LearnerMetrics::register(&mut registry);
        let transport = TransportMetrics::register(&mut registry);
        let server =
            metrics::serve_configured(registry, &config.metrics, config.metrics.port, "learner")?;
        Ok(Self { metrics, transport, server })
    }
}

/// Runs the learner until `stop` is set (or `learner.total_env_steps` is reached); writes a
/// checkpoint at the end.
pub fn run(
    config: &Config,
    options: LearnerOptions,
    stop: &AtomicBool,
) -> Result<LearnerCounters, ProcessError> {
    let store = CheckpointStore::new(&config.checkpoint.dir, config.checkpoint.keep);
    if !options.resume && !store.list().map_err(LearnerError::from)?.is_empty() {
        return Err(ProcessError::CheckpointsExist(config.checkpoint.dir.clone()));
    }
    tch::set_num_threads(config.learner.threads as i32);
    pickfleet_common::nets::device::flush_denormals();
    let telemetry = LearnerTelemetry::start(config)?;
    let cods = resolve_cods_weights(config)?;
    let device = pickfleet_common::nets::device::best_device();
    let spec = PolicySpec::from_config(config, action_map(&config.sim));
    // Seeded initialization: the same config starts from the same weights.
    let policy = PolicyNet::new(spec, &cods, device, config.seed).map_err(LearnerError::from)?;
    tracing::info!("policy on {device:?}: {}", policy.describe());
    let mut config = config.clone();
    config.policy.cods_weights = cods;
    let mut learner = LearnerLoop::new(Trainer::new(policy, &config.learner, config.seed), &config);
    if options.resume {
        match learner.resume()? {
            Some(path) => tracing::info!(
                "resumed from {} (version {})",
                path.display(),
                learner.counters().version
            ),
            None => tracing::info!("no checkpoint in {}: starting fresh", store.dir().display()),
        }
    }
    let factory = TransportFactory::new(&config.transport, telemetry.transport.clone());
    let mut transport = factory.learner()?;
    let m = &telemetry.metrics;
    let mut last = learner.counters();
    m.weight_version.set(last.version as i64);
    let counters = learner.run(transport.as_mut(), stop, &mut |_, report| {
        let c = report.counters;
        m.updates.inc_by(c.updates - last.updates);
        m.env_steps.inc_by(c.env_steps - last.env_steps);
        m.samples_dropped.inc_by(c.dropped_steps - last.dropped_steps);
        m.weight_version.set(c.version as i64);
        m.policy_loss.set(report.stats.policy_loss);
        m.value_loss.set(report.stats.value_loss);
        m.entropy.set(report.stats.entropy);
        m.update_seconds.observe(report.update_secs);
        if let Some(secs) = report.broadcast_secs {
            m.broadcast_seconds.observe(secs);
        }
        m.actors_alive.set(c.actors_alive as i64);
        for &lag in &report.chunk_lags {
            m.policy_lag.observe(lag as f64);
        }
        last = c;
    })?;
    tracing::info!(
        "learner stopped at version {} after {} updates, {} env steps",
        counters.version,
        counters.updates,
        counters.env_steps
    );
    Ok(counters)
}
