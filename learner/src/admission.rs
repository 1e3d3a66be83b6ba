//! The learner's side of the handshake: who may send chunks. An actor's Hello is
//! compared with the learner's own [`PeerSpec`] (image and action sizes, policy variant and
//! shape hash, CODs SHA-256, environment hash) and its wire format version, and answered with
//! [`Command::Accepted`] or [`Command::Refused`]. A chunk is taken only from an accepted actor
//! and only with the learner's sizes; a chunk from an actor with no accepted Hello (the learner
//! restarted, or the Hello was lost) makes the learner ask it to announce itself
//! ([`Command::Announce`], at most once per [`ANNOUNCE_EVERY`]). Nothing a peer sends reaches
//! the trainer unchecked, and every refusal is counted in
//! `pickfleet_transport_refused_total{reason}` (see [`REFUSAL_REASONS`]).

use pickfleet_config::SimConfig;
use pickfleet_nets::PolicyNet;
use pickfleet_transport::wire::{
    Command, Control, FORMAT_VERSION, Hello, ImageDims, Mismatch, PeerSpec, Role, TrajectoryView,
};
use pickfleet_transport::{Incoming, REFUSAL_REASONS, TransportMetrics};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::{Duration, Instant};

/// How often an actor whose chunks come unannounced is asked for a Hello.
pub const ANNOUNCE_EVERY: Duration = Duration::from_secs(1);

/// The spec every actor of this learner must have: the camera image and environment of `sim`
/// and `policy`'s action map, variant, shape hash and CODs hash.
pub fn learner_spec(policy: &PolicyNet, sim: &SimConfig) -> PeerSpec {
    let resolution = sim.camera.resolution;
    let spec = policy.spec();
    let (h, w) = spec.action_size;
    PeerSpec {
        image: (resolution as u32, resolution as u32),
        action_map: (h as u32, w as u32),
        policy_variant: spec.variant.name().to_string(),
        policy_spec_sha256: spec.sha256(),
        cods_sha256: policy.cods_hash().to_string(),
        env_sha256: sim.env_sha256(),
    }
}

/// What the learner does with one chunk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChunkVerdict {
    /// Train on it.
    Take,
    /// Drop it (counted); send `answer` to its actor if there is one.
    Drop { answer: Option<Control> },
}

/// What the learner does with one message from the trajectory stream ([`Admission::admit`]).
#[derive(Debug)]
pub enum Admitted<'a> {
    /// A chunk to train on, still borrowed from the transport's buffer.
    Chunk(TrajectoryView<'a>),
    /// Nothing to train on; send this to the actor (the answer to its Hello, a refusal, or a
    /// request to announce itself).
    Answer(Control),
    /// A chunk dropped without an answer (counted).
    Dropped,
}

/// Who is accepted, who was refused, and the counters.
#[derive(Debug)]
pub struct Admission {
    expected: PeerSpec,
    dims: ImageDims,
    accepted: BTreeSet<u32>,
    /// Refused actors and why.
    refused: BTreeMap<u32, &'static str>,
    /// When each unannounced actor was last asked for a Hello.
    asked: HashMap<u32, Instant>,
    /// Actors whose wrong-sized chunks were already logged.
    shape_logged: BTreeSet<u32>,
    /// Ids from here up are refused before they enter any of the sets and maps above.
    max_actors: u32,
    metrics: TransportMetrics,
}

impl Admission {
    /// Admission against `expected`, counting into `metrics`.
    pub fn new(expected: PeerSpec, metrics: TransportMetrics) -> Self {
        let dims = ImageDims {
            height: expected.image.0,
            width: expected.image.1,
            map_height: expected.action_map.0,
            map_width: expected.action_map.1,
        };
        Self {
            expected,
            dims,
            accepted: BTreeSet::new(),
            refused: BTreeMap::new(),
            asked: HashMap::new(),
            shape_logged: BTreeSet::new(),
            max_actors: u32::MAX,
            metrics,
        }
    }

