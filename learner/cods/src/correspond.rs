//! Exact correspondences between two views of one static scene. A pixel of view A showing
//! object o at object-local point p matches the pixel of view B where p is visible: A's depth
//! and pose put the pixel in the world, B's pose and intrinsics project it; B must see that
//! point (its depth agrees, so it is not occluded), and among the pixels around the projection
//! the one on object o whose surface coordinate is nearest p — within the footprint of a pixel —
//! is the match. Non-matches are drawn in three kinds: object–object,
//! object–background and background–background.

use pickfleet_dataset::View;
use pickfleet_stats::SplitMix64;

/// Pixel index `y * width + x` in a view.
pub type PixelIndex = usize;

/// Pairs of pixel indices (A, B) sampled from one image pair.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PairSamples {
    /// True correspondences.
    pub matches: Vec<(PixelIndex, PixelIndex)>,
    /// A on an object, B on an object, not corresponding.
    pub object_object: Vec<(PixelIndex, PixelIndex)>,
    /// A on an object, B on the background.
    pub object_background: Vec<(PixelIndex, PixelIndex)>,
    /// A and B on the background, B away from where A's point appears in B.
    pub background_background: Vec<(PixelIndex, PixelIndex)>,
}

/// How many samples of each kind to draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleCounts {
    pub matches: usize,
    pub non_matches: usize,
}

/// A non-match must lie more than this many pixels from the true match.
const NON_MATCH_MIN_PIXELS: f32 = 2.0;

fn mat_vec(r: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
}

fn mat_t_vec(r: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|i| r[0][i] * v[0] + r[1][i] * v[1] + r[2][i] * v[2])
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The world point pixel `index` of `view` shows, if it shows anything.
pub fn world_point(view: &View, index: PixelIndex) -> Option<[f32; 3]> {
    let z = view.depth[index];
    if z <= 0.0 {
        return None;
    }
    let k = &view.meta.intrinsics;
    let (x, y) = ((index % k.width) as f32 + 0.5, (index / k.width) as f32 + 0.5);
    let camera = [(x - k.cx) / k.fx * z, (y - k.cy) / k.fy * z, z];
    let rotated = mat_vec(&view.meta.pose.rotation, camera);
    let t = view.meta.pose.position;
    Some([rotated[0] + t[0], rotated[1] + t[1], rotated[2] + t[2]])
}

/// Where `world` appears in `view`: continuous pixel coordinates (x, y) and depth.
pub fn project(view: &View, world: [f32; 3]) -> Option<(f32, f32, f32)> {
    let t = view.meta.pose.position;
    let camera =
        mat_t_vec(&view.meta.pose.rotation, [world[0] - t[0], world[1] - t[1], world[2] - t[2]]);
    if camera[2] <= 1e-6 {
        return None;
    }
    let k = &view.meta.intrinsics;
    Some((k.fx * camera[0] / camera[2] + k.cx, k.fy * camera[1] / camera[2] + k.cy, camera[2]))
}

fn pixel_at(view: &View, x: f32, y: f32) -> Option<PixelIndex> {
    let (w, h) = (view.width() as f32, view.height() as f32);
    (x >= 0.0 && y >= 0.0 && x < w && y < h).then(|| y as usize * view.width() + x as usize)
}

/// The pixel of `b` that shows the same object point as pixel `index` of `a`, if `b` sees it.
pub fn find_match(a: &View, b: &View, index: PixelIndex) -> Option<PixelIndex> {
    let object = a.segmentation[index];
    if object == 0 {
        return None;
    }
    let point = a.surface[index];
    let (x, y, z) = project(b, world_point(a, index)?)?;
    let centre = pixel_at(b, x, y)?;
    // Occlusion: B must see something at about the projected depth there.
    let seen = b.depth[centre];
    if seen <= 0.0 || (seen - z).abs() > 0.02 + 0.03 * z {
        return None;
    }
    let k = &b.meta.intrinsics;
    let footprint = z / k.fx.min(k.fy);
    let (cx, cy) = ((centre % b.width()) as i64, (centre / b.width()) as i64);
    let mut best: Option<(f32, PixelIndex)> = None;
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (px, py) = (cx + dx, cy + dy);
            if px < 0 || py < 0 || px >= b.width() as i64 || py >= b.height() as i64 {
                continue;
            }
            let candidate = py as usize * b.width() + px as usize;
            if b.segmentation[candidate] != object {
                continue;
            }
            let d = distance(b.surface[candidate], point);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, candidate));
            }
        }
    }
    best.filter(|&(d, _)| d <= 1.5 * footprint + 0.002).map(|(_, i)| i)
}

