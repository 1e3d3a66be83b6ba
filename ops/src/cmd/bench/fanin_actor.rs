//! The synthetic actor of `pickfleet bench fanin`: one actor id speaking the real transport
//! (its own endpoint from the [`TransportFactory`]), the real handshake (a Hello, then waiting
//! for the learner's `Accepted`, then for the first weights, as an actor does before it acts),
//! and chunks built the way an actor builds them — every step's observation appended to the
//! pending vectors, then moved into a [`TrajectoryChunk`] — sent at a set rate. It runs as a
//! thread of the bench or as a process of its own (`pickfleet bench fanin-actor`, hidden: the
//! bench starts it), and reports what it sent, how long its sends blocked and how many were
//! late or timed out ([`ActorReport`], one JSON line on stdout for a process).
//!
//! Each chunk carries its send time in `policy_version` (nanoseconds of `CLOCK_MONOTONIC`,
//! one clock for every process of the machine), so the receiver measures send → take latency.

use super::common::{Backend, clock_ns, monotonic_ns, percentile};
use crate::common_args::CommonArgs;
use anyhow::{Context, Result, bail};
use clap::Args;
use pickfleet_transport::wire::{
    Command, FORMAT_VERSION, Hello, ImageDims, PeerSpec, Role, StepRecord, TrajectoryChunk,
};
use pickfleet_transport::{ActorTransport, TransportError, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::time::{Duration, Instant};

/// How long an actor waits for its acceptance and for the first weights.
pub(super) const SETUP_WAIT: Duration = Duration::from_secs(180);
/// After this long without an answer the actor says, once, that it is still waiting.
const WAITING_NOTICE: Duration = Duration::from_secs(30);
/// How long the actor waits for an answer before it sends its Hello again (as a real actor).
const HELLO_AGAIN: Duration = Duration::from_secs(1);
/// The policy hashes every synthetic actor and the bench's learner agree on.
const BENCH_HASH: &str = "fanin-bench";

/// The spec of the synthetic chunks: `side`² images, `side / stride`² action map.
pub(super) fn bench_spec(side: u32, stride: u32) -> PeerSpec {
    let map = (side / stride.max(1)).max(1);
    PeerSpec {
        image: (side, side),
        action_map: (map, map),
        policy_variant: "cods_depth".into(),
        policy_spec_sha256: BENCH_HASH.into(),
        cods_sha256: BENCH_HASH.into(),
        env_sha256: BENCH_HASH.into(),
    }
}

/// What one synthetic actor does.
#[derive(Debug, Clone, Args)]
pub(super) struct Plan {
    /// This actor's id.
    #[arg(long)]
    pub id: u32,
    /// Chunks per second (0 = back to back, as fast as the transport takes them).
    #[arg(long)]
    pub rate: f64,
    /// Seconds of sending, from the first weights.
    #[arg(long)]
    pub secs: f64,
    /// Steps per chunk.
    #[arg(long)]
    pub steps: usize,
}

/// What a synthetic actor reports when it stops sending.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub(super) struct ActorReport {
    pub id: u32,
    /// Chunks the transport took.
    pub sent: u64,
    /// Sends that failed after `transport.send_timeout_ms` (the chunk dropped, as an actor does).
    pub send_timeouts: u64,
    /// Sends that started more than one interval after their slot (the actor fell behind).
    pub late: u64,
    /// Time inside `send_trajectory` (encode, back-pressure), ms.
    pub send_ms_p50: f64,
    pub send_ms_p99: f64,
    /// Bytes of one encoded chunk.
    pub chunk_bytes: usize,
    /// CPU time of the sending phase: this actor's thread, and its whole process (for a
    /// process of its own: with the backend's threads; for a thread: the whole bench), ms.
    pub thread_cpu_ms: f64,
    pub process_cpu_ms: f64,
}

/// One chunk's worth of distinct step observations, from which each chunk is built step by step.
struct Template {
    dims: ImageDims,
    steps: Vec<StepRecord>,
    rgb: Vec<u8>,
    depth: Vec<f32>,
    valid: Vec<bool>,
}

