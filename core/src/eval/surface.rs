//! Exact closest-point queries on a triangle mesh.
//!
//! A KD-tree (kiddo) over triangle centroids finds a first candidate; its exact distance U bounds the
//! answer, so every triangle that can beat it has its centroid within U + R (R = largest centroid-to-
//! vertex distance of any triangle): those are all checked exactly. Correct for any mesh, fast when
//! triangles are of similar size (scanned and extracted meshes are).

use crate::mesh::TriMesh;
use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

#[derive(Debug)]
pub struct SurfaceIndex {
    triangles: Vec<[Point3<f64>; 3]>,
    tree: ImmutableKdTree<f64, u64, 3, 32>,
    max_reach: f64,
}

impl SurfaceIndex {
    pub fn new(mesh: &TriMesh) -> Self {
        let triangles: Vec<[Point3<f64>; 3]> = (0..mesh.triangles.len()).map(|t| mesh.triangle(t)).collect();
        let centroids: Vec<[f64; 3]> =
            triangles.iter().map(|t| ((t[0].coords + t[1].coords + t[2].coords) / 3.0).into()).collect();
        let max_reach = triangles
            .iter()
            .zip(&centroids)
            .map(|(t, c)| {
                let c = Point3::from(*c);
                t.iter().map(|v| (v - c).norm()).fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        // The immutable tree copes with many equal coordinates (the mutable one's buckets overflow).
        Self { tree: ImmutableKdTree::new_from_slice(&centroids), triangles, max_reach }
    }

    /// The closest point of the surface to `p`.
    pub fn closest_point(&self, p: &Point3<f64>) -> Point3<f64> {
        let q: [f64; 3] = p.coords.into();
        let first = self.tree.nearest_one::<SquaredEuclidean>(&q);
        let mut best = closest_point_on_triangle(p, &self.triangles[first.item as usize]);
        let mut best_d2 = (best - p).norm_squared();
        let radius = best_d2.sqrt() + self.max_reach;
        for candidate in self.tree.within_unsorted::<SquaredEuclidean>(&q, radius * radius) {
            let c = closest_point_on_triangle(p, &self.triangles[candidate.item as usize]);
            let d2 = (c - p).norm_squared();
            if d2 < best_d2 {
                best_d2 = d2;
                best = c;
            }
        }
        best
    }

    /// Distances from each point to the surface, in parallel.
    pub fn distances(&self, points: &[Point3<f64>]) -> Vec<f64> {
        points.par_iter().map(|p| (self.closest_point(p) - p).norm()).collect()
    }

    /// Closest surface points for each point, in parallel.
    pub fn closest_points(&self, points: &[Point3<f64>]) -> Vec<Point3<f64>> {
        points.par_iter().map(|p| self.closest_point(p)).collect()
    }
}

fn closest_point_on_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> Point3<f64> {
    let ab = b - a;
    a + ab * ratio((p - a).dot(&ab), ab.norm_squared()).clamp(0.0, 1.0)
}

/// n / d, or 0 where a degenerate (zero-length) edge makes d vanish.
fn ratio(n: f64, d: f64) -> f64 {
    if d.abs() > 0.0 { n / d } else { 0.0 }
}

/// Closest point on a triangle (Ericson, Real-Time Collision Detection, 5.1.5).
pub fn closest_point_on_triangle(p: &Point3<f64>, t: &[Point3<f64>; 3]) -> Point3<f64> {
    let [a, b, c] = *t;
    let ab: Vector3<f64> = b - a;
    let ac = c - a;
    let longest = ab.norm_squared().max(ac.norm_squared()).max((c - b).norm_squared());
    if ab.cross(&ac).norm_squared() <= 1e-24 * longest * longest {
        // Degenerate (a segment or a point): the nearest of the three edges.
        return [(a, b), (b, c), (c, a)]
            .iter()
            .map(|&(u, v)| closest_point_on_segment(p, &u, &v))
            .min_by(|x, y| (x - p).norm_squared().total_cmp(&(y - p).norm_squared()))
            .unwrap_or(a);
    }
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * ratio(d1, d1 - d3);
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * ratio(d2, d2 - d6);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ratio(d4 - d3, (d4 - d3) + (d5 - d6));
    }
    let denom = va + vb + vc;
    if denom.abs() < 1e-300 {
        return a; // degenerate triangle
    }
    let v = vb / denom;
    let w = vc / denom;
    a + ab * v + ac * w
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::cube;
    use rand::{Rng, SeedableRng};

    #[test]
    fn degenerate_triangles_give_finite_answers() {
        let p = Point3::new(0.3, 0.2, 0.1);
        let a = Point3::new(0.0, 0.0, 0.0);
        let b = Point3::new(1.0, 0.0, 0.0);
        for t in [[a, a, b], [a, b, b], [b, a, b], [a, a, a]] {
            let c = closest_point_on_triangle(&p, &t);
            assert!(c.coords.iter().all(|v| v.is_finite()), "{t:?}");
        }
        let c = closest_point_on_triangle(&p, &[a, a, b]);
        assert!((c - Point3::new(0.3, 0.0, 0.0)).norm() < 1e-12, "{c}");
    }

    #[test]
    fn distance_to_cube_is_exact() {
        let index = SurfaceIndex::new(&cube());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for _ in 0..500 {
            let p = Point3::new(rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5));
            // Exact distance to the surface of the axis-aligned unit cube.
            let outside = p.coords.map(|c: f64| (c.abs() - 0.5).max(0.0)).norm();
            let inside = 0.5 - p.coords.amax();
            let expected = if outside > 0.0 { outside } else { inside };
            let got = (index.closest_point(&p) - p).norm();
            assert!((got - expected).abs() < 1e-12, "{p}: {got} vs {expected}");
        }
    }
}

#[cfg(test)]
mod collapsed_tests {
    use super::*;
    use crate::mesh::tests::cube;

    /// A diverged reconstruction can collapse to a point: the index must still answer.
    #[test]
    fn collapsed_mesh_is_queryable() {
        let collapsed = cube().transformed(|_| Point3::new(0.1, 0.2, 0.3));
        let mut many = collapsed.clone();
        for _ in 0..10 {
            let base = many.positions.len() as u32;
            many.positions.extend(collapsed.positions.iter().copied());
            many.triangles.extend(collapsed.triangles.iter().map(|t| t.map(|i| i + base)));
        }
        let index = SurfaceIndex::new(&many);
        let d = index.distances(&[Point3::origin()]);
        let expected: f64 = Point3::new(0.1, 0.2, 0.3).coords.norm();
        assert!((d[0] - expected).abs() < 1e-12);
    }
}
