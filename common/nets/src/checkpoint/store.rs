//! [`CheckpointStore`]: atomic save, keep-N pruning, loading the newest whole checkpoint, and
//! removing what a crashed save left behind.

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
/// A save in progress writes into `.tmp-ckpt-<version>-<pid>`; replacing a checkpoint of the
/// same version moves the old one to `.old-ckpt-<version>-<pid>` for a moment.
const TMP_PREFIX: &str = ".tmp-";
const OLD_PREFIX: &str = ".old-";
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

impl CheckpointError {
    /// Every value [`Self::kind`] returns.
    pub const KINDS: &'static [&'static str] =
        &["disk_full", "quota", "read_only", "permission", "io", "damaged", "encode"];

    /// What kind of failure this is, as a metric label: `disk_full`, `quota`, `read_only`,
    /// `permission` and `io` (any other I/O error) for the file system, `damaged` (a
    /// checkpoint that does not verify or has another format), `encode` (a tensor).
    pub fn kind(&self) -> &'static str {
        use std::io::ErrorKind;
        match self {
            CheckpointError::Io { source, .. } => match source.kind() {
                ErrorKind::StorageFull => "disk_full",
                ErrorKind::QuotaExceeded => "quota",
                ErrorKind::ReadOnlyFilesystem => "read_only",
                ErrorKind::PermissionDenied => "permission",
                _ => "io",
            },
            CheckpointError::Damaged { .. } | CheckpointError::UnsupportedFormat { .. } => {
                "damaged"
            }
            CheckpointError::BadTensor { .. } => "encode",
        }
    }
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
    /// prunes to the newest `keep`. Returns its directory. A save that fails (a full disk)
    /// removes what it wrote and leaves the checkpoints as they were.
    pub fn save(&self, checkpoint: &Checkpoint) -> Result<PathBuf, CheckpointError> {
        let name = format!("{PREFIX}{:020}", checkpoint.state.version);
        let tmp_dir = self.dir.join(format!("{TMP_PREFIX}{name}-{}", std::process::id()));
        let saved = self.write(checkpoint, &name, &tmp_dir);
        if saved.is_err() && tmp_dir.exists() {
            // Best effort: what stays is removed at the next start (`remove_stale`).
            if let Err(e) = std::fs::remove_dir_all(&tmp_dir) {
                tracing::warn!("cannot remove {}: {e}", tmp_dir.display());
            }
        }
        saved
    }

    fn write(
        &self,
        checkpoint: &Checkpoint,
        name: &str,
        tmp_dir: &Path,
    ) -> Result<PathBuf, CheckpointError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| CheckpointError::Io { path, source }
        };
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        let final_dir = self.dir.join(name);
        if tmp_dir.exists() {
            std::fs::remove_dir_all(tmp_dir).map_err(io(tmp_dir))?;
        }
        std::fs::create_dir(tmp_dir).map_err(io(tmp_dir))?;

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
        sync_dir(tmp_dir)?;

        if final_dir.exists() {
            let old = self.dir.join(format!("{OLD_PREFIX}{name}-{}", std::process::id()));
            std::fs::rename(&final_dir, &old).map_err(io(&final_dir))?;
            if let Err(source) = std::fs::rename(tmp_dir, &final_dir) {
                // Put the previous one back: the version stays whole.
                let _ = std::fs::rename(&old, &final_dir);
                return Err(CheckpointError::Io { path: final_dir, source });
            }
            std::fs::remove_dir_all(&old).map_err(io(&old))?;
        } else {
            std::fs::rename(tmp_dir, &final_dir).map_err(io(&final_dir))?;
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

    /// Removes what saves of processes no longer running left behind: `.tmp-ckpt-…-PID`
    /// folders (a save cut short) and `.old-ckpt-…-PID` ones (a replacement cut short: put back
    /// as `ckpt-…` when that is missing). Returns the folders removed or put back.
    pub fn remove_stale(&self) -> Result<Vec<PathBuf>, CheckpointError> {
        let entries = match std::fs::read_dir(&self.dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(source) => return Err(CheckpointError::Io { path: self.dir.clone(), source }),
        };
        let mut cleaned = Vec::new();
        for path in entries.filter_map(Result::ok).map(|e| e.path()) {
            let Some((prefix, name)) = stale_save(&path) else { continue };
            let io = |source| CheckpointError::Io { path: path.clone(), source };
            let whole = self.dir.join(name);
            if prefix == OLD_PREFIX && !whole.exists() {
                std::fs::rename(&path, &whole).map_err(io)?;
            } else {
                std::fs::remove_dir_all(&path).map_err(io)?;
            }
            cleaned.push(path);
        }
        Ok(cleaned)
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

/// For a `.tmp-ckpt-<version>-<pid>` or `.old-ckpt-<version>-<pid>` folder whose process is not
/// running (another pid than this one, not in `/proc`): its prefix and the `ckpt-<version>` name.
fn stale_save(path: &Path) -> Option<(&'static str, &str)> {
    if !path.is_dir() {
        return None;
    }
    let file_name = path.file_name()?.to_str()?;
    let (prefix, rest) = [TMP_PREFIX, OLD_PREFIX]
        .into_iter()
        .find_map(|prefix| file_name.strip_prefix(prefix).map(|rest| (prefix, rest)))?;
    let (name, pid) = rest.rsplit_once('-')?;
    let pid: u32 = pid.parse().ok()?;
    let version = name.strip_prefix(PREFIX)?;
    if version.is_empty() || !version.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let running = pid == std::process::id() || Path::new("/proc").join(pid.to_string()).exists();
    (!running).then_some((prefix, name))
}
