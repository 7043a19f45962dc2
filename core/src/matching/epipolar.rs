//! Outlier rejection on the epipolar geometry: RANSAC over the normalised 8-point fundamental matrix,
//! scored by the Sampson distance. A rigid object moving in front of a camera obeys one fundamental
//! matrix per frame pair, whatever the object's motion.
//!
//! Written here rather than taken from kornia-3d, whose 0.2 release pulls a second nalgebra (0.35),
//! rand 0.10 and faer into the core's build for these ~100 lines.

use nalgebra::{DMatrix, Matrix3, Point2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone, Copy)]
pub struct RansacConfig {
    /// Inlier threshold on the Sampson distance, in pixels.
    pub threshold_px: f64,
    pub max_iterations: usize,
    /// Stop once the probability of having missed a better model is below 1 - confidence.
    pub confidence: f64,
    pub seed: u64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self { threshold_px: 0.75, max_iterations: 2000, confidence: 0.999, seed: 0 }
    }
}

/// Translates the points' centroid to the origin and scales their mean distance to sqrt 2 (Hartley).
fn normalising_transform(points: &[Point2<f64>]) -> Matrix3<f64> {
    let n = points.len().max(1) as f64;
    let c = points.iter().fold(Vector3::zeros(), |a, p| a + Vector3::new(p.x, p.y, 0.0)) / n;
    let mean_dist = points.iter().map(|p| ((p.x - c.x).powi(2) + (p.y - c.y).powi(2)).sqrt()).sum::<f64>() / n;
    let s = if mean_dist > 1e-12 { std::f64::consts::SQRT_2 / mean_dist } else { 1.0 };
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

/// Fundamental matrix with x_b^T F x_a = 0 from eight or more correspondences (normalised DLT, rank 2
/// enforced). None when the points are degenerate.
pub fn fundamental_8point(a: &[Point2<f64>], b: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    if a.len() < 8 || a.len() != b.len() {
        return None;
    }
    let (ta, tb) = (normalising_transform(a), normalising_transform(b));
    let mut m = DMatrix::<f64>::zeros(a.len().max(9), 9);
    for (r, (pa, pb)) in a.iter().zip(b).enumerate() {
        let xa = ta * Vector3::new(pa.x, pa.y, 1.0);
        let xb = tb * Vector3::new(pb.x, pb.y, 1.0);
        for i in 0..3 {
            for j in 0..3 {
                m[(r, 3 * i + j)] = xb[i] * xa[j];
            }
        }
    }
    // The null vector of M: the right singular vector of the smallest singular value (via M^T M,
    // 9 x 9, so that an 8-row system still has all nine).
    let mtm = m.transpose() * &m;
    let eig = mtm.symmetric_eigen();
    let (k, _) = eig.eigenvalues.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1))?;
    let f = eig.eigenvectors.column(k);
    let f = Matrix3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    let mut svd = f.svd(true, true);
    svd.singular_values[2] = 0.0;
    let f = svd.recompose().ok()?;
    let f = tb.transpose() * f * ta;
    let norm = f.norm();
    (norm > 1e-15 && f.iter().all(|v| v.is_finite())).then(|| f / norm)
}

/// First-order geometric distance of a correspondence to the epipolar constraint, in pixels.
pub fn sampson_distance(f: &Matrix3<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    let xa = Vector3::new(a.x, a.y, 1.0);
    let xb = Vector3::new(b.x, b.y, 1.0);
    let fa = f * xa;
    let fb = f.transpose() * xb;
    let e = xb.dot(&fa);
    let d = fa.x * fa.x + fa.y * fa.y + fb.x * fb.x + fb.y * fb.y;
    if d <= 0.0 { f64::INFINITY } else { e.abs() / d.sqrt() }
}

