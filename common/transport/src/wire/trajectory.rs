//! Trajectory chunks: consecutive environment steps of one actor, the learner's input.
//!
//! Payload: a postcard meta block (actor id, policy version, image sizes, per-step scalars), then
//! the images raw — RGB u8 `[steps × H × W × 3]`, depth f32 LE `[steps × H × W]` (4-aligned), the
//! valid mask of the action map bit-packed LSB-first `[steps × h × w]`, and, when the chunk has
//! them, the planner's safe-cell labels, the cells the policy left out of the valid mask and
//! (sampled labels) the cells labelled and those of them sampled, packed the same way — no
//! per-element encoding.

use super::codec::{
    Reader, Writer, align_up, checked_product, f32s_from_le, meta_block_len, meta_bytes,
};
use super::{HEADER_LEN, WireError};
use serde::{Deserialize, Serialize};

const KIND: &str = "trajectory";

/// Image sizes of a chunk: the camera image (RGB and depth) and the action map (valid mask,
/// action pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageDims {
    pub height: u32,
    pub width: u32,
    pub map_height: u32,
    pub map_width: u32,
}

impl ImageDims {
    fn pixels(&self) -> Result<usize, WireError> {
        checked_product(KIND, &[u64::from(self.height), u64::from(self.width)])
    }
    fn map_pixels(&self) -> Result<usize, WireError> {
        checked_product(KIND, &[u64::from(self.map_height), u64::from(self.map_width)])
    }
}

/// The scalars of one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// The episode this step belongs to (a chunk may cross an episode boundary).
    pub episode_id: u64,
    /// Chosen pixel of the action map, column.
    pub action_x: u32,
    /// Chosen pixel of the action map, row.
    pub action_y: u32,
    /// Log-probability of the action under the behaviour (actor's) policy.
    pub behaviour_log_prob: f32,
    /// The actor's value estimate of the observation.
    pub value: f32,
    pub reward: f32,
    /// The step ended its episode.
    pub done: bool,
}

#[derive(Serialize, Deserialize)]
struct Meta {
    actor_id: u32,
    policy_version: u64,
    dims: ImageDims,
    steps: Vec<StepRecord>,
    /// The safe-cell labels follow the valid mask.
    has_safe: bool,
    /// The cells the policy left out follow (after the labels, if any).
    has_masked_out: bool,
    /// The labelled cells, then the sampled ones, follow (after the masked-out cells, if any).
    has_label_sample: bool,
}

/// Consecutive steps of one actor, with their observations. Build it with [`TrajectoryChunk::new`]
/// (which checks the sizes); a chunk decoded from the wire has passed the same checks.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryChunk {
    pub actor_id: u32,
    /// Version of the weights that chose these actions.
    pub policy_version: u64,
    pub dims: ImageDims,
    pub steps: Vec<StepRecord>,
    /// `[steps × H × W × 3]` RGB bytes.
    pub rgb: Vec<u8>,
    /// `[steps × H × W]` depth in metres.
    pub depth: Vec<f32>,
    /// `[steps × h × w]` valid-action mask of the action map: the cells the action was drawn
    /// from (with a safety head, the height-valid cells it predicted safe).
    pub valid: Vec<bool>,
    /// `[steps × h × w]` the valid cells the arm's planner found clear (`sim.grasp.plan_labels`),
    /// or empty: a chunk without labels. Set with [`TrajectoryChunk::with_safe`].
    pub safe: Vec<bool>,
    /// `[steps × h × w]` the height-valid cells the policy left out of `valid` before choosing
    /// (those its safety head predicted unsafe; a greedy policy's cells already tried on the
    /// same scene), or empty: none left out. `valid` | `masked_out` is the height-valid mask.
    /// Set with [`TrajectoryChunk::with_masked_out`].
    pub masked_out: Vec<bool>,
    /// `[steps × h × w]` with sampled labels (`sim.grasp.label_top`, `label_sample`): the cells
    /// whose `safe` entry is a label (the rest are unlabelled), or empty: every valid cell is.
    /// Set with [`TrajectoryChunk::with_label_sample`].
    pub labelled: Vec<bool>,
    /// `[steps × h × w]` the labelled cells drawn uniformly from the valid cells outside the
    /// policy's top ones (the rest of `labelled`), or empty with `labelled`. Each stands for
    /// [`label_weight`] cells of that rest.
    pub sampled: Vec<bool>,
}

