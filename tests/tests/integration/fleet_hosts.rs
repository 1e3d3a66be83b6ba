//! A fleet over three hosts (network namespaces on one bridge), each running `pickfleet launch`
//! for its part: `--role learner` on one, `--role actors --actors 2 --first-id 0|2 --connect …`
//! on the two others, over zenoh with mutual TLS (one config for every process: certificates
//! `certs/{name}.pem` from `pickfleet certs`, the learner's access list keyed on their names).
//! It trains; then one actor host's launch is killed with SIGKILL (its actors die with it) and
//! started again, and the learner keeps updating.

use crate::fleet_support::{latest_state, toml_str, wait_until};
use pickfleet_tests::netns::Hosts;
use pickfleet_tests::{Fleet, pickfleet, send_signal};
use std::path::Path;
use std::time::Duration;

const MINUTE: Duration = Duration::from_secs(60);

/// `--config`/`--set` arguments every host's launch gets (hosts have loopbacks of their own,
/// so fixed metrics ports do not collide); `certs`: the fleet's CA and certificates.
fn sets(dir: &Path, certs: &Path, key: &str, extra: &[String]) -> Vec<String> {
    let mut args: Vec<String> =
        ["--config", "config/smoke.toml", "--transport", "zenoh"].map(String::from).into();
    let file = |name: &str| toml_str(&certs.join(name).display().to_string());
    let sets = [
        format!("transport.zenoh.tls.root_ca={}", file("ca.pem")),
        format!("transport.zenoh.tls.certificate={}", file("{name}.pem")),
        format!("transport.zenoh.tls.private_key={}", file("{name}.key")),
        format!("checkpoint.dir={}", toml_str(&dir.display().to_string())),
        format!("transport.zenoh.key_prefix={}", toml_str(key)),
        "metrics.port=9450".to_string(),
        "fleet.restart_initial_ms=200".to_string(),
        "fleet.shutdown_grace_secs=30".to_string(),
    ];
    for set in sets.iter().chain(extra) {
        args.extend(["--set".to_string(), set.clone()]);
    }
    args
}

/// Updates in the learner's newest checkpoint.
fn checkpointed_updates(dir: &Path) -> u64 {
    latest_state(dir).and_then(|s| s["updates"].as_u64()).unwrap_or(0)
}

fn actor_host(
    hosts: &Hosts,
    i: usize,
    first_id: u32,
    dir: &Path,
    certs: &Path,
    key: &str,
) -> Fleet {
    let mut args: Vec<String> =
        ["launch", "--role", "actors", "--actors", "2", "--first-id"].map(String::from).into();
    args.extend([first_id.to_string(), "--connect".into(), format!("tls/{}:7447", hosts.addr(0))]);
    args.extend(sets(dir, certs, key, &[]));
    hosts.pickfleet(i, &args)
}

fn stop(fleet: Fleet, who: &str) {
    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success(), "{who}: launch did not stop cleanly after Ctrl-C: {status}");
}

#[test]
fn fleet_over_three_hosts_trains_and_survives_a_killed_actor_host() {
    // Tag and subnet of their own: other netns tests run in this process too.
    let tag = format!("pm{}", std::process::id() % 100_000);
    let subnet = ((std::process::id() % 250) + 60) % 250 + 1;
    let hosts = Hosts::create(&tag, subnet as u8, 3);
    let dirs: Vec<tempfile::TempDir> =
        (0..3).map(|_| tempfile::tempdir().expect("tempdir")).collect();
    let key = format!("hosts{tag}");
    let certs_dir = tempfile::tempdir().expect("tempdir");
    let certs = certs_dir.path();
    let dir_arg = certs.display().to_string();
    let mut issue = vec![vec!["init".to_string()]];
    issue.push(["issue", "learner", "--host"].map(String::from).into());
    issue[1].push(hosts.addr(0));
    issue.extend((0..4).map(|id| vec!["issue".to_string(), format!("actor-{id}")]));
    for args in issue {
        let mut all: Vec<&str> = vec!["certs"];
        all.extend(args.iter().map(String::as_str));
        all.extend(["--dir", &dir_arg]);
        let out = pickfleet(&all);
        assert!(out.status.success(), "{all:?}: {}", String::from_utf8_lossy(&out.stderr));
    }

    let mut learner_args: Vec<String> = ["launch", "--role", "learner"].map(String::from).into();
    let listen = format!("transport.zenoh.listen=[\"tls/{}:7447\"]", hosts.addr(0));
    learner_args.extend(sets(
        dirs[0].path(),
        certs,
        &key,
        &[listen, "learner.total_env_steps=0".into(), "checkpoint.every_updates=3".into()],
    ));
    let learner = hosts.pickfleet(0, &learner_args);
    learner.wait_for_line("learner metrics at http://", MINUTE);

    // Each actor host writes the same seeded untrained CODs file into its own folder.
    let first = actor_host(&hosts, 1, 0, dirs[1].path(), certs, &key);
    let mut second = actor_host(&hosts, 2, 2, dirs[2].path(), certs, &key);
    for id in 0..4 {
        learner.wait_for_line(&format!("actor {id} (pid "), 2 * MINUTE);
    }
    wait_until("checkpointed updates", 3 * MINUTE, || checkpointed_updates(dirs[0].path()) >= 3);
    let state = latest_state(dirs[0].path()).expect("a checkpoint");
    assert!(state["env_steps"].as_u64().unwrap_or(0) >= 8, "{state}");

    // Host 2's launch and its actors die at once (children die with the supervisor).
    let skip = learner.log().len();
    send_signal(second.pid(), libc::SIGKILL);
    let (status, _) = second.wait(MINUTE);
    assert!(!status.success(), "the killed launch exited with {status}");
    second = actor_host(&hosts, 2, 2, dirs[2].path(), certs, &key);
    for id in [2, 3] {
        learner.wait_for_line_after(skip, &format!("actor {id} (pid "), 2 * MINUTE);
    }
    let before = checkpointed_updates(dirs[0].path());
    wait_until("updates after the actor host came back", 3 * MINUTE, || {
        checkpointed_updates(dirs[0].path()) >= before + 6
    });
    let log = learner.log();
    assert!(!log.iter().any(|l| l.contains("learner restarted")), "the learner was restarted");

    stop(second, "actor host 2");
    stop(first, "actor host 1");
    stop(learner, "learner host");
    assert!(checkpointed_updates(dirs[0].path()) >= before + 6);
}
