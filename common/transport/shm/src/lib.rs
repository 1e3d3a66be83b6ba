//! The `shm` backend: iceoryx2 shared memory on one machine.
//!
//! Five services under `{transport.shm.service_prefix}/`: `trajectories` (publish-subscribe of
//! frames, one publisher per actor, no overflow, senders retry until delivered — nothing lost;
//! an actor's Hello travels here too, ahead of its chunks),
//! `trajectories_ready` (an event the actors notify after each send, so the learner sleeps in
//! `timed_wait` instead of polling), `weights` (history 1 and safe overflow: latest value, a
//! late joiner receives the current frame when the learner next updates its connections),
//! `weights_ready` and `control` (the learner's answers, small frames addressed to one actor and
//! seen by all, safe overflow: the learner never waits for an actor). Slots are sized from `max_trajectory_bytes` / `max_weights_bytes`; frames
//! are encoded straight into the loaned slot and decoded in place. Actors run nodes named
//! `{prefix}/actor/{id}`; the learner lists nodes to see actors join, leave or die (dead nodes'
//! resources are removed, on start and when seen). Nodes use iceoryx2's built-in default
//! config (no iceoryx2 config file is read), except that a new node's removal of dead nodes is
//! done here (and logged) rather than silently by iceoryx2: after a fleet was killed with
//! SIGKILL its nodes' files stay in /dev/shm and /tmp/iceoryx2 until the next process starts.
//!
//! This file holds the services and the send path both ends share; `learner.rs` and `actor.rs`
//! hold the two ends.

mod actor;
mod learner;

pub use actor::ShmActor;
pub use learner::ShmLearner;

use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::port::BackpressureAction;
use iceoryx2::port::ReceiveError;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe;
use pickfleet_config::TransportConfig;
use pickfleet_transport::wire::{
    Control, Hello, Kind, Message, TrajectoryChunk, WeightsBuffer, WeightsView,
};
use pickfleet_transport::{
    ActorTransport, Incoming, LearnerTransport, PeerEvent, TransportError, TransportMetrics,
    check_size,
};
use std::collections::{BTreeSet, VecDeque};
use std::time::{Duration, Instant};

/// How long a sender whose chunk the learner's full queue cannot take yet retries at once.
const BACKPRESSURE_SPIN: Duration = Duration::from_micros(200);
/// After that it sleeps this long between retries. iceoryx2's own wait between retries yields
/// the core 10 000 times before it sleeps; with many actors per core those yields took the
/// learner's CPU and its intake collapsed (docs/results/scaling.md).
const BACKPRESSURE_NAP: Duration = Duration::from_micros(500);

type Svc = ipc_threadsafe::Service;
type Frames = publish_subscribe::PortFactory<Svc, [u8], ()>;

const BACKEND: &str = "iceoryx2";
/// Evaluator endpoints the services have room for besides `max_actors` actors (the most
/// `fleet.evaluators` allows).
const EVALUATORS: usize = 4;
/// Weights slots kept by the learner's publisher: history + one per reading actor in flight.
const WEIGHTS_SLOTS: usize = 8;
/// Largest control frame (they are a few hundred bytes).
const CONTROL_BYTES: usize = 16 << 10;
/// Control frames an actor's subscriber keeps.
const CONTROL_BUFFER: usize = 16;
/// How often an actor waiting for a control message looks again.
const CONTROL_POLL: Duration = Duration::from_millis(5);

fn err(operation: impl Into<String>, reason: impl std::fmt::Debug) -> TransportError {
    TransportError::backend(BACKEND, operation, reason)
}

/// The node and the four services, opened (or created) with the same sizes by every process.
struct Services {
    node: Node<Svc>,
    trajectories: Frames,
    trajectories_ready: iceoryx2::service::port_factory::event::PortFactory<Svc>,
    weights: Frames,
    weights_ready: iceoryx2::service::port_factory::event::PortFactory<Svc>,
    control: Frames,
}

