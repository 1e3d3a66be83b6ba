//! Numbered trajectory streams: what lets a learner count the frames a network lost on the way.
//!
//! A link can lose frames that its sender believes sent: on zenoh, frames put while a link is
//! silently cut are accepted and never arrive, and nothing on either side reports them. So an
//! actor's transport numbers every frame of its trajectory stream (Hellos and chunks) with a
//! [`StreamNumber`]: a stream id drawn once per endpoint (a restarted actor is a new stream) and a
//! sequence number from 0. The learner's [`StreamGaps`] follows each sender's numbers:
//!
//! - the next number, or a later one: delivered; the numbers skipped are counted as lost
//!   (`pickfleet_transport_lost_total`), when the next frame arrives;
//! - a new stream id from a known sender (the actor restarted): its frames before this one are
//!   counted as lost (what the old stream lost after its last arrival cannot be seen);
//! - the first frame of a sender the learner has not heard from: nothing before it is counted (it
//!   was sent before this learner listened, or to another one);
//! - a number already seen on the stream (a duplicate or a frame out of order): refused and
//!   counted (`refused_total{reason="sequence"}`), as is a frame that carries no number.
//!
//! The numbers travel outside the frame (on zenoh, as the sample's attachment) and are checked
//! before the frame is decoded; senders are bounded by `transport.max_actors` before they get here,
//! so the map holds at most that many streams.

use crate::TransportMetrics;
use std::collections::HashMap;
use std::hash::{BuildHasher, Hasher};

/// Bytes of an encoded [`StreamNumber`].
pub const STREAM_NUMBER_LEN: usize = 16;

/// Where a frame stands in its sender's stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamNumber {
    /// Drawn once per sending endpoint.
    pub stream: u64,
    /// The frame's number in the stream, from 0.
    pub seq: u64,
}

impl StreamNumber {
    /// Little-endian `stream | seq`.
    pub fn to_bytes(self) -> [u8; STREAM_NUMBER_LEN] {
        let mut out = [0u8; STREAM_NUMBER_LEN];
        out[..8].copy_from_slice(&self.stream.to_le_bytes());
        out[8..].copy_from_slice(&self.seq.to_le_bytes());
        out
    }

    /// The number in `bytes`, `None` unless they are exactly [`STREAM_NUMBER_LEN`] long.
    pub fn from_bytes(bytes: &[u8]) -> Option<Self> {
        let bytes: &[u8; STREAM_NUMBER_LEN] = bytes.try_into().ok()?;
        let word = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
        Some(Self { stream: word(0), seq: word(8) })
    }
}

/// A sender's numbering: a stream id drawn at creation, then 0, 1, 2, …
#[derive(Debug)]
pub struct StreamNumbering {
    stream: u64,
    next: u64,
}

impl Default for StreamNumbering {
    fn default() -> Self {
        Self::new()
    }
}

impl StreamNumbering {
    /// A new stream: its id from the process's hash randomness, the time and the process id (it
    /// needs to differ from the sender's last stream, not to be secret).
    pub fn new() -> Self {
        let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
        hasher.write_u32(std::process::id());
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH);
        hasher.write_u128(now.map(|d| d.as_nanos()).unwrap_or_default());
        Self { stream: hasher.finish(), next: 0 }
    }

    /// The number of the next frame sent.
    pub fn next_number(&mut self) -> StreamNumber {
        let number = StreamNumber { stream: self.stream, seq: self.next };
        self.next += 1;
        number
    }
}

/// What the learner does with a numbered frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Decode and hand it over.
    Deliver,
    /// Drop it (counted): a number the stream already had, or none.
    Refuse,
}

/// The learner's view of each sender's stream (see the module's docs).
#[derive(Debug, Default)]
pub struct StreamGaps {
    /// Per sender: its stream id and the number expected next.
    streams: HashMap<u32, (u64, u64)>,
}

