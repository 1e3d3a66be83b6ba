//! pickfleet-transport: the [`wire`] format and the transport between the learner and its
//! actors — one abstraction, three backends, one [`conformance`] suite. No torch, no rapier.
//!
//! - many-to-one trajectory streams (actor → learner), order kept per actor, nothing dropped
//!   under back-pressure: a sender blocks (up to `transport.send_timeout_ms`) until there is room;
//! - one-to-many weights (learner → actors) with latest-value semantics: an actor that joins late
//!   gets the current weights at once, a slow actor skips versions instead of queueing them;
//! - liveliness: the learner sees actors join and leave (also when killed) as [`PeerEvent`]s;
//! - the handshake's messages: an actor's [`wire::Hello`] travels on its trajectory stream (so
//!   it arrives before the chunks sent after it) and reaches the learner as [`Incoming::Hello`];
//!   the learner's answers are [`wire::Control`] messages addressed to one actor
//!   ([`LearnerTransport::send_control`], [`ActorTransport::recv_control`]). Whether a peer is
//!   accepted is the learner's decision, not the transport's.
//!
//! Every frame is a [`crate::wire`] frame; received frames that do not decode are refused,
//! counted in `pickfleet_transport_decode_errors_total` and skipped. Receives block with a
//! timeout (no busy spinning). The learner and actor code see only [`LearnerTransport`] and
//! [`ActorTransport`], made by a [`TransportFactory`] from the config: `mem` (in-process),
//! `shm` (iceoryx2) or `zenoh`.

pub mod conformance;
mod mem;
mod metrics;
mod shm;
pub mod wire;
mod zenoh;
mod zenoh_queue;
mod zenoh_security;

pub use mem::MemHub;
pub use metrics::{REFUSAL_REASONS, TransportMetrics};
pub use zenoh_security::{MAX_EVALUATORS, fleet_access_control};

use crate::wire::{
    Control, Hello, MessageView, Role, TrajectoryChunk, TrajectoryView, WeightsBuffer, WeightsView,
    WireError,
};
use pickfleet_config::{TransportBackend, TransportConfig};
use std::time::{Duration, Instant};

