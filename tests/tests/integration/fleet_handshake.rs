//! Bad peers against a real fleet (the handshake): actor processes with another camera
//! resolution, another CODs weights file, another policy width (refused before it imports any
//! weights) or another environment setting (the environment hash), a process speaking an older wire
//! format, chunks from a peer that never said Hello, wrong-sized chunks from one that did. Each
//! is refused or dropped and counted in `pickfleet_transport_refused_total{reason}`, the refused
//! processes exit with code 3, and the learner keeps updating.

use crate::fleet_support::{fleet_overrides, fleet_spec, launch_args, toml_str, wait_until};
use pickfleet_tests::{ChildGuard, Fleet, pickfleet_command, scrape};
use pickfleet_transport::wire::{Command, Message, synthetic};
use pickfleet_transport::{ActorTransport, TransportError, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use std::path::Path;
use std::process::{Command as Process, Stdio};
use std::time::Duration;

const MINUTE: Duration = Duration::from_secs(60);

/// A one-actor shm fleet that trains until stopped, and its learner's metrics URL once it has
/// updated.
fn training_fleet(dir: &Path) -> (Fleet, Vec<String>, String) {
    // Room for an actor id per kind of mismatch.
    let extra = ["learner.total_env_steps=0".to_string(), "transport.max_actors=8".to_string()];
    let args = launch_args(dir, "shm", 1, &extra);
    let fleet = Fleet::start(&args);
    let learner = fleet.metrics_url("learner", MINUTE);
    wait_until("first updates", 2 * MINUTE, || updates(&learner) >= 1.0);
    (fleet, fleet_overrides(&args, "shm"), learner)
}

fn updates(url: &str) -> f64 {
    scrape(url, "pickfleet_learner_updates_total")
}

fn refused(url: &str, reason: &str) -> f64 {
    scrape(url, &format!("pickfleet_transport_refused_total{{reason=\"{reason}\"}}"))
}

/// The learner's version goes on rising.
fn assert_still_learning(url: &str) {
    let before = scrape(url, "pickfleet_learner_weight_version");
    wait_until("the learner's version to rise", 2 * MINUTE, || {
        scrape(url, "pickfleet_learner_weight_version") > before
    });
}

/// Sends `frame`; a busy learner may make the send time out, which is tried again later.
fn send(peer: &mut dyn ActorTransport, frame: &[u8]) {
    match peer.send_frame(frame) {
        Ok(()) | Err(TransportError::SendTimeout { .. }) => {}
        Err(e) => panic!("send: {e:?}"),
    }
}

fn stop(fleet: Fleet) {
    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success(), "launch did not stop cleanly after Ctrl-C: {status}");
}

