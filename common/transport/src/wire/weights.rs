//! Weights messages: the trainable tensors as one flat little-endian buffer, a manifest of
//! (name, shape, dtype, offset), a version and a content hash (CRC-32C of the flat bytes).
//!
//! Payload: a postcard meta block (version, hash, manifest, data length), then the flat bytes.
//! The wire module knows nothing of tch: the learner builds a [`WeightsBuffer`] from `&[f32]`
//! slices and the actor copies each tensor out of a [`WeightsView`] (in place, no extra copy).

use super::codec::{
    Reader, Writer, align_up, checked_product, f32s_from_le, meta_block_len, meta_bytes,
};
use super::header::{Header, frame_crc, prefix_crc, verify_crc};
use super::{HEADER_LEN, WireError};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;

const KIND: &str = "weights";

/// Element type of a tensor in the flat buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DType {
    F32,
    F64,
    F16,
    BF16,
    I64,
    I32,
    U8,
}

impl DType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::F64 | DType::I64 => 8,
            DType::F32 | DType::I32 => 4,
            DType::F16 | DType::BF16 => 2,
            DType::U8 => 1,
        }
    }
}

/// One tensor of the flat buffer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorEntry {
    pub name: String,
    pub shape: Vec<u64>,
    pub dtype: DType,
    /// Byte offset in the flat buffer (a multiple of 8).
    pub offset: u64,
}

impl TensorEntry {
    /// Number of elements.
    pub fn numel(&self) -> Result<usize, WireError> {
        checked_product(KIND, &self.shape)
    }

    /// Length in bytes.
    pub fn byte_len(&self) -> Result<usize, WireError> {
        checked_product(KIND, &[self.numel()? as u64, self.dtype.size() as u64])
    }
}

#[derive(Serialize, Deserialize)]
struct Meta {
    version: u64,
    hash: u32,
    manifest: Vec<TensorEntry>,
    data_len: u64,
}

/// Builds a [`WeightsBuffer`] tensor by tensor.
#[derive(Debug, Default)]
pub struct WeightsBuilder {
    manifest: Vec<TensorEntry>,
    data: Vec<u8>,
}

impl WeightsBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends an f32 tensor; refuses a duplicate name or a shape that does not match the values.
    pub fn push_f32(&mut self, name: &str, shape: &[u64], values: &[f32]) -> Result<(), WireError> {
        let entry = self.entry(name, shape, DType::F32)?;
        if entry.numel()? != values.len() {
            return Err(WireError::unencodable(
                KIND,
                format!(
                    "tensor `{name}`: shape {shape:?} needs {} values, got {}",
                    entry.numel()?,
                    values.len()
                ),
            ));
        }
        self.data.reserve(values.len() * 4);
        for v in values {
            self.data.extend_from_slice(&v.to_le_bytes());
        }
        self.manifest.push(entry);
        Ok(())
    }

    /// Appends a tensor given as raw little-endian bytes of `dtype`.
    pub fn push_raw(
        &mut self,
        name: &str,
        shape: &[u64],
        dtype: DType,
        le_bytes: &[u8],
    ) -> Result<(), WireError> {
        let entry = self.entry(name, shape, dtype)?;
        if entry.byte_len()? != le_bytes.len() {
            return Err(WireError::unencodable(
                KIND,
                format!(
                    "tensor `{name}`: shape {shape:?} needs {} bytes, got {}",
                    entry.byte_len()?,
                    le_bytes.len()
                ),
            ));
        }
        self.data.extend_from_slice(le_bytes);
        self.manifest.push(entry);
        Ok(())
    }

    fn entry(&mut self, name: &str, shape: &[u64], dtype: DType) -> Result<TensorEntry, WireError> {
        if self.manifest.iter().any(|e| e.name == name) {
            return Err(WireError::unencodable(KIND, format!("duplicate tensor name `{name}`")));
        }
        self.data.resize(align_up(self.data.len(), 8), 0);
        Ok(TensorEntry {
            name: name.to_string(),
            shape: shape.to_vec(),
            dtype,
            offset: self.data.len() as u64,
        })
    }

    /// The finished buffer (hash computed here, once).
    pub fn finish(self, version: u64) -> WeightsBuffer {
        let hash = crc32c::crc32c(&self.data);
        WeightsBuffer { version, hash, manifest: self.manifest, data: self.data }
    }
}

/// Trainable weights, flat, with their manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsBuffer {
    version: u64,
    hash: u32,
    manifest: Vec<TensorEntry>,
    data: Vec<u8>,
}

impl WeightsBuffer {
    pub fn version(&self) -> u64 {
        self.version
    }
    /// CRC-32C of the flat bytes.
    pub fn hash(&self) -> u32 {
        self.hash
    }
    pub fn manifest(&self) -> &[TensorEntry] {
        &self.manifest
    }
    pub fn data(&self) -> &[u8] {
        &self.data
    }
    /// The same weights under another version number (the bytes and hash are unchanged).
    pub fn set_version(&mut self, version: u64) {
        self.version = version;
    }

    fn meta(&self) -> Result<Vec<u8>, WireError> {
        meta_bytes(
            KIND,
            &Meta {
                version: self.version,
                hash: self.hash,
                manifest: self.manifest.clone(),
                data_len: self.data.len() as u64,
            },
        )
    }

