//! `transport-peer`: the second process of the transport tests.
//!
//! - `transport-peer actor ID CHUNKS [--set k=v]…` — an actor that sends CHUNKS synthetic chunks,
//!   prints `sent CHUNKS`, then idles until it is killed (the killed-publisher test).
//! - `transport-peer netns-actor ID CHUNKS [--set k=v]…` — waits for weights, checks them, sends
//!   CHUNKS chunks and exits 0.
//! - `transport-peer netns-learner CHUNKS WEIGHTS_BYTES [--set k=v]…` — publishes weights,
//!   receives CHUNKS chunks from actor 1 and checks each, waits for the actor to leave, exits 0.
//! - `transport-peer old-actor ID VERSION [--config FILE] [--set k=v]…` — an actor of another build: sends a
//!   Hello of wire format VERSION until the learner answers; prints `refused REASON: DETAIL`
//!   and exits 3 when refused, exits 1 when accepted or after 60 s without an answer.
//! - `transport-peer flood BYTES COUNT IDS [--config FILE] [--set k=v]…` — not a pickfleet
//!   endpoint but a raw zenoh session connecting to `transport.zenoh.connect`: puts COUNT frames
//!   of BYTES bytes and COUNT of `transport.max_trajectory_bytes` + 1 on actor 0's key, then IDS
//!   small chunks under made-up ids from `transport.max_actors` up, each on its own key
//!   `traj/ID`, then six junk frames on actor 0's key with made-up stream numbers (`NUMBERED`)
//!   and an unnumbered Hello of the previous wire format; prints what it sent and exits 0.
//! - `transport-peer stress-learner SECS [--set k=v]…` — publishes 1 MB weights every 200 ms and
//!   receives chunks of actor 1 until it has left after SECS s; prints one JSON line: chunks
//!   received, duplicates, out of order, lost and counted (`pickfleet_transport_lost_total`),
//!   refused as repeats (`refused_total{reason="sequence"}`), weights published, TLS encrypters
//!   made.
//! - `transport-peer stress-actor ID SECS [--set k=v]…` — sends chunks of about 1 MB (numbered
//!   from 0) for SECS s, taking the newest weights between sends; prints one JSON line: chunks
//!   attempted, sent, dropped and counted (the send timed out), weights versions taken, TLS
//!   encrypters made.
//! - `transport-peer router ENDPOINT` — a zenoh router (zenoh's own routing, as `zenohd` runs it,
//!   without plugins) listening on ENDPOINT, multicast scouting off; prints `router listening`
//!   and routes until it is killed.

