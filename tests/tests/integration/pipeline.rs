//! `pickfleet pipeline` on config/smoke.toml: from an empty run folder every stage runs
//! (dataset, CODs training, CODs evaluation, a real shm fleet, the evaluation table); run again,
//! every stage is skipped; with `policy.cods_weights` naming a trained model, a new run goes
//! straight to fleet training.

use crate::fleet_support::{free_port_run, toml_str};
use pickfleet_tests::{last_json, pickfleet_command, unique_name};
use std::path::Path;

fn pipeline(runs: &Path, name: &str, extra: &[String]) -> (serde_json::Value, String) {
    let mut args: Vec<String> =
        ["pipeline", "--config", "config/smoke.toml", "--name", name, "--json"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let sets = [
        format!("pipeline.runs_dir={}", toml_str(&runs.display().to_string())),
        "transport.backend=\"shm\"".to_string(),
        format!("transport.shm.service_prefix={}", toml_str(&unique_name("pipe"))),
        format!("metrics.port={}", free_port_run(6)),
        "fleet.status_every_secs=1".to_string(),
    ];
    for set in sets.iter().chain(extra) {
        args.extend(["--set".to_string(), set.clone()]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = pickfleet_command(&args).output().expect("run pickfleet pipeline");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "pipeline failed ({}):\n{stderr}", out.status);
    (last_json(&out), stderr)
}

const STAGES: [&str; 5] = ["dataset", "cods_train", "cods_eval", "fleet", "eval_table"];

#[test]
fn the_pipeline_runs_every_stage_once_and_skips_them_when_run_again() {
    let runs = tempfile::tempdir().expect("tempdir");
    let (first, _) = pipeline(runs.path(), "smoke", &[]);
    for stage in STAGES {
        assert_eq!(first[stage]["skipped"], false, "{stage} was skipped in an empty run: {first}");
    }
    let run = runs.path().join("smoke");
    for file in ["cods/weights.safetensors", "cods-eval.json", "eval.json", "eval.md"] {
        assert!(run.join(file).is_file(), "{file} missing");
    }
    assert!(first["cods_eval"]["result"]["test"]["matching_error"].is_number(), "{first}");
    assert_eq!(first["fleet"]["result"]["outcome"], "finished", "{first}");
    let rows = first["eval_table"]["result"]["rows"].as_array().expect("rows").clone();
    assert_eq!(rows.len(), 1, "one row per eval.cells entry");
    assert_eq!((rows[0]["split"].as_str(), rows[0]["objects"].as_u64()), (Some("test"), Some(3)));
    assert_eq!(rows[0]["episodes"], 2, "pipeline.eval_episodes");
    assert_eq!(rows[0]["greedy"], true, "the table runs the policy as it is run: eval.greedy");
    assert!(rows[0]["env_steps"].as_u64().expect("env steps") >= 24, "{rows:?}");

    let (second, stderr) = pipeline(runs.path(), "smoke", &[]);
    for stage in STAGES {
        assert_eq!(second[stage]["skipped"], true, "{stage} ran again: {second}");
    }
    assert!(!stderr.contains("started, pid"), "a fleet process started:\n{stderr}");
    assert_eq!(second["eval_table"]["result"]["rows"], first["eval_table"]["result"]["rows"]);

    // A trained CODs model configured: straight to the fleet.
    let weights = run.join("cods/weights.safetensors");
    let set = format!("policy.cods_weights={}", toml_str(&weights.display().to_string()));
    let (shipped, stderr) = pipeline(runs.path(), "shipped", &[set]);
    assert!(stderr.contains("cods-train: skipped (policy.cods_weights ="), "{stderr}");
    assert!(shipped.get("dataset").is_none(), "{shipped}");
    assert!(!runs.path().join("shipped/dataset").exists());
    assert_eq!(shipped["fleet"]["skipped"], false);
    assert_eq!(shipped["eval_table"]["result"]["rows"].as_array().map(Vec::len), Some(1));
}
