//! Evaluation of a descriptor network (paper Table I): for random image pairs of a split and
//! true matches (a in A, b in B), the best match b* of a is the pixel of B whose descriptor is
//! nearest a's. `matching_error` = mean |b* − b| / image diagonal; `accuracy` = share of b* on
//! a's object; `on_background` = share of b* on the background; `median_error` = the median of
//! the normalized errors (robust to the far-off wrong matches the mean weighs). Also the paper's
//! figures: descriptors as RGB (3 principal components) and a matching heatmap.

use super::CodsError;
use super::correspond::{find_match, sample_matches};
use super::data::{Split, pair_input};
use pickfleet_config::CodsEvalConfig;
use pickfleet_dataset::{self as format, View};
use pickfleet_nets::{CodsNet, CodsNetSpec, weights};
use pickfleet_stats::SplitMix64;
use pickfleet_stats::median;
use serde::Serialize;
use std::path::{Path, PathBuf};
use tch::nn::{self, ModuleT};
use tch::{Kind, Tensor};

/// The metrics of one evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Mean distance between true and best-matching pixel over the image diagonal.
    pub matching_error: f64,
    /// Share of best matches that lie on the true match's object.
    pub accuracy: f64,
    /// Share of best matches that lie on the background (segmentation 0).
    pub on_background: f64,
    /// Median of the normalized errors.
    pub median_error: f64,
    /// Image pairs evaluated.
    pub pairs: usize,
    /// Points evaluated in all.
    pub points: usize,
}

/// Loads a network of shape `spec` from a weights file (refusing tensors that do not fit).
pub fn load_network(spec: CodsNetSpec, path: &Path) -> Result<(nn::VarStore, CodsNet), CodsError> {
    // (The initial draws are overwritten by the load; drawing them seeded keeps them from
    // disturbing a seeded build on another thread.)
    let (mut vs, net) = CodsNet::seeded(spec, 0);
    weights::load_var_store(&mut vs, path)?;
    Ok((vs, net))
}

/// `[D, H·W]` descriptors of both views of a pair (eval mode, no gradients).
fn describe_pair(net: &CodsNet, a: &View, b: &View) -> (Tensor, Tensor) {
    let d = tch::no_grad(|| net.forward_t(&pair_input(a, b, net.spec().input), false));
    let dim = d.size()[1];
    (d.get(0).reshape([dim, -1]), d.get(1).reshape([dim, -1]))
}

/// For each column of `queries` `[D, P]`, the index of the nearest column of `map` `[D, N]`,
/// and the squared distances to every column `[P, N]`.
fn nearest(queries: &Tensor, map: &Tensor) -> (Vec<i64>, Tensor) {
    let q = queries.transpose(0, 1); // [P, D]
    let q2 = q.square().sum_dim_intlist([1i64].as_slice(), true, Kind::Float); // [P, 1]
    let m2 = map.square().sum_dim_intlist([0i64].as_slice(), true, Kind::Float); // [1, N]
    let d2 = (q2 + m2 - q.matmul(map) * 2.0).clamp_min(0.0);
    let best = Vec::<i64>::try_from(d2.argmin(1, false)).expect("indices");
    (best, d2)
}

/// Normalized errors, on-object and on-background best matches of one pair.
#[derive(Debug, Clone, PartialEq)]
struct PairScore {
    correct: usize,
    on_background: usize,
    errors: Vec<f64>,
}

/// Scores `matches` (A pixel, true B pixel) given `[D, H·W]` descriptor maps of A and B: the
/// best match of an A pixel is the B pixel of nearest descriptor; its error is the pixel
/// distance to the true match (x = index % width, y = index / width, the flattening of
/// `[D, H, W]`) over the image diagonal. `segmentation_a` tells each A pixel's object.
fn score_matches(
    da: &Tensor,
    db: &Tensor,
    b: &View,
    segmentation_a: &[u16],
    matches: &[(usize, usize)],
) -> PairScore {
    let (width, height) = (b.width(), b.height());
    let diagonal = ((width * width + height * height) as f64).sqrt();
    let index: Vec<i64> = matches.iter().map(|m| m.0 as i64).collect();
    let (best, _) = nearest(&da.index_select(1, &Tensor::from_slice(&index)), db);
    let mut score = PairScore { correct: 0, on_background: 0, errors: Vec::new() };
    for (&(ia, ib), &found) in matches.iter().zip(&best) {
        let found = found as usize;
        let (tx, ty) = ((ib % width) as f64, (ib / width) as f64);
        let (fx, fy) = ((found % width) as f64, (found / width) as f64);
        score.errors.push(((tx - fx).powi(2) + (ty - fy).powi(2)).sqrt() / diagonal);
        score.correct += usize::from(b.segmentation[found] == segmentation_a[ia]);
        score.on_background += usize::from(b.segmentation[found] == 0);
    }
    score
}