/// The weight of each sampled cell of a step ([`TrajectoryChunk::sampled`]): the valid cells
/// that were not among the policy's top ones (`rest`), per cell sampled from them (`sampled`).
/// Weighing each sampled cell by it, a sum over the top cells and the sampled ones estimates the
/// same sum over every valid cell without bias (Horvitz–Thompson, sampling without
/// replacement). 0 when nothing was sampled.
pub fn label_weight(rest: usize, sampled: usize) -> f32 {
    if sampled == 0 { 0.0 } else { rest as f32 / sampled as f32 }
}

impl TrajectoryChunk {
    /// A chunk from plain vectors; refuses sizes that do not match `dims` × steps and action
    /// pixels outside the action map.
    pub fn new(
        actor_id: u32,
        policy_version: u64,
        dims: ImageDims,
        steps: Vec<StepRecord>,
        rgb: Vec<u8>,
        depth: Vec<f32>,
        valid: Vec<bool>,
    ) -> Result<Self, WireError> {
        let chunk = Self {
            actor_id,
            policy_version,
            dims,
            steps,
            rgb,
            depth,
            valid,
            safe: vec![],
            masked_out: vec![],
            labelled: vec![],
            sampled: vec![],
        };
        chunk.check().map_err(|reason| WireError::unencodable(KIND, reason))?;
        Ok(chunk)
    }

    /// The chunk with the planner's safe-cell labels, one per valid-mask entry (`safe.len()`
    /// must equal `valid.len()`).
    pub fn with_safe(mut self, safe: Vec<bool>) -> Result<Self, WireError> {
        self.safe = safe;
        self.check().map_err(|reason| WireError::unencodable(KIND, reason))?;
        Ok(self)
    }

    /// The chunk with the cells the policy left out of the valid mask, one per valid-mask
    /// entry (`masked_out.len()` must equal `valid.len()`, and no cell may be in both).
    pub fn with_masked_out(mut self, masked_out: Vec<bool>) -> Result<Self, WireError> {
        self.masked_out = masked_out;
        self.check().map_err(|reason| WireError::unencodable(KIND, reason))?;
        Ok(self)
    }

