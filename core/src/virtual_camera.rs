//! The virtual camera of the method (METHOD.md, Sec. 3.3): per frame, a square crop around the mask
//! whose camera looks at the object, so that the object's pose there has 4 DoF (a rotation and a
//! distance along the optical axis).
//!
//! Two variants:
//! - **Paper** (`Crop`): the crop is a scale + shift M of the raw image; with virtual intrinsics K_v
//!   (focal f * scale, principal point at the crop centre), M u = K_v (A R x + A t) with
//!   A = K_v^-1 M K = [[1, 0, -a], [0, 1, -b], [0, 0, 1]], a shear by the mask centre's offset from
//!   the principal point over the focal length. (A R, A t) is not a rigid motion, so the 4-DoF pose
//!   (R_v, (0, 0, d)) only approximates it; the real-camera refinement fixes the rest.
//! - **Exact** (`LookAt`): the camera is rotated about its centre so that the ray through the mask
//!   centre becomes the optical axis, and the crop is the homography that rotation induces; then
//!   R = R_look R_v holds exactly and t = R_look (0, 0, d) when the object centre is on that ray.

use crate::camera::Intrinsics;
use nalgebra::{Isometry3, Matrix3, Point2, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};

/// A square crop of `size` x `size` pixels around a mask: the paper's transform M and K_v.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crop {
    /// Raw-image pixel at the crop's centre (the mask box centre).
    pub centre: Point2<f64>,
    /// Crop pixels per raw pixel.
    pub scale: f64,
    pub size: u32,
}

impl Crop {
    /// The crop around a mask bounding box (x0, y0, x1, y1, inclusive) grown by `border` (fraction of
    /// its longer side on each side), made square, rendered at `size` pixels.
    pub fn around_box(bbox: (usize, usize, usize, usize), border: f64, size: u32) -> Self {
        let (x0, y0, x1, y1) = bbox;
        let centre = Point2::new((x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0);
        let side = ((x1 - x0).max(y1 - y0) as f64 + 1.0) * (1.0 + 2.0 * border);
        Self { centre, scale: f64::from(size) / side, size }
    }

    /// M: raw pixel -> crop pixel (pixel centres at integer coordinates in both).
    pub fn m(&self) -> Matrix3<f64> {
        let half = (f64::from(self.size) - 1.0) / 2.0;
        Matrix3::new(
            self.scale,
            0.0,
            half - self.scale * self.centre.x,
            0.0,
            self.scale,
            half - self.scale * self.centre.y,
            0.0,
            0.0,
            1.0,
        )
    }

    pub fn raw_to_crop(&self, p: Point2<f64>) -> Point2<f64> {
        let q = self.m() * Vector3::new(p.x, p.y, 1.0);
        Point2::new(q.x, q.y)
    }

    pub fn crop_to_raw(&self, p: Point2<f64>) -> Point2<f64> {
        let half = (f64::from(self.size) - 1.0) / 2.0;
        Point2::new((p.x - half) / self.scale + self.centre.x, (p.y - half) / self.scale + self.centre.y)
    }

    /// K_v: the raw focal length times the scale, the principal point at the crop centre.
    pub fn virtual_intrinsics(&self, k: &Intrinsics) -> Intrinsics {
        let half = (f64::from(self.size) - 1.0) / 2.0;
        Intrinsics {
            width: self.size,
            height: self.size,
            fx: k.fx * self.scale,
            fy: k.fy * self.scale,
            cx: half,
            cy: half,
        }
    }

    /// A = K_v^-1 M K: the (non-rigid) map from the real camera frame to the virtual one.
    pub fn shear(&self, k: &Intrinsics) -> Matrix3<f64> {
        let a = (self.centre.x - k.cx) / k.fx;
        let b = (self.centre.y - k.cy) / k.fy;
        Matrix3::new(1.0, 0.0, -a, 0.0, 1.0, -b, 0.0, 0.0, 1.0)
    }

    /// The real object-to-camera pose of a 4-DoF virtual pose (rotation, distance): R = A^-1 R_v made
    /// rigid (nearest rotation), t = A^-1 (0, 0, d). This is the direct inverse; the method solves
    /// EPnP on projected surface points instead (`crate::pnp`), which copes with R_v's approximation.
    pub fn virtual_to_real(&self, k: &Intrinsics, rotation: &UnitQuaternion<f64>, distance: f64) -> Isometry3<f64> {
        let inv = self.shear(k).try_inverse().unwrap_or_else(Matrix3::identity);
        let r = inv * rotation.to_rotation_matrix().matrix();
        let rigid = Rotation3::from_matrix(&r);
        Isometry3::from_parts(Translation3::from(inv * Vector3::new(0.0, 0.0, distance)), UnitQuaternion::from(rigid))
    }

    /// The 4-DoF virtual pose nearest to a real pose: R_v = nearest rotation to A R, d = (A t).z.
    pub fn real_to_virtual(&self, k: &Intrinsics, pose: &Isometry3<f64>) -> (UnitQuaternion<f64>, f64) {
        let seen = into_ray_camera(pose, &self.shear(k));
        (seen.rotation, seen.translation.vector.z)
    }
}

/// A raw-camera pose seen in a ray camera whose directions are `view` times the raw ones: the
/// rotation nearest to view * R (view is a rotation for the exact virtual camera, the paper's shear
/// otherwise, as its real -> virtual conversion does) and the centre moved with the rays.
pub fn into_ray_camera(raw: &Isometry3<f64>, view: &Matrix3<f64>) -> Isometry3<f64> {
    let r = view * raw.rotation.to_rotation_matrix().matrix();
    let rotation = UnitQuaternion::from(Rotation3::from_matrix(&r));
    Isometry3::from_parts(Translation3::from(view * raw.translation.vector), rotation)
}

/// The exact variant: the camera turned to look along the ray through the mask centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LookAt {
    /// Rotation from the virtual (looking) camera frame to the real camera frame.
    pub look: UnitQuaternion<f64>,
    /// Focal length of the virtual camera, pixels (the crop's scale times the raw focal).
    pub focal: f64,
    pub size: u32,
}

