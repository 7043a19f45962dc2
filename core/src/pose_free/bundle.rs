//! Bundle adjustment of the refined poses on the matches alone, after the global refinement.
//!
//! The refinement's match loss measures each match on the trained surface, so a surface that is a
//! little too deep or too flat trades against the turn (the seed-4 cracker box's steps came out
//! 5-10 % too large or too small with 300+ matches per pair). Here the surface is left out: every
//! point of a frame that is matched into two or more other frames (a KLT track, or a SIFT keypoint
//! matched into several frames: its pixel is the same in each of its pairs) is one 3D point with its
//! own depth along its ray, and the poses and those depths are fitted together to the matches'
//! reprojection errors, as in structure from motion. Three or more views of one point fix its depth
//! and the turn together, which two views (and a surface fitted to two-view evidence) cannot.
//!
//! Levenberg-Marquardt with the depths eliminated by the Schur complement, a Huber loss on each
//! match (pixels), a prior on the rotation's acceleration (a hand turns an object smoothly: each
//! frame's turn is near the previous one's, so a frame with few matches follows its neighbours
//! rather than the noise, without holding the turn to where the refinement left it), a weak prior
//! on the translations (the object's centre stays where the masks put it; it also fixes the scale),
//! and one frame held (the frame of the reconstruction). An optional prior instead keeps each
//! consecutive pair's relative rotation near the refinement's. Jacobians are analytic and checked
//! against finite differences in the tests below.
//!
//! A refinement that went wrong leaves stretches of frames turned the wrong way, which the solve
//! settles into as local minima; it is started again from each window of frames put on a steady
//! turn between the window's ends (solving for the frames around it alone), and a restart is kept
//! where it ends lower.

use crate::train::trainer::PairRays;
use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Translation3, UnitQuaternion, Vector2, Vector3};
use std::collections::HashMap;

/// Settings of [`bundle_adjust`].
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct BundleConfig {
    /// Huber scale of a match's reprojection error, pixels.
    pub huber_px: f64,
    /// Width of the prior on each consecutive pair's relative rotation (as the refinement left it),
    /// degrees; 0 turns it off.
    pub chain_sigma_deg: f64,
    /// Width of the prior on the rotation's acceleration (the change of the turn from one frame to
    /// the next, as a rotation vector), degrees per frame squared; 0 turns it off.
    pub accel_sigma_deg: f64,
    /// Where the acceleration prior turns from quadratic to linear, in its widths: a real jerk of the
    /// hand costs little more than a small one.
    pub accel_huber: f64,
    /// Width of the prior on each frame's translation, as a fraction of the median camera distance.
    pub translation_sigma: f64,
    /// Width of the prior on each frame's distance (the translation along its ray to the object),
    /// as a fraction of the median camera distance: the masks fix where the object is across the
    /// image far better than how far away it is. 0: `translation_sigma`.
    pub distance_sigma: f64,
    /// A point is kept when it is matched into at least this many other frames.
    pub min_observations: usize,
    pub iterations: usize,
    /// Lengths (frames) of the windows the solve is started again from, each put on a steady turn
    /// between its ends (0: none of that length); windows of each length overlap by half.
    pub restart_windows: [usize; 2],
    /// Iterations of each restart.
    pub restart_iterations: usize,
}

impl Default for BundleConfig {
    fn default() -> Self {
        Self {
            huber_px: 1.0,
            chain_sigma_deg: 0.0,
            accel_sigma_deg: 0.25,
            accel_huber: 2.0,
            translation_sigma: 0.0163,
            distance_sigma: 0.0,
            min_observations: 2,
            iterations: 30,
            restart_windows: [8, 16],
            restart_iterations: 15,
        }
    }
}

/// What a bundle adjustment did.
#[derive(Debug, Clone, Copy, Default)]
pub struct BundleReport {
    pub points: usize,
    pub observations: usize,
    /// Median reprojection error over all observations, pixels, before and after.
    pub median_px_before: f64,
    pub median_px_after: f64,
    pub iterations: usize,
    /// How far the frames' rotations moved, degrees.
    pub moved_median_deg: f64,
    pub moved_max_deg: f64,
    /// Restarts from a steady turn over a window tried, and those that ended lower and were kept.
    pub restarts_tried: usize,
    pub restarts_kept: usize,
}

/// One match of a point into another frame.
struct Observation {
    point: usize,
    host: usize,
    target: usize,
    /// The host pixel's ray (normalised image plane, z = 1) and the target's normalised pixel.
    ray: Vector3<f64>,
    seen: Vector2<f64>,
}

/// The reprojection residual of one observation (pixels) and its Jacobians: with respect to the
/// host's and the target's pose (left corrections: rotation omega, then translation v) and to the
/// point's depth along the host's ray.
struct Linearised {
    r: Vector2<f64>,
    host: nalgebra::SMatrix<f64, 2, 6>,
    target: nalgebra::SMatrix<f64, 2, 6>,
    depth: Vector2<f64>,
}

/// The target-camera point of `ray` at `depth` in the host camera, through the object frame.
fn transfer(host: &Isometry3<f64>, target: &Isometry3<f64>, ray: &Vector3<f64>, depth: f64) -> Vector3<f64> {
    let object = host.inverse_transform_point(&(ray * depth).into());
    target.transform_point(&object).coords
}

fn residual(host: &Isometry3<f64>, target: &Isometry3<f64>, o: &Observation, depth: f64, focal: f64) -> Vector2<f64> {
    let x = transfer(host, target, &o.ray, depth);
    focal * (Vector2::new(x.x / x.z, x.y / x.z) - o.seen)
}

fn linearise(host: &Isometry3<f64>, target: &Isometry3<f64>, o: &Observation, depth: f64, focal: f64) -> Linearised {
    let (ra, rb) = (host.rotation.to_rotation_matrix().into_inner(), target.rotation.to_rotation_matrix().into_inner());
    let q = o.ray * depth - host.translation.vector;
    let y = ra.transpose() * q;
    let x = rb * y + target.translation.vector;
    let r = focal * (Vector2::new(x.x / x.z, x.y / x.z) - o.seen);
    let z = x.z;
    #[rustfmt::skip]
    let p = nalgebra::SMatrix::<f64, 2, 3>::new(
        focal / z, 0.0, -focal * x.x / (z * z),
        0.0, focal / z, -focal * x.y / (z * z),
    );
    let rab = rb * ra.transpose();
    let mut jh = nalgebra::SMatrix::<f64, 2, 6>::zeros();
    jh.fixed_view_mut::<2, 3>(0, 0).copy_from(&(p * rab * q.cross_matrix()));
    jh.fixed_view_mut::<2, 3>(0, 3).copy_from(&(-p * rab));
    let mut jt = nalgebra::SMatrix::<f64, 2, 6>::zeros();
    jt.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-p * (rb * y).cross_matrix()));
    jt.fixed_view_mut::<2, 3>(0, 3).copy_from(&p);
    Linearised { r, host: jh, target: jt, depth: p * (rab * o.ray) }
}

