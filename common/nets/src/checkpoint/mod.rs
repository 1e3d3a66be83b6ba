//! The checkpoint store: one directory per checkpoint under `checkpoint.dir`, holding
//! the trainable weights and the optimizer state as safetensors (loadable in PyTorch), the
//! counters, policy version and RNG state as JSON, and the config as TOML. A `MANIFEST.json`
//! with the SHA-256 of every file is written last.
//!
//! Saving is atomic: everything is written under a temporary name, synced, then renamed, so a
//! crash leaves either the previous set of checkpoints or the new one, never half of one. Only
//! the newest `keep` are retained. Loading the latest verifies the manifest and falls back to
//! the previous checkpoint when one is damaged, reporting what it skipped.
//!
//! The store is tch-free: tensors travel as [`NamedTensor`] (name, shape, f32 values); the
//! learner converts to and from its `tch::Tensor`s.

mod files;
mod policy;
mod store;

pub use files::NamedTensor;
pub use policy::{LoadError, LoadedPolicy, load_policy};
pub use store::{Checkpoint, CheckpointError, CheckpointState, CheckpointStore, FORMAT, Loaded};

#[cfg(test)]
mod tests;
