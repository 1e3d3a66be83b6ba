//! The learning curve of `pickfleet train`: rows of (env steps, metrics) kept in memory, written
//! as CSV (every value, with a header) and as a PNG of four panels against env steps — success
//! rate and completion of the periodic evaluation (top left, blue and orange, y from 0 to 1),
//! training episode return (top right), policy loss (bottom left) and value loss (bottom right),
//! each panel scaled to its own data range (the CSV has the numbers).

use super::WriteError;
use std::path::Path;

/// One point of the curve; `None` where the value was not measured at this point.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CurvePoint {
    pub env_steps: u64,
    pub updates: u64,
    pub eval_success_rate: Option<f64>,
    pub eval_completion: Option<f64>,
    pub eval_avg_picked: Option<f64>,
    pub train_return: Option<f64>,
    pub policy_loss: Option<f64>,
    pub value_loss: Option<f64>,
    pub entropy: Option<f64>,
}

const PANEL_W: usize = 360;
const PANEL_H: usize = 220;
const MARGIN: usize = 12;

/// Writes `points` as CSV.
pub fn write_csv(points: &[CurvePoint], path: &Path) -> Result<(), WriteError> {
    let cell = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
    let mut text = String::from(
        "env_steps,updates,eval_success_rate,eval_completion,eval_avg_picked,train_return,policy_loss,value_loss,entropy\n",
    );
    for p in points {
        text.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            p.env_steps,
            p.updates,
            cell(p.eval_success_rate),
            cell(p.eval_completion),
            cell(p.eval_avg_picked),
            cell(p.train_return),
            cell(p.policy_loss),
            cell(p.value_loss),
            cell(p.entropy)
        ));
    }
    std::fs::write(path, text).map_err(|e| WriteError(path.to_path_buf(), e.to_string()))
}

struct Canvas {
    width: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: usize, y: usize, colour: [u8; 3]) {
        let i = 3 * (y * self.width + x);
        self.rgb[i..i + 3].copy_from_slice(&colour);
    }

    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), colour: [u8; 3]) {
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1)] {
                self.put(x as usize + dx, y as usize + dy, colour);
            }
        }
    }
}

/// Draws series (value per point, colour) in the panel at (`left`, `top`); `fixed` gives the
/// y range, else the data's own.
fn panel(
    canvas: &mut Canvas,
    (left, top): (usize, usize),
    xs: &[f64],
    series: &[(Vec<Option<f64>>, [u8; 3])],
    fixed: Option<(f64, f64)>,
) {
    let (x0, y0) = (left + MARGIN, top + MARGIN);
    let (w, h) = (PANEL_W - 2 * MARGIN, PANEL_H - 2 * MARGIN);
    for x in x0..=x0 + w {
        canvas.put(x, y0 + h, [0, 0, 0]);
        canvas.put(x, y0, [200, 200, 200]);
    }
    for y in y0..=y0 + h {
        canvas.put(x0, y, [0, 0, 0]);
        canvas.put(x0 + w, y, [200, 200, 200]);
    }
    let values = series.iter().flat_map(|(v, _)| v.iter().flatten().copied());
    let (lo, hi) = fixed.unwrap_or_else(|| {
        values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
    });
    if !lo.is_finite() || !hi.is_finite() || xs.is_empty() {
        return;
    }
    let span = if hi > lo { hi - lo } else { 1.0 };
    let x_max = xs.iter().copied().fold(1.0, f64::max);
    let to_px = |x: f64, v: f64| {
        let px = x0 as f64 + x / x_max * w as f64;
        let py = (y0 + h) as f64 - ((v - lo) / span).clamp(0.0, 1.0) * (h - 1) as f64;
        (px.min((x0 + w - 1) as f64), py)
    };
    for (values, colour) in series {
        let points: Vec<(f64, f64)> =
            xs.iter().zip(values).filter_map(|(&x, v)| v.map(|v| to_px(x, v))).collect();
        for pair in points.windows(2) {
            canvas.line(pair[0], pair[1], *colour);
        }
        if let [only] = points.as_slice() {
            canvas.line(*only, *only, *colour);
        }
    }
}

/// Writes the four-panel PNG of `points`.
pub fn write_png(points: &[CurvePoint], path: &Path) -> Result<(), WriteError> {
    let width = 2 * PANEL_W;
    let height = 2 * PANEL_H;
    let mut canvas = Canvas { width, rgb: vec![255; width * height * 3] };
    let xs: Vec<f64> = points.iter().map(|p| p.env_steps as f64).collect();
    let col = |f: fn(&CurvePoint) -> Option<f64>| points.iter().map(f).collect::<Vec<_>>();
    let (blue, orange) = ([31, 119, 180], [255, 127, 14]);
    panel(
        &mut canvas,
        (0, 0),
        &xs,
        &[(col(|p| p.eval_success_rate), blue), (col(|p| p.eval_completion), orange)],
        Some((0.0, 1.0)),
    );
    panel(&mut canvas, (PANEL_W, 0), &xs, &[(col(|p| p.train_return), blue)], None);
    panel(&mut canvas, (0, PANEL_H), &xs, &[(col(|p| p.policy_loss), blue)], None);
    panel(&mut canvas, (PANEL_W, PANEL_H), &xs, &[(col(|p| p.value_loss), blue)], None);
    pickfleet_sim::image::write_png(path, width, height, 3, &canvas.rgb)
        .map_err(|e| WriteError(path.to_path_buf(), e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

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
    }
}
