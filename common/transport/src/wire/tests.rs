//! Round trips, one test per refusal, and property tests: random and mutated byte strings never
//! panic the decoder, and a valid frame with any byte changed or cut short is refused.

use super::*;
use proptest::prelude::*;

pub(crate) fn sample_chunk(steps: usize, side: u32, map: u32, seed: u8) -> TrajectoryChunk {
    let dims = ImageDims { height: side, width: side, map_height: map, map_width: map };
    let pixels = (side * side) as usize;
    let records = (0..steps)
        .map(|i| StepRecord {
            episode_id: 7 + (i as u64) / 3,
            action_x: (i as u32 * 5) % map,
            action_y: (i as u32 * 3) % map,
            behaviour_log_prob: -1.5 - i as f32,
            value: 0.25 * i as f32,
            reward: if i % 2 == 0 { 0.1 } else { -0.1 },
            done: i % 3 == 2,
        })
        .collect();
    let rgb =
        (0..steps * pixels * 3).map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed)).collect();
    let depth = (0..steps * pixels).map(|i| 0.5 + i as f32 * 1e-3 + f32::from(seed)).collect();
    let valid =
        (0..steps * (map * map) as usize).map(|i| !(i + seed as usize).is_multiple_of(3)).collect();
    TrajectoryChunk::new(3, 42, dims, records, rgb, depth, valid).expect("consistent chunk")
}

pub(crate) fn sample_weights(version: u64) -> WeightsBuffer {
    let mut b = WeightsBuilder::new();
    b.push_f32("conv.weight", &[2, 3], &[1.0, -2.0, 3.5, 0.0, 1e-7, 6.0]).unwrap();
    b.push_f32("conv.bias", &[3], &[0.1, 0.2, 0.3]).unwrap();
    b.push_raw("bn.count", &[1], DType::I64, &5i64.to_le_bytes()).unwrap();
    b.finish(version)
}

