//! The shipped models under `models/`: every file matches the SHA-256 of its card; the CODs
//! model, evaluated on a small freshly generated test set, scores within 10 % of the matching
//! error its card records for exactly that set; a shipped policy checkpoint loads (its format
//! is checked) and runs through `pickfleet eval`.

use pickfleet_nets::model_card::{CARD_FILE, ModelCard};
use pickfleet_tests::{last_json, pickfleet, repo_root};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

fn cards() -> Vec<(PathBuf, ModelCard)> {
    let dir = repo_root().join("models");
    let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path().join(CARD_FILE))
        .filter(|p| p.is_file())
        .collect();
    found.sort();
    found.into_iter().map(|p| (p.clone(), ModelCard::read(&p).expect("card reads"))).collect()
}

fn sha256(path: &Path) -> String {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The file a card's hash covers: the weights file, or a checkpoint's manifest (which holds the
/// hash of every file of the checkpoint).
fn hashed_file(card_path: &Path, card: &ModelCard) -> PathBuf {
    let target = card_path.parent().expect("folder").join(&card.file);
    if target.is_dir() { target.join("MANIFEST.json") } else { target }
}

#[test]
fn every_shipped_file_matches_its_card() {
    let cards = cards();
    assert!(cards.iter().any(|(_, c)| c.kind == "cods"), "no CODs model card under models/");
    for (path, card) in &cards {
        assert_eq!(sha256(&hashed_file(path, card)), card.sha256, "{}", path.display());
    }
}

#[test]
fn the_shipped_cods_model_scores_what_its_card_says() {
    for (path, card) in cards().into_iter().filter(|(_, c)| c.kind == "cods") {
        let check = card.check.as_ref().expect("a CODs card has a [check]");
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().to_str().expect("utf-8 path");
        let seed = format!("seed={}", check.seed);
        let (scenes, views) = (check.scenes.to_string(), check.views.to_string());
        let args = ["dataset", "--scenes", &scenes, "--views", &views, "--split", &check.split];
        last_json(&pickfleet(&[&args[..], &["--out", data, "--set", &seed, "--json"]].concat()));
        let weights = path.parent().unwrap().join(&card.file);
        let pairs = format!("cods.eval.pairs={}", check.pairs);
        let points = format!("cods.eval.points={}", check.points);
        let report = last_json(&pickfleet(&[
            "cods",
            "eval",
            "--data",
            data,
            "--weights",
            weights.to_str().unwrap(),
            "--split",
            &check.split,
            "--set",
            &seed,
            "--set",
            &pairs,
            "--set",
            &points,
            "--json",
        ]));
        let error = report["matching_error"].as_f64().expect("matching_error");
        let expected = check.matching_error;
        assert!(
            (error - expected).abs() <= 0.1 * expected,
            "{}: matching error {error:.4}, card says {expected:.4}",
            path.display()
        );
    }
}

#[test]
fn a_shipped_policy_checkpoint_loads_and_evaluates() {
    for (path, card) in cards().into_iter().filter(|(_, c)| c.kind == "policy") {
        let ckpt = path.parent().unwrap().join(&card.file);
        let report = last_json(&pickfleet(&[
            "eval",
            "--policy",
            ckpt.to_str().unwrap(),
            "--split",
            "train",
            "--objects",
            "3",
            "--episodes",
            "1",
            "--json",
        ]));
        assert_eq!(report["episodes"], 1, "{report}");
    }
}
