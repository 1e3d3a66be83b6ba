//! The transport conformance suite: the same generic checks run against the `mem`, `shm`
//! (iceoryx2) and `zenoh` backends. Each backend gets a fresh, unique namespace (service prefix,
//! key prefix, TCP port) per test so the tests run in parallel.

use pickfleet_common::transport::{
    ActorTransport, LearnerTransport, PeerEvent, TransportFactory, TransportMetrics,
};
use pickfleet_common::wire::{Message, synthetic};
use pickfleet_tests::{ChildGuard, unique_name};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const SIDE: u32 = 16;
const STEPS: usize = 4;
const WAIT: Duration = Duration::from_secs(20);

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Backend {
    Mem,
    Shm,
    Zenoh,
}

/// One test's transport set-up: the `--set` overrides (shared with child processes) and the
/// factory built from them.
struct Setup {
    backend: Backend,
    overrides: Vec<String>,
    factory: TransportFactory,
}

impl Setup {
    fn new(backend: Backend, extra: &[&str]) -> Self {
        let name = unique_name("conformance");
        let mut overrides: Vec<String> = vec![
            format!("transport.backend={}", format!("{backend:?}").to_lowercase()),
            "transport.max_actors=4".into(),
            "transport.trajectory_queue=4".into(),
            "transport.max_weights_bytes=72000000".into(),
            "transport.send_timeout_ms=20000".into(),
            "transport.shm.liveness_poll_ms=20".into(),
            format!("transport.shm.service_prefix=pickfleet/test/{name}"),
            format!("transport.zenoh.key_prefix=pickfleet/test/{name}"),
        ];
        if backend == Backend::Zenoh {
            let port =
                std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
            let endpoint = format!("[\"tcp/127.0.0.1:{port}\"]");
            overrides.push(format!("transport.zenoh.listen={endpoint}"));
            overrides.push(format!("transport.zenoh.connect={endpoint}"));
        }
        overrides.extend(extra.iter().map(|s| s.to_string()));
        let config =
            pickfleet_common::config::load_str("", "test", &overrides).expect("test config");
        let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
        Self { backend, overrides, factory }
    }

    fn learner(&self) -> Box<dyn LearnerTransport> {
        self.factory.learner().expect("learner endpoint")
    }

    fn actor(&self, id: u32) -> Box<dyn ActorTransport> {
        self.factory.actor(id).expect("actor endpoint")
    }

    /// An actor that sends `chunks` chunks and stays alive until killed: a child process for
    /// shm and zenoh, a thread for mem (where "killed" means its endpoint vanishes unannounced).
    fn spawn_publisher(&self, id: u32, chunks: u64) -> Publisher {
        if self.backend == Backend::Mem {
            let mut actor = self.actor(id);
            let (kill_tx, kill_rx) = std::sync::mpsc::channel::<()>();
            let thread = std::thread::spawn(move || {
                for seq in 0..chunks {
                    actor
                        .send_trajectory(&synthetic::trajectory(id, seq, SIDE, STEPS))
                        .expect("send");
                }
                let _ = kill_rx.recv();
                drop(actor);
            });
            return Publisher::Thread(Some((kill_tx, thread)));
        }
        let mut command = Command::new(env!("CARGO_BIN_EXE_transport-peer"));
        command.args(["actor", &id.to_string(), &chunks.to_string()]).stdout(Stdio::piped());
        for o in &self.overrides {
            command.args(["--set", o]);
        }
        let mut child = ChildGuard::spawn(&mut command).expect("spawn transport-peer");
        let stdout = child.0.stdout.take().expect("piped stdout");
        Publisher::Process(child, BufReader::new(stdout))
    }
}

enum Publisher {
    Thread(Option<(std::sync::mpsc::Sender<()>, std::thread::JoinHandle<()>)>),
    Process(ChildGuard, BufReader<std::process::ChildStdout>),
}

impl Publisher {
    /// Waits until the publisher says it sent everything (process only; threads send before
    /// the learner reads, which the receive loop covers).
    fn wait_sent(&mut self) {
        if let Publisher::Process(_, stdout) = self {
            let mut line = String::new();
            stdout.read_line(&mut line).expect("read transport-peer stdout");
            assert!(line.starts_with("sent"), "transport-peer said {line:?}");
        }
    }

    /// SIGKILL (process) or an unannounced drop (thread); the process is reaped.
    fn kill(&mut self) {
        match self {
            Publisher::Thread(handle) => {
                if let Some((tx, thread)) = handle.take() {
                    drop(tx);
                    thread.join().expect("publisher thread");
                }
            }
            Publisher::Process(child, _) => {
                child.0.kill().expect("kill transport-peer");
                child.0.wait().expect("reap transport-peer");
            }
        }
    }
}

