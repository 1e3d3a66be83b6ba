//! Across hosts: the learner side and the actor side run in two network namespaces joined by a
//! veth pair (10.231.x.0/30, namespace-local addresses only), talking zenoh over TCP. The test
//! makes the namespaces and removes them afterwards, also when it fails. It needs root and
//! iproute2; without them it fails with a message saying so (CI runs as root).

use pickfleet_tests::netns::TwoHosts;
use pickfleet_tests::{ChildGuard, unique_name};
use std::path::Path;
use std::time::Duration;

fn finish(mut child: ChildGuard, who: &str) -> String {
    use std::io::Read;
    let status = child.wait_timeout(Duration::from_secs(90));
    if status.is_none() {
        let _ = child.0.kill();
        let _ = child.0.wait();
    }
    let mut text = String::new();
    if let Some(mut out) = child.0.stdout.take() {
        let _ = out.read_to_string(&mut text);
    }
    if let Some(mut err) = child.0.stderr.take() {
        let _ = err.read_to_string(&mut text);
    }
    let status = status.unwrap_or_else(|| panic!("{who} did not finish within 90 s:\n{text}"));
    assert!(status.success(), "{who} failed ({status}):\n{text}");
    text
}

#[test]
fn learner_and_actor_in_two_network_namespaces_talk_zenoh_over_tcp() {
    let name = unique_name("netns");
    let tag = format!("pf{}", std::process::id() % 100_000);
    let subnet = (std::process::id() % 250) as u8 + 1;
    // The learner runs on the left host, the actor on the right one.
    let hosts = TwoHosts::create(&tag, subnet);
    let endpoint = format!("[\"tcp/{}:7447\"]", hosts.left_addr());
    let common = |listen: &str, connect: &str| -> Vec<String> {
        [
            "transport.backend=zenoh".to_string(),
            format!("transport.zenoh.key_prefix=pickfleet/test/{name}"),
            format!("transport.zenoh.listen={listen}"),
            format!("transport.zenoh.connect={connect}"),
            "transport.send_timeout_ms=30000".to_string(),
        ]
        .into_iter()
        .flat_map(|o| ["--set".to_string(), o])
        .collect()
    };
    let mut learner_args: Vec<String> =
        ["netns-learner", "10", "1048576"].map(String::from).to_vec();
    learner_args.extend(common(&endpoint, "[]"));
    let peer = Path::new(env!("CARGO_BIN_EXE_transport-peer"));
    let learner = hosts.spawn(&hosts.left, peer, &learner_args);
    let mut actor_args: Vec<String> = ["netns-actor", "1", "10"].map(String::from).to_vec();
    actor_args.extend(common("[]", &endpoint));
    let actor = hosts.spawn(&hosts.right, peer, &actor_args);
    let actor_out = finish(actor, "the actor");
    let learner_out = finish(learner, "the learner");
    assert!(actor_out.contains("10 chunks sent"), "{actor_out}");
    assert!(learner_out.contains("10 chunks checked"), "{learner_out}");
}
