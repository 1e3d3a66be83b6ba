//! The `zenoh` backend: across machines, peer-to-peer or through a `zenohd` router.
//!
//! Keys under `{transport.zenoh.key_prefix}/`: `traj/{actor}` (one publisher per actor, the
//! learner subscribes to `traj/*` through a FIFO bounded per actor key and in all
//! (`queue.rs`): when an actor's share is full zenoh stops reading, TCP pushes back
//! and `CongestionControl::Block` makes the sender wait — nothing is dropped),
//! `weights` (the learner's publisher, and a queryable on the same key answering with the newest
//! frame: a late joiner queries it, then follows the publications; the actor keeps only the
//! newest publication and the newest reply), `alive/actor/{id}` (a liveliness token per actor,
//! seen by the learner as joins and — when the session ends or the process dies — leaves) and
//! `control/{id}` (the learner's answers to actor `id`, put with `CongestionControl::Drop`: the
//! learner never waits for one actor; an actor whose Hello got no answer sends it again). An
//! actor's Hello is put on its `traj/{id}` key, ahead of its chunks. Every frame on `traj/{id}`
//! carries its stream number as the sample's attachment
//! ([`pickfleet_transport::sequence`]): a frame put while a link is silently cut is accepted by
//! zenoh and lost without a trace on either side, so the learner counts the gaps
//! (`pickfleet_transport_lost_total`) and refuses repeats.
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
//! zenoh runs its own multi-thread tokio runtime; this crate uses its blocking API.
//!
//! This file holds the session and what both ends share; `learner.rs` and `actor.rs` hold the
//! two ends, `queue.rs` the learner's per-actor FIFO, `security.rs` TLS and the access list,
//! `tls_keys.rs` the TLS key updates.

mod actor;
mod learner;
mod queue;
mod security;
mod tls_keys;

pub use actor::ZenohActor;
pub use learner::ZenohLearner;
pub use security::{MAX_EVALUATORS, fleet_access_control};
pub use tls_keys::tls_encrypters_made;

use crate::queue::KeyedQueue;
use pickfleet_config::{TransportConfig, ZenohMode};
use pickfleet_transport::sequence::{StreamGaps, StreamNumber, StreamNumbering, Verdict};
use pickfleet_transport::wire::{
    self, Control, Hello, Kind, Message, TrajectoryChunk, WeightsBuffer, WeightsView,
};
use pickfleet_transport::{
    ActorTransport, Incoming, LearnerTransport, PeerEvent, TransportError, TransportMetrics,
    check_size,
};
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

/// What zenoh may reassemble of one message beyond the largest frame a session takes: the
/// message's own header and key expression.
const MESSAGE_OVERHEAD: usize = 64 * 1024;

/// Opens the session of process `name` (`learner`, `actor-N`, `evaluator-N`: the name its TLS
/// certificate carries); `listen` are the endpoints this side listens on. `largest_frame`: the
/// largest frame it receives (the learner `transport.max_trajectory_bytes`, an actor
/// `transport.max_weights_bytes`): zenoh drops a message larger than that plus
/// [`MESSAGE_OVERHEAD`] while reassembling it (its receive limit,
/// `transport/link/rx/max_message_size`, instead of zenoh's 1 GiB). `access_control`: the zenoh
/// `access_control` section this session enforces on its peers, if any.
fn open_session(
    config: &TransportConfig,
    name: &str,
    largest_frame: usize,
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
        (
            "transport/link/rx/max_message_size",
            largest_frame.saturating_add(MESSAGE_OVERHEAD).to_string(),
        ),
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
    let tls = security::tls_settings(config, name)?;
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