/// Indices of the correspondences consistent with the best fundamental matrix RANSAC finds (refitted
/// on all its inliers). Empty when there are fewer than eight or no model explains eight of them.
pub fn ransac_fundamental(a: &[Point2<f64>], b: &[Point2<f64>], config: &RansacConfig) -> Vec<usize> {
    let n = a.len().min(b.len());
    if n < 8 {
        return Vec::new();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let inliers_of = |f: &Matrix3<f64>| -> Vec<usize> {
        (0..n).filter(|&i| sampson_distance(f, &a[i], &b[i]) <= config.threshold_px).collect()
    };
    let mut best: Vec<usize> = Vec::new();
    let mut needed = config.max_iterations;
    let mut it = 0;
    let (mut sa, mut sb) = (Vec::with_capacity(8), Vec::with_capacity(8));
    while it < needed.min(config.max_iterations) {
        it += 1;
        let sample = rand::seq::index::sample(&mut rng, n, 8);
        sa.clear();
        sb.clear();
        for i in sample.iter() {
            sa.push(a[i]);
            sb.push(b[i]);
        }
        let Some(f) = fundamental_8point(&sa, &sb) else { continue };
        let inliers = inliers_of(&f);
        if inliers.len() > best.len() {
            best = inliers;
            let w = best.len() as f64 / n as f64;
            let miss = 1.0 - w.powi(8);
            needed =
                if miss <= 1e-12 { 0 } else { ((1.0 - config.confidence).ln() / miss.ln()).ceil().max(1.0) as usize };
        }
        // Keep the RNG stream independent of how the loop ends.
        let _: u32 = rng.random();
    }
    if best.len() < 8 {
        return Vec::new();
    }
    // Refit on the inliers, once, and keep that model's inliers if it explains at least as many.
    let fa: Vec<_> = best.iter().map(|&i| a[i]).collect();
    let fb: Vec<_> = best.iter().map(|&i| b[i]).collect();
    if let Some(f) = fundamental_8point(&fa, &fb) {
        let refined = inliers_of(&f);
        if refined.len() >= best.len() {
            return refined;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

    fn project(p: &Point3<f64>) -> Point2<f64> {
        Point2::new(500.0 * p.x / p.z + 320.0, 500.0 * p.y / p.z + 240.0)
    }

    /// Points on a small object seen from two poses, with 30 % of the pairs replaced by random ones.
    fn scene(seed: u64) -> (Vec<Point2<f64>>, Vec<Point2<f64>>, Vec<bool>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pose_a = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.5), UnitQuaternion::identity());
        let pose_b = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, 0.52),
            UnitQuaternion::from_euler_angles(0.1, -0.15, 0.05),
        );
        let (mut a, mut b, mut good) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..200 {
            let x = Point3::new(
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.05..0.05),
            );
            a.push(project(&(pose_a * x)));
            if i % 10 < 3 {
                b.push(Point2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0)));
                good.push(false);
            } else {
                let pb = project(&(pose_b * x));
                b.push(Point2::new(pb.x + rng.random_range(-0.3..0.3), pb.y + rng.random_range(-0.3..0.3)));
                good.push(true);
            }
        }
        (a, b, good)
    }

    #[test]
    fn exact_correspondences_satisfy_the_eight_point_model() {
        let (a, b, good) = scene(1);
        let (ga, gb): (Vec<_>, Vec<_>) =
            a.iter().zip(&b).zip(&good).filter(|(_, g)| **g).map(|((a, b), _)| (*a, *b)).unzip();
        let f = fundamental_8point(&ga, &gb).expect("a model");
        let worst = ga.iter().zip(&gb).map(|(p, q)| sampson_distance(&f, p, q)).fold(0.0, f64::max);
        assert!(worst < 1.0, "worst Sampson distance {worst}");
    }

    #[test]
    fn ransac_keeps_the_true_pairs_and_drops_the_random_ones() {
        let (a, b, good) = scene(2);
        let inliers = ransac_fundamental(&a, &b, &RansacConfig::default());
        let kept_good = inliers.iter().filter(|&&i| good[i]).count();
        let kept_bad = inliers.len() - kept_good;
        let total_good = good.iter().filter(|g| **g).count();
        assert!(kept_good as f64 >= 0.95 * total_good as f64, "kept {kept_good} of {total_good}");
        // A random pair can fall near its epipolar line by chance; few do.
        assert!(kept_bad <= 3, "{kept_bad} outliers kept");
    }

    #[test]
    fn too_few_points_give_nothing() {
        let p = vec![Point2::new(1.0, 2.0); 7];
        assert!(ransac_fundamental(&p, &p, &RansacConfig::default()).is_empty());
    }
}
