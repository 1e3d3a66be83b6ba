//! What every backend does with a frame it received or is about to send: decode it, count it,
//! hand it over or refuse it (counted in `pickfleet_transport_decode_errors_total` and logged at
//! debug level), and refuse frames over the configured maximum before they are sent.

use crate::wire::{self, Control, MessageView, Role, WeightsView, WireError};
use crate::{Incoming, TransportError, TransportMetrics};
use pickfleet_config::TransportConfig;

/// Decodes a frame from the trajectory stream (a chunk or a Hello) and hands it to `f`;
/// refusals are counted and logged at debug level. A Hello of another format version is refused
/// and counted, and still handed over as [`Incoming::OtherVersion`]. True when `f` was called.
pub fn deliver_incoming(
    frame: &[u8],
    metrics: &TransportMetrics,
    f: &mut dyn FnMut(Incoming<'_>),
) -> bool {
    deliver_trajectory_stream(frame, None, metrics, f)
}

/// Like [`deliver_incoming`] for a frame whose sender the transport knows (on zenoh, the `N` of
/// the key `traj/N` the frame arrived on, which the access list binds to the certificate
/// `actor-N`): a chunk, Hello or other-version Hello whose id is not `sender` is dropped and
/// counted in `pickfleet_transport_refused_total{reason="identity"}` (not as received), never
/// handed over, so it cannot change another actor's standing. True when `f` was called.
pub fn deliver_incoming_from(
    frame: &[u8],
    sender: u32,
    metrics: &TransportMetrics,
    f: &mut dyn FnMut(Incoming<'_>),
) -> bool {
    deliver_trajectory_stream(frame, Some(sender), metrics, f)
}

/// [`deliver_incoming`], and with `sender` the identity check of [`deliver_incoming_from`].
fn deliver_trajectory_stream(
    frame: &[u8],
    sender: Option<u32>,
    metrics: &TransportMetrics,
    f: &mut dyn FnMut(Incoming<'_>),
) -> bool {
    let (incoming, kind) = match wire::decode(frame) {
        Ok(MessageView::Trajectory(view)) => (Incoming::Chunk(view), Some(wire::Kind::Trajectory)),
        Ok(MessageView::Hello(hello)) => (Incoming::Hello(hello), Some(wire::Kind::Hello)),
        Ok(other) => {
            refuse(unexpected("trajectory stream", &other), metrics);
            return false;
        }
        Err(error) => {
            let sender = match error {
                WireError::UnsupportedVersion { .. } => wire::hello_sender(frame),
                _ => None,
            };
            refuse(error, metrics);
            match sender {
                Some((version, Role::Actor, actor)) => {
                    (Incoming::OtherVersion { actor, version }, None)
                }
                _ => return false,
            }
        }
    };
    let claimed = match &incoming {
        Incoming::Chunk(view) => view.actor_id,
        Incoming::Hello(hello) => hello.id,
        Incoming::OtherVersion { actor, .. } => *actor,
    };
    if let Some(sender) = sender.filter(|&sender| sender != claimed) {
        tracing::debug!("refused a frame claiming actor {claimed} from the sender of {sender}");
        metrics.refused_by_learner("identity");
        return false;
    }
    if let Some(kind) = kind {
        metrics.received(kind, frame.len());
    }
    f(incoming);
    true
}

/// Decodes a frame from the control stream: the control message if it is addressed to `actor`
/// (messages for other actors, where a backend shows every actor every message, are skipped
/// silently); anything else is refused and counted.
pub fn deliver_control(frame: &[u8], actor: u32, metrics: &TransportMetrics) -> Option<Control> {
    match wire::decode(frame) {
        Ok(MessageView::Control(control)) => (control.to == actor).then(|| {
            metrics.received(wire::Kind::Control, frame.len());
            control
        }),
        Ok(other) => {
            refuse(unexpected("control stream", &other), metrics);
            None
        }
        Err(error) => {
            refuse(error, metrics);
            None
        }
    }
}

/// Decodes a frame from the weights stream; hands it to `f` when its version is above
/// `newer_than`. Returns the version handed over.
pub fn deliver_weights(
    frame: &[u8],
    newer_than: Option<u64>,
    metrics: &TransportMetrics,
    f: &mut dyn FnMut(&WeightsView<'_>),
) -> Option<u64> {
    match wire::decode(frame) {
        Ok(MessageView::Weights(view)) => {
            metrics.received(wire::Kind::Weights, frame.len());
            if newer_than.is_some_and(|v| view.version <= v) {
                return None;
            }
            f(&view);
            Some(view.version)
        }
        Ok(other) => {
            refuse(unexpected("weights stream", &other), metrics);
            None
        }
        Err(error) => {
            refuse(error, metrics);
            None
        }
    }
}

/// A well-formed frame of a kind that does not belong on `stream`.
fn unexpected(stream: &'static str, message: &MessageView<'_>) -> WireError {
    WireError::Malformed {
        kind: stream,
        reason: format!("unexpected {} frame", message.kind().name()),
    }
}

/// Counts a refused frame and logs it at debug level (the count is what reports it).
fn refuse(error: WireError, metrics: &TransportMetrics) {
    tracing::debug!("refused frame: {error}");
    metrics.refused(&error);
}

/// Refuses frames over the configured maximum before they are sent.
pub fn check_size(
    kind: wire::Kind,
    size: usize,
    config: &TransportConfig,
) -> Result<(), TransportError> {
    let (max, key) = match kind {
        wire::Kind::Weights => (config.max_weights_bytes, "max_weights_bytes"),
        _ => (config.max_trajectory_bytes, "max_trajectory_bytes"),
    };
    if size > max {
        return Err(TransportError::TooLarge { kind: kind.name(), size, max, key });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{Message, synthetic};

    #[test]
    fn a_frame_claiming_another_sender_is_refused_and_not_counted_as_received() {
        let metrics = TransportMetrics::unregistered();
        let chunk = Message::Trajectory(&synthetic::trajectory(0, 1, 4, 1)).encode().unwrap();
        let mut handed = 0;
        assert!(!deliver_incoming_from(&chunk, 3, &metrics, &mut |_| handed += 1));
        assert_eq!((handed, metrics.received_messages(wire::Kind::Trajectory)), (0, 0));
        assert_eq!(metrics.refused_by_learner_total("identity"), 1);
        assert!(deliver_incoming_from(&chunk, 0, &metrics, &mut |_| handed += 1));
        assert_eq!((handed, metrics.received_messages(wire::Kind::Trajectory)), (1, 1));
        assert!(deliver_incoming(&chunk, &metrics, &mut |_| handed += 1));
        assert_eq!((handed, metrics.received_messages(wire::Kind::Trajectory)), (2, 2));
    }
}