/// Why a transport operation failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A message that cannot be encoded.
    #[error(transparent)]
    Encode(#[from] WireError),
    /// The frame is larger than the configured maximum for its stream.
    #[error("{kind} frame of {size} bytes exceeds transport.{key} = {max}")]
    TooLarge { kind: &'static str, size: usize, max: usize, key: &'static str },
    /// A send did not get through within `transport.send_timeout_ms`.
    #[error("send of a {kind} frame timed out after {timeout:?} (receiver not taking data)")]
    SendTimeout { kind: &'static str, timeout: Duration },
    /// The other side of an in-process transport is gone.
    #[error("the {0} side of the transport is closed")]
    Closed(&'static str),
    /// The backend (iceoryx2, zenoh) refused an operation.
    #[error("{backend}: {operation} failed: {reason}")]
    Backend { backend: &'static str, operation: String, reason: String },
}

impl TransportError {
    pub(crate) fn backend(
        backend: &'static str,
        operation: impl Into<String>,
        reason: impl std::fmt::Debug,
    ) -> Self {
        TransportError::Backend {
            backend,
            operation: operation.into(),
            reason: format!("{reason:?}"),
        }
    }
}

/// A change in who is alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerEvent {
    /// Actor `id` appeared.
    Joined(u32),
    /// Actor `id` left (closed, crashed or killed).
    Left(u32),
}

/// What arrives on the trajectory stream.
#[derive(Debug)]
pub enum Incoming<'a> {
    /// A trajectory chunk, its images borrowed from the transport's buffer.
    Chunk(TrajectoryView<'a>),
    /// An actor introducing itself.
    Hello(Hello),
    /// A Hello in another wire format version: refused by the decoder (and counted in
    /// `pickfleet_transport_decode_errors_total{reason="version"}`), handed over so the learner
    /// can refuse actor `actor` by name.
    OtherVersion { actor: u32, version: u16 },
}

/// The learner's end: receives trajectories, broadcasts weights, watches actors come and go.
pub trait LearnerTransport: Send {
    /// Waits up to `timeout` for the next message from any actor — a chunk or a Hello — and
    /// hands it to `f` (a chunk in place). `Ok(false)` on timeout.
    fn recv_with(
        &mut self,
        timeout: Duration,
        f: &mut dyn FnMut(Incoming<'_>),
    ) -> Result<bool, TransportError>;

    /// Waits up to `timeout` for the next trajectory chunk from any actor and hands it to `f`
    /// in place (the images borrowed from the transport's buffer); Hellos that come first are
    /// skipped. `Ok(false)` on timeout.
    fn recv_trajectory_with(
        &mut self,
        timeout: Duration,
        f: &mut dyn FnMut(&TrajectoryView<'_>),
    ) -> Result<bool, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut chunk = false;
            let left = deadline.saturating_duration_since(Instant::now());
            let any = self.recv_with(left, &mut |incoming| {
                if let Incoming::Chunk(view) = incoming {
                    chunk = true;
                    f(&view);
                }
            })?;
            if chunk {
                return Ok(true);
            }
            if !any || Instant::now() >= deadline {
                return Ok(false);
            }
        }
    }

    /// Like [`Self::recv_trajectory_with`], copying the chunk out.
    fn recv_trajectory(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<TrajectoryChunk>, TransportError> {
        let mut out = None;
        self.recv_trajectory_with(timeout, &mut |view| out = Some(view.to_owned()))?;
        Ok(out)
    }

    /// Publishes `weights` to every actor, now and to those that join later.
    fn publish_weights(&mut self, weights: &WeightsBuffer) -> Result<(), TransportError>;

    /// Joins and leaves since the last call (does not block).
    fn poll_peers(&mut self) -> Result<Vec<PeerEvent>, TransportError>;

    /// Sends `control` to actor `control.to`. Never waits for a slow or absent actor: a message
    /// that cannot be delivered at once is dropped (the actor asks again).
    fn send_control(&mut self, control: &Control) -> Result<(), TransportError>;
}

/// An actor's end: sends trajectories, receives the newest weights.
pub trait ActorTransport: Send {
    /// This actor's id.
    fn actor_id(&self) -> u32;

    /// Sends a chunk; blocks while the learner's queue is full (at most `send_timeout_ms`).
    fn send_trajectory(&mut self, chunk: &TrajectoryChunk) -> Result<(), TransportError>;

    /// Sends an already-encoded frame unchanged on the trajectory stream (relays, tests). The
    /// learner refuses and counts it if it does not decode.
    fn send_frame(&mut self, frame: &[u8]) -> Result<(), TransportError>;

    /// Sends `hello` on the trajectory stream (before the chunks it announces).
    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError>;

    /// Waits up to `timeout` (zero: just looks) for the next control message addressed to this
    /// actor.
    fn recv_control(&mut self, timeout: Duration) -> Result<Option<Control>, TransportError>;

    /// Waits up to `timeout` for weights with a version above `newer_than` (any version when
    /// `None`), hands the newest to `f` in place and returns its version; `Ok(None)` on timeout.
    fn recv_weights_with(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: &mut dyn FnMut(&WeightsView<'_>),
    ) -> Result<Option<u64>, TransportError>;

    /// Like [`Self::recv_weights_with`], copying the weights out.
    fn recv_weights(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
    ) -> Result<Option<WeightsBuffer>, TransportError> {
        let mut out = None;
        self.recv_weights_with(newer_than, timeout, &mut |view| out = Some(view.to_owned()))?;
        Ok(out)
    }
}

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
                Box::new(shm::ShmLearner::open(&self.config, self.metrics.clone())?)
            }
            (None, _) => Box::new(zenoh::ZenohLearner::open(&self.config, self.metrics.clone())?),
        })
    }

    /// The endpoint of actor `actor_id`.
    pub fn actor(&self, actor_id: u32) -> Result<Box<dyn ActorTransport>, TransportError> {
        Ok(match (&self.hub, self.config.backend) {
            (Some(hub), _) => Box::new(hub.actor(actor_id, self.metrics.clone())),
            (None, TransportBackend::Shm) => {
                Box::new(shm::ShmActor::open(&self.config, actor_id, self.metrics.clone())?)
            }
            (None, _) => {
                Box::new(zenoh::ZenohActor::open(&self.config, actor_id, self.metrics.clone())?)
            }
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
                Box::new(shm::ShmActor::open_evaluator(&self.config, id, self.metrics.clone())?)
            }
            (None, _) => {
                Box::new(zenoh::ZenohActor::open_evaluator(&self.config, id, self.metrics.clone())?)
            }
        })
    }
}