/// A pose moved by the left correction (omega, v): R <- exp(omega) R, t <- t + v.
fn corrected(pose: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + Vector3::new(d[3], d[4], d[5])),
        rot * pose.rotation,
    )
}

/// The chain prior's residual between consecutive frames: how far their relative rotation has turned
/// from the reference one (axis-angle, radians).
fn chain_residual(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, reference: &UnitQuaternion<f64>) -> Vector3<f64> {
    (b * a.inverse() * reference.inverse()).scaled_axis()
}

/// The turn from rotation `a` to rotation `b` (the next frame's), as a rotation vector in the camera.
fn step(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> Vector3<f64> {
    (b * a.inverse()).scaled_axis()
}

/// The acceleration prior's residual over three consecutive frames: how the turn changed.
fn accel_residual(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, c: &UnitQuaternion<f64>) -> Vector3<f64> {
    step(b, c) - step(a, b)
}

/// The inverse of SO(3)'s left Jacobian at `phi`: exp(e) exp(phi) = exp(phi + J^-1(phi) e) to first
/// order in e. The turns are several degrees, too large to take it as the identity.
fn inverse_left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let k = phi.cross_matrix();
    let c = if theta < 1e-4 {
        1.0 / 12.0 + theta * theta / 720.0
    } else {
        1.0 / (theta * theta) - (1.0 + theta.cos()) / (2.0 * theta * theta.sin())
    };
    Matrix3::identity() - 0.5 * k + c * k * k
}

/// The acceleration residual's Jacobians with respect to the three frames' left rotation
/// corrections.
fn accel_jacobians(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, c: &UnitQuaternion<f64>) -> [Matrix3<f64>; 3] {
    // step(a, b) = log(R_b R_a^T) moves by J^-1(step) (omega_b - rel_ab omega_a).
    let (s1, s2) = (step(a, b), step(b, c));
    let (j1, j2) = (inverse_left_jacobian(&s1), inverse_left_jacobian(&s2));
    let (rel1, rel2) =
        ((b * a.inverse()).to_rotation_matrix().into_inner(), (c * b.inverse()).to_rotation_matrix().into_inner());
    [j1 * rel1, -j2 * rel2 - j1, j2]
}

/// Adds a rotation prior's weighted residual `e` (Jacobians `terms`, per frame) to the normal
/// equations' pose blocks; frames not solved for are skipped.
fn add_rotation_prior(
    hpp: &mut DMatrix<f64>,
    gp: &mut DVector<f64>,
    block: &[usize],
    terms: &[(usize, Matrix3<f64>)],
    e: &Vector3<f64>,
    w: f64,
) {
    for (f, j) in terms {
        let Some(bi) = (block[*f] != usize::MAX).then_some(block[*f]) else { continue };
        let g = w * j.transpose() * e;
        gp.rows_mut(6 * bi, 3).zip_apply(&g, |x, y| *x += y);
        for (f2, j2) in terms {
            if block[*f2] == usize::MAX {
                continue;
            }
            let mut v = hpp.view_mut((6 * bi, 6 * block[*f2]), (3, 3));
            v += w * j.transpose() * j2;
        }
    }
}

/// Huber's loss of a residual `e` widths long, turning linear at `k`, and its IRLS weight.
fn huber(e: f64, k: f64) -> (f64, f64) {
    if e < k { (0.5 * e * e, 1.0) } else { (k * (e - 0.5 * k), k / e) }
}

/// Linear triangulation of a point's depth along its host ray from all its observations.
fn triangulate<'o>(poses: &[Isometry3<f64>], obs: impl IntoIterator<Item = &'o Observation>) -> Option<f64> {
    let (mut num, mut den) = (0.0, 0.0);
    for o in obs {
        let (host, target) = (&poses[o.host], &poses[o.target]);
        // X(d) = d m + c in the target camera.
        let rab = target.rotation * host.rotation.inverse();
        let m = rab * o.ray;
        let c = target.translation.vector - rab * host.translation.vector;
        for (k, seen) in [o.seen.x, o.seen.y].into_iter().enumerate() {
            let a = seen * m.z - m[k];
            let b = c[k] - seen * c.z;
            num += a * b;
            den += a * a;
        }
    }
    (den > 1e-18).then(|| num / den)
}

/// A point: its host frame and the bits of its normalised pixel there (exact: a track's start, or
/// a keypoint, has the same pixel in each of its pairs).
type PointKey = (usize, u64, u64);

/// Where a point was seen: the target frame, the host ray, the target's normalised pixel.
type Sighting = (usize, Vector3<f64>, Vector2<f64>);

/// Gathers the points (a host frame's pixel matched into at least `min_observations` frames) from
/// the pairs whose frames both have a pose.
fn observations(pairs: &[PairRays], has_pose: &[bool], min_observations: usize) -> (Vec<Observation>, usize) {
    let mut points: HashMap<PointKey, Vec<Sighting>> = HashMap::new();
    for pair in pairs.iter().filter(|p| has_pose[p.a] && has_pose[p.b]) {
        for m in &pair.points {
            let key = (pair.a, m.norm_a[0].to_bits(), m.norm_a[1].to_bits());
            let ray = Vector3::new(m.norm_a[0], m.norm_a[1], 1.0);
            points.entry(key).or_default().push((pair.b, ray, Vector2::new(m.norm_b[0], m.norm_b[1])));
        }
    }
    // A fixed order: the map's is random, and the solve must not depend on it.
    let mut keys: Vec<_> = points.iter().filter(|(_, v)| v.len() >= min_observations).map(|(k, _)| *k).collect();
    keys.sort_unstable();
    let mut out = Vec::new();
    for (point, key) in keys.iter().enumerate() {
        for &(target, ray, seen) in &points[key] {
            out.push(Observation { point, host: key.0, target, ray, seen });
        }
    }
    (out, keys.len())
}

