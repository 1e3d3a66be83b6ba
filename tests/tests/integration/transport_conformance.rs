//! The transport conformance suite (`pickfleet_transport_conformance`) run against the `mem`,
//! `shm` (iceoryx2) and `zenoh` backends. Each check gets a fresh, unique namespace (service
//! prefix, key prefix, TCP port) so the checks run in parallel; publishers that must die as a
//! process does are `transport-peer` child processes.

use pickfleet_tests::{ChildGuard, unique_name};
use pickfleet_transport::wire::synthetic;
use pickfleet_transport::{ActorTransport, LearnerTransport, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use pickfleet_transport_conformance::{self as conformance, Namespace, Publisher, SUITE_SETTINGS};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Backend {
    Mem,
    Shm,
    Zenoh,
}

/// One check's transport set-up: the `--set` overrides (shared with child processes) and the
/// factory built from them.
struct Setup {
    backend: Backend,
    overrides: Vec<String>,
    factory: TransportFactory,
}

impl conformance::Backend for Backend {
    fn open(&self, extra: &[&str]) -> Box<dyn Namespace> {
        let backend = *self;
        let name = unique_name("conformance");
        // Only the transport matters here: no fleet whose size the queue limits must fit.
        let mut overrides: Vec<String> = vec![
            format!("transport.backend={}", format!("{backend:?}").to_lowercase()),
            "fleet.actors=1".into(),
            "fleet.evaluators=0".into(),
        ];
        overrides.extend(SUITE_SETTINGS.iter().map(|s| s.to_string()));
        overrides.push(format!("transport.shm.service_prefix=pickfleet/test/{name}"));
        overrides.push(format!("transport.zenoh.key_prefix=pickfleet/test/{name}"));
        if backend == Backend::Zenoh {
            let port =
                std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
            let endpoint = format!("[\"tcp/127.0.0.1:{port}\"]");
            overrides.push(format!("transport.zenoh.listen={endpoint}"));
            overrides.push(format!("transport.zenoh.connect={endpoint}"));
        }
        overrides.extend(extra.iter().map(|s| s.to_string()));
        let config = pickfleet_config::load_str("", "test", &overrides).expect("test config");
        let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
        Box::new(Setup { backend, overrides, factory })
    }
}

impl Namespace for Setup {
    fn learner(&self) -> Box<dyn LearnerTransport> {
        self.factory.learner().expect("learner endpoint")
    }

    fn actor(&self, id: u32) -> Box<dyn ActorTransport> {
        self.factory.actor(id).expect("actor endpoint")
    }

    /// A child process for shm and zenoh, a thread for mem (where "killed" means its endpoint
    /// vanishes unannounced).
    fn spawn_publisher(&self, id: u32, chunks: u64) -> Box<dyn Publisher> {
        if self.backend == Backend::Mem {
            let mut actor = self.actor(id);
            let (kill_tx, kill_rx) = std::sync::mpsc::channel::<()>();
            let thread = std::thread::spawn(move || {
                for seq in 0..chunks {
                    let chunk =
                        synthetic::trajectory(id, seq, conformance::SIDE, conformance::STEPS);
                    actor.send_trajectory(&chunk).expect("send");
                }
                let _ = kill_rx.recv();
                drop(actor);
            });
            return Box::new(ThreadPublisher(Some((kill_tx, thread))));
        }
        let mut command = Command::new(env!("CARGO_BIN_EXE_transport-peer"));
        command.args(["actor", &id.to_string(), &chunks.to_string()]).stdout(Stdio::piped());
        for o in &self.overrides {
            command.args(["--set", o]);
        }
        let mut child = ChildGuard::spawn(&mut command).expect("spawn transport-peer");
        let stdout = child.0.stdout.take().expect("piped stdout");
        Box::new(ProcessPublisher(child, BufReader::new(stdout)))
    }

    fn metrics(&self) -> &TransportMetrics {
        self.factory.metrics()
    }
}

/// An in-process publisher (mem).
struct ThreadPublisher(Option<(std::sync::mpsc::Sender<()>, std::thread::JoinHandle<()>)>);

impl Publisher for ThreadPublisher {
    /// Threads send before the learner reads, which the receive loop covers.
    fn wait_sent(&mut self) {}

    fn kill(&mut self) {
        if let Some((tx, thread)) = self.0.take() {
            drop(tx);
            thread.join().expect("publisher thread");
        }
    }
}

/// A `transport-peer` child process (shm, zenoh).
struct ProcessPublisher(ChildGuard, BufReader<std::process::ChildStdout>);

impl Publisher for ProcessPublisher {
    fn wait_sent(&mut self) {
        let mut line = String::new();
        self.1.read_line(&mut line).expect("read transport-peer stdout");
        assert!(line.starts_with("sent"), "transport-peer said {line:?}");
    }

    fn kill(&mut self) {
        self.0.0.kill().expect("kill transport-peer");
        self.0.0.wait().expect("reap transport-peer");
    }
}

pickfleet_transport_conformance::conformance_tests!(mem, &super::Backend::Mem);
pickfleet_transport_conformance::conformance_tests!(shm, &super::Backend::Shm);
pickfleet_transport_conformance::conformance_tests!(zenoh, &super::Backend::Zenoh);
