//! Virtual -> real (METHOD.md, Sec. 3.5): surface points of the reconstruction projected with a
//! frame's virtual pose, mapped back to the raw image (M^-1, here the inverse of the ray-direction
//! map), and RANSAC EPnP with the real K gives the rigid real-camera pose that explains them best.

use crate::pnp::{Correspondence, PnpRansacConfig, refine_pose, solve_pnp_ransac};
use nalgebra::{Isometry3, Matrix3, Point2, Point3};

/// The real pose, and the RMS reprojection error (normalised image units) of the points it explains.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct RealPose {
    pub pose: Isometry3<f64>,
    pub rms: f64,
    pub inlier_fraction: f64,
}

/// `points` (normalised object frame), the frame's virtual pose and ray-direction map `view`;
/// `threshold` in normalised image units. None when the points do not project or EPnP fails.
pub fn real_pose(
    points: &[Point3<f64>],
    virtual_pose: &Isometry3<f64>,
    view: &Matrix3<f64>,
    threshold: f64,
    seed: u64,
) -> Option<RealPose> {
    let unview = view.try_inverse()?;
    let c: Vec<Correspondence> = points
        .iter()
        .filter_map(|x| {
            let y = unview * (virtual_pose * x).coords;
            (y.z > 1e-9).then(|| Correspondence { object: *x, image: Point2::new(y.x / y.z, y.y / y.z) })
        })
        .collect();
    let config = PnpRansacConfig { threshold, iterations: 100, seed };
    let (pose, inliers) = solve_pnp_ransac(&c, &config)?;
    let used: Vec<Correspondence> = inliers.iter().map(|&i| c[i]).collect();
    let pose = refine_pose(pose, &used, 10);
    let sum: f64 = used.iter().map(|p| crate::pnp::reprojection_error2(&pose, p)).sum();
    Some(RealPose {
        pose,
        rms: (sum / used.len().max(1) as f64).sqrt(),
        inlier_fraction: used.len() as f64 / c.len().max(1) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::virtual_camera::{Crop, LookAt};
    use nalgebra::{Translation3, UnitQuaternion};

    fn points() -> Vec<Point3<f64>> {
        use rand::Rng;
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        (0..300)
            .map(|_| {
                let v = nalgebra::Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                Point3::from(v.normalize() * 0.04)
            })
            .collect()
    }

    /// The exact virtual camera: EPnP gives back the real pose. The paper's sheared one: the 4-DoF
    /// pose is only the rotation nearest to A R, off by about half the shear (the mask centre's offset
    /// over the focal length, 0.23 here), which EPnP cannot undo and the refinement has to.
    #[test]
    fn epnp_recovers_the_real_pose_behind_a_virtual_one() {
        let k = Intrinsics { width: 640, height: 480, fx: 600.0, fy: 600.0, cx: 319.5, cy: 239.5 };
        let real = Isometry3::from_parts(
            Translation3::new(0.1, -0.06, 0.5),
            UnitQuaternion::from_euler_angles(0.3, 1.0, -0.4),
        );
        let centre = Point2::new(k.fx * 0.1 / 0.5 + k.cx, k.fy * -0.06 / 0.5 + k.cy);
        let crop = Crop { centre, scale: 2.0, size: 256 };
        let error = |got: &RealPose| {
            let angle = (got.pose.rotation.inverse() * real.rotation).angle().to_degrees();
            (angle, (got.pose.translation.vector - real.translation.vector).norm())
        };
        let look = LookAt::through(&k, centre, &crop);
        let in_look = Isometry3::from_parts(Translation3::identity(), look.look.inverse()) * real;
        let view = *look.look.inverse().to_rotation_matrix().matrix();
        let exact = real_pose(&points(), &in_look, &view, 3.0 / 600.0, 0).expect("a pose");
        let (angle, shift) = error(&exact);
        assert!(angle < 0.01 && shift < 1e-5, "exact: {angle} deg, {shift} m");
        assert!(exact.inlier_fraction > 0.99);
        let (rv, d) = crop.real_to_virtual(&k, &real);
        let virtual_pose = Isometry3::from_parts(Translation3::new(0.0, 0.0, d), rv);
        let paper = real_pose(&points(), &virtual_pose, &crop.shear(&k), 3.0 / 600.0, 0).expect("a pose");
        let (angle, shift) = error(&paper);
        let bound = (0.6 * (0.2f64.powi(2) + 0.12f64.powi(2)).sqrt()).to_degrees();
        assert!(angle < bound && shift < 0.01, "paper: {angle} deg (bound {bound}), {shift} m");
    }
}
