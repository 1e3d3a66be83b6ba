//! `pickfleet bench fanin --transport shm|zenoh|mem --actors 8,32,64 --rate R --secs S --json`:
//! many synthetic actors against one learner that only receives. For each actor count, N
//! actors ([`super::fanin_actor`]: processes of their own, or threads with `--threads`),
//! each with its own id and endpoint from the real [`TransportFactory`], go through the real
//! handshake (the learner answers their Hellos with [`Admission`], the learner's own gate, then
//! publishes one small weights frame: the start signal), then send chunks of the default size
//! (16 steps of `sim.camera.resolution`² RGB-D, built as an actor builds them) at `--rate`
//! chunks/s each for `--secs`. The learner's end decodes every frame in place (the CRC pass),
//! checks it with `Admission` and counts: chunks/s taken, send → take latency (p50, p99, max),
//! and drops — sends that timed out (`transport.send_timeout_ms`), chunks refused (the
//! transport's `pickfleet_transport_refused_total` and decode-error counters), chunks sent but
//! never taken (lost) — plus late sends (an actor behind its schedule, i.e. back-pressure), the
//! time actors spent inside `send_trajectory`, and the peak use of /dev/shm.
//!
//! Every run gets its own iceoryx2 service prefix, zenoh key prefix and port, so the bench never
//! touches a running fleet.

use super::common::{
    Backend, clock_ns, free_loopback_endpoint, load_average, monotonic_ns, percentile,
};
use super::fanin_actor::{ActorReport, Plan, SETUP_WAIT, bench_spec, run_actor};
use crate::common_args::CommonArgs;
use anyhow::{Context, Result, bail};
use clap::Args;
use pickfleet_config::Config;
use pickfleet_learner::admission::{Admission, Admitted};
use pickfleet_transport::wire::{Control, PeerSpec, synthetic};
use pickfleet_transport::{
    Incoming, LearnerTransport, PeerEvent, REFUSAL_REASONS, TransportMetrics,
};
use pickfleet_transport_all::TransportFactory;
use serde_json::json;
use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct FaninArgs {
    /// Backend to measure (`mem` only with `--threads`).
    #[arg(long, value_enum)]
    transport: Backend,
    /// Actor counts, one run each.
    #[arg(long, value_delimiter = ',', default_value = "8,32,64")]
    actors: Vec<usize>,
    /// Chunks per second each actor sends (0 = back to back, as fast as the transport takes).
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
    /// Seconds every actor sends.
    #[arg(long, default_value_t = 10.0)]
    secs: f64,
    /// Steps per chunk (16 = the `bench transport` chunk, 1.84 MB at 128²).
    #[arg(long, default_value_t = 16)]
    steps: usize,
    /// Actors as threads of this process (each with its own endpoint) instead of processes.
    #[arg(long)]
    threads: bool,
    /// Seconds the learner keeps taking after every actor stopped, for chunks still in flight.
    #[arg(long, default_value_t = 10.0)]
    drain_secs: f64,
    #[command(flatten)]
    common: CommonArgs,
}

/// A started synthetic actor: its report comes on the bench's channel; dropping it lets it go.
enum ActorHandle {
    Thread { release: mpsc::Sender<()>, join: std::thread::JoinHandle<()> },
    Process { child: Child, stdin: Option<ChildStdin> },
}

impl ActorHandle {
    /// Lets the actor close its endpoint and waits for it (`kill`: a process is killed first,
    /// the run failed).
    fn finish(self, kill: bool) -> Result<()> {
        match self {
            ActorHandle::Thread { release, join } => {
                drop(release);
                // After a failure a thread may still wait for its handshake: leave it.
                if kill {
                    return Ok(());
                }
                join.join().map_err(|_| anyhow::anyhow!("a synthetic actor thread panicked"))
            }
            ActorHandle::Process { mut child, stdin } => {
                drop(stdin);
                if kill {
                    let _ = child.kill();
                }
                let status = child.wait().context("waiting for a synthetic actor")?;
                if !status.success() && !kill {
                    bail!("a synthetic actor process exited with {status}");
                }
                Ok(())
            }
        }
    }
}

