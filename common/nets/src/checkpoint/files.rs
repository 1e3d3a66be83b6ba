//! The files inside one checkpoint directory: safetensors for tensors, JSON for the state, and
//! the SHA-256 manifest that says the directory is whole.

use super::CheckpointError;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

/// One f32 tensor by name, in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    /// Stable parameter name, e.g. `depth.layer1.0.conv1.weight`.
    pub name: String,
    /// Dimensions; their product is `data.len()`.
    pub shape: Vec<usize>,
    /// Values.
    pub data: Vec<f32>,
}

/// Encodes tensors as a safetensors file body (little-endian f32).
pub(crate) fn encode_safetensors(tensors: &[NamedTensor]) -> Result<Vec<u8>, CheckpointError> {
    let bytes: Vec<Vec<u8>> =
        tensors.iter().map(|t| t.data.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    let mut views = Vec::with_capacity(tensors.len());
    for (tensor, raw) in tensors.iter().zip(&bytes) {
        let view = TensorView::new(Dtype::F32, tensor.shape.clone(), raw).map_err(|e| {
            CheckpointError::BadTensor { name: tensor.name.clone(), message: e.to_string() }
        })?;
        views.push((tensor.name.clone(), view));
    }
    safetensors::serialize(views, None)
        .map_err(|e| CheckpointError::BadTensor { name: "<file>".into(), message: e.to_string() })
}

/// Decodes a safetensors file body written by [`encode_safetensors`] (f32 only), in name order.
pub(crate) fn decode_safetensors(
    bytes: &[u8],
    file: &Path,
) -> Result<Vec<NamedTensor>, CheckpointError> {
    let damaged = |message: String| CheckpointError::Damaged { path: file.to_path_buf(), message };
    let parsed = SafeTensors::deserialize(bytes).map_err(|e| damaged(e.to_string()))?;
    let mut out = Vec::new();
    for (name, view) in parsed.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(damaged(format!("tensor `{name}` is {:?}, expected F32", view.dtype())));
        }
        let data = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        out.push(NamedTensor { name, shape: view.shape().to_vec(), data });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// Hex SHA-256 of `bytes`.
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes `bytes` to `path` and syncs it to disk.
pub(crate) fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io { path: path.to_path_buf(), source };
    let mut file = std::fs::File::create(path).map_err(io)?;
    file.write_all(bytes).map_err(io)?;
    file.sync_all().map_err(io)
}

/// Syncs a directory, so a rename inside it is durable.
pub(crate) fn sync_dir(path: &Path) -> Result<(), CheckpointError> {
    std::fs::File::open(path)
        .and_then(|dir| dir.sync_all())
        .map_err(|source| CheckpointError::Io { path: path.to_path_buf(), source })
}

/// File name → SHA-256, written last as `MANIFEST.json`.
pub(crate) type Manifest = BTreeMap<String, String>;
