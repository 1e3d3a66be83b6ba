//! pickfleet-transport-conformance: the transport conformance suite, the checks every backend
//! must pass — a test-support crate (a dev-dependency), so that a new backend runs exactly the
//! checks `mem`, `shm` and `zenoh` run. A backend's test harness
//! implements [`Backend`] (a fresh, isolated namespace per check: service prefix, key prefix,
//! port) and calls [`conformance_tests!`](crate::conformance_tests), which makes one `#[test]`
//! per check. The checks panic on failure, as tests do.
//!
//! ```ignore
//! struct MyBackend;
//! impl pickfleet_transport_conformance::Backend for MyBackend { /* … */ }
//! pickfleet_transport_conformance::conformance_tests!(my_backend, &MyBackend);
//! ```

use pickfleet_transport::wire::{Command, Control, Message, synthetic};
use pickfleet_transport::{
    ActorTransport, Incoming, LearnerTransport, PeerEvent, TransportMetrics,
};
use std::time::{Duration, Instant};

/// Side of the synthetic images (pixels).
pub const SIDE: u32 = 16;
/// Steps per synthetic chunk.
pub const STEPS: usize = 4;
/// How long any one wait of a check may take.
pub const WAIT: Duration = Duration::from_secs(20);

/// The `--set` overrides every namespace starts from; a check's own come after them.
pub const SUITE_SETTINGS: &[&str] = &[
    "transport.max_actors=4",
    "transport.trajectory_queue=4",
    "transport.max_weights_bytes=72000000",
    "transport.send_timeout_ms=20000",
    "transport.shm.liveness_poll_ms=20",
];

/// A backend under test.
pub trait Backend {
    /// A fresh namespace that no other check shares, configured by [`SUITE_SETTINGS`] and then
    /// `overrides` (`--set` syntax).
    fn open(&self, overrides: &[&str]) -> Box<dyn Namespace>;
}

/// One check's endpoints.
pub trait Namespace {
    /// The learner's end.
    fn learner(&self) -> Box<dyn LearnerTransport>;
    /// Actor `id`'s end.
    fn actor(&self, id: u32) -> Box<dyn ActorTransport>;
    /// An actor that sends `chunks` synthetic chunks (`synthetic::trajectory(id, seq, SIDE,
    /// STEPS)`) and stays alive until killed: another process where the backend crosses
    /// processes (its death must be noticed), a thread in-process.
    fn spawn_publisher(&self, id: u32, chunks: u64) -> Box<dyn Publisher>;
    /// The counters of the endpoints this namespace made.
    fn metrics(&self) -> &TransportMetrics;
}

/// A publisher started by [`Namespace::spawn_publisher`].
pub trait Publisher {
    /// Returns once everything was sent (at once where sending precedes reading anyway).
    fn wait_sent(&mut self);
    /// Ends it without a goodbye (SIGKILL, or an endpoint dropped unannounced); reaps it.
    fn kill(&mut self);
}

