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

/// `pickfleet eval` names the set it played (validation by default, its own seeds and object
/// instances; `eval.set` switches), in JSON with the 95 % intervals and as a readable table.
#[test]
fn eval_reports_its_set_and_intervals() {
    let args = ["eval", "--policy", "heuristic", "--split", "test", "--objects", "3"];
    let args = [&args[..], &["--episodes", "2", "--config", "config/smoke.toml"]].concat();
    let validation = last_json(&pickfleet(&[&args[..], &["--json"]].concat()));
    assert_eq!(validation["set"], "validation", "{validation}");
    assert_eq!(validation["first_seed"], 1_000_000_000u64, "{validation}");
    assert_eq!(validation["family_seed"], 4242, "{validation}");
    let [lo, hi] = [0, 1].map(|i| validation["intervals"]["completion"][i].as_f64().unwrap());
    let completion = validation["completion"].as_f64().unwrap();
    assert!(lo <= completion && completion <= hi && hi - lo > 0.0, "{validation}");
    assert!(validation["intervals"]["avg_picked"].is_array(), "{validation}");

    let test = last_json(&pickfleet(&[&args[..], &["--set", "eval.set=test", "--json"]].concat()));
    assert_eq!(test["set"], "test", "{test}");
    assert_eq!(test["first_seed"], 2_000_000_000u64, "{test}");
    assert_eq!(test["family_seed"], 2024, "the shipped instances: {test}");

    let out = pickfleet(&[&args[..], &["--set", "eval.set=legacy"]].concat());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.starts_with("eval.set = legacy: seeds 0–1,"), "{stdout}");
    let row =
        stdout.lines().find(|l| l.starts_with("| test-3 |")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(row.contains("| legacy |") && row.contains(" ["), "{row}");
    assert!(!stdout.contains("Some(") && !stdout.contains('{'), "no debug forms or JSON: {stdout}");

    let bad = pickfleet(&[&args[..], &["--set", "eval.set=fresh"]].concat());
    assert_eq!(bad.status.code(), Some(2), "a bad set is a config error");
    assert!(String::from_utf8_lossy(&bad.stderr).contains("eval.set"));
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