/// Evaluates `net` on `config.pairs` random pairs of `split` with up to `config.points` matches
/// each; pairs without any match are drawn again (at most 20 × pairs draws).
pub fn evaluate(
    net: &CodsNet,
    split: &mut Split,
    config: &CodsEvalConfig,
    seed: u64,
) -> Result<EvalReport, CodsError> {
    pickfleet_nets::device::flush_denormals();
    let mut rng = SplitMix64::new(seed ^ 0xE7A1);
    let (mut correct, mut on_background, mut pairs) = (0usize, 0usize, 0usize);
    let mut errors = Vec::new();
    for _ in 0..config.pairs * 20 {
        if pairs == config.pairs {
            break;
        }
        let (a, b) = split.random_pair(&mut rng)?;
        let matches = sample_matches(&a, &b, config.points, &mut rng);
        if matches.is_empty() {
            continue;
        }
        let (da, db) = describe_pair(net, &a, &b);
        let score = score_matches(&da, &db, &b, &a.segmentation, &matches);
        correct += score.correct;
        on_background += score.on_background;
        errors.extend(score.errors);
        pairs += 1;
    }
    let points = errors.len();
    if points == 0 {
        return Err(CodsError::NoMatches(split.dir().to_path_buf()));
    }
    Ok(EvalReport {
        matching_error: errors.iter().sum::<f64>() / points as f64,
        accuracy: correct as f64 / points as f64,
        on_background: on_background as f64 / points as f64,
        median_error: median(&mut errors),
        pairs,
        points,
    })
}

/// Descriptors `[D, N]` (one or more images side by side) → `[N, 3]` bytes: the 3 principal
/// components, each scaled to 0–255 over all columns.
fn principal_colours(desc: &Tensor) -> Vec<u8> {
    let x = desc.transpose(0, 1).to_kind(Kind::Double); // [N, D]
    let centred = &x - x.mean_dim([0i64].as_slice(), true, Kind::Double);
    let (_, _, v) = centred.svd(true, true); // v: [D, k]
    let k = v.size()[1].min(3);
    let mut projected = centred.matmul(&v.narrow(1, 0, k));
    if k < 3 {
        projected = Tensor::cat(
            &[projected.shallow_clone(), projected.zeros_like().narrow(1, 0, 3 - k)],
            1,
        );
    }
    let lo = projected.amin([0i64].as_slice(), true);
    let hi = projected.amax([0i64].as_slice(), true);
    let scaled = ((projected - &lo) / (hi - lo + 1e-12) * 255.0).round().clamp(0.0, 255.0);
    Vec::<u8>::try_from(scaled.to_kind(Kind::Uint8).reshape([-1])).expect("bytes")
}

/// Places images (each `width × height`, RGB) side by side.
fn side_by_side(images: &[&[u8]], width: usize, height: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(images.len() * width * height * 3);
    for y in 0..height {
        for image in images {
            out.extend_from_slice(&image[y * width * 3..(y + 1) * width * 3]);
        }
    }
    out
}

fn heat_colour(t: f64) -> [u8; 3] {
    // Black → red → yellow → white.
    let c = |x: f64| (x.clamp(0.0, 1.0) * 255.0) as u8;
    [c(3.0 * t), c(3.0 * t - 1.0), c(3.0 * t - 2.0)]
}

fn mark(image: &mut [u8], width: usize, height: usize, pixel: usize, colour: [u8; 3]) {
    let (x, y) = ((pixel % width) as i64, (pixel / width) as i64);
    for d in -2i64..=2 {
        for (px, py) in [(x + d, y), (x, y + d)] {
            if px >= 0 && py >= 0 && (px as usize) < width && (py as usize) < height {
                let i = 3 * (py as usize * width + px as usize);
                image[i..i + 3].copy_from_slice(&colour);
            }
        }
    }
}

