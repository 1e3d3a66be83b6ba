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

use super::{
    ActorTransport, Incoming, LearnerTransport, PeerEvent, TransportError, TransportMetrics,
    check_size,
};
use crate::wire::{Control, Hello, Kind, Message, TrajectoryChunk, WeightsBuffer, WeightsView};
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

/// The learner's end.
pub struct ShmLearner {
    /// Received, not yet delivered trajectory samples: one per actor per round (see
    /// [`ShmLearner::take_round`]). First, so they are released before the subscriber.
    round: VecDeque<Sample<Svc, [u8], ()>>,
    config: TransportConfig,
    services: Services,
    trajectories: Subscriber<Svc, [u8], ()>,
    trajectories_ready: Listener<Svc>,
    weights: Publisher<Svc, [u8], ()>,
    weights_ready: Notifier<Svc>,
    control: Publisher<Svc, [u8], ()>,
    metrics: TransportMetrics,
    alive: BTreeSet<u32>,
    last_connection_update: Instant,
}

impl std::fmt::Debug for ShmLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmLearner").field("prefix", &self.config.shm.service_prefix).finish()
    }
}

impl ShmLearner {
    pub fn open(
        config: &TransportConfig,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let services = Services::open(config, &format!("{}/learner", config.shm.service_prefix))?;
        let trajectories = services
            .trajectories
            .subscriber_builder()
            .buffer_size(config.trajectory_queue)
            .create()
            .map_err(|e| err("creating the trajectory subscriber", e))?;
        let trajectories_ready = services
            .trajectories_ready
            .listener_builder()
            .create()
            .map_err(|e| err("creating the trajectory listener", e))?;
        let weights = services
            .weights
            .publisher_builder()
            .initial_max_slice_len(config.max_weights_bytes)
            .max_loaned_samples(1)
            .override_sample_preallocation(|worst_case| worst_case.min(WEIGHTS_SLOTS))
            .create()
            .map_err(|e| err("creating the weights publisher", e))?;
        let weights_ready = services
            .weights_ready
            .notifier_builder()
            .create()
            .map_err(|e| err("creating the weights notifier", e))?;
        let control = services
            .control
            .publisher_builder()
            .initial_max_slice_len(CONTROL_BYTES)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| err("creating the control publisher", e))?;
        Ok(Self {
            config: config.clone(),
            services,
            trajectories,
            trajectories_ready,
            weights,
            weights_ready,
            control,
            metrics,
            alive: BTreeSet::new(),
            last_connection_update: Instant::now(),
            round: VecDeque::new(),
        })
    }

    /// Takes the oldest waiting sample of every actor that has one, in connection order. Each
    /// connection lends one sample at a time (`subscriber_max_borrowed_samples(1)`), so holding
    /// them makes `receive` move on to the next actor. Without this, iceoryx2's `receive`, which
    /// always scans the connections from the first, serves the first busy actor only and starves
    /// the others while it keeps the queue full.
    fn take_round(&mut self) -> Result<(), TransportError> {
        loop {
            match self.trajectories.receive() {
                Ok(Some(sample)) => self.round.push_back(sample),
                Ok(None) | Err(ReceiveError::ExceedsMaxBorrows) => return Ok(()),
                Err(e) => return Err(err("receiving", e)),
            }
        }
    }

    /// Lets late-joining actors' subscribers receive the current weights (history), and wakes
    /// them.
    fn update_weight_connections(&mut self) -> Result<(), TransportError> {
        self.weights.update_connections().map_err(|e| err("updating weight connections", e))?;
        self.last_connection_update = Instant::now();
        Ok(())
    }

    fn actors_now(&self) -> Result<BTreeSet<u32>, TransportError> {
        let prefix = format!("{}/actor/", self.config.shm.service_prefix);
        let mut alive = BTreeSet::new();
        let mut dead = Vec::new();
        Node::<Svc>::list(self.services.node.config(), |state| {
            match state {
                NodeState::Alive(view) => {
                    if let Some(id) = actor_id_of(view.details(), &prefix) {
                        alive.insert(id);
                    }
                }
                NodeState::Dead(view) => {
                    if actor_id_of(view.details(), &prefix).is_some() {
                        dead.push(view);
                    }
                }
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
            }
            CallbackProgression::Continue
        })
        .map_err(|e| err("listing nodes", e))?;
        for view in dead {
            match view.try_remove_stale_resources() {
                Ok(_) => {}
                // An actor that stops in an orderly way reads as dead for a moment while it
                // removes its own resources; another process may be removing them too.
                Err(
                    e @ (NodeCleanupFailure::ResourcesAlreadyCleanedUp
                    | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode),
                ) => tracing::debug!("iceoryx2: a dead actor's resources: {e:?}"),
                Err(e) => {
                    tracing::warn!("iceoryx2: could not remove a dead actor's resources: {e:?}")
                }
            }
        }
        Ok(alive)
    }
}

