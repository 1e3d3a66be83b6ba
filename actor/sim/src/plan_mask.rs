//! The planned valid mask (`sim.grasp.plan_mask`): a height-valid cell stays valid only when the
//! arm's approach to its grasp plans clear — the same [`Arm::approach`](crate::arm::Arm::approach)
//! that `Env::step` then executes, so a valid cell never ends an episode with a collision or an IK
//! failure. Planning a cell (eleven IK solutions and their collision checks) is the costliest
//! per-cell work of an observation, so the answers are kept for the episode and a cell is planned
//! again only when a depth pixel its grasp reads (its normal's window of at most
//! [`MAX_NORMAL_REACH_PX`] pixels each way) changed: exact, because a grasp is a function of those
//! pixels, the episode's camera and the config alone.

use crate::grasp::{self, MAX_NORMAL_REACH_PX};

/// Per-episode answers of the planner, one per action cell.
#[derive(Debug, Default, Clone)]
pub struct PlanCache {
    /// The depth image the answers were planned on (empty: nothing planned this episode).
    depth: Vec<f32>,
    /// `Some(clear)` for the cells planned on `depth`.
    clear: Vec<Option<bool>>,
}

impl PlanCache {
    /// Forgets every answer (a new episode: a new camera pose).
    pub fn forget(&mut self) {
        self.depth.clear();
        self.clear.clear();
    }

    /// The cells of `valid` (height-valid cells of an action map over a `width`-pixel-wide `depth`
    /// image, one cell per `stride` × `stride` block) for which `plan_clear(cell)` is true, asking
    /// it only for cells not answered on an unchanged neighbourhood.
    pub fn planned(
        &mut self,
        valid: &[bool],
        depth: &[f32],
        width: usize,
        stride: usize,
        mut plan_clear: impl FnMut(usize) -> bool,
    ) -> Vec<bool> {
        self.follow(valid.len(), depth, width, stride);
        (valid.iter().enumerate())
            .map(|(cell, &v)| v && *self.clear[cell].get_or_insert_with(|| plan_clear(cell)))
            .collect()
    }

    /// `plan_clear(cell)` for each of `cells` (of an action map of `map_cells` cells over
    /// `depth`, as in [`Self::planned`]), answered from the cache where it may.
    pub fn planned_cells(
        &mut self,
        cells: &[usize],
        map_cells: usize,
        depth: &[f32],
        width: usize,
        stride: usize,
        mut plan_clear: impl FnMut(usize) -> bool,
    ) -> Vec<bool> {
        self.follow(map_cells, depth, width, stride);
        cells
            .iter()
            .map(|&cell| *self.clear[cell].get_or_insert_with(|| plan_clear(cell)))
            .collect()
    }

    /// Moves the cache to `depth`: forgets the answers of the cells near a changed pixel (or
    /// all of them when nothing of this size was planned before).
    fn follow(&mut self, map_cells: usize, depth: &[f32], width: usize, stride: usize) {
        let action_width = width / stride;
        if self.depth.len() == depth.len() && self.clear.len() == map_cells {
            let changed = ChangedPixels::between(&self.depth, depth, width);
            for (cell, answer) in self.clear.iter_mut().enumerate() {
                if answer.is_some() {
                    let (x, y) =
                        grasp::image_pixel(cell % action_width, cell / action_width, stride);
                    if changed.any_within(x, y, MAX_NORMAL_REACH_PX) {
                        *answer = None;
                    }
                }
            }
        } else {
            self.clear = vec![None; map_cells];
        }
        self.depth.clear();
        self.depth.extend_from_slice(depth);
    }
}

/// A summed-area table of the pixels that differ between two depth images.
struct ChangedPixels {
    width: usize,
    height: usize,
    /// `(width + 1) × (height + 1)` prefix sums.
    sums: Vec<u32>,
}