    /// The chunk with sampled labels: the cells `labelled` (their `safe` entries are labels;
    /// they must be valid cells) and of them those `sampled` uniformly (see
    /// [`TrajectoryChunk::sampled`]); both one per valid-mask entry, with `safe` set before.
    pub fn with_label_sample(
        mut self,
        labelled: Vec<bool>,
        sampled: Vec<bool>,
    ) -> Result<Self, WireError> {
        self.labelled = labelled;
        self.sampled = sampled;
        self.check().map_err(|reason| WireError::unencodable(KIND, reason))?;
        Ok(self)
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    fn check(&self) -> Result<(), String> {
        let sizes = Sizes::of(&self.dims, self.steps.len()).map_err(|e| e.to_string())?;
        check_steps(&self.dims, &self.steps)?;
        for (name, got, want) in [
            ("rgb", self.rgb.len(), sizes.rgb),
            ("depth", self.depth.len(), sizes.depth),
            ("valid", self.valid.len(), sizes.valid),
        ] {
            if got != want {
                return Err(format!("{name} has {got} elements, {want} expected"));
            }
        }
        if !self.safe.is_empty() && self.safe.len() != sizes.valid {
            let got = self.safe.len();
            return Err(format!("safe has {got} elements, {} (or none) expected", sizes.valid));
        }
        if !self.masked_out.is_empty() {
            if self.masked_out.len() != sizes.valid {
                let got = self.masked_out.len();
                return Err(format!(
                    "masked_out has {got} elements, {} (or none) expected",
                    sizes.valid
                ));
            }
            if let Some(i) = self.valid.iter().zip(&self.masked_out).position(|(v, m)| *v && *m) {
                return Err(format!("cell {i} is both in valid and in masked_out"));
            }
        }
        if !self.labelled.is_empty() || !self.sampled.is_empty() {
            let n = sizes.valid;
            if self.labelled.len() != n || self.sampled.len() != n {
                let (l, s) = (self.labelled.len(), self.sampled.len());
                return Err(format!(
                    "labelled has {l} and sampled {s} elements, {n} each expected"
                ));
            }
            check_label_sample(
                n,
                !self.safe.is_empty(),
                |i| self.valid[i],
                |i| self.safe[i],
                |i| self.labelled[i],
                |i| self.sampled[i],
            )?;
        }
        Ok(())
    }

    fn meta(&self) -> Result<Vec<u8>, WireError> {
        meta_bytes(
            KIND,
            &Meta {
                actor_id: self.actor_id,
                policy_version: self.policy_version,
                dims: self.dims,
                steps: self.steps.clone(),
                has_safe: !self.safe.is_empty(),
                has_masked_out: !self.masked_out.is_empty(),
                has_label_sample: !self.labelled.is_empty(),
            },
        )
    }

    /// Payload length in bytes.
    pub(crate) fn payload_len(&self) -> Result<usize, WireError> {
        let sizes = Sizes::of(&self.dims, self.steps.len())?;
        let packed = |flags: &[bool]| if flags.is_empty() { 0 } else { sizes.valid.div_ceil(8) };
        Ok(sizes.payload_len(self.meta()?.len())
            + packed(&self.safe)
            + packed(&self.masked_out)
            + packed(&self.labelled)
            + packed(&self.sampled))
    }

    /// Writes the payload into `w` (sized by [`Self::payload_len`]).
    pub(crate) fn write_payload(&self, w: &mut Writer<'_>) -> Result<(), WireError> {
        self.check().map_err(|reason| WireError::unencodable(KIND, reason))?;
        w.put_meta(&self.meta()?);
        w.put(&self.rgb);
        w.pad_to(4);
        w.put_f32s(&self.depth);
        pack_bits(&self.valid, w.next(self.valid.len().div_ceil(8)));
        for flags in [&self.safe, &self.masked_out, &self.labelled, &self.sampled] {
            if !flags.is_empty() {
                pack_bits(flags, w.next(flags.len().div_ceil(8)));
            }
        }
        Ok(())
    }
}

/// The rules of sampled labels, for a chunk built here and one decoded alike (entry `i` of
/// `n`, read through the four accessors): labels present, every labelled cell valid, every
/// sampled one labelled, and no cell outside the labelled ones labelled safe.
fn check_label_sample(
    n: usize,
    has_safe: bool,
    valid: impl Fn(usize) -> bool,
    safe: impl Fn(usize) -> bool,
    labelled: impl Fn(usize) -> bool,
    sampled: impl Fn(usize) -> bool,
) -> Result<(), String> {
    if !has_safe {
        return Err("labelled cells without the safe-cell labels".into());
    }
    for i in 0..n {
        let (l, s) = (labelled(i), sampled(i));
        if l && !valid(i) {
            return Err(format!("cell {i} is labelled but not valid"));
        }
        if s && !l {
            return Err(format!("cell {i} is sampled but not labelled"));
        }
        if !l && safe(i) {
            return Err(format!("cell {i} is labelled safe but not among the labelled cells"));
        }
    }
    Ok(())
}

/// Packs `flags` LSB-first into `bits` (`flags.len().div_ceil(8)` bytes, every one written).
/// Eight flags at a time: as bytes 0/1 of a little-endian u64, one multiplication gathers them
/// into the top byte (flag `i` lands on bit `56 + i`; no two partial products overlap).
fn pack_bits(flags: &[bool], bits: &mut [u8]) {
    const GATHER: u64 = 0x0102_0408_1020_4080;
    let mut eights = flags.chunks_exact(8);
    for (byte, eight) in bits.iter_mut().zip(&mut eights) {
        let lanes = u64::from_le_bytes(std::array::from_fn(|i| u8::from(eight[i])));
        *byte = (lanes.wrapping_mul(GATHER) >> 56) as u8;
    }
    let rest = eights.remainder();
    if let Some(last) = bits.last_mut()
        && !rest.is_empty()
    {
        *last = rest.iter().enumerate().fold(0, |acc, (i, &v)| acc | (u8::from(v) << i));
    }
}

/// Flag `i` of flags packed by [`pack_bits`].
fn bit_at(bits: &[u8], i: usize) -> bool {
    bits[i / 8] & (1 << (i % 8)) != 0
}

fn check_steps(dims: &ImageDims, steps: &[StepRecord]) -> Result<(), String> {
    for (i, s) in steps.iter().enumerate() {
        if s.action_x >= dims.map_width || s.action_y >= dims.map_height {
            return Err(format!(
                "step {i}: action pixel ({}, {}) is outside the {}×{} action map",
                s.action_x, s.action_y, dims.map_width, dims.map_height
            ));
        }
    }
    Ok(())
}

/// Element counts of the raw sections.
struct Sizes {
    rgb: usize,
    depth: usize,
    valid: usize,
}

impl Sizes {
    fn of(dims: &ImageDims, steps: usize) -> Result<Self, WireError> {
        let steps = steps as u64;
        let pixels = dims.pixels()? as u64;
        Ok(Self {
            rgb: checked_product(KIND, &[steps, pixels, 3])?,
            depth: checked_product(KIND, &[steps, pixels, 4])? / 4,
            valid: checked_product(KIND, &[steps, dims.map_pixels()? as u64])?,
        })
    }