fn actor_id_of(details: &Option<iceoryx2::node::NodeDetails>, prefix: &str) -> Option<u32> {
    details.as_ref()?.name().as_str().strip_prefix(prefix)?.parse().ok()
}

impl LearnerTransport for ShmLearner {
    fn recv_with(
        &mut self,
        timeout: Duration,
        f: &mut dyn FnMut(Incoming<'_>),
    ) -> Result<bool, TransportError> {
        let deadline = Instant::now() + timeout;
        let poll = Duration::from_millis(self.config.shm.liveness_poll_ms);
        loop {
            if self.round.is_empty() {
                self.take_round()?;
            }
            while let Some(sample) = self.round.pop_front() {
                if super::deliver_incoming(sample.payload(), &self.metrics, f) {
                    return Ok(true);
                }
            }
            if self.last_connection_update.elapsed() >= poll {
                self.update_weight_connections()?;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            match self.trajectories_ready.timed_wait(|_| {}, left.min(poll)) {
                Ok(_) => {}
                // A signal (Ctrl-C) woke the wait: a timeout, the caller checks its stop flag.
                Err(ListenerWaitError::InterruptSignal) => return Ok(false),
                Err(e) => return Err(err("waiting for trajectories", e)),
            }
        }
    }

    fn publish_weights(&mut self, weights: &WeightsBuffer) -> Result<(), TransportError> {
        let len = send_message(&self.weights, &Message::Weights(weights), &self.config, false)?;
        self.metrics.sent(Kind::Weights, len);
        self.weights_ready.notify().map_err(|e| err("notifying weights", e))?;
        Ok(())
    }

    fn poll_peers(&mut self) -> Result<Vec<PeerEvent>, TransportError> {
        // Sets up this side of new actors' connections, so their sends are taken.
        self.trajectories.update_connections().map_err(|e| err("updating connections", e))?;
        let now = self.actors_now()?;
        let mut events: Vec<PeerEvent> =
            now.difference(&self.alive).map(|id| PeerEvent::Joined(*id)).collect();
        events.extend(self.alive.difference(&now).map(|id| PeerEvent::Left(*id)));
        if events.iter().any(|e| matches!(e, PeerEvent::Joined(_))) {
            self.update_weight_connections()?;
            self.weights_ready.notify().map_err(|e| err("notifying weights", e))?;
        }
        self.alive = now;
        Ok(events)
    }

    fn send_control(&mut self, control: &Control) -> Result<(), TransportError> {
        let msg = Message::Control(control);
        let len = msg.encoded_len()?;
        if len > CONTROL_BYTES {
            return Err(TransportError::TooLarge {
                kind: "control",
                size: len,
                max: CONTROL_BYTES,
                key: "(fixed)",
            });
        }
        send_with(&self.control, len, Kind::Control, &self.config, false, &mut |out| {
            msg.encode_into(out).map_err(TransportError::from)
        })?;
        self.metrics.sent(Kind::Control, len);
        Ok(())
    }
}

/// An actor's end.
pub struct ShmActor {
    config: TransportConfig,
    actor_id: u32,
    services: Services,
    trajectories: Publisher<Svc, [u8], ()>,
    trajectories_ready: Notifier<Svc>,
    weights: Subscriber<Svc, [u8], ()>,
    weights_ready: Listener<Svc>,
    control: Subscriber<Svc, [u8], ()>,
    metrics: TransportMetrics,
}

impl std::fmt::Debug for ShmActor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmActor").field("actor_id", &self.actor_id).finish()
    }
}

impl ShmActor {
    pub fn open(
        config: &TransportConfig,
        actor_id: u32,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let node_name = format!("{}/actor/{actor_id}", config.shm.service_prefix);
        Self::open_named(config, actor_id, &node_name, metrics)
    }

    /// The endpoint of evaluator `id`: an actor's endpoint under a node name the learner does
    /// not count as an actor (`{prefix}/evaluator/{id}`); it only receives weights.
    pub fn open_evaluator(
        config: &TransportConfig,
        id: u32,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let node_name = format!("{}/evaluator/{id}", config.shm.service_prefix);
        Self::open_named(config, id, &node_name, metrics)
    }

