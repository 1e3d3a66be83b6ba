//! A one-machine zenoh fleet on the default endpoints (none configured, scouting off) meets on a
//! loopback port `launch` chooses, and says so; processes that find no peer warn once their
//! grace (`transport.zenoh.no_peer_warn_secs`) has passed, naming the endpoints and the keys that
//! set them, and the status line says `(no peer found)`.

use crate::fleet_support::{free_port, free_port_run, toml_str};
use pickfleet_tests::{Fleet, scrape, unique_name};
use std::time::{Duration, Instant};

/// `launch` of a smoke fleet over zenoh with one actor and the given extra `--set`s; no zenoh
/// endpoint is set here.
fn zenoh_launch(dir: &std::path::Path, extra: &[String]) -> Fleet {
    let mut args: Vec<String> =
        ["launch", "--config", "config/smoke.toml", "--transport", "zenoh", "--actors", "1"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let sets = [
        format!("checkpoint.dir={}", toml_str(&dir.display().to_string())),
        format!("transport.zenoh.key_prefix={}", toml_str(&unique_name("nopeer"))),
        "learner.total_env_steps=0".to_string(),
    ];
    for set in sets.iter().chain(extra) {
        args.extend(["--set".to_string(), set.clone()]);
    }
    Fleet::start(&args)
}

#[test]
fn a_one_machine_zenoh_launch_on_the_default_endpoints_trains_within_a_minute() {
    let dir = tempfile::tempdir().expect("tempdir");
    let started = Instant::now();
    let fleet = zenoh_launch(dir.path(), &[]);
    let minute = Duration::from_secs(60);
    let learner = fleet.metrics_url("learner", minute);
    while scrape(&learner, "pickfleet_learner_env_steps_total") <= 0.0 {
        assert!(
            started.elapsed() < minute,
            "no env step reached the learner within {minute:?}; log:\n{}",
            fleet.log().join("\n")
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    fleet.wait_for_line("the fleet meets on tcp/127.0.0.1:", Duration::ZERO);
    assert!(
        !fleet.log().iter().any(|l| l.contains("has found no peer")),
        "a process warned of no peer in a fleet that met"
    );
    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success(), "launch did not stop cleanly: {status}");
}

#[test]
fn processes_pointed_at_a_port_nobody_listens_on_warn_within_their_grace() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The learner listens on one port, everyone connects to another, where nobody listens.
    let (listen, nobody) = (free_port(), free_port());
    let grace = 3;
    let metrics = free_port_run(6);
    let fleet = zenoh_launch(
        dir.path(),
        &[
            format!("transport.zenoh.listen=[\"tcp/127.0.0.1:{listen}\"]"),
            format!("transport.zenoh.connect=[\"tcp/127.0.0.1:{nobody}\"]"),
            format!("transport.zenoh.no_peer_warn_secs={grace}"),
            format!("metrics.port={metrics}"),
            "fleet.status_every_secs=1".to_string(),
        ],
    );
    let minute = Duration::from_secs(60);
    let (after, _) = fleet.wait_for_line_after(0, "actor-0 started, pid", minute);
    let actor_started = Instant::now();
    let (_, warning) = fleet.wait_for_line_after(after, "actor-0 has found no peer", minute);
    let waited = actor_started.elapsed();
    // From the process's start: its set-up (torch, the policy) comes before the session opens,
    // so the warning comes at the grace or a little after it, never before.
    assert!(
        waited >= Duration::from_secs(grace) - Duration::from_millis(200),
        "warned after {waited:?}, before its grace of {grace} s: {warning}"
    );
    assert!(
        waited <= Duration::from_secs(grace + 20),
        "warned only after {waited:?} (grace {grace} s): {warning}"
    );
    for named in [
        format!("tcp/127.0.0.1:{nobody}"),
        "transport.zenoh.connect".into(),
        "transport.zenoh.listen".into(),
        "transport.zenoh.no_peer_warn_secs".into(),
        "multicast scouting off".into(),
    ] {
        assert!(warning.contains(&named), "the warning does not name {named}: {warning}");
    }
    let learner = fleet.wait_for_line("the learner has found no peer", minute);
    assert!(learner.contains(&format!("tcp/127.0.0.1:{listen}")), "{learner}");
    let status = fleet.wait_for_line("actors 0/1 (no peer found)", minute);
    assert!(status.contains("0 env steps"), "{status}");
    fleet.interrupt();
    let (status, _, log) = fleet.wait_with_log(Duration::from_secs(90));
    assert!(status.success(), "launch did not stop cleanly: {status}");
    let warnings = log.iter().filter(|l| l.contains("has found no peer")).count();
    assert_eq!(warnings, 2, "each process warns once (learner, actor-0)");
}