/// Adjusts `poses` (object -> camera, normalised image coordinates scaled by `focal` to pixels) to
/// the matches in `pairs`, holding frame `fixed`. Frames without a pose stay without one. None when
/// there are no points to adjust on.
pub fn bundle_adjust(
    poses: &[Option<Isometry3<f64>>],
    pairs: &[PairRays],
    focal: f64,
    fixed: usize,
    config: &BundleConfig,
) -> Option<(Vec<Option<Isometry3<f64>>>, BundleReport)> {
    let n = poses.len();
    let has_pose: Vec<bool> = poses.iter().map(Option::is_some).collect();
    let start: Vec<Isometry3<f64>> = poses.iter().map(|p| p.unwrap_or_else(Isometry3::identity)).collect();
    let (problem, depth) = Problem::new(&start, &has_pose, pairs, focal, fixed, config)?;

    let median_px_before = problem.median_px(&start, &depth);
    let first = problem.solve(start.clone(), depth, config.iterations);
    let (best, restarts_tried, restarts_kept) = problem.restarted(first, config);

    // The held frame fixed the solve's gauge, not the reconstruction's frame: the trained surface
    // is where the refined poses put it, so the adjusted trajectory is moved back onto them as a
    // whole (the rigid change of object frame that brings it nearest to them).
    let current = regauged(&best.poses, &start, &has_pose);
    let mut moved: Vec<f64> = (0..n)
        .filter(|&f| has_pose[f])
        .map(|f| (current[f].rotation * start[f].rotation.inverse()).angle().to_degrees())
        .collect();
    moved.sort_by(f64::total_cmp);
    let report = BundleReport {
        points: best.depth.len(),
        observations: problem.obs.len(),
        median_px_before,
        median_px_after: problem.median_px(&current, &best.depth),
        iterations: best.iterations,
        moved_median_deg: moved[moved.len() / 2],
        moved_max_deg: moved.last().copied().unwrap_or(0.0),
        restarts_tried,
        restarts_kept,
    };
    let adjusted = (0..n).map(|f| has_pose[f].then_some(current[f])).collect();
    Some((adjusted, report))
}

/// Where a solve ended: the poses, the points' depths, the cost and the iterations it took (over
/// all the solves that led to it).
struct Solution {
    poses: Vec<Isometry3<f64>>,
    depth: Vec<f64>,
    cost: f64,
    iterations: usize,
}

/// The adjustment's least-squares problem: the observations, the priors, and the frames solved
/// for.
struct Problem<'a> {
    obs: Vec<Observation>,
    /// Each point's observations (indices into `obs`).
    by_point: Vec<Vec<usize>>,
    has_pose: &'a [bool],
    fixed: usize,
    /// Each frame's pose block in the normal equations (usize::MAX: held, or without a pose).
    block: Vec<usize>,
    blocks: usize,
    chain: Vec<(usize, usize, UnitQuaternion<f64>)>,
    chain_w: f64,
    /// The first of every three consecutive frames with a pose (the acceleration prior's terms).
    triples: Vec<usize>,
    accel_sigma: f64,
    accel_huber: f64,
    /// Where the translation prior holds each frame (the refinement's translations), and its
    /// per-frame Hessian: `t_w` across the frame's ray, `d_w` along it.
    anchor: Vec<Vector3<f64>>,
    t_hessian: Vec<Matrix3<f64>>,
    huber_px: f64,
    focal: f64,
    /// The median camera distance: the depths' plausible range is in its units.
    scale: f64,
}

impl<'a> Problem<'a> {
    /// The problem at `start`, and its points' depths triangulated there (points behind a camera or
    /// absurdly far are dropped). None without points.
    fn new(
        start: &[Isometry3<f64>],
        has_pose: &'a [bool],
        pairs: &[PairRays],
        focal: f64,
        fixed: usize,
        config: &BundleConfig,
    ) -> Option<(Self, Vec<f64>)> {
        let n = start.len();
        let (obs, point_count) = observations(pairs, has_pose, config.min_observations.max(1));
        if obs.is_empty() {
            return None;
        }
        let mut distances: Vec<f64> =
            (0..n).filter(|&f| has_pose[f]).map(|f| start[f].translation.vector.norm()).collect();
        distances.sort_by(f64::total_cmp);
        let scale = distances[distances.len() / 2].max(1e-9);

        let mut by_point: Vec<Vec<usize>> = vec![Vec::new(); point_count];
        obs.iter().enumerate().for_each(|(i, o)| by_point[o.point].push(i));
        let mut index = vec![usize::MAX; point_count];
        let mut depth = Vec::new();
        for (p, seen) in by_point.iter().enumerate() {
            if let Some(d) = triangulate(start, seen.iter().map(|&i| &obs[i])).filter(|&d| plausible(d, scale)) {
                index[p] = depth.len();
                depth.push(d);
            }
        }
        let obs: Vec<Observation> = obs
            .into_iter()
            .filter(|o| index[o.point] != usize::MAX)
            .map(|o| Observation { point: index[o.point], ..o })
            .collect();
        if obs.is_empty() {
            return None;
        }
        let mut by_point: Vec<Vec<usize>> = vec![Vec::new(); depth.len()];
        obs.iter().enumerate().for_each(|(i, o)| by_point[o.point].push(i));

        let mut block = vec![usize::MAX; n];
        let mut blocks = 0;
        for f in (0..n).filter(|&f| has_pose[f] && f != fixed) {
            block[f] = blocks;
            blocks += 1;
        }
        let chain = (1..n)
            .filter(|&f| config.chain_sigma_deg > 0.0 && has_pose[f - 1] && has_pose[f])
            .map(|f| (f - 1, f, start[f].rotation * start[f - 1].rotation.inverse()))
            .collect();
        let triples = if config.accel_sigma_deg > 0.0 {
            (2..n).filter(|&f| has_pose[f - 2] && has_pose[f - 1] && has_pose[f]).map(|f| f - 2).collect()
        } else {
            Vec::new()
        };
        let t_w = 1.0 / (config.translation_sigma * scale).powi(2);
        let d_w = if config.distance_sigma > 0.0 { 1.0 / (config.distance_sigma * scale).powi(2) } else { t_w };
        let t_hessian = start
            .iter()
            .map(|p| {
                let u = p.translation.vector.try_normalize(1e-12).unwrap_or_else(Vector3::z);
                let along = u * u.transpose();
                t_w * (Matrix3::identity() - along) + d_w * along
            })
            .collect();
        let problem = Self {
            obs,
            by_point,
            has_pose,
            fixed,
            block,
            blocks,
            chain,
            chain_w: 1.0 / config.chain_sigma_deg.to_radians().powi(2),
            triples,
            accel_sigma: config.accel_sigma_deg.to_radians(),
            accel_huber: config.accel_huber.max(1e-6),
            anchor: start.iter().map(|p| p.translation.vector).collect(),
            t_hessian,
            huber_px: config.huber_px.max(1e-6),
            focal,
            scale,
        };
        Some((problem, depth))
    }

