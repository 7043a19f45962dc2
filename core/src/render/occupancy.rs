//! Empty-space skipping: a bit per SDF-grid cell that may hold the surface's neighbourhood.
//!
//! Trilinear interpolation stays within the range of a cell's eight corner values, so a cell whose
//! corners all lie beyond +-`band` cannot contain |sdf| < band anywhere: it is skipped exactly.

use crate::field::grid::Grid;
use nalgebra::Vector3;
use rayon::prelude::*;

#[derive(Debug, Clone)]
pub struct Occupancy {
    cells: usize,
    bits: Vec<bool>,
    pub occupied: usize,
}

impl Occupancy {
    pub fn from_sdf(sdf: &Grid, band: f32) -> Self {
        let r = sdf.res;
        let cells = r - 1;
        let at = |i: usize, j: usize, k: usize| sdf.data[i + r * (j + r * k)];
        // One slab of cells per z, in parallel (this runs every few steps on up to 127^3 cells).
        let mut bits = vec![false; cells * cells * cells];
        let occupied = bits
            .par_chunks_mut(cells * cells)
            .enumerate()
            .map(|(k, slab)| {
                let mut occupied = 0;
                for j in 0..cells {
                    for i in 0..cells {
                        let mut lo = f32::INFINITY;
                        let mut hi = f32::NEG_INFINITY;
                        for c in 0..8 {
                            let v = at(i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1));
                            lo = lo.min(v);
                            hi = hi.max(v);
                        }
                        let near = lo < band && hi > -band;
                        slab[i + cells * j] = near;
                        occupied += usize::from(near);
                    }
                }
                occupied
            })
            .sum();
        Self { cells, bits, occupied }
    }

    /// The bits, for checkpoints.
    pub fn bits(&self) -> &[bool] {
        &self.bits
    }

    /// Rebuilds an occupancy grid from saved bits (`cells`^3 of them).
    pub fn from_bits(cells: usize, bits: Vec<bool>) -> Option<Self> {
        (bits.len() == cells * cells * cells && cells > 0).then(|| {
            let occupied = bits.iter().filter(|b| **b).count();
            Self { cells, bits, occupied }
        })
    }

    pub fn cells(&self) -> usize {
        self.cells
    }

    #[inline]
    pub fn is_occupied(&self, x: &Vector3<f32>) -> bool {
        let n = self.cells as f32;
        let idx = |v: f32| (((v + 1.0) * 0.5 * n) as isize).clamp(0, self.cells as isize - 1) as usize;
        self.bits[idx(x.x) + self.cells * (idx(x.y) + self.cells * idx(x.z))]
    }

    pub fn fraction(&self) -> f32 {
        self.occupied as f32 / self.bits.len().max(1) as f32
    }
}

/// Entry and exit distances of a ray (unit `dir`) through the sphere of radius `radius`.
pub fn sphere_bounds(origin: &Vector3<f32>, dir: &Vector3<f32>, radius: f32) -> Option<(f32, f32)> {
    let b = origin.dot(dir);
    let c = origin.norm_squared() - radius * radius;
    let disc = b * b - c;
    if disc <= 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let (t0, t1) = (-b - s, -b + s);
    (t1 > 0.0).then_some((t0.max(0.0), t1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_sdf_occupies_only_a_shell() {
        let sdf = Grid::new(33, 1, |p| vec![(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.5]);
        let occ = Occupancy::from_sdf(&sdf, 0.1);
        assert!(occ.is_occupied(&Vector3::new(0.5, 0.0, 0.0)));
        assert!(!occ.is_occupied(&Vector3::zeros()));
        assert!(!occ.is_occupied(&Vector3::new(0.9, 0.0, 0.0)));
        assert!(occ.fraction() < 0.2);
    }

    #[test]
    fn sphere_bounds_of_rays() {
        let o = Vector3::new(0.0, 0.0, -3.0);
        let (t0, t1) = sphere_bounds(&o, &Vector3::z(), 1.0).expect("hits");
        assert!((t0 - 2.0).abs() < 1e-6 && (t1 - 4.0).abs() < 1e-6);
        assert!(sphere_bounds(&o, &Vector3::x(), 1.0).is_none());
        let (t0, _) = sphere_bounds(&Vector3::zeros(), &Vector3::x(), 1.0).expect("inside");
        assert_eq!(t0, 0.0);
    }
}
