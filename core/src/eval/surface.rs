//! Exact closest-point queries on a triangle mesh.
//!
//! An R*-tree (rstar) over the triangles' bounding boxes answers each query by branch and bound: a
//! subtree is opened only if its box is nearer than the best triangle found so far. The cost therefore
//! stays logarithmic however far the query lies from the surface and however uneven the triangles are
//! (a badly aligned or diverged reconstruction puts ICP's points far from the true surface).

use crate::mesh::TriMesh;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use rstar::{AABB, PointDistance, RTree, RTreeObject};

/// One triangle of the mesh, as the tree stores it.
#[derive(Debug, Clone)]
struct Triangle([Point3<f64>; 3]);

impl RTreeObject for Triangle {
    type Envelope = AABB<[f64; 3]>;

    fn envelope(&self) -> Self::Envelope {
        let [a, b, c] = self.0;
        AABB::from_corners(a.coords.inf(&b.coords).inf(&c.coords).into(), a.coords.sup(&b.coords).sup(&c.coords).into())
    }
}

impl PointDistance for Triangle {
    fn distance_2(&self, point: &[f64; 3]) -> f64 {
        let p = Point3::from(*point);
        (closest_point_on_triangle(&p, &self.0) - p).norm_squared()
    }
}

#[derive(Debug)]
pub struct SurfaceIndex {
    tree: RTree<Triangle>,
}

impl SurfaceIndex {
    pub fn new(mesh: &TriMesh) -> Self {
        let triangles = (0..mesh.triangles.len()).map(|t| Triangle(mesh.triangle(t))).collect();
        Self { tree: RTree::bulk_load(triangles) }
    }

    /// The closest point of the surface to `p` (`p` itself for a mesh with no triangles).
    pub fn closest_point(&self, p: &Point3<f64>) -> Point3<f64> {
        let q: [f64; 3] = p.coords.into();
        match self.tree.nearest_neighbor(&q) {
            Some(triangle) => closest_point_on_triangle(p, &triangle.0),
            None => *p,
        }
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

    /// A soup of random triangles of very uneven size, queried near and far: the tree agrees with a
    /// brute-force search over every triangle.
    #[test]
    fn matches_brute_force_on_uneven_triangles() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut mesh = TriMesh::default();
        for t in 0..300u32 {
            let size = if t % 50 == 0 { 2.0 } else { 0.02 };
            let base =
                Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            for _ in 0..3 {
                let jitter =
                    Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                mesh.positions.push(Point3::from(base + jitter * size));
            }
            mesh.triangles.push([3 * t, 3 * t + 1, 3 * t + 2]);
        }
        let index = SurfaceIndex::new(&mesh);
        for i in 0..400 {
            let scale = if i % 2 == 0 { 1.5 } else { 40.0 };
            let p = Point3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                * scale;
            let brute = (0..mesh.triangles.len())
                .map(|t| (closest_point_on_triangle(&p, &mesh.triangle(t)) - p).norm())
                .fold(f64::INFINITY, f64::min);
            let got = (index.closest_point(&p) - p).norm();
            assert!((got - brute).abs() < 1e-12, "{p}: {got} vs {brute}");
        }
    }

    #[test]
    fn empty_mesh_answers_the_query_point() {
        let index = SurfaceIndex::new(&TriMesh::default());
        let p = Point3::new(1.0, 2.0, 3.0);
        assert_eq!(index.closest_point(&p), p);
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
