//! A fleet over mutual TLS across two network namespaces (`[transport.zenoh.tls]`, certificates
//! from `pickfleet certs`): the actor with a certificate of the fleet's CA trains; a peer with
//! another CA's certificate, one speaking plain TCP to the TLS port, and one whose certificate
//! names another actor than the id it claims (the learner's access-control list) are never
//! admitted, and the learner trains on to its end regardless.

use crate::fleet_support::{latest_state, toml_str};
use pickfleet_tests::netns::TwoHosts;
use pickfleet_tests::{ChildGuard, pickfleet};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Collects `child`'s stderr lines (and drains its stdout) in the background.
fn capture(child: &mut ChildGuard, tag: &str) -> Arc<Mutex<Vec<String>>> {
    let lines = Arc::new(Mutex::new(Vec::new()));
    let stderr = child.0.stderr.take().expect("piped stderr");
    let stdout = child.0.stdout.take().expect("piped stdout");
    let (sink, tag) = (Arc::clone(&lines), tag.to_string());
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[{tag}] {line}");
            sink.lock().unwrap().push(line);
        }
    });
    std::thread::spawn(move || std::io::copy(&mut BufReader::new(stdout), &mut std::io::sink()));
    lines
}

fn said(lines: &Arc<Mutex<Vec<String>>>, needle: &str) -> bool {
    lines.lock().unwrap().iter().any(|l| l.contains(needle))
}

fn certs(args: &[&str]) {
    let out = pickfleet(&[&["certs"], args].concat());
    assert!(out.status.success(), "certs {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// `--set` overrides naming `name`'s certificate in `dir` (and `dir`'s CA).
fn tls_sets(dir: &Path, name: &str) -> Vec<String> {
    let file = |f: String| toml_str(&dir.join(f).display().to_string());
    vec![
        "--set".into(),
        format!("transport.zenoh.tls.root_ca={}", file("ca.pem".into())),
        "--set".into(),
        format!("transport.zenoh.tls.certificate={}", file(format!("{name}.pem"))),
        "--set".into(),
        format!("transport.zenoh.tls.private_key={}", file(format!("{name}.key"))),
    ]
}

#[test]
fn only_actors_with_the_fleets_certificate_and_their_own_id_join_a_tls_fleet() {
    let tag = format!("tl{}", std::process::id() % 100_000);
    let subnet = ((std::process::id() % 250) + 60) % 250 + 1;
    let hosts = TwoHosts::create(&tag, subnet as u8);
    let dir = tempfile::tempdir().expect("tempdir");
    let (fleet_ca, other_ca) = (dir.path().join("fleet"), dir.path().join("other"));
    let (fleet, other) = (fleet_ca.to_str().unwrap(), other_ca.to_str().unwrap());
    certs(&["init", "--dir", fleet]);
    certs(&["issue", "learner", "--dir", fleet, "--host", &hosts.left_addr()]);
    certs(&["issue", "actor-0", "--dir", fleet]);
    certs(&["issue", "actor-3", "--dir", fleet]);
    certs(&["init", "--dir", other]);
    certs(&["issue", "actor-1", "--dir", other]);

    let port = 7447;
    let tls_endpoint = format!("[\"tls/{}:{port}\"]", hosts.left_addr());
    let checkpoints = dir.path().join("checkpoints");
    let common = |sets: &mut Vec<String>| {
        sets.extend(
            [
                "--config",
                "config/smoke.toml",
                "--set",
                "transport.backend=\"zenoh\"",
                "--set",
                "metrics.enabled=false",
            ]
            .map(String::from),
        );
        sets.push("--set".into());
        sets.push(format!("transport.zenoh.key_prefix={}", toml_str(&format!("tls{tag}"))));
        sets.push("--set".into());
        sets.push(format!("checkpoint.dir={}", toml_str(&checkpoints.display().to_string())));
    };

    let mut args = vec!["learner".to_string()];
    common(&mut args);
    args.extend(tls_sets(&fleet_ca, "learner"));
    args.extend([
        "--set".into(),
        format!("transport.zenoh.listen={tls_endpoint}"),
        "--set".into(),
        "learner.total_env_steps=96".into(),
    ]);
    let mut learner = hosts.spawn(&hosts.left, &pickfleet_tests::pickfleet_bin(), &args);
    let learner_log = capture(&mut learner, "learner");
    let cods = checkpoints.join("cods-untrained.safetensors");
    for _ in 0..600 {
        if said(&learner_log, "Zenoh can be reached") && cods.is_file() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(cods.is_file(), "the learner did not start");

    let actor = |id: u32, tls: Option<(&Path, &str)>, endpoint: &str, label: &str| {
        let mut args = vec!["actor".to_string(), "--id".into(), id.to_string()];
        common(&mut args);
        if let Some((ca, name)) = tls {
            args.extend(tls_sets(ca, name));
        }
        args.extend([
            "--set".into(),
            format!("transport.zenoh.connect={endpoint}"),
            "--set".into(),
            format!("policy.cods_weights={}", toml_str(&cods.display().to_string())),
        ]);
        let mut child = hosts.spawn(&hosts.right, &pickfleet_tests::pickfleet_bin(), &args);
        let log = capture(&mut child, label);
        (child, log)
    };
    // The bad peers first, so the learner meets them before its one good actor.
    let plain = format!("[\"tcp/{}:{port}\"]", hosts.left_addr());
    let bad = [
        actor(1, Some((&other_ca, "actor-1")), &tls_endpoint, "other CA"),
        actor(2, None, &plain, "plain TCP"),
        actor(2, Some((&fleet_ca, "actor-3")), &tls_endpoint, "actor-3 as 2"),
    ];
    std::thread::sleep(Duration::from_secs(3));
    let (_good, good_log) = actor(0, Some((&fleet_ca, "actor-0")), &tls_endpoint, "actor-0");

    let status = learner.wait_timeout(Duration::from_secs(240)).expect("the learner finishes");
    assert!(status.success(), "the learner exited with {status}");
    let state = latest_state(&checkpoints).expect("a checkpoint");
    assert!(state["env_steps"].as_u64().unwrap_or(0) >= 96, "{state}");
    assert!(said(&good_log, "accepted by the learner"), "the fleet's actor was not admitted");
    for (_, log) in &bad {
        assert!(!said(log, "accepted by the learner"), "a bad peer was admitted");
    }
    for id in 1..=3 {
        assert!(!said(&learner_log, &format!("actor {id} (")), "the learner met actor {id}");
    }
}

#[test]
fn the_shipped_zenoh_configs_load_and_the_router_config_is_the_generated_one() {
    for file in ["learner", "actor", "client", "learner-tls", "actor-tls"] {
        let path = format!("ops/zenoh/{file}.toml");
        let out = pickfleet(&["config", "--config", &path]);
        assert!(out.status.success(), "{path}: {}", String::from_utf8_lossy(&out.stderr));
    }
    let out = pickfleet(&["certs", "router-config", "--dir", "certs", "--actors", "16"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let shipped =
        std::fs::read_to_string(pickfleet_tests::repo_root().join("ops/zenoh/zenohd-tls.json5"))
            .expect("ops/zenoh/zenohd-tls.json5");
    let body: String =
        shipped.lines().filter(|l| !l.starts_with("//")).map(|l| format!("{l}\n")).collect();
    assert_eq!(
        body,
        String::from_utf8_lossy(&out.stdout),
        "ops/zenoh/zenohd-tls.json5 is not `certs router-config --dir certs --actors 16`: regenerate it"
    );
}
