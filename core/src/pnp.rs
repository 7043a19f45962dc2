//! Camera pose from 2D-3D correspondences: EPnP (Lepetit, Moreno-Noguer, Fua 2009) refined by
//! Gauss-Newton on the reprojection error, inside RANSAC. The virtual-to-real step of the method
//! (METHOD.md, step 5) solves one per frame.
//!
//! Written here rather than taken from kornia-3d (which has one) because that crate brings a second
//! nalgebra, rand 0.10 and faer into the core's build (5.5 min on two cores).

use crate::geometry::umeyama;
use nalgebra::{DMatrix, Isometry3, Matrix3, Point2, Point3, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A 2D-3D correspondence: a point in the object frame and where it is seen, on the normalised image
/// plane (undistorted pixel through K^-1: x / z, y / z).
#[derive(Debug, Clone, Copy)]
pub struct Correspondence {
    pub object: Point3<f64>,
    pub image: Point2<f64>,
}

/// The object-to-camera pose from at least 4 (non-degenerate) correspondences; None when degenerate.
pub fn epnp(c: &[Correspondence]) -> Option<Isometry3<f64>> {
    if c.len() < 4 {
        return None;
    }
    let n = c.len();
    // Control points: the centroid and the principal axes, scaled by the spread along them.
    let centroid = c.iter().fold(Vector3::zeros(), |a, p| a + p.object.coords) / n as f64;
    let mut cov = Matrix3::zeros();
    for p in c {
        let d = p.object.coords - centroid;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let mut ctrl = [centroid; 4];
    for k in 0..3 {
        let s = (eig.eigenvalues[k] / n as f64).max(0.0).sqrt();
        if s < 1e-12 {
            // Points on a plane, a line or a point: degenerate for these four control points (a planar
            // object needs the three-control-point variant, not written yet).
            return None;
        }
        ctrl[k + 1] = centroid + eig.eigenvectors.column(k) * s;
    }
    // Barycentric coordinates of each point w.r.t. the control points.
    let basis = Matrix3::from_columns(&[ctrl[1] - ctrl[0], ctrl[2] - ctrl[0], ctrl[3] - ctrl[0]]);
    let inv = basis.try_inverse()?;
    let alphas: Vec<[f64; 4]> = c
        .iter()
        .map(|p| {
            let b = inv * (p.object.coords - ctrl[0]);
            [1.0 - b.x - b.y - b.z, b.x, b.y, b.z]
        })
        .collect();
    // M x = 0 with x the control points in the camera frame (12 unknowns).
    let mut m = DMatrix::<f64>::zeros(2 * n, 12);
    for (i, (p, a)) in c.iter().zip(&alphas).enumerate() {
        for j in 0..4 {
            m[(2 * i, 3 * j)] = a[j];
            m[(2 * i, 3 * j + 2)] = -a[j] * p.image.x;
            m[(2 * i + 1, 3 * j + 1)] = a[j];
            m[(2 * i + 1, 3 * j + 2)] = -a[j] * p.image.y;
        }
    }
    let mtm = m.transpose() * &m;
    let eig = mtm.symmetric_eigen();
    let mut order: Vec<usize> = (0..12).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let null: Vec<SMatrix<f64, 12, 1>> = order
        .iter()
        .take(4)
        .map(|&k| SMatrix::<f64, 12, 1>::from_iterator(eig.eigenvectors.column(k).iter().copied()))
        .collect();

    // N = 1, 2, 3: the betas from the distances between control points (which the camera frame keeps).
    let ctrl_dist2: Vec<f64> = pairs().map(|(a, b)| (ctrl[a] - ctrl[b]).norm_squared()).collect();
    let mut best: Option<(f64, Isometry3<f64>)> = None;
    for dims in 1..=3 {
        let Some(betas) = solve_betas(&null[..dims], &ctrl_dist2) else { continue };
        let betas = refine_betas(&null[..dims], &ctrl_dist2, betas);
        let Some(pose) = pose_from_betas(&null[..dims], &betas, &alphas, c) else { continue };
        let err = reprojection_rms(&pose, c);
        if best.as_ref().is_none_or(|(e, _)| err < *e) {
            best = Some((err, pose));
        }
    }
    best.map(|(_, p)| refine_pose(p, c, 10))
}

/// The six pairs of the four control points.
fn pairs() -> impl Iterator<Item = (usize, usize)> {
    (0..4).flat_map(|a| (a + 1..4).map(move |b| (a, b)))
}

fn control_point(v: &SMatrix<f64, 12, 1>, j: usize) -> Vector3<f64> {
    Vector3::new(v[3 * j], v[3 * j + 1], v[3 * j + 2])
}

/// Linearised betas: dist(ctrl_a, ctrl_b)^2 = |sum_k beta_k (v_k,a - v_k,b)|^2, solved for the
/// products beta_k beta_l by least squares, then the betas read off the squares.
fn solve_betas(null: &[SMatrix<f64, 12, 1>], d2: &[f64]) -> Option<Vec<f64>> {
    let k = null.len();
    let prods: Vec<(usize, usize)> = (0..k).flat_map(|a| (a..k).map(move |b| (a, b))).collect();
    let mut l = DMatrix::<f64>::zeros(6, prods.len());
    let rho = DMatrix::<f64>::from_column_slice(6, 1, d2);
    for (r, (a, b)) in pairs().enumerate() {
        let dv: Vec<Vector3<f64>> = null.iter().map(|v| control_point(v, a) - control_point(v, b)).collect();
        for (col, &(i, j)) in prods.iter().enumerate() {
            l[(r, col)] = if i == j { dv[i].dot(&dv[i]) } else { 2.0 * dv[i].dot(&dv[j]) };
        }
    }
    let sol = l.svd(true, true).solve(&rho, 1e-12).ok()?;
    let mut betas = vec![0.0; k];
    let b00 = sol[0];
    if b00 <= 0.0 && k == 1 {
        return Some(vec![(-b00).sqrt()]);
    }
    betas[0] = b00.abs().sqrt();
    // The other betas from the cross terms beta_0 beta_j, signs relative to beta_0.
    for j in 1..k {
        let idx = prods.iter().position(|&p| p == (0, j))?;
        betas[j] = if betas[0].abs() > 1e-12 { sol[idx] / betas[0] } else { 0.0 };
    }
    Some(betas)
}

/// Gauss-Newton on the betas: makes the control-point distances match exactly.
fn refine_betas(null: &[SMatrix<f64, 12, 1>], d2: &[f64], mut betas: Vec<f64>) -> Vec<f64> {
    let k = null.len();
    for _ in 0..10 {
        let mut j = DMatrix::<f64>::zeros(6, k);
        let mut r = DMatrix::<f64>::zeros(6, 1);
        for (row, (a, b)) in pairs().enumerate() {
            let dv: Vec<Vector3<f64>> = null.iter().map(|v| control_point(v, a) - control_point(v, b)).collect();
            let diff: Vector3<f64> = dv.iter().zip(&betas).map(|(d, b)| d * *b).sum();
            r[(row, 0)] = diff.norm_squared() - d2[row];
            for col in 0..k {
                j[(row, col)] = 2.0 * diff.dot(&dv[col]);
            }
        }
        let Ok(step) = j.clone().svd(true, true).solve(&r, 1e-12) else { break };
        for (b, s) in betas.iter_mut().zip(step.iter()) {
            *b -= s;
        }
        if step.norm() < 1e-12 {
            break;
        }
    }
    betas
}

fn pose_from_betas(
    null: &[SMatrix<f64, 12, 1>],
    betas: &[f64],
    alphas: &[[f64; 4]],
    c: &[Correspondence],
) -> Option<Isometry3<f64>> {
    let x: SMatrix<f64, 12, 1> = null.iter().zip(betas).map(|(v, b)| v * *b).sum();
    let ctrl_cam: Vec<Vector3<f64>> = (0..4).map(|j| control_point(&x, j)).collect();
    let mut cam: Vec<Point3<f64>> =
        alphas.iter().map(|a| Point3::from((0..4).map(|j| ctrl_cam[j] * a[j]).sum::<Vector3<f64>>())).collect();
    // The null space fixes the sign only up to -1: the points must be in front of the camera.
    if cam.iter().filter(|p| p.z < 0.0).count() * 2 > cam.len() {
        cam.iter_mut().for_each(|p| *p = -*p);
    }
    let object: Vec<Point3<f64>> = c.iter().map(|p| p.object).collect();
    let sim = umeyama(&object, &cam, false)?;
    Some(sim.isometry)
}

fn reprojection_rms(pose: &Isometry3<f64>, c: &[Correspondence]) -> f64 {
    let s: f64 = c.iter().map(|p| reprojection_error2(pose, p)).sum();
    (s / c.len().max(1) as f64).sqrt()
}

/// Squared reprojection error on the normalised image plane (infinite behind the camera).
pub fn reprojection_error2(pose: &Isometry3<f64>, p: &Correspondence) -> f64 {
    let q = pose * p.object;
    if q.z <= 1e-12 {
        return f64::INFINITY;
    }
    (q.x / q.z - p.image.x).powi(2) + (q.y / q.z - p.image.y).powi(2)
}

/// The reprojection residual (u - u_obs, v - v_obs) and its derivatives with respect to a left
/// perturbation exp(xi) of the pose, xi = (omega, v). None behind the camera.
pub fn residual_and_jacobian(pose: &Isometry3<f64>, p: &Correspondence) -> Option<([f64; 2], [Vector6<f64>; 2])> {
    let q = pose * p.object;
    if q.z <= 1e-9 {
        return None;
    }
    let (iz, x, y) = (1.0 / q.z, q.x, q.y);
    let r = [x * iz - p.image.x, y * iz - p.image.y];
    // d(u, v) / d q, then d q / d xi = [-[q]x | I] for q' = exp(xi) q.
    let du = Vector3::new(iz, 0.0, -x * iz * iz);
    let dv = Vector3::new(0.0, iz, -y * iz * iz);
    let j = |d: Vector3<f64>| {
        Vector6::new(d.z * q.y - d.y * q.z, d.x * q.z - d.z * q.x, d.y * q.x - d.x * q.y, d.x, d.y, d.z)
    };
    Some((r, [j(du), j(dv)]))
}

/// Gauss-Newton on the 6-DoF pose (left perturbation) minimising the reprojection error.
pub fn refine_pose(mut pose: Isometry3<f64>, c: &[Correspondence], iterations: usize) -> Isometry3<f64> {
    for _ in 0..iterations {
        let mut h = SMatrix::<f64, 6, 6>::zeros();
        let mut g = Vector6::<f64>::zeros();
        let before = reprojection_rms(&pose, c);
        for p in c {
            let Some((r, jac)) = residual_and_jacobian(&pose, p) else { continue };
            for k in 0..2 {
                h += jac[k] * jac[k].transpose();
                g += jac[k] * r[k];
            }
        }
        let Some(step) = (h + SMatrix::<f64, 6, 6>::identity() * 1e-12).cholesky().map(|ch| ch.solve(&-g)) else {
            break;
        };
        let delta = Isometry3::from_parts(
            Translation3::from(Vector3::new(step[3], step[4], step[5])),
            UnitQuaternion::from_scaled_axis(Vector3::new(step[0], step[1], step[2])),
        );
        let candidate = delta * pose;
        if reprojection_rms(&candidate, c) > before {
            break;
        }
        pose = candidate;
        if step.norm() < 1e-12 {
            break;
        }
    }
    pose
}

/// A correspondence whose 3D point is known only along a ray, `origin + depth * dir` (object frame),
/// and at an uncertain depth: a surface point marched from another view.
#[derive(Debug, Clone, Copy)]
pub struct RayCorrespondence {
    pub origin: Point3<f64>,
    /// Unit direction.
    pub dir: Vector3<f64>,
    /// The measured depth along the ray.
    pub depth: f64,
    pub image: Point2<f64>,
}

impl RayCorrespondence {
    fn at(&self, depth: f64) -> Correspondence {
        Correspondence { object: self.origin + self.dir * depth, image: self.image }
    }
}

/// A ray correspondence's reprojection residual and its derivatives.
#[derive(Debug, Clone, Copy)]
pub struct RayResidual {
    pub residual: [f64; 2],
    /// With respect to a left perturbation of the pose (as [`residual_and_jacobian`]).
    pub pose: [Vector6<f64>; 2],
    /// With respect to the depth along the ray.
    pub depth: [f64; 2],
}

/// The reprojection residual of `p` at `depth` along its ray and its derivatives. None behind the
/// camera.
pub fn ray_residual_and_jacobians(pose: &Isometry3<f64>, p: &RayCorrespondence, depth: f64) -> Option<RayResidual> {
    let point = p.at(depth);
    let (residual, jac) = residual_and_jacobian(pose, &point)?;
    let q = pose * point.object;
    let iz = 1.0 / q.z;
    let dq = pose.rotation * p.dir;
    let du = iz * dq.x - q.x * iz * iz * dq.z;
    let dv = iz * dq.y - q.y * iz * iz * dq.z;
    Some(RayResidual { residual, pose: jac, depth: [du, dv] })
}

/// The pose and every point's depth fitted together (Levenberg-Marquardt), each depth held to its
/// measured value by a Gaussian prior: image residuals of scale `image_sigma` (normalised image
/// units), depths of scale `depth_sigma`.
///
/// Why not [`refine_pose`] on the measured points: where the points' depths are noisy, the least
/// squares fit of a turn (the image motion that grows with depth) to them is attenuated, the
/// errors-in-variables bias: a thin object seen near face-on, whose depths spread little more than
/// their noise, is measured to turn 15-20 % too little. Letting each depth move along its ray costs
/// only what the prior says it may, and the turn comes from the image motion across the rays.
pub fn refine_pose_uncertain_depth(
    mut pose: Isometry3<f64>,
    c: &[RayCorrespondence],
    image_sigma: f64,
    depth_sigma: f64,
    iterations: usize,
) -> Isometry3<f64> {
    let lambda = image_sigma / depth_sigma;
    let mut depths: Vec<f64> = c.iter().map(|p| p.depth).collect();
    let cost = |pose: &Isometry3<f64>, depths: &[f64]| -> f64 {
        c.iter().zip(depths).map(|(p, &s)| reprojection_error2(pose, &p.at(s)) + (lambda * (s - p.depth)).powi(2)).sum()
    };
    let mut current = cost(&pose, &depths);
    let mut mu = 1e-4;
    for _ in 0..iterations {
        // Normal equations with each depth eliminated (Schur complement): a depth enters only its
        // own point's residuals and prior.
        let mut h = SMatrix::<f64, 6, 6>::zeros();
        let mut g = Vector6::<f64>::zeros();
        let mut per_point = Vec::with_capacity(c.len());
        for (p, &s) in c.iter().zip(&depths) {
            let Some(RayResidual { residual: r, pose: jac, depth: js }) = ray_residual_and_jacobians(&pose, p, s)
            else {
                per_point.push(None);
                continue;
            };
            let h_pp = jac[0] * jac[0].transpose() + jac[1] * jac[1].transpose();
            let h_ps = jac[0] * js[0] + jac[1] * js[1];
            let h_ss = js[0] * js[0] + js[1] * js[1] + lambda * lambda;
            let g_p = jac[0] * r[0] + jac[1] * r[1];
            let g_s = js[0] * r[0] + js[1] * r[1] + lambda * lambda * (s - p.depth);
            per_point.push(Some((h_pp, h_ps, h_ss, g_p, g_s)));
        }
        let mut improved = false;
        for _ in 0..8 {
            h.fill(0.0);
            g.fill(0.0);
            for (h_pp, h_ps, h_ss, g_p, g_s) in per_point.iter().flatten() {
                let h_ss = h_ss * (1.0 + mu);
                h += h_pp - h_ps * h_ps.transpose() / h_ss;
                g += g_p - h_ps * (g_s / h_ss);
            }
            let damped = h + SMatrix::<f64, 6, 6>::from_diagonal(&h.diagonal()) * mu;
            let Some(step) = damped.cholesky().map(|ch| ch.solve(&-g)) else { break };
            let delta = Isometry3::from_parts(
                Translation3::from(Vector3::new(step[3], step[4], step[5])),
                UnitQuaternion::from_scaled_axis(Vector3::new(step[0], step[1], step[2])),
            );
            let candidate = delta * pose;
            let moved: Vec<f64> = per_point
                .iter()
                .zip(&depths)
                .map(|(blocks, &s)| match blocks {
                    Some((_, h_ps, h_ss, _, g_s)) => s - (g_s + h_ps.dot(&step)) / (h_ss * (1.0 + mu)),
                    None => s,
                })
                .collect();
            let after = cost(&candidate, &moved);
            if after < current {
                (pose, depths, current) = (candidate, moved, after);
                mu = (mu * 0.3).max(1e-9);
                improved = step.norm() > 1e-12;
                break;
            }
            mu *= 10.0;
        }
        if !improved {
            break;
        }
    }
    pose
}

#[derive(Debug, Clone, Copy)]
pub struct PnpRansacConfig {
    /// Inlier threshold on the reprojection error, in normalised image units (pixels / focal).
    pub threshold: f64,
    pub iterations: usize,
    pub seed: u64,
}

/// The pose with the most inliers over random 6-point EPnP solutions, refitted on its inliers;
/// returns it with the inlier indices. None with fewer than 6 correspondences or no model.
pub fn solve_pnp_ransac(c: &[Correspondence], config: &PnpRansacConfig) -> Option<(Isometry3<f64>, Vec<usize>)> {
    const SAMPLE: usize = 6;
    if c.len() < SAMPLE {
        return None;
    }
    let t2 = config.threshold * config.threshold;
    let inliers_of = |pose: &Isometry3<f64>| -> Vec<usize> {
        (0..c.len()).filter(|&i| reprojection_error2(pose, &c[i]) <= t2).collect()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut best: Option<(Isometry3<f64>, Vec<usize>)> = None;
    for _ in 0..config.iterations {
        let sample: Vec<Correspondence> =
            rand::seq::index::sample(&mut rng, c.len(), SAMPLE).iter().map(|i| c[i]).collect();
        let Some(pose) = epnp(&sample) else { continue };
        let inliers = inliers_of(&pose);
        if best.as_ref().is_none_or(|(_, b)| inliers.len() > b.len()) {
            best = Some((pose, inliers));
        }
    }
    let (pose, inliers) = best?;
    if inliers.len() < SAMPLE {
        return None;
    }
    let subset: Vec<Correspondence> = inliers.iter().map(|&i| c[i]).collect();
    let refined = epnp(&subset).map(|p| refine_pose(p, &subset, 20)).unwrap_or(pose);
    let refined_inliers = inliers_of(&refined);
    if refined_inliers.len() >= inliers.len() { Some((refined, refined_inliers)) } else { Some((pose, inliers)) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn scene(seed: u64, n: usize, noise: f64) -> (Isometry3<f64>, Vec<Correspondence>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pose = Isometry3::from_parts(
            Translation3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), rng.random_range(0.4..0.7)),
            UnitQuaternion::from_euler_angles(
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-3.0..3.0),
            ),
        );
        let c = (0..n)
            .map(|_| {
                let object = Point3::new(
                    rng.random_range(-0.06..0.06),
                    rng.random_range(-0.04..0.04),
                    rng.random_range(-0.1..0.1),
                );
                let q = pose * object;
                let image = Point2::new(
                    q.x / q.z + rng.random_range(-noise..=noise),
                    q.y / q.z + rng.random_range(-noise..=noise),
                );
                Correspondence { object, image }
            })
            .collect();
        (pose, c)
    }

    fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        let d = a.inverse() * b;
        (d.rotation.angle().to_degrees(), (a.translation.vector - b.translation.vector).norm())
    }

    #[test]
    fn reprojection_jacobian_matches_finite_differences() {
        let (pose, c) = scene(7, 5, 0.01);
        let eps = 1e-6;
        for p in &c {
            let (_, jac) = residual_and_jacobian(&pose, p).expect("in front");
            for k in 0..6 {
                let mut xi = Vector6::zeros();
                xi[k] = eps;
                let perturb = |xi: Vector6<f64>| {
                    Isometry3::from_parts(
                        Translation3::from(Vector3::new(xi[3], xi[4], xi[5])),
                        UnitQuaternion::from_scaled_axis(Vector3::new(xi[0], xi[1], xi[2])),
                    ) * pose
                };
                let (rp, _) = residual_and_jacobian(&perturb(xi), p).expect("in front");
                let (rm, _) = residual_and_jacobian(&perturb(-xi), p).expect("in front");
                for r in 0..2 {
                    let fd = (rp[r] - rm[r]) / (2.0 * eps);
                    assert!(
                        (fd - jac[r][k]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "d r{r} / d xi{k}: {fd} vs {}",
                        jac[r][k]
                    );
                }
            }
        }
    }

    #[test]
    fn exact_correspondences_give_the_exact_pose() {
        for seed in 0..20 {
            let (truth, c) = scene(seed, 12, 0.0);
            let pose = epnp(&c).expect("pose");
            let (deg, dt) = pose_error(&truth, &pose);
            assert!(deg < 1e-6 && dt < 1e-8, "seed {seed}: {deg} deg, {dt} m");
        }
    }

    #[test]
    fn noisy_correspondences_give_a_close_pose() {
        // 1 px of noise at a 600 px focal length.
        let (truth, c) = scene(3, 60, 1.0 / 600.0);
        let pose = epnp(&c).expect("pose");
        let (deg, dt) = pose_error(&truth, &pose);
        assert!(deg < 0.5 && dt < 0.003, "{deg} deg, {dt} m");
    }

    #[test]
    fn ransac_ignores_a_third_of_outliers() {
        let (truth, mut c) = scene(5, 90, 0.5 / 600.0);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for p in c.iter_mut().step_by(3) {
            p.image = Point2::new(rng.random_range(-0.4..0.4), rng.random_range(-0.3..0.3));
        }
        let config = PnpRansacConfig { threshold: 3.0 / 600.0, iterations: 100, seed: 1 };
        let (pose, inliers) = solve_pnp_ransac(&c, &config).expect("pose");
        let (deg, dt) = pose_error(&truth, &pose);
        assert!(deg < 0.3 && dt < 0.002, "{deg} deg, {dt} m");
        let outliers_kept = inliers.iter().filter(|&&i| i % 3 == 0).count();
        assert!(
            inliers.len() - outliers_kept >= 58 && outliers_kept <= 2,
            "{} inliers, {outliers_kept} outliers",
            inliers.len()
        );
    }

    #[test]
    fn too_few_or_degenerate_points_give_nothing() {
        let (_, c) = scene(1, 3, 0.0);
        assert!(epnp(&c).is_none());
        let line: Vec<Correspondence> = (0..8)
            .map(|i| Correspondence { object: Point3::new(i as f64 * 0.01, 0.0, 0.0), image: Point2::new(0.0, 0.0) })
            .collect();
        assert!(epnp(&line).is_none());
    }

    /// A thin box (1.0 x 0.8 x 0.3) 3 units in front of the first camera, turned `turn` radians
    /// about a near-vertical axis through its centre in the second: its surface points the first
    /// camera sees, as rays from there (the box's frame is the first camera's) with their depths
    /// measured with Gaussian noise, and where the second camera sees them (0.5 px noise at f = 614).
    /// Returns them, the true second pose and the turn's axis.
    fn noisy_depth_scene(
        seed: u64,
        turn: f64,
        depth_noise: f64,
    ) -> (Vec<RayCorrespondence>, Isometry3<f64>, Vector3<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut gauss = move || -> f64 {
            let (u, v): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let tilt = UnitQuaternion::from_euler_angles(0.4 * gauss(), 0.4 * gauss(), 0.4 * gauss());
        let centre = Vector3::new(0.0, 0.0, 3.0);
        let axis = Vector3::new(0.2 * gauss(), 1.0, 0.2 * gauss()).normalize();
        let rotation = UnitQuaternion::from_scaled_axis(axis * turn);
        let truth = Isometry3::from_parts(Translation3::from(centre - rotation * centre), rotation);
        let dims = [1.0, 0.8, 0.3];
        let mut c = Vec::new();
        for k in 0..3000 {
            if c.len() == 150 {
                break;
            }
            let face = k % 3;
            let sign = if gauss() < 0.0 { -1.0 } else { 1.0 };
            let mut local = Vector3::from_fn(|i, _| ((0.5 * gauss()).tanh()) * dims[i] / 2.0);
            local[face] = sign * dims[face] / 2.0;
            let normal = tilt * Vector3::from_fn(|i, _| if i == face { sign } else { 0.0 });
            let x = tilt * local + centre;
            if normal.dot(&x) >= 0.0 {
                continue; // on a face the first camera does not see
            }
            let seen = truth * Point3::from(x);
            let pixel = 0.5 / 614.0;
            c.push(RayCorrespondence {
                origin: Point3::origin(),
                dir: x.normalize(),
                depth: x.norm() + depth_noise * gauss(),
                image: Point2::new(seen.x / seen.z + pixel * gauss(), seen.y / seen.z + pixel * gauss()),
            });
        }
        (c, truth, axis)
    }

    #[test]
    fn ray_jacobians_match_finite_differences() {
        let (c, truth, _) = noisy_depth_scene(2, 0.2, 0.05);
        let eps = 1e-6;
        let perturb = |xi: Vector6<f64>| {
            Isometry3::from_parts(
                Translation3::from(Vector3::new(xi[3], xi[4], xi[5])),
                UnitQuaternion::from_scaled_axis(Vector3::new(xi[0], xi[1], xi[2])),
            ) * truth
        };
        for p in c.iter().take(10) {
            let s = p.depth + 0.01;
            let RayResidual { pose: jac, depth: js, .. } = ray_residual_and_jacobians(&truth, p, s).expect("in front");
            let close = |fd: f64, analytic: f64| (fd - analytic).abs() < 1e-6 * (1.0 + fd.abs());
            for k in 0..6 {
                let mut xi = Vector6::zeros();
                xi[k] = eps;
                let rp = ray_residual_and_jacobians(&perturb(xi), p, s).expect("in front").residual;
                let rm = ray_residual_and_jacobians(&perturb(-xi), p, s).expect("in front").residual;
                for r in 0..2 {
                    let fd = (rp[r] - rm[r]) / (2.0 * eps);
                    assert!(close(fd, jac[r][k]), "d r{r} / d xi{k}: {fd} vs {}", jac[r][k]);
                }
            }
            let rp = ray_residual_and_jacobians(&truth, p, s + eps).expect("in front").residual;
            let rm = ray_residual_and_jacobians(&truth, p, s - eps).expect("in front").residual;
            for r in 0..2 {
                let fd = (rp[r] - rm[r]) / (2.0 * eps);
                assert!(close(fd, js[r]), "d r{r} / d depth: {fd} vs {}", js[r]);
            }
        }
    }

    /// The errors-in-variables bias and its cure: on a thin box whose marched depths are noisy
    /// (0.05 of its 1.0 length), the fit on the measured points turns too little; the fit with
    /// uncertain depths does not, whether told the depths' noise or twice it (the safe side: told
    /// too little, it keeps part of the bias), and is no less steady.
    #[test]
    fn uncertain_depths_take_out_the_attenuated_turn() {
        let turn = 8f64.to_radians();
        let (mut fixed, mut told, mut twice) = (Vec::new(), Vec::new(), Vec::new());
        for seed in 0..24 {
            let (c, _, axis) = noisy_depth_scene(seed, turn, 0.05);
            let points: Vec<Correspondence> = c.iter().map(|p| p.at(p.depth)).collect();
            let start = epnp(&points).expect("pose");
            let ratio = |pose: &Isometry3<f64>| pose.rotation.scaled_axis().dot(&axis) / turn;
            fixed.push(ratio(&refine_pose(start, &points, 20)));
            let pixel = 0.5 / 614.0;
            told.push(ratio(&refine_pose_uncertain_depth(start, &c, pixel, 0.05, 50)));
            twice.push(ratio(&refine_pose_uncertain_depth(start, &c, pixel, 0.1, 50)));
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let spread = |v: &[f64]| (v.iter().map(|x| (x - mean(v)).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        assert!(mean(&fixed) < 0.85, "fixed depths: {:.3} of the turn", mean(&fixed));
        for (what, v) in [("told the noise", &told), ("told twice the noise", &twice)] {
            assert!((mean(v) - 1.0).abs() < 0.03, "{what}: {:.3} of the turn", mean(v));
            assert!(spread(v) <= spread(&fixed) * 1.2, "{what}: spread {:.3} against {:.3}", spread(v), spread(&fixed));
        }
    }
}
