//! `pickfleet train` as a real process with config/smoke.toml (seconds): learner and actor
//! threads over the mem transport, checkpoints, the learning curve; then `pickfleet eval
//! --policy CKPT` on what it wrote (sampled, greedy, heatmap), `--resume`, and refusals; each
//! baseline variant trains and evaluates the same way.

use pickfleet_tests::{last_json, pickfleet_command};
use std::path::Path;
use std::process::Output;

/// `pickfleet ARGS` with warnings only on stderr.
fn pickfleet(args: &[&str]) -> Output {
    pickfleet_command(args).env("RUST_LOG", "warn").output().expect("run pickfleet")
}

fn train(dir: &Path, extra: &[&str]) -> serde_json::Value {
    let ckpt = format!("checkpoint.dir={}", dir.join("ckpt").display());
    let out = dir.display().to_string();
    let mut args = vec!["train", "--config", "config/smoke.toml", "--set", &ckpt, "--out", &out];
    args.extend_from_slice(extra);
    args.push("--json");
    last_json(&pickfleet(&args))
}

/// `pickfleet eval --policy CKPT` on `episodes` smoke bins of 3 objects, with `extra`
/// arguments: its JSON report.
fn eval_checkpoint(ckpt: &str, episodes: u32, extra: &[&str]) -> serde_json::Value {
    let episodes = episodes.to_string();
    let mut args = vec!["eval", "--config", "config/smoke.toml", "--policy", ckpt];
    args.extend_from_slice(&["--objects", "3", "--episodes", &episodes]);
    args.extend_from_slice(extra);
    args.push("--json");
    last_json(&pickfleet(&args))
}