impl LookAt {
    /// Looks through `centre` (raw pixel, undistorted) with the same scale as `crop`.
    pub fn through(k: &Intrinsics, centre: Point2<f64>, crop: &Crop) -> Self {
        let dir = Vector3::new((centre.x - k.cx) / k.fx, (centre.y - k.cy) / k.fy, 1.0).normalize();
        let look = UnitQuaternion::rotation_between(&Vector3::z(), &dir).unwrap_or_else(|| {
            // dir = -z cannot be a viewing ray; any half-turn would do.
            UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::x()), std::f64::consts::PI)
        });
        Self { look, focal: k.fx.min(k.fy) * crop.scale, size: crop.size }
    }

    pub fn virtual_intrinsics(&self) -> Intrinsics {
        let half = (f64::from(self.size) - 1.0) / 2.0;
        Intrinsics { width: self.size, height: self.size, fx: self.focal, fy: self.focal, cx: half, cy: half }
    }

    /// H: raw pixel -> crop pixel, H = K_v R_look^T K^-1 (up to scale).
    pub fn homography(&self, k: &Intrinsics) -> Matrix3<f64> {
        let kv = intrinsics_matrix(&self.virtual_intrinsics());
        let k_inv = intrinsics_matrix(k).try_inverse().unwrap_or_else(Matrix3::identity);
        kv * self.look.inverse().to_rotation_matrix().matrix() * k_inv
    }

    /// Real pose of a 4-DoF virtual pose: R = R_look R_v, t = R_look (0, 0, d); exact.
    pub fn virtual_to_real(&self, rotation: &UnitQuaternion<f64>, distance: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.look * Vector3::new(0.0, 0.0, distance)), self.look * rotation)
    }
}

