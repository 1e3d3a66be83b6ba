//! Checkpoint store: round trip, atomic replacement, pruning, damage detection and fallback.

use super::*;

fn sample(version: u64) -> Checkpoint {
    Checkpoint {
        weights: vec![
            NamedTensor {
                name: "depth.conv1.weight".into(),
                shape: vec![2, 3],
                data: vec![1.0, -2.0, 3.5, 0.0, 5.0, f32::MIN_POSITIVE],
            },
            NamedTensor { name: "head.bias".into(), shape: vec![1], data: vec![version as f32] },
        ],
        optimizer: vec![NamedTensor { name: "adam.step".into(), shape: vec![1], data: vec![7.0] }],
        state: CheckpointState {
            version,
            updates: version * 10,
            env_steps: version * 100,
            counters: [("samples_dropped".to_string(), 3)].into_iter().collect(),
            rng: vec![u64::MAX, 42],
            cods_sha256: "ab".repeat(32),
        },
        config_toml: "seed = 1\n".into(),
    }
}

#[test]
fn save_then_load_latest_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path().join("ckpts"), 3);
    assert!(store.load_latest().unwrap().is_none());
    store.save(&sample(1)).unwrap();
    let path = store.save(&sample(2)).unwrap();
    let loaded = store.load_latest().unwrap().expect("a checkpoint");
    assert_eq!(loaded.path, path);
    assert!(loaded.skipped.is_empty());
    assert_eq!(loaded.checkpoint, sample(2));
}

#[test]
fn only_the_newest_keep_are_retained_and_no_temporaries_remain() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 2);
    for v in [3, 1, 4, 5] {
        store.save(&sample(v)).unwrap();
    }
    let names: Vec<String> = store
        .list()
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec![format!("ckpt-{:020}", 4), format!("ckpt-{:020}", 5)]);
    let stray = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .count();
    assert_eq!(stray, 0);
}

#[test]
fn saving_the_same_version_replaces_it() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 3);
    store.save(&sample(2)).unwrap();
    let mut newer = sample(2);
    newer.state.env_steps = 999;
    store.save(&newer).unwrap();
    assert_eq!(store.list().unwrap().len(), 1);
    assert_eq!(store.load_latest().unwrap().unwrap().checkpoint.state.env_steps, 999);
}

#[test]
fn a_damaged_newest_checkpoint_is_detected_and_the_previous_one_used() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 3);
    store.save(&sample(1)).unwrap();
    let newest = store.save(&sample(2)).unwrap();
    // Flip one byte in the weights.
    let file = newest.join("weights.safetensors");
    let mut bytes = std::fs::read(&file).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x55;
    std::fs::write(&file, bytes).unwrap();

    let loaded = store.load_latest().unwrap().expect("falls back");
    assert_eq!(loaded.checkpoint.state.version, 1);
    assert_eq!(loaded.skipped.len(), 1);
    let why = loaded.skipped[0].to_string();
    assert!(why.contains("weights.safetensors") && why.contains("SHA-256"), "{why}");
}

#[test]
fn a_checkpoint_without_manifest_counts_as_damaged() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 3);
    store.save(&sample(1)).unwrap();
    let newest = store.save(&sample(2)).unwrap();
    std::fs::remove_file(newest.join("MANIFEST.json")).unwrap();
    let loaded = store.load_latest().unwrap().unwrap();
    assert_eq!(loaded.checkpoint.state.version, 1);
    assert!(loaded.skipped[0].to_string().contains("MANIFEST.json"));
}

#[test]
fn a_tensor_whose_shape_and_length_disagree_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 3);
    let mut bad = sample(1);
    bad.weights[0].shape = vec![4, 4];
    let err = store.save(&bad).unwrap_err();
    assert!(err.to_string().contains("depth.conv1.weight"), "{err}");
    assert!(store.list().unwrap().is_empty());
}