#[test]
fn trajectory_round_trip_keeps_every_field() {
    let chunk = sample_chunk(4, 6, 3, 9);
    let frame = Message::Trajectory(&chunk).encode().unwrap();
    assert_eq!(frame.len(), Message::Trajectory(&chunk).encoded_len().unwrap());
    let MessageView::Trajectory(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
    assert_eq!(view.rgb, &chunk.rgb[..]);
    assert_eq!(view.to_owned(), chunk);
}

/// [`sample_chunk`] with safe-cell labels (every other valid cell).
fn labelled_chunk(steps: usize, side: u32, map: u32, seed: u8) -> TrajectoryChunk {
    let chunk = sample_chunk(steps, side, map, seed);
    let safe = chunk.valid.iter().enumerate().map(|(i, v)| *v && i % 2 == 0).collect();
    chunk.with_safe(safe).expect("one label per cell")
}

#[test]
fn safe_cell_labels_round_trip_and_are_absent_from_chunks_without_them() {
    let chunk = labelled_chunk(4, 6, 3, 9);
    let frame = Message::Trajectory(&chunk).encode().unwrap();
    assert_eq!(frame.len(), Message::Trajectory(&chunk).encoded_len().unwrap());
    let MessageView::Trajectory(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
    assert!(view.has_safe());
    assert!((0..view.valid_len()).all(|i| view.safe(i) == chunk.safe[i]));
    assert_eq!(view.to_owned(), chunk);

    let plain = sample_chunk(4, 6, 3, 9);
    let frame = Message::Trajectory(&plain).encode().unwrap();
    let MessageView::Trajectory(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
    assert!(!view.has_safe() && !view.safe(0));
    assert!(view.to_owned().safe.is_empty());

    let err = sample_chunk(2, 2, 1, 0).with_safe(vec![true; 3]).unwrap_err();
    assert!(err.to_string().contains("safe has 3 elements"), "{err}");
}

#[test]
fn cells_the_policy_left_out_round_trip_beside_the_labels() {
    // Of the labelled chunk's valid cells, every third is taken out and marked left out.
    let labelled = labelled_chunk(4, 6, 3, 9);
    let left_out: Vec<bool> =
        labelled.valid.iter().enumerate().map(|(i, v)| *v && i % 3 == 0).collect();
    let mut chunk = labelled.clone();
    chunk.valid = labelled.valid.iter().zip(&left_out).map(|(v, m)| *v && !*m).collect();
    let chunk = chunk.with_masked_out(left_out.clone()).unwrap();
    let frame = Message::Trajectory(&chunk).encode().unwrap();
    assert_eq!(frame.len(), Message::Trajectory(&chunk).encoded_len().unwrap());
    let MessageView::Trajectory(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
    assert!((0..view.valid_len()).all(|i| view.masked_out(i) == left_out[i]));
    assert!((0..view.valid_len()).all(|i| view.safe(i) == chunk.safe[i]));
    assert_eq!(view.to_owned(), chunk);
    // Without labels too; and a chunk without the section reads none.
    let plain = sample_chunk(4, 6, 3, 9);
    let mut unlabelled = plain.clone();
    unlabelled.valid = plain.valid.iter().zip(&left_out).map(|(v, m)| *v && !*m).collect();
    let unlabelled = unlabelled.with_masked_out(left_out).unwrap();
    let frame = Message::Trajectory(&unlabelled).encode().unwrap();
    let MessageView::Trajectory(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
    assert_eq!(view.to_owned(), unlabelled);
    let frame = Message::Trajectory(&plain).encode().unwrap();
    let MessageView::Trajectory(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
    assert!(!view.masked_out(0) && view.to_owned().masked_out.is_empty());
    // A cell both valid and left out, or a section of the wrong size, is refused.
    let both = sample_chunk(2, 2, 1, 0);
    let err = both.clone().with_masked_out(both.valid.clone()).unwrap_err();
    assert!(err.to_string().contains("both in valid and in masked_out"), "{err}");
    let err = both.with_masked_out(vec![false; 3]).unwrap_err();
    assert!(err.to_string().contains("masked_out has 3 elements"), "{err}");
}

#[test]
fn sampled_labels_round_trip_and_a_frame_that_breaks_their_rules_is_refused() {
    // Of the labelled chunk's valid cells, every third keeps its label (every sixth of them
    // sampled); the others are unlabelled, so none of them may read safe.
    let chunk = labelled_chunk(4, 6, 3, 9);
    let labelled: Vec<bool> =
        chunk.valid.iter().enumerate().map(|(i, v)| *v && i % 3 == 0).collect();
    let sampled: Vec<bool> = labelled.iter().enumerate().map(|(i, l)| *l && i % 2 == 0).collect();
    let mut chunk = chunk;
    chunk.safe = chunk.safe.iter().zip(&labelled).map(|(s, l)| *s && *l).collect();
    let chunk = chunk.with_label_sample(labelled.clone(), sampled.clone()).unwrap();
    let mut frame = Message::Trajectory(&chunk).encode().unwrap();
    assert_eq!(frame.len(), Message::Trajectory(&chunk).encoded_len().unwrap());
    let MessageView::Trajectory(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
    assert!(view.has_label_sample());
    assert!((0..view.valid_len()).all(|i| view.labelled(i) == labelled[i]));
    assert!((0..view.valid_len()).all(|i| view.sampled(i) == sampled[i]));
    assert_eq!(view.to_owned(), chunk);
    // Without a sample, every valid cell of a labelled chunk is labelled and none sampled.
    let full = labelled_chunk(4, 6, 3, 9);
    let frame_full = Message::Trajectory(&full).encode().unwrap();
    let MessageView::Trajectory(view) = decode(&frame_full).unwrap() else { panic!("wrong kind") };
    assert!(!view.has_label_sample() && view.to_owned().labelled.is_empty());
    assert!((0..view.valid_len()).all(|i| view.labelled(i) == full.valid[i] && !view.sampled(i)));
    // Building a chunk that breaks a rule is refused, naming it.
    let broken = |labelled: Vec<bool>, sampled: Vec<bool>| {
        full.clone().with_label_sample(labelled, sampled).unwrap_err().to_string()
    };
    let n = full.valid.len();
    let invalid = full.valid.iter().position(|v| !*v).unwrap();
    let mut not_valid = vec![false; n];
    not_valid[invalid] = true;
    assert!(broken(not_valid, vec![false; n]).contains("labelled but not valid"));
    let mut only_sampled = vec![false; n];
    only_sampled[full.valid.iter().position(|v| *v).unwrap()] = true;
    assert!(broken(vec![false; n], only_sampled).contains("sampled but not labelled"));
    assert!(broken(vec![false; n], vec![false; n]).contains("labelled safe but not among"));
    assert!(broken(vec![false; 3], vec![false; 3]).contains("labelled has 3"));
    let unlabelled = sample_chunk(4, 6, 3, 9).with_label_sample(vec![false; n], vec![false; n]);
    assert!(unlabelled.unwrap_err().to_string().contains("without the safe-cell labels"));
    // A peer's frame whose sampled cells are not labelled: refused on decoding, checksum right.
    let sampled_bytes = n.div_ceil(8);
    let len = frame.len();
    frame[len - sampled_bytes..].fill(0xFF);
    reseal(&mut frame);
    let err = decode(&frame).unwrap_err().to_string();
    assert!(err.contains("sampled but not labelled"), "{err}");
}

#[test]
fn weights_round_trip_and_tensor_access() {
    let weights = sample_weights(11);
    let frame = Message::Weights(&weights).encode().unwrap();
    let MessageView::Weights(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
    assert_eq!(view.version, 11);
    assert_eq!(view.hash, crc32c::crc32c(weights.data()));
    let mut bias = [0.0f32; 3];
    view.f32_into("conv.bias", &mut bias).unwrap();
    assert_eq!(bias, [0.1, 0.2, 0.3]);
    assert!(view.f32_into("conv.bias", &mut [0.0; 2]).is_err());
    assert!(view.f32_into("bn.count", &mut [0.0; 1]).is_err());
    assert!(view.f32_into("missing", &mut [0.0; 1]).is_err());
    assert_eq!(view.to_owned(), weights);
    // Offsets are 8-aligned in the buffer and in the frame.
    let bias_entry = view.entry("conv.bias").unwrap();
    assert_eq!(bias_entry.offset % 8, 0);
    assert_eq!((frame.len() - view.data.len()) % 8, 0);
}

#[test]
fn small_messages_round_trip() {
    let hello = synthetic::hello(5, synthetic::peer_spec(16, "ab", "cd"));
    let stop = Control { to: 5, command: Command::Stop };
    let beat = Heartbeat { role: Role::Learner, id: 0, seq: 99 };
    for (msg, check) in [
        (Message::Hello(&hello), Kind::Hello),
        (Message::Heartbeat(&beat), Kind::Heartbeat),
        (Message::Control(&stop), Kind::Control),
    ] {
        let frame = msg.encode().unwrap();
        let view = decode(&frame).unwrap();
        assert_eq!(view.kind(), check);
        match view {
            MessageView::Hello(h) => assert_eq!(h, hello),
            MessageView::Heartbeat(b) => assert_eq!(b, beat),
            MessageView::Control(c) => assert_eq!(c, stop),
            _ => panic!("wrong kind"),
        }
    }
}

#[test]
fn a_hello_of_another_version_is_refused_but_names_its_sender() {
    let hello = synthetic::hello(6, synthetic::peer_spec(16, "ab", "cd"));
    let old = synthetic::hello_frame_of_version(&hello, 0);
    assert!(matches!(decode(&old), Err(WireError::UnsupportedVersion { found: 0, .. })));
    assert_eq!(hello_sender(&old), Some((0, Role::Actor, 6)));
    // This version's Hello decodes; it is not "another version".
    let current = Message::Hello(&hello).encode().unwrap();
    assert_eq!(hello_sender(&current), None);
    // A damaged old Hello, or another kind of old frame, names no one.
    let mut damaged = old.clone();
    let last = damaged.len() - 1;
    damaged[last] ^= 1;
    assert_eq!(hello_sender(&damaged), None);
    let mut chunk = frame();
    chunk[4..6].copy_from_slice(&0u16.to_le_bytes());
    assert_eq!(hello_sender(&chunk), None);
}

#[test]
fn peer_specs_name_their_first_difference() {
    let learner = synthetic::peer_spec(32, "spec", "cods");
    assert_eq!(learner.mismatch(&learner), None);
    let other_size = synthetic::peer_spec(48, "spec", "cods");
    let m = other_size.mismatch(&learner).expect("differs");
    assert_eq!(m.reason, "image_size");
    assert!(m.detail.contains("48×48") && m.detail.contains("32×32"), "{}", m.detail);
    let other_cods = synthetic::peer_spec(32, "spec", "other");
    assert_eq!(other_cods.mismatch(&learner).expect("differs").reason, "cods");
    let other_shape = synthetic::peer_spec(32, "wider", "cods");
    assert_eq!(other_shape.mismatch(&learner).expect("differs").reason, "policy");
}

#[test]
fn inconsistent_chunks_and_weights_are_refused_at_build_time() {
    let dims = ImageDims { height: 2, width: 2, map_height: 1, map_width: 1 };
    let step = StepRecord {
        episode_id: 0,
        action_x: 0,
        action_y: 0,
        behaviour_log_prob: 0.0,
        value: 0.0,
        reward: 0.0,
        done: false,
    };
    let err = TrajectoryChunk::new(0, 0, dims, vec![step], vec![0; 11], vec![0.0; 4], vec![true])
        .unwrap_err();
    assert!(err.to_string().contains("rgb has 11"), "{err}");
    let outside = StepRecord { action_x: 1, ..step };
    assert!(
        TrajectoryChunk::new(0, 0, dims, vec![outside], vec![0; 12], vec![0.0; 4], vec![true])
            .is_err()
    );
    let mut b = WeightsBuilder::new();
    assert!(b.push_f32("a", &[2, 2], &[0.0; 3]).is_err());
    b.push_f32("a", &[1], &[0.0]).unwrap();
    assert!(b.push_f32("a", &[1], &[0.0]).is_err());
    let chunk = sample_chunk(1, 2, 1, 0);
    let msg = Message::Trajectory(&chunk);
    assert!(matches!(msg.encode_into(&mut [0u8; 3]), Err(WireError::Unencodable { .. })));
}

fn frame() -> Vec<u8> {
    Message::Trajectory(&sample_chunk(2, 4, 2, 1)).encode().unwrap()
}

/// Rewrites the checksum so that a header mutation is judged by its own check, not the CRC.
fn reseal(frame: &mut [u8]) {
    let crc = header::frame_crc(frame);
    header::set_crc(frame, crc);
}

#[test]
fn every_refusal_has_its_own_error() {
    let good = frame();
    assert!(matches!(decode(&good[..10]), Err(WireError::Truncated { .. })));
    assert!(matches!(decode(&good[..good.len() - 1]), Err(WireError::Truncated { .. })));
    let mut longer = good.clone();
    longer.push(0);
    assert!(matches!(decode(&longer), Err(WireError::BadLength(_))));

    let mut bad = good.clone();
    bad[0] = b'X';
    assert!(matches!(decode(&bad), Err(WireError::BadMagic { .. })));
    let mut bad = good.clone();
    bad[4] = 9;
    assert!(matches!(decode(&bad), Err(WireError::UnsupportedVersion { found: 9, .. })));
    let mut bad = good.clone();
    bad[6] = 77;
    assert!(matches!(decode(&bad), Err(WireError::UnknownKind(77))));
    let mut bad = good.clone();
    let last = bad.len() - 1;
    bad[last] ^= 0x40;
    assert!(matches!(decode(&bad), Err(WireError::Checksum { .. })));

    // A checksum-valid frame whose kind says weights but whose payload is a trajectory.
    let mut bad = good.clone();
    bad[6] = Kind::Weights as u8;
    reseal(&mut bad);
    assert!(matches!(decode(&bad), Err(WireError::Malformed { kind: "weights", .. })));
    let mut bad = good;
    bad[6] = Kind::Control as u8;
    reseal(&mut bad);
    assert!(matches!(decode(&bad), Err(WireError::Malformed { kind: "control", .. })));
}

#[test]
fn corrupted_weights_bytes_fail_the_checksum() {
    let mut frame = Message::Weights(&sample_weights(1)).encode().unwrap();
    let last = frame.len() - 3;
    frame[last] ^= 1;
    assert!(matches!(decode(&frame), Err(WireError::Checksum { .. })));
}

fn valid_frames() -> Vec<Vec<u8>> {
    vec![
        frame(),
        Message::Trajectory(&labelled_chunk(3, 4, 2, 5)).encode().unwrap(),
        Message::Weights(&sample_weights(3)).encode().unwrap(),
        Message::Control(&Control { to: 1, command: Command::Pause }).encode().unwrap(),
        Message::Control(&Control {
            to: 2,
            command: Command::Refused { reason: "cods".into(), detail: "differs".into() },
        })
        .encode()
        .unwrap(),
        Message::Hello(&synthetic::hello(1, synthetic::peer_spec(32, "a", "b"))).encode().unwrap(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode(&bytes);
    }

    #[test]
    fn random_payload_behind_a_valid_header_never_panics(
        kind in 1u8..=5,
        payload in proptest::collection::vec(any::<u8>(), 0..512),
    ) {
        // A sealed frame: checksum right, so the payload parsers themselves are exercised.
        let mut frame = vec![0u8; HEADER_LEN + payload.len()];
        frame[HEADER_LEN..].copy_from_slice(&payload);
        header::write_header(&mut frame[..HEADER_LEN], Kind::from_code(kind).unwrap(), payload.len());
        let crc = header::frame_crc(&frame);
        header::set_crc(&mut frame, crc);
        let _ = decode(&frame);
    }

    #[test]
    fn any_changed_byte_is_refused(which in 0usize..5, pos in any::<prop::sample::Index>(), flip in 1u8..=255) {
        let mut frame = valid_frames().swap_remove(which);
        let i = pos.index(frame.len());
        frame[i] ^= flip;
        prop_assert!(decode(&frame).is_err());
    }

    #[test]
    fn any_cut_is_refused(which in 0usize..5, pos in any::<prop::sample::Index>()) {
        let frame = valid_frames().swap_remove(which);
        let cut = pos.index(frame.len());
        prop_assert!(decode(&frame[..cut]).is_err());
    }

    #[test]
    fn random_chunks_round_trip(steps in 0usize..4, side in 1u32..6, map in 1u32..4, seed in any::<u8>()) {
        let chunk = sample_chunk(steps, side, map, seed);
        let frame = Message::Trajectory(&chunk).encode().unwrap();
        let MessageView::Trajectory(view) = decode(&frame).unwrap() else { panic!("wrong kind") };
        prop_assert_eq!(view.to_owned(), chunk);
    }
}

/// `config/paper.toml`'s frame limit holds a full chunk at the paper's image size (256² RGB-D
/// steps are about 0.46 MB each: the default 4 MiB limit refused chunks of 9 steps and more).
#[test]
fn a_full_chunk_at_the_paper_size_fits_paper_tomls_frame_limit() {
    // At run time (cargo sets it for tests): a shared build folder keeps the compile-time path
    // of whichever checkout built this crate.
    let crate_dir = std::env::var_os("CARGO_MANIFEST_DIR").expect("run by cargo test");
    let path = std::path::Path::new(&crate_dir).join("../../config/paper.toml");
    let paper = pickfleet_config::load(Some(&path), &[]).unwrap();
    let side = paper.sim.camera.resolution as u32;
    let chunk = super::synthetic::trajectory(0, 0, side, paper.actor.chunk_steps);
    let len = Message::Trajectory(&chunk).encoded_len().unwrap();
    assert!(
        len <= paper.transport.max_trajectory_bytes,
        "a {}-step chunk at {side}² is {len} bytes, over transport.max_trajectory_bytes = {}",
        paper.actor.chunk_steps,
        paper.transport.max_trajectory_bytes
    );
}
