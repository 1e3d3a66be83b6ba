//! pickfleet-transport: the [`wire`] format and the transport seam between the learner and its
//! actors — the traits, the in-process `mem` backend, the transport's metrics and what every
//! backend does with a frame (`deliver_*`, [`check_size`]). No torch, no rapier, no iceoryx2,
//! no zenoh: the `shm` and `zenoh` backends are crates of their own (`pickfleet-transport-shm`,
//! `pickfleet-transport-zenoh`), `pickfleet-transport-all` picks one from the config and
//! `pickfleet-transport-conformance` is the suite every backend passes.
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
//! [`ActorTransport`], made by `pickfleet_transport_all::TransportFactory` from the config: `mem`
//! (in-process, [`MemHub`]), `shm` (iceoryx2) or `zenoh`.

mod deliver;
mod mem;
mod metrics;
pub mod sequence;
pub mod wire;

pub use deliver::{
    check_size, deliver_control, deliver_incoming, deliver_incoming_from, deliver_weights,
};
pub use mem::MemHub;
pub use metrics::{REFUSAL_REASONS, TransportMetrics};

use crate::wire::{
    Control, Hello, TrajectoryChunk, TrajectoryView, WeightsBuffer, WeightsView, WireError,
};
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
    /// A [`TransportError::Backend`]: `backend` refused `operation`, `reason` as it gave it.
    pub fn backend(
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
