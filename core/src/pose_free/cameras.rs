//! Each frame's ray camera for progressive training: the virtual camera of the method (the paper's
//! sheared crop, or the exact look-at variant) or the real camera (the "real camera only" ablation).
//! Training samples raw pixels and maps their ray directions into the ray camera, which is the same
//! as rendering the crop with K_v.

use crate::camera::Camera;
use crate::masks::distance::bounding_box;
use crate::virtual_camera::{Crop, LookAt};
use nalgebra::{Matrix3, Point2};
use serde::{Deserialize, Serialize};

/// Which camera the 4-DoF (or 6-DoF) poses of progressive training live in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraModel {
    /// The paper's virtual camera: crop M, K_v, shear A = K_v^-1 M K (not a rigid motion).
    Paper,
    /// The camera turned to look at the mask centre, crop by homography (exact).
    Exact,
    /// No virtual camera: poses in the real camera, 6 DoF.
    Real,
}

/// Radius of the object in normalised units that sets the initial distances (inside the unit sphere
/// the fields live in, with a margin for a mask that a hand shrinks).
const OBJECT_RADIUS: f64 = 0.7;
/// Crop border around the mask box, fraction of its longer side (as the paper's "small border").
pub const CROP_BORDER: f64 = 0.1;
/// Side of the virtual image, pixels (only the crop's scale depends on it).
pub const CROP_SIZE: u32 = 256;

#[derive(Debug, Clone, Copy, Serialize)]
pub struct RayCamera {
    /// Raw camera direction -> ray-camera direction.
    #[serde(skip)]
    pub view: Matrix3<f64>,
    pub crop: Option<CropInfo>,
    /// Distance at which an object of radius `OBJECT_RADIUS` looks as large as the mask.
    pub base_distance: f64,
    /// The mask centre's ray in the ray camera, as (x / z, y / z): zero in a virtual camera.
    pub centre_offset: [f64; 2],
}

/// The crop of a virtual camera, as written to `virtual_poses.json`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CropInfo {
    pub centre: [f64; 2],
    pub scale: f64,
    pub size: u32,
}

/// The ray camera of a frame with mask `mask` (row-major, `width` wide); None for an empty mask.
pub fn ray_camera(model: CameraModel, camera: &Camera, mask: &[bool], width: usize) -> Option<RayCamera> {
    let bbox = bounding_box(mask, width)?;
    let k = camera.intrinsics;
    let crop = Crop::around_box(bbox, CROP_BORDER, CROP_SIZE);
    let (x0, y0, x1, y1) = bbox;
    let half_diag = 0.5 * (((x1 - x0 + 1).pow(2) + (y1 - y0 + 1).pow(2)) as f64).sqrt();
    let base_distance = OBJECT_RADIUS * k.fx.min(k.fy) / half_diag.max(1.0);
    // The box centre through the distortion: the virtual cameras are built on the ideal pinhole.
    let c = camera.undistort_to_normalised(crop.centre);
    let undistorted = Point2::new(k.fx * c.x + k.cx, k.fy * c.y + k.cy);
    let centred = Crop { centre: undistorted, ..crop };
    let info = Some(CropInfo { centre: [undistorted.x, undistorted.y], scale: crop.scale, size: crop.size });
    let (view, crop, centre_offset) = match model {
        CameraModel::Paper => (centred.shear(&k), info, [0.0; 2]),
        CameraModel::Exact => {
            let look = LookAt::through(&k, undistorted, &centred);
            (*look.look.inverse().to_rotation_matrix().matrix(), info, [0.0; 2])
        }
        CameraModel::Real => (Matrix3::identity(), None, [c.x, c.y]),
    };
    Some(RayCamera { view, crop, base_distance, centre_offset })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use nalgebra::Vector3;

    #[test]
    fn virtual_cameras_put_the_mask_centre_on_the_axis() {
        let camera = Camera::pinhole(Intrinsics { width: 64, height: 48, fx: 60.0, fy: 60.0, cx: 31.5, cy: 23.5 });
        let mask: Vec<bool> =
            (0..64 * 48).map(|i| (40..50).contains(&(i % 64)) && (5..15).contains(&(i / 64))).collect();
        let centre = camera.unproject(Point2::new(44.5, 9.5));
        for model in [CameraModel::Paper, CameraModel::Exact] {
            let rc = ray_camera(model, &camera, &mask, 64).expect("a mask");
            let d = rc.view * centre;
            assert!(d.x.abs() < 1e-9 && d.y.abs() < 1e-9, "{model:?}: {d}");
        }
        let real = ray_camera(CameraModel::Real, &camera, &mask, 64).expect("a mask");
        assert_eq!(real.view, Matrix3::identity());
        let expected = centre / centre.z;
        assert!((Vector3::new(real.centre_offset[0], real.centre_offset[1], 1.0) - expected).norm() < 1e-9);
        assert!(ray_camera(CameraModel::Paper, &camera, &[false; 64 * 48], 64).is_none());
    }
}