    fn payload_len(&self, meta_len: usize) -> usize {
        let after_meta = HEADER_LEN + meta_block_len(meta_len) + self.rgb;
        align_up(after_meta, 4) - HEADER_LEN + self.depth * 4 + self.valid.div_ceil(8)
    }
}

/// A decoded chunk that borrows its images from the frame (no copy until asked).
#[derive(Debug, Clone)]
pub struct TrajectoryView<'a> {
    pub actor_id: u32,
    pub policy_version: u64,
    pub dims: ImageDims,
    pub steps: Vec<StepRecord>,
    /// `[steps × H × W × 3]` RGB bytes, in place.
    pub rgb: &'a [u8],
    depth_le: &'a [u8],
    valid_bits: &'a [u8],
    safe_bits: Option<&'a [u8]>,
    masked_out_bits: Option<&'a [u8]>,
    /// The labelled and the sampled cells' bits.
    label_sample_bits: Option<(&'a [u8], &'a [u8])>,
}

impl<'a> TrajectoryView<'a> {
    pub(crate) fn decode(frame: &'a [u8]) -> Result<Self, WireError> {
        let mut r = Reader::new(frame, KIND);
        let meta: Meta = r.meta()?;
        check_steps(&meta.dims, &meta.steps)
            .map_err(|reason| WireError::malformed(KIND, reason))?;
        let sizes = Sizes::of(&meta.dims, meta.steps.len())?;
        let rgb = r.take(sizes.rgb, "rgb")?;
        r.skip_to(4)?;
        let depth_bytes = checked_product(KIND, &[sizes.depth as u64, 4])?;
        let depth_le = r.take(depth_bytes, "depth")?;
        let valid_bits = r.take(sizes.valid.div_ceil(8), "valid mask")?;
        let safe_bits = if meta.has_safe {
            Some(r.take(sizes.valid.div_ceil(8), "safe-cell labels")?)
        } else {
            None
        };
        let masked_out_bits = if meta.has_masked_out {
            Some(r.take(sizes.valid.div_ceil(8), "masked-out cells")?)
        } else {
            None
        };
        let label_sample_bits = if meta.has_label_sample {
            let labelled = r.take(sizes.valid.div_ceil(8), "labelled cells")?;
            Some((labelled, r.take(sizes.valid.div_ceil(8), "sampled cells")?))
        } else {
            None
        };
        r.finish()?;
        let view = Self {
            actor_id: meta.actor_id,
            policy_version: meta.policy_version,
            dims: meta.dims,
            steps: meta.steps,
            rgb,
            depth_le,
            valid_bits,
            safe_bits,
            masked_out_bits,
            label_sample_bits,
        };
        if view.has_label_sample() {
            check_label_sample(
                view.valid_len(),
                view.has_safe(),
                |i| view.valid(i),
                |i| view.safe(i),
                |i| view.labelled(i),
                |i| view.sampled(i),
            )
            .map_err(|reason| WireError::malformed(KIND, reason))?;
        }
        Ok(view)
    }

