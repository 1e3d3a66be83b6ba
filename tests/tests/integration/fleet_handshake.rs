//! Bad peers against a real fleet (the handshake): an actor process with another
//! camera resolution, one with another CODs weights file, a process speaking an older wire
//! format, chunks from a peer that never said Hello, wrong-sized chunks from one that did. Each
//! is refused or dropped and counted in `pickfleet_transport_refused_total{reason}`, the refused
//! processes exit with code 3, and the learner keeps updating.

use crate::fleet_support::{launch_args, toml_str};
use pickfleet_tests::{ChildGuard, Fleet, pickfleet_command, scrape};
use pickfleet_transport::wire::{Command, Message, synthetic};
use pickfleet_transport::{ActorTransport, TransportError, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use std::path::Path;
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

const MINUTE: Duration = Duration::from_secs(60);

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < deadline, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The `--set` overrides of a `launch` argument list (what its children get), plus the
/// backend that `--transport shm` stands for.
fn fleet_overrides(args: &[String]) -> Vec<String> {
    let mut sets: Vec<String> =
        args.windows(2).filter(|w| w[0] == "--set").map(|w| w[1].clone()).collect();
    sets.push("transport.backend=\"shm\"".into());
    sets
}

/// A one-actor shm fleet that trains until stopped, and its learner's metrics URL once it has
/// updated.
fn training_fleet(dir: &Path) -> (Fleet, Vec<String>, String) {
    let args = launch_args(dir, "shm", 1, &["learner.total_env_steps=0".to_string()]);
    let fleet = Fleet::start(&args);
    let learner = fleet.metrics_url("learner", MINUTE);
    wait_until("first updates", 2 * MINUTE, || updates(&learner) >= 1.0);
    (fleet, fleet_overrides(&args), learner)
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
fn actors_with_another_resolution_or_cods_file_are_refused_and_not_restarted() {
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

    let logs = [dir.path().join("actor-1.log"), dir.path().join("actor-2.log")];
    let mut actors = [
        hand_started_actor(
            1,
            &sets,
            &[with_cods(&cods), "sim.camera.resolution=48".into()],
            &logs[0],
        ),
        hand_started_actor(2, &sets, &[with_cods(&other)], &logs[1]),
    ];
    for ((actor, log), reason) in actors.iter_mut().zip(&logs).zip(["image_size", "cods"]) {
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
    let spec = pickfleet_nets::PolicySpec::from_config(&config);
    let cods = pickfleet_nets::policy::file_sha256(&dir.path().join("cods-untrained.safetensors"))
        .expect("hash the fleet's CODs file");
    let mut fits = synthetic::peer_spec(side, &spec.sha256(), &cods);
    fits.policy_variant = spec.variant.name().to_string();
    let (map_h, map_w) = config.sim.action_map();
    fits.action_map = (map_h as u32, map_w as u32);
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
