//! The transport's Prometheus metrics: bytes and messages each way, frames the decoder refused
//! by reason, messages the learner's handshake refused by reason, and whether a zenoh session
//! has found no peer past its grace. Every endpoint of a
//! process shares one [`TransportMetrics`] (cheap to clone).

use crate::wire::{Kind, WireError};
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct FlowLabels {
    direction: &'static str,
    kind: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct ReasonLabels {
    reason: &'static str,
}

/// The `reason` labels of `pickfleet_transport_refused_total`: Hellos refused — `version`
/// (another wire format), `image_size`, `action_size`, `policy` (variant or shape), `cods` (another
/// CODs weights file), `env` (another `[sim]` section) — and chunks dropped — `unannounced` (no
/// accepted Hello from that actor), `refused_peer` (from an actor that was refused), `shape`
/// (sizes other than the learner's) — and, for either, `identity` (the id written in the frame is not the sender's: on zenoh, the
/// `N` of the key `traj/N` it arrived on), `id_range` (an actor id of `transport.max_actors` or
/// more), `too_large` (a received frame over `transport.max_trajectory_bytes`, refused before
/// it is decoded), `sequence` (a frame whose stream number the sender's stream already had, or
/// none: [`crate::sequence`]).
pub const REFUSAL_REASONS: &[&str] = &[
    "version",
    "image_size",
    "action_size",
    "policy",
    "cods",
    "env",
    "unannounced",
    "refused_peer",
    "shape",
    "identity",
    "id_range",
    "too_large",
    "sequence",
];

/// Counters `pickfleet_transport_{bytes,messages,decode_errors,refused,lost}_total` and the gauge
/// `pickfleet_transport_no_peer`.
#[derive(Debug, Clone, Default)]
pub struct TransportMetrics {
    bytes: Family<FlowLabels, Counter>,
    messages: Family<FlowLabels, Counter>,
    decode_errors: Family<ReasonLabels, Counter>,
    refused: Family<ReasonLabels, Counter>,
    lost: Counter,
    no_peer: Gauge,
}

impl TransportMetrics {
    /// Registers the counters in `registry`.
    pub fn register(registry: &mut Registry) -> Self {
        let metrics = Self::default();
        registry.register(
            "pickfleet_transport_bytes",
            "Frame bytes sent or received, by direction and message kind",
            metrics.bytes.clone(),
        );
        registry.register(
            "pickfleet_transport_messages",
            "Frames sent or received, by direction and message kind",
            metrics.messages.clone(),
        );
        registry.register(
            "pickfleet_transport_decode_errors",
            "Received frames refused by the decoder, by reason",
            metrics.decode_errors.clone(),
        );
        registry.register(
            "pickfleet_transport_refused",
            "Messages the learner refused (Hellos) or dropped (chunks, and frames refused \
             before decoding: too large, another sender's id, an id out of range), by reason",
            metrics.refused.clone(),
        );
        registry.register(
            "pickfleet_transport_lost",
            "Trajectory frames an actor sent that never reached the learner: gaps in the \
             numbers of an actor's stream, counted when its next frame arrives",
            metrics.lost.clone(),
        );
        registry.register(
            "pickfleet_transport_no_peer",
            "1 while this process's zenoh session has found no peer or router past \
             transport.zenoh.no_peer_warn_secs, else 0",
            metrics.no_peer.clone(),
        );
        // Every reason is exported from the start (at 0), so rates and alerts see the series.
        metrics.decode_errors_total();
        for reason in REFUSAL_REASONS {
            let _ = metrics.refused.get_or_create(&ReasonLabels { reason });
        }
        metrics
    }

    /// Counters not registered anywhere (tests, tools).
    pub fn unregistered() -> Self {
        Self::default()
    }

    /// Counts one frame of `kind`, `bytes` long, sent.
    pub fn sent(&self, kind: Kind, bytes: usize) {
        self.flow("sent", kind, bytes);
    }

    /// Counts one frame of `kind`, `bytes` long, received.
    pub fn received(&self, kind: Kind, bytes: usize) {
        self.flow("received", kind, bytes);
    }

    fn flow(&self, direction: &'static str, kind: Kind, bytes: usize) {
        let labels = FlowLabels { direction, kind: kind.name() };
        self.bytes.get_or_create(&labels).inc_by(bytes as u64);
        self.messages.get_or_create(&labels).inc();
    }

    /// Counts one received frame refused by the decoder, by the error's reason.
    pub fn refused(&self, error: &WireError) {
        self.decode_errors.get_or_create(&ReasonLabels { reason: error.reason() }).inc();
    }

    /// Counts one message refused by the learner's handshake, `reason` one of
    /// [`REFUSAL_REASONS`].
    pub fn refused_by_learner(&self, reason: &'static str) {
        debug_assert!(REFUSAL_REASONS.contains(&reason), "unlisted refusal reason {reason}");
        self.refused.get_or_create(&ReasonLabels { reason }).inc();
    }

    /// Messages refused by the learner's handshake so far with `reason`.
    pub fn refused_by_learner_total(&self, reason: &'static str) -> u64 {
        self.refused.get_or_create(&ReasonLabels { reason }).get()
    }

    /// Frames refused so far, all reasons.
    pub fn decode_errors_total(&self) -> u64 {
        ["truncated", "magic", "version", "kind", "length", "checksum", "malformed", "unencodable"]
            .iter()
            .map(|reason| self.decode_errors.get_or_create(&ReasonLabels { reason }).get())
            .sum()
    }

    /// Counts `frames` trajectory frames lost on the way (a gap in a sender's stream numbers).
    pub fn lost(&self, frames: u64) {
        self.lost.inc_by(frames);
    }

    /// Trajectory frames counted as lost so far.
    pub fn lost_total(&self) -> u64 {
        self.lost.get()
    }

    /// Whether the session has found no peer past its grace (`pickfleet_transport_no_peer`).
    pub fn set_no_peer(&self, alone: bool) {
        self.no_peer.set(i64::from(alone));
    }

    /// Frames of `kind` received so far.
    pub fn received_messages(&self, kind: Kind) -> u64 {
        self.messages.get_or_create(&FlowLabels { direction: "received", kind: kind.name() }).get()
    }
}