/// `pickfleet actor --id ID` with the fleet's settings and `extra`, its stderr in `log`.
fn hand_started_actor(id: u32, sets: &[String], extra: &[String], log: &Path) -> ChildGuard {
    let mut args: Vec<String> = vec![
        "actor".into(),
        "--id".into(),
        id.to_string(),
        "--config".into(),
        "config/smoke.toml".into(),
    ];
    for set in sets.iter().chain(extra) {
        args.extend(["--set".to_string(), set.clone()]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let stderr = std::fs::File::create(log).expect("actor log");
    ChildGuard::spawn(pickfleet_command(&args).stdout(Stdio::null()).stderr(stderr))
        .expect("start an actor")
}

#[test]
fn actors_with_another_camera_cods_file_policy_or_environment_are_refused_and_not_restarted() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (fleet, sets, learner) = training_fleet(dir.path());
    // The fleet's CODs file, and one that differs in one byte of its last tensor.
    let cods = dir.path().join("cods-untrained.safetensors");
    let mut bytes = std::fs::read(&cods).expect("the fleet's CODs file");
    let other = dir.path().join("other-cods.safetensors");
    *bytes.last_mut().expect("not empty") ^= 0x01;
    std::fs::write(&other, bytes).expect("write the other CODs file");
    let with_cods =
        |path: &Path| format!("policy.cods_weights={}", toml_str(&path.display().to_string()));

    // Another camera, CODs file, policy width (refused before any weights are imported) and
    // reward (the environment hash).
    let mismatches = [
        ("image_size", "sim.camera.resolution=48"),
        ("cods", ""),
        ("policy", "policy.decoder_width=0.125"),
        ("env", "sim.reward.pick_success=2.0"),
    ];
    let logs: Vec<_> =
        (1..=mismatches.len()).map(|id| dir.path().join(format!("actor-{id}.log"))).collect();
    let mut actors: Vec<_> = mismatches
        .iter()
        .zip(&logs)
        .enumerate()
        .map(|(k, ((reason, set), log))| {
            let mut extra = vec![with_cods(if *reason == "cods" { &other } else { &cods })];
            extra.extend((!set.is_empty()).then(|| set.to_string()));
            hand_started_actor(k as u32 + 1, &sets, &extra, log)
        })
        .collect();
    let reasons = mismatches.iter().map(|(reason, _)| *reason);
    for ((actor, log), reason) in actors.iter_mut().zip(&logs).zip(reasons) {
        let status = actor.wait_timeout(2 * MINUTE).unwrap_or_else(|| {
            panic!("a mismatched actor still runs; log:\n{}", std::fs::read_to_string(log).unwrap())
        });
        let text = std::fs::read_to_string(log).expect("actor log");
        assert_eq!(status.code(), Some(3), "exit status {status}; log:\n{text}");
        let said = format!("refused by the learner ({reason})");
        assert!(text.contains(&said), "no {said:?} in the actor's log:\n{text}");
        assert!(refused(&learner, reason) >= 1.0, "refusal {reason} not counted");
    }
    assert_still_learning(&learner);
    assert!(
        fleet.log().iter().all(|l| !l.contains("panicked")),
        "a fleet process panicked:\n{}",
        fleet.log().join("\n")
    );
    stop(fleet);
}

#[test]
fn old_wire_versions_garbage_unannounced_and_misfit_chunks_are_refused_and_counted() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (fleet, sets, learner) = training_fleet(dir.path());

    // Another process speaking wire format version 0.
    let old = Process::new(env!("CARGO_BIN_EXE_transport-peer"))
        .args(["old-actor", "3", "0", "--config"])
        .arg(pickfleet_tests::repo_root().join("config/smoke.toml"))
        .args(sets.iter().flat_map(|s| ["--set", s.as_str()]))
        .stderr(Stdio::inherit())
        .output()
        .expect("run transport-peer");
    let said = String::from_utf8_lossy(&old.stdout);
    assert_eq!(old.status.code(), Some(3), "{}: {said}", old.status);
    assert!(said.starts_with("refused version:") && said.contains("version 0"), "{said}");
    assert!(refused(&learner, "version") >= 1.0);

    // A peer on the fleet's own services (this test process).
    let smoke = pickfleet_tests::repo_root().join("config/smoke.toml");
    let config = pickfleet_config::load(Some(&smoke), &sets).expect("the fleet's config");
    let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
    let mut peer = factory.actor(2).expect("peer endpoint");
    peer.recv_weights(None, MINUTE).expect("receive weights").expect("the learner's weights");
    let side = config.sim.camera.resolution as u32;
    // Garbage, and a chunk that never said Hello (the learner asks for one).
    send(peer.as_mut(), b"not a pickfleet frame at all");
    let chunk =
        Message::Trajectory(&synthetic::trajectory(2, 0, side, 2)).encode().expect("encode");
    let mut asked = false;
    wait_until("the learner to ask for a Hello", MINUTE, || {
        send(peer.as_mut(), &chunk);
        asked |= peer
            .recv_control(Duration::from_millis(500))
            .expect("receive control")
            .is_some_and(|c| c.to == 2 && c.command == Command::Announce);
        asked
    });
    assert!(refused(&learner, "unannounced") >= 1.0);
    let decode_errors =
        scrape(&learner, "pickfleet_transport_decode_errors_total{reason=\"magic\"}")
            + scrape(&learner, "pickfleet_transport_decode_errors_total{reason=\"truncated\"}");
    assert!(decode_errors >= 1.0, "garbage not counted");

    // A Hello that fits (the learner's own spec), then chunks of another size.
    let fits = fleet_spec(&config, &dir.path().join("cods-untrained.safetensors"));
    let hello = synthetic::hello(2, fits);
    let mut accepted = false;
    wait_until("the learner to accept a fitting Hello", MINUTE, || {
        peer.send_hello(&hello).expect("send hello");
        accepted |= peer
            .recv_control(Duration::from_millis(500))
            .expect("receive control")
            .is_some_and(|c| c.command == Command::Accepted);
        accepted
    });
    let misfit =
        Message::Trajectory(&synthetic::trajectory(2, 1, side + 8, 2)).encode().expect("encode");
    wait_until("the misfit chunk to be counted", MINUTE, || {
        send(peer.as_mut(), &misfit);
        refused(&learner, "shape") >= 1.0
    });
    assert_still_learning(&learner);
    drop(peer);
    stop(fleet);
}
