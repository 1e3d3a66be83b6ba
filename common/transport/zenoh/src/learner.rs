//! The learner's end of the `zenoh` backend: the trajectory subscriber, the weights publisher
//! and its queryable, the actors' liveliness.

use super::*;

/// The learner's end.
pub struct ZenohLearner {
    config: TransportConfig,
    session: zenoh::Session,
    /// Samples of the trajectory stream, each with its sender (the `N` of `traj/N`).
    trajectories: Arc<KeyedQueue<(u32, Sample)>>,
    /// Each actor's stream numbers: gaps are frames the link lost, counted.
    gaps: StreamGaps,
    _trajectory_subscriber: Subscriber<()>,
    weights: Publisher<'static>,
    latest_weights: Arc<Mutex<Option<ZBytes>>>,
    _weights_queryable: Queryable<()>,
    actors: Subscriber<FifoChannelHandler<Sample>>,
    peer_watch: PeerWatch,
    metrics: TransportMetrics,
}

impl Drop for ZenohLearner {
    /// A receive thread blocked in a full queue must not keep the session from closing.
    fn drop(&mut self) {
        self.trajectories.close();
    }
}

impl std::fmt::Debug for ZenohLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohLearner").field("zid", &self.session.zid()).finish()
    }
}

impl ZenohLearner {
    pub fn open(
        config: &TransportConfig,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let z = &config.zenoh;
        let connect: Vec<String> =
            z.connect.iter().filter(|e| !z.listen.contains(e)).cloned().collect();
        // Peer to peer, the actors' links end here and the learner enforces the access list;
        // through a router, the router does (its peers are the router, not the actors).
        let access_control = (z.tls.enabled() && z.tls.access_control && z.mode == ZenohMode::Peer)
            .then(|| security::fleet_access_control(&z.key_prefix, config.max_actors as u32, &[]));
        let session = open_session(
            config,
            "learner",
            config.max_trajectory_bytes,
            &z.listen,
            &connect,
            access_control,
        )?;
        let peer_watch = PeerWatch::new(config, "the learner", Some(&z.listen), &connect);
        // `trajectory_queue` chunks per actor, as on shm; the total bounds what many keys hold.
        let queue = Arc::new(KeyedQueue::new(
            config.trajectory_queue,
            config.trajectory_queue * config.max_actors,
        ));
        let pushed = Arc::clone(&queue);
        let (refusals, bounds) = (metrics.clone(), Bounds::of(config));
        let trajectory_subscriber = session
            .declare_subscriber(key(config, "traj/*"))
            .callback(move |sample| {
                if let Some(sender) = bounds.admit(&sample, &refusals) {
                    pushed.push(sample.key_expr().as_str().to_string(), (sender, sample));
                }
            })
            .wait()
            .map_err(|e| err("declaring the trajectory subscriber", e))?;
        let weights = session
            .declare_publisher(key(config, "weights"))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| err("declaring the weights publisher", e))?;
        let latest_weights: Arc<Mutex<Option<ZBytes>>> = Arc::new(Mutex::new(None));
        let (query_tx, query_rx) = mpsc::channel::<Query>();
        spawn_weights_replier(
            query_rx,
            Arc::clone(&latest_weights),
            key(config, "weights"),
            metrics.clone(),
        )?;
        let weights_queryable = session
            .declare_queryable(key(config, "weights"))
            .callback(move |query| {
                // Never blocks: the replier thread answers.
                let _ = query_tx.send(query);
            })
            .wait()
            .map_err(|e| err("declaring the weights queryable", e))?;
        let actors = session
            .liveliness()
            .declare_subscriber(key(config, "alive/actor/*"))
            .history(true)
            .with(FifoChannel::new(1024))
            .wait()
            .map_err(|e| err("declaring the liveliness subscriber", e))?;
        Ok(Self {
            config: config.clone(),
            session,
            trajectories: queue,
            gaps: StreamGaps::default(),
            _trajectory_subscriber: trajectory_subscriber,
            weights,
            latest_weights,
            _weights_queryable: weights_queryable,
            actors,
            peer_watch,
            metrics,
        })
    }
}

/// What the trajectory subscriber lets into the queue, checked on zenoh's receive thread before
/// anything is decoded or kept.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    max_actors: u32,
    max_frame: usize,
}

impl Bounds {
    fn of(config: &TransportConfig) -> Self {
        Self { max_actors: config.max_actors as u32, max_frame: config.max_trajectory_bytes }
    }

    /// The sample's sender if it may be queued; otherwise it is dropped and counted in
    /// `pickfleet_transport_refused_total`: `identity` (not an actor's key), `id_range` (an id
    /// of `transport.max_actors` or more), `too_large` (over `transport.max_trajectory_bytes`).
    fn admit(&self, sample: &Sample, metrics: &TransportMetrics) -> Option<u32> {
        let key = sample.key_expr().as_str();
        let refused = match sender_of(key) {
            None => "identity",
            Some(sender) if sender >= self.max_actors => "id_range",
            Some(_) if sample.payload().len() > self.max_frame => "too_large",
            Some(sender) => return Some(sender),
        };
        tracing::debug!(
            "refused a sample of {} bytes on {key} ({refused})",
            sample.payload().len()
        );
        metrics.refused_by_learner(refused);
        None
    }
}