    fn cost(&self, poses: &[Isometry3<f64>], depth: &[f64]) -> f64 {
        let hp = self.huber_px;
        let data: f64 = self
            .obs
            .iter()
            .map(|o| {
                let e = residual(&poses[o.host], &poses[o.target], o, depth[o.point], self.focal).norm();
                hp * hp * huber(e / hp, 1.0).0
            })
            .sum();
        let chain: f64 = self
            .chain
            .iter()
            .map(|(a, b, r)| {
                0.5 * self.chain_w * chain_residual(&poses[*a].rotation, &poses[*b].rotation, r).norm_squared()
            })
            .sum();
        let accel: f64 = self
            .triples
            .iter()
            .map(|&f| {
                let e = accel_residual(&poses[f].rotation, &poses[f + 1].rotation, &poses[f + 2].rotation);
                huber(e.norm() / self.accel_sigma, self.accel_huber).0
            })
            .sum();
        let translation: f64 = (0..poses.len())
            .filter(|&f| self.has_pose[f])
            .map(|f| {
                let dt = poses[f].translation.vector - self.anchor[f];
                0.5 * dt.dot(&(self.t_hessian[f] * dt))
            })
            .sum();
        data + chain + accel + translation
    }

    /// The median reprojection error over all observations, pixels.
    fn median_px(&self, poses: &[Isometry3<f64>], depth: &[f64]) -> f64 {
        let mut e: Vec<f64> = self
            .obs
            .iter()
            .map(|o| residual(&poses[o.host], &poses[o.target], o, depth[o.point], self.focal).norm())
            .collect();
        e.sort_by(f64::total_cmp);
        e[e.len() / 2]
    }

    /// Levenberg-Marquardt from `poses` and `depth` for at most `iterations` iterations.
    fn solve(&self, poses: Vec<Isometry3<f64>>, depth: Vec<f64>, iterations: usize) -> Solution {
        let (n, points, dim) = (poses.len(), depth.len(), 6 * self.blocks);
        let (block, focal, huber_px) = (&self.block, self.focal, self.huber_px);
        let mut current = poses;
        let mut depth = depth;
        let mut c = self.cost(&current, &depth);
        let mut lambda = 1e-3;
        let mut done = 0;
        for _ in 0..iterations {
            done += 1;
            // Normal equations: pose blocks (dense), depths (diagonal) and their coupling per point.
            let mut hpp = DMatrix::<f64>::zeros(dim, dim);
            let mut gp = DVector::<f64>::zeros(dim);
            let mut hdd = vec![0.0; points];
            let mut gd = vec![0.0; points];
            // Per point: its coupling to each pose block it touches.
            let mut coupling: Vec<Vec<(usize, nalgebra::SVector<f64, 6>)>> = vec![Vec::new(); points];
            for o in &self.obs {
                let l = linearise(&current[o.host], &current[o.target], o, depth[o.point], focal);
                let w = huber(l.r.norm() / huber_px, 1.0).1;
                hdd[o.point] += w * l.depth.norm_squared();
                gd[o.point] += w * l.depth.dot(&l.r);
                for (frame, j) in [(o.host, &l.host), (o.target, &l.target)] {
                    let Some(bi) = (block[frame] != usize::MAX).then_some(block[frame]) else { continue };
                    let g = w * j.transpose() * l.r;
                    gp.rows_mut(6 * bi, 6).zip_apply(&g, |a, b| *a += b);
                    let hd = w * j.transpose() * l.depth;
                    match coupling[o.point].iter_mut().find(|(b, _)| *b == bi) {
                        Some((_, v)) => *v += hd,
                        None => coupling[o.point].push((bi, hd)),
                    }
                    for (frame2, j2) in [(o.host, &l.host), (o.target, &l.target)] {
                        if block[frame2] == usize::MAX {
                            continue;
                        }
                        let h = w * j.transpose() * j2;
                        let mut v = hpp.view_mut((6 * bi, 6 * block[frame2]), (6, 6));
                        v += h;
                    }
                }
            }
            for (a, b, r) in &self.chain {
                let e = chain_residual(&current[*a].rotation, &current[*b].rotation, r);
                let rel = (current[*b].rotation * current[*a].rotation.inverse()).to_rotation_matrix().into_inner();
                // e(omega_a, omega_b) ~ e + omega_b - rel omega_a.
                let terms = [(*b, Matrix3::identity()), (*a, -rel)];
                add_rotation_prior(&mut hpp, &mut gp, block, &terms, &e, self.chain_w);
            }
            for &f in &self.triples {
                let (a, b, c) = (&current[f].rotation, &current[f + 1].rotation, &current[f + 2].rotation);
                let e = accel_residual(a, b, c);
                let w = huber(e.norm() / self.accel_sigma, self.accel_huber).1 / (self.accel_sigma * self.accel_sigma);
                let [ja, jb, jc] = accel_jacobians(a, b, c);
                add_rotation_prior(&mut hpp, &mut gp, block, &[(f, ja), (f + 1, jb), (f + 2, jc)], &e, w);
            }
            for f in (0..n).filter(|&f| block[f] != usize::MAX) {
                let bi = block[f];
                let dt = current[f].translation.vector - self.anchor[f];
                gp.rows_mut(6 * bi + 3, 3).zip_apply(&(self.t_hessian[f] * dt), |x, y| *x += y);
                let mut v = hpp.view_mut((6 * bi + 3, 6 * bi + 3), (3, 3));
                v += self.t_hessian[f];
            }

            // Levenberg-Marquardt on the reduced (pose) system.
            let mut accepted = false;
            while lambda < 1e8 {
                let hdd_l: Vec<f64> = hdd.iter().map(|h| h * (1.0 + lambda) + 1e-12).collect();
                let mut reduced = hpp.clone();
                for i in 0..dim {
                    reduced[(i, i)] += lambda * hpp[(i, i)] + 1e-9;
                }
                let mut g = gp.clone();
                // The Schur complement of the depths. Cholesky reads only the lower triangle, so
                // only the blocks on and below the diagonal are updated.
                for (p, c) in coupling.iter().enumerate() {
                    let inv = 1.0 / hdd_l[p];
                    for (i, (bi, u)) in c.iter().enumerate() {
                        let su = u * inv;
                        g.rows_mut(6 * bi, 6).zip_apply(&(su * gd[p]), |x, y| *x -= y);
                        for (bj, v) in &c[..=i] {
                            let (row, col, block) =
                                if bi >= bj { (bi, bj, su * v.transpose()) } else { (bj, bi, v * su.transpose()) };
                            let mut m = reduced.view_mut((6 * row, 6 * col), (6, 6));
                            m -= block;
                        }
                    }
                }
                let Some(chol) = reduced.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let dp = -chol.solve(&g);
                let mut trial = current.clone();
                for f in (0..n).filter(|&f| block[f] != usize::MAX) {
                    let d: Vec<f64> = dp.rows(6 * block[f], 6).iter().copied().collect();
                    trial[f] = corrected(&current[f], &d);
                }
                let trial_depth: Vec<f64> = (0..points)
                    .map(|p| {
                        let coupled: f64 = coupling[p].iter().map(|(bi, u)| u.dot(&dp.fixed_rows::<6>(6 * bi))).sum();
                        depth[p] - (gd[p] + coupled) / hdd_l[p]
                    })
                    .collect();
                let tc = self.cost(&trial, &trial_depth);
                if tc.is_finite() && tc < c {
                    let gain = (c - tc) / c.max(1e-12);
                    current = trial;
                    depth = trial_depth;
                    c = tc;
                    lambda = (lambda / 3.0).max(1e-7);
                    accepted = gain > 1e-7;
                    break;
                }
                lambda *= 5.0;
            }
            if !accepted {
                break;
            }
        }
        Solution { poses: current, depth, cost: c, iterations: done }
    }

