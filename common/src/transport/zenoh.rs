//! The `zenoh` backend: across machines, peer-to-peer or through a `zenohd` router.
//!
//! Keys under `{transport.zenoh.key_prefix}/`: `traj/{actor}` (one publisher per actor, the
//! learner subscribes to `traj/*` through a bounded FIFO: when it is full zenoh stops reading,
//! TCP pushes back and `CongestionControl::Block` makes the sender wait — nothing is dropped),
//! `weights` (the learner's publisher, and a queryable on the same key answering with the newest
//! frame: a late joiner queries it once, then follows the publications; the actor keeps only the
//! newest in a ring of one) and `alive/actor/{id}` (a liveliness token per actor, seen by the
//! learner as joins and — when the session ends or the process dies — leaves).
//!
//! The learner listens on `listen` and connects to those `connect` endpoints it does not listen
//! on itself; actors only connect (router mode: both listen). zenoh runs its own multi-thread
//! tokio runtime; this module uses its blocking API.

use super::{
    ActorTransport, LearnerTransport, PeerEvent, TransportError, TransportMetrics, check_size,
};
use crate::config::{TransportConfig, ZenohMode};
use crate::wire::{Kind, Message, TrajectoryChunk, TrajectoryView, WeightsBuffer, WeightsView};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::handlers::{FifoChannel, FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::sample::{Sample, SampleKind};

const BACKEND: &str = "zenoh";
/// How often an actor without any weights asks the learner's queryable again.
const WEIGHTS_REQUERY: Duration = Duration::from_millis(250);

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

/// Opens a session; `listen` are the endpoints this side listens on.
fn open_session(
    config: &TransportConfig,
    listen: &[String],
    connect: &[String],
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
        ("listen/endpoints", json_list(listen)),
        ("connect/endpoints", json_list(connect)),
        // A blocked sender waits as long as a send may block, instead of zenoh's 5 s after
        // which it closes the session.
        (
            "transport/link/tx/queue/congestion_control/block/wait_before_close",
            (config.send_timeout_ms.saturating_mul(1000)).to_string(),
        ),
    ];
    for (key, value) in settings {
        zc.insert_json5(key, &value).map_err(|e| err(format!("setting {key} = {value}"), e))?;
    }
    zenoh::open(zc).wait().map_err(|e| err("opening the session", e))
}

fn key(config: &TransportConfig, suffix: &str) -> String {
    format!("{}/{suffix}", config.zenoh.key_prefix)
}

/// The learner's end.
pub struct ZenohLearner {
    config: TransportConfig,
    session: zenoh::Session,
    trajectories: Subscriber<FifoChannelHandler<Sample>>,
    weights: Publisher<'static>,
    latest_weights: Arc<Mutex<Option<ZBytes>>>,
    _weights_queryable: Queryable<()>,
    actors: Subscriber<FifoChannelHandler<Sample>>,
    metrics: TransportMetrics,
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
        let session = open_session(config, &z.listen, &connect)?;
        let trajectories = session
            .declare_subscriber(key(config, "traj/*"))
            .with(FifoChannel::new(config.trajectory_queue * config.max_actors))
            .wait()
            .map_err(|e| err("declaring the trajectory subscriber", e))?;
        let weights = session
            .declare_publisher(key(config, "weights"))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| err("declaring the weights publisher", e))?;
        let latest_weights: Arc<Mutex<Option<ZBytes>>> = Arc::new(Mutex::new(None));
        let latest = Arc::clone(&latest_weights);
        let weights_key = key(config, "weights");
        let reply_metrics = metrics.clone();
        let weights_queryable = session
            .declare_queryable(key(config, "weights"))
            .callback(move |query| {
                let newest = latest.lock().unwrap_or_else(|p| p.into_inner()).clone();
                if let Some(bytes) = newest {
                    let len = bytes.len();
                    match query.reply(&weights_key, bytes).wait() {
                        Ok(()) => reply_metrics.sent(Kind::Weights, len),
                        Err(e) => tracing::warn!("zenoh: answering a weights query failed: {e}"),
                    }
                }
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
            trajectories,
            weights,
            latest_weights,
            _weights_queryable: weights_queryable,
            actors,
            metrics,
        })
    }
}

