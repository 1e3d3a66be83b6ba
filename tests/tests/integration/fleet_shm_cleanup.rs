//! A fleet whose supervisor is killed with SIGKILL leaves its iceoryx2 nodes behind (its
//! children die with it, by their parent-death signal, before they can clean up): their files
//! stay in /dev/shm and /tmp/iceoryx2. The next start of a pickfleet shm process removes the
//! dead nodes' resources; this test checks that after that next run nothing of the
//! killed fleet is left: no node and no service of its prefix, dead or alive, and none of the
//! shared-memory files its nodes' ports owned.

use crate::fleet_support::{launch_args, toml_str};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use pickfleet_tests::{Fleet, process_alive, scrape, send_signal};
use std::path::PathBuf;
use std::time::{Duration, Instant};

type Svc = ipc_threadsafe::Service;

const MINUTE: Duration = Duration::from_secs(60);

/// Nodes whose name starts with `prefix/`: (name, alive, id as iceoryx2 names its folder).
fn nodes_of(prefix: &str) -> Vec<(String, bool, String)> {
    let mut found = Vec::new();
    let config = iceoryx2::config::Config::default();
    Node::<Svc>::list(&config, |state| {
        let (view_name, alive, id) = match &state {
            NodeState::Alive(view) => {
                (view.details().as_ref().map(|d| d.name().to_string()), true, view.id().to_string())
            }
            NodeState::Dead(view) => (
                view.details().as_ref().map(|d| d.name().to_string()),
                false,
                view.id().to_string(),
            ),
            _ => (None, false, String::new()),
        };
        if let Some(name) = view_name.filter(|n| n.starts_with(&format!("{prefix}/"))) {
            // The id prints in hex; the node's folder is named in decimal.
            let decimal =
                u128::from_str_radix(&id, 16).map(|v| v.to_string()).unwrap_or_else(|_| id.clone());
            found.push((name, alive, decimal));
        }
        CallbackProgression::Continue
    })
    .expect("list iceoryx2 nodes");
    found
}

/// Services whose name starts with `prefix/`.
fn services_of(prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    let config = iceoryx2::config::Config::default();
    Svc::list(&config, |service| {
        let name = service.static_details.name().to_string();
        if name.starts_with(&format!("{prefix}/")) {
            found.push(name);
        }
        CallbackProgression::Continue
    })
    .expect("list iceoryx2 services");
    found
}

/// The /dev/shm files of the ports of node `id` (named after the port ids that the node's
/// folder holds as `iox2_<port>.port_tag`).
fn files_of_node(id: &str) -> Vec<PathBuf> {
    let dir = PathBuf::from("/tmp/iceoryx2/nodes").join(id);
    let ports: Vec<String> = std::fs::read_dir(&dir)
        .map(|entries| {
            entries
                .filter_map(Result::ok)
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    Some(name.strip_prefix("iox2_")?.strip_suffix(".port_tag")?.to_string())
                })
                .collect()
        })
        .unwrap_or_default();
    std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            ports.iter().any(|port| name.contains(port.as_str()))
        })
        .collect()
}

fn setting(args: &[String], key: &str) -> String {
    args.iter()
        .find_map(|a| a.strip_prefix(&format!("{key}=")))
        .expect("the setting is there")
        .trim_matches('\'')
        .to_string()
}

#[test]
fn the_next_start_removes_what_a_killed_fleet_left_in_shared_memory() {
    let dir = tempfile::tempdir().expect("tempdir");
    let args = launch_args(dir.path(), "shm", 1, &["learner.total_env_steps=0".to_string()]);
    let prefix = setting(&args, "transport.shm.service_prefix");
    let fleet = Fleet::start(&args);
    let learner = fleet.metrics_url("learner", MINUTE);
    let deadline = Instant::now() + 2 * MINUTE;
    while scrape(&learner, "pickfleet_learner_updates_total") < 1.0 {
        assert!(Instant::now() < deadline, "no update within 2 minutes");
        std::thread::sleep(Duration::from_millis(200));
    }
    // While the fleet runs: its two nodes, and the files their ports own.
    let nodes = nodes_of(&prefix);
    let mut names: Vec<&str> = nodes.iter().map(|(n, _, _)| n.as_str()).collect();
    names.sort();
    assert_eq!(names, [format!("{prefix}/actor/0"), format!("{prefix}/learner")]);
    let files: Vec<PathBuf> = nodes.iter().flat_map(|(_, _, id)| files_of_node(id)).collect();
    assert!(!files.is_empty(), "no shared-memory files found for the nodes {nodes:?}");
    assert!(!services_of(&prefix).is_empty());

    let children: Vec<u32> =
        ["learner", "actor-0"].iter().map(|c| fleet.pid_of(c).expect("child pid")).collect();
    send_signal(fleet.pid(), libc::SIGKILL);
    let deadline = Instant::now() + MINUTE;
    while children.iter().any(|pid| process_alive(*pid)) {
        assert!(Instant::now() < deadline, "the children outlived the killed supervisor");
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = fleet.wait(Duration::from_secs(10));
    // (No check that the files are still there: another pickfleet process starting at this
    // moment — a test running beside this one — may already have removed them, as it should.)

    // The next start: same service prefix, its own checkpoint folder, a short run.
    let mut next = args.clone();
    let other = dir.path().join("next");
    for set in [
        format!("checkpoint.dir={}", toml_str(&other.display().to_string())),
        "learner.total_env_steps=16".to_string(),
    ] {
        next.extend(["--set".to_string(), set]);
    }
    let second = Fleet::start(&next);
    let (status, _) = second.wait(Duration::from_secs(180));
    assert!(status.success(), "the next run failed: {status}");

    assert_eq!(nodes_of(&prefix), [], "nodes of the killed fleet are left");
    assert_eq!(services_of(&prefix), Vec::<String>::new(), "services are left");
    let left: Vec<&PathBuf> = files.iter().filter(|f| f.exists()).collect();
    assert!(left.is_empty(), "files of the killed fleet's nodes are left: {left:?}");
    for (_, _, id) in &nodes {
        let folder = PathBuf::from("/tmp/iceoryx2/nodes").join(id);
        assert!(!folder.exists(), "{} is left", folder.display());
    }
}
