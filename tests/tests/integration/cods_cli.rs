//! CODs end to end through the real binary at smoke sizes: `pickfleet dataset` (resumable),
//! `pickfleet cods train` (checkpoint, refusal without --resume, resume), `cods eval` with
//! figures, and the refusals of a damaged dataset file and of weights of another shape.

use pickfleet_tests::{last_json, pickfleet_command};
use std::path::Path;
use std::process::Output;

/// `pickfleet ARGS --config config/smoke.toml`.
fn pickfleet(args: &[&str]) -> Output {
    pickfleet_command(args).args(["--config", "config/smoke.toml"]).output().expect("run pickfleet")
}

fn refused(out: Output) -> String {
    assert_eq!(out.status.code(), Some(1), "expected a refusal; stdout {:?}", out.stdout);
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn dataset_train_resume_and_eval() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let run = dir.path().join("run");

    let written = last_json(&pickfleet(&[
        "dataset",
        "--out",
        path(&data),
        "--split",
        "train",
        "--split",
        "test",
        "--json",
    ]));
    assert_eq!(written["views_written"], 12); // smoke: 2 scenes × 3 views × 2 splits
    let again = last_json(&pickfleet(&[
        "dataset",
        "--out",
        path(&data),
        "--split",
        "train",
        "--split",
        "test",
        "--json",
    ]));
    assert_eq!(
        (again["views_written"].as_u64(), again["views_skipped"].as_u64()),
        (Some(0), Some(12))
    );
    for file in [
        "scene.json",
        "view_0000.json",
        "view_0000_rgb.png",
        "view_0000_depth.png",
        "view_0000_seg.png",
        "view_0000_surface.npy",
    ] {
        assert!(data.join("train/scene_0000").join(file).is_file(), "{file}");
    }

    let first = last_json(&pickfleet(&[
        "cods",
        "train",
        "--data",
        path(&data),
        "--out",
        path(&run),
        "--set",
        "cods.train.iterations=3",
        "--json",
    ]));
    assert_eq!(first["iterations"], 3);
    assert!(run.join("checkpoint/adam.safetensors").is_file());
    let error = refused(pickfleet(&[
        "cods",
        "train",
        "--data",
        path(&data),
        "--out",
        path(&run),
        "--json",
    ]));
    assert!(error.contains("--resume"), "{error}");
    let resumed = last_json(&pickfleet(&[
        "cods",
        "train",
        "--data",
        path(&data),
        "--out",
        path(&run),
        "--resume",
        "--json",
    ]));
    assert_eq!(
        (resumed["started_at"].as_u64(), resumed["iterations"].as_u64()),
        (Some(3), Some(6))
    );

    let figures = dir.path().join("figures");
    let report = last_json(&pickfleet(&[
        "cods",
        "eval",
        "--data",
        path(&data),
        "--weights",
        path(&run),
        "--split",
        "test",
        "--figures",
        path(&figures),
        "--json",
    ]));
    let error = report["matching_error"].as_f64().unwrap();
    assert!(error > 0.0 && error < 1.0, "{report}");
    assert!((0.0..=1.0).contains(&report["accuracy"].as_f64().unwrap()));
    assert!(figures.join("descriptors.png").is_file() && figures.join("heatmap.png").is_file());

    // Weights of another input mode: the refusal names the tensor.
    let error = refused(pickfleet(&[
        "cods",
        "eval",
        "--data",
        path(&data),
        "--weights",
        path(&run),
        "--set",
        "cods.net.input=depth",
    ]));
    assert!(error.contains("conv1.weight"), "{error}");

    // A damaged dataset file is named.
    let depth = data.join("test/scene_0001/view_0002_depth.png");
    std::fs::write(&depth, b"not a png").unwrap();
    let error = refused(pickfleet(&[
        "cods",
        "eval",
        "--data",
        path(&data),
        "--untrained",
        "--split",
        "test",
        "--set",
        "cods.eval.pairs=40",
    ]));
    assert!(error.contains("view_0002_depth.png"), "{error}");
    std::fs::remove_file(data.join("train/scene_0000/scene.json")).unwrap();
    let error = refused(pickfleet(&[
        "cods",
        "train",
        "--data",
        path(&data),
        "--out",
        path(&dir.path().join("run2")),
    ]));
    assert!(error.contains("scene_0000"), "{error}");
}
