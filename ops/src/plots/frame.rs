//! One labelled picture of one decision, the unit of replays, galleries and heatmaps: a title
//! and status lines above side-by-side panels of the same observation — the camera's RGB image
//! (the chosen cell ringed, its approach normal drawn), optionally the depth image (near =
//! light), and the policy's probability over the valid cells on the viridis colour map
//! ([`super::colormap`]), on a log scale over the [`DECADES`] below the largest (a trained
//! policy's map is peaked: on a linear scale all but its top cells read as one colour), with a
//! colour bar, the valid mask's border in white and the most likely
//! cell in a white square (invalid cells show the image dimmed and grey). A policy without a
//! distribution (the heuristics, the oracle) gets the valid cells tinted instead. Panels are
//! the image scaled up by a whole factor to about [`PANEL_PX`] pixels; text is DejaVu Sans
//! ([`super::fonts`]).

use super::colormap::viridis;
use super::fonts::{self, FAMILY};
use pickfleet_sim::{Obs, Pixel};
use plotters::prelude::*;

/// About how wide one panel is, pixels.
pub const PANEL_PX: usize = 300;
const GAP: usize = 12;
const TITLE_FONT: u32 = 17;
const LINE_FONT: u32 = 15;
const LINE_PX: usize = 21;
const CAPTION_PX: usize = 22;
const BAR_W: usize = 14;
const BAR_LABELS: usize = 62;

/// How many decades below the largest probability the colour map spans (lower ones read as
/// its bottom colour).
pub const DECADES: f32 = 3.0;

/// Where a probability `ratio` of the largest falls on the colour map, 0–1 (log scale).
pub fn shade(ratio: f32) -> f32 {
    (ratio.max(10f32.powf(-DECADES)).log10() / DECADES + 1.0).clamp(0.0, 1.0)
}

/// How a status line reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tone {
    /// Neutral (black).
    Plain,
    /// A success (green).
    Good,
    /// A failed pick that ends nothing (amber).
    Warn,
    /// What ended the episode badly (red).
    Bad,
}

impl Tone {
    fn colour(self) -> RGBColor {
        match self {
            Tone::Plain => RGBColor(20, 20, 20),
            Tone::Good => RGBColor(0, 128, 0),
            Tone::Warn => RGBColor(185, 105, 0),
            Tone::Bad => RGBColor(200, 0, 0),
        }
    }
}

/// What one picture shows.
#[derive(Debug, Clone)]
pub struct View<'a> {
    /// The observation the decision was made on.
    pub obs: &'a Obs,
    /// (height, width) of the action map.
    pub map: (usize, usize),
    /// The policy's probability of every action-map cell, when it has a distribution.
    pub probs: Option<&'a [f32]>,
    /// The cell it chose (none on a picture of an episode's end).
    pub chosen: Option<Pixel>,
    /// The chosen grasp's approach normal: from the grasp point to a point along the normal, in
    /// image pixels.
    pub normal: Option<([f32; 2], [f32; 2])>,
    /// Whether to show the depth panel.
    pub depth_panel: bool,
    /// The first line, above everything.
    pub title: String,
    /// Lines under the title.
    pub status: Vec<(String, Tone)>,
}

/// An RGB picture, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Picture {
    pub width: usize,
    pub height: usize,
    /// width·height·3 bytes.
    pub rgb: Vec<u8>,
}

/// The cell of `probs` (over `valid` cells) with the highest probability.
pub fn most_likely(probs: &[f32], valid: &[bool]) -> Option<usize> {
    (0..probs.len())
        .filter(|&i| valid.get(i).copied().unwrap_or(false))
        .max_by(|&a, &b| probs[a].total_cmp(&probs[b]).then(b.cmp(&a)))
}

struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: isize, y: isize, colour: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = 3 * (y as usize * self.width + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&colour);
        }
    }
}

/// Where a panel sits and how the image maps onto it.
#[derive(Clone, Copy)]
struct Panel {
    left: usize,
    top: usize,
    scale: usize,
}

impl Panel {
    /// The panel-pixel centre of action-map cell `cell` and the cell's size in panel pixels.
    fn cell_centre(&self, view: &View<'_>, cell: Pixel) -> ([f32; 2], f32) {
        let (map_h, map_w) = view.map;
        let (cw, ch) =
            (view.obs.width as f32 / map_w as f32, view.obs.height as f32 / map_h as f32);
        let s = self.scale as f32;
        let x = self.left as f32 + (cell.x as f32 + 0.5) * cw * s;
        let y = self.top as f32 + (cell.y as f32 + 0.5) * ch * s;
        ([x, y], cw.max(ch) * s)
    }
}