/// Decodes a frame from the trajectory stream (a chunk or a Hello) and hands it to `f`;
/// refusals are counted and logged at debug level. A Hello of another format version is refused
/// and counted, and still handed over as [`Incoming::OtherVersion`]. True when `f` was called.
pub(crate) fn deliver_incoming(
    frame: &[u8],
    metrics: &TransportMetrics,
    f: &mut dyn FnMut(Incoming<'_>),
) -> bool {
    match wire::decode(frame) {
        Ok(MessageView::Trajectory(view)) => {
            metrics.received(wire::Kind::Trajectory, frame.len());
            f(Incoming::Chunk(view));
            true
        }
        Ok(MessageView::Hello(hello)) => {
            metrics.received(wire::Kind::Hello, frame.len());
            f(Incoming::Hello(hello));
            true
        }
        Ok(other) => {
            refuse(unexpected("trajectory stream", &other), metrics);
            false
        }
        Err(error) => {
            let sender = match error {
                WireError::UnsupportedVersion { .. } => wire::hello_sender(frame),
                _ => None,
            };
            refuse(error, metrics);
            match sender {
                Some((version, Role::Actor, actor)) => {
                    f(Incoming::OtherVersion { actor, version });
                    true
                }
                _ => false,
            }
        }
    }
}

/// Decodes a frame from the control stream: the control message if it is addressed to `actor`
/// (messages for other actors, where a backend shows every actor every message, are skipped
/// silently); anything else is refused and counted.
pub(crate) fn deliver_control(
    frame: &[u8],
    actor: u32,
    metrics: &TransportMetrics,
) -> Option<Control> {
    match wire::decode(frame) {
        Ok(MessageView::Control(control)) => (control.to == actor).then(|| {
            metrics.received(wire::Kind::Control, frame.len());
            control
        }),
        Ok(other) => {
            refuse(unexpected("control stream", &other), metrics);
            None
        }
        Err(error) => {
            refuse(error, metrics);
            None
        }
    }
}

/// Decodes a frame from the weights stream; hands it to `f` when its version is above
/// `newer_than`. Returns the version handed over.
pub(crate) fn deliver_weights(
    frame: &[u8],
    newer_than: Option<u64>,
    metrics: &TransportMetrics,
    f: &mut dyn FnMut(&WeightsView<'_>),
) -> Option<u64> {
    match wire::decode(frame) {
        Ok(MessageView::Weights(view)) => {
            metrics.received(wire::Kind::Weights, frame.len());
            if newer_than.is_some_and(|v| view.version <= v) {
                return None;
            }
            f(&view);
            Some(view.version)
        }
        Ok(other) => {
            refuse(unexpected("weights stream", &other), metrics);
            None
        }
        Err(error) => {
            refuse(error, metrics);
            None
        }
    }
}

/// A well-formed frame of a kind that does not belong on `stream`.
fn unexpected(stream: &'static str, message: &MessageView<'_>) -> WireError {
    WireError::Malformed {
        kind: stream,
        reason: format!("unexpected {} frame", message.kind().name()),
    }
}

/// Counts a refused frame and logs it at debug level (the count is what reports it).
fn refuse(error: WireError, metrics: &TransportMetrics) {
    tracing::debug!("refused frame: {error}");
    metrics.refused(&error);
}

/// Refuses frames over the configured maximum before they are sent.
pub(crate) fn check_size(
    kind: wire::Kind,
    size: usize,
    config: &TransportConfig,
) -> Result<(), TransportError> {
    let (max, key) = match kind {
        wire::Kind::Weights => (config.max_weights_bytes, "max_weights_bytes"),
        _ => (config.max_trajectory_bytes, "max_trajectory_bytes"),
    };
    if size > max {
        return Err(TransportError::TooLarge { kind: kind.name(), size, max, key });
    }
    Ok(())
}
