//! The one font of every figure: DejaVu Sans (`ops/assets/fonts/`, Bitstream Vera license),
//! embedded in the binary and registered with `plotters`' ab_glyph text renderer, so figures
//! draw the same text on machines without any system fonts.

use std::sync::OnceLock;

/// The family name figures ask for.
pub const FAMILY: &str = "sans-serif";

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Registers the embedded font (once per process).
pub fn register() -> Result<(), String> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font(FAMILY, plotters::style::FontStyle::Normal, FONT)
            .map_err(|_| "the embedded DejaVu Sans font does not load".to_string())
    })
    .clone()
}