/// Bytes in use on /dev/shm (the iceoryx2 segments live there); `None` where it is not mounted.
pub(super) fn dev_shm_used_bytes() -> Option<u64> {
    let path = c"/dev/shm";
    // SAFETY: `statvfs` is a struct of plain integers, for which all zeros is a valid value.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: statvfs reads a NUL-terminated path and writes one statvfs into the exclusively
    // borrowed value given.
    let rc = unsafe { libc::statvfs(path.as_ptr(), &mut st) };
    (rc == 0).then(|| (st.f_blocks.saturating_sub(st.f_bfree) as u64) * st.f_frsize as u64)
}

/// How long the learner waits for every actor's Hello before it starts with those it accepted
/// (shorter than an actor's own [`SETUP_WAIT`], so a stuck actor ends with an error, not a hang).
const ACCEPT_WAIT: Duration = Duration::from_secs(120);

/// What the learner's end counted during one run.
#[derive(Default)]
struct Intake {
    taken: u64,
    taken_in_window: u64,
    latencies_ms: Vec<f64>,
    dropped_by_admission: u64,
    hellos: u64,
    left: u64,
    /// Actors accepted when the start signal went out.
    accepted_at_start: usize,
    /// Actors that ended with an error instead of a report, and why.
    failures: Vec<String>,
}

/// The set-up time of a run (until every actor was accepted), the peak /dev/shm use seen, and
/// the CPU time the receiving thread and this whole process used from the start signal on.
#[derive(Default)]
struct RunStats {
    setup_secs: f64,
    shm_peak: Option<u64>,
    receiver_cpu_secs: f64,
    process_cpu_secs: f64,
    /// Wall time from the start signal to the end of the drain.
    wall_secs: f64,
    /// The longest single `poll_peers` and `recv_with` calls after the start signal, ms.
    slowest_poll_ms: f64,
    slowest_recv_ms: f64,
}

/// CPU seconds of this thread and of this process so far.
fn cpu_secs() -> (f64, f64) {
    let secs = |clock| clock_ns(clock).unwrap_or(0) as f64 / 1e9;
    (secs(libc::CLOCK_THREAD_CPUTIME_ID), secs(libc::CLOCK_PROCESS_CPUTIME_ID))
}