    /// Number of depth values (`steps × H × W`).
    pub fn depth_len(&self) -> usize {
        self.depth_le.len() / 4
    }

    /// Copies the depth values into `out` (`out.len()` must be [`Self::depth_len`]).
    pub fn depth_into(&self, out: &mut [f32]) {
        assert_eq!(out.len(), self.depth_len(), "depth_into: output of the wrong length");
        f32s_from_le(self.depth_le, out);
    }

    /// Number of valid-mask entries (`steps × h × w`).
    pub fn valid_len(&self) -> usize {
        self.steps.len() * self.dims.map_height as usize * self.dims.map_width as usize
    }

    /// Whether entry `i` of the valid mask is set.
    pub fn valid(&self, i: usize) -> bool {
        bit_at(self.valid_bits, i)
    }

    /// Whether the chunk carries the planner's safe-cell labels.
    pub fn has_safe(&self) -> bool {
        self.safe_bits.is_some()
    }

    /// Whether entry `i` has a safe-cell label set (false in a chunk without labels).
    pub fn safe(&self, i: usize) -> bool {
        self.safe_bits.is_some_and(|bits| bit_at(bits, i))
    }

    /// Whether entry `i` was left out of the valid mask by the policy (false in a chunk without
    /// that section).
    pub fn masked_out(&self, i: usize) -> bool {
        self.masked_out_bits.is_some_and(|bits| bit_at(bits, i))
    }

    /// Whether the chunk's labels are a sample of the cells ([`TrajectoryChunk::labelled`]).
    pub fn has_label_sample(&self) -> bool {
        self.label_sample_bits.is_some()
    }

    /// Whether entry `i` is labelled: always for a valid cell of a chunk without a label sample.
    pub fn labelled(&self, i: usize) -> bool {
        match self.label_sample_bits {
            Some((labelled, _)) => bit_at(labelled, i),
            None => self.has_safe() && self.valid(i),
        }
    }

    /// Whether entry `i` was sampled for its label (false in a chunk without a label sample).
    pub fn sampled(&self, i: usize) -> bool {
        self.label_sample_bits.is_some_and(|(_, sampled)| bit_at(sampled, i))
    }

    /// An owned chunk (copies the images).
    pub fn to_owned(&self) -> TrajectoryChunk {
        let mut depth = vec![0.0; self.depth_len()];
        self.depth_into(&mut depth);
        let valid = (0..self.valid_len()).map(|i| self.valid(i)).collect();
        let safe = if self.has_safe() {
            (0..self.valid_len()).map(|i| self.safe(i)).collect()
        } else {
            Vec::new()
        };
        let masked_out = if self.masked_out_bits.is_some() {
            (0..self.valid_len()).map(|i| self.masked_out(i)).collect()
        } else {
            Vec::new()
        };
        let (labelled, sampled) = if self.has_label_sample() {
            let n = self.valid_len();
            ((0..n).map(|i| self.labelled(i)).collect(), (0..n).map(|i| self.sampled(i)).collect())
        } else {
            (Vec::new(), Vec::new())
        };
        TrajectoryChunk {
            actor_id: self.actor_id,
            policy_version: self.policy_version,
            dims: self.dims,
            steps: self.steps.clone(),
            rgb: self.rgb.to_vec(),
            depth,
            valid,
            safe,
            masked_out,
            labelled,
            sampled,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::pack_bits;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn packed_bits_match_one_flag_at_a_time(flags in proptest::collection::vec(any::<bool>(), 0..200)) {
            let mut bits = vec![0xAA; flags.len().div_ceil(8)];
            pack_bits(&flags, &mut bits);
            let mut expected = vec![0u8; flags.len().div_ceil(8)];
            for (i, _) in flags.iter().enumerate().filter(|(_, f)| **f) {
                expected[i / 8] |= 1 << (i % 8);
            }
            prop_assert_eq!(bits, expected);
        }
    }
}
