//! Camera poses as optimisable parameters: a per-frame correction xi = (omega, v) applied on the left of
//! an object-to-camera pose, T = exp(xi) T0 (camera frame), and the chain rule from a ray's gradient
//! (origin, direction in the normalised object frame) to the gradient with respect to xi.
//!
//! With the sample distances along the ray held fixed, a left perturbation moves the object-frame ray
//! as origin' = origin - R^T v / scale and dir' = dir - R^T (omega x d_cam), to first order.

use super::data::Normalisation;
use super::ray::RayGrad;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// A pose correction in the camera frame: rotation vector and translation (scan units).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PoseDelta {
    pub omega: Vector3<f64>,
    pub v: Vector3<f64>,
}

impl PoseDelta {
    /// exp(xi) T0 (rotation and translation applied separately: exact for the rotation, and the
    /// first-order exponential for the translation, which is what the gradient below linearises).
    pub fn apply(&self, pose: &Isometry3<f64>) -> Isometry3<f64> {
        let rotation = UnitQuaternion::from_scaled_axis(self.omega);
        let moved = Isometry3::from_parts(Translation3::from(self.v), rotation);
        moved * pose
    }
}

/// dL/d(omega, v) at xi = 0 for a ray of camera-frame direction `d_cam` through `pose`, given the ray's
/// gradient in the normalised object frame.
pub fn pose_gradient(pose: &Isometry3<f64>, norm: &Normalisation, d_cam: &Vector3<f64>, g: &RayGrad) -> PoseDelta {
    let r = pose.rotation;
    let g_origin = r * g.origin.cast::<f64>();
    let g_dir = r * g.dir.cast::<f64>();
    PoseDelta { omega: g_dir.cross(d_cam), v: -g_origin / norm.scale }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::data::RayFrame;
    use crate::train::ray::tests::{loss, setup};

    /// The pose gradient against finite differences of the loss of a ray re-derived from exp(xi) T0.
    #[test]
    fn pose_gradient_matches_finite_differences() {
        let (fields, mut w, job) = setup();
        let norm = Normalisation { centre: [0.01, -0.02, 0.03], scale: 0.12 };
        let pose = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, 0.3),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.4),
        );
        let d_cam = Vector3::new(0.05, -0.03, 1.0).normalize();
        let ray_for = |p: &Isometry3<f64>| {
            let frame = RayFrame::new(p, &norm);
            let mut j = job;
            j.origin = frame.origin;
            j.dir = frame.camera_to_object * d_cam.cast::<f32>();
            j
        };
        let j0 = ray_for(&pose);
        let (t0, t1) = crate::render::occupancy::sphere_bounds(&j0.origin, &j0.dir, 0.9).expect("ray hits the object");
        let t: Vec<f32> = (0..40).map(|i| t0 + (t1 - t0) * i as f32 / 40.0).collect();
        let mut g = RayGrad::default();
        let base = loss(&fields, &mut w, &j0, &t, Some(&mut g));
        let analytic = pose_gradient(&pose, &norm, &d_cam, &g);
        let h = 2e-5;
        for k in 0..6 {
            let delta = |s: f64| {
                let mut d = PoseDelta::default();
                if k < 3 {
                    d.omega[k] = s
                } else {
                    d.v[k - 3] = s * norm.scale
                }
                d
            };
            let forward = (loss(&fields, &mut w, &ray_for(&delta(h).apply(&pose)), &t, None) - base) / h;
            let backward = (base - loss(&fields, &mut w, &ray_for(&delta(-h).apply(&pose)), &t, None)) / h;
            // v was stepped in units of the scale: compare per unit of normalised translation.
            let a = if k < 3 { analytic.omega[k] } else { analytic.v[k - 3] * norm.scale };
            let tol = 0.05 * a.abs() + 5e-3;
            assert!((forward - a).abs() < tol || (backward - a).abs() < tol, "xi[{k}]: {forward} / {backward} vs {a}");
        }
    }
}