#[test]
fn the_format_is_recorded_and_another_format_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 3);
    let path = store.save(&sample(1)).unwrap();
    let manifest_path = path.join("MANIFEST.json");
    let mut manifest: std::collections::BTreeMap<String, String> =
        serde_json::from_slice(&std::fs::read(&manifest_path).unwrap()).unwrap();
    assert_eq!(manifest.get("format").map(String::as_str), Some(FORMAT));
    // Written before formats were numbered: same layout, no entry — still read.
    manifest.remove("format");
    std::fs::write(&manifest_path, serde_json::to_vec(&manifest).unwrap()).unwrap();
    assert_eq!(store.load(&path).unwrap(), sample(1));
    manifest.insert("format".into(), "pickfleet-checkpoint/99".into());
    std::fs::write(&manifest_path, serde_json::to_vec(&manifest).unwrap()).unwrap();
    let error = store.load_latest().unwrap_err().to_string();
    assert!(error.contains("pickfleet-checkpoint/99") && error.contains(FORMAT), "{error}");
}

#[test]
fn a_failed_save_leaves_no_temporary_and_the_previous_checkpoint_whole() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 2);
    let good = store.save(&sample(1)).unwrap();
    let mut bad = sample(2);
    bad.weights[0].shape = vec![7];
    let e = store.save(&bad).expect_err("a tensor that does not encode");
    assert_eq!(e.kind(), "encode");
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, [format!("ckpt-{:020}", 1)], "the failed save left {names:?}");
    let loaded = store.load_latest().unwrap().expect("the previous checkpoint");
    assert_eq!((loaded.path, loaded.checkpoint), (good, sample(1)));
}

#[test]
fn stale_temporaries_of_dead_processes_are_removed_and_an_interrupted_replacement_put_back() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 3);
    store.save(&sample(1)).unwrap();
    let saved = store.save(&sample(2)).unwrap();
    // No process has this pid (above the kernel's largest pid_max).
    let dead = 4_999_999;
    let name = |v: u64| format!("ckpt-{v:020}");
    let cut_short = dir.path().join(format!(".tmp-{}-{dead}", name(3)));
    std::fs::create_dir(&cut_short).unwrap();
    std::fs::write(cut_short.join("weights.safetensors"), b"half").unwrap();
    let replaced = dir.path().join(format!(".old-{}-{dead}", name(1)));
    std::fs::rename(dir.path().join(name(1)), &replaced).unwrap();
    let superseded = dir.path().join(format!(".old-{}-{dead}", name(2)));
    std::fs::create_dir(&superseded).unwrap();
    let ours = dir.path().join(format!(".tmp-{}-{}", name(4), std::process::id()));
    std::fs::create_dir(&ours).unwrap();
    let not_ours = dir.path().join(".tmp-notes");
    std::fs::create_dir(&not_ours).unwrap();

    let mut cleaned = store.remove_stale().unwrap();
    cleaned.sort();
    let mut expected = vec![cut_short.clone(), replaced.clone(), superseded.clone()];
    expected.sort();
    assert_eq!(cleaned, expected);
    assert!(!cut_short.exists() && !replaced.exists() && !superseded.exists());
    assert!(ours.exists() && not_ours.exists(), "a live save and a foreign folder stay");
    assert_eq!(store.load(&dir.path().join(name(1))).unwrap(), sample(1));
    assert_eq!(store.load(&saved).unwrap(), sample(2));
}

#[test]
fn a_full_disk_is_its_own_kind() {
    let io = |kind| CheckpointError::Io { path: "x".into(), source: std::io::Error::from(kind) };
    assert_eq!(io(std::io::ErrorKind::StorageFull).kind(), "disk_full");
    assert_eq!(io(std::io::ErrorKind::NotFound).kind(), "io");
    for e in [io(std::io::ErrorKind::QuotaExceeded), io(std::io::ErrorKind::ReadOnlyFilesystem)] {
        assert!(CheckpointError::KINDS.contains(&e.kind()), "{}", e.kind());
    }
}
