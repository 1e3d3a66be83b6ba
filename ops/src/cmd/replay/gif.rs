//! A recorded episode as an animated GIF: a frame per action ([`record::step_view`]) and one of
//! the scene after the end ([`record::end_view`]), looping. Each frame gets its own 256-colour
//! palette (NeuQuant, the `gif` crate's quantizer).

use super::record::{self, Episode};
use crate::plots::WriteError;
use crate::plots::frame;
use std::path::Path;

/// How long a step's frame shows, and the first and the last frame, hundredths of a second.
const STEP_DELAY: u16 = 90;
const FIRST_DELAY: u16 = 150;
const LAST_DELAY: u16 = 300;
/// NeuQuant's sampling speed (1 best, 30 fastest).
const QUANTIZER_SPEED: i32 = 10;

/// Writes `episode` to `path`; `title` names the policy and the bin on every frame. Returns the
/// frames written.
pub fn write(episode: &Episode, title: &str, path: &Path) -> Result<usize, WriteError> {
    let fail = |e: String| WriteError(path.to_path_buf(), e);
    let mut views: Vec<frame::View<'_>> =
        (0..episode.steps.len()).map(|i| record::step_view(episode, i, title)).collect();
    views.push(record::end_view(episode, title));
    let pictures = views.iter().map(frame::render).collect::<Result<Vec<_>, _>>().map_err(fail)?;
    let (width, height) = (pictures[0].width, pictures[0].height);
    if pictures.iter().any(|p| (p.width, p.height) != (width, height)) {
        return Err(fail("the frames of one episode differ in size".into()));
    }
    let size = |v: usize| u16::try_from(v).map_err(|_| fail(format!("a frame {v} px across")));
    let (w, h) = (size(width)?, size(height)?);
    let file = std::fs::File::create(path).map_err(|e| fail(e.to_string()))?;
    let mut encoder = gif::Encoder::new(std::io::BufWriter::new(file), w, h, &[])
        .map_err(|e| fail(e.to_string()))?;
    encoder.set_repeat(gif::Repeat::Infinite).map_err(|e| fail(e.to_string()))?;
    let last = pictures.len() - 1;
    for (i, picture) in pictures.iter().enumerate() {
        let mut frame = gif::Frame::from_rgb_speed(w, h, &picture.rgb, QUANTIZER_SPEED);
        frame.delay = match i {
            0 => FIRST_DELAY,
            i if i == last => LAST_DELAY,
            _ => STEP_DELAY,
        };
        encoder.write_frame(&frame).map_err(|e| fail(e.to_string()))?;
    }
    encoder.into_inner().map_err(|e| fail(e.to_string()))?;
    Ok(pictures.len())
}