#[test]
fn train_writes_checkpoints_and_a_curve_that_eval_and_resume_use() {
    let dir = tempfile::tempdir().unwrap();
    let summary = train(dir.path(), &[]);
    assert!(summary["env_steps"].as_u64().unwrap() >= 24, "{summary}");
    let updates = summary["updates"].as_u64().unwrap();
    assert!(updates >= 2, "{summary}");
    assert_eq!(summary["version"].as_u64(), Some(updates));
    assert!(summary["last_eval"]["completion"].is_number(), "periodic eval ran: {summary}");
    let mass = summary["unsafe_mass_mean"].as_f64().unwrap();
    assert!((0.0..1.0).contains(&mass), "the default labels' p_unsafe: {summary}");
    let csv = std::fs::read_to_string(dir.path().join("curve.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, 1 + updates, "{csv}");
    assert_eq!(&std::fs::read(dir.path().join("curve.png")).unwrap()[1..4], b"PNG");

    let ckpt = dir.path().join("ckpt").display().to_string();
    let heatmap = dir.path().join("heatmap.png");
    let heatmap_arg = heatmap.display().to_string();
    for greedy in [false, true] {
        let mut extra = vec!["--split", "novel", "--heatmap", &heatmap_arg];
        if greedy {
            extra.push("--greedy");
        }
        let report = eval_checkpoint(&ckpt, 2, &extra);
        assert_eq!(report["episodes"].as_u64(), Some(2), "{report}");
        assert!(report["completion"].as_f64().is_some_and(|c| (0.0..=1.0).contains(&c)));
        assert_eq!(report["greedy"].as_bool(), Some(greedy));
        assert_eq!(report["version"].as_u64(), Some(updates));
        assert_eq!(&std::fs::read(&heatmap).unwrap()[1..4], b"PNG");
    }

    // Evaluated under another image size (the built-in defaults: 128 px), it is refused, not
    // a crash.
    let out = pickfleet(&["eval", "--policy", &ckpt, "--objects", "3", "--episodes", "1"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("was trained on 32 px images") && stderr.contains("--config"),
        "{stderr}"
    );

    // Resuming continues the version count from the newest checkpoint.
    let resumed = train(dir.path(), &["--resume", "--set", "learner.total_env_steps=40"]);
    assert!(resumed["version"].as_u64().unwrap() > updates, "{resumed}");
}

#[test]
fn a_policy_warm_starts_with_the_safety_head_which_trains_and_acts() {
    let dir = tempfile::tempdir().unwrap();
    let plain = dir.path().join("plain");
    let first = train(&plain, &["--set", "eval.every_updates=0"]);
    assert!(first["last_update"]["safety_head_loss"].as_f64() == Some(0.0), "{first}");
    let init = plain.join("ckpt").display().to_string();
    let head = dir.path().join("head");
    let sets = ["--set", "policy.safety_head=true", "--set", "policy.safety_threshold=0.5"];
    let mut args = vec!["--init-policy", &init];
    args.extend_from_slice(&sets);
    let summary = train(&head, &args);
    assert!(summary["updates"].as_u64().unwrap() >= 2, "{summary}");
    let update = &summary["last_update"];
    assert!(update["safety_head_loss"].as_f64().is_some_and(|l| l > 0.0 && l.is_finite()));
    for key in ["safety_head_precision", "safety_head_recall"] {
        assert!(update[key].as_f64().is_some_and(|v| (0.0..=1.0).contains(&v)), "{summary}");
    }
    assert!(summary["last_eval"]["completion"].is_number(), "the head acted in eval: {summary}");
    let ckpt = head.join("ckpt").display().to_string();
    let report = eval_checkpoint(&ckpt, 2, &["--greedy"]);
    assert_eq!(report["episodes"].as_u64(), Some(2), "{report}");

    // A checkpoint of another shape is refused, naming the option and a tensor.
    let other = dir.path().join("other");
    let other_ckpt = other.join("ckpt").display().to_string();
    let ckpt_set = format!("checkpoint.dir={other_ckpt}");
    let out = pickfleet(&[
        "train",
        "--config",
        "config/smoke.toml",
        "--set",
        &ckpt_set,
        "--set",
        "policy.depth_width=0.125",
        "--init-policy",
        &init,
    ]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--init-policy") && stderr.contains("depth."), "{stderr}");
}

#[test]
fn eval_refuses_a_folder_without_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().display().to_string();
    let out =
        pickfleet(&["eval", "--config", "config/smoke.toml", "--policy", &path, "--episodes", "1"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("no checkpoint in") && stderr.contains(&path), "{stderr}");
}

#[test]
fn every_baseline_trains_on_smoke_and_its_checkpoint_evaluates() {
    for variant in ["shao", "direct_cods", "vpg"] {
        let dir = tempfile::tempdir().unwrap();
        let set = format!("policy.variant={variant}");
        let summary = train(dir.path(), &["--set", &set, "--set", "eval.every_updates=0"]);
        assert!(summary["updates"].as_u64().unwrap() >= 1, "{variant}: {summary}");
        let ckpt = dir.path().join("ckpt").display().to_string();
        let report = eval_checkpoint(&ckpt, 1, &[]);
        assert_eq!(report["episodes"].as_u64(), Some(1), "{variant}: {report}");
        let policy = report["policy"].as_str().unwrap_or_default();
        assert!(policy.starts_with(&ckpt), "{variant}: {report}");
    }
}

#[test]
fn with_the_planners_labels_the_learner_weighs_the_cells_labelled_unsafe() {
    let dir = tempfile::tempdir().unwrap();
    // The labels and the term are the defaults; fuller bins than smoke's 3 objects, so that some
    // valid cells are unsafe in most steps.
    let summary = train(dir.path(), &["--set", "sim.num_objects=8"]);
    let mass = summary["unsafe_mass_mean"].as_f64().unwrap();
    assert!(mass > 0.0 && mass < 1.0, "some valid cells are labelled unsafe: {summary}");
    assert!(summary["last_update"]["safety_loss"].as_f64().unwrap() >= 0.0, "{summary}");
    let inside = summary["last_update"]["margin_inside"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&inside), "{summary}");
    // A sample of the cells labelled instead (the actors' top cells and a uniform sample, the
    // learner weighing the sample): the same term trains on them.
    let sampled = tempfile::tempdir().unwrap();
    let sets = ["sim.num_objects=8", "sim.grasp.label_top=6", "sim.grasp.label_sample=6"];
    let sets: Vec<&str> = sets.iter().flat_map(|s| ["--set", s]).collect();
    let summary = train(sampled.path(), &sets);
    let mass = summary["unsafe_mass_mean"].as_f64().unwrap();
    assert!(mass > 0.0 && mass.is_finite(), "sampled labels weigh unsafe cells: {summary}");
    assert!(summary["last_update"]["safety_loss"].as_f64().unwrap() >= 0.0, "{summary}");

    // The term without its labels is refused before anything starts, naming both keys; the
    // paper's loss switches both off; so is the margin term.
    let config = |sets: &[&str]| {
        let mut args = vec!["config"];
        sets.iter().for_each(|set| args.extend(["--set", set]));
        let out = pickfleet(&args);
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (code, stderr) = config(&["sim.grasp.plan_labels=false"]);
    assert_eq!(code, Some(2));
    assert!(
        stderr.contains("learner.safety_coef") && stderr.contains("sim.grasp.plan_labels"),
        "{stderr}"
    );
    let (code, stderr) = config(&["sim.grasp.plan_labels=false", "learner.safety_coef=0"]);
    assert_eq!(code, Some(0), "{stderr}");
    let (code, stderr) = config(&[
        "sim.grasp.plan_labels=false",
        "learner.safety_coef=0",
        "learner.safety_margin_coef=1",
    ]);
    assert_eq!(code, Some(2));
    assert!(stderr.contains("learner.safety_margin_coef"), "{stderr}");
}
