//! Why a frame was refused: every way a byte string can fail to be a message is one variant of
//! [`WireError`], so callers can count refusals by reason (see [`WireError::reason`]).

/// A refused frame (decoding) or an unencodable message (encoding).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// The frame is shorter than its header, or than the payload length the header declares.
    #[error("truncated frame: {needed} bytes needed, {got} present")]
    Truncated { needed: u64, got: u64 },
    /// The first four bytes are not the pickfleet magic.
    #[error("bad magic {found:02x?} (expected {expected:02x?})")]
    BadMagic { found: [u8; 4], expected: [u8; 4] },
    /// A format version this build does not speak.
    #[error("unsupported wire format version {found} (this build speaks {supported})")]
    UnsupportedVersion { found: u16, supported: u16 },
    /// A message kind this build does not know.
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    /// The frame is longer than header + declared payload, or a reserved header field is not 0.
    #[error("bad length: {0}")]
    BadLength(String),
    /// The CRC-32C over header and payload does not match.
    #[error("checksum mismatch: header says {expected:#010x}, bytes give {actual:#010x}")]
    Checksum { expected: u32, actual: u32 },
    /// The payload checks out but its contents are inconsistent (sizes, fields, encoding).
    #[error("malformed {kind} payload: {reason}")]
    Malformed { kind: &'static str, reason: String },
    /// A message that cannot be encoded (inconsistent sizes, output buffer of the wrong size).
    #[error("cannot encode {kind}: {reason}")]
    Unencodable { kind: &'static str, reason: String },
}

impl WireError {
    /// A short stable label for metrics (`reason="checksum"` …).
    pub fn reason(&self) -> &'static str {
        match self {
            WireError::Truncated { .. } => "truncated",
            WireError::BadMagic { .. } => "magic",
            WireError::UnsupportedVersion { .. } => "version",
            WireError::UnknownKind(_) => "kind",
            WireError::BadLength(_) => "length",
            WireError::Checksum { .. } => "checksum",
            WireError::Malformed { .. } => "malformed",
            WireError::Unencodable { .. } => "unencodable",
        }
    }

    pub(crate) fn malformed(kind: &'static str, reason: impl Into<String>) -> Self {
        WireError::Malformed { kind, reason: reason.into() }
    }

    pub(crate) fn unencodable(kind: &'static str, reason: impl Into<String>) -> Self {
        WireError::Unencodable { kind, reason: reason.into() }
    }
}