/// The picture of `view`.
pub fn render(view: &View<'_>) -> Result<Picture, String> {
    fonts::register()?;
    let obs = view.obs;
    let (w, h) = (obs.width, obs.height);
    let (map_h, map_w) = view.map;
    if w == 0 || h == 0 || map_w == 0 || map_h == 0 || obs.valid.len() != map_w * map_h {
        return Err(format!("an observation of {w}×{h} px does not fit a {map_w}×{map_h} map"));
    }
    let scale = (PANEL_PX / w.max(h)).max(1);
    let (pw, ph) = (w * scale, h * scale);
    let panels = if view.depth_panel { 3 } else { 2 };
    let header = 10 + LINE_PX + view.status.len() * LINE_PX + 4;
    let width = GAP + panels * (pw + GAP) + BAR_W + BAR_LABELS;
    let height = header + CAPTION_PX + ph + GAP;
    let mut canvas = Canvas { width, height, rgb: vec![255; width * height * 3] };
    let at = |i: usize| Panel { left: GAP + i * (pw + GAP), top: header + CAPTION_PX, scale };
    let cell_of = |x: usize, y: usize| {
        let (mx, my) = ((x * map_w / w).min(map_w - 1), (y * map_h / h).min(map_h - 1));
        my * map_w + mx
    };
    let top = view.probs.map(|p| {
        let valid = p.iter().zip(&obs.valid).filter(|(_, v)| **v).map(|(p, _)| *p);
        valid.fold(0.0f32, f32::max).max(f32::MIN_POSITIVE)
    });
    let (near, far) = depth_range(&obs.depth);
    for y in 0..h {
        for x in 0..w {
            let src = &obs.rgb[3 * (y * w + x)..3 * (y * w + x) + 3];
            let rgb = [src[0], src[1], src[2]];
            let cell = cell_of(x, y);
            let grey = (0.3 * f32::from(rgb[0])
                + 0.59 * f32::from(rgb[1])
                + 0.11 * f32::from(rgb[2])) as u8;
            let dim = [grey / 3 + 30; 3];
            let map_colour = match (view.probs, top) {
                (Some(p), Some(top)) if obs.valid[cell] => viridis(shade(p[cell] / top)),
                (None, _) if obs.valid[cell] => {
                    std::array::from_fn(|c| ((u16::from(rgb[c]) + [0, 200, 170][c]) / 2) as u8)
                }
                _ => dim,
            };
            let d = obs.depth[y * w + x];
            let depth = if d > 0.0 && far > near {
                [(40.0 + 215.0 * (far - d) / (far - near)).clamp(0.0, 255.0) as u8; 3]
            } else {
                [0; 3]
            };
            let mut colours = vec![rgb];
            if view.depth_panel {
                colours.push(depth);
            }
            colours.push(map_colour);
            for (i, colour) in colours.into_iter().enumerate() {
                let p = at(i);
                for dy in 0..scale {
                    for dx in 0..scale {
                        let (px, py) = (p.left + x * scale + dx, p.top + y * scale + dy);
                        canvas.put(px as isize, py as isize, colour);
                    }
                }
            }
        }
    }
    let map_panel = at(panels - 1);
    mask_border(&mut canvas, view, map_panel);
    if let (Some(p), true) = (view.probs, top.is_some()) {
        if let Some(best) = most_likely(p, &obs.valid) {
            let cell = Pixel { x: best % map_w, y: best / map_w };
            let (c, size) = map_panel.cell_centre(view, cell);
            square(&mut canvas, c, size / 2.0 + 4.0);
        }
        colour_bar(&mut canvas, map_panel, pw, ph);
    }
    if let Some(chosen) = view.chosen {
        for i in 0..panels {
            let (c, size) = at(i).cell_centre(view, chosen);
            ring(&mut canvas, c, (size * 1.5).max(9.0));
        }
    }
    draw_text(&mut canvas, view, &at, panels, pw, ph, top)?;
    Ok(Picture { width, height, rgb: canvas.rgb })
}

/// The nearest and farthest depth seen (0 = nothing hit is left out).
fn depth_range(depth: &[f32]) -> (f32, f32) {
    depth
        .iter()
        .filter(|d| **d > 0.0)
        .fold((f32::MAX, 0.0f32), |(lo, hi), &d| (lo.min(d), hi.max(d)))
}

