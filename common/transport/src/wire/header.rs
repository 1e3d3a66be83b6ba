//! The fixed 24-byte frame header and the frame checksum.
//!
//! Layout (little-endian): `magic [4] | version u16 | kind u8 | flags u8 | payload_len u64 |
//! crc32c u32 | reserved u32`. The CRC-32C covers header bytes `0..16` followed by the payload,
//! so a flipped bit in the kind or length is caught as well as one in the payload. It is computed
//! in one pass, the header prefix first and continued over the payload. The header is
//! a multiple of 8 bytes, so payload offsets that are multiples of 8 stay 8-aligned in the frame.

use super::WireError;

/// The first four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"PKFL";
/// The wire format version this build writes and accepts.
pub const FORMAT_VERSION: u16 = 5;
/// Size of the fixed header in bytes.
pub const HEADER_LEN: usize = 24;
/// Bytes of the header the checksum covers (everything before the CRC field).
const CHECKED_PREFIX: usize = 16;

/// What a frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Kind {
    /// A chunk of consecutive environment steps from one actor.
    Trajectory = 1,
    /// A flat weights buffer with its manifest.
    Weights = 2,
    /// An endpoint introducing itself.
    Hello = 3,
    /// An endpoint saying it is still alive.
    Heartbeat = 4,
    /// A learner-to-actor command.
    Control = 5,
}

impl Kind {
    /// The kind with wire code `code`.
    pub fn from_code(code: u8) -> Result<Self, WireError> {
        Ok(match code {
            1 => Kind::Trajectory,
            2 => Kind::Weights,
            3 => Kind::Hello,
            4 => Kind::Heartbeat,
            5 => Kind::Control,
            other => return Err(WireError::UnknownKind(other)),
        })
    }

    /// A short stable name (metric label, error text).
    pub fn name(self) -> &'static str {
        match self {
            Kind::Trajectory => "trajectory",
            Kind::Weights => "weights",
            Kind::Hello => "hello",
            Kind::Heartbeat => "heartbeat",
            Kind::Control => "control",
        }
    }
}

/// A parsed, checked header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub kind: Kind,
    pub payload_len: u64,
    pub crc32c: u32,
}

/// Writes the header of a `payload_len`-byte payload into `out[..24]` with the checksum field
/// zero, and returns the CRC-32C of the checked prefix: the caller continues it over the payload
/// (`crc32c_append`) and stores the result with [`set_crc`].
pub(crate) fn write_header(out: &mut [u8], kind: Kind, payload_len: usize) -> u32 {
    out[0..4].copy_from_slice(&MAGIC);
    out[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    out[6] = kind as u8;
    out[7] = 0;
    out[8..16].copy_from_slice(&(payload_len as u64).to_le_bytes());
    out[16..24].fill(0);
    crc32c::crc32c(&out[..CHECKED_PREFIX])
}

/// Stores the frame checksum in the header at the start of `frame`.
pub(crate) fn set_crc(frame: &mut [u8], crc: u32) {
    frame[16..20].copy_from_slice(&crc.to_le_bytes());
}

/// Parses and checks the header of `frame` (magic, version, kind, reserved fields, length)
/// without looking at the payload. The frame must be exactly header + payload.
pub fn parse_header(frame: &[u8]) -> Result<Header, WireError> {
    if frame.len() < HEADER_LEN {
        return Err(WireError::Truncated { needed: HEADER_LEN as u64, got: frame.len() as u64 });
    }
    let magic: [u8; 4] = frame[0..4].try_into().expect("4 bytes");
    if magic != MAGIC {
        return Err(WireError::BadMagic { found: magic, expected: MAGIC });
    }
    let version = u16::from_le_bytes(frame[4..6].try_into().expect("2 bytes"));
    if version != FORMAT_VERSION {
        return Err(WireError::UnsupportedVersion { found: version, supported: FORMAT_VERSION });
    }
    let kind = Kind::from_code(frame[6])?;
    if frame[7] != 0 {
        return Err(WireError::BadLength(format!(
            "reserved flags byte is {:#04x}, not 0",
            frame[7]
        )));
    }
    let payload_len = u64::from_le_bytes(frame[8..16].try_into().expect("8 bytes"));
    let crc32c = u32::from_le_bytes(frame[16..20].try_into().expect("4 bytes"));
    let reserved = u32::from_le_bytes(frame[20..24].try_into().expect("4 bytes"));
    if reserved != 0 {
        return Err(WireError::BadLength(format!("reserved header word is {reserved:#x}, not 0")));
    }
    let present = (frame.len() - HEADER_LEN) as u64;
    if present < payload_len {
        return Err(WireError::Truncated {
            needed: payload_len.saturating_add(HEADER_LEN as u64),
            got: frame.len() as u64,
        });
    }
    if present > payload_len {
        return Err(WireError::BadLength(format!(
            "{} bytes follow a header that declares a {payload_len}-byte payload",
            present
        )));
    }
    Ok(Header { kind, payload_len, crc32c })
}

/// The CRC-32C of the header bytes the checksum covers, to be continued over the payload.
pub(crate) fn prefix_crc(frame: &[u8]) -> u32 {
    crc32c::crc32c(&frame[..CHECKED_PREFIX])
}

/// The checksum `frame` (at least a header long) should carry: one pass over the payload.
pub(crate) fn frame_crc(frame: &[u8]) -> u32 {
    crc32c::crc32c_append(prefix_crc(frame), &frame[HEADER_LEN..])
}

/// Checks the checksum the header carries against `actual`, the one computed over the frame.
pub(crate) fn verify_crc(header: &Header, actual: u32) -> Result<(), WireError> {
    if actual != header.crc32c {
        return Err(WireError::Checksum { expected: header.crc32c, actual });
    }
    Ok(())
}