fn wait_for_event(learner: &mut dyn LearnerTransport, wanted: PeerEvent) {
    let deadline = Instant::now() + WAIT;
    loop {
        if learner.poll_peers().expect("poll peers").contains(&wanted) {
            return;
        }
        assert!(Instant::now() < deadline, "no {wanted:?} within {WAIT:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

// ---- the suite -------------------------------------------------------------------------------

/// Three actors send 15 chunks each, concurrently; the learner gets all 45, each actor's in
/// order and intact.
fn per_publisher_order_is_kept(backend: Backend) {
    let setup = Setup::new(backend, &[]);
    let mut learner = setup.learner();
    let senders: Vec<_> = (0..3u32)
        .map(|id| {
            let mut actor = setup.actor(id);
            std::thread::spawn(move || {
                for seq in 0..15 {
                    actor
                        .send_trajectory(&synthetic::trajectory(id, seq, SIDE, STEPS))
                        .expect("send");
                }
                actor
            })
        })
        .collect();
    let mut next = [0u64; 3];
    let deadline = Instant::now() + WAIT;
    while next.iter().sum::<u64>() < 45 {
        assert!(Instant::now() < deadline, "only {next:?} chunks within {WAIT:?}");
        if let Some(chunk) = learner.recv_trajectory(Duration::from_millis(200)).expect("receive") {
            let id = chunk.actor_id as usize;
            assert_eq!(chunk.policy_version, next[id], "actor {id}: out of order");
            assert_eq!(chunk, synthetic::trajectory(chunk.actor_id, next[id], SIDE, STEPS));
            next[id] += 1;
        }
    }
    let _actors: Vec<_> = senders.into_iter().map(|t| t.join().expect("sender")).collect();
}

/// A queue of 4 per actor, two actors sending 25 chunks each to a learner that starts late and
/// reads slowly: the senders block, and every chunk arrives.
fn nothing_lost_under_back_pressure(backend: Backend) {
    let setup = Setup::new(backend, &["transport.trajectory_queue=2", "transport.max_actors=2"]);
    let mut learner = setup.learner();
    let senders: Vec<_> = (0..2u32)
        .map(|id| {
            let mut actor = setup.actor(id);
            std::thread::spawn(move || {
                for seq in 0..25 {
                    actor
                        .send_trajectory(&synthetic::trajectory(id, seq, SIDE, STEPS))
                        .expect("send");
                }
                actor
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let mut next = [0u64; 2];
    let deadline = Instant::now() + WAIT;
    while next.iter().sum::<u64>() < 50 {
        assert!(Instant::now() < deadline, "only {next:?} chunks within {WAIT:?}");
        if let Some(chunk) = learner.recv_trajectory(Duration::from_millis(200)).expect("receive") {
            let id = chunk.actor_id as usize;
            assert_eq!(chunk.policy_version, next[id], "actor {id}: a chunk was lost or reordered");
            next[id] += 1;
            if next.iter().sum::<u64>() % 10 == 0 {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
    let _actors: Vec<_> = senders.into_iter().map(|t| t.join().expect("sender")).collect();
    assert!(
        learner.recv_trajectory(Duration::from_millis(100)).expect("receive").is_none(),
        "duplicates"
    );
}

/// Two actors that always have a chunk ready, and a learner slower than both: each actor gets
/// a fair part of what the learner takes (neither waits while the other is served).
fn busy_actors_share_a_slow_learner_fairly(backend: Backend) {
    let setup = Setup::new(backend, &["transport.trajectory_queue=2", "transport.max_actors=2"]);
    let mut learner = setup.learner();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let senders: Vec<_> = (0..2u32)
        .map(|id| {
            let mut actor = setup.actor(id);
            let stop = std::sync::Arc::clone(&stop);
            std::thread::spawn(move || {
                let mut seq = 0;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let chunk = synthetic::trajectory(id, seq, SIDE, STEPS);
                    if actor.send_trajectory(&chunk).is_ok() {
                        seq += 1;
                    }
                }
            })
        })
        .collect();
    let mut taken = [0u32; 2];
    let deadline = Instant::now() + WAIT;
    // Let both actors connect and fill their queues before counting.
    while taken.contains(&0) {
        assert!(Instant::now() < deadline, "both actors never got through: {taken:?}");
        if let Some(chunk) = learner.recv_trajectory(Duration::from_millis(200)).expect("receive") {
            taken[chunk.actor_id as usize] += 1;
        }
    }
    taken = [0; 2];
    while taken.iter().sum::<u32>() < 40 {
        assert!(Instant::now() < deadline, "only {taken:?} chunks within {WAIT:?}");
        if let Some(chunk) = learner.recv_trajectory(Duration::from_millis(200)).expect("receive") {
            taken[chunk.actor_id as usize] += 1;
            std::thread::sleep(Duration::from_millis(10)); // the learner's update
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    while learner.recv_trajectory(Duration::from_millis(50)).expect("receive").is_some() {}
    for sender in senders {
        sender.join().expect("sender");
    }
    assert!(taken.iter().all(|&n| n >= 10), "unfair: chunks taken per actor {taken:?}");
}

/// Weights published before an actor exists reach it at once; a newer version follows.
fn late_joiner_gets_latest_weights(backend: Backend) {
    let setup = Setup::new(backend, &[]);
    let mut learner = setup.learner();
    learner.publish_weights(&synthetic::weights(1, 4096)).expect("publish v1");
    learner.publish_weights(&synthetic::weights(2, 4096)).expect("publish v2");
    let mut actor = setup.actor(9);
    let start = Instant::now();
    let mut got = None;
    while got.is_none() && start.elapsed() < WAIT {
        let _ = learner.poll_peers();
        let _ = learner.recv_trajectory(Duration::from_millis(10));
        got = actor.recv_weights(None, Duration::from_millis(100)).expect("receive weights");
    }
    let got = got.expect("the late joiner received weights");
    assert_eq!(got, synthetic::weights(2, 4096), "the latest version, intact");
    learner.publish_weights(&synthetic::weights(3, 4096)).expect("publish v3");
    let next = actor.recv_weights(Some(2), WAIT).expect("receive").expect("v3 arrives");
    assert_eq!(next.version(), 3);
    assert!(actor.recv_weights(Some(3), Duration::from_millis(200)).expect("receive").is_none());
}

/// A 64 MB weights message reaches two actors intact, read in place.
fn large_weights_reach_every_actor(backend: Backend) {
    let setup = Setup::new(backend, &[]);
    let mut learner = setup.learner();
    let mut actors: Vec<_> = (0..2).map(|id| setup.actor(id)).collect();
    let weights = synthetic::weights(5, 64 << 20);
    learner.publish_weights(&weights).expect("publish 64 MB");
    for actor in &mut actors {
        let mut checked = false;
        let version = actor
            .recv_weights_with(None, WAIT, &mut |view| {
                checked = view.hash == weights.hash() && view.data == weights.data();
            })
            .expect("receive")
            .expect("64 MB weights arrive");
        assert_eq!(version, 5);
        assert!(checked, "64 MB weights differ");
    }
}

/// A publisher process killed with SIGKILL is reported as gone.
fn killed_publisher_is_reported_gone(backend: Backend) {
    let setup = Setup::new(backend, &[]);
    let mut learner = setup.learner();
    let mut publisher = setup.spawn_publisher(7, 2);
    for seq in 0..2 {
        let chunk = learner.recv_trajectory(WAIT).expect("receive").expect("chunk from the peer");
        assert_eq!(chunk, synthetic::trajectory(7, seq, SIDE, STEPS));
    }
    publisher.wait_sent();
    wait_for_event(learner.as_mut(), PeerEvent::Joined(7));
    publisher.kill();
    wait_for_event(learner.as_mut(), PeerEvent::Left(7));
}

/// Garbage, a flipped byte and a cut frame are refused and counted; the good frame after them
/// arrives.
fn corrupted_bytes_are_refused_and_counted(backend: Backend) {
    let setup = Setup::new(backend, &[]);
    let mut learner = setup.learner();
    let mut actor = setup.actor(2);
    let good = synthetic::trajectory(2, 0, SIDE, STEPS);
    let sent = good.clone();
    let sender = std::thread::spawn(move || {
        let frame = Message::Trajectory(&sent).encode().expect("encode");
        let mut flipped = frame.clone();
        flipped[frame.len() / 2] ^= 0x10;
        let wrong_kind = Message::Weights(&synthetic::weights(1, 64)).encode().expect("encode");
        actor.send_frame(b"definitely not a pickfleet frame").expect("send garbage");
        actor.send_frame(&flipped).expect("send flipped");
        actor.send_frame(&frame[..frame.len() - 9]).expect("send cut");
        actor.send_frame(&wrong_kind).expect("send wrong kind");
        actor.send_trajectory(&sent).expect("send good");
        actor
    });
    let chunk = learner.recv_trajectory(WAIT).expect("receive").expect("the good frame arrives");
    assert_eq!(chunk, good);
    let _actor = sender.join().expect("sender");
    assert_eq!(setup.factory.metrics().decode_errors_total(), 4, "four frames refused and counted");
}

macro_rules! conformance {
    ($module:ident, $backend:expr) => {
        mod $module {
            use super::*;
            #[test]
            fn per_publisher_order_is_kept() {
                super::per_publisher_order_is_kept($backend);
            }
            #[test]
            fn nothing_lost_under_back_pressure() {
                super::nothing_lost_under_back_pressure($backend);
            }
            #[test]
            fn busy_actors_share_a_slow_learner_fairly() {
                super::busy_actors_share_a_slow_learner_fairly($backend);
            }
            #[test]
            fn late_joiner_gets_latest_weights() {
                super::late_joiner_gets_latest_weights($backend);
            }
            #[test]
            fn large_weights_reach_every_actor() {
                super::large_weights_reach_every_actor($backend);
            }
            #[test]
            fn killed_publisher_is_reported_gone() {
                super::killed_publisher_is_reported_gone($backend);
            }
            #[test]
            fn corrupted_bytes_are_refused_and_counted() {
                super::corrupted_bytes_are_refused_and_counted($backend);
            }
        }
    };
}

conformance!(mem, Backend::Mem);
conformance!(shm, Backend::Shm);
conformance!(zenoh, Backend::Zenoh);
