//! The `[sim]` config section: every number of DESIGN §4 as a field with its default.

use serde::{Deserialize, Serialize};

/// `[sim]`: the simulated bin, camera and objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Objects dropped into the basket at the start of an episode. Default 10 (the paper trains
    /// with 10 and tests with 20 and 30).
    pub num_objects: usize,
    /// `[sim.camera]`.
    pub camera: CameraConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self { num_objects: 10, camera: CameraConfig::default() }
    }
}

/// `[sim.camera]`: the top camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width and height in pixels. Default 128 (the paper renders 256).
    pub resolution: usize,
    /// Vertical field of view in degrees. Default 60 (*code*).
    pub fov_deg: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self { resolution: 128, fov_deg: 60.0 }
    }
}

impl SimConfig {
    /// Checks what serde cannot (ranges, consistency). The key is relative to `[sim]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.num_objects == 0 {
            return Err(InvalidValue::new("num_objects", "must be at least 1"));
        }
        if self.camera.resolution < 8 {
            return Err(InvalidValue::new("camera.resolution", "must be at least 8 pixels"));
        }
        if !(self.camera.fov_deg > 1.0 && self.camera.fov_deg < 179.0) {
            return Err(InvalidValue::new("camera.fov_deg", "must be between 1 and 179 degrees"));
        }
        Ok(())
    }
}

/// A config value that parsed but is out of range: `key` is relative to the section.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{key}` {reason}")]
pub struct InvalidValue {
    /// Dotted key path inside the section, e.g. `camera.resolution`.
    pub key: String,
    /// What is wrong with it.
    pub reason: String,
}

impl InvalidValue {
    /// A refusal of `key` for `reason`.
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { key: key.into(), reason: reason.into() }
    }
}
