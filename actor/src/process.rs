//! The actor process (`pickfleet actor --id N`, started by `pickfleet launch` or by hand on
//! another machine): one environment and the local policy copy, streaming trajectories to the
//! learner over the configured transport (shm or zenoh), with its own Prometheus endpoint and a
//! clean stop on SIGINT/SIGTERM. It keeps acting with the weights it has while the learner is
//! away, and takes the restarted learner's weights when they come.

use crate::rollout::{ActorLoop, RolloutCounters, RolloutError};
use pickfleet_config::Config;
use pickfleet_metrics::{ActorMetrics, MetricsServer};
use pickfleet_nets::device::supported_precision;
use pickfleet_nets::{PolicyNet, PolicySpec};
use pickfleet_sim::{Env, Split};
use pickfleet_transport::TransportMetrics;
use pickfleet_transport_all::TransportFactory;
use prometheus_client::registry::Registry;
use std::sync::atomic::AtomicBool;

/// The exit code of `pickfleet actor` when the learner refused it (another image size, action
/// size, policy shape, CODs file or wire format version): a permanent mismatch, so `pickfleet
/// launch` does not restart an actor that exits with it. (1: another error, 2: a refused
/// configuration.)
pub const EXIT_REFUSED: u8 = 3;

/// Why the actor process could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(
        "policy.cods_weights = \"untrained\": an actor needs the fleet's CODs weights file itself (launch passes the learner's; by hand, pass <checkpoint.dir>/cods-untrained.safetensors of the learner's host)"
    )]
    NoCodsWeights,
    #[error(transparent)]
    Rollout(#[from] RolloutError),
    #[error("metrics endpoint")]
    Metrics(#[from] pickfleet_metrics::ServeError),
    #[error("transport")]
    Transport(#[from] pickfleet_transport::TransportError),
    #[error("policy")]
    Policy(#[from] pickfleet_nets::PolicyError),
    #[error("simulator")]
    Sim(#[from] pickfleet_sim::SimError),
}

impl ProcessError {
    /// True when the learner refused this actor (exit with [`EXIT_REFUSED`]).
    pub fn is_refusal(&self) -> bool {
        matches!(self, ProcessError::Rollout(e) if e.is_refusal())
    }
}

/// The metrics port of actor `actor_id`: `metrics.port + 1 + id`, or any free port when
/// `metrics.port` is 0.
pub fn metrics_port(config: &Config, actor_id: u32) -> u16 {
    match config.metrics.port {
        0 => 0,
        base => base.saturating_add(1).saturating_add(actor_id as u16),
    }
}

/// The actor's Prometheus families and endpoint.
pub struct ActorTelemetry {
    pub metrics: ActorMetrics,
    pub transport: TransportMetrics,
    pub server: Option<MetricsServer>,
}

impl ActorTelemetry {
    /// Registers the actor and transport families and serves them.
    pub fn start(config: &Config, actor_id: u32) -> Result<Self, ProcessError> {
        let mut registry = Registry::default();
        let metrics = ActorMetrics::register(&mut registry);
        let transport = TransportMetrics::register(&mut registry);
        let port = metrics_port(config, actor_id);
        let server = pickfleet_metrics::serve_configured(
            registry,
            &config.metrics,
            port,
            &format!("actor {actor_id}"),
        )?;
        Ok(Self { metrics, transport, server })
    }
}

/// Actor `actor_id` as every entry point builds it: `actor.envs` train-split environments,
/// the policy network (seeded like the learner's; its weights arrive from the learner) computing
/// in `actor.precision` where the CPU supports it, the lockstep mode of `learner.lockstep`.
/// Needs the fleet's CODs file in `policy.cods_weights`.
pub fn build(config: &Config, actor_id: u32) -> Result<ActorLoop, ProcessError> {
    let cods = &config.policy.cods_weights;
    if cods.as_os_str() == pickfleet_nets::model_card::UNTRAINED {
        return Err(ProcessError::NoCodsWeights);
    }
    let who = format!("actor {actor_id}");
    pickfleet_nets::model_card::log_cods_source(&who, config.policy.variant, cods);
    let envs = (0..config.actor.envs.max(1))
        .map(|_| Env::for_learner(&config.sim, Split::Train))
        .collect::<Result<Vec<_>, _>>()?;
    let spec = PolicySpec::from_config(config);
    let device = tch::Device::Cpu;
    let mut policy = PolicyNet::new(spec, &config.policy.cods_weights, device, config.seed)?;
    let who = format!("actor {actor_id}");
    policy.set_precision(supported_precision(config.actor.precision, device, &who));
    Ok(ActorLoop::new(actor_id, envs, policy, &config.actor, config.seed)
        .with_lockstep(config.learner.lockstep))
}

/// Runs actor `actor_id` until `stop` is set.
pub fn run(
    config: &Config,
    actor_id: u32,
    stop: &AtomicBool,
) -> Result<RolloutCounters, ProcessError> {
    tch::set_num_threads(config.actor.threads as i32);
    pickfleet_nets::device::flush_denormals();
    let actor = build(config, actor_id)?;
    let telemetry = ActorTelemetry::start(config, actor_id)?;
    let mut actor = actor.with_metrics(telemetry.metrics.clone());
    let factory = TransportFactory::new(&config.transport, telemetry.transport.clone());
    let mut transport = factory.actor(actor_id)?;
    tracing::info!("actor {actor_id} waiting for the learner's weights");
    let counters = actor.run(transport.as_mut(), stop, None)?;
    tracing::info!(
        "actor {actor_id} stopped after {} env steps, {} episodes",
        counters.env_steps,
        counters.episodes
    );
    Ok(counters)
}
