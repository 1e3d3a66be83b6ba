//! A recorded episode as a rerun recording (`.rrd`, written by the rerun SDK to a file; no
//! viewer, server or network): on the `step` timeline, per action, the camera's RGB and depth
//! images under its pinhole (intrinsics of the episode's top camera, posed in the world), the
//! scene's point cloud unprojected from depth, the policy's probability map (viridis, log
//! scale as in the GIF) or the
//! valid mask, the chosen grasp's planned approach as a line strip (pre-grasp → approach →
//! contact) and its normal as an arrow, what the step did as a text log, and scalars over time
//! (objects picked and left, reward, the chosen cell's probability). Open it with `rerun FILE`.

use super::record::{self, Episode};
use crate::plots::WriteError;
use crate::plots::colormap::viridis;
use crate::plots::frame::shade;
use pickfleet_sim::Obs;
use std::path::Path;

/// The application id the recording carries.
pub const APPLICATION: &str = "pickfleet_replay";
/// Every how many pixels (in x and y) the point cloud takes one.
const CLOUD_STRIDE: usize = 1;

/// Writes `episode` to `path`; `title` names the policy and the bin.
pub fn write(episode: &Episode, title: &str, path: &Path) -> Result<(), WriteError> {
    let fail = |e: String| WriteError(path.to_path_buf(), e);
    let rec = rerun::RecordingStreamBuilder::new(APPLICATION)
        .save(path)
        .map_err(|e| fail(e.to_string()))?;
    log_episode(&rec, episode, title).map_err(|e| fail(e.to_string()))?;
    rec.flush_blocking().map_err(|e| fail(e.to_string()))
}

fn log_episode(
    rec: &rerun::RecordingStream,
    episode: &Episode,
    title: &str,
) -> Result<(), rerun::RecordingStreamError> {
    let (camera, k) = (&episode.camera, &episode.intrinsics);
    rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
    rec.log_static("summary", &rerun::TextDocument::new(title.to_string()))?;
    // The camera pose: columns of the camera → world rotation (OpenCV axes: x right, y down).
    let r = camera.rotation;
    let columns: [[f32; 3]; 3] = std::array::from_fn(|j| [r[0][j], r[1][j], r[2][j]]);
    rec.log_static(
        "world/camera",
        &rerun::Transform3D::from_translation_mat3x3(camera.position, columns),
    )?;
    rec.log_static(
        "world/camera",
        &rerun::Pinhole::from_focal_length_and_resolution(
            [k.fx, k.fy],
            [k.width as f32, k.height as f32],
        )
        .with_principal_point([k.cx, k.cy]),
    )?;
    for (i, step) in episode.steps.iter().enumerate() {
        rec.set_time_sequence("step", i as i64);
        log_observation(rec, episode, &step.obs)?;
        let (map_h, map_w) = episode.map;
        let cell = step.pixel.y * map_w + step.pixel.x;
        let map = match &step.probs {
            Some(p) => {
                let top = p.iter().copied().fold(f32::MIN_POSITIVE, f32::max);
                let rgb: Vec<u8> = (0..map_h * map_w)
                    .flat_map(
                        |c| if step.obs.valid[c] { viridis(shade(p[c] / top)) } else { [40; 3] },
                    )
                    .collect();
                rec.log("policy/chosen_probability", &rerun::Scalars::single(f64::from(p[cell])))?;
                rgb
            }
            None => (0..map_h * map_w)
                .flat_map(|c| if step.obs.valid[c] { [0, 200, 170] } else { [40; 3] })
                .collect(),
        };
        rec.log("policy/map", &rerun::Image::from_rgb24(map, [map_w as u32, map_h as u32]))?;
        rec.log(
            "policy/map/chosen",
            &rerun::Points2D::new([[step.pixel.x as f32 + 0.5, step.pixel.y as f32 + 0.5]])
                .with_radii([0.8])
                .with_colors([rerun::Color::from_rgb(255, 30, 30)]),
        )?;
        let (text, _) = record::outcome(step);
        let hit = step.info.collision || step.info.ik_failure;
        let colour = if step.info.picked {
            rerun::Color::from_rgb(0, 200, 0)
        } else if hit {
            rerun::Color::from_rgb(230, 0, 0)
        } else {
            rerun::Color::from_rgb(230, 150, 0)
        };
        if step.approach.is_empty() {
            rec.log("world/approach", &rerun::Clear::flat())?;
            rec.log("world/grasp_normal", &rerun::Clear::flat())?;
        } else {
            rec.log(
                "world/approach",
                &rerun::LineStrips3D::new([step.approach.clone()])
                    .with_colors([colour])
                    .with_radii([0.002]),
            )?;
        }
        if let Some((p, n)) = step.info.grasp {
            rec.log(
                "world/grasp_normal",
                &rerun::Arrows3D::from_vectors([[n[0] * 0.05, n[1] * 0.05, n[2] * 0.05]])
                    .with_origins([p])
                    .with_colors([colour]),
            )?;
        }
        let level = if hit { rerun::TextLogLevel::ERROR } else { rerun::TextLogLevel::INFO };
        rec.log(
            "events",
            &rerun::TextLog::new(format!("step {}: {text}", step.info.actions)).with_level(level),
        )?;
        rec.log("metrics/picked", &rerun::Scalars::single(step.successes as f64))?;
        rec.log("metrics/objects_left", &rerun::Scalars::single(step.info.objects_left as f64))?;
        rec.log("metrics/reward", &rerun::Scalars::single(f64::from(step.reward)))?;
    }
    rec.set_time_sequence("step", episode.steps.len() as i64);
    log_observation(rec, episode, &episode.end_obs)?;
    rec.log(
        "events",
        &rerun::TextLog::new(format!("episode ended: {}", record::end_cause(episode.stats.end))),
    )?;
    Ok(())
}

