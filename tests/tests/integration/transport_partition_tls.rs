//! Partitions that drop silently, and TLS under stress: a learner and an actor
//! (`transport-peer stress-learner` / `stress-actor`) in two network namespaces over mutual TLS,
//! 1 MB frames both ways (chunks one way, weights every 200 ms the other), TLS keys updated every
//! 64 records (`transport.zenoh.tls.key_update_records`). Along the run the link loses packets
//! (and is delayed, where the kernel has `tc netem`), then drops silently one way — first what
//! the learner receives, then what the actor receives — for 8 s each (under zenoh's lease). Every
//! chunk is accounted for: received = sent − dropped and counted, none twice, none out of order;
//! key updates happened on both sides. A chunk the link loses is seen and counted by the learner
//! as a gap in the actor's stream numbers (`pickfleet_transport_lost_total`): received = sent −
//! dropped at the actor (send timed out) − lost and counted at the learner, nothing lost unseen.

use crate::fleet_support::toml_str;
use pickfleet_tests::netns::TwoHosts;
use pickfleet_tests::pickfleet;
use std::io::{BufRead, BufReader, Read};
use std::time::{Duration, Instant};

/// A silent one-way drop, each way.
const CUT: Duration = Duration::from_secs(8);

fn certs(args: &[&str]) {
    let out = pickfleet(&[&["certs"], args].concat());
    assert!(out.status.success(), "certs {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Sleeps until `at` after `start`.
fn until(start: Instant, at: Duration) {
    std::thread::sleep(at.saturating_sub(start.elapsed()));
}

#[test]
fn chunks_are_accounted_for_through_loss_and_silent_drops_over_tls() {
    let secs: u64 = std::env::var("STRESS_SECS").ok().and_then(|s| s.parse().ok()).unwrap_or(120);
    let tag = format!("st{}", std::process::id() % 100_000);
    let subnet = ((std::process::id() % 250) + 30) % 250 + 1;
    let hosts = TwoHosts::create(&tag, subnet as u8);
    let dir = tempfile::tempdir().expect("tempdir");
    let at = dir.path().to_str().expect("utf-8 path");
    certs(&["init", "--dir", at]);
    certs(&["issue", "learner", "--dir", at, "--host", &hosts.left_addr()]);
    certs(&["issue", "actor-1", "--dir", at]);
    let file = |name: &str| toml_str(&dir.path().join(name).display().to_string());
    let endpoint = format!("[\"tls/{}:7447\"]", hosts.left_addr());
    let sets = [
        "transport.backend=\"zenoh\"".to_string(),
        format!("transport.zenoh.key_prefix={}", toml_str(&tag)),
        format!("transport.zenoh.listen={endpoint}"),
        format!("transport.zenoh.connect={endpoint}"),
        "transport.max_trajectory_bytes=2097152".into(),
        "transport.max_weights_bytes=4194304".into(),
        format!("transport.zenoh.tls.root_ca={}", file("ca.pem")),
        format!("transport.zenoh.tls.certificate={}", file("{name}.pem")),
        format!("transport.zenoh.tls.private_key={}", file("{name}.key")),
        "transport.zenoh.tls.key_update_records=64".into(),
    ];
    let peer = |space: &str, mode: &[String]| {
        let mut args = mode.to_vec();
        args.extend(sets.iter().flat_map(|s| ["--set".to_string(), s.clone()]));
        let mut child = hosts.spawn(space, env!("CARGO_BIN_EXE_transport-peer").as_ref(), &args);
        let stderr = child.0.stderr.take().expect("piped stderr");
        let name = mode[0].clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                eprintln!("[{name}] {line}");
            }
        });
        child
    };
    let mut learner = peer(&hosts.left, &["stress-learner".into(), secs.to_string()]);
    std::thread::sleep(Duration::from_secs(2));
    let mut actor = peer(&hosts.right, &["stress-actor".into(), "1".into(), secs.to_string()]);

    let start = Instant::now();
    let share = |percent: u64| Duration::from_secs(secs * percent / 100);
    until(start, share(15));
    let impairment = hosts.impair(&hosts.right, Some((40, 3)));
    until(start, share(40));
    hosts.impair(&hosts.right, None);
    for (percent, space) in [(55, &hosts.left), (75, &hosts.right)] {
        until(start, share(percent));
        hosts.drop_incoming(space, true);
        std::thread::sleep(CUT);
        hosts.drop_incoming(space, false);
    }

    let limit = Duration::from_secs(secs + 120);
    let report = |child: &mut pickfleet_tests::ChildGuard, who: &str| {
        let status = child.wait_timeout(limit).unwrap_or_else(|| panic!("{who} still runs"));
        let mut stdout = String::new();
        child.0.stdout.take().expect("piped stdout").read_to_string(&mut stdout).expect("stdout");
        assert!(status.success(), "{who}: {status}; stdout {stdout}");
        let line = stdout.lines().last().unwrap_or_default().to_string();
        serde_json::from_str::<serde_json::Value>(&line)
            .unwrap_or_else(|e| panic!("{who}: no JSON ({e}) in {stdout:?}"))
    };
    let sent = report(&mut actor, "actor");
    let got = report(&mut learner, "learner");
    eprintln!("accounting over {secs} s ({impairment:?}): actor {sent}, learner {got}");
    let n = |v: &serde_json::Value, key: &str| v[key].as_u64().unwrap_or_else(|| panic!("{key}"));
    assert!(n(&sent, "attempted") > 0, "no chunk sent");
    assert_eq!(
        n(&got, "received"),
        n(&sent, "attempted") - n(&sent, "dropped") - n(&got, "lost"),
        "received != sent - dropped at the actor - lost and counted at the learner: chunks lost unseen"
    );
    assert_eq!(n(&got, "repeats"), 0, "frames refused as repeats of a stream number");
    assert_eq!(n(&got, "duplicates"), 0, "chunks received twice");
    assert_eq!(n(&got, "reordered"), 0, "chunks out of order");
    assert!(n(&sent, "weights") >= 2, "the actor took no weights after its first");
    // Two encrypters per link (handshake, application) and one per key update sent.
    for (who, side) in [("actor", &sent), ("learner", &got)] {
        assert!(n(side, "encrypters") > 4, "{who}: no TLS key update ({side})");
    }
}
