//! `pickfleet bench transport --transport shm|zenoh|mem --json`: trajectory-chunk throughput and
//! latency, and weights broadcast to 1, 4 and 8 subscribers for the default and the paper model,
//! each next to a plain memcpy of the same bytes (the physical reference) and the ratio to it.
//!
//! Learner and actors are threads of this process, each with its own endpoint (its own iceoryx2
//! node or zenoh session), so the bytes take the backend's real path. Chunks are 16 steps of
//! 128² RGB-D; weights are the policy's real trainable tensors (`pickfleet_learner::broadcast::weights_message`).

use super::common::{Backend, free_loopback_endpoint, load_average, percentile};
use crate::common_args::CommonArgs;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use pickfleet_config::Config;
use pickfleet_nets::{CodsNet, PolicyNet, PolicySpec, weights as net_weights};
use pickfleet_stats::median;
use pickfleet_transport::wire::{self, Message, WeightsBuffer, synthetic};
use pickfleet_transport::{ActorTransport, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use serde_json::json;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub(super) struct TransportArgs {
    /// Backend to measure.
    #[arg(long, value_enum)]
    transport: Backend,
    /// Chunks sent back to back for the throughput figure.
    #[arg(long, default_value_t = 300)]
    chunks: usize,
    /// One-at-a-time chunks for the latency percentiles.
    #[arg(long, default_value_t = 300)]
    pings: usize,
    /// Broadcasts timed per (model, subscriber count).
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Untimed broadcasts before the timed ones (at least 1): enough that every shm slot has
    /// been written and read once, so first-touch page faults of a fresh slot are not timed (a
    /// running fleet reuses its slots).
    #[arg(long, default_value_t = 9)]
    warm_up_rounds: usize,
    /// Untimed trajectory chunks before the throughput run (connections, first touches).
    #[arg(long, default_value_t = 64)]
    warm_up_chunks: usize,
    /// Subscriber counts of the weights broadcast.
    #[arg(long, value_delimiter = ',', default_value = "1,4,8")]
    subscribers: Vec<usize>,
    /// Config whose `[policy]` gives the paper model size.
    #[arg(long, default_value = "config/paper.toml")]
    paper_config: PathBuf,
    /// Models whose weights are broadcast: `default`, `paper` or both.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "default,paper")]
    models: Vec<Model>,
    /// How long one broadcast may take to reach every subscriber, in seconds.
    #[arg(long, default_value_t = 60)]
    wait_secs: u64,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Model {
    Default,
    Paper,
}

const SIDE: u32 = 128;
const STEPS: usize = 16;
const WAIT: Duration = Duration::from_secs(60);

/// Working set of the memcpy reference: larger than the private caches, so the bytes come from
/// and go to memory, as the transport's (distinct chunks into distinct slots) do.
const COLD_SET_BYTES: usize = 64 << 20;

/// `n` distinct buffers of `bytes` bytes, every page touched (no first-touch faults when timed).
fn touched_buffers(n: usize, bytes: usize, seed: u8) -> Vec<Vec<u8>> {
    (0..n).map(|k| (0..bytes).map(|i| (i as u8).wrapping_add(seed + k as u8)).collect()).collect()
}

/// How many distinct buffers of `bytes` bytes make up the cold working set (1 to 16).
fn cold_buffers(bytes: usize) -> usize {
    (COLD_SET_BYTES / bytes.max(1)).clamp(1, 16)
}

/// Median seconds of a single-threaded memcpy of `bytes` bytes, rotating over distinct source
/// and destination buffers (not one pair that would stay in cache).
fn memcpy_secs(bytes: usize, repeats: usize) -> f64 {
    let n = cold_buffers(bytes);
    let sources = touched_buffers(n, bytes, 1);
    let mut destinations = touched_buffers(n, bytes, 2);
    let mut times: Vec<f64> = (0..repeats.max(3) + n)
        .map(|i| {
            let k = i % n;
            let t = Instant::now();
            destinations[k].copy_from_slice(std::hint::black_box(&sources[k]));
            std::hint::black_box(&mut destinations[k]);
            t.elapsed().as_secs_f64()
        })
        .collect();
    let warm_up = n.min(times.len() - 1);
    median(&mut times[warm_up..])
}

/// Median seconds of `op` over frames rotating through a cold working set of copies of `frame`.
fn timed_over_frames(frame: &[u8], repeats: usize, op: &mut dyn FnMut(&mut [u8])) -> f64 {
    let n = cold_buffers(frame.len());
    let mut frames: Vec<Vec<u8>> = (0..n).map(|_| frame.to_vec()).collect();
    let mut times: Vec<f64> = (0..repeats.max(3) + n)
        .map(|i| {
            let t = Instant::now();
            op(&mut frames[i % n]);
            t.elapsed().as_secs_f64()
        })
        .collect();
    let warm_up = n.min(times.len() - 1);
    median(&mut times[warm_up..])
}

/// Where a frame's bytes get touched, outside any transport: encoding into a buffer (the copy
/// into the slot, plus the CRC for trajectories), the checksum alone, and decoding in place (the
/// receiver's CRC pass and parse). Milliseconds per frame, and the checksum's GB/s.
fn stage_split(msg: &Message<'_>, repeats: usize) -> Result<serde_json::Value> {
    let frame = msg.encode()?;
    let encode = timed_over_frames(&frame, repeats, &mut |out| {
        msg.encode_into(out).expect("encodes into a buffer of its own length");
    });
    let crc = timed_over_frames(&frame, repeats, &mut |buf| {
        std::hint::black_box(wire::checksum(buf));
    });
    let decode = timed_over_frames(&frame, repeats, &mut |buf| {
        std::hint::black_box(wire::decode(buf).is_ok());
    });
    if let Err(e) = wire::decode(&frame) {
        bail!("the bench frame does not decode: {e}");
    }
    Ok(json!({
        "encode_ms": encode * 1e3,
        "crc_ms": crc * 1e3,
        "crc_gb_s": frame.len() as f64 / crc / 1e9,
        "decode_ms": decode * 1e3,
    }))
}

/// The trainable weights of the policy `config` describes (a fresh CODs stream is written to a
/// temporary file and removed, as `train` does without CODs weights).
fn policy_weights(config: &Config) -> Result<WeightsBuffer> {
    let spec = PolicySpec::from_config(config);
    let cods_path = std::env::temp_dir()
        .join(format!("pickfleet-bench-cods-{}.safetensors", std::process::id()));
    let (vs, _cods) = CodsNet::seeded(spec.cods, config.seed);
    net_weights::save_var_store(&vs, &cods_path)?;
    let net = PolicyNet::new(spec, &cods_path, tch::Device::Cpu, config.seed);
    let _ = std::fs::remove_file(&cods_path);
    Ok(pickfleet_learner::broadcast::weights_message(&net?, 1)?)
}

impl TransportArgs {
    pub(super) fn run(self) -> Result<()> {
        let mut config = self.common.load_config()?;
        let paper = pickfleet_config::load(Some(&self.paper_config), &[])
            .with_context(|| format!("paper config {}", self.paper_config.display()))?;
        eprintln!("bench: building the policies to size the weights");
        let mut models = Vec::new();
        if self.models.contains(&Model::Default) {
            models.push(("default", policy_weights(&config)?));
        }
        if self.models.contains(&Model::Paper) {
            models.push(("paper", policy_weights(&paper)?));
        }
        let max_subscribers = self.subscribers.iter().copied().max().unwrap_or(1);
        let t = &mut config.transport;
        t.backend = self.transport.backend();
        let mut largest = 0;
        for (_, w) in &models {
            largest = largest.max(Message::Weights(w).encoded_len()?);
        }
        t.max_weights_bytes = t.max_weights_bytes.max(largest + (1 << 20));
        t.max_actors = t.max_actors.max(max_subscribers + 1);
        t.shm.service_prefix = format!("pickfleet-bench-{}", std::process::id());
        t.zenoh.key_prefix = format!("pickfleet-bench-{}", std::process::id());
        if t.zenoh.listen.is_empty() {
            t.zenoh.listen = vec![free_loopback_endpoint()?];
            t.zenoh.connect = t.zenoh.listen.clone();
        }
        let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());

        let trajectory = self.bench_trajectories(&factory)?;
        let mut weights = Vec::new();
        for (label, buffer) in &models {
            for &n in &self.subscribers {
                eprintln!(
                    "bench: weights {label} ({} bytes) to {n} subscribers",
                    buffer.data().len()
                );
                let base = weights.len() as u64 * 1000;
                weights.push(self.bench_weights(&factory, label, buffer, n, base)?);
            }
        }
        let report = json!({
            "transport": format!("{:?}", self.transport).to_lowercase(),
            "cpus": std::thread::available_parallelism().map_or(1, |n| n.get()),
            "load_average": load_average(),
            "trajectory": trajectory,
            "weights": weights,
        });
        if self.common.json {
            self.common.emit_json(&report);
        } else {
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Ok(())
    }

    fn bench_trajectories(&self, factory: &TransportFactory) -> Result<serde_json::Value> {
        let chunks: Vec<_> = (0..8).map(|i| synthetic::trajectory(0, i, SIDE, STEPS)).collect();
        let frame_bytes = Message::Trajectory(&chunks[0]).encoded_len()?;
        let mut learner = factory.learner()?;
        let mut actor = factory.actor(0)?;
        // Warm-up (connections, first touches of the slots).
        for i in 0..self.warm_up_chunks.max(chunks.len()) {
            actor.send_trajectory(&chunks[i % chunks.len()])?;
            learner.recv_trajectory_with(WAIT, &mut |_| {})?;
        }

        // Throughput: the actor thread sends back to back, the learner takes them in place.
        let n = self.chunks;
        let sender_chunks = chunks.clone();
        let start = Instant::now();
        let sender = std::thread::spawn(move || -> Result<Box<dyn ActorTransport>> {
            for i in 0..n {
                actor.send_trajectory(&sender_chunks[i % sender_chunks.len()])?;
            }
            Ok(actor)
        });
        let mut received = 0;
        while received < n {
            if !learner.recv_trajectory_with(WAIT, &mut |_| {})? {
                bail!("trajectory throughput: only {received} of {n} chunks within {WAIT:?}");
            }
            received += 1;
        }
        let secs = start.elapsed().as_secs_f64();
        let mut actor = sender.join().map_err(|_| anyhow::anyhow!("sender panicked"))??;
        let throughput = (n * frame_bytes) as f64 / secs;

        // Latency: one chunk in flight; from before encoding to the learner holding it decoded.
        let mut latencies = Vec::with_capacity(self.pings);
        for i in 0..self.pings {
            let t = Instant::now();
            actor.send_trajectory(&chunks[i % chunks.len()])?;
            if !learner.recv_trajectory_with(WAIT, &mut |_| {})? {
                bail!("trajectory latency: chunk {i} did not arrive within {WAIT:?}");
            }
            latencies.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let memcpy = memcpy_secs(frame_bytes, 200);
        let memcpy_bw = frame_bytes as f64 / memcpy;
        let stages = stage_split(&Message::Trajectory(&chunks[0]), 100)?;
        Ok(json!({
            "chunk_bytes": frame_bytes,
            "chunks": n,
            "throughput_gb_s": throughput / 1e9,
            "memcpy_gb_s": memcpy_bw / 1e9,
            "ratio_to_memcpy": throughput / memcpy_bw,
            "latency_ms_p50": percentile(&mut latencies, 0.5),
            "latency_ms_p99": percentile(&mut latencies, 0.99),
            "memcpy_ms": memcpy * 1e3,
            "stages": stages,
        }))
    }

    fn bench_weights(
        &self,
        factory: &TransportFactory,
        label: &str,
        buffer: &WeightsBuffer,
        subscribers: usize,
        base: u64,
    ) -> Result<serde_json::Value> {
        let shm_before = super::fanin::dev_shm_used_bytes();
        let wait = Duration::from_secs(self.wait_secs.max(1));
        let mut learner = factory.learner()?;
        let (done_tx, done_rx) = mpsc::channel::<Result<(u64, Instant)>>();
        let (stop_tx, stop_rx) = mpsc::channel::<()>();
        let stop_rx = std::sync::Arc::new(std::sync::Mutex::new(stop_rx));
        let first_timed = base + self.warm_up_rounds.max(1) as u64;
        let last_version = first_timed + self.rounds.max(1) as u64 - 1;
        let threads: Vec<_> = (0..subscribers)
            .map(|i| {
                let mut actor = factory.actor(100 + i as u32)?;
                let done = done_tx.clone();
                let stop = std::sync::Arc::clone(&stop_rx);
                Ok(std::thread::spawn(move || {
                    // Warm-up versions from `base`, then `rounds` timed versions.
                    let mut last = base.checked_sub(1);
                    while last.is_none_or(|v| v < last_version) {
                        // Read in place: the decoder checks the CRC over every byte.
                        let got = actor.recv_weights_with(last, wait, &mut |_| {});
                        let at = Instant::now();
                        match got {
                            Ok(Some(v)) => {
                                last = Some(v);
                                let _ = done.send(Ok((v, at)));
                            }
                            Ok(None) => {
                                let _ =
                                    done.send(Err(anyhow::anyhow!("no weights within {wait:?}")));
                                return;
                            }
                            Err(e) => {
                                let _ = done.send(Err(e.into()));
                                return;
                            }
                        }
                    }
                    let _ = stop.lock().map(|rx| rx.recv_timeout(wait));
                    drop(actor);
                }))
            })
            .collect::<Result<_>>()?;
        let mut weights = buffer.clone();
        let mut times = Vec::new();
        // How long `publish_weights` itself holds the caller (the learner's loop).
        let mut publish_times = Vec::new();
        for version in base..=last_version {
            weights.set_version(version);
            // Let every subscriber be connected and idle before timing.
            let _ = learner.poll_peers()?;
            let _ = learner.recv_trajectory_with(Duration::from_millis(50), &mut |_| {})?;
            let t = Instant::now();
            learner.publish_weights(&weights)?;
            let published = t.elapsed().as_secs_f64();
            let mut latest = t;
            let mut seen = 0;
            while seen < subscribers {
                // Late subscribers may be caught up by connection updates (shm history).
                let _ = learner.recv_trajectory_with(Duration::from_millis(1), &mut |_| {})?;
                match done_rx.recv_timeout(Duration::from_millis(1)) {
                    Ok(Ok((v, at))) if v == version => {
                        seen += 1;
                        latest = latest.max(at);
                    }
                    Ok(Ok(_)) => {}
                    Ok(Err(e)) => return Err(e.context(format!("weights {label} v{version}"))),
                    Err(mpsc::RecvTimeoutError::Timeout) => {
                        if t.elapsed() > wait {
                            bail!(
                                "weights {label} v{version}: {seen} of {subscribers} within {wait:?}"
                            );
                        }
                    }
                    Err(mpsc::RecvTimeoutError::Disconnected) => bail!("subscribers gone"),
                }
            }
            if version >= first_timed {
                times.push((latest - t).as_secs_f64());
                publish_times.push(published);
            }
        }
        // /dev/shm with every slot written and every subscriber still connected.
        let shm_during = super::fanin::dev_shm_used_bytes();
        drop(stop_tx);
        for t in threads {
            t.join().map_err(|_| anyhow::anyhow!("subscriber panicked"))?;
        }
        let frame_bytes = Message::Weights(buffer).encoded_len()?;
        let broadcast = median(&mut times);
        let memcpy = memcpy_secs(buffer.data().len(), 5);
        let stages = stage_split(&Message::Weights(buffer), 5)?;
        Ok(json!({
            "model": label,
            "bytes": frame_bytes,
            "subscribers": subscribers,
            "broadcast_ms_median": broadcast * 1e3,
            "publish_call_ms_median": median(&mut publish_times) * 1e3,
            "memcpy_ms": memcpy * 1e3,
            "ratio_to_memcpy": broadcast / memcpy,
            "stages": stages,
            "dev_shm_used_mb_before": shm_before.map(|b| b as f64 / 1e6),
            "dev_shm_used_mb_during": shm_during.map(|b| b as f64 / 1e6),
        }))
    }
}