/// Colours of the match lines in `matches.png`.
const MATCH_COLOURS: [[u8; 3]; 8] = [
    [255, 0, 0],
    [0, 255, 0],
    [0, 128, 255],
    [255, 255, 0],
    [255, 0, 255],
    [0, 255, 255],
    [255, 128, 0],
    [255, 255, 255],
];

/// Draws a straight line from `from` to `to` (x, y) into an RGB image `width` pixels wide.
fn draw_line(image: &mut [u8], width: usize, from: (f64, f64), to: (f64, f64), colour: [u8; 3]) {
    let height = image.len() / (3 * width);
    let steps = (to.0 - from.0).abs().max((to.1 - from.1).abs()).ceil().max(1.0) as usize;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let (x, y) = (from.0 + t * (to.0 - from.0), from.1 + t * (to.1 - from.1));
        let (x, y) = (x.round() as usize, y.round() as usize);
        if x < width && y < height {
            let i = 3 * (y * width + x);
            image[i..i + 3].copy_from_slice(&colour);
        }
    }
}

/// `matches.png`: RGB A | RGB B with lines joining up to 8 true matches (for checking the
/// correspondences by eye).
fn matches_figure(a: &View, b: &View, matches: &[(usize, usize)]) -> Vec<u8> {
    let (width, height) = (a.width(), a.height());
    let mut image = side_by_side(&[&a.rgb, &b.rgb], width, height);
    let at =
        |index: usize, offset: usize| ((index % width + offset) as f64, (index / width) as f64);
    for (k, &(ia, ib)) in matches.iter().take(MATCH_COLOURS.len()).enumerate() {
        draw_line(&mut image, 2 * width, at(ia, 0), at(ib, width), MATCH_COLOURS[k]);
    }
    image
}

