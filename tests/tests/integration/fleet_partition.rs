//! A network partition and a learner restart across two hosts (network namespaces on one
//! bridge, zenoh over TCP): `pickfleet learner` on one host, `pickfleet actor` on the other.
//! While the actor host's link is down (25 s) the actor keeps acting (its chunks are dropped and
//! counted; it neither exits nor blocks for good), and when the link is back it reconnects by
//! itself, takes the learner's current weights and training goes on. Then the learner is killed
//! and started again with `--resume` while the same actor process runs on.

use crate::fleet_support::{latest_state, toml_str, wait_until};
use pickfleet_tests::netns::{Hosts, scrape_in};
use pickfleet_tests::{process_alive, send_signal};
use std::path::Path;
use std::time::Duration;

const MINUTE: Duration = Duration::from_secs(60);
const LEARNER_PORT: u16 = 9450;
const ACTOR_PORT: u16 = 9451;

fn sets(dir: &Path, key: &str, extra: &[String]) -> Vec<String> {
    let mut args: Vec<String> = ["--config", "config/smoke.toml"].map(String::from).into();
    let sets = [
        "transport.backend=\"zenoh\"".to_string(),
        format!("transport.zenoh.key_prefix={}", toml_str(key)),
        format!("checkpoint.dir={}", toml_str(&dir.display().to_string())),
        format!("metrics.port={LEARNER_PORT}"),
        // A blocked send gives up (and zenoh closes a dead link) after 2 s.
        "transport.send_timeout_ms=2000".to_string(),
    ];
    for set in sets.iter().chain(extra) {
        args.extend(["--set".to_string(), set.clone()]);
    }
    args
}

/// Resident memory of `pid` in kB.
fn rss_kb(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    pickfleet_tests::status_field(&status, "VmRSS:").unwrap_or(0)
}

#[test]
fn fleet_partition_and_learner_restart_over_zenoh() {
    let tag = format!("pq{}", std::process::id() % 100_000);
    let subnet = ((std::process::id() % 250) + 190) % 250 + 1;
    let hosts = Hosts::create(&tag, subnet as u8, 2);
    let (learner_host, actor_host) = (hosts.name(0).to_string(), hosts.name(1).to_string());
    let dir = tempfile::tempdir().expect("tempdir");
    let key = format!("part{tag}");
    let endpoint = format!("[\"tcp/{}:7447\"]", hosts.addr(0));
    let learner_args = |resume: bool| {
        let mut args = vec!["learner".to_string()];
        if resume {
            args.push("--resume".into());
        }
        args.extend(sets(
            dir.path(),
            &key,
            &[
                format!("transport.zenoh.listen={endpoint}"),
                "learner.total_env_steps=0".into(),
                "checkpoint.every_updates=3".into(),
            ],
        ));
        args
    };
    let learner_metric = |name: &str| scrape_in(&learner_host, LEARNER_PORT, name);
    let actor_metric = |name: &str| scrape_in(&actor_host, ACTOR_PORT, name);
    let updates = || learner_metric("pickfleet_learner_updates_total");

    let learner = hosts.pickfleet(0, &learner_args(false));
    learner.wait_for_line("learner metrics at http://", MINUTE);
    let cods = dir.path().join("cods-untrained.safetensors");
    let mut actor_args = vec!["actor".to_string(), "--id".into(), "0".into()];
    actor_args.extend(sets(
        dir.path(),
        &key,
        &[
            format!("transport.zenoh.connect={endpoint}"),
            format!("policy.cods_weights={}", toml_str(&cods.display().to_string())),
        ],
    ));
    let actor = hosts.pickfleet(1, &actor_args);
    let actor_pid = actor.pid();
    wait_until("first updates", 3 * MINUTE, || updates() >= 3.0);

    // The partition: 25 s without a link. The first chunk is counted as dropped only after the
    // sends back up (a few s), the blocked one gives up (2 s), zenoh lets go of the dead link (up
    // to its 10 s lease) and the next send times out (2 s); 15 s was not always enough.
    let rss_before = rss_kb(actor_pid);
    let steps_at_cut = actor_metric("pickfleet_actor_env_steps_total");
    let skip = actor.log().len();
    hosts.set_link(1, false);
    std::thread::sleep(Duration::from_secs(25));
    assert!(process_alive(actor_pid), "the actor died during the partition");
    let steps_in_partition = actor_metric("pickfleet_actor_env_steps_total");
    let rss_after = rss_kb(actor_pid);
    hosts.set_link(1, true);
    assert!(steps_in_partition > steps_at_cut, "the actor stopped acting: {steps_at_cut} steps");
    assert!(
        rss_after <= 2 * rss_before + 100_000,
        "actor memory grew from {rss_before} kB to {rss_after} kB in the partition"
    );
    wait_until("a dropped and counted chunk", MINUTE, || {
        actor_metric("pickfleet_actor_chunks_dropped_total") >= 1.0
    });
    // Back: the learner asks it for a Hello, it takes the current weights, training goes on.
    actor.wait_for_line_after(skip, "taking its current weights", MINUTE);
    let after_partition = updates();
    wait_until("updates after the partition", 2 * MINUTE, || updates() >= after_partition + 5.0);
    wait_until("the actor on the learner's weights", MINUTE, || {
        actor_metric("pickfleet_actor_weight_version") >= after_partition + 3.0
    });

    // The learner killed and started again with --resume; the same actor carries on.
    send_signal(learner.pid(), libc::SIGKILL);
    let (status, _) = learner.wait(MINUTE);
    assert!(!status.success());
    let resumed_from =
        latest_state(dir.path()).expect("a checkpoint")["version"].as_u64().expect("version");
    let skip = actor.log().len();
    let learner = hosts.pickfleet(0, &learner_args(true));
    learner.wait_for_line("resumed from", MINUTE);
    actor.wait_for_line_after(skip, "taking its current weights", 2 * MINUTE);
    let version = || learner_metric("pickfleet_learner_weight_version");
    wait_until("updates after the learner's restart", 2 * MINUTE, || {
        version() >= resumed_from as f64 + 5.0
    });
    // The actor acts with the new learner's weights (not the dead one's newer versions).
    let now = version();
    wait_until("the actor on the resumed learner's weights", MINUTE, || {
        let v = actor_metric("pickfleet_actor_weight_version");
        v > resumed_from as f64 && v <= version()
    });
    assert!(now > resumed_from as f64);
    assert!(process_alive(actor_pid), "the actor exited");
    assert_eq!(actor.pid(), actor_pid);

    learner.interrupt();
    let (status, _) = learner.wait(MINUTE);
    assert!(status.success(), "learner: {status}");
    actor.interrupt();
    let (status, _) = actor.wait(MINUTE);
    assert!(status.success(), "actor: {status}");
}
