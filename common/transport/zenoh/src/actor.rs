//! An actor's (or an evaluator's) end of the `zenoh` backend: its trajectory publisher, its
//! liveliness token, the weights inbox and the control subscriber.

use super::*;

/// What zenoh's callbacks hand an actor: the newest publication and the newest query reply
/// (kept apart, a reply may be older than a publication), and whether a query is in flight.
#[derive(Default)]
struct Inbox {
    published: Option<ZBytes>,
    queried: Option<ZBytes>,
    query_in_flight: bool,
}

/// The [`Inbox`] and the condition variable the actor's thread sleeps on.
#[derive(Default)]
struct WeightsInbox {
    inbox: Mutex<Inbox>,
    arrived: Condvar,
}

impl WeightsInbox {
    fn lock(&self) -> MutexGuard<'_, Inbox> {
        self.inbox.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn update(&self, change: impl FnOnce(&mut Inbox)) {
        change(&mut self.lock());
        self.arrived.notify_all();
    }
}

/// Marks the query done when zenoh drops the reply callback (final reply or timeout).
struct QueryDone(Arc<WeightsInbox>);

impl Drop for QueryDone {
    fn drop(&mut self) {
        self.0.update(|inbox| inbox.query_in_flight = false);
    }
}

/// An actor's end.
pub struct ZenohActor {
    config: TransportConfig,
    actor_id: u32,
    session: zenoh::Session,
    trajectories: Publisher<'static>,
    /// Numbers every frame put on `traj/{id}` (sent as the sample's attachment), so the learner
    /// counts what the link loses.
    numbering: StreamNumbering,
    _weights: Subscriber<()>,
    /// The learner's answers on `control/{id}`; none for an evaluator. `control/{id}` is actor
    /// `id`'s key, and an evaluator never reads answers: its FIFO filled with actor `id`'s and,
    /// full, blocked zenoh's receive thread — the evaluator got no more weights, the learner
    /// closed the stalled link, and every link closed so left its socket open.
    control: Option<Subscriber<FifoChannelHandler<Sample>>>,
    inbox: Arc<WeightsInbox>,
    /// True once any weights arrived (no more queries needed).
    have_weights: bool,
    last_query: Option<Instant>,
    _token: LivelinessToken,
    peer_watch: PeerWatch,
    metrics: TransportMetrics,
}

impl std::fmt::Debug for ZenohActor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohActor").field("actor_id", &self.actor_id).finish()
    }
}

impl ZenohActor {
    pub fn open(
        config: &TransportConfig,
        actor_id: u32,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        Self::open_as(config, actor_id, "actor", metrics)
    }

    /// The endpoint of evaluator `id`: an actor's endpoint whose liveliness token
    /// (`alive/evaluator/{id}`) the learner does not count as an actor; it only receives weights.
    pub fn open_evaluator(
        config: &TransportConfig,
        id: u32,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        Self::open_as(config, id, "evaluator", metrics)
    }

