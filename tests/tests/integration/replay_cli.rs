//! `pickfleet replay` and `pickfleet eval --gallery` through the real binary: a replay writes
//! its GIF and refuses a seed outside its set; a matrix gallery writes a folder per row, each
//! with the pictures its index lists.

use pickfleet_tests::{last_json, pickfleet};

#[test]
fn a_matrix_gallery_writes_one_folder_per_row_with_its_failures() {
    let dir = tempfile::tempdir().unwrap();
    let gallery = dir.path().join("gallery");
    let out = pickfleet(&[
        "eval",
        "--policy",
        "random",
        "--matrix",
        "--episodes",
        "2",
        "--config",
        "config/smoke.toml",
        "--gallery",
        gallery.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let top = std::fs::read_to_string(gallery.join("index.md")).unwrap();
    let mut failures = 0;
    for split in ["train", "test", "novel"] {
        for objects in [20, 30] {
            let row = format!("{split}-{objects}");
            assert!(top.contains(&format!("| {row} |")), "{top}");
            let index = std::fs::read_to_string(gallery.join(&row).join("index.md")).unwrap();
            for line in index.lines().filter(|l| l.starts_with("| 1")) {
                let seed = line.split('|').nth(1).unwrap().trim();
                let png =
                    std::fs::read(gallery.join(&row).join(format!("seed-{seed}.png"))).unwrap();
                assert_eq!(&png[1..4], b"PNG");
                assert!(
                    line.contains(&format!("pickfleet replay --policy random --split {split}"))
                );
                failures += 1;
            }
        }
    }
    assert!(failures > 0, "a random policy completes no 20-object bin: {top}");
}

#[test]
fn replay_writes_a_gif_and_refuses_a_seed_outside_its_set() {
    let dir = tempfile::tempdir().unwrap();
    let gif = dir.path().join("replay.gif");
    let args = ["replay", "--policy", "heuristic", "--split", "test", "--objects", "4"];
    let args = [&args[..], &["--config", "config/smoke.toml"]].concat();
    let report = last_json(&pickfleet(
        &[&args[..], &["--seed", "1000000001", "--out", gif.to_str().unwrap(), "--json"]].concat(),
    ));
    assert_eq!(report["seed"], 1_000_000_001u64, "{report}");
    let steps = report["steps"].as_array().unwrap().len();
    assert_eq!(report["episode"]["attempts"].as_u64(), Some(steps as u64), "{report}");
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
    assert_eq!(report["outputs"][0]["bytes"].as_u64(), Some(bytes.len() as u64));

    let bad = pickfleet(&[&args[..], &["--seed", "7", "--out", gif.to_str().unwrap()]].concat());
    assert_eq!(bad.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(stderr.contains("--seed 7 is not a bin of eval.set = validation"), "{stderr}");
    let bad = pickfleet(&[&args[..], &["--out", "replay.mp4"]].concat());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected a .gif file"));
}