impl FaninArgs {
    pub fn run(self) -> Result<()> {
        let report = self.report()?;
        if self.common.json {
            self.common.emit_json(&report);
        } else {
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Ok(())
    }

    /// Every run's numbers as one JSON object.
    pub(super) fn report(&self) -> Result<serde_json::Value> {
        if self.actors.is_empty() || self.actors.contains(&0) {
            bail!("--actors needs counts ≥ 1, e.g. --actors 8,32,64");
        }
        if !(self.secs.is_finite() && self.secs > 0.0) || self.steps == 0 {
            bail!("--secs must be > 0 and --steps ≥ 1");
        }
        if !(self.rate.is_finite() && self.rate >= 0.0) {
            bail!("--rate must be ≥ 0 (0 = back to back)");
        }
        if !(self.drain_secs.is_finite() && self.drain_secs >= 0.0) {
            bail!("--drain-secs must be ≥ 0");
        }
        if matches!(self.transport, Backend::Mem) && !self.threads {
            bail!("--transport mem works inside one process only: add --threads");
        }
        let config = self.common.load_config()?;
        let load_before = load_average();
        let mut runs = Vec::new();
        for &n in &self.actors {
            eprintln!(
                "bench fanin: {n} actors over {} ({}), {} chunks/s each for {} s",
                self.transport.name(),
                if self.threads { "threads" } else { "processes" },
                self.rate,
                self.secs
            );
            runs.push(self.one_run(&config, n).with_context(|| format!("{n} actors"))?);
        }
        Ok(json!({
            "transport": self.transport.name(),
            "actors_as": if self.threads { "threads" } else { "processes" },
            "cpus": std::thread::available_parallelism().map_or(1, |n| n.get()),
            "rate_per_actor": self.rate,
            "secs": self.secs,
            "steps_per_chunk": self.steps,
            "load_average_before": load_before,
            "load_average_after": load_average(),
            "runs": runs,
        }))
    }

    /// The transport settings of the run with `n` actors, and the same as `--set`s for a
    /// process.
    fn run_config(&self, config: &Config, n: usize) -> Result<(Config, Vec<String>)> {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static RUNS: AtomicUsize = AtomicUsize::new(0);
        let mut config = config.clone();
        let name = format!(
            "pickfleet-fanin-{}-{}-{n}",
            std::process::id(),
            RUNS.fetch_add(1, Ordering::Relaxed)
        );
        let t = &mut config.transport;
        t.backend = self.transport.backend();
        t.max_actors = t.max_actors.max(n);
        t.shm.service_prefix = name.clone();
        t.zenoh.key_prefix = name.clone();
        if t.zenoh.listen.is_empty() {
            t.zenoh.listen = vec![free_loopback_endpoint()?];
            t.zenoh.connect = t.zenoh.listen.clone();
        }
        if t.zenoh.connect.is_empty() {
            t.zenoh.connect = t.zenoh.listen.clone();
        }
        let list = |v: &[String]| {
            let quoted: Vec<String> = v.iter().map(|s| format!("'{s}'")).collect();
            format!("[{}]", quoted.join(","))
        };
        let sets = vec![
            format!("transport.max_actors={}", t.max_actors),
            format!("transport.shm.service_prefix='{name}'"),
            format!("transport.zenoh.key_prefix='{name}'"),
            format!("transport.zenoh.listen={}", list(&t.zenoh.listen)),
            format!("transport.zenoh.connect={}", list(&t.zenoh.connect)),
        ];
        Ok((config, sets))
    }

    fn spawn_actor(
        &self,
        factory: &TransportFactory,
        plan: Plan,
        spec: &PeerSpec,
        sets: &[String],
        done: &mpsc::Sender<Result<ActorReport>>,
    ) -> Result<ActorHandle> {
        let done = done.clone();
        if self.threads {
            let transport = factory.actor(plan.id)?;
            let (release, released) = mpsc::channel::<()>();
            let spec = spec.clone();
            let join = std::thread::spawn(move || match run_actor(transport, &plan, &spec) {
                Ok((report, transport)) => {
                    let _ = done.send(Ok(report));
                    let _ = released.recv();
                    drop(transport);
                }
                Err(e) => {
                    let _ = done.send(Err(e));
                }
            });
            return Ok(ActorHandle::Thread { release, join });
        }
        let exe = std::env::current_exe().context("own executable")?;
        let mut command = Command::new(exe);
        command.args(["bench", "fanin-actor", "--transport", self.transport.name()]);
        command.args(["--id", &plan.id.to_string(), "--rate", &plan.rate.to_string()]);
        command.args(["--secs", &plan.secs.to_string(), "--steps", &plan.steps.to_string()]);
        if let Some(config) = &self.common.config {
            command.arg("--config").arg(config);
        }
        for set in self.common.overrides.iter().chain(sets) {
            command.args(["--set", set]);
        }
        if std::env::var_os("RUST_LOG").is_none() {
            command.env("RUST_LOG", "warn");
        }
        command.stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::inherit());
        let mut child = command.spawn().context("starting a synthetic actor process")?;
        let stdout = child.stdout.take().context("actor stdout")?;
        let id = plan.id;
        std::thread::spawn(move || {
            // The report is the first line; the process keeps stdout open until released.
            let line = BufReader::new(stdout).lines().map_while(Result::ok).next();
            let report = line
                .with_context(|| format!("actor {id} exited without a report"))
                .and_then(|l| serde_json::from_str(&l).context("an actor's report line"));
            let _ = done.send(report);
        });
        let stdin = child.stdin.take();
        Ok(ActorHandle::Process { child, stdin })
    }

