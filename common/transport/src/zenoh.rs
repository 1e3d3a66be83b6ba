//! The `zenoh` backend: across machines, peer-to-peer or through a `zenohd` router.
//!
//! Keys under `{transport.zenoh.key_prefix}/`: `traj/{actor}` (one publisher per actor, the
//! learner subscribes to `traj/*` through a FIFO bounded per actor key and in all
//! ([`super::zenoh_queue`]): when an actor's share is full zenoh stops reading, TCP pushes back
//! and `CongestionControl::Block` makes the sender wait — nothing is dropped),
//! `weights` (the learner's publisher, and a queryable on the same key answering with the newest
//! frame: a late joiner queries it, then follows the publications; the actor keeps only the
//! newest publication and the newest reply), `alive/actor/{id}` (a liveliness token per actor,
//! seen by the learner as joins and — when the session ends or the process dies — leaves) and
//! `control/{id}` (the learner's answers to actor `id`, put with `CongestionControl::Drop`: the
//! learner never waits for one actor; an actor whose Hello got no answer sends it again). An
//! actor's Hello is put on its `traj/{id}` key, ahead of its chunks.
//!
//! zenoh runs callbacks on its own receive threads, shared by every session of a process; a
//! callback that blocks stops every link of the process from being read. So callbacks here only
//! hand data over: the queryable passes queries to a replier thread (a reply of 64 MB blocks
//! until the querier has read it), and an actor's weights — publications and query replies —
//! land in an inbox the actor's thread sleeps on. An actor's query outlives one
//! `recv_weights_with` call (its timeout is `send_timeout_ms`), so a short poll does not
//! abandon a large reply in flight and ask again.
//!
//! The learner listens on `listen` and connects to those `connect` endpoints it does not listen
//! on itself; actors only connect (router mode: both listen). A session that has found no peer
//! or router `transport.zenoh.no_peer_warn_secs` after it opened warns once ([`PeerWatch`]).
//! zenoh runs its own multi-thread tokio runtime; this module uses its blocking API.

use super::zenoh_queue::KeyedQueue;
use super::zenoh_security;
use super::{
    ActorTransport, Incoming, LearnerTransport, PeerEvent, TransportError, TransportMetrics,
    check_size,
};
use crate::wire::{Control, Hello, Kind, Message, TrajectoryChunk, WeightsBuffer, WeightsView};
use pickfleet_config::{TransportConfig, ZenohMode};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, mpsc};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::{Query, Queryable};
use zenoh::sample::{Sample, SampleKind};

const BACKEND: &str = "zenoh";
/// Batches zenoh may queue per link on the data priority (its maximum).
const TX_DATA_BATCHES: usize = 16;
/// How often an actor without any weights asks the learner's queryable again.
const WEIGHTS_REQUERY: Duration = Duration::from_millis(250);
/// Control messages an actor's subscriber keeps.
const CONTROL_BUFFER: usize = 16;
/// How often a session that has found no peer yet looks again.
const PEER_LOOK_EVERY: Duration = Duration::from_millis(500);

