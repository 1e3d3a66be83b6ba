//! A real fleet — `pickfleet launch` with a learner and two actor processes — runs, updates and
//! checkpoints on shared memory and on zenoh; a bad config stops it before anything starts.

use crate::fleet_support::{latest_state, launch_args};
use pickfleet_tests::{Fleet, pickfleet_bin, repo_root};
use std::time::Duration;

fn two_actor_fleet_trains_and_checkpoints(transport: &str) {
    let dir = tempfile::tempdir().expect("tempdir");
    let extra = ["learner.total_env_steps=96".to_string()];
    let mut args = launch_args(dir.path(), transport, 2, &extra);
    args.push("--json".into());
    let fleet = Fleet::start(&args);
    for who in ["learner", "actor 0", "actor 1"] {
        fleet.metrics_url(who, Duration::from_secs(60));
    }
    let (status, stdout) = fleet.wait(Duration::from_secs(240));
    assert!(status.success(), "launch failed: {status}");
    let summary: serde_json::Value =
        serde_json::from_str(stdout.lines().last().expect("JSON line")).expect("JSON");
    assert_eq!(summary["outcome"], "finished");
    let state = latest_state(dir.path()).expect("a checkpoint was written");
    let updates = state["updates"].as_u64().expect("updates");
    // Batches are whole chunks of at least learner.batch_steps (8) steps; lagging chunks drop.
    assert!(updates >= 3, "only {updates} updates: {state}");
    assert!(state["env_steps"].as_u64().expect("env_steps") >= 96, "{state}");
    assert_eq!(state["version"], state["updates"], "one weights version per update");
}

#[test]
fn two_actor_fleet_on_shared_memory() {
    two_actor_fleet_trains_and_checkpoints("shm");
}

#[test]
fn two_actor_fleet_on_zenoh() {
    two_actor_fleet_trains_and_checkpoints("zenoh");
}

#[test]
fn a_bad_config_is_refused_before_any_process_starts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let extra = ["fleet.actorz=3".to_string()];
    let out = std::process::Command::new(pickfleet_bin())
        .args(launch_args(dir.path(), "shm", 2, &extra))
        .current_dir(repo_root())
        .output()
        .expect("run launch");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("unknown config key `fleet.actorz`"), "{stderr}");
    assert!(!stderr.contains("started, pid"), "a process started: {stderr}");
    assert!(std::fs::read_dir(dir.path()).expect("dir").next().is_none(), "files were written");
}