/// Polls the learner's peer events until `wanted` comes (at most [`WAIT`]).
pub fn wait_for_event(learner: &mut dyn LearnerTransport, wanted: PeerEvent) {
    let deadline = Instant::now() + WAIT;
    loop {
        if learner.poll_peers().expect("poll peers").contains(&wanted) {
            return;
        }
        assert!(Instant::now() < deadline, "no {wanted:?} within {WAIT:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Three actors send 15 chunks each, concurrently; the learner gets all 45, each actor's in
/// order and intact.
pub fn per_publisher_order_is_kept(backend: &dyn Backend) {
    let setup = backend.open(&[]);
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
pub fn nothing_lost_under_back_pressure(backend: &dyn Backend) {
    let setup = backend.open(&["transport.trajectory_queue=2", "transport.max_actors=2"]);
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
pub fn busy_actors_share_a_slow_learner_fairly(backend: &dyn Backend) {
    let setup = backend.open(&["transport.trajectory_queue=2", "transport.max_actors=2"]);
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
pub fn late_joiner_gets_latest_weights(backend: &dyn Backend) {
    let setup = backend.open(&[]);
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
pub fn large_weights_reach_every_actor(backend: &dyn Backend) {
    let setup = backend.open(&[]);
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

/// A publisher process killed with SIGKILL is reported as gone (its id inside the suite's
/// `transport.max_actors`: a learner may refuse ids beyond it before reading them).
pub fn killed_publisher_is_reported_gone(backend: &dyn Backend) {
    let setup = backend.open(&[]);
    let mut learner = setup.learner();
    let mut publisher = setup.spawn_publisher(3, 2);
    for seq in 0..2 {
        let chunk = learner.recv_trajectory(WAIT).expect("receive").expect("chunk from the peer");
        assert_eq!(chunk, synthetic::trajectory(3, seq, SIDE, STEPS));
    }
    publisher.wait_sent();
    wait_for_event(learner.as_mut(), PeerEvent::Joined(3));
    publisher.kill();
    wait_for_event(learner.as_mut(), PeerEvent::Left(3));
}

/// Garbage, a flipped byte and a cut frame are refused and counted; the good frame after them
/// arrives.
pub fn corrupted_bytes_are_refused_and_counted(backend: &dyn Backend) {
    let setup = backend.open(&[]);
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
    assert_eq!(setup.metrics().decode_errors_total(), 4, "four frames refused and counted");
}

/// The handshake's messages: an actor's Hello reaches the learner ahead of the chunk sent after
/// it, a Hello of another format version is refused and counted but names its sender, and the
/// learner's answers reach the actor they are addressed to and no other.
pub fn hellos_and_answers_reach_their_peer(backend: &dyn Backend) {
    let setup = backend.open(&[]);
    let mut learner = setup.learner();
    let mut first = setup.actor(1);
    let mut second = setup.actor(2);
    let hello = synthetic::hello(1, synthetic::peer_spec(SIDE, "spec", "cods"));
    let sent = hello.clone();
    let sender = std::thread::spawn(move || {
        first.send_hello(&sent).expect("send hello");
        first.send_trajectory(&synthetic::trajectory(1, 0, SIDE, STEPS)).expect("send chunk");
        first.send_frame(&synthetic::hello_frame_of_version(&sent, 0)).expect("send old hello");
        first
    });
    let mut arrivals = Vec::new();
    let deadline = Instant::now() + WAIT;
    while arrivals.len() < 3 {
        assert!(Instant::now() < deadline, "only {arrivals:?} within {WAIT:?}");
        learner
            .recv_with(Duration::from_millis(200), &mut |incoming| {
                arrivals.push(match incoming {
                    Incoming::Hello(h) => format!("hello {} {}", h.id, h == hello),
                    Incoming::Chunk(view) => format!("chunk {}", view.actor_id),
                    Incoming::OtherVersion { actor, version } => format!("v{version} {actor}"),
                })
            })
            .expect("receive");
    }
    assert_eq!(arrivals, ["hello 1 true", "chunk 1", "v0 1"]);
    assert_eq!(setup.metrics().decode_errors_total(), 1, "the old Hello is counted");
    let mut first = sender.join().expect("sender");

    // Answers: sent again until they arrive (a new actor's subscription may still be on its
    // way to the learner, and answers are never waited for).
    let answer = |learner: &mut dyn LearnerTransport,
                  actor: &mut dyn ActorTransport,
                  c: &Control| {
        let deadline = Instant::now() + WAIT;
        loop {
            learner.send_control(c).expect("send control");
            if let Some(got) = actor.recv_control(Duration::from_millis(100)).expect("receive") {
                return got;
            }
            assert!(Instant::now() < deadline, "{c:?} did not arrive within {WAIT:?}");
        }
    };
    let accepted = Control { to: 1, command: Command::Accepted };
    assert_eq!(answer(learner.as_mut(), first.as_mut(), &accepted), accepted);
    let refused = Control {
        to: 2,
        command: Command::Refused { reason: "cods".into(), detail: "another file".into() },
    };
    assert_eq!(answer(learner.as_mut(), second.as_mut(), &refused), refused);
    // Actor 1 saw none of actor 2's answers (only repeats of its own, if any).
    while let Some(got) = first.recv_control(Duration::from_millis(200)).expect("receive") {
        assert_eq!(got, accepted, "actor 1 got a message for another actor");
    }
}

/// One `#[test]` per check of the suite, in module `$module`, against `$backend` (an expression
/// giving a `&dyn Backend`).
#[macro_export]
macro_rules! conformance_tests {
    ($module:ident, $backend:expr) => {
        mod $module {
            use $crate as suite;
            #[test]
            fn per_publisher_order_is_kept() {
                suite::per_publisher_order_is_kept($backend);
            }
            #[test]
            fn nothing_lost_under_back_pressure() {
                suite::nothing_lost_under_back_pressure($backend);
            }
            #[test]
            fn busy_actors_share_a_slow_learner_fairly() {
                suite::busy_actors_share_a_slow_learner_fairly($backend);
            }
            #[test]
            fn late_joiner_gets_latest_weights() {
                suite::late_joiner_gets_latest_weights($backend);
            }
            #[test]
            fn large_weights_reach_every_actor() {
                suite::large_weights_reach_every_actor($backend);
            }
            #[test]
            fn killed_publisher_is_reported_gone() {
                suite::killed_publisher_is_reported_gone($backend);
            }
            #[test]
            fn corrupted_bytes_are_refused_and_counted() {
                suite::corrupted_bytes_are_refused_and_counted($backend);
            }
            #[test]
            fn hellos_and_answers_reach_their_peer() {
                suite::hellos_and_answers_reach_their_peer($backend);
            }
        }
    };
}
