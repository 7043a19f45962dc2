//! A new frame's starting pose from its matches to frames already trained: each match's ray from the
//! trained frame is marched to the current surface, and RANSAC EPnP places the new frame so that it
//! sees those surface points where its ends of the matches are. Constant velocity (the fallback) only
//! extrapolates; this measures, so a frame whose motion changes (a hand turning the other way, a
//! jerk) starts near its true pose and the shape is not bent to absorb the miss.

use crate::field::fields::Fields;
use crate::pnp::{
    Correspondence, PnpRansacConfig, RayCorrespondence, refine_pose, refine_pose_uncertain_depth, solve_pnp_ransac,
};
use crate::train::trainer::PairRays;
use crate::virtual_camera::into_ray_camera;
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Vector3};

/// Fewer inliers than this and the fallback is kept: too few to tell a pose from a coincidence.
const MIN_INLIERS: usize = 20;
/// Nor when fewer than this fraction of the surface points agree on one pose.
const MIN_INLIER_FRACTION: f64 = 0.5;
/// Steps of the march across the unit sphere's diameter (the SDF grid is at most 128 cells wide).
const MARCH_STEPS: usize = 256;

/// What registration found.
#[derive(Debug, Clone, Copy)]
pub struct Registered {
    /// Object (normalised) -> the new frame's ray camera.
    pub pose: Isometry3<f64>,
    pub inliers: usize,
    pub points: usize,
}

/// How [`register_frame`] fits a pose.
#[derive(Debug, Clone, Copy)]
pub struct Fit {
    /// EPnP's inlier threshold on the normalised image plane.
    pub threshold: f64,
    pub seed: u64,
    /// None: the pose refined on the marched surface points as they are. Some: with each point's
    /// depth along its ray uncertain (`pnp::refine_pose_uncertain_depth`), which a pose measured
    /// on a thin object needs (the turn is attenuated otherwise).
    pub uncertain_depth: Option<UncertainDepth>,
}

/// The noise scales of a fit with uncertain depths.
#[derive(Debug, Clone, Copy)]
pub struct UncertainDepth {
    /// The matches' noise on the normalised image plane.
    pub image_sigma: f64,
    /// The depths' noise, as a fraction of the inlier points' RMS distance from their centroid
    /// (the object's size as the matches see it: the normalised units do not fix it).
    pub depth_fraction: f64,
}

impl Fit {
    pub fn plain(threshold: f64, seed: u64) -> Self {
        Self { threshold, seed, uncertain_depth: None }
    }
}

/// Frame `frame`'s pose in its ray camera (ray-direction map `view`) from the matches in `pairs`
/// with frames for which `trained` gives (pose in its ray camera, its ray-direction map). None
/// when too few matches reach the surface or agree, or when they put the object behind the camera.
pub fn register_frame(
    fields: &Fields,
    pairs: &[PairRays],
    frame: usize,
    view: &Matrix3<f64>,
    trained: &dyn Fn(usize) -> Option<(Isometry3<f64>, Matrix3<f64>)>,
    fit: &Fit,
) -> Option<Registered> {
    let mut c = Vec::new();
    // The rays themselves only for the fit with uncertain depths.
    let mut rays = Vec::new();
    for pair in pairs {
        let (other, new_is_a) = match (pair.a == frame, pair.b == frame) {
            (true, false) => (pair.b, true),
            (false, true) => (pair.a, false),
            _ => continue,
        };
        let Some((pose, other_view)) = trained(other) else { continue };
        let inverse = pose.inverse();
        for m in &pair.points {
            let (dir_other, norm_new) = if new_is_a { (m.dir_b, m.norm_a) } else { (m.dir_a, m.norm_b) };
            let d_cam = other_view * dir_other.cast::<f64>();
            let origin = inverse.translation.vector;
            let dir = (inverse.rotation * d_cam).normalize();
            if let Some((x, depth)) = first_surface(fields, &origin, &dir) {
                let image = Point2::new(norm_new[0], norm_new[1]);
                c.push(Correspondence { object: x, image });
                if fit.uncertain_depth.is_some() {
                    rays.push(RayCorrespondence { origin: Point3::from(origin), dir, depth, image });
                }
            }
        }
    }
    if c.len() < MIN_INLIERS {
        return None;
    }
    let config = PnpRansacConfig { threshold: fit.threshold, iterations: 200, seed: fit.seed };
    let (pose, inliers) = solve_pnp_ransac(&c, &config)?;
    if inliers.len() < MIN_INLIERS || (inliers.len() as f64) < MIN_INLIER_FRACTION * c.len() as f64 {
        return None;
    }
    let used: Vec<Correspondence> = inliers.iter().map(|&i| c[i]).collect();
    let pose = refine_pose(pose, &used, 10);
    let pose = match fit.uncertain_depth {
        None => pose,
        Some(u) => {
            // The object's size as these matches see it (the normalised units do not fix it).
            let n = used.len() as f64;
            let centroid = used.iter().map(|p| p.object.coords).sum::<Vector3<f64>>() / n;
            let rms = (used.iter().map(|p| (p.object.coords - centroid).norm_squared()).sum::<f64>() / n).sqrt();
            let rays: Vec<RayCorrespondence> = inliers.iter().map(|&i| rays[i]).collect();
            refine_pose_uncertain_depth(pose, &rays, u.image_sigma, u.depth_fraction * rms, 30)
        }
    };
    let pose = into_ray_camera(&pose, view);
    // Behind the camera is no pose to start from (and the anchor takes the log of the depth).
    (pose.translation.z > 0.0).then_some(Registered { pose, inliers: inliers.len(), points: c.len() })
}