impl Services {
    fn open(config: &TransportConfig, node_name: &str) -> Result<Self, TransportError> {
        let prefix = &config.shm.service_prefix;
        let name =
            NodeName::new(node_name).map_err(|e| err(format!("node name `{node_name}`"), e))?;
        // An explicit config: every size that matters is set per service below, and without
        // one iceoryx2 searches for a config file and warns on stderr when there is none. Dead
        // nodes are removed just below, where it is logged.
        let mut iceoryx_config = Config::default();
        iceoryx_config.global.node.cleanup_dead_nodes_on_creation = false;
        iceoryx_config.global.node.cleanup_dead_nodes_on_destruction = true;
        iceoryx_config.global.service.cleanup_dead_nodes_on_open = true;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&iceoryx_config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| err("creating the node", e))?;
        let cleaned = node.try_cleanup_dead_nodes();
        if cleaned.cleanups > 0 {
            tracing::info!("iceoryx2: removed the resources of {} dead nodes", cleaned.cleanups);
        }
        if cleaned.failed_cleanups > 0 {
            // Typically another process removing the same nodes at the same moment.
            tracing::debug!(
                "iceoryx2: could not remove the resources of {} dead nodes",
                cleaned.failed_cleanups
            );
        }
        let service = |suffix: &str| {
            let full = format!("{prefix}/{suffix}");
            ServiceName::new(&full).map_err(|e| err(format!("service name `{full}`"), e))
        };
        // Evaluators are actor endpoints that never send: room for EVALUATORS of them.
        let actors = config.max_actors + EVALUATORS;
        let max_nodes = actors + 4;
        let trajectories = node
            .service_builder(&service("trajectories")?)
            .publish_subscribe::<[u8]>()
            .max_publishers(actors)
            .max_subscribers(2)
            .max_nodes(max_nodes)
            .subscriber_max_buffer_size(config.trajectory_queue)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(|e| err("opening the trajectories service", e))?;
        let trajectories_ready = node
            .service_builder(&service("trajectories_ready")?)
            .event()
            .max_notifiers(actors)
            .max_listeners(2)
            .max_nodes(max_nodes)
            .open_or_create()
            .map_err(|e| err("opening the trajectories_ready service", e))?;
        let weights = node
            .service_builder(&service("weights")?)
            .publish_subscribe::<[u8]>()
            .max_publishers(2)
            .max_subscribers(actors + 1)
            .max_nodes(max_nodes)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .history_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err("opening the weights service", e))?;
        let weights_ready = node
            .service_builder(&service("weights_ready")?)
            .event()
            .max_notifiers(2)
            .max_listeners(actors + 1)
            .max_nodes(max_nodes)
            .open_or_create()
            .map_err(|e| err("opening the weights_ready service", e))?;
        let control = node
            .service_builder(&service("control")?)
            .publish_subscribe::<[u8]>()
            .max_publishers(2)
            .max_subscribers(actors + 1)
            .max_nodes(max_nodes)
            .subscriber_max_buffer_size(CONTROL_BUFFER)
            .subscriber_max_borrowed_samples(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err("opening the control service", e))?;
        Ok(Self { node, trajectories, trajectories_ready, weights, weights_ready, control })
    }
}

/// Encodes `msg` straight into a loaned slot of `publisher` and sends it; see [`send_with`].
fn send_message(
    publisher: &Publisher<Svc, [u8], ()>,
    msg: &Message<'_>,
    config: &TransportConfig,
    must_reach_someone: bool,
) -> Result<usize, TransportError> {
    let len = msg.encoded_len()?;
    check_size(msg.kind(), len, config)?;
    send_with(publisher, len, msg.kind(), config, must_reach_someone, &mut |out| {
        msg.encode_into(out).map_err(TransportError::from)
    })?;
    Ok(len)
}

/// Loans `len` bytes, lets `fill` write them, sends. A subscriber whose side of the connection
/// is not set up yet cannot take a sample once its buffer is full (iceoryx2 then drops it rather
/// than block), so with `must_reach_someone` a send that reached no one is repeated (every
/// 2 ms, at most `send_timeout_ms`) until it is delivered.
fn send_with(
    publisher: &Publisher<Svc, [u8], ()>,
    len: usize,
    kind: Kind,
    config: &TransportConfig,
    must_reach_someone: bool,
    fill: &mut dyn FnMut(&mut [u8]) -> Result<(), TransportError>,
) -> Result<(), TransportError> {
    let timeout = Duration::from_millis(config.send_timeout_ms);
    let deadline = Instant::now() + timeout;
    loop {
        publisher.update_connections().map_err(|e| err("updating connections", e))?;
        let sample =
            publisher.loan_slice_uninit(len).map_err(|e| err(format!("loaning {len} bytes"), e))?;
        // SAFETY: the slot lies in a shared-memory segment mapped from the OS, whose bytes are
        // always initialized (zero-filled by the kernel when first mapped, else an earlier
        // frame); `fill` then overwrites all `len` of them. (`loan_slice` would first write
        // zeros over the whole slot: one extra pass over every byte sent.)
        let mut sample = unsafe { sample.assume_init() };
        fill(sample.payload_mut())?;
        let recipients = sample.send().map_err(|e| match e {
            iceoryx2::port::SendError::UnableToDeliver => {
                TransportError::SendTimeout { kind: kind.name(), timeout }
            }
            other => err("sending", other),
        })?;
        if recipients > 0 || !must_reach_someone {
            return Ok(());
        }
        if Instant::now() >= deadline {
            return Err(TransportError::SendTimeout { kind: kind.name(), timeout });
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}
