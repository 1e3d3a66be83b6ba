//! The learner's end of the `shm` backend: subscribes to every actor's trajectories, publishes
//! weights and control messages, lists nodes to see actors come and go.

use super::*;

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
                if pickfleet_transport::deliver_incoming(sample.payload(), &self.metrics, f) {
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