/// A white line along every edge between a valid cell and an invalid one (or the map's edge).
fn mask_border(canvas: &mut Canvas, view: &View<'_>, panel: Panel) {
    let (map_h, map_w) = view.map;
    let valid = |x: isize, y: isize| {
        x >= 0
            && y >= 0
            && (x as usize) < map_w
            && (y as usize) < map_h
            && view.obs.valid[y as usize * map_w + x as usize]
    };
    let s = panel.scale;
    let (w, h) = (view.obs.width, view.obs.height);
    // Panel-pixel bounds of cell column / row `i`.
    let xs = |i: usize| (panel.left + i * w / map_w * s, panel.left + (i + 1) * w / map_w * s);
    let ys = |i: usize| (panel.top + i * h / map_h * s, panel.top + (i + 1) * h / map_h * s);
    for my in 0..map_h {
        for mx in 0..map_w {
            let (cx, cy) = (mx as isize, my as isize);
            if !valid(cx, cy) {
                continue;
            }
            let ((x0, x1), (y0, y1)) = (xs(mx), ys(my));
            let white = [255, 255, 255];
            if !valid(cx - 1, cy) {
                (y0..y1).for_each(|y| canvas.put(x0 as isize, y as isize, white));
            }
            if !valid(cx + 1, cy) {
                (y0..y1).for_each(|y| canvas.put(x1 as isize - 1, y as isize, white));
            }
            if !valid(cx, cy - 1) {
                (x0..x1).for_each(|x| canvas.put(x as isize, y0 as isize, white));
            }
            if !valid(cx, cy + 1) {
                (x0..x1).for_each(|x| canvas.put(x as isize, y1 as isize - 1, white));
            }
        }
    }
}

/// A red ring with a white rim around `centre`.
fn ring(canvas: &mut Canvas, centre: [f32; 2], radius: f32) {
    let reach = radius.ceil() as isize + 3;
    let (cx, cy) = (centre[0] as isize, centre[1] as isize);
    for dy in -reach..=reach {
        for dx in -reach..=reach {
            let d = ((dx * dx + dy * dy) as f32).sqrt();
            let colour = if (radius - 1.5..=radius + 0.5).contains(&d) {
                [255, 30, 30]
            } else if (radius - 2.5..radius - 1.5).contains(&d)
                || (radius + 0.5..radius + 1.5).contains(&d)
            {
                [255, 255, 255]
            } else {
                continue;
            };
            canvas.put(cx + dx, cy + dy, colour);
        }
    }
}

/// A white square outline (2 px) of half-size `half` around `centre`, black-rimmed.
fn square(canvas: &mut Canvas, centre: [f32; 2], half: f32) {
    let (cx, cy, r) = (centre[0] as isize, centre[1] as isize, half.ceil() as isize);
    for d in -(r + 1)..=(r + 1) {
        for (k, colour) in [(r - 1, [255u8; 3]), (r, [255; 3]), (r + 1, [0; 3])] {
            if d.abs() <= k {
                for (x, y) in
                    [(cx + d, cy - k), (cx + d, cy + k), (cx - k, cy + d), (cx + k, cy + d)]
                {
                    canvas.put(x, y, colour);
                }
            }
        }
    }
}

/// The colour bar to the right of `panel`: viridis from [`DECADES`] below the largest
/// probability (bottom) to the largest (top).
fn colour_bar(canvas: &mut Canvas, panel: Panel, pw: usize, ph: usize) {
    let left = panel.left + pw + 8;
    for y in 0..ph {
        let colour = viridis(1.0 - y as f32 / (ph - 1).max(1) as f32);
        for x in 0..BAR_W {
            canvas.put((left + x) as isize, (panel.top + y) as isize, colour);
        }
    }
}

