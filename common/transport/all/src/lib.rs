//! pickfleet-transport-all: the one place the transport backend is chosen. A
//! [`TransportFactory`] reads `transport.backend` and makes `mem`
//! ([`pickfleet_transport::MemHub`]), `shm` ([`pickfleet_transport_shm`], iceoryx2) or `zenoh`
//! ([`pickfleet_transport_zenoh`]) endpoints; the learner, actor and evaluator processes, the
//! benches and the tests get their endpoints from it and see only the
//! [`LearnerTransport`]/[`ActorTransport`] traits.

use pickfleet_config::{TransportBackend, TransportConfig};
use pickfleet_transport::{
    ActorTransport, LearnerTransport, MemHub, TransportError, TransportMetrics,
};
use pickfleet_transport_shm::{ShmActor, ShmLearner};
use pickfleet_transport_zenoh::{ZenohActor, ZenohLearner};

/// Makes the learner's and the actors' endpoints for the configured backend. For `mem`, every
/// endpoint made by one factory (or its clones) shares one in-process hub.
#[derive(Debug, Clone)]
pub struct TransportFactory {
    config: TransportConfig,
    metrics: TransportMetrics,
    hub: Option<MemHub>,
}

impl TransportFactory {
    /// A factory for `config.backend`; endpoints count into `metrics`.
    pub fn new(config: &TransportConfig, metrics: TransportMetrics) -> Self {
        let hub = (config.backend == TransportBackend::Mem).then(|| MemHub::new(config));
        Self { config: config.clone(), metrics, hub }
    }

    pub fn backend(&self) -> TransportBackend {
        self.config.backend
    }

    pub fn metrics(&self) -> &TransportMetrics {
        &self.metrics
    }

    /// The learner's endpoint (one per fleet).
    pub fn learner(&self) -> Result<Box<dyn LearnerTransport>, TransportError> {
        Ok(match (&self.hub, self.config.backend) {
            (Some(hub), _) => Box::new(hub.learner(self.metrics.clone())?),
            (None, TransportBackend::Shm) => {
                Box::new(ShmLearner::open(&self.config, self.metrics.clone())?)
            }
            (None, _) => Box::new(ZenohLearner::open(&self.config, self.metrics.clone())?),
        })
    }

    /// The endpoint of actor `actor_id`.
    pub fn actor(&self, actor_id: u32) -> Result<Box<dyn ActorTransport>, TransportError> {
        Ok(match (&self.hub, self.config.backend) {
            (Some(hub), _) => Box::new(hub.actor(actor_id, self.metrics.clone())),
            (None, TransportBackend::Shm) => {
                Box::new(ShmActor::open(&self.config, actor_id, self.metrics.clone())?)
            }
            (None, _) => Box::new(ZenohActor::open(&self.config, actor_id, self.metrics.clone())?),
        })
    }
}

impl TransportFactory {
    /// The endpoint of evaluator `id` (`pickfleet evaluator`): it receives the newest weights
    /// like an actor, and the learner does not count it among the actors (its trajectory stream
    /// is never used). shm and zenoh only: evaluators are processes of their own.
    pub fn evaluator(&self, id: u32) -> Result<Box<dyn ActorTransport>, TransportError> {
        Ok(match (&self.hub, self.config.backend) {
            (Some(_), _) => {
                return Err(TransportError::Backend {
                    backend: "mem",
                    operation: "opening an evaluator endpoint".into(),
                    reason: "evaluators run as processes of their own: use shm or zenoh".into(),
                });
            }
            (None, TransportBackend::Shm) => {
                Box::new(ShmActor::open_evaluator(&self.config, id, self.metrics.clone())?)
            }
            (None, _) => {
                Box::new(ZenohActor::open_evaluator(&self.config, id, self.metrics.clone())?)
            }
        })
    }
}
