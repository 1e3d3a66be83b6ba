//! `pickfleet bench transport --transport shm|zenoh|mem --json`: trajectory-chunk throughput and
//! latency, and weights broadcast to 1, 4 and 8 subscribers for the default and the paper model,
//! each next to a plain memcpy of the same bytes (the physical reference) and the ratio to it.
//!
//! Learner and actors are threads of this process, each with its own endpoint (its own iceoryx2
//! node or zenoh session), so the bytes take the backend's real path. Chunks are 16 steps of
//! 128² RGB-D; weights are the policy's real trainable tensors (`PolicyNet::export_weights`).

use crate::common_args::CommonArgs;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use pickfleet_common::config::{Config, TransportBackend};
use pickfleet_common::nets::{CodsNet, PolicyNet, PolicySpec, weights as net_weights};
use pickfleet_common::transport::{ActorTransport, TransportFactory, TransportMetrics};
use pickfleet_common::wire::{Message, WeightsBuffer, synthetic};
use serde_json::json;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct BenchCmd {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Debug, Subcommand)]
enum BenchWhat {
    /// Trajectory throughput/latency and weights broadcast of one transport backend.
    Transport(TransportArgs),
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Backend {
    Shm,
    Zenoh,
    Mem,
}

#[derive(Debug, Args)]
struct TransportArgs {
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
    /// Subscriber counts of the weights broadcast.
    #[arg(long, value_delimiter = ',', default_value = "1,4,8")]
    subscribers: Vec<usize>,
    /// Config whose `[policy]` gives the paper model size.
    #[arg(long, default_value = "config/paper.toml")]
    paper_config: PathBuf,
    #[command(flatten)]
    common: CommonArgs,
}

const SIDE: u32 = 128;
const STEPS: usize = 16;
const WAIT: Duration = Duration::from_secs(60);

impl BenchCmd {
    pub fn run(self) -> Result<()> {
        match self.what {
            BenchWhat::Transport(args) => args.run(),
        }
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

/// Median seconds of one memcpy of `bytes` bytes (fresh source and destination).
fn memcpy_secs(bytes: usize, repeats: usize) -> f64 {
    let src: Vec<u8> = (0..bytes).map(|i| i as u8).collect();
    let mut dst = vec![0u8; bytes];
    let mut times: Vec<f64> = (0..repeats.max(3))
        .map(|_| {
            let t = Instant::now();
            dst.copy_from_slice(std::hint::black_box(&src));
            std::hint::black_box(&mut dst);
            t.elapsed().as_secs_f64()
        })
        .collect();
    median(&mut times)
}

/// The trainable weights of the policy `config` describes (a fresh CODs stream is written to a
/// temporary file and removed, as `train` does without CODs weights).
fn policy_weights(config: &Config) -> Result<WeightsBuffer> {
    let cam = &config.sim.camera;
    let map = (cam.resolution / cam.action_stride) as i64;
    let spec = PolicySpec::from_config(config, (map, map));
    let cods_path = std::env::temp_dir()
        .join(format!("pickfleet-bench-cods-{}.safetensors", std::process::id()));
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _cods = CodsNet::new(&vs.root(), spec.cods);
    net_weights::save_var_store(&vs, &cods_path)?;
    let net = PolicyNet::new(spec, &cods_path, tch::Device::Cpu);
    let _ = std::fs::remove_file(&cods_path);
    Ok(net?.export_weights(1)?)
}

impl TransportArgs {
    fn run(self) -> Result<()> {
        let mut config = self.common.load_config()?;
        let paper = pickfleet_common::config::load(Some(&self.paper_config), &[])
            .with_context(|| format!("paper config {}", self.paper_config.display()))?;
        eprintln!("bench: building the default and the paper policy to size the weights");
        let models = [("default", policy_weights(&config)?), ("paper", policy_weights(&paper)?)];
        let max_subscribers = self.subscribers.iter().copied().max().unwrap_or(1);
        let t = &mut config.transport;
        t.backend = match self.transport {
            Backend::Shm => TransportBackend::Shm,
            Backend::Zenoh => TransportBackend::Zenoh,
            Backend::Mem => TransportBackend::Mem,
        };
        let mut largest = 0;
        for (_, w) in &models {
            largest = largest.max(Message::Weights(w).encoded_len()?);
        }
        t.max_weights_bytes = t.max_weights_bytes.max(largest + (1 << 20));
        t.max_actors = t.max_actors.max(max_subscribers + 1);
        t.shm.service_prefix = format!("pickfleet-bench-{}", std::process::id());
        t.zenoh.key_prefix = format!("pickfleet-bench-{}", std::process::id());
        if t.zenoh.listen.is_empty() {
            let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
            t.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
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
        for c in &chunks {
            actor.send_trajectory(c)?;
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
        Ok(json!({
            "chunk_bytes": frame_bytes,
            "chunks": n,
            "throughput_gb_s": throughput / 1e9,
            "memcpy_gb_s": memcpy_bw / 1e9,
            "ratio_to_memcpy": throughput / memcpy_bw,
            "latency_ms_p50": percentile(&mut latencies, 0.5),
            "latency_ms_p99": percentile(&mut latencies, 0.99),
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
        let mut learner = factory.learner()?;
        let (done_tx, done_rx) = mpsc::channel::<Result<(u64, Instant)>>();
        let (stop_tx, stop_rx) = mpsc::channel::<()>();
        let stop_rx = std::sync::Arc::new(std::sync::Mutex::new(stop_rx));
        let last_version = base + self.rounds as u64;
        let threads: Vec<_> = (0..subscribers)
            .map(|i| {
                let mut actor = factory.actor(100 + i as u32)?;
                let done = done_tx.clone();
                let stop = std::sync::Arc::clone(&stop_rx);
                Ok(std::thread::spawn(move || {
                    // Version 0 is the warm-up; then `rounds` timed versions.
                    let mut last = base.checked_sub(1);
                    while last.is_none_or(|v| v < last_version) {
                        // Read in place: the decoder checks the CRC over every byte.
                        let got = actor.recv_weights_with(last, WAIT, &mut |_| {});
                        let at = Instant::now();
                        match got {
                            Ok(Some(v)) => {
                                last = Some(v);
                                let _ = done.send(Ok((v, at)));
                            }
                            Ok(None) => {
                                let _ =
                                    done.send(Err(anyhow::anyhow!("no weights within {WAIT:?}")));
                                return;
                            }
                            Err(e) => {
                                let _ = done.send(Err(e.into()));
                                return;
                            }
                        }
                    }
                    let _ = stop.lock().map(|rx| rx.recv_timeout(WAIT));
                    drop(actor);
                }))
            })
            .collect::<Result<_>>()?;
        let mut weights = buffer.clone();
        let mut times = Vec::new();
        for version in base..=last_version {
            weights.set_version(version);
            // Let every subscriber be connected and idle before timing.
            let _ = learner.poll_peers()?;
            let _ = learner.recv_trajectory_with(Duration::from_millis(50), &mut |_| {})?;
            let t = Instant::now();
            learner.publish_weights(&weights)?;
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
                        if t.elapsed() > WAIT {
                            bail!(
                                "weights {label} v{version}: {seen} of {subscribers} within {WAIT:?}"
                            );
                        }
                    }
                    Err(mpsc::RecvTimeoutError::Disconnected) => bail!("subscribers gone"),
                }
            }
            if version > base {
                times.push((latest - t).as_secs_f64());
            }
        }
        drop(stop_tx);
        for t in threads {
            t.join().map_err(|_| anyhow::anyhow!("subscriber panicked"))?;
        }
        let frame_bytes = Message::Weights(buffer).encoded_len()?;
        let broadcast = median(&mut times);
        let memcpy = memcpy_secs(buffer.data().len(), 5);
        Ok(json!({
            "model": label,
            "bytes": frame_bytes,
            "subscribers": subscribers,
            "broadcast_ms_median": broadcast * 1e3,
            "memcpy_ms": memcpy * 1e3,
            "ratio_to_memcpy": broadcast / memcpy,
        }))
    }
}