    /// The solve started again from `best` with each window of frames between two posed frames put
    /// on a steady turn between its ends, solving for the window and half its length either side;
    /// a restart that ends lower is kept. Returns the best solution, the restarts tried and those
    /// kept.
    ///
    /// A stretch where the frames turned the wrong way (the seed-4 gelatin box, seen edge on, over
    /// frames 44-57: 12-21 degrees off, and its matches 3-5 times as far off as elsewhere) is a
    /// local minimum the solve cannot leave by small steps; from a steady turn it finds the
    /// minimum the ground truth's poses lead to. A window without such a fold returns where it
    /// started, and costs no more than the time to find that out.
    fn restarted(&self, mut best: Solution, config: &BundleConfig) -> (Solution, usize, usize) {
        let n = best.poses.len();
        let (mut tried, mut kept) = (0, 0);
        for &len in config.restart_windows.iter().filter(|&&l| l >= 2) {
            for a in (0..n.saturating_sub(len)).step_by((len / 2).max(1)) {
                let b = a + len;
                // The held frame fixes the gauge, so it is not moved.
                if !(self.has_pose[a] && self.has_pose[b]) || (a + 1..b).contains(&self.fixed) {
                    continue;
                }
                let mut trial = best.poses.clone();
                let (ra, rb) = (best.poses[a].rotation, best.poses[b].rotation);
                let (ta, tb) = (best.poses[a].translation.vector, best.poses[b].translation.vector);
                for f in (a + 1..b).filter(|&f| self.has_pose[f]) {
                    let s = (f - a) as f64 / len as f64;
                    let rotation = ra.try_slerp(&rb, s, 1e-9).unwrap_or(ra);
                    trial[f] = Isometry3::from_parts(Translation3::from(ta + (tb - ta) * s), rotation);
                }
                // The fold is local: the window and as much again around it are solved for, the
                // rest held (the seed-4 gelatin box's adjustment, restarts and all: 15.6 -> 3.1 s).
                let margin = len / 2;
                let free: Vec<bool> = (0..n).map(|f| f + margin >= a && f <= b + margin).collect();
                let (local, points) = self.restricted(&free);
                let held_depth: Vec<f64> = points.iter().map(|&p| best.depth[p]).collect();
                let depth = local.depths(&trial, &held_depth);
                let restart = local.solve(trial, depth, config.restart_iterations);
                tried += 1;
                let mut depth = best.depth.clone();
                points.iter().zip(&restart.depth).for_each(|(&p, &d)| depth[p] = d);
                let cost = self.cost(&restart.poses, &depth);
                if cost < best.cost * (1.0 - RESTART_GAIN) {
                    kept += 1;
                    let iterations = best.iterations + restart.iterations;
                    best = Solution { poses: restart.poses, depth, cost, iterations };
                }
            }
        }
        if kept > 0 {
            // The restarts ran short solves: finish from where the last kept one ended.
            let polished = self.solve(best.poses.clone(), best.depth.clone(), config.iterations);
            if polished.cost <= best.cost {
                best = Solution { iterations: best.iterations + polished.iterations, ..polished };
            }
        }
        (best, tried, kept)
    }