    /// `role`: `actor` or `evaluator`, naming the liveliness token (`alive/{role}/{id}`) and
    /// the TLS certificate (`{role}-{id}`).
    fn open_as(
        config: &TransportConfig,
        actor_id: u32,
        role: &str,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let z = &config.zenoh;
        let listen = if z.mode == ZenohMode::Router { z.listen.clone() } else { Vec::new() };
        let name = format!("{role}-{actor_id}");
        let session =
            open_session(config, &name, config.max_weights_bytes, &listen, &z.connect, None)?;
        let given = (z.mode == ZenohMode::Router).then_some(listen.as_slice());
        let peer_watch = PeerWatch::new(config, &name, given, &z.connect);
        let trajectories = session
            .declare_publisher(key(config, &format!("traj/{actor_id}")))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| err("declaring the trajectory publisher", e))?;
        let inbox = Arc::new(WeightsInbox::default());
        let to_inbox = Arc::clone(&inbox);
        let weights = session
            .declare_subscriber(key(config, "weights"))
            .callback(move |sample| {
                let frame = sample.payload().clone();
                to_inbox.update(|inbox| inbox.published = Some(frame));
            })
            .wait()
            .map_err(|e| err("declaring the weights subscriber", e))?;
        let control = if role == "actor" {
            let subscriber = session
                .declare_subscriber(key(config, &format!("control/{actor_id}")))
                .with(FifoChannel::new(CONTROL_BUFFER))
                .wait()
                .map_err(|e| err("declaring the control subscriber", e))?;
            Some(subscriber)
        } else {
            None
        };
        let token = session
            .liveliness()
            .declare_token(key(config, &format!("alive/{role}/{actor_id}")))
            .wait()
            .map_err(|e| err("declaring the liveliness token", e))?;
        Ok(Self {
            config: config.clone(),
            actor_id,
            session,
            trajectories,
            numbering: StreamNumbering::new(),
            _weights: weights,
            control,
            inbox,
            have_weights: false,
            last_query: None,
            _token: token,
            peer_watch,
            metrics,
        })
    }

    /// Frames put before the learner's subscription reaches us would be lost: wait (bounded).
    /// With no link left (a partition, the learner gone) the matching status may still say
    /// yes while puts go nowhere, so a session without any peer or router waits too: the
    /// caller's chunk then times out and is dropped and counted.
    fn wait_for_learner(&mut self) -> Result<(), TransportError> {
        let timeout = Duration::from_millis(self.config.send_timeout_ms);
        let deadline = Instant::now() + timeout;
        loop {
            self.peer_watch.look(&self.session, &self.metrics);
            let status = self
                .trajectories
                .matching_status()
                .wait()
                .map_err(|e| err("matching status", e))?;
            let info = self.session.info();
            let linked = info.peers_zid().wait().next().is_some()
                || info.routers_zid().wait().next().is_some();
            if status.matching() && linked {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(TransportError::SendTimeout { kind: "trajectory", timeout });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn put(&mut self, kind: Kind, frame: Vec<u8>) -> Result<(), TransportError> {
        check_size(kind, frame.len(), &self.config)?;
        self.wait_for_learner()?;
        let len = frame.len();
        let number = self.numbering.next_number().to_bytes();
        self.trajectories
            .put(ZBytes::from(frame))
            .attachment(ZBytes::from(number.to_vec()))
            .wait()
            .map_err(|e| err(format!("sending a {} frame", kind.name()), e))?;
        self.metrics.sent(kind, len);
        Ok(())
    }

    /// Asks the learner's queryable for the newest weights (late joiner). The reply lands in
    /// the inbox; the query stays open up to `send_timeout_ms`, across receive calls.
    fn start_query(&mut self) -> Result<(), TransportError> {
        self.last_query = Some(Instant::now());
        self.inbox.update(|inbox| inbox.query_in_flight = true);
        let done = QueryDone(Arc::clone(&self.inbox));
        let started = self
            .session
            .get(key(&self.config, "weights"))
            .timeout(Duration::from_millis(self.config.send_timeout_ms))
            .callback(move |reply| {
                if let Ok(sample) = reply.result() {
                    let frame = sample.payload().clone();
                    done.0.update(|inbox| inbox.queried = Some(frame));
                }
            })
            .wait();
        if let Err(e) = started {
            self.inbox.update(|inbox| inbox.query_in_flight = false);
            return Err(err("querying weights", e));
        }
        Ok(())
    }

    /// Decodes what the inbox held (the reply first, it may be the older); hands every frame
    /// newer than the last one handed over to `f`. Returns the newest version handed over.
    fn deliver(
        &mut self,
        frames: [Option<ZBytes>; 2],
        newer_than: Option<u64>,
        f: &mut dyn FnMut(&WeightsView<'_>),
    ) -> Option<u64> {
        let mut delivered = None;
        for frame in frames.into_iter().flatten() {
            let bytes = frame.to_bytes();
            let floor = delivered.or(newer_than);
            if let Some(v) = pickfleet_transport::deliver_weights(&bytes, floor, &self.metrics, f) {
                delivered = Some(v);
                self.have_weights = true;
            }
        }
        delivered
    }
}

impl ActorTransport for ZenohActor {
    fn actor_id(&self) -> u32 {
        self.actor_id
    }

    fn send_trajectory(&mut self, chunk: &TrajectoryChunk) -> Result<(), TransportError> {
        let frame = Message::Trajectory(chunk).encode()?;
        self.put(Kind::Trajectory, frame)
    }

    fn send_frame(&mut self, frame: &[u8]) -> Result<(), TransportError> {
        self.put(Kind::Trajectory, frame.to_vec())
    }

    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError> {
        self.put(Kind::Hello, Message::Hello(hello).encode()?)
    }

    fn recv_control(&mut self, timeout: Duration) -> Result<Option<Control>, TransportError> {
        let Some(subscriber) = &self.control else {
            // An evaluator: no answers come.
            std::thread::sleep(timeout);
            return Ok(None);
        };
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let sample =
                if left.is_zero() { subscriber.try_recv() } else { subscriber.recv_timeout(left) }
                    .map_err(|e| err("receiving control messages", e))?;
            let Some(sample) = sample else { return Ok(None) };
            let bytes = sample.payload().to_bytes();
            if let Some(control) =
                pickfleet_transport::deliver_control(&bytes, self.actor_id, &self.metrics)
            {
                return Ok(Some(control));
            }
        }
    }

    fn recv_weights_with(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: &mut dyn FnMut(&WeightsView<'_>),
    ) -> Result<Option<u64>, TransportError> {
        let deadline = Instant::now() + timeout;
        self.peer_watch.look(&self.session, &self.metrics);
        loop {
            let (frames, querying) = {
                let mut inbox = self.inbox.lock();
                ([inbox.queried.take(), inbox.published.take()], inbox.query_in_flight)
            };
            if frames.iter().any(Option::is_some) {
                if let Some(v) = self.deliver(frames, newer_than, f) {
                    return Ok(Some(v));
                }
                continue;
            }
            let requery_in = self
                .last_query
                .map_or(Duration::ZERO, |t| WEIGHTS_REQUERY.saturating_sub(t.elapsed()));
            // A caller without weights (also one that dropped its own: a learner that lost
            // track of it may have restarted) asks for the newest.
            let may_query = (!self.have_weights || newer_than.is_none()) && !querying;
            if may_query && requery_in.is_zero() {
                self.start_query()?;
                continue;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let wait = if may_query { left.min(requery_in) } else { left };
            let inbox = self.inbox.lock();
            // Nothing changed since it was looked at (else a wake-up was missed): sleep.
            if inbox.published.is_none()
                && inbox.queried.is_none()
                && inbox.query_in_flight == querying
            {
                let _ = self.inbox.arrived.wait_timeout(inbox, wait);
            }
        }
    }
}
