//! The learner process (`pickfleet learner`, started by `pickfleet launch`): the learner loop of
//! [`crate::ac`] over the configured transport (shm or zenoh), with its Prometheus endpoint,
//! checkpoints, the learning curve (`curve.csv` in `checkpoint.dir`, one row per update, see
//! [`pickfleet_metrics::curve`]), and a clean stop on SIGINT/SIGTERM (a final checkpoint is
//! written).

use crate::ac::{LearnerCounters, LearnerError, LearnerLoop, SaveMetrics, Trainer, UpdateReport};
use pickfleet_config::Config;
use pickfleet_metrics::curve::{self, CurveLog};
use pickfleet_metrics::{LearnerMetrics, MetricsServer};
use pickfleet_nets::checkpoint::CheckpointStore;
use pickfleet_nets::{CodsNet, PolicyNet, PolicySpec, model_card, weights};
use pickfleet_transport::TransportMetrics;
use pickfleet_transport_all::TransportFactory;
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
    #[error(transparent)]
    Learner(#[from] LearnerError),
    #[error("metrics endpoint")]
    Metrics(#[from] pickfleet_metrics::ServeError),
    #[error("transport")]
    Transport(#[from] pickfleet_transport::TransportError),
    #[error("CODs weights: {0}")]
    Cods(String),
    #[error("--init-policy {path}")]
    InitPolicy {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// Options of one learner process.
#[derive(Debug, Clone, Default)]
pub struct LearnerOptions {
    /// Continue from the newest whole checkpoint in `checkpoint.dir`, if there is one.
    pub resume: bool,
    /// Warm start (when no checkpoint is resumed): the trainable weights of this policy
    /// checkpoint (a checkpoint folder, or a store: its newest), a safety head it lacks left at
    /// its seeded initialization ([`PolicyNet::warm_start`]); the optimizer, counters and
    /// version start fresh.
    pub init_policy: Option<PathBuf>,
}

/// The CODs weights file the fleet's frozen stream loads: `policy.cods_weights` (it must
/// exist; by default the shipped model under `models/`), or — for `"untrained"` — an untrained
/// CODs network of shape `[cods.net]` seeded from `seed`, written once next to the checkpoints
/// (`<checkpoint.dir>/cods-untrained.safetensors`) and reused after. Every process of a fleet
/// must use the same file (its hash is checked); `launch` starts its children in its own working
/// directory, so the path is returned as given, and the checkpoints' stored config names the
/// file as the user did (relative to the repository root by default), not by a path of this
/// machine: a run folder copied to another clone loads there.
pub fn resolve_cods_weights(config: &Config) -> Result<PathBuf, ProcessError> {
    let given = &config.policy.cods_weights;
    if given.as_os_str() == model_card::UNTRAINED {
        let path = config.checkpoint.dir.join(model_card::UNTRAINED_FILE);
        if !path.is_file() {
            write_untrained_cods(config, &path)?;
        }
        Ok(path)
    } else if given.is_file() {
        Ok(given.clone())
    } else {
        Err(ProcessError::Cods(format!(
            "policy.cods_weights = {} does not exist (train one with `pickfleet cods train`, or \
             set it to \"untrained\")",
            given.display()
        )))
    }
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
        let server = pickfleet_metrics::serve_configured(
            registry,
            &config.metrics,
            config.metrics.port,
            "learner",
        )?;
        Ok(Self { metrics, transport, server })
    }
}

/// Refuses to start fresh over a checkpoint folder that holds checkpoints (`--resume` continues
/// from them). The one place this rule lives: `launch`, `learner` and `train` all ask it.
pub fn refuse_occupied(config: &Config, resume: bool) -> Result<(), ProcessError> {
    let store = CheckpointStore::new(&config.checkpoint.dir, config.checkpoint.keep);
    if !resume && !store.list().map_err(LearnerError::from)?.is_empty() {
        return Err(ProcessError::CheckpointsExist(config.checkpoint.dir.clone()));
    }
    Ok(())
}

/// Removes what saves of crashed learners left in `checkpoint.dir` (`.tmp-…-PID` folders); a
/// folder that cannot be removed is logged, not fatal (the next start tries again).
fn remove_stale_saves(config: &Config) {
    let store = CheckpointStore::new(&config.checkpoint.dir, config.checkpoint.keep);
    match store.remove_stale() {
        Ok(cleaned) => {
            for path in cleaned {
                tracing::info!("cleaned up {}, left by a save that never finished", path.display());
            }
        }
        Err(e) => tracing::warn!("cannot clean up checkpoint.dir: {e}"),
    }
}

/// The learner as every entry point builds it: the occupied-folder refusal, the
/// fleet's CODs file (see [`resolve_cods_weights`]; the returned config names it), the policy
/// on the best device with seeded initialization, computing in `learner.precision` where the
/// device supports it, and — with `options.resume` — the state of
/// the newest whole checkpoint.
pub fn build(
    config: &Config,
    options: LearnerOptions,
) -> Result<(LearnerLoop, Config), ProcessError> {
    refuse_occupied(config, options.resume)?;
    remove_stale_saves(config);
    let cods = resolve_cods_weights(config)?;
    model_card::log_cods_source("learner", config.policy.variant, &cods);
    let device = pickfleet_nets::device::best_device();
    let spec = PolicySpec::from_config(config);
    // Seeded initialization: the same config starts from the same weights.
    let mut policy =
        PolicyNet::new(spec, &cods, device, config.seed).map_err(LearnerError::from)?;
    policy.set_precision(pickfleet_nets::device::supported_precision(
        config.learner.precision,
        device,
        "learner",
    ));
    tracing::info!("policy on {device:?}: {}", policy.describe());
    let mut config = config.clone();
    config.policy.cods_weights = cods;
    let mut learner = LearnerLoop::new(Trainer::new(policy, &config.learner, config.seed), &config);
    let mut resumed = false;
    if options.resume {
        match learner.resume()? {
            Some(path) => {
                resumed = true;
                tracing::info!(
                    "resumed from {} (version {})",
                    path.display(),
                    learner.counters().version
                );
            }
            None => tracing::info!(
                "no checkpoint in {}: starting fresh",
                config.checkpoint.dir.display()
            ),
        }
    }
    if let (false, Some(init)) = (resumed, &options.init_policy) {
        let kept = warm_start(&mut learner.trainer.policy, init)?;
        tracing::info!(
            "warm start from {}; left at their initialization: {}",
            init.display(),
            if kept.is_empty() { "nothing".to_string() } else { kept.join(", ") }
        );
    }
    Ok((learner, config))
}

/// Copies the trainable weights of the policy checkpoint `init` into `policy`
/// ([`PolicyNet::warm_start`]), after checking that the checkpoint's policy used the same CODs
/// file; returns the names left at their initialization.
fn warm_start(policy: &mut PolicyNet, init: &Path) -> Result<Vec<String>, ProcessError> {
    let fail = |source: Box<dyn std::error::Error + Send + Sync>| ProcessError::InitPolicy {
        path: init.to_path_buf(),
        source,
    };
    let loaded = pickfleet_nets::checkpoint::load_policy(init, tch::Device::Cpu)
        .map_err(|e| fail(Box::new(e)))?;
    if loaded.policy.cods_hash() != policy.cods_hash() {
        return Err(fail(
            format!(
                "its policy used CODs weights of SHA-256 {}, this one {}",
                loaded.policy.cods_hash(),
                policy.cods_hash()
            )
            .into(),
        ));
    }
    let source: std::collections::HashMap<String, tch::Tensor> =
        weights::named_variables(loaded.policy.trainable()).into_iter().collect();
    policy.warm_start(&loaded.path, &source).map_err(|e| fail(Box::new(e)))
}

impl LearnerTelemetry {
    /// Records one update's report into the learner's families.
    pub fn record(&self, report: &UpdateReport, last: &mut LearnerCounters) {
        let m = &self.metrics;
        let c = report.counters;
        m.updates.inc_by(c.updates - last.updates);
        m.env_steps.inc_by(c.env_steps - last.env_steps);
        m.samples_dropped.inc_by(c.dropped_steps - last.dropped_steps);
        m.weight_version.set(c.version as i64);
        m.policy_loss.set(report.stats.policy_loss);
        m.value_loss.set(report.stats.value_loss);
        m.entropy.set(report.stats.entropy);
        m.unsafe_mass.set(report.stats.unsafe_mass);
        m.safety_margin_inside.set(report.stats.margin_inside);
        m.safety_head_loss.set(report.stats.safety_head_loss);
        m.safety_head_precision.set(report.stats.safety_head_precision);
        m.safety_head_recall.set(report.stats.safety_head_recall);
        m.update_seconds.observe(report.update_secs);
        if let Some(secs) = report.broadcast_secs {
            m.broadcast_seconds.observe(secs);
        }
        m.actors_alive.set(c.actors_alive as i64);
        for &lag in &report.chunk_lags {
            m.policy_lag.observe(lag as f64);
        }
        *last = c;
    }
}

/// Runs the learner process until `stop` is set (or `learner.total_env_steps` is reached);
/// writes a checkpoint at the end.
pub fn run(
    config: &Config,
    options: LearnerOptions,
    stop: &AtomicBool,
) -> Result<LearnerCounters, ProcessError> {
    tch::set_num_threads(config.learner.threads as i32);
    pickfleet_nets::device::flush_denormals();
    let (learner, config) = build(config, options)?;
    let telemetry = LearnerTelemetry::start(&config)?;
    let mut learner = learner
        .with_transport_metrics(telemetry.transport.clone())
        .with_checkpoint_metrics(SaveMetrics {
            written: telemetry.metrics.checkpoints.clone(),
            failed: telemetry.metrics.checkpoint_failures.clone(),
        });
    let factory = TransportFactory::new(&config.transport, telemetry.transport.clone());
    let mut transport = factory.learner()?;
    let mut last = learner.counters();
    telemetry.metrics.weight_version.set(last.version as i64);
    let mut curve = LearningCurve::open(&config, &last);
    let counters = learner.run(transport.as_mut(), stop, &mut |_, report| {
        telemetry.record(report, &mut last);
        curve.append(report);
    })?;
    tracing::info!(
        "learner stopped at version {} after {} updates, {} env steps",
        counters.version,
        counters.updates,
        counters.env_steps
    );
    Ok(counters)
}

/// The learner's `curve.csv`: a row per update. Training does not depend on it: a file that
/// cannot be written is reported once and the curve stops (the metrics endpoint still has it).
struct LearningCurve {
    log: Option<CurveLog>,
}

impl LearningCurve {
    fn open(config: &Config, counters: &LearnerCounters) -> Self {
        let path = config.checkpoint.dir.join(curve::CURVE_FILE);
        let log = CurveLog::open(&path, counters.env_steps, counters.updates)
            .inspect_err(|e| tracing::warn!("learning curve not written: {e}"))
            .ok();
        Self { log }
    }

    fn append(&mut self, report: &UpdateReport) {
        let Some(log) = &mut self.log else { return };
        if let Err(e) = log.append(&report.curve_point()) {
            tracing::warn!("learning curve stopped: {e}");
            self.log = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CODs file is named as the user named it (tests run in the crate's folder), so a
    /// checkpoint's stored config holds no path of the machine it was trained on.
    #[test]
    fn cods_weights_keep_the_path_as_given() {
        let mut config = Config::default();
        let shipped = PathBuf::from("../models/cods-rgbd-128/weights.safetensors");
        config.policy.cods_weights = shipped.clone();
        assert_eq!(resolve_cods_weights(&config).expect("shipped CODs file"), shipped);

        config.policy.cods_weights = PathBuf::from("../models/no-such/weights.safetensors");
        let err = resolve_cods_weights(&config).expect_err("missing file").to_string();
        assert!(err.contains("../models/no-such/weights.safetensors"), "{err}");
    }
}