impl StreamGaps {
    /// Checks the number (`None`: the frame carried none) of a frame from `sender`, counting
    /// lost and refused frames in `metrics`.
    pub fn observe(
        &mut self,
        sender: u32,
        number: Option<StreamNumber>,
        metrics: &TransportMetrics,
    ) -> Verdict {
        let Some(StreamNumber { stream, seq }) = number else {
            tracing::debug!("refused a frame from actor {sender} without a stream number");
            metrics.refused_by_learner("sequence");
            return Verdict::Refuse;
        };
        let lost = match self.streams.get(&sender) {
            None => 0,
            Some(&(known, _)) if known != stream => seq,
            Some(&(_, next)) if seq >= next => seq - next,
            Some(&(_, next)) => {
                tracing::debug!("refused frame {seq} from actor {sender}: {next} was expected");
                metrics.refused_by_learner("sequence");
                return Verdict::Refuse;
            }
        };
        if lost > 0 {
            tracing::debug!("actor {sender}: {lost} frames lost before frame {seq}");
            metrics.lost(lost);
        }
        self.streams.insert(sender, (stream, seq.saturating_add(1)));
        Verdict::Deliver
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(stream: u64, seq: u64) -> Option<StreamNumber> {
        Some(StreamNumber { stream, seq })
    }

    #[test]
    fn numbers_round_trip_and_wrong_lengths_are_none() {
        let n = StreamNumber { stream: 0xdead_beef_0102_0304, seq: 77 };
        assert_eq!(StreamNumber::from_bytes(&n.to_bytes()), Some(n));
        assert_eq!(StreamNumber::from_bytes(&[0; 15]), None);
        assert_eq!(StreamNumber::from_bytes(&[0; 17]), None);
    }

    #[test]
    fn a_numbering_counts_from_zero_and_two_draw_different_streams() {
        let (mut a, mut b) = (StreamNumbering::new(), StreamNumbering::new());
        let (a0, a1, b0) = (a.next_number(), a.next_number(), b.next_number());
        assert_eq!((a0.seq, a1.seq, b0.seq), (0, 1, 0));
        assert_eq!(a0.stream, a1.stream);
        assert_ne!(a0.stream, b0.stream);
    }

    #[test]
    fn gaps_are_counted_as_lost_and_repeats_refused() {
        let metrics = TransportMetrics::unregistered();
        let mut gaps = StreamGaps::default();
        // A sender first heard mid-stream: nothing before it counts.
        assert_eq!(gaps.observe(1, at(9, 5), &metrics), Verdict::Deliver);
        assert_eq!(gaps.observe(1, at(9, 6), &metrics), Verdict::Deliver);
        assert_eq!(metrics.lost_total(), 0);
        // Three skipped.
        assert_eq!(gaps.observe(1, at(9, 10), &metrics), Verdict::Deliver);
        assert_eq!(metrics.lost_total(), 3);
        // A repeat and an older one are refused, and do not move the stream back.
        assert_eq!(gaps.observe(1, at(9, 10), &metrics), Verdict::Refuse);
        assert_eq!(gaps.observe(1, at(9, 2), &metrics), Verdict::Refuse);
        assert_eq!(gaps.observe(1, at(9, 11), &metrics), Verdict::Deliver);
        assert_eq!(metrics.refused_by_learner_total("sequence"), 2);
        // Another sender is its own stream.
        assert_eq!(gaps.observe(2, at(9, 0), &metrics), Verdict::Deliver);
        // A restart: the new stream's frames before this one were lost.
        assert_eq!(gaps.observe(1, at(4, 2), &metrics), Verdict::Deliver);
        assert_eq!(metrics.lost_total(), 5);
        // No number at all.
        assert_eq!(gaps.observe(1, None, &metrics), Verdict::Refuse);
        assert_eq!(metrics.refused_by_learner_total("sequence"), 3);
        assert_eq!(metrics.lost_total(), 5);
    }
}
