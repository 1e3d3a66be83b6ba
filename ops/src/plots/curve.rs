//! Pictures of the learning curve (its files are [`pickfleet_metrics::curve`]'s): one run's PNG
//! drawn with `plotters` (bitmap backend, the embedded DejaVu Sans font of [`super::fonts`]):
//! four panels against environment steps, each with a title, labelled axes with ticks and a
//! legend — periodic evaluation (success rate per pick and completion, 0–1), mean training
//! episode return, policy loss and value loss; and the comparison of several runs.

use super::WriteError;
use pickfleet_metrics::curve::CurvePoint;
use plotters::prelude::*;
use std::path::Path;

const WIDTH: u32 = 1200;
/// Series of at most this many points get a marker on each.
const MARKERS_UP_TO: usize = 80;
const HEIGHT: u32 = 800;

/// One panel: a title, the y axis label, a fixed y range (else the data's), and its series
/// (legend name, colour, (env steps, value) points).
struct Panel<'a> {
    title: &'a str,
    y_label: &'a str,
    y_range: Option<(f64, f64)>,
    series: Vec<Series<'a>>,
}

/// A series of a panel: legend name, colour, (env steps, value) points.
type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

/// The measured points of one column of `points`, against env steps.
fn column(points: &[CurvePoint], f: impl Fn(&CurvePoint) -> Option<f64>) -> Vec<(f64, f64)> {
    points
        .iter()
        .filter_map(|p| f(p).filter(|v| v.is_finite()).map(|v| (p.env_steps as f64, v)))
        .collect()
}

/// The y range of `panel`'s data, padded by 5 % (a flat series gets ±0.5).
fn y_range(panel: &Panel<'_>) -> (f64, f64) {
    if let Some(range) = panel.y_range {
        return range;
    }
    let values = panel.series.iter().flat_map(|(_, _, v)| v.iter().map(|&(_, y)| y));
    let (lo, hi) =
        values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad, hi + pad)
}

/// A panel's margin on every side and the width of its y label area, pixels.
const PANEL_MARGIN: u32 = 12;
const Y_LABEL_AREA: u32 = 64;
/// Size of the legend's labels, pixels, and about how wide one of their characters is.
const LEGEND_FONT: u32 = 14;
const LEGEND_CHAR_PX: f64 = 7.5;
/// The legend's line sample, padding and border, pixels.
const LEGEND_SAMPLE_PX: f64 = 56.0;

