//! [`CheckpointStore`]: atomic save, keep-N pruning, and loading the newest whole checkpoint.

use super::files::{
    Manifest, NamedTensor, decode_safetensors, encode_safetensors, sha256_hex, sync_dir,
    write_synced,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const WEIGHTS: &str = "weights.safetensors";
const OPTIMIZER: &str = "optimizer.safetensors";
const STATE: &str = "state.json";
const CONFIG: &str = "config.toml";
const MANIFEST: &str = "MANIFEST.json";
const PREFIX: &str = "ckpt-";
/// The manifest entry naming the checkpoint format.
const FORMAT_KEY: &str = "format";
/// The format this code writes and reads. Checkpoints written before formats were numbered
/// have no entry and the same layout; any other value is refused.
pub const FORMAT: &str = "pickfleet-checkpoint/1";

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file-system operation failed.
    #[error("checkpoint I/O on {path}")]
    Io { path: PathBuf, source: std::io::Error },
    /// A checkpoint directory exists but is not whole (missing file, hash mismatch, bad format).
    #[error("damaged checkpoint {path}: {message}")]
    Damaged { path: PathBuf, message: String },
    /// A whole checkpoint of a format this build does not read.
    #[error("checkpoint {path} has format `{found}`; this build reads `{FORMAT}`")]
    UnsupportedFormat { path: PathBuf, found: String },
    /// A tensor could not be encoded (shape and length disagree).
    #[error("tensor `{name}` cannot be stored: {message}")]
    BadTensor { name: String, message: String },
}

/// Counters and identity of a checkpoint: everything but the tensors.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    /// Policy version (weights version) the checkpoint holds.
    pub version: u64,
    /// Learner updates done so far.
    pub updates: u64,
    /// Environment steps consumed so far.
    pub env_steps: u64,
    /// Any other named counters (samples dropped, episodes, …).
    pub counters: BTreeMap<String, u64>,
    /// The learner's RNG state, as opaque words.
    pub rng: Vec<u64>,
    /// SHA-256 of the frozen CODs weights file the policy was trained with; empty without a
    /// CODs stream, and in checkpoints written before this field existed, which carry it as a
    /// `# cods_sha256 = …` comment atop `config.toml` instead (still read, see
    /// [`super::load_policy`]).
    #[serde(default)]
    pub cods_sha256: String,
}

/// Everything one checkpoint holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Checkpoint {
    /// Trainable weights (the frozen CODs stream is not repeated here).
    pub weights: Vec<NamedTensor>,
    /// Optimizer state (e.g. Adam's moments; the step count as a 1-element tensor).
    pub optimizer: Vec<NamedTensor>,
    /// Counters, version, RNG.
    pub state: CheckpointState,
    /// The configuration the run used, as TOML.
    pub config_toml: String,
}

/// The newest whole checkpoint, and the newer ones that were damaged and skipped.
#[derive(Debug)]
pub struct Loaded {
    /// Its directory.
    pub path: PathBuf,
    /// Its contents.
    pub checkpoint: Checkpoint,
    /// Newer directories that failed verification, newest first, with why.
    pub skipped: Vec<CheckpointError>,
}

/// A folder of checkpoints, the newest `keep` retained.
#[derive(Debug, Clone)]
pub struct CheckpointStore {
    dir: PathBuf,
    keep: usize,
}

