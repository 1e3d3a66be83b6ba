//! Learner and actor on two hosts: `pickfleet learner` in one network namespace and
//! `pickfleet actor` in another, joined by a veth pair, train together over zenoh/TCP.

use crate::fleet_support::{latest_state, toml_str};
use pickfleet_tests::netns::TwoHosts;
use pickfleet_tests::{ChildGuard, pickfleet_bin};
use std::io::{BufRead, BufReader};
use std::time::Duration;

fn common_sets(dir: &std::path::Path, tag: &str) -> Vec<String> {
    [
        "--config".to_string(),
        "config/smoke.toml".to_string(),
        "--set".into(),
        "transport.backend=\"zenoh\"".into(),
        "--set".into(),
        format!("transport.zenoh.key_prefix={}", toml_str(tag)),
        "--set".into(),
        format!("checkpoint.dir={}", toml_str(&dir.display().to_string())),
    ]
    .into()
}

/// Waits for a line containing `needle` on `child`'s stderr (echoing it), at most `timeout`.
fn wait_for_stderr(child: &mut ChildGuard, needle: &str, timeout: Duration) -> bool {
    let stderr = child.0.stderr.take().expect("piped stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    let needle = needle.to_string();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[learner] {line}");
            if line.contains(&needle) {
                let _ = tx.send(());
            }
        }
    });
    rx.recv_timeout(timeout).is_ok()
}

#[test]
fn learner_and_actor_in_two_network_namespaces_train_over_zenoh() {
    // Names and subnet distinct from the transport netns test's, which runs in this process too.
    let tag = format!("pn{}", std::process::id() % 100_000);
    let subnet = ((std::process::id() % 250) + 125) % 250 + 1;
    let hosts = TwoHosts::create(&tag, subnet as u8);
    let dir = tempfile::tempdir().expect("tempdir");
    let endpoint = format!("[\"tcp/{}:7447\"]", hosts.left_addr());
    let key = format!("netns{tag}");

    let mut learner_args = vec!["learner".to_string()];
    learner_args.extend(common_sets(dir.path(), &key));
    learner_args.extend([
        "--set".into(),
        format!("transport.zenoh.listen={endpoint}"),
        "--set".into(),
        "learner.total_env_steps=48".into(),
    ]);
    let mut learner = hosts.spawn(&hosts.left, &pickfleet_bin(), &learner_args);
    assert!(
        wait_for_stderr(&mut learner, "policy on", Duration::from_secs(60)),
        "the learner did not start"
    );

    let cods = dir.path().join("cods-untrained.safetensors");
    assert!(cods.is_file(), "the learner wrote no CODs file");
    let mut actor_args = vec!["actor".to_string(), "--id".into(), "0".into()];
    actor_args.extend(common_sets(dir.path(), &key));
    actor_args.extend([
        "--set".into(),
        format!("transport.zenoh.connect={endpoint}"),
        "--set".into(),
        format!("policy.cods_weights={}", toml_str(&cods.display().to_string())),
    ]);
    let _actor = hosts.spawn(&hosts.right, &pickfleet_bin(), &actor_args);

    let status = learner.wait_timeout(Duration::from_secs(180)).expect("the learner finishes");
    assert!(status.success(), "learner exited with {status}");
    let state = latest_state(dir.path()).expect("a checkpoint");
    assert!(state["env_steps"].as_u64().unwrap_or(0) >= 48, "{state}");
    assert!(state["updates"].as_u64().unwrap_or(0) >= 1, "{state}");
}