pub fn intrinsics_matrix(k: &Intrinsics) -> Matrix3<f64> {
    Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn k() -> Intrinsics {
        Intrinsics { width: 640, height: 480, fx: 614.0, fy: 610.0, cx: 319.5, cy: 239.5 }
    }

    fn project(k: &Intrinsics, p: &Point3<f64>) -> Point2<f64> {
        Point2::new(k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy)
    }

    /// An object off to the side of the view, turned.
    fn pose() -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(0.12, -0.07, 0.6), UnitQuaternion::from_euler_angles(0.4, -0.7, 1.1))
    }

    fn object_points() -> Vec<Point3<f64>> {
        (0..27)
            .map(|i| {
                Point3::new(
                    (i % 3) as f64 * 0.03 - 0.03,
                    ((i / 3) % 3) as f64 * 0.03 - 0.03,
                    (i / 9) as f64 * 0.05 - 0.05,
                )
            })
            .collect()
    }

    #[test]
    fn the_crop_of_a_projection_is_the_projection_through_the_sheared_virtual_camera() {
        let (k, pose) = (k(), pose());
        let centre = project(&k, &Point3::from(pose.translation.vector));
        let crop = Crop { centre, scale: 2.3, size: 256 };
        let kv = crop.virtual_intrinsics(&k);
        let a = crop.shear(&k);
        for x in object_points() {
            let u = crop.raw_to_crop(project(&k, &(pose * x)));
            // K_v (A R x + A t), with (A R, A t) the paper's (R_v, t_v).
            let v = a * (pose * x).coords;
            let w = Point2::new(kv.fx * v.x / v.z + kv.cx, kv.fy * v.y / v.z + kv.cy);
            assert!((u - w).norm() < 1e-9, "{u} vs {w}");
            let back = crop.crop_to_raw(u);
            assert!((back - project(&k, &(pose * x))).norm() < 1e-9);
        }
    }

    #[test]
    fn a_centred_object_has_its_translation_on_the_virtual_axis() {
        let (k, pose) = (k(), pose());
        // The crop centred on the projection of the object's origin: A t = (0, 0, t_z).
        let crop = Crop { centre: project(&k, &Point3::from(pose.translation.vector)), scale: 2.0, size: 256 };
        let tv = crop.shear(&k) * pose.translation.vector;
        assert!(tv.x.abs() < 1e-12 && tv.y.abs() < 1e-12 && (tv.z - 0.6).abs() < 1e-12);
        // Real -> virtual -> real: exact translation, a rotation error that grows with the offset
        // from the image centre (the paper's approximation; about 1e-2 rad this far out).
        let (rv, d) = crop.real_to_virtual(&k, &pose);
        let back = crop.virtual_to_real(&k, &rv, d);
        assert!((back.translation.vector - pose.translation.vector).norm() < 1e-9);
        let angle = (back.rotation.inverse() * pose.rotation).angle();
        assert!(angle < 0.05, "{angle} rad");
    }

    #[test]
    fn the_look_at_variant_is_exact() {
        let (k, pose) = (k(), pose());
        let centre = project(&k, &Point3::from(pose.translation.vector));
        let crop = Crop { centre, scale: 2.0, size: 256 };
        let look = LookAt::through(&k, centre, &crop);
        // In the looking camera the object's centre is on the axis: its pose there is 4-DoF.
        let in_virtual = Isometry3::from_parts(Translation3::identity(), look.look.inverse()) * pose;
        let t = in_virtual.translation.vector;
        assert!(t.x.abs() < 1e-9 && t.y.abs() < 1e-9);
        let back = look.virtual_to_real(&in_virtual.rotation, t.z);
        assert!((back.translation.vector - pose.translation.vector).norm() < 1e-9);
        assert!((back.rotation.inverse() * pose.rotation).angle() < 1e-9);
        // And the homography maps raw projections to the virtual camera's projections.
        let h = look.homography(&k);
        let kv = look.virtual_intrinsics();
        for x in object_points() {
            let u = project(&k, &(pose * x));
            let q = h * Vector3::new(u.x, u.y, 1.0);
            let expected = project(&kv, &(in_virtual * x));
            assert!((Point2::new(q.x / q.z, q.y / q.z) - expected).norm() < 1e-6);
        }
    }

    #[test]
    fn a_box_crop_is_square_and_centred() {
        let crop = Crop::around_box((100, 50, 199, 129), 0.1, 128);
        assert_eq!(crop.centre, Point2::new(149.5, 89.5));
        // The longer side (100 px) plus 10 % on each side fills 128 px.
        assert!((crop.scale - 128.0 / 120.0).abs() < 1e-12);
        let c = crop.raw_to_crop(crop.centre);
        assert!((c.x - 63.5).abs() < 1e-12 && (c.y - 63.5).abs() < 1e-12);
    }
}