    /// The problem with only the frames that `free` marks solved for (the others held) and the
    /// points seen in them, and each of its points' index here. Its cost differs from this one's
    /// by terms that stay constant while only those frames and points move.
    fn restricted(&self, free: &[bool]) -> (Problem<'a>, Vec<usize>) {
        let n = self.block.len();
        let touches = |i: &usize| free[self.obs[*i].host] || free[self.obs[*i].target];
        let points: Vec<usize> = (0..self.by_point.len()).filter(|&p| self.by_point[p].iter().any(touches)).collect();
        let (mut obs, mut by_point) = (Vec::new(), Vec::with_capacity(points.len()));
        for (q, &p) in points.iter().enumerate() {
            let mut seen = Vec::with_capacity(self.by_point[p].len());
            for o in self.by_point[p].iter().map(|&i| &self.obs[i]) {
                seen.push(obs.len());
                obs.push(Observation { point: q, host: o.host, target: o.target, ray: o.ray, seen: o.seen });
            }
            by_point.push(seen);
        }
        let mut block = vec![usize::MAX; n];
        let mut blocks = 0;
        for f in (0..n).filter(|&f| free[f] && self.block[f] != usize::MAX) {
            block[f] = blocks;
            blocks += 1;
        }
        let problem = Problem {
            obs,
            by_point,
            has_pose: self.has_pose,
            fixed: self.fixed,
            block,
            blocks,
            chain: self.chain.iter().filter(|(a, b, _)| free[*a] || free[*b]).cloned().collect(),
            chain_w: self.chain_w,
            triples: self.triples.iter().copied().filter(|&f| free[f] || free[f + 1] || free[f + 2]).collect(),
            accel_sigma: self.accel_sigma,
            accel_huber: self.accel_huber,
            anchor: self.anchor.clone(),
            t_hessian: self.t_hessian.clone(),
            huber_px: self.huber_px,
            focal: self.focal,
            scale: self.scale,
        };
        (problem, points)
    }

    /// The points' depths triangulated at `poses`; where that fails or is implausible, `fallback`.
    fn depths(&self, poses: &[Isometry3<f64>], fallback: &[f64]) -> Vec<f64> {
        self.by_point
            .iter()
            .zip(fallback)
            .map(|(seen, &old)| {
                triangulate(poses, seen.iter().map(|&i| &self.obs[i]))
                    .filter(|&d| plausible(d, self.scale))
                    .unwrap_or(old)
            })
            .collect()
    }
}

/// A restart is kept when it lowers the cost by more than this fraction (less is the same minimum
/// found again).
const RESTART_GAIN: f64 = 1e-3;

/// Whether a triangulated depth is in front of the camera and not absurdly far, for a camera
/// `scale` from the object.
fn plausible(d: f64, scale: f64) -> bool {
    d.is_finite() && d > 0.2 * scale && d < 5.0 * scale
}