/// How far past the data the x axis runs (a factor ≥ 1) so that the legend, drawn in the upper
/// right corner, sits beside the curves rather than over their last points.
fn legend_room(panel: &Panel<'_>, area_width: u32) -> f64 {
    let chrome = f64::from(Y_LABEL_AREA + 2 * PANEL_MARGIN);
    let longest = panel.series.iter().map(|(name, _, _)| name.chars().count()).max().unwrap_or(0);
    let plot = (f64::from(area_width) - chrome).max(1.0);
    let legend = longest as f64 * LEGEND_CHAR_PX + LEGEND_SAMPLE_PX;
    if legend >= plot * 0.6 { 1.0 } else { plot / (plot - legend) }
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel<'_>,
) -> Result<(), String> {
    let x_max =
        panel.series.iter().flat_map(|(_, _, v)| v.iter().map(|&(x, _)| x)).fold(1.0, f64::max);
    let x_max = x_max * legend_room(panel, area.dim_in_pixel().0);
    let (y0, y1) = y_range(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(panel.title, (super::fonts::FAMILY, 20))
        .margin(PANEL_MARGIN)
        .x_label_area_size(44)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(0.0..x_max, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc(panel.y_label)
        .label_style((super::fonts::FAMILY, 14))
        .axis_desc_style((super::fonts::FAMILY, 15))
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .draw()
        .map_err(|e| e.to_string())?;
    for (name, colour, points) in &panel.series {
        let colour = *colour;
        chart
            .draw_series(LineSeries::new(points.iter().copied(), colour.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        // Markers only where they stay apart (a dense series reads better as its line).
        if points.len() <= MARKERS_UP_TO {
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(|e| e.to_string())?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((super::fonts::FAMILY, LEGEND_FONT))
        .draw()
        .map_err(|e| e.to_string())
}

/// Writes the four-panel PNG of `points`.
pub fn write_png(points: &[CurvePoint], path: &Path) -> Result<(), WriteError> {
    let fail = |e: String| WriteError(path.to_path_buf(), e);
    super::fonts::register().map_err(fail)?;
    let col = |f: fn(&CurvePoint) -> Option<f64>| column(points, f);
    let (blue, orange) = (RGBColor(31, 119, 180), RGBColor(255, 127, 14));
    let panels = [
        Panel {
            title: "Periodic evaluation (test split)",
            y_label: "share (0-1)",
            y_range: Some((0.0, 1.0)),
            series: vec![
                ("success rate per pick", blue, col(|p| p.eval_success_rate)),
                ("completion", orange, col(|p| p.eval_completion)),
            ],
        },
        Panel {
            title: "Training episodes",
            y_label: "mean return",
            y_range: None,
            series: vec![("episode return", blue, col(|p| p.train_return))],
        },
        Panel {
            title: "Policy loss",
            y_label: "clipped surrogate loss",
            y_range: None,
            series: vec![("policy loss", blue, col(|p| p.policy_loss))],
        },
        Panel {
            title: "Value loss",
            y_label: "smooth-L1 loss",
            y_range: None,
            series: vec![("value loss", blue, col(|p| p.value_loss))],
        },
    ];
    draw_panels(&panels, (2, 2), path)
}

/// Draws `panels` in a (rows, columns) grid into the PNG at `path`.
fn draw_panels(panels: &[Panel<'_>], grid: (usize, usize), path: &Path) -> Result<(), WriteError> {
    let fail = |e: String| WriteError(path.to_path_buf(), e);
    let mut rgb = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        for (area, panel) in root.split_evenly(grid).iter().zip(panels) {
            draw_panel(area, panel).map_err(fail)?;
        }
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    pickfleet_sim::image::write_png(path, WIDTH as usize, HEIGHT as usize, 3, &rgb)
        .map_err(|e| WriteError(path.to_path_buf(), e.to_string()))
}

/// The mean of each point with the `window - 1` before it (a trailing moving average).
fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let window = window.max(1);
    (0..points.len())
        .map(|i| {
            let from = (i + 1).saturating_sub(window);
            let ys = &points[from..=i];
            (points[i].0, ys.iter().map(|&(_, y)| y).sum::<f64>() / ys.len() as f64)
        })
        .collect()
}

/// Colours of the runs of a comparison (matplotlib's "tab10").
const RUN_COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Runs at most in one comparison (one colour each).
pub const MAX_COMPARED_RUNS: usize = RUN_COLOURS.len();

/// Writes a PNG comparing runs (name, points), one colour per run, against env steps: the
/// periodic evaluation's completion and success rate per pick, and the training return
/// (a moving average over `smooth` points).
pub fn write_comparison_png(
    runs: &[(String, Vec<CurvePoint>)],
    smooth: usize,
    path: &Path,
) -> Result<(), WriteError> {
    let fail = |e: String| WriteError(path.to_path_buf(), e);
    if runs.len() > MAX_COMPARED_RUNS {
        return Err(fail(format!("at most {MAX_COMPARED_RUNS} runs, not {}", runs.len())));
    }
    super::fonts::register().map_err(fail)?;
    let series = |f: fn(&CurvePoint) -> Option<f64>, smooth: usize| {
        runs.iter()
            .zip(RUN_COLOURS)
            .map(|((name, points), colour)| {
                (name.as_str(), colour, moving_average(&column(points, f), smooth))
            })
            .collect::<Vec<_>>()
    };
    let panels = [
        Panel {
            title: "Periodic evaluation: completion",
            y_label: "completion (0-1)",
            y_range: Some((0.0, 1.0)),
            series: series(|p| p.eval_completion, 1),
        },
        Panel {
            title: "Periodic evaluation: success rate per pick",
            y_label: "success rate (0-1)",
            y_range: Some((0.0, 1.0)),
            series: series(|p| p.eval_success_rate, 1),
        },
        Panel {
            title: "Training episodes (moving average)",
            y_label: "mean return",
            y_range: None,
            series: series(|p| p.train_return, smooth),
        },
    ];
    draw_panels(&panels, (3, 1), path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pickfleet_metrics::curve::{read_csv, write_csv};

    #[test]
    fn curve_files_hold_every_point() {
        let dir = tempfile::tempdir().unwrap();
        let points: Vec<CurvePoint> = (0..5)
            .map(|i| CurvePoint {
                env_steps: i * 100,
                updates: i,
                eval_success_rate: (i % 2 == 0).then_some(i as f64 / 4.0),
                train_return: Some(-1.0 + i as f64 * 0.2),
                policy_loss: Some(0.1),
                value_loss: Some(1.0 / (i + 1) as f64),
                ..Default::default()
            })
            .collect();
        write_csv(&points, &dir.path().join("curve.csv")).unwrap();
        let text = std::fs::read_to_string(dir.path().join("curve.csv")).unwrap();
        assert_eq!(text.lines().count(), 6);
        assert!(text.lines().nth(3).unwrap().starts_with("200,2,0.500000,,"), "{text}");
        write_png(&points, &dir.path().join("curve.png")).unwrap();
        let bytes = std::fs::read(dir.path().join("curve.png")).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // Text was drawn: some pixels are neither white nor a series colour (antialiased
        // glyphs of titles, labels and ticks).
        let decoded = png_pixels(&bytes);
        let grey = decoded
            .chunks(3)
            .filter(|p| p[0] == p[1] && p[1] == p[2] && p[0] > 0 && p[0] < 200)
            .count();
        assert!(grey > 2000, "only {grey} grey pixels: no text drawn?");
    }

    fn png_pixels(bytes: &[u8]) -> Vec<u8> {
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        buf
    }

    #[test]
    fn runs_read_back_from_their_curves_compare() {
        let dir = tempfile::tempdir().unwrap();
        let points: Vec<CurvePoint> = (0..6)
            .map(|i| CurvePoint {
                env_steps: i * 50,
                updates: i,
                eval_completion: (i % 3 == 0).then_some(0.25),
                train_return: Some(i as f64 * 0.1 - 0.5),
                ..Default::default()
            })
            .collect();
        let csv = dir.path().join("curve.csv");
        write_csv(&points, &csv).unwrap();
        let back = read_csv(&csv).unwrap();
        let runs = vec![("a".to_string(), back.clone()), ("b".to_string(), back)];
        write_comparison_png(&runs, 3, &dir.path().join("compare.png")).unwrap();
        let bytes = std::fs::read(dir.path().join("compare.png")).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }

    #[test]
    fn the_moving_average_trails() {
        let points = [(0.0, 0.0), (1.0, 3.0), (2.0, 6.0)];
        assert_eq!(moving_average(&points, 2), vec![(0.0, 0.0), (1.0, 1.5), (2.0, 4.5)]);
        assert_eq!(moving_average(&points, 1), points.to_vec());
    }

    #[test]
    fn the_x_axis_leaves_the_legend_room_beside_the_data() {
        let blue = RGBColor(0, 0, 255);
        let panel = |name| Panel {
            title: "t",
            y_label: "y",
            y_range: None,
            series: vec![(name, blue, vec![(0.0, 0.0), (100.0, 1.0)])],
        };
        let short = legend_room(&panel("Shao"), 1200);
        let long = legend_room(&panel("CODs + depth (ours), seed 1"), 1200);
        assert!(1.0 < short && short < long, "{short} {long}");
        // The share of the plot right of the data holds the legend.
        let plot = 1200.0 - f64::from(Y_LABEL_AREA + 2 * PANEL_MARGIN);
        assert!((1.0 - 1.0 / long) * plot >= 27.0 * LEGEND_CHAR_PX + LEGEND_SAMPLE_PX - 1e-9);
        // A legend wider than most of a narrow panel is left where it is.
        assert_eq!(legend_room(&panel("CODs + depth (ours), seed 1"), 300), 1.0);
    }

    #[test]
    fn an_empty_or_flat_curve_still_draws() {
        let dir = tempfile::tempdir().unwrap();
        write_png(&[], &dir.path().join("empty.png")).unwrap();
        let flat = [CurvePoint { env_steps: 10, train_return: Some(0.5), ..Default::default() }];
        write_png(&flat, &dir.path().join("flat.png")).unwrap();
    }
}