impl LearnerTransport for ZenohLearner {
    fn recv_trajectory_with(
        &mut self,
        timeout: Duration,
        f: &mut dyn FnMut(&TrajectoryView<'_>),
    ) -> Result<bool, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(sample) = self
                .trajectories
                .recv_timeout(left)
                .map_err(|e| err("receiving trajectories", e))?
            else {
                return Ok(false);
            };
            let bytes = sample.payload().to_bytes();
            if super::deliver_trajectory(&bytes, &self.metrics, f) {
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
}

/// An actor's end.
pub struct ZenohActor {
    config: TransportConfig,
    actor_id: u32,
    session: zenoh::Session,
    trajectories: Publisher<'static>,
    weights: Subscriber<RingChannelHandler<Sample>>,
    /// True once any weights arrived (no more queries needed).
    have_weights: bool,
    last_query: Option<Instant>,
    _token: LivelinessToken,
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
        let z = &config.zenoh;
        let listen = if z.mode == ZenohMode::Router { z.listen.clone() } else { Vec::new() };
        let session = open_session(config, &listen, &z.connect)?;
        let trajectories = session
            .declare_publisher(key(config, &format!("traj/{actor_id}")))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| err("declaring the trajectory publisher", e))?;
        let weights = session
            .declare_subscriber(key(config, "weights"))
            .with(RingChannel::new(1))
            .wait()
            .map_err(|e| err("declaring the weights subscriber", e))?;
        let token = session
            .liveliness()
            .declare_token(key(config, &format!("alive/actor/{actor_id}")))
            .wait()
            .map_err(|e| err("declaring the liveliness token", e))?;
        Ok(Self {
            config: config.clone(),
            actor_id,
            session,
            trajectories,
            weights,
            have_weights: false,
            last_query: None,
            _token: token,
            metrics,
        })
    }

    /// Frames put before the learner's subscription reaches us would be lost: wait (bounded).
    fn wait_for_learner(&self) -> Result<(), TransportError> {
        let timeout = Duration::from_millis(self.config.send_timeout_ms);
        let deadline = Instant::now() + timeout;
        loop {
            let status = self
                .trajectories
                .matching_status()
                .wait()
                .map_err(|e| err("matching status", e))?;
            if status.matching() {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(TransportError::SendTimeout { kind: "trajectory", timeout });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn put(&mut self, frame: Vec<u8>) -> Result<(), TransportError> {
        check_size(Kind::Trajectory, frame.len(), &self.config)?;
        self.wait_for_learner()?;
        let len = frame.len();
        self.trajectories
            .put(ZBytes::from(frame))
            .wait()
            .map_err(|e| err("sending a trajectory", e))?;
        self.metrics.sent(Kind::Trajectory, len);
        Ok(())
    }

    /// Asks the learner's queryable for the newest weights (late joiner).
    fn query_weights(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: &mut dyn FnMut(&WeightsView<'_>),
    ) -> Result<Option<u64>, TransportError> {
        self.last_query = Some(Instant::now());
        let replies = self
            .session
            .get(key(&self.config, "weights"))
            .timeout(timeout.max(Duration::from_millis(1)))
            .wait()
            .map_err(|e| err("querying weights", e))?;
        let mut delivered = None;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let bytes = sample.payload().to_bytes();
                let floor = delivered.or(newer_than);
                if let Some(v) = super::deliver_weights(&bytes, floor, &self.metrics, f) {
                    delivered = Some(v);
                }
            }
        }
        Ok(delivered)
    }
}

impl ActorTransport for ZenohActor {
    fn actor_id(&self) -> u32 {
        self.actor_id
    }

    fn send_trajectory(&mut self, chunk: &TrajectoryChunk) -> Result<(), TransportError> {
        let frame = Message::Trajectory(chunk).encode()?;
        self.put(frame)
    }

    fn send_frame(&mut self, frame: &[u8]) -> Result<(), TransportError> {
        self.put(frame.to_vec())
    }

    fn recv_weights_with(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: &mut dyn FnMut(&WeightsView<'_>),
    ) -> Result<Option<u64>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(sample) =
                self.weights.try_recv().map_err(|e| err("receiving weights", e))?
            {
                let bytes = sample.payload().to_bytes();
                if let Some(v) = super::deliver_weights(&bytes, newer_than, &self.metrics, f) {
                    self.have_weights = true;
                    return Ok(Some(v));
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if !self.have_weights && self.last_query.is_none_or(|t| t.elapsed() >= WEIGHTS_REQUERY)
            {
                if let Some(v) = self.query_weights(newer_than, left.min(WEIGHTS_REQUERY), f)? {
                    self.have_weights = true;
                    return Ok(Some(v));
                }
                continue;
            }
            if left.is_zero() {
                return Ok(None);
            }
            let wait = if self.have_weights { left } else { left.min(WEIGHTS_REQUERY) };
            if let Some(sample) =
                self.weights.recv_timeout(wait).map_err(|e| err("receiving weights", e))?
            {
                let bytes = sample.payload().to_bytes();
                if let Some(v) = super::deliver_weights(&bytes, newer_than, &self.metrics, f) {
                    self.have_weights = true;
                    return Ok(Some(v));
                }
            }
        }
    }
}
