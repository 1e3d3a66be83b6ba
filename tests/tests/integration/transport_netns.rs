//! Across hosts: the learner side and the actor side run in two network namespaces joined by a
//! veth pair (10.231.x.0/30, namespace-local addresses only), talking zenoh over TCP. The test
//! makes the namespaces and removes them afterwards, also when it fails. It needs root and
//! iproute2; without them it fails with a message saying so (CI runs as root).

use pickfleet_tests::{ChildGuard, unique_name};
use std::process::{Command, Stdio};
use std::time::Duration;

/// Runs `ip ARGS…`, panicking with its stderr on failure.
fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run `ip` (iproute2 is needed for the netns test): {e}"));
    assert!(
        out.status.success(),
        "`ip {}` failed ({}): {} — the netns test needs root and iproute2",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr).trim()
    );
}

/// Two namespaces and a veth pair between them; deleted on drop.
struct Namespaces {
    learner: String,
    actor: String,
}

impl Namespaces {
    fn create(tag: &str, subnet: u8) -> Self {
        let ns = Self { learner: format!("{tag}l"), actor: format!("{tag}a") };
        ip(&["netns", "add", &ns.learner]);
        ip(&["netns", "add", &ns.actor]);
        let (veth_l, veth_a) = (format!("{tag}vl"), format!("{tag}va"));
        ip(&["link", "add", &veth_l, "type", "veth", "peer", "name", &veth_a]);
        ip(&["link", "set", &veth_l, "netns", &ns.learner]);
        ip(&["link", "set", &veth_a, "netns", &ns.actor]);
        ip(&["-n", &ns.learner, "addr", "add", &format!("10.231.{subnet}.1/30"), "dev", &veth_l]);
        ip(&["-n", &ns.actor, "addr", "add", &format!("10.231.{subnet}.2/30"), "dev", &veth_a]);
        for (space, dev) in [(&ns.learner, &veth_l), (&ns.actor, &veth_a)] {
            ip(&["-n", space, "link", "set", dev, "up"]);
            ip(&["-n", space, "link", "set", "lo", "up"]);
        }
        ns
    }

    fn spawn(&self, space: &str, args: &[String]) -> ChildGuard {
        let mut command = Command::new("ip");
        command
            .args(["netns", "exec", space, env!("CARGO_BIN_EXE_transport-peer")])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        ChildGuard::spawn(&mut command).expect("spawn transport-peer in a namespace")
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end inside it (and so the pair).
        for space in [&self.learner, &self.actor] {
            let _ = Command::new("ip").args(["netns", "del", space]).status();
        }
    }
}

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
    let ns = Namespaces::create(&tag, subnet);
    let endpoint = format!("[\"tcp/10.231.{subnet}.1:7447\"]");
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
    let learner = ns.spawn(&ns.learner, &learner_args);
    let mut actor_args: Vec<String> = ["netns-actor", "1", "10"].map(String::from).to_vec();
    actor_args.extend(common("[]", &endpoint));
    let actor = ns.spawn(&ns.actor, &actor_args);
    let actor_out = finish(actor, "the actor");
    let learner_out = finish(learner, "the learner");
    assert!(actor_out.contains("10 chunks sent"), "{actor_out}");
    assert!(learner_out.contains("10 chunks checked"), "{learner_out}");
}
