//! The wire format: how every pickfleet message is laid out in bytes.
//!
//! A frame is a fixed [`HEADER_LEN`]-byte header (magic, format version, kind, payload length,
//! CRC-32C) followed by the payload. Small fields are postcard-encoded; images and weights travel
//! as raw little-endian bytes behind them, with no per-element encoding. [`decode`] never panics:
//! every refusal is a [`WireError`], and the checksum is verified before the payload is parsed.
//! Decoding borrows bulk data from the frame ([`MessageView`]); `to_owned` copies it out.

mod codec;
mod control;
mod error;
mod header;
pub mod synthetic;
mod trajectory;
mod weights;

#[cfg(test)]
mod tests;

pub use control::{Command, Control, Heartbeat, Hello, Mismatch, PeerSpec, Role};
pub use error::WireError;
pub use header::{FORMAT_VERSION, HEADER_LEN, Header, Kind, MAGIC, parse_header};
pub use trajectory::{ImageDims, StepRecord, TrajectoryChunk, TrajectoryView, label_weight};
pub use weights::{DType, TensorEntry, WeightsBuffer, WeightsBuilder, WeightsView};

use codec::Writer;
use serde::{Serialize, de::DeserializeOwned};

/// A message to encode.
#[derive(Debug, Clone, Copy)]
pub enum Message<'a> {
    Trajectory(&'a TrajectoryChunk),
    Weights(&'a WeightsBuffer),
    Hello(&'a Hello),
    Heartbeat(&'a Heartbeat),
    Control(&'a Control),
}

/// A decoded message; bulk data borrowed from the frame.
#[derive(Debug, Clone)]
pub enum MessageView<'a> {
    Trajectory(TrajectoryView<'a>),
    Weights(WeightsView<'a>),
    Hello(Hello),
    Heartbeat(Heartbeat),
    Control(Control),
}

impl MessageView<'_> {
    pub fn kind(&self) -> Kind {
        match self {
            MessageView::Trajectory(_) => Kind::Trajectory,
            MessageView::Weights(_) => Kind::Weights,
            MessageView::Hello(_) => Kind::Hello,
            MessageView::Heartbeat(_) => Kind::Heartbeat,
            MessageView::Control(_) => Kind::Control,
        }
    }
}

impl Message<'_> {
    pub fn kind(&self) -> Kind {
        match self {
            Message::Trajectory(_) => Kind::Trajectory,
            Message::Weights(_) => Kind::Weights,
            Message::Hello(_) => Kind::Hello,
            Message::Heartbeat(_) => Kind::Heartbeat,
            Message::Control(_) => Kind::Control,
        }
    }

    /// Length of the whole frame in bytes.
    pub fn encoded_len(&self) -> Result<usize, WireError> {
        let payload = match self {
            Message::Trajectory(c) => c.payload_len()?,
            Message::Weights(w) => w.payload_len()?,
            Message::Hello(m) => small_bytes(self.kind(), *m)?.len(),
            Message::Heartbeat(m) => small_bytes(self.kind(), *m)?.len(),
            Message::Control(m) => small_bytes(self.kind(), *m)?.len(),
        };
        Ok(HEADER_LEN + payload)
    }

    /// Writes the frame into `out`, which must be exactly [`Self::encoded_len`] bytes (so it can
    /// be a transport's own buffer, e.g. shared memory: the bulk data is written once).
    pub fn encode_into(&self, out: &mut [u8]) -> Result<(), WireError> {
        let expected = self.encoded_len()?;
        if out.len() != expected {
            return Err(WireError::unencodable(
                self.kind().name(),
                format!("output buffer has {} bytes, the frame needs {expected}", out.len()),
            ));
        }
        let (head, payload) = out.split_at_mut(HEADER_LEN);
        let prefix_crc = header::write_header(head, self.kind(), payload.len());
        let mut w = Writer::new(payload);
        let crc = match self {
            Message::Trajectory(c) => {
                c.write_payload(&mut w)?;
                crc32c::crc32c_append(prefix_crc, payload)
            }
            Message::Weights(wb) => wb.write_payload(&mut w, prefix_crc)?,
            Message::Hello(m) => put_small(&mut w, prefix_crc, small_bytes(self.kind(), *m)?),
            Message::Heartbeat(m) => put_small(&mut w, prefix_crc, small_bytes(self.kind(), *m)?),
            Message::Control(m) => put_small(&mut w, prefix_crc, small_bytes(self.kind(), *m)?),
        };
        header::set_crc(head, crc);
        Ok(())
    }

    /// The frame as a new vector.
    pub fn encode(&self) -> Result<Vec<u8>, WireError> {
        let mut out = vec![0; self.encoded_len()?];
        self.encode_into(&mut out)?;
        Ok(out)
    }
}

fn small_bytes<T: Serialize>(kind: Kind, value: &T) -> Result<Vec<u8>, WireError> {
    postcard::to_stdvec(value).map_err(|e| WireError::unencodable(kind.name(), e.to_string()))
}

/// Writes a small payload; returns the frame checksum (`prefix_crc` continued over it).
fn put_small(w: &mut Writer<'_>, prefix_crc: u32, bytes: Vec<u8>) -> u32 {
    w.put(&bytes);
    crc32c::crc32c_append(prefix_crc, &bytes)
}

fn parse_small<T: DeserializeOwned>(kind: Kind, payload: &[u8]) -> Result<T, WireError> {
    let (value, rest) = postcard::take_from_bytes(payload)
        .map_err(|e| WireError::malformed(kind.name(), e.to_string()))?;
    if !rest.is_empty() {
        return Err(WireError::malformed(kind.name(), format!("{} trailing bytes", rest.len())));
    }
    Ok(value)
}

/// The frame checksum, CRC-32C (Castagnoli), of `bytes` — the SSE4.2 / ARMv8 CRC instructions
/// where the CPU has them (the `crc32c` crate picks them at run time).
pub fn checksum(bytes: &[u8]) -> u32 {
    crc32c::crc32c(bytes)
}

/// For a Hello frame of another format version, which [`decode`] refuses: the version it
/// speaks and the sender's role and id, read from what every version shares (the header layout,
/// the checksum, and a Hello payload that starts with role and id). `None` for anything else: a
/// frame of this version, another kind, a bad length or checksum. Never panics.
pub fn hello_sender(frame: &[u8]) -> Option<(u16, Role, u32)> {
    if frame.len() < HEADER_LEN || frame[0..4] != MAGIC || frame[6] != Kind::Hello as u8 {
        return None;
    }
    let version = u16::from_le_bytes([frame[4], frame[5]]);
    let payload_len = u64::from_le_bytes(frame[8..16].try_into().ok()?);
    let crc = u32::from_le_bytes(frame[16..20].try_into().ok()?);
    if version == FORMAT_VERSION
        || payload_len != (frame.len() - HEADER_LEN) as u64
        || header::frame_crc(frame) != crc
    {
        return None;
    }
    let ((role, id), _rest): ((Role, u32), _) =
        postcard::take_from_bytes(&frame[HEADER_LEN..]).ok()?;
    Some((version, role, id))
}

/// Decodes one frame: header checks, checksum, then the payload. Never panics.
pub fn decode(frame: &[u8]) -> Result<MessageView<'_>, WireError> {
    let header = parse_header(frame)?;
    if header.kind == Kind::Weights {
        return WeightsView::decode(frame, &header).map(MessageView::Weights);
    }
    let payload = &frame[HEADER_LEN..];
    header::verify_crc(&header, header::frame_crc(frame))?;
    Ok(match header.kind {
        Kind::Trajectory => MessageView::Trajectory(TrajectoryView::decode(frame)?),
        Kind::Hello => MessageView::Hello(parse_small(header.kind, payload)?),
        Kind::Heartbeat => MessageView::Heartbeat(parse_small(header.kind, payload)?),
        Kind::Control => MessageView::Control(parse_small(header.kind, payload)?),
        Kind::Weights => unreachable!("handled above"),
    })
}
