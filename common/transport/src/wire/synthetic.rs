//! Deterministic synthetic messages for benchmarks and transport tests: the content is a pure
//! function of (actor, sequence number), so a receiver can rebuild what it should have got.

use super::{ImageDims, StepRecord, TrajectoryChunk, WeightsBuffer, WeightsBuilder};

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