    pub(crate) fn payload_len(&self) -> Result<usize, WireError> {
        Ok(meta_block_len(self.meta()?.len()) + self.data.len())
    }

    /// Writes the payload and returns the frame checksum: `prefix_crc` (the header's) continued
    /// over the meta block, then combined with the stored hash, so the flat bytes are not read
    /// again.
    pub(crate) fn write_payload(
        &self,
        w: &mut Writer<'_>,
        prefix_crc: u32,
    ) -> Result<u32, WireError> {
        let meta = self.meta()?;
        let start = w.position();
        w.put_meta(&meta);
        let prefix_len = w.position() - start;
        let mut prefix = Vec::with_capacity(prefix_len);
        prefix.extend_from_slice(&(meta.len() as u32).to_le_bytes());
        prefix.extend_from_slice(&meta);
        prefix.resize(prefix_len, 0);
        w.put(&self.data);
        let meta_crc = crc32c::crc32c_append(prefix_crc, &prefix);
        Ok(crc32c::crc32c_combine(meta_crc, self.hash, self.data.len()))
    }
}

/// Decoded weights borrowing the flat bytes from the frame.
#[derive(Debug, Clone)]
pub struct WeightsView<'a> {
    pub version: u64,
    /// CRC-32C of the flat bytes (checked on decode).
    pub hash: u32,
    pub manifest: Vec<TensorEntry>,
    /// The flat little-endian bytes, in place.
    pub data: &'a [u8],
}

impl<'a> WeightsView<'a> {
    /// Checks the frame checksum in one pass over the bytes, then parses the manifest.
    pub(crate) fn decode(frame: &'a [u8], header: &Header) -> Result<Self, WireError> {
        let payload = &frame[HEADER_LEN..];
        let meta_len = payload
            .get(..4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
            .ok_or_else(|| WireError::malformed(KIND, "payload shorter than its meta length"))?;
        let prefix_len = meta_block_len(meta_len);
        if prefix_len > payload.len() {
            // Still a checksum question first: a corrupted length is the likelier cause.
            verify_crc(header, frame_crc(frame))?;
            return Err(WireError::malformed(KIND, "meta block longer than the payload"));
        }
        let (prefix, data) = payload.split_at(prefix_len);
        // One pass over the flat bytes gives both the content hash and the frame checksum.
        let data_crc = crc32c::crc32c(data);
        let meta_crc = crc32c::crc32c_append(prefix_crc(frame), prefix);
        verify_crc(header, crc32c::crc32c_combine(meta_crc, data_crc, data.len()))?;

        let mut r = Reader::new(frame, KIND);
        let meta: Meta = r.meta()?;
        if meta.data_len != data.len() as u64 {
            return Err(WireError::malformed(
                KIND,
                format!("meta says {} data bytes, {} present", meta.data_len, data.len()),
            ));
        }
        if meta.hash != data_crc {
            return Err(WireError::malformed(
                KIND,
                format!(
                    "content hash {:#010x} does not match the bytes ({data_crc:#010x})",
                    meta.hash
                ),
            ));
        }
        let mut names = HashSet::with_capacity(meta.manifest.len());
        for e in &meta.manifest {
            let end = (e.offset as usize).checked_add(e.byte_len()?);
            if e.offset % 8 != 0 || end.is_none_or(|end| end > data.len()) {
                return Err(WireError::malformed(
                    KIND,
                    format!("tensor `{}` lies outside the buffer", e.name),
                ));
            }
            if !names.insert(e.name.as_str()) {
                return Err(WireError::malformed(KIND, format!("duplicate tensor `{}`", e.name)));
            }
        }
        Ok(Self { version: meta.version, hash: meta.hash, manifest: meta.manifest, data })
    }

    /// The manifest entry named `name`.
    pub fn entry(&self, name: &str) -> Option<&TensorEntry> {
        self.manifest.iter().find(|e| e.name == name)
    }

    /// The raw bytes of `entry` (an entry of this view's manifest, checked on decode).
    pub fn bytes_of(&self, entry: &TensorEntry) -> &'a [u8] {
        let start = entry.offset as usize;
        let len = entry.byte_len().expect("checked on decode");
        &self.data[start..start + len]
    }

    /// Copies f32 tensor `name` into `out`; refuses a missing name, a non-f32 dtype or a wrong
    /// length.
    pub fn f32_into(&self, name: &str, out: &mut [f32]) -> Result<(), WireError> {
        let entry = self
            .entry(name)
            .ok_or_else(|| WireError::malformed(KIND, format!("no tensor `{name}`")))?;
        if entry.dtype != DType::F32 || entry.numel()? != out.len() {
            return Err(WireError::malformed(
                KIND,
                format!(
                    "tensor `{name}` is {:?} {:?}, not {} f32 values",
                    entry.dtype,
                    entry.shape,
                    out.len()
                ),
            ));
        }
        f32s_from_le(self.bytes_of(entry), out);
        Ok(())
    }

    /// An owned buffer (copies the bytes).
    pub fn to_owned(&self) -> WeightsBuffer {
        WeightsBuffer {
            version: self.version,
            hash: self.hash,
            manifest: self.manifest.clone(),
            data: self.data.to_vec(),
        }
    }
}