fn draw_text(
    canvas: &mut Canvas,
    view: &View<'_>,
    at: &dyn Fn(usize) -> Panel,
    panels: usize,
    pw: usize,
    ph: usize,
    top: Option<f32>,
) -> Result<(), String> {
    let fail = |e: DrawingAreaErrorKind<_>| e.to_string();
    let (width, height) = (canvas.width as u32, canvas.height as u32);
    let root = BitMapBackend::with_buffer(&mut canvas.rgb, (width, height)).into_drawing_area();
    let font = |size: u32, colour: RGBColor| (FAMILY, size).into_font().color(&colour);
    let xy = |x: usize, y: usize| (x as i32, y as i32);
    root.draw(&Text::new(view.title.as_str(), xy(GAP, 8), font(TITLE_FONT, Tone::Plain.colour())))
        .map_err(fail)?;
    for (i, (line, tone)) in view.status.iter().enumerate() {
        let y = 10 + LINE_PX * (i + 1);
        root.draw(&Text::new(line.as_str(), xy(GAP, y), font(LINE_FONT, tone.colour())))
            .map_err(fail)?;
    }
    let mut captions =
        vec![if view.chosen.is_some() { "RGB (red ring: chosen cell)" } else { "RGB" }];
    if view.depth_panel {
        captions.push("depth (near = light)");
    }
    captions.push(if view.probs.is_some() {
        "probability, log scale (white square: most likely)"
    } else {
        "valid cells"
    });
    for (i, caption) in captions.iter().enumerate() {
        let p = at(i);
        root.draw(&Text::new(
            *caption,
            xy(p.left, p.top - CAPTION_PX + 3),
            font(13, Tone::Plain.colour()),
        ))
        .map_err(fail)?;
    }
    if let Some(normal) = view.normal {
        let p = at(0);
        let s = p.scale as f32;
        let to =
            |q: [f32; 2]| ((p.left as f32 + q[0] * s) as i32, (p.top as f32 + q[1] * s) as i32);
        let path = vec![to(normal.0), to(normal.1)];
        root.draw(&PathElement::new(path, RGBColor(255, 215, 0).stroke_width(3))).map_err(fail)?;
    }
    if let (Some(top), true) = (top, view.probs.is_some()) {
        let p = at(panels - 1);
        let x = p.left + pw + 8 + BAR_W + 4;
        let middle = top * 10f32.powf(-DECADES / 2.0);
        let bottom = top * 10f32.powf(-DECADES);
        let ticks = [
            (format!("{top:.3}"), p.top),
            (format!("{middle:.1e}"), p.top + ph / 2 - 7),
            (format!("≤{bottom:.0e}"), p.top + ph - 14),
        ];
        for (label, y) in ticks {
            root.draw(&Text::new(label, xy(x, y), font(12, Tone::Plain.colour()))).map_err(fail)?;
        }
    }
    root.present().map_err(fail)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs() -> Obs {
        Obs {
            width: 8,
            height: 8,
            rgb: vec![100; 8 * 8 * 3],
            depth: vec![0.5; 64],
            valid: (0..16).map(|i| i != 0).collect(),
            safe: Vec::new(),
        }
    }

    #[test]
    fn the_map_panel_shows_viridis_the_mask_border_and_the_chosen_cell() {
        let obs = obs();
        let mut probs = vec![0.01; 16];
        probs[5] = 0.5; // cell (1, 1)
        let view = View {
            obs: &obs,
            map: (4, 4),
            probs: Some(&probs),
            chosen: Some(Pixel { x: 3, y: 3 }),
            normal: None,
            depth_panel: true,
            title: "title".into(),
            status: vec![("picked".into(), Tone::Good)],
        };
        let pic = render(&view).unwrap();
        let scale = PANEL_PX / 8;
        let header = 10 + LINE_PX * 2 + 4 + CAPTION_PX;
        let map_left = GAP + 2 * (8 * scale + GAP);
        let px = |x: usize, y: usize| {
            let i = 3 * ((header + y) * pic.width + x);
            [pic.rgb[i], pic.rgb[i + 1], pic.rgb[i + 2]]
        };
        assert_eq!(px(GAP + 3, 3), [100, 100, 100], "the RGB panel is the camera image");
        let at_map =
            |ix: usize, iy: usize| px(map_left + ix * scale + scale / 2, iy * scale + scale / 2);
        // Cell (1, 1) covers image pixels 2..4: the peak, yellow.
        assert_eq!(at_map(3, 3), viridis(1.0));
        // Cell (2, 2) is valid with a low probability: dark violet.
        assert_eq!(at_map(5, 5), viridis(shade(0.02)));
        assert!((shade(0.02) - (1.0 - 1.699 / 3.0)).abs() < 1e-3 && shade(1e-6) == 0.0);
        // Cell (0, 0) is invalid: grey, and the edge of cell (1, 0) next to it is white.
        let invalid = at_map(0, 0);
        assert!(invalid[0] == invalid[1] && invalid[1] == invalid[2], "{invalid:?}");
        assert_eq!(px(map_left + 2 * scale, scale), [255, 255, 255]);
        // The chosen cell (3, 3) is ringed in red somewhere around its centre on the RGB panel.
        let centre = (GAP + 7 * scale, 7 * scale);
        let red = (0..pic.width).any(|x| px(x, centre.1) == [255, 30, 30] && x < GAP + 8 * scale);
        assert!(red && px(centre.0, centre.1) == [100, 100, 100]);
        assert_eq!(pic.rgb.len(), pic.width * pic.height * 3);
    }

    #[test]
    fn a_policy_without_a_distribution_gets_its_valid_cells_tinted_and_no_bar() {
        let obs = obs();
        let view = View {
            obs: &obs,
            map: (4, 4),
            probs: None,
            chosen: None,
            normal: None,
            depth_panel: false,
            title: "heuristic".into(),
            status: Vec::new(),
        };
        let pic = render(&view).unwrap();
        assert!(pic.width > 2 * PANEL_PX, "{}", pic.width);
        assert_eq!(most_likely(&[0.1, 0.7, 0.2], &[true, false, true]), Some(2));
    }
}