impl ChangedPixels {
    fn between(before: &[f32], after: &[f32], width: usize) -> Self {
        let height = after.len() / width;
        let mut sums = vec![0u32; (width + 1) * (height + 1)];
        for y in 0..height {
            let mut row = 0u32;
            for x in 0..width {
                let i = y * width + x;
                row += u32::from(before[i].to_bits() != after[i].to_bits());
                sums[(y + 1) * (width + 1) + x + 1] = sums[y * (width + 1) + x + 1] + row;
            }
        }
        Self { width, height, sums }
    }

    /// Whether any pixel within `reach` of (x, y), both ways on both axes, changed.
    fn any_within(&self, x: usize, y: usize, reach: usize) -> bool {
        let (x0, y0) = (x.saturating_sub(reach), y.saturating_sub(reach));
        let (x1, y1) = ((x + reach + 1).min(self.width), (y + reach + 1).min(self.height));
        let at = |x: usize, y: usize| self.sums[y * (self.width + 1) + x];
        at(x1, y1) + at(x0, y0) - at(x0, y1) - at(x1, y0) > 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_cells_near_a_changed_pixel_are_planned_again() {
        let (width, stride) = (64, 2);
        let cells = (width / stride) * (width / stride);
        let mut depth = vec![1.0f32; width * width];
        let mut cache = PlanCache::default();
        let mut valid = vec![true; cells];
        valid[3] = false;
        let mut asked = Vec::new();
        let planned = cache.planned(&valid, &depth, width, stride, |c| {
            asked.push(c);
            c % 2 == 0
        });
        assert_eq!(asked.len(), cells - 1, "an invalid cell is not planned");
        assert!(planned.iter().enumerate().all(|(c, v)| *v == (c % 2 == 0)));
        // One pixel changes: only the cells whose window holds it are asked again.
        depth[10 * width + 40] = 0.9;
        asked.clear();
        cache.planned(&valid, &depth, width, stride, |c| {
            asked.push(c);
            true
        });
        let near = |c: &usize| {
            let (x, y) = grasp::image_pixel(c % 32, c / 32, stride);
            x.abs_diff(40) <= MAX_NORMAL_REACH_PX && y.abs_diff(10) <= MAX_NORMAL_REACH_PX
        };
        assert!(!asked.is_empty() && asked.iter().all(near));
        assert_eq!(asked.len(), (0..cells).filter(|c| *c != 3).filter(near).count());
        // After `forget` every cell is planned again.
        cache.forget();
        let planned = cache.planned(&valid, &depth, width, stride, |_| false);
        assert!(planned.iter().all(|v| !*v));
    }

    #[test]
    fn a_subset_of_cells_shares_the_answers_and_their_invalidation() {
        let (width, stride) = (64, 2);
        let cells = (width / stride) * (width / stride);
        let mut depth = vec![1.0f32; width * width];
        let mut cache = PlanCache::default();
        let mut asked = Vec::new();
        let answers = cache.planned_cells(&[5, 700, 5], cells, &depth, width, stride, |c| {
            asked.push(c);
            c == 700
        });
        assert_eq!(answers, [false, true, false]);
        assert_eq!(asked, [5, 700], "a cell is planned once");
        // The full mask reuses them and plans the rest.
        asked.clear();
        let valid = vec![true; cells];
        let planned = cache.planned(&valid, &depth, width, stride, |c| {
            asked.push(c);
            false
        });
        assert_eq!(asked.len(), cells - 2);
        assert!(planned[700] && !planned[5]);
        // A changed pixel at cell 700's grasp pixel plans it again, not cell 5.
        let (x, y) = grasp::image_pixel(700 % 32, 700 / 32, stride);
        depth[y * width + x] = 0.5;
        asked.clear();
        let answers = cache.planned_cells(&[5, 700], cells, &depth, width, stride, |c| {
            asked.push(c);
            false
        });
        assert_eq!((answers, asked), (vec![false, false], vec![700]));
    }
}