use anyhow::{Context, Result, bail, ensure};
use pickfleet_transport::sequence::StreamNumber;
use pickfleet_transport::wire::{Command, FORMAT_VERSION, synthetic};
use pickfleet_transport::{PeerEvent, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use std::io::Write;
use std::time::{Duration, Instant};

/// Image side of the chunks the peers exchange (small: the tests check behaviour, not speed).
const SIDE: u32 = 16;
const STEPS: usize = 4;
const DEADLINE: Duration = Duration::from_secs(60);

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (positional, overrides, file) = split_overrides(&args)?;
    let config = match file {
        Some(file) => pickfleet_config::load(Some(std::path::Path::new(&file)), &overrides)?,
        None => pickfleet_config::load_str("", "transport-peer", &overrides)?,
    };
    let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
    match positional.as_slice() {
        [mode, id, chunks] if mode == "actor" => {
            let mut actor = factory.actor(id.parse()?)?;
            let chunks: u64 = chunks.parse()?;
            for seq in 0..chunks {
                actor.send_trajectory(&synthetic::trajectory(
                    actor.actor_id(),
                    seq,
                    SIDE,
                    STEPS,
                ))?;
            }
            println!("sent {chunks}");
            std::io::stdout().flush()?;
            loop {
                std::thread::sleep(Duration::from_secs(3600));
            }
        }
        [mode, id, chunks] if mode == "netns-actor" => {
            let mut actor = factory.actor(id.parse()?)?;
            let weights = actor
                .recv_weights(None, DEADLINE)?
                .context("no weights from the learner within 60 s")?;
            let expected = synthetic::weights(weights.version(), weights.data().len());
            ensure!(
                weights == expected,
                "weights v{} differ from what was sent",
                weights.version()
            );
            for seq in 0..chunks.parse()? {
                actor.send_trajectory(&synthetic::trajectory(
                    actor.actor_id(),
                    seq,
                    SIDE,
                    STEPS,
                ))?;
            }
            // Let the last chunk leave before the session closes.
            std::thread::sleep(Duration::from_millis(500));
            println!("actor: weights v{} checked, {chunks} chunks sent", weights.version());
            Ok(())
        }
        [mode, chunks, weights_bytes] if mode == "netns-learner" => {
            let chunks: u64 = chunks.parse()?;
            let mut learner = factory.learner()?;
            learner.publish_weights(&synthetic::weights(3, weights_bytes.parse()?))?;
            let deadline = Instant::now() + DEADLINE;
            let (mut joined, mut left, mut received) = (false, false, 0u64);
            while !(left && received == chunks) {
                ensure!(
                    Instant::now() < deadline,
                    "learner: timed out (joined {joined}, {received} chunks, left {left})"
                );
                if let Some(chunk) = learner.recv_trajectory(Duration::from_millis(100))? {
                    ensure!(
                        chunk == synthetic::trajectory(1, received, SIDE, STEPS),
                        "chunk {received} differs or is out of order"
                    );
                    received += 1;
                }
                for event in learner.poll_peers()? {
                    match event {
                        PeerEvent::Joined(1) => joined = true,
                        PeerEvent::Left(1) => left = true,
                        other => bail!("unexpected peer event {other:?}"),
                    }
                }
            }
            ensure!(joined, "the actor never showed up as joined");
            println!("learner: {received} chunks checked, actor joined and left");
            Ok(())
        }
        [mode, id, version] if mode == "old-actor" => {
            let id: u32 = id.parse()?;
            let mut actor = factory.actor(id)?;
            let hello = synthetic::hello(id, synthetic::peer_spec(SIDE, "", ""));
            let frame = synthetic::hello_frame_of_version(&hello, version.parse()?);
            let deadline = Instant::now() + DEADLINE;
            while Instant::now() < deadline {
                actor.send_frame(&frame)?;
                match actor.recv_control(Duration::from_secs(1))?.map(|c| c.command) {
                    Some(Command::Refused { reason, detail }) => {
                        println!("refused {reason}: {detail}");
                        std::io::stdout().flush()?;
                        std::process::exit(3);
                    }
                    Some(Command::Accepted) => {
                        bail!("the learner accepted a Hello of version {version}")
                    }
                    _ => {}
                }
            }
            bail!("no answer from the learner within {DEADLINE:?}")
        }
        [mode, secs] if mode == "stress-learner" => stress_learner(&factory, secs.parse()?),
        [mode, id, secs] if mode == "stress-actor" => {
            stress_actor(&factory, id.parse()?, secs.parse()?)
        }
        [mode, bytes, count, ids] if mode == "flood" => {
            flood(&config.transport, bytes.parse()?, count.parse()?, ids.parse()?)
        }
        [mode, endpoint] if mode == "router" => router(endpoint),
        _ => bail!(
            "usage: transport-peer actor ID CHUNKS | netns-actor ID CHUNKS | netns-learner CHUNKS WEIGHTS_BYTES | old-actor ID VERSION | flood BYTES COUNT IDS | stress-learner SECS | stress-actor ID SECS | router ENDPOINT, then --set k=v…"
        ),
    }
}

/// A raw zenoh session (not a pickfleet endpoint) in `mode` (`peer`, `router`), multicast
/// scouting off, listening on `listen` and connecting to `connect`.
fn raw_session(mode: &str, listen: &[String], connect: &[String]) -> Result<zenoh::Session> {
    use zenoh::Wait;
    let mut zc = zenoh::Config::default();
    for (key, value) in [
        ("mode", serde_json::to_string(mode)?),
        ("scouting/multicast/enabled", "false".to_string()),
        ("listen/endpoints", serde_json::to_string(listen)?),
        ("connect/endpoints", serde_json::to_string(connect)?),
    ] {
        zc.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key}: {e}"))?;
    }
    zenoh::open(zc).wait().map_err(|e| anyhow::anyhow!("zenoh {mode} session: {e}"))
}