fn pixel_distance(width: usize, a: PixelIndex, b: PixelIndex) -> f32 {
    let (ax, ay) = ((a % width) as f32, (a / width) as f32);
    let (bx, by) = ((b % width) as f32, (b / width) as f32);
    ((ax - bx).powi(2) + (ay - by).powi(2)).sqrt()
}

/// Object and background pixel indices of a view.
fn split_pixels(view: &View) -> (Vec<PixelIndex>, Vec<PixelIndex>) {
    (0..view.segmentation.len()).partition(|&i| view.segmentation[i] != 0)
}

/// Up to `wanted` matches from random object pixels of `a` (at most `20 × wanted` tries).
pub fn sample_matches(
    a: &View,
    b: &View,
    wanted: usize,
    rng: &mut SplitMix64,
) -> Vec<(PixelIndex, PixelIndex)> {
    let (objects, _) = split_pixels(a);
    let mut matches = Vec::with_capacity(wanted);
    if objects.is_empty() {
        return matches;
    }
    for _ in 0..wanted * 20 {
        if matches.len() == wanted {
            break;
        }
        let index = *rng.pick(&objects);
        if let Some(other) = find_match(a, b, index) {
            matches.push((index, other));
        }
    }
    matches
}

/// Matches and the three kinds of non-matches for one image pair.
pub fn sample_pair(a: &View, b: &View, counts: SampleCounts, rng: &mut SplitMix64) -> PairSamples {
    let matches = sample_matches(a, b, counts.matches, rng);
    let (_, background_a) = split_pixels(a);
    let (objects_b, background_b) = split_pixels(b);
    let width = b.width();
    let mut samples = PairSamples { matches, ..Default::default() };
    let tries = counts.non_matches * 4;
    if !samples.matches.is_empty() && !objects_b.is_empty() {
        for _ in 0..tries {
            if samples.object_object.len() == counts.non_matches {
                break;
            }
            let (a_index, true_b) = *rng.pick(&samples.matches);
            let b_index = *rng.pick(&objects_b);
            if pixel_distance(width, b_index, true_b) > NON_MATCH_MIN_PIXELS {
                samples.object_object.push((a_index, b_index));
            }
        }
    }
    if !samples.matches.is_empty() && !background_b.is_empty() {
        for _ in 0..counts.non_matches {
            let (a_index, _) = *rng.pick(&samples.matches);
            samples.object_background.push((a_index, *rng.pick(&background_b)));
        }
    }
    if !background_a.is_empty() && !background_b.is_empty() {
        for _ in 0..tries {
            if samples.background_background.len() == counts.non_matches {
                break;
            }
            let a_index = *rng.pick(&background_a);
            let b_index = *rng.pick(&background_b);
            let seen_at = world_point(a, a_index).and_then(|p| project(b, p));
            let far = match seen_at {
                Some((x, y, _)) => {
                    let (bx, by) = ((b_index % width) as f32 + 0.5, (b_index / width) as f32 + 0.5);
                    ((bx - x).powi(2) + (by - y).powi(2)).sqrt() > NON_MATCH_MIN_PIXELS
                }
                None => true,
            };
            if far {
                samples.background_background.push((a_index, b_index));
            }
        }
    }
    samples
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use pickfleet_dataset::{Intrinsics, Pose, ViewMeta};

    /// A view of the plane z = 0 seen from height `height` above (`x_offset`, 0) looking straight
    /// down, with an "object" (id 1) on the square |x|, |y| < 0.1 whose surface coordinate is its
    /// world point, and `occluder` (id 2, a plate at z = 0.05 over x in [0, 0.05]) if asked.
    pub(crate) fn plane_view(size: usize, height: f32, x_offset: f32, occluder: bool) -> View {
        let f = size as f32; // 2·atan(0.5) ≈ 53° field of view
        let intrinsics = Intrinsics {
            fx: f,
            fy: f,
            cx: size as f32 / 2.0,
            cy: size as f32 / 2.0,
            width: size,
            height: size,
        };
        // Camera looks down: camera z = world −z, camera x = world x, camera y = world −y.
        let pose = Pose {
            position: [x_offset, 0.0, height],
            rotation: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        };
        let n = size * size;
        let mut view = View {
            meta: ViewMeta { intrinsics, pose },
            rgb: vec![128; 3 * n],
            depth: vec![0.0; n],
            segmentation: vec![0; n],
            surface: vec![[0.0; 3]; n],
        };
        for i in 0..n {
            let (u, v) = ((i % size) as f32 + 0.5, (i / size) as f32 + 0.5);
            let (rx, ry) = ((u - intrinsics.cx) / f, (v - intrinsics.cy) / f);
            // Ray hits a plane at world height zp when camera depth = height − zp.
            let hit = |zp: f32| {
                let depth = height - zp;
                (depth, [x_offset + rx * depth, -ry * depth, zp])
            };
            let (depth, world) = hit(0.0);
            view.depth[i] = depth;
            if world[0].abs() < 0.1 && world[1].abs() < 0.1 {
                view.segmentation[i] = 1;
                view.surface[i] = world;
            }
            let (plate_depth, plate) = hit(0.05);
            if occluder && (0.0..0.05).contains(&plate[0]) && plate[1].abs() < 0.2 {
                view.depth[i] = plate_depth;
                view.segmentation[i] = 2;
                view.surface[i] = plate;
            }
        }
        view
    }

    #[test]
    fn matches_show_the_same_surface_point() {
        let a = plane_view(32, 0.5, 0.0, false);
        let b = plane_view(32, 0.6, 0.05, false);
        let mut rng = SplitMix64::new(1);
        let matches = sample_matches(&a, &b, 50, &mut rng);
        assert_eq!(matches.len(), 50);
        for &(ia, ib) in &matches {
            assert_eq!(b.segmentation[ib], 1);
            let footprint = 0.6 / 32.0;
            assert!(distance(a.surface[ia], b.surface[ib]) <= footprint, "{ia} {ib}");
        }
        // The identity pair maps every object pixel onto itself.
        for &(ia, _) in &matches {
            assert_eq!(find_match(&a, &a, ia), Some(ia));
        }
    }

    #[test]
    fn occluded_points_have_no_match() {
        let a = plane_view(32, 0.5, 0.0, false);
        let b = plane_view(32, 0.5, 0.0, true);
        let mut occluded = 0;
        for i in 0..a.segmentation.len() {
            if a.segmentation[i] != 1 {
                continue;
            }
            let world = a.surface[i];
            let hidden = (0.0..0.05).contains(&world[0]);
            let found = find_match(&a, &b, i);
            if hidden && world[0] > 0.005 && world[0] < 0.045 {
                assert_eq!(found, None, "pixel {i} at {world:?} is behind the plate");
                occluded += 1;
            }
            if world[0] < -0.02 {
                assert!(found.is_some(), "pixel {i} at {world:?} is visible");
            }
        }
        assert!(occluded > 10);
    }

    #[test]
    fn non_matches_have_the_promised_kinds() {
        let a = plane_view(32, 0.5, 0.0, false);
        let b = plane_view(32, 0.55, -0.03, false);
        let mut rng = SplitMix64::new(9);
        let counts = SampleCounts { matches: 30, non_matches: 200 };
        let s = sample_pair(&a, &b, counts, &mut rng);
        assert_eq!(s.matches.len(), 30);
        assert_eq!(s.object_object.len(), 200);
        assert_eq!(s.object_background.len(), 200);
        assert_eq!(s.background_background.len(), 200);
        for &(ia, ib) in &s.object_object {
            assert!(a.segmentation[ia] != 0 && b.segmentation[ib] != 0);
            let truth = find_match(&a, &b, ia).unwrap();
            assert!(pixel_distance(32, truth, ib) > NON_MATCH_MIN_PIXELS);
        }
        for &(ia, ib) in &s.object_background {
            assert!(a.segmentation[ia] != 0 && b.segmentation[ib] == 0);
        }
        for &(ia, ib) in &s.background_background {
            assert!(a.segmentation[ia] == 0 && b.segmentation[ib] == 0);
            let (x, y, _) = project(&b, world_point(&a, ia).unwrap()).unwrap();
            let (bx, by) = ((ib % 32) as f32 + 0.5, (ib / 32) as f32 + 0.5);
            assert!(((bx - x).powi(2) + (by - y).powi(2)).sqrt() > NON_MATCH_MIN_PIXELS);
        }
    }
}