/// Where the ray origin + s dir (s > 0, unit dir) first crosses the zero level of the SDF inside the
/// unit sphere, and s there, by a fixed-step march and a linear interpolation of the crossing.
fn first_surface(fields: &Fields, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<(Point3<f64>, f64)> {
    // |o + s d| = 1: s = -b +- sqrt(b^2 - c).
    let b = origin.dot(dir);
    let disc = b * b - (origin.norm_squared() - 1.0);
    if disc <= 0.0 {
        return None;
    }
    let (near, far) = ((-b - disc.sqrt()).max(0.0), -b + disc.sqrt());
    if far <= near {
        return None;
    }
    let step = 2.0 / MARCH_STEPS as f64;
    let at = |s: f64| {
        let x = origin + dir * s;
        f64::from(fields.sdf_at(&x.cast::<f32>()))
    };
    let (mut s0, mut v0) = (near, at(near));
    if v0 <= 0.0 {
        return None; // starts inside: a camera in the object, no first crossing to trust
    }
    while s0 < far {
        let s1 = (s0 + step).min(far);
        let v1 = at(s1);
        if v1 <= 0.0 {
            let s = s0 + (s1 - s0) * v0 / (v0 - v1);
            return Some((Point3::from(origin + dir * s), s));
        }
        (s0, v0) = (s1, v1);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::fields::FieldConfig;
    use crate::train::trainer::MatchEnds;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};

    fn project(pose: &Isometry3<f64>, x: &Point3<f64>) -> Option<Vector3<f64>> {
        let y = pose * x;
        (y.z > 0.0).then_some(y.coords)
    }

    /// Matches between a trained frame and a new one on the initial sphere of the fields: the new
    /// frame's pose comes back, in the raw camera and behind a non-trivial ray-direction map.
    #[test]
    fn a_new_frame_is_placed_from_its_matches() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let fields = Fields::new(&FieldConfig { sdf_res: 64, ..Default::default() }, &mut rng);
        let trained =
            Isometry3::from_parts(Translation3::new(0.0, 0.0, 3.0), UnitQuaternion::from_euler_angles(0.1, 0.2, 0.0));
        let truth = Isometry3::from_parts(
            Translation3::new(0.05, -0.02, 3.2),
            UnitQuaternion::from_euler_angles(0.15, 0.45, -0.1),
        );
        let view = Matrix3::new(1.1, 0.0, -0.05, 0.0, 1.1, 0.02, 0.0, 0.0, 1.0);
        let mut points = Vec::new();
        while points.len() < 150 {
            let v = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let x = Point3::from(v.normalize() * f64::from(FieldConfig::default().init_radius));
            // Only points both frames see in front of the sphere's centre (no self-occlusion).
            let (a, b) = (trained * x, truth * x);
            if a.z < trained.translation.z && b.z < truth.translation.z {
                let (Some(pa), Some(pb)) = (project(&trained, &x), project(&truth, &x)) else { continue };
                points.push(MatchEnds {
                    dir_a: pa.normalize().cast::<f32>(),
                    dir_b: pb.normalize().cast::<f32>(),
                    norm_a: [pa.x / pa.z, pa.y / pa.z],
                    norm_b: [pb.x / pb.z, pb.y / pb.z],
                });
            }
        }
        let pairs = vec![PairRays { a: 0, b: 1, points, loop_closure: false }];
        // The trained frame sits behind an exact virtual camera (a rotation Q of the raw one): its
        // pose there is Q T, its rays Q d.
        let q = UnitQuaternion::from_euler_angles(0.05, -0.08, 0.0);
        let trained_view = *q.to_rotation_matrix().matrix();
        let trained_in_ray =
            Isometry3::from_parts(Translation3::from(q * trained.translation.vector), q * trained.rotation);
        let known = |f: usize| (f == 0).then_some((trained_in_ray, trained_view));
        let got =
            register_frame(&fields, &pairs, 1, &Matrix3::identity(), &known, &Fit::plain(1e-3, 1)).expect("registered");
        let angle = (got.pose.rotation.inverse() * truth.rotation).angle().to_degrees();
        let shift = (got.pose.translation.vector - truth.translation.vector).norm();
        assert!(angle < 0.5 && shift < 0.02, "{angle} deg, {shift}");
        assert!(got.inliers as f64 > 0.9 * got.points as f64);
        // Behind a ray-direction map the pose moves with it.
        let behind = register_frame(&fields, &pairs, 1, &view, &known, &Fit::plain(1e-3, 1)).expect("registered");
        let expected = into_ray_camera(&truth, &view);
        assert!((behind.pose.translation.vector - expected.translation.vector).norm() < 0.03);
        assert!((behind.pose.rotation.inverse() * expected.rotation).angle().to_degrees() < 0.5);
        // A frame with no matches, or matches to untrained frames only, is not registered.
        assert!(register_frame(&fields, &pairs, 2, &view, &known, &Fit::plain(1e-3, 1)).is_none());
        assert!(register_frame(&fields, &pairs, 1, &view, &|_| None, &Fit::plain(1e-3, 1)).is_none());
    }
}