    fn one_run(&self, config: &Config, n: usize) -> Result<serde_json::Value> {
        let (config, sets) = self.run_config(config, n)?;
        let spec =
            bench_spec(config.sim.camera.resolution as u32, config.sim.camera.action_stride as u32);
        let metrics = TransportMetrics::unregistered();
        let factory = TransportFactory::new(&config.transport, metrics.clone());
        let mut learner = factory.learner()?;
        let mut admission = Admission::new(spec.clone(), metrics.clone());
        let shm_before = dev_shm_used_bytes();
        let (done_tx, done_rx) = mpsc::channel();
        let mut handles = Vec::new();
        let mut intake = Intake::default();
        let mut reports = Vec::new();
        let mut result = Ok(RunStats::default());
        for id in 0..n as u32 {
            let plan = Plan { id, rate: self.rate, secs: self.secs, steps: self.steps };
            match self.spawn_actor(&factory, plan, &spec, &sets, &done_tx) {
                Ok(handle) => handles.push(handle),
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        drop(done_tx);
        if result.is_ok() {
            result = self.receive(
                learner.as_mut(),
                &mut admission,
                n,
                &done_rx,
                &mut intake,
                &mut reports,
            );
        }
        let failed = result.is_err();
        for handle in handles {
            if let Err(e) = handle.finish(failed) {
                tracing::warn!("bench fanin: {e:#}");
            }
        }
        let stats = result?;
        let sent: u64 = reports.iter().map(|r| r.sent).sum();
        let timeouts: u64 = reports.iter().map(|r| r.send_timeouts).sum();
        let late: u64 = reports.iter().map(|r| r.late).sum();
        let chunk_bytes = reports.first().map_or(0, |r| r.chunk_bytes);
        let refused: u64 =
            REFUSAL_REASONS.iter().map(|r| metrics.refused_by_learner_total(r)).sum();
        let lat = &mut intake.latencies_ms;
        let (p50, p99, max) = if lat.is_empty() {
            (0.0, 0.0, 0.0)
        } else {
            (percentile(lat, 0.5), percentile(lat, 0.99), percentile(lat, 1.0))
        };
        let mut send_p50: Vec<f64> = reports.iter().map(|r| r.send_ms_p50).collect();
        let send_p50_median =
            if send_p50.is_empty() { 0.0 } else { percentile(&mut send_p50, 0.5) };
        let send_p99_max = reports.iter().map(|r| r.send_ms_p99).fold(0.0, f64::max);
        // An actor's own CPU per chunk sent: its process's with processes (encode, the
        // backend's threads, waiting under back-pressure), its thread's with --threads.
        let actor_cpu_ms: f64 = reports
            .iter()
            .map(|r| if self.threads { r.thread_cpu_ms } else { r.process_cpu_ms })
            .sum();
        let taken_per_s = intake.taken_in_window as f64 / self.secs;
        let shm_mb = |b: Option<u64>| b.map(|b| b as f64 / 1e6);
        let per_chunk = |secs: f64| secs * 1e3 / intake.taken.max(1) as f64;
        Ok(json!({
            "actors": n,
            "chunk_bytes": chunk_bytes,
            "offered_chunks_s": n as f64 * self.rate,
            "taken_chunks_s": taken_per_s,
            "taken_gb_s": taken_per_s * chunk_bytes as f64 / 1e9,
            "sent": sent,
            "taken": intake.taken,
            "latency_ms_p50": p50,
            "latency_ms_p99": p99,
            "latency_ms_max": max,
            "drops": {
                "send_timeouts": timeouts,
                "refused": refused,
                "decode_errors": metrics.decode_errors_total(),
                "lost": sent.saturating_sub(intake.taken + intake.dropped_by_admission),
            },
            "late_sends": late,
            "send_ms_p50_median": send_p50_median,
            "send_ms_p99_max": send_p99_max,
            "actor_cpu_ms_per_chunk": actor_cpu_ms / sent.max(1) as f64,
            "setup_secs": stats.setup_secs,
            // From the start signal to the end of the drain, per chunk taken. The process figure
            // includes the backend's own threads (zenoh's receive runtime) and, with --threads,
            // the actors.
            "receiver_thread_cpu_ms_per_chunk": per_chunk(stats.receiver_cpu_secs),
            "process_cpu_ms_per_chunk": per_chunk(stats.process_cpu_secs),
            // The same as cores busy on average (1.0 = one core all the time).
            "receiver_thread_cores": stats.receiver_cpu_secs / stats.wall_secs.max(1e-9),
            "slowest_poll_peers_ms": stats.slowest_poll_ms,
            "slowest_recv_ms": stats.slowest_recv_ms,
            "process_cores": stats.process_cpu_secs / stats.wall_secs.max(1e-9),
            "hellos": intake.hellos,
            "actors_accepted_at_start": intake.accepted_at_start,
            "actors_failed": intake.failures.len(),
            "failures": intake.failures.iter().take(3).collect::<Vec<_>>(),
            "actors_left_early": intake.left,
            "dev_shm_used_mb_before": shm_mb(shm_before),
            "dev_shm_used_mb_peak": shm_mb(stats.shm_peak),
            "load_average": load_average(),
        }))
    }

    /// The learner's end of one run: admits all `n` actors, publishes the start signal, takes
    /// chunks until every actor reported and its chunks are in (or `drain_secs` passed).
    fn receive(
        &self,
        learner: &mut dyn LearnerTransport,
        admission: &mut Admission,
        n: usize,
        done: &mpsc::Receiver<Result<ActorReport>>,
        intake: &mut Intake,
        reports: &mut Vec<ActorReport>,
    ) -> Result<RunStats> {
        let mut answers: Vec<Control> = Vec::new();
        let mut stats = RunStats { shm_peak: dev_shm_used_bytes(), ..RunStats::default() };
        let mut cpu_at_start = (0.0, 0.0);
        let mut started = Instant::now();
        let mut last_poll = Instant::now() - Duration::from_secs(1);
        let mut window: Option<(Instant, Instant)> = None;
        let mut all_reported: Option<Instant> = None;
        let setup = Instant::now();
        loop {
            if last_poll.elapsed() >= Duration::from_millis(100) {
                last_poll = Instant::now();
                let events = learner.poll_peers()?;
                if window.is_some() {
                    stats.slowest_poll_ms =
                        stats.slowest_poll_ms.max(last_poll.elapsed().as_secs_f64() * 1e3);
                }
                for event in events {
                    if let PeerEvent::Left(id) = event {
                        admission.left(id);
                        intake.left += u64::from(window.is_some() && reports.len() < n);
                    }
                }
                stats.shm_peak = stats.shm_peak.max(dev_shm_used_bytes());
            }
            let recv_started = Instant::now();
            learner.recv_with(Duration::from_millis(20), &mut |incoming| {
                let was_chunk = matches!(incoming, Incoming::Chunk(_));
                intake.hellos += u64::from(matches!(incoming, Incoming::Hello(_)));
                match admission.admit(incoming) {
                    Admitted::Chunk(view) => {
                        // The send time rides in policy_version (see fanin_actor).
                        let ns = monotonic_ns().saturating_sub(view.policy_version);
                        intake.taken += 1;
                        intake.latencies_ms.push(ns as f64 / 1e6);
                        if window.is_some_and(|(_, end)| Instant::now() <= end) {
                            intake.taken_in_window += 1;
                        }
                    }
                    Admitted::Answer(answer) => {
                        // A dropped chunk may come with an answer (announce yourself).
                        intake.dropped_by_admission += u64::from(was_chunk);
                        answers.push(answer);
                    }
                    Admitted::Dropped => intake.dropped_by_admission += 1,
                }
            })?;
            if window.is_some() {
                let ms = recv_started.elapsed().as_secs_f64() * 1e3;
                stats.slowest_recv_ms = stats.slowest_recv_ms.max(ms);
            }
            for answer in answers.drain(..) {
                learner.send_control(&answer)?;
            }
            let mut disconnected = false;
            loop {
                match done.try_recv() {
                    Ok(Ok(report)) => reports.push(report),
                    Ok(Err(e)) => intake.failures.push(format!("{e:#}")),
                    Err(mpsc::TryRecvError::Empty) => break,
                    Err(mpsc::TryRecvError::Disconnected) => {
                        disconnected = true;
                        break;
                    }
                }
            }
            let accepted = admission.accepted().len();
            let waited = setup.elapsed() > ACCEPT_WAIT;
            if window.is_none() && (accepted >= n || (waited && accepted > 0)) {
                // Every actor is in (or as many as came in time): the first weights are the
                // start signal.
                intake.accepted_at_start = accepted;
                learner.publish_weights(&synthetic::weights(1, 64 << 10))?;
                let now = Instant::now();
                window = Some((now, now + Duration::from_secs_f64(self.secs)));
                stats.setup_secs = setup.elapsed().as_secs_f64();
                cpu_at_start = cpu_secs();
                started = Instant::now();
            }
            if window.is_none() && waited {
                bail!("no actor was accepted within {ACCEPT_WAIT:?}");
            }
            let finished = reports.len() + intake.failures.len();
            if finished == n {
                let since = *all_reported.get_or_insert_with(Instant::now);
                let sent: u64 = reports.iter().map(|r| r.sent).sum();
                if intake.taken + intake.dropped_by_admission >= sent
                    || since.elapsed().as_secs_f64() >= self.drain_secs
                {
                    let (thread, process) = cpu_secs();
                    stats.receiver_cpu_secs = thread - cpu_at_start.0;
                    stats.process_cpu_secs = process - cpu_at_start.1;
                    stats.wall_secs = started.elapsed().as_secs_f64();
                    return Ok(stats);
                }
            } else if let Some((start, _)) = window {
                let limit = self.secs + SETUP_WAIT.as_secs_f64();
                if start.elapsed().as_secs_f64() > limit {
                    bail!("{finished} of {n} actors reported within {limit} s");
                }
            }
            if disconnected && finished < n {
                bail!("{finished} of {n} synthetic actors ended without a report");
            }
        }
    }
}