/// Writes `descriptors.png` (RGB A | descriptors A | RGB B | descriptors B), `heatmap.png`
/// (RGB A with the query point | descriptor-distance heatmap over B, true match green, best match
/// blue) and `matches.png` (true matches as lines, [`matches_figure`]) for one random pair of
/// `split`. Returns the files written.
pub fn write_figures(
    net: &CodsNet,
    split: &mut Split,
    dir: &Path,
    seed: u64,
    margin: f64,
) -> Result<Vec<PathBuf>, CodsError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| CodsError::Io { path: dir.to_path_buf(), source: e })?;
    let mut rng = SplitMix64::new(seed ^ 0xF16);
    let (width, height) = split.image_size();
    let mut chosen = None;
    for _ in 0..200 {
        let (a, b) = split.random_pair(&mut rng)?;
        let matches = sample_matches(&a, &b, MATCH_COLOURS.len(), &mut rng);
        if !matches.is_empty() {
            chosen = Some((a, b, matches));
            break;
        }
    }
    let (a, b, matches) = chosen.ok_or_else(|| CodsError::NoMatches(split.dir().to_path_buf()))?;
    let (ia, ib) = matches[0];
    debug_assert_eq!(find_match(&a, &b, ia), Some(ib));
    let (da, db) = describe_pair(net, &a, &b);
    let colours = principal_colours(&Tensor::cat(&[da.shallow_clone(), db.shallow_clone()], 1));
    let n = width * height;
    let (ca, cb) = colours.split_at(3 * n);
    let descriptors = side_by_side(&[&a.rgb, ca, &b.rgb, cb], width, height);
    let descriptors_path = dir.join("descriptors.png");
    format::write_rgb_png(&descriptors_path, 4 * width, height, &descriptors)?;

    let (best, d2) = nearest(&da.narrow(1, ia as i64, 1), &db);
    let d2 = Vec::<f32>::try_from(d2.reshape([-1])).expect("distances");
    let mut heat: Vec<u8> =
        d2.iter().flat_map(|&d| heat_colour((-(d as f64) / (margin * margin)).exp())).collect();
    let mut query = a.rgb.clone();
    mark(&mut query, width, height, ia, [255, 0, 0]);
    mark(&mut heat, width, height, ib, [0, 255, 0]);
    mark(&mut heat, width, height, best[0] as usize, [0, 128, 255]);
    let heatmap_path = dir.join("heatmap.png");
    format::write_rgb_png(
        &heatmap_path,
        2 * width,
        height,
        &side_by_side(&[&query, &heat], width, height),
    )?;
    let matches_path = dir.join("matches.png");
    format::write_rgb_png(&matches_path, 2 * width, height, &matches_figure(&a, &b, &matches))?;
    Ok(vec![descriptors_path, heatmap_path, matches_path])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::correspond::tests::plane_view;
    use crate::data::tests::write_plane_dataset;
    use crate::train::new_network;
    use pickfleet_nets::InputMode;
    use pickfleet_nets::seed::seeded;
    use tch::Device;

    #[test]
    fn nearest_finds_the_closest_column() {
        let map = Tensor::from_slice(&[0.0f32, 1.0, 5.0, 0.0, 1.0, 5.0]).reshape([2, 3]);
        let queries = Tensor::from_slice(&[4.0f32, 0.9, 4.0, 1.2]).reshape([2, 2]);
        let (best, _) = nearest(&queries, &map);
        assert_eq!(best, vec![2, 1]);
    }

    /// `[3, H·W]` "perfect" descriptors: the world point each pixel shows.
    fn world_descriptors(view: &View) -> Tensor {
        let n = view.depth.len();
        let flat: Vec<f32> =
            (0..n).flat_map(|i| crate::correspond::world_point(view, i).unwrap()).collect();
        Tensor::from_slice(&flat).reshape([n as i64, 3]).transpose(0, 1).contiguous()
    }

    #[test]
    fn perfect_descriptors_score_within_a_pixel() {
        // B is seen from elsewhere (shifted in x), so a row/column mix-up would not score 0.
        let a = plane_view(32, 0.5, 0.0, false);
        let b = plane_view(32, 0.6, 0.05, false);
        let matches = sample_matches(&a, &b, 40, &mut SplitMix64::new(3));
        assert_eq!(matches.len(), 40);
        let (da, db) = (world_descriptors(&a), world_descriptors(&b));
        let score = score_matches(&da, &db, &b, &a.segmentation, &matches);
        let diagonal = (2.0f64 * 32.0 * 32.0).sqrt();
        assert!(score.errors.iter().sum::<f64>() / 40.0 < 1.5 / diagonal, "{score:?}");
        assert_eq!(score.correct, 40);
        assert_eq!(score.on_background, 0);
        assert!(score.errors.iter().all(|&e| e < 1.5 / diagonal), "{score:?}");
        // Descriptors of B flattened column-major instead: far off.
        let transposed = db.reshape([3, 32, 32]).transpose(1, 2).reshape([3, -1]);
        let wrong = score_matches(&da, &transposed, &b, &a.segmentation, &matches);
        assert!(wrong.errors.iter().sum::<f64>() / 40.0 > 3.0 / diagonal, "{wrong:?}");
    }

    #[test]
    fn evaluation_and_figures_run_on_a_dataset() {
        let dir = tempfile::tempdir().unwrap();
        write_plane_dataset(dir.path(), "test", 2, 3, 16);
        let mut split = Split::open(dir.path(), "test").unwrap();
        let spec = CodsNetSpec { input: InputMode::Rgbd, width: 0.0625, descriptor_dim: 8 };
        let (_vs, net) = new_network(spec, 0, true);
        let config = CodsEvalConfig { pairs: 3, points: 10 };
        let report = evaluate(&net, &mut split, &config, 1).unwrap();
        assert_eq!(report.pairs, 3);
        assert_eq!(report.points, 30);
        assert!(report.matching_error > 0.0 && report.matching_error < 1.0);
        assert!(report.median_error <= 1.0 && (0.0..=1.0).contains(&report.on_background));
        assert!(report.accuracy + report.on_background <= 1.0 + 1e-9);
        let files = write_figures(&net, &mut split, &dir.path().join("fig"), 0, 0.5).unwrap();
        assert_eq!(files.len(), 3);
        for file in files {
            assert!(std::fs::metadata(&file).unwrap().len() > 100);
        }
    }

    #[test]
    fn principal_colours_span_the_byte_range() {
        let desc = seeded(1, || Tensor::randn([8, 50], (Kind::Float, Device::Cpu)));
        let colours = principal_colours(&desc);
        assert_eq!(colours.len(), 150);
        for c in 0..3 {
            let channel: Vec<u8> = colours.iter().skip(c).step_by(3).copied().collect();
            assert_eq!(*channel.iter().min().unwrap(), 0);
            assert_eq!(*channel.iter().max().unwrap(), 255);
        }
    }
}