    /// Refuses ids of `max_actors` and more (`transport.max_actors`) before they enter any map:
    /// what a peer invents cannot make the learner's state grow. Without it, every `u32` is an
    /// id.
    pub fn with_max_actors(mut self, max_actors: usize) -> Self {
        self.max_actors = u32::try_from(max_actors).unwrap_or(u32::MAX);
        self
    }

    /// True (and counted, `id_range`) when `id` is not one the fleet can have.
    fn out_of_range(&self, id: u32) -> bool {
        let out = id >= self.max_actors;
        if out {
            self.metrics.refused_by_learner("id_range");
        }
        out
    }

    /// Counts into `metrics` from now on (the process's registered families).
    pub fn set_metrics(&mut self, metrics: TransportMetrics) {
        self.metrics = metrics;
    }

    /// The spec actors must have.
    pub fn expected(&self) -> &PeerSpec {
        &self.expected
    }

    /// Actors accepted now.
    pub fn accepted(&self) -> &BTreeSet<u32> {
        &self.accepted
    }

    /// The one rule for everything an actor sends: an id out of range ([`Self::with_max_actors`])
    /// is dropped and counted before anything else, a Hello (or one of another wire version) is
    /// answered, a chunk checked. Every learner of the fleet protocol — the learner process and
    /// the benches standing in for it — goes through here.
    pub fn admit<'a>(&mut self, incoming: Incoming<'a>) -> Admitted<'a> {
        let id = match &incoming {
            Incoming::Chunk(view) => view.actor_id,
            Incoming::Hello(hello) => hello.id,
            Incoming::OtherVersion { actor, .. } => *actor,
        };
        if self.out_of_range(id) {
            return Admitted::Dropped;
        }
        match incoming {
            Incoming::Chunk(view) => match self.chunk(&view) {
                ChunkVerdict::Take => Admitted::Chunk(view),
                ChunkVerdict::Drop { answer: Some(answer) } => Admitted::Answer(answer),
                ChunkVerdict::Drop { answer: None } => Admitted::Dropped,
            },
            Incoming::Hello(hello) => Admitted::Answer(self.hello(&hello)),
            Incoming::OtherVersion { actor, version } => {
                Admitted::Answer(self.other_version(actor, version))
            }
        }
    }

    /// The answer to `hello`; the actor's previous standing is replaced.
    fn hello(&mut self, hello: &Hello) -> Control {
        let id = hello.id;
        let mismatch = if hello.role != Role::Actor {
            Some(Mismatch {
                reason: "policy",
                detail: format!("a {:?} sent an actor's Hello", hello.role),
            })
        } else if hello.format_version != FORMAT_VERSION {
            Some(version_mismatch(hello.format_version))
        } else {
            hello.spec.mismatch(&self.expected)
        };
        match mismatch {
            None => {
                self.accepted.insert(id);
                self.refused.remove(&id);
                self.asked.remove(&id);
                tracing::info!("actor {id} (pid {} on {}) accepted", hello.pid, hello.host);
                Control { to: id, command: Command::Accepted }
            }
            Some(m) => self.refuse(id, &format!("pid {} on {}", hello.pid, hello.host), m),
        }
    }

    /// The answer to a Hello of wire format `version` (which the decoder refused) from `actor`.
    fn other_version(&mut self, actor: u32, version: u16) -> Control {
        self.refuse(actor, "another build", version_mismatch(version))
    }

    fn refuse(&mut self, id: u32, who: &str, m: Mismatch) -> Control {
        debug_assert!(REFUSAL_REASONS.contains(&m.reason));
        self.accepted.remove(&id);
        self.refused.insert(id, m.reason);
        self.metrics.refused_by_learner(m.reason);
        tracing::warn!("refused actor {id} ({who}): {}", m.detail);
        Control { to: id, command: Command::Refused { reason: m.reason.into(), detail: m.detail } }
    }

    /// Whether to train on `chunk`.
    fn chunk(&mut self, chunk: &TrajectoryView<'_>) -> ChunkVerdict {
        let id = chunk.actor_id;
        if !self.accepted.contains(&id) {
            if self.refused.contains_key(&id) {
                self.metrics.refused_by_learner("refused_peer");
                return ChunkVerdict::Drop { answer: None };
            }
            self.metrics.refused_by_learner("unannounced");
            let due = self.asked.get(&id).is_none_or(|at| at.elapsed() >= ANNOUNCE_EVERY);
            if !due {
                return ChunkVerdict::Drop { answer: None };
            }
            self.asked.insert(id, Instant::now());
            tracing::info!("chunks from actor {id} without an accepted Hello: asked it for one");
            return ChunkVerdict::Drop {
                answer: Some(Control { to: id, command: Command::Announce }),
            };
        }
        if chunk.dims != self.dims {
            self.metrics.refused_by_learner("shape");
            if self.shape_logged.insert(id) {
                tracing::warn!(
                    "dropped a chunk of actor {id}: {}, the learner's are {} (further ones are \
                     counted in pickfleet_transport_refused_total{{reason=\"shape\"}})",
                    sizes(&chunk.dims),
                    sizes(&self.dims)
                );
            }
            return ChunkVerdict::Drop { answer: None };
        }
        ChunkVerdict::Take
    }

    /// Actor `id` left: it must announce itself again when it comes back.
    pub fn left(&mut self, id: u32) {
        self.accepted.remove(&id);
        self.refused.remove(&id);
        self.asked.remove(&id);
    }
}