/// `adjusted` composed with the change of object frame G that brings it nearest to `reference`
/// (T_f G ~ T_ref_f over the frames with a pose): the mean of the rotations' differences, then the
/// translation in least squares.
fn regauged(adjusted: &[Isometry3<f64>], reference: &[Isometry3<f64>], has_pose: &[bool]) -> Vec<Isometry3<f64>> {
    let frames: Vec<usize> = (0..adjusted.len()).filter(|&f| has_pose[f]).collect();
    if frames.is_empty() {
        return adjusted.to_vec();
    }
    let sum: Matrix3<f64> = frames
        .iter()
        .map(|&f| (adjusted[f].rotation.inverse() * reference[f].rotation).to_rotation_matrix().into_inner())
        .sum();
    let rotation = UnitQuaternion::from_matrix(&(sum / frames.len() as f64));
    let shift: Vector3<f64> = frames
        .iter()
        .map(|&f| adjusted[f].rotation.inverse() * (reference[f].translation.vector - adjusted[f].translation.vector))
        .sum::<Vector3<f64>>()
        / frames.len() as f64;
    // With G = (rotation, shift): T_f G x = R_f (rotation x + shift) + t_f.
    let g = Isometry3::from_parts(Translation3::from(shift), rotation);
    adjusted.iter().map(|t| t * g).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::trainer::MatchEnds;
    use rand::{Rng, SeedableRng};

    fn pose(angle_deg: f64, axis: Vector3<f64>, t: Vector3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle_deg.to_radians()),
        )
    }

    fn observation() -> (Isometry3<f64>, Isometry3<f64>, Observation, f64) {
        let host = pose(20.0, Vector3::new(0.3, 1.0, 0.1), Vector3::new(0.02, -0.01, 2.0));
        let target = pose(27.0, Vector3::new(0.2, 1.0, -0.1), Vector3::new(-0.01, 0.03, 2.1));
        let o = Observation {
            point: 0,
            host: 0,
            target: 1,
            ray: Vector3::new(0.05, -0.03, 1.0),
            seen: Vector2::new(0.01, 0.02),
        };
        (host, target, o, 1.9)
    }

    #[test]
    fn reprojection_jacobians_match_finite_differences() {
        let (host, target, o, depth) = observation();
        let focal = 600.0;
        let l = linearise(&host, &target, &o, depth, focal);
        assert!((l.r - residual(&host, &target, &o, depth, focal)).norm() < 1e-9);
        let h = 1e-6;
        for k in 0..6 {
            let mut d = [0.0; 6];
            d[k] = h;
            let mut m = [0.0; 6];
            m[k] = -h;
            let fd_host = (residual(&corrected(&host, &d), &target, &o, depth, focal)
                - residual(&corrected(&host, &m), &target, &o, depth, focal))
                / (2.0 * h);
            let fd_target = (residual(&host, &corrected(&target, &d), &o, depth, focal)
                - residual(&host, &corrected(&target, &m), &o, depth, focal))
                / (2.0 * h);
            assert!((fd_host - l.host.column(k)).norm() < 1e-4 * (1.0 + fd_host.norm()), "host {k}");
            assert!((fd_target - l.target.column(k)).norm() < 1e-4 * (1.0 + fd_target.norm()), "target {k}");
        }
        let fd_depth = (residual(&host, &target, &o, depth + h, focal)
            - residual(&host, &target, &o, depth - h, focal))
            / (2.0 * h);
        assert!((fd_depth - l.depth).norm() < 1e-4 * (1.0 + fd_depth.norm()));
    }

    #[test]
    fn the_chain_prior_jacobian_matches_finite_differences() {
        let a = UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.5, -0.2));
        let b = UnitQuaternion::from_scaled_axis(Vector3::new(0.15, 0.58, -0.18));
        // A reference near the current relative rotation: the prior's working range.
        let reference = UnitQuaternion::from_scaled_axis(Vector3::new(0.003, 0.004, -0.002)) * b * a.inverse();
        let rel = (b * a.inverse()).to_rotation_matrix().into_inner();
        let h = 1e-6;
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            let step = |v: Vector3<f64>, q: &UnitQuaternion<f64>| UnitQuaternion::from_scaled_axis(v) * q;
            let fd_b = (chain_residual(&a, &step(d, &b), &reference) - chain_residual(&a, &step(-d, &b), &reference))
                / (2.0 * h);
            let fd_a = (chain_residual(&step(d, &a), &b, &reference) - chain_residual(&step(-d, &a), &b, &reference))
                / (2.0 * h);
            // The linearisation drops the log's Jacobian, which is the identity to first order in
            // the (small) residual.
            assert!((fd_b - Vector3::ith(k, 1.0)).norm() < 0.02, "b {k}: {fd_b}");
            assert!((fd_a + rel.column(k)).norm() < 0.02, "a {k}: {fd_a}");
        }
    }

    #[test]
    fn the_acceleration_prior_jacobians_match_finite_differences() {
        // Turns of 8 and 11 degrees about different axes: large enough that the log's Jacobian
        // matters.
        let a = UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.5, -0.2));
        let b = UnitQuaternion::from_scaled_axis(Vector3::new(0.02, 0.14, 0.01)) * a;
        let c = UnitQuaternion::from_scaled_axis(Vector3::new(-0.03, 0.19, 0.04)) * b;
        let jacobians = accel_jacobians(&a, &b, &c);
        let h = 1e-6;
        let step = |v: Vector3<f64>, q: &UnitQuaternion<f64>| UnitQuaternion::from_scaled_axis(v) * q;
        for k in 0..3 {
            let d = Vector3::ith(k, h);
            let fd = [
                (accel_residual(&step(d, &a), &b, &c) - accel_residual(&step(-d, &a), &b, &c)) / (2.0 * h),
                (accel_residual(&a, &step(d, &b), &c) - accel_residual(&a, &step(-d, &b), &c)) / (2.0 * h),
                (accel_residual(&a, &b, &step(d, &c)) - accel_residual(&a, &b, &step(-d, &c))) / (2.0 * h),
            ];
            for (frame, (fd, j)) in fd.iter().zip(&jacobians).enumerate() {
                assert!((fd - j.column(k)).norm() < 1e-6, "frame {frame}, {k}: {fd} vs {}", j.column(k));
            }
        }
        // Near zero the series takes over without a jump.
        let tiny = Vector3::new(1e-5, -2e-5, 3e-5);
        let just_above = tiny * 11.0;
        assert!((inverse_left_jacobian(&tiny) - Matrix3::identity()).norm() < 1e-4);
        assert!(
            (inverse_left_jacobian(&just_above) - Matrix3::identity() + 0.5 * just_above.cross_matrix()).norm() < 1e-6
        );
    }

    /// Degrees between frame f's rotation relative to frame 0 and the truth's: blind to a change of
    /// object frame, which the adjustment chooses to keep the trained surface in place.
    fn relative_error(poses: &[Option<Isometry3<f64>>], truth: &[Isometry3<f64>], f: usize) -> f64 {
        let (Some(p), Some(p0)) = (poses[f], poses[0]) else { return f64::INFINITY };
        let (r, r0) = (p.rotation * p0.rotation.inverse(), truth[f].rotation * truth[0].rotation.inverse());
        (r * r0.inverse()).angle().to_degrees()
    }

    /// A textured box turning in front of the camera, its points seen in the next frames, matched
    /// with noise; the poses start a few degrees off (a drift that grows along the scan).
    fn scene(noise_px: f64, seed: u64) -> (Vec<Isometry3<f64>>, Vec<PairRays>, f64) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let focal = 600.0;
        let frames = 24;
        let truth: Vec<Isometry3<f64>> = (0..frames)
            .map(|f| pose(4.0 * f as f64, Vector3::new(0.2, 1.0, 0.1), Vector3::new(0.0, 0.0, 0.6)))
            .collect();
        let points: Vec<Vector3<f64>> = (0..400)
            .map(|_| {
                Vector3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.06..0.06), rng.random_range(-0.04..0.04))
            })
            .collect();
        let project = |p: &Isometry3<f64>, x: &Vector3<f64>| {
            let c = p.transform_point(&(*x).into());
            [c.x / c.z, c.y / c.z]
        };
        let mut pairs = Vec::new();
        for a in 0..frames {
            for b in a + 1..(a + 6).min(frames) {
                let mut ends = Vec::new();
                for x in &points {
                    let (ua, ub) = (project(&truth[a], x), project(&truth[b], x));
                    let mut noisy = |u: [f64; 2]| {
                        [
                            u[0] + rng.random_range(-1.0..1.0) * noise_px / focal,
                            u[1] + rng.random_range(-1.0..1.0) * noise_px / focal,
                        ]
                    };
                    // The host pixel is the same in every pair of this point (as a track's start).
                    let na = ua;
                    ends.push(MatchEnds {
                        dir_a: Vector3::zeros(),
                        dir_b: Vector3::zeros(),
                        norm_a: na,
                        norm_b: noisy(ub),
                    });
                }
                pairs.push(PairRays { a, b, points: ends, loop_closure: false });
            }
        }
        (truth, pairs, focal)
    }

    #[test]
    fn a_drifting_trajectory_is_pulled_back_onto_the_matches() {
        let (truth, pairs, focal) = scene(0.3, 7);
        // Each step turned 10 % too far about the true axis: the drift progressive training leaves.
        let start: Vec<Option<Isometry3<f64>>> = (0..truth.len())
            .map(|f| Some(pose(4.4 * f as f64, Vector3::new(0.2, 1.0, 0.1), Vector3::new(0.0, 0.0, 0.6))))
            .collect();
        let err = |poses: &[Option<Isometry3<f64>>]| {
            (0..truth.len()).map(|f| relative_error(poses, &truth, f)).fold(0.0, f64::max)
        };
        let before = err(&start);
        let (adjusted, report) = bundle_adjust(&start, &pairs, focal, 0, &BundleConfig::default()).expect("points");
        let after = err(&adjusted);
        assert!(before > 9.0, "{before}");
        assert!(after < 0.3, "worst rotation error {after} degrees (before {before}), {report:?}");
        assert!(report.median_px_after < report.median_px_before);
        assert!(report.median_px_after < 0.5, "{report:?}");
    }

    #[test]
    fn frames_without_matches_follow_their_neighbours() {
        let (truth, mut pairs, focal) = scene(0.3, 8);
        // Frames 10-12 have no matches at all (9 and 13 are still matched to each other).
        pairs.retain(|p| !(10..=12).contains(&p.a) && !(10..=12).contains(&p.b));
        // The same drift as above: the matched frames are pulled back; the unmatched ones are
        // carried along by the rotation prior.
        let start: Vec<Option<Isometry3<f64>>> = (0..truth.len())
            .map(|f| Some(pose(4.4 * f as f64, Vector3::new(0.2, 1.0, 0.1), Vector3::new(0.0, 0.0, 0.6))))
            .collect();
        // The acceleration prior (the default) puts them on the steady turn around them.
        let accel = BundleConfig::default();
        // The chain prior keeps their 4.4-degree steps, and the frames after the gap are tied to those
        // before it mostly through them: they may be off by what the gap's steps were.
        let chain = BundleConfig { chain_sigma_deg: 1.0, accel_sigma_deg: 0.0, ..BundleConfig::default() };
        for (name, config, after_gap) in [("acceleration", accel, 0.2), ("chain", chain, 1.0)] {
            let (adjusted, _) = bundle_adjust(&start, &pairs, focal, 0, &config).expect("points");
            for f in 0..truth.len() {
                let e = relative_error(&adjusted, &truth, f);
                let limit = if f >= 10 { after_gap } else { 0.2 };
                assert!(e < limit, "{name} prior, frame {f}: {e} degrees");
            }
        }
    }

    #[test]
    fn a_stretch_the_solve_left_turned_the_wrong_way_is_found_again_from_a_steady_turn() {
        let (truth, pairs, focal) = scene(0.3, 9);
        // Frames 9-14 turned the wrong way about a second axis, up to 70 degrees off at the
        // stretch's middle.
        let bump = |f: usize| match f {
            9..=14 => 70.0 * (1.0 - ((f as f64 - 11.5) / 3.0).abs()),
            _ => 0.0,
        };
        let start: Vec<Option<Isometry3<f64>>> = (0..truth.len())
            .map(|f| {
                let wrong = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), f64::to_radians(bump(f)));
                Some(Isometry3::from_parts(truth[f].translation, wrong * truth[f].rotation))
            })
            .collect();
        let worst = |poses: &[Option<Isometry3<f64>>]| {
            (0..truth.len()).map(|f| relative_error(poses, &truth, f)).fold(0.0, f64::max)
        };
        // On this scene small steps do find the truth from there, given the iterations: the
        // stretch stands for a local minimum (the real one, on the seed-4 gelatin box, is not
        // reproduced by a synthetic scene this small), so the first solve is cut short there.
        let short = BundleConfig { iterations: 2, restart_iterations: 15, ..BundleConfig::default() };
        let plain = BundleConfig { restart_windows: [0, 0], ..short };
        let (stuck, report) = bundle_adjust(&start, &pairs, focal, 0, &plain).expect("points");
        assert_eq!(report.restarts_tried, 0);
        assert!(worst(&stuck) > 5.0, "two iterations found the truth: {}", worst(&stuck));
        let (found, report) = bundle_adjust(&start, &pairs, focal, 0, &short).expect("points");
        assert!(report.restarts_kept >= 1, "{report:?}");
        assert!(worst(&found) < 0.3, "worst rotation error {} degrees, {report:?}", worst(&found));
        // Where the first solve found the minimum, no restart finds a lower one.
        let (_, report) = bundle_adjust(&start, &pairs, focal, 0, &BundleConfig::default()).expect("points");
        assert!(report.restarts_tried > 0);
        assert_eq!(report.restarts_kept, 0, "{report:?}");
    }

    #[test]
    fn a_restricted_problem_changes_cost_as_the_whole_one_does() {
        let (truth, pairs, focal) = scene(0.3, 5);
        let has_pose = vec![true; truth.len()];
        let (whole, depth) =
            Problem::new(&truth, &has_pose, &pairs, focal, 0, &BundleConfig::default()).expect("points");
        let free: Vec<bool> = (0..truth.len()).map(|f| (8..=15).contains(&f)).collect();
        let (local, points) = whole.restricted(&free);
        assert_eq!(local.blocks, 8);
        // Every observation in a free frame is in the restricted problem, and no other point's.
        let touching = (0..whole.by_point.len())
            .filter(|&p| whole.by_point[p].iter().any(|&i| free[whole.obs[i].host] || free[whole.obs[i].target]))
            .count();
        assert_eq!(points.len(), touching);
        assert!(points.len() < whole.by_point.len());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut moved = truth.clone();
        for f in (0..truth.len()).filter(|&f| free[f]) {
            let d: Vec<f64> = (0..6).map(|_| rng.random_range(-0.02..0.02)).collect();
            moved[f] = corrected(&truth[f], &d);
        }
        let local_depth: Vec<f64> = points.iter().map(|&p| depth[p]).collect();
        let local_moved: Vec<f64> = local_depth.iter().map(|d| d * rng.random_range(0.95..1.05)).collect();
        let mut whole_moved = depth.clone();
        points.iter().zip(&local_moved).for_each(|(&p, &d)| whole_moved[p] = d);
        let change = whole.cost(&moved, &whole_moved) - whole.cost(&truth, &depth);
        let local_change = local.cost(&moved, &local_moved) - local.cost(&truth, &local_depth);
        assert!(change > 1.0, "the moves changed the cost by {change}");
        assert!((change - local_change).abs() < 1e-9 * change.abs(), "{change} vs {local_change}");
    }

    #[test]
    fn a_change_of_object_frame_is_taken_back() {
        let reference: Vec<Isometry3<f64>> = (0..10)
            .map(|f| pose(5.0 * f as f64, Vector3::new(0.1, 1.0, 0.3), Vector3::new(0.01 * f as f64, 0.0, 2.0)))
            .collect();
        let g = pose(7.0, Vector3::new(1.0, -0.2, 0.4), Vector3::new(0.05, -0.02, 0.03));
        let moved: Vec<Isometry3<f64>> = reference.iter().map(|t| t * g.inverse()).collect();
        let back = regauged(&moved, &reference, &[true; 10]);
        for (b, r) in back.iter().zip(&reference) {
            assert!((b.rotation * r.rotation.inverse()).angle() < 1e-9);
            assert!((b.translation.vector - r.translation.vector).norm() < 1e-9);
        }
    }

    #[test]
    fn nothing_to_adjust_on_is_none() {
        let poses = vec![Some(Isometry3::identity()); 3];
        assert!(bundle_adjust(&poses, &[], 600.0, 0, &BundleConfig::default()).is_none());
    }
}
