//! One actor speaking for another over mutual TLS: a peer holding `actor-3`'s certificate puts,
//! on its own key `traj/3` (the only one the access list lets it put on), a Hello claiming id 0
//! with another CODs hash and chunks claiming actor 0. The learner binds a frame's id to the key
//! it arrived on, and so through the access list to the certificate: every forgery is dropped
//! and counted in `pickfleet_transport_refused_total{reason="identity"}`, and actor 0 keeps its
//! place, running and training.

use crate::fleet_support::{
    fleet_overrides, fleet_spec, free_port, launch_args, toml_str, wait_until,
};
use pickfleet_tests::{Fleet, pickfleet, process_alive, scrape};
use pickfleet_transport::wire::{Message, synthetic};
use pickfleet_transport::{ActorTransport, TransportError, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use std::time::Duration;

const MINUTE: Duration = Duration::from_secs(60);
/// Forged Hellos, and as many forged chunks, the peer sends.
const FORGERIES: u32 = 10;

fn certs(args: &[&str]) {
    let out = pickfleet(&[&["certs"], args].concat());
    assert!(out.status.success(), "certs {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn send(peer: &mut dyn ActorTransport, frame: &[u8]) {
    match peer.send_frame(frame) {
        Ok(()) | Err(TransportError::SendTimeout { .. }) => {}
        Err(e) => panic!("send: {e:?}"),
    }
}

#[test]
fn a_peer_with_another_actors_certificate_cannot_speak_for_actor_0() {
    let dir = tempfile::tempdir().expect("tempdir");
    let certs_dir = dir.path().join("certs");
    let at = certs_dir.to_str().expect("utf-8 path");
    certs(&["init", "--dir", at]);
    certs(&["issue", "learner", "--dir", at, "--host", "127.0.0.1"]);
    certs(&["issue", "actor-0", "--dir", at]);
    certs(&["issue", "actor-3", "--dir", at]);
    let file = |name: &str| toml_str(&certs_dir.join(name).display().to_string());
    let endpoint = format!("[\"tls/127.0.0.1:{}\"]", free_port());
    let extra = vec![
        "learner.total_env_steps=0".to_string(),
        format!("transport.zenoh.listen={endpoint}"),
        format!("transport.zenoh.connect={endpoint}"),
        format!("transport.zenoh.tls.root_ca={}", file("ca.pem")),
        format!("transport.zenoh.tls.certificate={}", file("{name}.pem")),
        format!("transport.zenoh.tls.private_key={}", file("{name}.key")),
    ];
    let args = launch_args(dir.path(), "zenoh", 1, &extra);
    let fleet = Fleet::start(&args);
    let learner = fleet.metrics_url("learner", MINUTE);
    let actor = fleet.metrics_url("actor 0", MINUTE);
    wait_until("first updates", 2 * MINUTE, || {
        scrape(&learner, "pickfleet_learner_updates_total") >= 1.0
    });
    let actor_pid = fleet.pid_of("actor-0").expect("actor 0's pid in the launch log");

    // The forger: this test process, as actor 3 with actor 3's certificate.
    let smoke = pickfleet_tests::repo_root().join("config/smoke.toml");
    let config = pickfleet_config::load(Some(&smoke), &fleet_overrides(&args, "zenoh"))
        .expect("the fleet's config");
    let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
    let mut forger = factory.actor(3).expect("actor 3's endpoint");
    forger.recv_weights(None, MINUTE).expect("receive weights").expect("the learner's weights");
    let mut claim = fleet_spec(&config, &dir.path().join("cods-untrained.safetensors"));
    claim.cods_sha256 = "0".repeat(64);
    let hello = Message::Hello(&synthetic::hello(0, claim)).encode().expect("encode");
    let side = config.sim.camera.resolution as u32;
    for seq in 0..u64::from(FORGERIES) {
        send(forger.as_mut(), &hello);
        let chunk = synthetic::trajectory(0, seq, side, 2);
        send(forger.as_mut(), &Message::Trajectory(&chunk).encode().expect("encode"));
        std::thread::sleep(Duration::from_millis(100));
    }
    let identity = "pickfleet_transport_refused_total{reason=\"identity\"}";
    wait_until("every forgery to be counted", MINUTE, || {
        scrape(&learner, identity) >= f64::from(2 * FORGERIES)
    });
    assert_eq!(scrape(&learner, identity), f64::from(2 * FORGERIES), "counted twice");
    assert_eq!(
        scrape(&learner, "pickfleet_transport_refused_total{reason=\"cods\"}"),
        0.0,
        "the forged Hello was judged as actor 0's"
    );

    // Actor 0 keeps its place: the same process, stepping on newer weights.
    let (steps, version) = (
        scrape(&actor, "pickfleet_actor_env_steps_total"),
        scrape(&learner, "pickfleet_learner_weight_version"),
    );
    wait_until("actor 0 to step on newer weights", 2 * MINUTE, || {
        scrape(&actor, "pickfleet_actor_env_steps_total") > steps
            && scrape(&learner, "pickfleet_learner_weight_version") > version
    });
    assert!(process_alive(actor_pid), "actor 0 (pid {actor_pid}) is gone");
    assert_eq!(fleet.pid_of("actor-0"), Some(actor_pid), "actor 0 was restarted");
    let log = fleet.log();
    assert!(
        log.iter().all(|l| !l.contains("refused by the learner") && !l.contains("panicked")),
        "{}",
        log.join("\n")
    );
    drop(forger);
    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success(), "launch did not stop cleanly after Ctrl-C: {status}");
}