/// `H×W image, h×w action map`.
fn sizes(d: &ImageDims) -> String {
    format!("{}×{} image, {}×{} action map", d.height, d.width, d.map_height, d.map_width)
}

fn version_mismatch(found: u16) -> Mismatch {
    Mismatch {
        reason: "version",
        detail: format!(
            "wire format version {found} there, the learner speaks {FORMAT_VERSION} (run the same \
             pickfleet build on every host)"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pickfleet_transport::wire::{Message, MessageView, decode, synthetic};

    fn view_of(chunk: &pickfleet_transport::wire::TrajectoryChunk) -> Vec<u8> {
        Message::Trajectory(chunk).encode().expect("encode")
    }

    fn verdict(admission: &mut Admission, id: u32, side: u32) -> ChunkVerdict {
        let frame = view_of(&synthetic::trajectory(id, 0, side, 2));
        let MessageView::Trajectory(view) = decode(&frame).expect("decode") else { panic!() };
        admission.chunk(&view)
    }

    #[test]
    fn only_accepted_actors_with_the_learners_sizes_get_through() {
        let metrics = TransportMetrics::unregistered();
        let spec = synthetic::peer_spec(16, "spec", "cods");
        let mut admission = Admission::new(spec.clone(), metrics.clone());

        // Unannounced: dropped, asked for a Hello once per second.
        let ask = Control { to: 1, command: Command::Announce };
        assert_eq!(verdict(&mut admission, 1, 16), ChunkVerdict::Drop { answer: Some(ask) });
        assert_eq!(verdict(&mut admission, 1, 16), ChunkVerdict::Drop { answer: None });
        assert_eq!(metrics.refused_by_learner_total("unannounced"), 2);

        let accepted = admission.hello(&synthetic::hello(1, spec.clone()));
        assert_eq!(accepted.command, Command::Accepted);
        assert_eq!(verdict(&mut admission, 1, 16), ChunkVerdict::Take);
        // An accepted actor's chunk of other sizes is dropped.
        assert_eq!(verdict(&mut admission, 1, 24), ChunkVerdict::Drop { answer: None });
        assert_eq!(metrics.refused_by_learner_total("shape"), 1);

        // Another CODs file: refused, and its chunks dropped without asking again.
        let other = synthetic::hello(2, synthetic::peer_spec(16, "spec", "other"));
        let Command::Refused { reason, detail } = admission.hello(&other).command else {
            panic!("accepted another CODs file")
        };
        assert_eq!(reason, "cods");
        assert!(detail.contains("policy.cods_weights"), "{detail}");
        assert_eq!(verdict(&mut admission, 2, 16), ChunkVerdict::Drop { answer: None });
        assert_eq!(metrics.refused_by_learner_total("refused_peer"), 1);

        // Another environment: refused by name.
        let mut elsewhere = synthetic::peer_spec(16, "spec", "cods");
        elsewhere.env_sha256 = "another-env".into();
        let Command::Refused { reason, .. } =
            admission.hello(&synthetic::hello(2, elsewhere)).command
        else {
            panic!("accepted another environment")
        };
        assert_eq!(reason, "env");
        assert_eq!(metrics.refused_by_learner_total("env"), 1);

        // Another format version, by Hello field or by frame.
        let mut old = synthetic::hello(3, spec.clone());
        old.format_version = 0;
        assert!(matches!(admission.hello(&old).command, Command::Refused { .. }));
        assert!(matches!(admission.other_version(4, 7).command, Command::Refused { .. }));
        assert_eq!(metrics.refused_by_learner_total("version"), 2);

        // An actor that left must announce itself again.
        admission.left(1);
        assert!(matches!(verdict(&mut admission, 1, 16), ChunkVerdict::Drop { answer: Some(_) }));
        // A refused actor that comes back fixed is accepted.
        let fixed = synthetic::hello(2, spec);
        assert_eq!(admission.hello(&fixed).command, Command::Accepted);
        assert_eq!(verdict(&mut admission, 2, 16), ChunkVerdict::Take);
    }

    /// `admit` is the same rule for every kind of message: Hellos answered, chunks checked.
    #[test]
    fn admit_answers_hellos_and_checks_chunks() {
        let metrics = TransportMetrics::unregistered();
        let spec = synthetic::peer_spec(16, "spec", "cods");
        let mut admission = Admission::new(spec.clone(), metrics);
        let frame = view_of(&synthetic::trajectory(5, 0, 16, 2));
        let admit_chunk = |admission: &mut Admission| {
            let MessageView::Trajectory(view) = decode(&frame).expect("decode") else { panic!() };
            match admission.admit(Incoming::Chunk(view)) {
                Admitted::Chunk(view) => format!("chunk {}", view.actor_id),
                Admitted::Answer(c) => format!("answer {:?}", c.command),
                Admitted::Dropped => "dropped".to_string(),
            }
        };
        assert_eq!(admit_chunk(&mut admission), "answer Announce");
        assert_eq!(admit_chunk(&mut admission), "dropped");
        let hello = Incoming::Hello(synthetic::hello(5, spec));
        assert!(matches!(
            admission.admit(hello),
            Admitted::Answer(Control { to: 5, command: Command::Accepted })
        ));
        assert_eq!(admit_chunk(&mut admission), "chunk 5");
        let old = Incoming::OtherVersion { actor: 5, version: 0 };
        assert!(matches!(
            admission.admit(old),
            Admitted::Answer(Control { to: 5, command: Command::Refused { .. } })
        ));
        assert_eq!(admit_chunk(&mut admission), "dropped");
    }

    /// Ids of `transport.max_actors` and up are dropped and counted, and enter no map.
    #[test]
    fn ids_out_of_range_are_dropped_before_any_map() {
        let metrics = TransportMetrics::unregistered();
        let spec = synthetic::peer_spec(16, "spec", "cods");
        let mut admission = Admission::new(spec.clone(), metrics.clone()).with_max_actors(4);
        for id in [4, 1000, u32::MAX] {
            let frame = view_of(&synthetic::trajectory(id, 0, 16, 2));
            let MessageView::Trajectory(view) = decode(&frame).expect("decode") else { panic!() };
            assert!(matches!(admission.admit(Incoming::Chunk(view)), Admitted::Dropped));
            let hello = Incoming::Hello(synthetic::hello(id, spec.clone()));
            assert!(matches!(admission.admit(hello), Admitted::Dropped));
            let old = Incoming::OtherVersion { actor: id, version: 0 };
            assert!(matches!(admission.admit(old), Admitted::Dropped));
        }
        assert_eq!(metrics.refused_by_learner_total("id_range"), 9);
        assert!(admission.accepted.is_empty() && admission.refused.is_empty());
        assert!(admission.asked.is_empty());
        let hello = Incoming::Hello(synthetic::hello(3, spec));
        assert!(matches!(admission.admit(hello), Admitted::Answer(_)));
    }
}
