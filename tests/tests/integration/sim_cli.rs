//! `pickfleet sim render`, `pickfleet sim bench` and `pickfleet eval` as a user runs them (smoke
//! config: 32² images, 3 objects): files written, the JSON keys `sim bench`
//! documents, bad input refused.

use pickfleet_tests::{last_json, pickfleet};

#[test]
fn sim_render_writes_the_five_pngs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out_dir = dir.path().to_str().expect("utf-8 path");
    let args = ["sim", "render", "--config", "config/smoke.toml", "--seed", "1", "--objects", "3"];
    let json = last_json(&pickfleet(&[&args[..], &["--out", out_dir, "--json"]].concat()));
    for name in ["rgb", "depth", "segmentation", "normals", "valid"] {
        let bytes = std::fs::read(dir.path().join(format!("{name}.png"))).expect("png written");
        assert_eq!(&bytes[1..4], b"PNG", "{name}.png is a PNG");
    }
    assert!(json["objects_in_basket"].as_u64().expect("count") >= 1, "{json}");
}

#[test]
fn sim_bench_reports_the_medians() {
    let out = pickfleet(&[
        "sim",
        "bench",
        "--config",
        "config/smoke.toml",
        "--objects",
        "3",
        "--steps",
        "5",
        "--json",
    ]);
    let json = last_json(&out);
    for key in ["render_ms_median", "settle_ms_median", "step_ms_median", "steps_per_s"] {
        assert!(json[key].as_f64().is_some(), "{key} missing: {json}");
    }
    assert_eq!(json["steps"], 5);
}

#[test]
fn eval_reports_the_paper_metrics_and_refuses_bad_input() {
    let out = pickfleet(&[
        "eval",
        "--policy",
        "heuristic",
        "--split",
        "novel",
        "--objects",
        "3",
        "--episodes",
        "2",
        "--config",
        "config/smoke.toml",
        "--json",
    ]);
    let json = last_json(&out);
    for key in ["completion", "avg_picked", "success_rate", "ik_failures", "collisions"] {
        assert!(json.get(key).is_some(), "{key} missing: {json}");
    }
    assert_eq!(json["episodes"], 2);
    let bad =
        pickfleet(&["eval", "--policy", "random", "--split", "validation", "--episodes", "1"]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown split `validation`"));
}

/// The oracle through the CLI: the same metrics JSON as every policy, its diagnostics beside
/// them, and on small train bins it clears every one (it picks only where the simulator says a
/// pick holds and the arm's approach is clear).
#[test]
fn eval_oracle_reports_metrics_and_diagnostics() {
    let args = ["eval", "--policy", "oracle", "--split", "train", "--objects", "3"];
    let json = last_json(&pickfleet(
        &[&args[..], &["--episodes", "3", "--config", "config/smoke.toml", "--json"]].concat(),
    ));
    assert_eq!(json["policy"], "oracle");
    assert_eq!(json["episodes"], 3);
    assert_eq!(json["collisions"], 0, "{json}");
    assert_eq!(json["ik_failures"], 0, "{json}");
    let oracle = &json["oracle"];
    for key in ["steps", "steps_without_safe_cell", "incomplete", "unpickable_objects"] {
        assert!(oracle.get(key).is_some(), "oracle.{key} missing: {json}");
    }
    assert!(oracle["steps"].as_u64().unwrap() >= 1, "{json}");
}