impl Template {
    fn new(actor_id: u32, spec: &PeerSpec, steps: usize) -> Self {
        let dims = ImageDims {
            height: spec.image.0,
            width: spec.image.1,
            map_height: spec.action_map.0,
            map_width: spec.action_map.1,
        };
        let pixels = (dims.height * dims.width) as usize;
        let cells = (dims.map_height * dims.map_width) as usize;
        let mut state = 0x9E37_79B9_7F4A_7C15u64 ^ u64::from(actor_id);
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        let rgb = (0..steps * pixels * 3).map(|_| next() as u8).collect();
        let depth = (0..steps * pixels).map(|_| 0.4 + (next() % 1000) as f32 * 1e-4).collect();
        let valid = (0..steps * cells).map(|_| next() % 5 != 0).collect();
        let records = (0..steps)
            .map(|i| StepRecord {
                episode_id: 0,
                action_x: next() % dims.map_width,
                action_y: next() % dims.map_height,
                behaviour_log_prob: -1.0 - i as f32 * 0.01,
                value: 0.05,
                reward: if i % 2 == 0 { 0.1 } else { -0.1 },
                done: i + 1 == steps,
            })
            .collect();
        Self { dims, steps: records, rgb, depth, valid }
    }

    /// A chunk built as an actor builds one: each step's observation appended to the pending
    /// vectors (`extend_from_slice`), then moved into the chunk, which checks the sizes.
    fn build(&self, actor_id: u32, episode: u64) -> Result<TrajectoryChunk> {
        let n = self.steps.len();
        let (colour, pixels, cells) =
            (self.rgb.len() / n, self.depth.len() / n, self.valid.len() / n);
        let (mut rgb, mut depth, mut valid) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            rgb.extend_from_slice(&self.rgb[i * colour..(i + 1) * colour]);
            depth.extend_from_slice(&self.depth[i * pixels..(i + 1) * pixels]);
            valid.extend_from_slice(&self.valid[i * cells..(i + 1) * cells]);
        }
        let steps = self.steps.iter().map(|s| StepRecord { episode_id: episode, ..*s }).collect();
        Ok(TrajectoryChunk::new(actor_id, 0, self.dims, steps, rgb, depth, valid)?)
    }
}

/// The Hello, then the learner's answer (sent again every [`HELLO_AGAIN`] while none comes),
/// then the first weights: the start signal.
fn handshake(transport: &mut dyn ActorTransport, id: u32, spec: &PeerSpec) -> Result<()> {
    let hello = Hello {
        role: Role::Actor,
        id,
        format_version: FORMAT_VERSION,
        pid: std::process::id(),
        host: "fanin-bench".into(),
        spec: spec.clone(),
    };
    let started = Instant::now();
    let mut sent_at: Option<Instant> = None;
    let (mut hellos, mut timeouts, mut noticed) = (0u32, 0u32, false);
    loop {
        if !noticed && started.elapsed() > WAITING_NOTICE {
            noticed = true;
            tracing::warn!(
                "bench actor {id}: not accepted after {WAITING_NOTICE:?} ({hellos} Hellos sent, \
                 {timeouts} of them timed out); still asking"
            );
        }
        if started.elapsed() > SETUP_WAIT {
            bail!("actor {id}: no answer to its Hello within {SETUP_WAIT:?}");
        }
        if sent_at.is_none_or(|at| at.elapsed() >= HELLO_AGAIN) {
            hellos += 1;
            match transport.send_hello(&hello) {
                Ok(()) => {}
                Err(TransportError::SendTimeout { .. }) => timeouts += 1,
                Err(e) => return Err(e).context(format!("actor {id}: sending its Hello")),
            }
            sent_at = Some(Instant::now());
        }
        match transport.recv_control(Duration::from_millis(100))?.map(|c| c.command) {
            Some(Command::Accepted) => break,
            Some(Command::Refused { reason, detail }) => {
                bail!("actor {id} refused by the bench's learner ({reason}): {detail}")
            }
            Some(Command::Announce) => sent_at = None,
            Some(_) | None => {}
        }
    }
    while transport.recv_weights_with(None, Duration::from_secs(1), &mut |_| {})?.is_none() {
        if started.elapsed() > SETUP_WAIT {
            bail!("actor {id}: no weights within {SETUP_WAIT:?}");
        }
    }
    Ok(())
}

