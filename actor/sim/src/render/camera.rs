//! Cameras: pinhole intrinsics and camera-to-world poses in the OpenCV convention (camera x
//! right, y down, z forward), the top camera over the basket with its random jitter.

use crate::config::CameraConfig;
use crate::rng::SimRng;
use rapier3d::math::{Mat3, Vec3};

/// Pinhole intrinsics in pixels (the dataset format's type: the CODs dataset stores them).
pub use pickfleet_dataset::Intrinsics;

/// The camera-frame point seen at pixel (x, y) of `k` at depth `z`.
pub fn unproject(k: &Intrinsics, x: usize, y: usize, z: f32) -> Vec3 {
    Vec3::from(k.unproject(x, y, z))
}

/// Camera to world: `rotation` is row-major with the camera axes as columns.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraPose {
    /// Camera centre in the world, metres.
    pub position: [f32; 3],
    /// Row-major rotation camera → world.
    pub rotation: [[f32; 3]; 3],
}

impl CameraPose {
    /// The pose from a rotation matrix (camera → world) and a position.
    pub fn from_matrix(position: Vec3, rotation: Mat3) -> Self {
        let r = rotation.transpose().to_cols_array_2d(); // rows of `rotation`
        Self { position: position.to_array(), rotation: r }
    }

    /// The rotation camera → world.
    pub fn matrix(&self) -> Mat3 {
        Mat3::from_cols_array_2d(&self.rotation).transpose()
    }

    /// A camera at `eye` looking at `target`, image "up" as close to world `up` as possible.
    pub fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Self {
        let z = (target - eye).normalize();
        let mut x = z.cross(-up);
        if x.length_squared() < 1e-8 {
            x = z.any_orthonormal_vector();
        }
        let x = x.normalize();
        let y = z.cross(x);
        Self::from_matrix(eye, Mat3::from_cols(x, y, z))
    }

    /// The camera centre.
    pub fn centre(&self) -> Vec3 {
        Vec3::from(self.position)
    }

    /// A camera-frame point in the world.
    pub fn to_world(&self, p: Vec3) -> Vec3 {
        self.matrix() * p + self.centre()
    }
}

/// The top camera: above the basket centre at `height_m`, looking straight down with image x
/// along world x; with `rng`, jittered by up to ±`jitter_position_m` and ±`jitter_angle_deg`.
pub fn top_camera(config: &CameraConfig, rng: Option<&mut SimRng>) -> CameraPose {
    let base = Mat3::from_cols(Vec3::X, -Vec3::Y, -Vec3::Z);
    let mut position = Vec3::new(0.0, 0.0, config.height_m);
    let mut rotation = base;
    if let Some(rng) = rng {
        let p = config.jitter_position_m;
        position += Vec3::new(rng.range(-p, p), rng.range(-p, p), rng.range(-p, p));
        let a = config.jitter_angle_deg.to_radians();
        let tilt = Mat3::from_euler(
            rapier3d::glamx::EulerRot::XYZ,
            rng.range(-a, a),
            rng.range(-a, a),
            rng.range(-a, a),
        );
        rotation = tilt * base;
    }
    CameraPose::from_matrix(position, rotation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_follow_the_reference_and_round_trip() {
        let k = Intrinsics::square(256, 60.0);
        assert!((k.fx - 221.7).abs() < 0.1);
        let pose = CameraPose::look_at(Vec3::new(0.3, 0.1, 0.5), Vec3::ZERO, Vec3::Z);
        let back = CameraPose::from_matrix(pose.centre(), pose.matrix());
        assert_eq!(pose, back);
        // The optical axis points at the target.
        let forward = pose.to_world(Vec3::Z) - pose.centre();
        assert!(forward.dot(-Vec3::new(0.3, 0.1, 0.5).normalize()) > 0.999);
    }
}
