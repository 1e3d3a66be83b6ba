//! Model cards: what a shipped weights file is. Each model under `models/<name>/` is a weights
//! file and a `card.toml` beside it saying how it was made (command, config, commit, data,
//! iterations), what it scores, and its SHA-256; a test checks the hash and re-measures the
//! score the card's `[check]` names. Every process that loads a CODs stream says in its log which
//! file and card it uses, and warns when the stream is an untrained one.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The file name of a card, beside the weights it describes.
pub const CARD_FILE: &str = "card.toml";

/// `policy.cods_weights = "untrained"`: a seeded, untrained CODs stream, written once into the
/// checkpoint folder under [`UNTRAINED_FILE`].
pub const UNTRAINED: &str = "untrained";

/// The file name of an untrained CODs stream.
pub const UNTRAINED_FILE: &str = "cods-untrained.safetensors";

/// A model card (`card.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// Short name (the folder's).
    pub name: String,
    /// `cods` (descriptor weights) or `policy` (a checkpoint folder).
    pub kind: String,
    /// The weights file or checkpoint folder, relative to the card.
    pub file: String,
    /// SHA-256 of `file` (for a checkpoint folder: of its `MANIFEST.json`).
    pub sha256: String,
    /// The commands that made it, in order.
    pub commands: Vec<String>,
    /// The commit of the code that made it.
    pub commit: String,
    /// The data it was trained on.
    pub data: String,
    /// The config keys that differ from the defaults of that commit (`--set` syntax).
    pub config: Vec<String>,
    /// Training iterations or environment steps.
    pub trained: String,
    /// Scores, by name (e.g. `test_matching_error`).
    pub scores: BTreeMap<String, f64>,
    /// A small re-measurement a test repeats (CODs: matching error on a fresh test set).
    pub check: Option<CardCheck>,
}

/// The re-measurement of a CODs card: `pickfleet dataset --scenes S --views V --split SPLIT
/// --set seed=SEED`, then `cods eval` with `pairs` × `points`; it must land within 10 % of
/// `matching_error`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CardCheck {
    pub split: String,
    pub scenes: usize,
    pub views: usize,
    pub pairs: usize,
    pub points: usize,
    pub seed: u64,
    pub matching_error: f64,
}

/// Why a card could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CardError {
    #[error("cannot read model card {path}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("model card {path} is not valid")]
    Parse { path: PathBuf, source: toml::de::Error },
}

impl ModelCard {
    /// Reads the card at `path`.
    pub fn read(path: &Path) -> Result<Self, CardError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| CardError::Read { path: path.to_path_buf(), source })?;
        toml::from_str(&text)
            .map_err(|source| CardError::Parse { path: path.to_path_buf(), source })
    }

    /// The card beside `weights` (same folder), if there is one.
    pub fn beside(weights: &Path) -> Option<PathBuf> {
        let card = weights.parent()?.join(CARD_FILE);
        card.is_file().then_some(card)
    }
}

/// Whether `weights` is an untrained CODs stream written for `policy.cods_weights = "untrained"`.
pub fn is_untrained(weights: &Path) -> bool {
    weights.file_name().is_some_and(|n| n == UNTRAINED_FILE)
}

/// Logs which CODs stream a process uses: its card and score, or a warning when it is untrained
/// or has no card; nothing for a policy `variant` without a CODs stream. `who` names the process
/// (`learner`, `actor 3`).
pub fn log_cods_source(who: &str, variant: pickfleet_config::PolicyVariant, weights: &Path) {
    if !variant.has_cods() {
        return;
    }
    if is_untrained(weights) {
        tracing::warn!(
            "{who}: the frozen CODs stream is UNTRAINED ({}; policy.cods_weights = \"untrained\"): \
             the policy learns on random descriptors",
            weights.display()
        );
        return;
    }
    match ModelCard::beside(weights).map(|p| (ModelCard::read(&p), p)) {
        Some((Ok(card), path)) => {
            let score = card
                .scores
                .get("test_matching_error")
                .map(|e| format!(", test matching error {e:.3}"))
                .unwrap_or_default();
            tracing::info!(
                "{who}: frozen CODs stream {} (model card {}: {}{score})",
                weights.display(),
                path.display(),
                card.name
            );
        }
        Some((Err(e), _)) => tracing::warn!("{who}: frozen CODs stream {}: {e}", weights.display()),
        None => tracing::info!(
            "{who}: frozen CODs stream {} (no model card beside it)",
            weights.display()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_card_reads_and_unknown_fields_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let text = r#"
name = "x"
kind = "cods"
file = "weights.safetensors"
sha256 = "00"
commands = ["pickfleet cods train"]
commit = "abc"
data = "d"
config = []
trained = "1 iteration"
[scores]
test_matching_error = 0.5
[check]
split = "test"
scenes = 1
views = 2
pairs = 3
points = 4
seed = 5
matching_error = 0.5
"#;
        std::fs::write(dir.path().join(CARD_FILE), text).unwrap();
        let weights = dir.path().join("weights.safetensors");
        let card = ModelCard::read(&ModelCard::beside(&weights).unwrap()).unwrap();
        assert_eq!(card.check.unwrap().pairs, 3);
        std::fs::write(dir.path().join(CARD_FILE), format!("{text}\nextra = 1\n")).unwrap();
        let error = ModelCard::read(&dir.path().join(CARD_FILE)).unwrap_err();
        assert!(format!("{error:?}").contains("extra"), "{error:?}");
        assert!(is_untrained(Path::new("a/cods-untrained.safetensors")));
        assert!(!is_untrained(&weights));
    }
}