/// The `router` mode: see the module's docs.
fn router(endpoint: &str) -> Result<()> {
    let _session = raw_session("router", &[endpoint.to_string()], &[])?;
    println!("router listening on {endpoint}");
    std::io::stdout().flush()?;
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

/// Positional arguments, `--set` overrides and the `--config` file, if any.
fn split_overrides(args: &[String]) -> Result<(Vec<String>, Vec<String>, Option<String>)> {
    let mut positional = Vec::new();
    let mut overrides = Vec::new();
    let mut file = None;
    let mut it = args.iter();
    while let Some(arg) = it.next() {
        if arg == "--set" {
            overrides.push(it.next().context("--set needs key=value")?.clone());
        } else if arg == "--config" {
            file = Some(it.next().context("--config needs a file")?.clone());
        } else {
            positional.push(arg.clone());
        }
    }
    Ok((positional, overrides, file))
}

/// The stream numbers of what `flood` puts last on actor 0's key, 64 junk bytes each. The
/// learner counts 3 lost (2, 3, 4), refuses the repeated 5 and the unnumbered frame, and counts
/// 2 lost for stream 8's first frame being its third.
const NUMBERED: [Option<StreamNumber>; 6] = {
    const fn at(stream: u64, seq: u64) -> Option<StreamNumber> {
        Some(StreamNumber { stream, seq })
    }
    [at(7, 0), at(7, 1), at(7, 5), at(7, 5), None, at(8, 2)]
};

/// The `flood` mode: see the module's docs.
fn flood(
    transport: &pickfleet_config::TransportConfig,
    bytes: usize,
    count: usize,
    ids: u64,
) -> Result<()> {
    use zenoh::Wait;
    let z = &transport.zenoh;
    let session = raw_session("peer", &[], &z.connect)?;
    let deadline = Instant::now() + DEADLINE;
    while session.info().peers_zid().wait().next().is_none() {
        ensure!(Instant::now() < deadline, "no peer at {:?} within {DEADLINE:?}", z.connect);
        std::thread::sleep(Duration::from_millis(100));
    }
    // A put with the stream number an actor would attach, or none.
    let put_numbered =
        |key: String, payload: zenoh::bytes::ZBytes, number: Option<StreamNumber>| {
            session
                .put(key, payload)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .attachment(number.map(|n| n.to_bytes().to_vec()))
                .wait()
                .map_err(|e| anyhow::anyhow!("put: {e}"))
        };
    let put = |key: String, payload: zenoh::bytes::ZBytes| put_numbered(key, payload, None);
    let prefix = &z.key_prefix;
    let over = transport.max_trajectory_bytes + 1;
    for size in [bytes, over] {
        let frame = zenoh::bytes::ZBytes::from(vec![0xA5u8; size]);
        for _ in 0..count {
            put(format!("{prefix}/traj/0"), frame.clone())?;
        }
    }
    // splitmix64: made-up ids, the same on every run.
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let low = transport.max_actors as u64;
    for _ in 0..ids {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut x = state;
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        let id = (low + (x ^ (x >> 31)) % (u64::from(u32::MAX) + 1 - low)) as u32;
        let chunk =
            pickfleet_transport::wire::Message::Trajectory(&synthetic::trajectory(id, 0, 4, 1))
                .encode()?;
        put(format!("{prefix}/traj/{id}"), chunk.into())?;
    }
    // Then junk under actor 0's key with made-up stream numbers (see `NUMBERED`).
    for number in NUMBERED {
        put_numbered(format!("{prefix}/traj/0"), vec![0x5Au8; 64].into(), number)?;
    }
    // And a Hello of the format before stream numbers, unnumbered, as an older actor 0 sends it.
    let older = synthetic::hello(0, synthetic::peer_spec(4, "", ""));
    let older = synthetic::hello_frame_of_version(&older, FORMAT_VERSION - 1);
    put(format!("{prefix}/traj/0"), older.into())?;
    // Let the last puts leave before the session closes.
    std::thread::sleep(Duration::from_secs(1));
    println!(
        "sent {count} frames of {bytes} bytes, {count} of {over} bytes, {ids} chunks under ids from {low} up"
    );
    std::io::stdout().flush()?;
    Ok(())
}

/// Image side and steps of the stress chunks: about 1 MB each.
const STRESS_SIDE: u32 = 192;
const STRESS_STEPS: usize = 4;
/// Bytes of the stress weights.
const STRESS_WEIGHTS: usize = 1 << 20;

/// The `stress-learner` mode: see the module's docs.
fn stress_learner(factory: &TransportFactory, secs: u64) -> Result<()> {
    let mut learner = factory.learner()?;
    let started = Instant::now();
    let deadline = started + Duration::from_secs(secs) + DEADLINE;
    let (mut received, mut duplicates, mut reordered, mut published) = (0u64, 0u64, 0u64, 0u64);
    let mut seen = std::collections::BTreeSet::new();
    let mut last = None;
    let mut next_publish = started;
    let mut left = false;
    while !(left && started.elapsed() >= Duration::from_secs(secs)) {
        ensure!(Instant::now() < deadline, "learner: actor 1 never left");
        if Instant::now() >= next_publish {
            published += 1;
            learner.publish_weights(&synthetic::weights(published, STRESS_WEIGHTS))?;
            next_publish += Duration::from_millis(200);
        }
        if let Some(chunk) = learner.recv_trajectory(Duration::from_millis(50))? {
            let seq = chunk.policy_version;
            ensure!(
                chunk == synthetic::trajectory(1, seq, STRESS_SIDE, STRESS_STEPS),
                "chunk {seq} arrived changed"
            );
            received += 1;
            duplicates += u64::from(!seen.insert(seq));
            reordered += u64::from(last.is_some_and(|l| seq < l));
            last = Some(seq);
        }
        for event in learner.poll_peers()? {
            match event {
                PeerEvent::Left(1) => left = true,
                PeerEvent::Joined(1) => left = false,
                _ => {}
            }
        }
    }
    println!(
        "{}",
        serde_json::json!({
            "received": received, "duplicates": duplicates, "reordered": reordered,
            "lost": factory.metrics().lost_total(),
            "repeats": factory.metrics().refused_by_learner_total("sequence"),
            "published": published, "encrypters": pickfleet_transport_zenoh::tls_encrypters_made(),
        })
    );
    Ok(())
}

/// The `stress-actor` mode: see the module's docs.
fn stress_actor(factory: &TransportFactory, id: u32, secs: u64) -> Result<()> {
    let mut actor = factory.actor(id)?;
    let mut version =
        actor.recv_weights(None, DEADLINE)?.context("no weights within 60 s")?.version();
    let (mut attempted, mut sent, mut dropped, mut taken) = (0u64, 0u64, 0u64, 1u64);
    let until = Instant::now() + Duration::from_secs(secs);
    while Instant::now() < until {
        // The chunk's seq travels as its policy version.
        let chunk = synthetic::trajectory(id, attempted, STRESS_SIDE, STRESS_STEPS);
        attempted += 1;
        match actor.send_trajectory(&chunk) {
            Ok(()) => sent += 1,
            Err(pickfleet_transport::TransportError::SendTimeout { .. }) => dropped += 1,
            Err(e) => return Err(e.into()),
        }
        if let Some(newer) = actor.recv_weights(Some(version), Duration::ZERO)? {
            version = newer.version();
            taken += 1;
        }
    }
    // Let the last chunk leave before the session closes.
    std::thread::sleep(Duration::from_secs(1));
    println!(
        "{}",
        serde_json::json!({
            "attempted": attempted, "sent": sent, "dropped": dropped, "weights": taken,
            "encrypters": pickfleet_transport_zenoh::tls_encrypters_made(),
        })
    );
    Ok(())
}