    fn open_named(
        config: &TransportConfig,
        actor_id: u32,
        node_name: &str,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let services = Services::open(config, node_name)?;
        let timeout = Duration::from_millis(config.send_timeout_ms);
        let trajectories = services
            .trajectories
            .publisher_builder()
            .initial_max_slice_len(config.max_trajectory_bytes)
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                if info.elapsed_time > timeout {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    if info.elapsed_time > BACKPRESSURE_SPIN {
                        std::thread::sleep(BACKPRESSURE_NAP);
                    }
                    BackpressureAction::Retry
                }
            })
            .create()
            .map_err(|e| err("creating the trajectory publisher", e))?;
        let trajectories_ready = services
            .trajectories_ready
            .notifier_builder()
            .create()
            .map_err(|e| err("creating the trajectory notifier", e))?;
        let weights = services
            .weights
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| err("creating the weights subscriber", e))?;
        let weights_ready = services
            .weights_ready
            .listener_builder()
            .create()
            .map_err(|e| err("creating the weights listener", e))?;
        let control = services
            .control
            .subscriber_builder()
            .buffer_size(CONTROL_BUFFER)
            .create()
            .map_err(|e| err("creating the control subscriber", e))?;
        Ok(Self {
            config: config.clone(),
            actor_id,
            services,
            trajectories,
            trajectories_ready,
            weights,
            weights_ready,
            control,
            metrics,
        })
    }

    /// Frames sent before the learner subscribes would reach no one: wait for it (bounded).
    fn wait_for_learner(&self) -> Result<(), TransportError> {
        let timeout = Duration::from_millis(self.config.send_timeout_ms);
        let deadline = Instant::now() + timeout;
        while self.services.trajectories.dynamic_config().number_of_subscribers() == 0 {
            if Instant::now() >= deadline {
                return Err(TransportError::SendTimeout { kind: "trajectory", timeout });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }

    fn notify(&self) -> Result<(), TransportError> {
        self.trajectories_ready.notify().map(|_| ()).map_err(|e| err("notifying the learner", e))
    }
}

impl ActorTransport for ShmActor {
    fn actor_id(&self) -> u32 {
        self.actor_id
    }

    fn send_trajectory(&mut self, chunk: &TrajectoryChunk) -> Result<(), TransportError> {
        self.wait_for_learner()?;
        let len =
            send_message(&self.trajectories, &Message::Trajectory(chunk), &self.config, true)?;
        self.metrics.sent(Kind::Trajectory, len);
        self.notify()
    }

    fn send_frame(&mut self, frame: &[u8]) -> Result<(), TransportError> {
        check_size(Kind::Trajectory, frame.len(), &self.config)?;
        self.wait_for_learner()?;
        send_with(
            &self.trajectories,
            frame.len(),
            Kind::Trajectory,
            &self.config,
            true,
            &mut |out| {
                out.copy_from_slice(frame);
                Ok(())
            },
        )?;
        self.metrics.sent(Kind::Trajectory, frame.len());
        self.notify()
    }

    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError> {
        self.wait_for_learner()?;
        let len = send_message(&self.trajectories, &Message::Hello(hello), &self.config, true)?;
        self.metrics.sent(Kind::Hello, len);
        self.notify()
    }

    fn recv_control(&mut self, timeout: Duration) -> Result<Option<Control>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(sample) =
                self.control.receive().map_err(|e| err("receiving control messages", e))?
            {
                if let Some(control) =
                    super::deliver_control(sample.payload(), self.actor_id, &self.metrics)
                {
                    return Ok(Some(control));
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            std::thread::sleep(left.min(CONTROL_POLL));
        }
    }

    fn recv_weights_with(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: &mut dyn FnMut(&WeightsView<'_>),
    ) -> Result<Option<u64>, TransportError> {
        let deadline = Instant::now() + timeout;
        let poll = Duration::from_millis(self.config.shm.liveness_poll_ms);
        loop {
            let mut newest = None;
            while let Some(sample) =
                self.weights.receive().map_err(|e| err("receiving weights", e))?
            {
                newest = Some(sample);
            }
            if let Some(sample) = newest
                && let Some(version) =
                    super::deliver_weights(sample.payload(), newer_than, &self.metrics, f)
            {
                return Ok(Some(version));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Woken by the learner's notification; the poll bound covers history that arrives
            // with a connection update (no notification of its own).
            match self.weights_ready.timed_wait(|_| {}, left.min(poll)) {
                Ok(_) => {}
                // A signal (Ctrl-C) woke the wait: a timeout, the caller checks its stop flag.
                Err(ListenerWaitError::InterruptSignal) => return Ok(None),
                Err(e) => return Err(err("waiting for weights", e)),
            }
        }
    }
}