fn err(operation: impl Into<String>, reason: impl std::fmt::Display) -> TransportError {
    TransportError::Backend {
        backend: BACKEND,
        operation: operation.into(),
        reason: reason.to_string(),
    }
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// Opens the session of process `name` (`learner`, `actor-N`, `evaluator-N`: the name its TLS
/// certificate carries); `listen` are the endpoints this side listens on. `access_control`: the
/// zenoh `access_control` section this session enforces on its peers, if any.
fn open_session(
    config: &TransportConfig,
    name: &str,
    listen: &[String],
    connect: &[String],
    access_control: Option<serde_json::Value>,
) -> Result<zenoh::Session, TransportError> {
    let z = &config.zenoh;
    let mode = match z.mode {
        ZenohMode::Peer => "peer",
        ZenohMode::Client => "client",
        ZenohMode::Router => "router",
    };
    let mut zc = zenoh::Config::default();
    let settings = [
        ("mode", format!("{mode:?}")),
        ("scouting/multicast/enabled", z.multicast_scouting.to_string()),
        ("transport/link/rx/buffer_size", z.rx_buffer_size.to_string()),
        // Batches (64 KiB each) queued per link for data: zenoh's default of 2 stalls a sender of
        // 1.8 MB chunks every 128 KiB; 16 is zenoh's maximum.
        ("transport/link/tx/queue/size/data", TX_DATA_BATCHES.to_string()),
        ("listen/endpoints", json_list(listen)),
        ("connect/endpoints", json_list(connect)),
        // A blocked sender waits as long as a send may block, instead of zenoh's 5 s after
        // which it closes the session.
        (
            "transport/link/tx/queue/congestion_control/block/wait_before_close",
            (config.send_timeout_ms.saturating_mul(1000)).to_string(),
        ),
    ];
    let tls = zenoh_security::tls_settings(config, name)?;
    let acl = access_control.map(|acl| ("access_control", acl.to_string()));
    for (key, value) in settings.into_iter().chain(tls).chain(acl) {
        zc.insert_json5(key, &value).map_err(|e| err(format!("setting {key}"), e))?;
    }
    zenoh::open(zc).wait().map_err(|e| err("opening the session", e))
}

fn key(config: &TransportConfig, suffix: &str) -> String {
    format!("{}/{suffix}", config.zenoh.key_prefix)
}

/// Watches whether a session found a peer or router: once `transport.zenoh.no_peer_warn_secs`
/// passed without one, it warns once (naming the endpoints and the keys that set them) and sets
/// `pickfleet_transport_no_peer` to 1, back to 0 when one shows up. Looked at from the calls
/// a process makes all the time anyway (receives, sends), at most every [`PEER_LOOK_EVERY`].
#[derive(Debug)]
struct PeerWatch {
    name: String,
    grace: Option<Duration>,
    opened: Instant,
    next_look: Instant,
    warned: bool,
    found: bool,
    /// What the warning says about the endpoints.
    endpoints: String,
}

impl PeerWatch {
    /// `listen`: the endpoints this session was given to listen on (None: it listens on none of
    /// `transport.zenoh.listen`, an actor outside router mode).
    fn new(
        config: &TransportConfig,
        name: &str,
        listen: Option<&[String]>,
        connect: &[String],
    ) -> Self {
        let z = &config.zenoh;
        let listening = match listen {
            None => "listening on no endpoint of its own (an actor only connects unless \
                     transport.zenoh.mode = \"router\")"
                .to_string(),
            Some([]) => "listening on zenoh's default, a random port".to_string(),
            Some(listen) => format!("listening on {listen:?}"),
        };
        let endpoints = format!(
            "connecting to {connect:?} (transport.zenoh.connect), {listening} \
             (transport.zenoh.listen), multicast scouting {} (transport.zenoh.multicast_scouting)",
            if z.multicast_scouting { "on" } else { "off" }
        );
        let now = Instant::now();
        Self {
            name: name.to_string(),
            grace: (z.no_peer_warn_secs > 0).then(|| Duration::from_secs(z.no_peer_warn_secs)),
            opened: now,
            next_look: now,
            warned: false,
            found: false,
            endpoints,
        }
    }

    fn look(&mut self, session: &zenoh::Session, metrics: &TransportMetrics) {
        let Some(grace) = self.grace else { return };
        let now = Instant::now();
        if self.found || now < self.next_look {
            return;
        }
        self.next_look = now + PEER_LOOK_EVERY;
        let info = session.info();
        if info.peers_zid().wait().next().is_some() || info.routers_zid().wait().next().is_some() {
            self.found = true;
            metrics.set_no_peer(false);
            if self.warned {
                tracing::info!("zenoh: {} found a peer after all", self.name);
            }
            return;
        }
        if !self.warned && now.duration_since(self.opened) >= grace {
            self.warned = true;
            metrics.set_no_peer(true);
            tracing::warn!(
                "zenoh: {} has found no peer {} s after opening its session \
                 (transport.zenoh.no_peer_warn_secs): {}; is the other side up, and does one \
                 side listen where the other connects?",
                self.name,
                grace.as_secs(),
                self.endpoints
            );
        }
    }
}

/// The learner's end.
pub struct ZenohLearner {
    config: TransportConfig,
    session: zenoh::Session,
    trajectories: Arc<KeyedQueue<Sample>>,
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
            .then(|| {
                zenoh_security::fleet_access_control(&z.key_prefix, config.max_actors as u32, &[])
            });
        let session = open_session(config, "learner", &z.listen, &connect, access_control)?;
        let peer_watch = PeerWatch::new(config, "the learner", Some(&z.listen), &connect);
        // `trajectory_queue` chunks per actor, as on shm; the total bounds what many keys hold.
        let queue = Arc::new(KeyedQueue::new(
            config.trajectory_queue,
            config.trajectory_queue * config.max_actors,
        ));
        let pushed = Arc::clone(&queue);
        let trajectory_subscriber = session
            .declare_subscriber(key(config, "traj/*"))
            .callback(move |sample| {
                pushed.push(sample.key_expr().as_str().to_string(), sample);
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
            let Some(sample) = self.trajectories.pop_timeout(left) else {
                return Ok(false);
            };
            let bytes = sample.payload().to_bytes();
            if super::deliver_incoming(&bytes, &self.metrics, f) {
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
            let Some(id) =
                sample.key_expr().as_str().rsplit('/').next().and_then(|s| s.parse().ok())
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
        let session = open_session(config, &name, &listen, &z.connect, None)?;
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
        self.trajectories
            .put(ZBytes::from(frame))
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
            if let Some(v) = super::deliver_weights(&bytes, floor, &self.metrics, f) {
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
            if let Some(control) = super::deliver_control(&bytes, self.actor_id, &self.metrics) {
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