/// The actor a trajectory sample came from: the `N` of its key `…/traj/N` (the subscriber's
/// `traj/*`; the access list lets only the certificate `actor-N` put there), written as the
/// number's own digits (`03` or `+3` would be another key); `None` for anything else.
fn sender_of(key: &str) -> Option<u32> {
    let last = key.rsplit('/').next()?;
    let id: u32 = last.parse().ok()?;
    (id.to_string() == last).then_some(id)
}

/// Answers weights queries with the newest frame, on a thread of its own (a reply blocks while
/// the querier's link is congested). Ends when the queryable, and with it the sender, is gone.
fn spawn_weights_replier(
    queries: mpsc::Receiver<Query>,
    latest: Arc<Mutex<Option<ZBytes>>>,
    weights_key: String,
    metrics: TransportMetrics,
) -> Result<(), TransportError> {
    std::thread::Builder::new()
        .name("zenoh-weights-replier".into())
        .spawn(move || {
            for query in queries {
                let newest = latest.lock().unwrap_or_else(|p| p.into_inner()).clone();
                // No weights yet: dropping the query answers it with no replies.
                if let Some(bytes) = newest {
                    let len = bytes.len();
                    match query.reply(&weights_key, bytes).wait() {
                        Ok(()) => metrics.sent(Kind::Weights, len),
                        Err(e) => tracing::warn!("zenoh: answering a weights query failed: {e}"),
                    }
                }
            }
        })
        .map(|_| ())
        .map_err(|e| err("starting the weights replier thread", e))
}

impl LearnerTransport for ZenohLearner {
    fn recv_with(
        &mut self,
        timeout: Duration,
        f: &mut dyn FnMut(Incoming<'_>),
    ) -> Result<bool, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some((sender, sample)) = self.trajectories.pop_timeout(left) else {
                return Ok(false);
            };
            let number = sample.attachment().and_then(|a| StreamNumber::from_bytes(&a.to_bytes()));
            let bytes = sample.payload().to_bytes();
            // A build before stream numbers (wire format 3 and older) numbers nothing: its Hello
            // still goes on to the handshake, which refuses it by version, by name.
            let older_hello = number.is_none() && wire::hello_sender(&bytes).is_some();
            if !older_hello && self.gaps.observe(sender, number, &self.metrics) == Verdict::Refuse {
                continue;
            }
            if pickfleet_transport::deliver_incoming_from(&bytes, sender, &self.metrics, f) {
                return Ok(true);
            }
        }
    }

    fn publish_weights(&mut self, weights: &WeightsBuffer) -> Result<(), TransportError> {
        let frame = Message::Weights(weights).encode()?;
        check_size(Kind::Weights, frame.len(), &self.config)?;
        let len = frame.len();
        let bytes = ZBytes::from(frame);
        *self.latest_weights.lock().unwrap_or_else(|p| p.into_inner()) = Some(bytes.clone());
        self.weights.put(bytes).wait().map_err(|e| err("publishing weights", e))?;
        self.metrics.sent(Kind::Weights, len);
        Ok(())
    }

    fn poll_peers(&mut self) -> Result<Vec<PeerEvent>, TransportError> {
        self.peer_watch.look(&self.session, &self.metrics);
        let mut events = Vec::new();
        while let Some(sample) = self.actors.try_recv().map_err(|e| err("reading liveliness", e))? {
            // Only ids the fleet can have: a peer's made-up ids never reach the learner's state.
            let Some(id) = sender_of(sample.key_expr().as_str())
                .filter(|id| (*id as usize) < self.config.max_actors)
            else {
                continue;
            };
            events.push(match sample.kind() {
                SampleKind::Put => PeerEvent::Joined(id),
                SampleKind::Delete => PeerEvent::Left(id),
            });
        }
        Ok(events)
    }

    fn send_control(&mut self, control: &Control) -> Result<(), TransportError> {
        let frame = Message::Control(control).encode()?;
        let len = frame.len();
        self.session
            .put(key(&self.config, &format!("control/{}", control.to)), frame)
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| err("sending a control message", e))?;
        self.metrics.sent(Kind::Control, len);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::sender_of;

    #[test]
    fn the_sender_is_the_canonical_number_ending_the_key() {
        assert_eq!(sender_of("fleet/traj/3"), Some(3));
        assert_eq!(sender_of("fleet/traj/0"), Some(0));
        for other in ["fleet/traj/03", "fleet/traj/+3", "fleet/traj/x", "fleet/traj/-1", ""] {
            assert_eq!(sender_of(other), None, "{other}");
        }
    }
}