/// The RGB and depth images and the point cloud of `obs`.
fn log_observation(
    rec: &rerun::RecordingStream,
    episode: &Episode,
    obs: &Obs,
) -> Result<(), rerun::RecordingStreamError> {
    let (w, h) = (obs.width as u32, obs.height as u32);
    rec.log("world/camera/rgb", &rerun::Image::from_rgb24(obs.rgb.clone(), [w, h]))?;
    let depth: Vec<u8> = obs.depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    rec.log(
        "world/camera/depth",
        &rerun::DepthImage::new(
            depth,
            rerun::ImageFormat::depth([w, h], rerun::ChannelDatatype::F32),
        )
        .with_meter(1.0),
    )?;
    let (mut points, mut colours) = (Vec::new(), Vec::new());
    for y in (0..obs.height).step_by(CLOUD_STRIDE) {
        for x in (0..obs.width).step_by(CLOUD_STRIDE) {
            let z = obs.depth[y * obs.width + x];
            if z <= 0.0 {
                continue;
            }
            let c = episode.intrinsics.unproject(x, y, z);
            points.push(episode.camera.to_world(c.into()).to_array());
            let i = 3 * (y * obs.width + x);
            colours.push(rerun::Color::from_rgb(obs.rgb[i], obs.rgb[i + 1], obs.rgb[i + 2]));
        }
    }
    rec.log(
        "world/scene",
        &rerun::Points3D::new(points).with_colors(colours).with_radii([0.0015]),
    )?;
    Ok(())
}

/// What a written recording holds, read back with the rerun decoder: its messages and the
/// entity paths its chunks log to.
#[derive(Debug, Default)]
pub struct Contents {
    pub messages: usize,
    pub entities: std::collections::BTreeSet<String>,
}

/// Reads the recording at `path` back.
pub fn read_back(path: &Path) -> Result<Contents, String> {
    use rerun::external::re_log_encoding::DecoderApp;
    let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut contents = Contents::default();
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let msg = msg.map_err(|e| e.to_string())?;
        contents.messages += 1;
        if let rerun::log::LogMsg::ArrowMsg(_, arrow) = &msg {
            let chunk = rerun::log::Chunk::from_arrow_msg(arrow).map_err(|e| e.to_string())?;
            contents.entities.insert(chunk.entity_path().to_string());
        }
    }
    Ok(contents)
}
