//! Deterministic synthetic messages for benchmarks and transport tests: the content is a pure
//! function of (actor, sequence number), so a receiver can rebuild what it should have got.

use super::{
    FORMAT_VERSION, Hello, ImageDims, Message, PeerSpec, Role, StepRecord, TrajectoryChunk,
    WeightsBuffer, WeightsBuilder, header,
};

/// Chunk number `seq` of actor `actor_id`: `steps` steps of `side`² RGB-D with a (`side`/2)²
/// action map. `policy_version` and every step's `episode_id` carry `seq`.
pub fn trajectory(actor_id: u32, seq: u64, side: u32, steps: usize) -> TrajectoryChunk {
    let map = (side / 2).max(1);
    let dims = ImageDims { height: side, width: side, map_height: map, map_width: map };
    let pixels = (side as usize) * (side as usize);
    let salt = (u64::from(actor_id) << 32) ^ seq;
    let records = (0..steps)
        .map(|i| StepRecord {
            episode_id: seq,
            action_x: (i as u32 * 7 + actor_id) % map,
            action_y: (i as u32 * 3 + seq as u32) % map,
            behaviour_log_prob: -(i as f32) - 0.5,
            value: seq as f32 * 0.01,
            reward: if i % 2 == 0 { 0.1 } else { -0.1 },
            done: i + 1 == steps,
        })
        .collect();
    let rgb =
        (0..steps * pixels * 3).map(|i| (i as u64 ^ salt).wrapping_mul(0x9E37) as u8).collect();
    let depth =
        (0..steps * pixels).map(|i| 0.4 + ((i as u64 ^ salt) % 1000) as f32 * 1e-4).collect();
    let valid =
        (0..steps * (map * map) as usize).map(|i| !(i as u64 + salt).is_multiple_of(5)).collect();
    TrajectoryChunk::new(actor_id, seq, dims, records, rgb, depth, valid)
        .expect("synthetic chunks are consistent")
}

/// Weights of about `total_bytes` (f32 tensors of at most 4 MiB each), version `version`;
/// values depend on `version`.
pub fn weights(version: u64, total_bytes: usize) -> WeightsBuffer {
    const TENSOR_VALUES: usize = 1 << 20;
    let mut builder = WeightsBuilder::new();
    let mut left = (total_bytes / 4).max(1);
    let mut index = 0;
    while left > 0 {
        let n = left.min(TENSOR_VALUES);
        let values: Vec<f32> =
            (0..n).map(|i| ((i + index * 31) % 977) as f32 * 1e-3 + version as f32).collect();
        builder
            .push_f32(&format!("layer{index}.weight"), &[n as u64], &values)
            .expect("unique names, matching shapes");
        left -= n;
        index += 1;
    }
    builder.finish(version)
}

/// The spec of [`trajectory`]'s chunks of side `side` (policy and CODs hashes as given).
pub fn peer_spec(side: u32, policy_spec_sha256: &str, cods_sha256: &str) -> PeerSpec {
    let map = (side / 2).max(1);
    PeerSpec {
        image: (side, side),
        action_map: (map, map),
        policy_variant: "cods_depth".into(),
        policy_spec_sha256: policy_spec_sha256.into(),
        cods_sha256: cods_sha256.into(),
        env_sha256: "synthetic-env".into(),
    }
}

/// A Hello of actor `id` with `spec`, speaking this build's format version.
pub fn hello(id: u32, spec: PeerSpec) -> Hello {
    Hello {
        role: Role::Actor,
        id,
        format_version: FORMAT_VERSION,
        pid: std::process::id(),
        host: "synthetic".into(),
        spec,
    }
}

/// `hello` encoded as a frame of format version `version` (header and checksum rewritten): what
/// a peer of another version sends.
pub fn hello_frame_of_version(hello: &Hello, version: u16) -> Vec<u8> {
    let mut frame = Message::Hello(hello).encode().expect("a Hello encodes");
    frame[4..6].copy_from_slice(&version.to_le_bytes());
    let crc = header::frame_crc(&frame);
    header::set_crc(&mut frame, crc);
    frame
}