impl CheckpointStore {
    /// A store in `dir` (created on first save) that keeps the newest `keep` (at least 1).
    pub fn new(dir: impl Into<PathBuf>, keep: usize) -> Self {
        Self { dir: dir.into(), keep: keep.max(1) }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Checkpoint directories, oldest first (by version in the name).
    pub fn list(&self) -> Result<Vec<PathBuf>, CheckpointError> {
        let entries = match std::fs::read_dir(&self.dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(source) => return Err(CheckpointError::Io { path: self.dir.clone(), source }),
        };
        let mut found: Vec<PathBuf> = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| {
                p.is_dir()
                    && p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                        n.starts_with(PREFIX) && n[PREFIX.len()..].parse::<u64>().is_ok()
                    })
            })
            .collect();
        found.sort();
        Ok(found)
    }

    /// Writes `checkpoint` atomically as `ckpt-<version>`, replacing one of the same version, and
    /// prunes to the newest `keep`. Returns its directory.
    pub fn save(&self, checkpoint: &Checkpoint) -> Result<PathBuf, CheckpointError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| CheckpointError::Io { path, source }
        };
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        let name = format!("{PREFIX}{:020}", checkpoint.state.version);
        let final_dir = self.dir.join(&name);
        let tmp_dir = self.dir.join(format!(".tmp-{name}-{}", std::process::id()));
        if tmp_dir.exists() {
            std::fs::remove_dir_all(&tmp_dir).map_err(io(&tmp_dir))?;
        }
        std::fs::create_dir(&tmp_dir).map_err(io(&tmp_dir))?;

        let state_json = serde_json::to_vec_pretty(&checkpoint.state)
            .expect("checkpoint state serializes to JSON");
        let files: [(&str, Vec<u8>); 4] = [
            (WEIGHTS, encode_safetensors(&checkpoint.weights)?),
            (OPTIMIZER, encode_safetensors(&checkpoint.optimizer)?),
            (STATE, state_json),
            (CONFIG, checkpoint.config_toml.as_bytes().to_vec()),
        ];
        let mut manifest = Manifest::new();
        for (file, bytes) in &files {
            write_synced(&tmp_dir.join(file), bytes)?;
            manifest.insert((*file).to_string(), sha256_hex(bytes));
        }
        manifest.insert(FORMAT_KEY.to_string(), FORMAT.to_string());
        let manifest_json = serde_json::to_vec_pretty(&manifest).expect("manifest serializes");
        write_synced(&tmp_dir.join(MANIFEST), &manifest_json)?;
        sync_dir(&tmp_dir)?;

        if final_dir.exists() {
            let old = self.dir.join(format!(".old-{name}-{}", std::process::id()));
            std::fs::rename(&final_dir, &old).map_err(io(&final_dir))?;
            std::fs::rename(&tmp_dir, &final_dir).map_err(io(&final_dir))?;
            std::fs::remove_dir_all(&old).map_err(io(&old))?;
        } else {
            std::fs::rename(&tmp_dir, &final_dir).map_err(io(&final_dir))?;
        }
        sync_dir(&self.dir)?;
        self.prune()?;
        Ok(final_dir)
    }

    /// Reads and verifies the checkpoint in `path`.
    pub fn load(&self, path: &Path) -> Result<Checkpoint, CheckpointError> {
        let damaged =
            |message: String| CheckpointError::Damaged { path: path.to_path_buf(), message };
        let read = |file: &str| {
            std::fs::read(path.join(file)).map_err(|e| damaged(format!("cannot read {file}: {e}")))
        };
        let manifest: Manifest = serde_json::from_slice(&read(MANIFEST)?)
            .map_err(|e| damaged(format!("{MANIFEST} is not valid: {e}")))?;
        if let Some(found) = manifest.get(FORMAT_KEY).filter(|f| f.as_str() != FORMAT) {
            return Err(CheckpointError::UnsupportedFormat {
                path: path.to_path_buf(),
                found: found.clone(),
            });
        }
        let mut verified = BTreeMap::new();
        for file in [WEIGHTS, OPTIMIZER, STATE, CONFIG] {
            let bytes = read(file)?;
            let expected = manifest
                .get(file)
                .ok_or_else(|| damaged(format!("{MANIFEST} does not list {file}")))?;
            if &sha256_hex(&bytes) != expected {
                return Err(damaged(format!("{file} does not match its SHA-256 in {MANIFEST}")));
            }
            verified.insert(file, bytes);
        }
        let state: CheckpointState = serde_json::from_slice(&verified[STATE])
            .map_err(|e| damaged(format!("{STATE} is not valid: {e}")))?;
        let config_toml = String::from_utf8(verified.remove(CONFIG).unwrap_or_default())
            .map_err(|_| damaged(format!("{CONFIG} is not UTF-8")))?;
        Ok(Checkpoint {
            weights: decode_safetensors(&verified[WEIGHTS], &path.join(WEIGHTS))?,
            optimizer: decode_safetensors(&verified[OPTIMIZER], &path.join(OPTIMIZER))?,
            state,
            config_toml,
        })
    }

    /// The newest checkpoint that verifies, skipping (and reporting) damaged newer ones;
    /// `None` when the store holds no whole checkpoint.
    pub fn load_latest(&self) -> Result<Option<Loaded>, CheckpointError> {
        let mut skipped = Vec::new();
        for path in self.list()?.into_iter().rev() {
            match self.load(&path) {
                Ok(checkpoint) => return Ok(Some(Loaded { path, checkpoint, skipped })),
                Err(e @ CheckpointError::Damaged { .. }) => skipped.push(e),
                Err(e) => return Err(e),
            }
        }
        Ok(None)
    }

    fn prune(&self) -> Result<(), CheckpointError> {
        let all = self.list()?;
        let excess = all.len().saturating_sub(self.keep);
        for old in &all[..excess] {
            std::fs::remove_dir_all(old)
                .map_err(|source| CheckpointError::Io { path: old.clone(), source })?;
        }
        Ok(())
    }
}