/// Runs one synthetic actor on `transport`: handshake, then `plan.secs` of chunks at
/// `plan.rate`. The endpoint is handed back open (its last chunks may still be in flight).
pub(super) fn run_actor(
    mut transport: Box<dyn ActorTransport>,
    plan: &Plan,
    spec: &PeerSpec,
) -> Result<(ActorReport, Box<dyn ActorTransport>)> {
    if plan.steps == 0 || !plan.secs.is_finite() || plan.secs <= 0.0 {
        bail!("a synthetic actor needs --steps ≥ 1 and --secs > 0");
    }
    if !plan.rate.is_finite() || plan.rate < 0.0 {
        bail!("--rate must be a number ≥ 0 (0 = back to back), not {}", plan.rate);
    }
    let id = plan.id;
    let template = Template::new(id, spec, plan.steps);
    let chunk_bytes =
        pickfleet_transport::wire::Message::Trajectory(&template.build(id, 0)?).encoded_len()?;
    handshake(transport.as_mut(), id, spec)?;

    let interval = if plan.rate > 0.0 { 1.0 / plan.rate } else { 0.0 };
    // Actors are not in step: each starts at its own phase of the interval.
    let phase = (f64::from(id) * 0.618_034).fract() * interval;
    let start = Instant::now();
    let cpu = |clock| clock_ns(clock).unwrap_or(0) as f64 / 1e6;
    let (thread0, process0) =
        (cpu(libc::CLOCK_THREAD_CPUTIME_ID), cpu(libc::CLOCK_PROCESS_CPUTIME_ID));
    let mut report = ActorReport { id, chunk_bytes, ..ActorReport::default() };
    let mut send_ms = Vec::new();
    for k in 0u64.. {
        let due = phase + k as f64 * interval;
        if due >= plan.secs {
            break;
        }
        let now = start.elapsed().as_secs_f64();
        if now >= plan.secs {
            break;
        }
        if now < due {
            std::thread::sleep(Duration::from_secs_f64(due - now));
        } else if interval > 0.0 && now - due > interval {
            report.late += 1;
        }
        let mut chunk = template.build(id, k)?;
        chunk.policy_version = monotonic_ns();
        let t = Instant::now();
        match transport.send_trajectory(&chunk) {
            Ok(()) => report.sent += 1,
            Err(TransportError::SendTimeout { .. }) => report.send_timeouts += 1,
            Err(e) => return Err(e).context(format!("actor {id}: sending chunk {k}")),
        }
        send_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    report.thread_cpu_ms = cpu(libc::CLOCK_THREAD_CPUTIME_ID) - thread0;
    report.process_cpu_ms = cpu(libc::CLOCK_PROCESS_CPUTIME_ID) - process0;
    if !send_ms.is_empty() {
        report.send_ms_p50 = percentile(&mut send_ms, 0.5);
        report.send_ms_p99 = percentile(&mut send_ms, 0.99);
    }
    Ok((report, transport))
}

/// `pickfleet bench fanin-actor`: one synthetic actor as a process of its own (the bench starts
/// it with the transport settings of its run as `--set`s). Prints its [`ActorReport`] as one
/// JSON line, then keeps its endpoint open until stdin closes (the bench has drained).
#[derive(Debug, Args)]
pub struct FaninActorArgs {
    #[arg(long, value_enum)]
    transport: Backend,
    #[command(flatten)]
    plan: Plan,
    #[command(flatten)]
    common: CommonArgs,
}

impl FaninActorArgs {
    pub fn run(self) -> Result<()> {
        let mut config = self.common.load_config()?;
        config.transport.backend = self.transport.backend();
        let spec =
            bench_spec(config.sim.camera.resolution as u32, config.sim.camera.action_stride as u32);
        let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
        let transport = factory.actor(self.plan.id)?;
        let (report, transport) = run_actor(transport, &self.plan, &spec)?;
        println!("{}", serde_json::to_string(&report)?);
        let mut sink = Vec::new();
        let _ = std::io::stdin().read_to_end(&mut sink);
        drop(transport);
        Ok(())
    }
}
