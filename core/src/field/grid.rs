//! A dense voxel grid of learnable values over the cube [-1, 1]^3, read by trilinear interpolation.
//!
//! The SDF is such a grid (one channel): its spatial gradient is analytic and *linear* in the voxel
//! values, so the Eikonal loss and the NeuS cosine term have exact first-order gradients with respect
//! to the parameters (no double backward). The colour field's features are another grid (several
//! channels). Vertex-centred: voxel i of an axis sits at -1 + 2 i / (res - 1).

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// The eight corners of the cell containing a point and their trilinear weights. The weights'
/// derivatives with respect to the point are computed when asked for ([`Cell::dweights`],
/// [`Cell::ddweights`]) from the point's place in the cell: most cells (the colour features' in
/// training) never need them, and a cell that carried them was three times the size, copied with
/// every sample.
#[derive(Debug, Clone, Copy)]
pub struct Cell {
    /// Flat voxel indices (times `channels` gives the first channel's offset).
    pub corners: [u32; 8],
    pub weights: [f32; 8],
    /// The point's place in the cell along each axis, in [0, 1].
    frac: [f32; 3],
    /// Cell units per world unit.
    scale: f32,
}

impl Cell {
    /// Per axis, the weight factors (1 - f, f) of the cell's low and high corner.
    #[inline]
    fn factors(&self) -> [[f32; 2]; 3] {
        self.frac.map(|f| [1.0 - f, f])
    }

    /// `f(weight factors, their derivatives)` per corner: per axis the corner's factor of its
    /// trilinear weight ((1 - f) or f) and that factor's derivative (-scale or +scale).
    #[inline]
    fn per_corner(&self, f: impl Fn([f32; 3], [f32; 3]) -> [f32; 3]) -> [[f32; 3]; 8] {
        let [wx, wy, wz] = self.factors();
        let s = [-self.scale, self.scale];
        std::array::from_fn(|c| {
            let (i, j, k) = (c & 1, (c >> 1) & 1, c >> 2);
            f([wx[i], wy[j], wz[k]], [s[i], s[j], s[k]])
        })
    }

    /// d weight / d x, per corner (world units).
    #[inline]
    pub fn dweights(&self) -> [[f32; 3]; 8] {
        self.per_corner(|w, s| [s[0] * w[1] * w[2], w[0] * s[1] * w[2], w[0] * w[1] * s[2]])
    }

    /// d^2 weight / (dx_a dx_b) per corner, for (a, b) = (0,1), (0,2), (1,2); the diagonal is zero
    /// for trilinear.
    #[inline]
    pub fn ddweights(&self) -> [[f32; 3]; 8] {
        self.per_corner(|w, s| [s[0] * s[1] * w[2], s[0] * w[1] * s[2], w[0] * s[1] * s[2]])
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Grid {
    pub res: usize,
    pub channels: usize,
    /// `res^3 * channels` values, x fastest, channels innermost.
    pub data: Vec<f32>,
}

impl Grid {
    pub fn new(res: usize, channels: usize, fill: impl Fn([f32; 3]) -> Vec<f32>) -> Self {
        let res = res.max(2);
        let mut data = Vec::with_capacity(res * res * res * channels);
        for k in 0..res {
            for j in 0..res {
                for i in 0..res {
                    let p = [i, j, k].map(|v| -1.0 + 2.0 * v as f32 / (res - 1) as f32);
                    let values = fill(p);
                    data.extend((0..channels).map(|c| values.get(c).copied().unwrap_or(0.0)));
                }
            }
        }
        Self { res, channels, data }
    }

    pub fn voxel_count(&self) -> usize {
        self.res * self.res * self.res
    }

    /// World position of voxel (i, j, k).
    pub fn voxel_position(&self, flat: usize) -> [f32; 3] {
        let r = self.res;
        let (i, j, k) = (flat % r, (flat / r) % r, flat / (r * r));
        [i, j, k].map(|v| -1.0 + 2.0 * v as f32 / (r - 1) as f32)
    }

    /// Size of a cell in world units.
    pub fn cell_size(&self) -> f32 {
        2.0 / (self.res - 1) as f32
    }

    /// The cell of `x` (clamped into the cube).
    pub fn cell(&self, x: &Vector3<f32>) -> Cell {
        let r = self.res;
        let scale = (r - 1) as f32 / 2.0;
        let mut base = [0usize; 3];
        let mut f = [0f32; 3];
        for a in 0..3 {
            let u = ((x[a] + 1.0) * scale).clamp(0.0, (r - 1) as f32);
            // u >= 0 here, so truncation is the floor (and, unlike `floor`, needs no libm call on
            // baseline x86-64).
            let i = (u as usize).min(r - 2);
            base[a] = i;
            f[a] = u - i as f32;
        }
        let mut cell = Cell { corners: [0; 8], weights: [0.0; 8], frac: f, scale };
        let [wx, wy, wz] = cell.factors();
        let first = base[0] + r * (base[1] + r * base[2]);
        for c in 0..8 {
            let (i, j, k) = (c & 1, (c >> 1) & 1, c >> 2);
            cell.corners[c] = (first + i + r * (j + r * k)) as u32;
            cell.weights[c] = wx[i] * wy[j] * wz[k];
        }
        cell
    }

    /// Interpolated value of channel `ch`.
    #[inline]
    pub fn value(&self, cell: &Cell, ch: usize) -> f32 {
        let mut v = 0.0;
        for c in 0..8 {
            v += cell.weights[c] * self.data[cell.corners[c] as usize * self.channels + ch];
        }
        v
    }

    /// Spatial gradient of channel `ch`.
    #[inline]
    pub fn gradient(&self, cell: &Cell, ch: usize) -> Vector3<f32> {
        let dweights = cell.dweights();
        let mut g = Vector3::zeros();
        for c in 0..8 {
            let v = self.data[cell.corners[c] as usize * self.channels + ch];
            g += Vector3::from(dweights[c]) * v;
        }
        g
    }

    /// Hessian of channel `ch` (symmetric, zero diagonal within a cell).
    pub fn hessian(&self, cell: &Cell, ch: usize) -> Matrix3<f32> {
        let ddweights = cell.ddweights();
        let mut h = [0f32; 3];
        for c in 0..8 {
            let v = self.data[cell.corners[c] as usize * self.channels + ch];
            for (hk, d) in h.iter_mut().zip(ddweights[c]) {
                *hk += d * v;
            }
        }
        Matrix3::new(0.0, h[0], h[1], h[0], 0.0, h[2], h[1], h[2], 0.0)
    }

    /// All channels interpolated into `out`.
    #[inline]
    pub fn values(&self, cell: &Cell, out: &mut [f32]) {
        out.iter_mut().for_each(|o| *o = 0.0);
        for c in 0..8 {
            let base = cell.corners[c] as usize * self.channels;
            let w = cell.weights[c];
            for (o, v) in out.iter_mut().zip(&self.data[base..base + self.channels]) {
                *o += w * v;
            }
        }
    }
}

/// Accumulates d loss / d voxel values for one grid. One per worker thread; the trainer sums them over
/// the voxels they touched.
///
/// The touched voxels are kept per block of [`GridGrad::BLOCK_VOXELS`] consecutive voxels, so that the
/// reduction over workers and the optimiser's sparse update can run on the blocks in parallel (each
/// block owns a disjoint slice of the grid) and visit nearby memory together.
#[derive(Debug, Clone)]
pub struct GridGrad {
    pub channels: usize,
    pub grad: Vec<f32>,
    /// Voxels written since the last `clear`, each once, by block: block b holds voxels in
    /// b * BLOCK_VOXELS .. (b + 1) * BLOCK_VOXELS.
    blocks: Vec<Vec<u32>>,
    stamp: Vec<bool>,
}

impl GridGrad {
    /// Voxels per block (a power of two): 64 blocks for a 64^3 grid, 512 for 128^3.
    pub const BLOCK_VOXELS: usize = 1 << Self::BLOCK_SHIFT;
    const BLOCK_SHIFT: u32 = 12;

    pub fn new(grid: &Grid) -> Self {
        let voxels = grid.voxel_count();
        Self {
            channels: grid.channels,
            grad: vec![0.0; grid.data.len()],
            blocks: vec![Vec::new(); voxels.div_ceil(Self::BLOCK_VOXELS)],
            stamp: vec![false; voxels],
        }
    }

    #[inline]
    fn touch(&mut self, voxel: u32) {
        let s = &mut self.stamp[voxel as usize];
        if !*s {
            *s = true;
            self.blocks[(voxel >> Self::BLOCK_SHIFT) as usize].push(voxel);
        }
    }

    /// The touched voxels, block by block.
    pub fn blocks(&self) -> &[Vec<u32>] {
        &self.blocks
    }

    /// The touched voxels, each once.
    pub fn touched(&self) -> impl Iterator<Item = u32> + '_ {
        self.blocks.iter().flatten().copied()
    }

    pub fn touched_count(&self) -> usize {
        self.blocks.iter().map(Vec::len).sum()
    }

    /// Backward of [`Grid::value`] and [`Grid::gradient`] of channel `ch`: `d_value` = dL/dvalue,
    /// `d_grad` = dL/d(spatial gradient).
    #[inline]
    pub fn add_value_and_gradient(&mut self, cell: &Cell, ch: usize, d_value: f32, d_grad: &Vector3<f32>) {
        let dweights = cell.dweights();
        for c in 0..8 {
            let dw = dweights[c];
            let g = d_value * cell.weights[c] + d_grad.x * dw[0] + d_grad.y * dw[1] + d_grad.z * dw[2];
            let v = cell.corners[c];
            self.touch(v);
            self.grad[v as usize * self.channels + ch] += g;
        }
    }

    /// Backward of [`Grid::values`]: `d_values` = dL/dvalues (all channels).
    #[inline]
    pub fn add_values(&mut self, cell: &Cell, d_values: &[f32]) {
        for c in 0..8 {
            let v = cell.corners[c];
            self.touch(v);
            let base = v as usize * self.channels;
            let w = cell.weights[c];
            for (g, d) in self.grad[base..base + self.channels].iter_mut().zip(d_values) {
                *g += w * d;
            }
        }
    }

    /// Adds the other accumulators' gradients, in their order (the per-thread reduction), block by
    /// block in parallel: the sums are the same, to the bit, as adding them one after another.
    pub fn merge_from_all(&mut self, others: &[&GridGrad]) {
        use rayon::prelude::*;
        let ch = self.channels;
        let block = Self::BLOCK_VOXELS;
        self.grad
            .par_chunks_mut(block * ch)
            .zip(self.stamp.par_chunks_mut(block))
            .zip(self.blocks.par_iter_mut())
            .enumerate()
            .for_each(|(b, ((grad, stamp), touched))| {
                let first = b * block;
                for other in others {
                    for &v in &other.blocks[b] {
                        let local = v as usize - first;
                        if !stamp[local] {
                            stamp[local] = true;
                            touched.push(v);
                        }
                        let (dst, src) = (&mut grad[local * ch..(local + 1) * ch], &other.grad[v as usize * ch..]);
                        for (d, s) in dst.iter_mut().zip(src) {
                            *d += s;
                        }
                    }
                }
            });
    }

    /// Calls `f(voxel, its gradient row)` on every touched voxel, blocks in parallel.
    pub fn for_each_touched(&mut self, f: impl Fn(u32, &mut [f32]) + Sync) {
        use rayon::prelude::*;
        let ch = self.channels;
        let block = Self::BLOCK_VOXELS;
        self.grad.par_chunks_mut(block * ch).zip(self.blocks.par_iter()).enumerate().for_each(
            |(b, (grad, touched))| {
                for &v in touched {
                    let local = v as usize - b * block;
                    f(v, &mut grad[local * ch..(local + 1) * ch]);
                }
            },
        );
    }

    /// Resets the touched entries to zero.
    pub fn clear(&mut self) {
        for touched in &mut self.blocks {
            for &v in touched.iter() {
                let base = v as usize * self.channels;
                self.grad[base..base + self.channels].iter_mut().for_each(|g| *g = 0.0);
                self.stamp[v as usize] = false;
            }
            touched.clear();
        }
    }
}

/// Spatial derivative of the interpolated features: d/dx sum_k w_k v_k(x) (for pose gradients).
pub fn values_spatial_grad(grid: &Grid, cell: &Cell, d_values: &[f32]) -> Vector3<f32> {
    let dweights = cell.dweights();
    let mut g = Vector3::zeros();
    for c in 0..8 {
        let base = cell.corners[c] as usize * grid.channels;
        let dot: f32 = grid.data[base..base + grid.channels].iter().zip(d_values).map(|(v, d)| v * d).sum();
        g += Vector3::from(dweights[c]) * dot;
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_grid(res: usize, channels: usize, seed: u64) -> Grid {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut g = Grid::new(res, channels, |_| vec![0.0; channels]);
        g.data.iter_mut().for_each(|v| *v = rng.random_range(-1.0..1.0));
        g
    }

    fn random_point(rng: &mut impl Rng) -> Vector3<f32> {
        Vector3::new(rng.random_range(-0.95..0.95), rng.random_range(-0.95..0.95), rng.random_range(-0.95..0.95))
    }

    #[test]
    fn reproduces_a_linear_function_exactly() {
        let g = Grid::new(9, 1, |p| vec![0.3 * p[0] - 0.7 * p[1] + 0.2 * p[2] + 0.1]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..100 {
            let x = random_point(&mut rng);
            let cell = g.cell(&x);
            assert!((g.value(&cell, 0) - (0.3 * x.x - 0.7 * x.y + 0.2 * x.z + 0.1)).abs() < 1e-5);
            assert!((g.gradient(&cell, 0) - Vector3::new(0.3, -0.7, 0.2)).norm() < 1e-4);
        }
    }

    /// Spatial gradient and Hessian against central differences of the interpolant (inside a cell).
    #[test]
    fn spatial_derivatives_match_finite_differences() {
        let g = random_grid(7, 1, 2);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let h = 1e-3_f32;
        for _ in 0..50 {
            let x = random_point(&mut rng);
            let cell = g.cell(&x);
            // Stay away from cell faces, where the interpolant has kinks.
            let u = (x.add_scalar(1.0)) * ((g.res - 1) as f32 / 2.0);
            if u.iter().any(|v| (v - v.round()).abs() < 0.05) {
                continue;
            }
            let grad = g.gradient(&cell, 0);
            let hess = g.hessian(&cell, 0);
            for a in 0..3 {
                let e = Vector3::ith(a, h);
                let fd = (g.value(&g.cell(&(x + e)), 0) - g.value(&g.cell(&(x - e)), 0)) / (2.0 * h);
                assert!((fd - grad[a]).abs() < 2e-2 * (1.0 + fd.abs()), "axis {a}: {fd} vs {}", grad[a]);
                let fd_grad = (g.gradient(&g.cell(&(x + e)), 0) - g.gradient(&g.cell(&(x - e)), 0)) / (2.0 * h);
                for b in 0..3 {
                    assert!((fd_grad[b] - hess[(a, b)]).abs() < 2e-2 * (1.0 + fd_grad[b].abs()), "H[{a},{b}]");
                }
            }
        }
    }

    /// Parameter gradients of L = a * value + b . gradient + c . values against finite differences.
    #[test]
    fn parameter_gradients_match_finite_differences() {
        let mut g = random_grid(5, 3, 4);
        let x = Vector3::new(0.13, -0.41, 0.27);
        let (a, b, c) = (0.7_f32, Vector3::new(-0.3_f32, 0.5, 0.9), [0.2_f32, -1.1, 0.4]);
        let loss = |g: &Grid| {
            let cell = g.cell(&x);
            let mut vals = [0.0; 3];
            g.values(&cell, &mut vals);
            f64::from(a * g.value(&cell, 0) + b.dot(&g.gradient(&cell, 0)))
                + vals.iter().zip(c).map(|(v, w)| f64::from(v * w)).sum::<f64>()
        };
        let mut grad = GridGrad::new(&g);
        let cell = g.cell(&x);
        grad.add_value_and_gradient(&cell, 0, a, &b);
        grad.add_values(&cell, &c);
        assert_eq!(grad.touched_count(), 8);
        for v in grad.touched().collect::<Vec<_>>() {
            for ch in 0..3 {
                let i = v as usize * 3 + ch;
                let orig = g.data[i];
                g.data[i] = orig + 1e-2;
                let up = loss(&g);
                g.data[i] = orig - 1e-2;
                let down = loss(&g);
                g.data[i] = orig;
                let fd = (up - down) / 2e-2;
                assert!((fd - f64::from(grad.grad[i])).abs() < 1e-3, "voxel {v} ch {ch}: {fd} vs {}", grad.grad[i]);
            }
        }
        // Spatial derivative of the feature term, against finite differences in x.
        let sg = values_spatial_grad(&g, &cell, &c);
        let feat = |x: Vector3<f32>| {
            let mut vals = [0.0; 3];
            g.values(&g.cell(&x), &mut vals);
            vals.iter().zip(c).map(|(v, w)| v * w).sum::<f32>()
        };
        for axis in 0..3 {
            let e = Vector3::ith(axis, 1e-3);
            let fd = (feat(x + e) - feat(x - e)) / 2e-3;
            assert!((fd - sg[axis]).abs() < 1e-2, "{fd} vs {}", sg[axis]);
        }
        grad.clear();
        assert!(grad.grad.iter().all(|v| *v == 0.0) && grad.touched_count() == 0);
    }

    /// The parallel reduction over workers gives every voxel the plain sum of the workers' gradients,
    /// lists the union of their touched voxels once, and clears back to zero.
    #[test]
    fn merging_sums_gradients_over_the_union_of_touched_voxels() {
        let g = random_grid(33, 2, 5); // 35937 voxels: several blocks, the last one partial
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut workers: Vec<GridGrad> = (0..3).map(|_| GridGrad::new(&g)).collect();
        for w in &mut workers {
            for _ in 0..500 {
                let cell = g.cell(&random_point(&mut rng));
                w.add_values(&cell, &[rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]);
            }
        }
        let mut expected = vec![0.0_f32; g.data.len()];
        let mut union = std::collections::BTreeSet::new();
        for w in &workers {
            w.touched().for_each(|v| {
                union.insert(v);
            });
            for (e, v) in expected.iter_mut().zip(&w.grad) {
                *e += v;
            }
        }
        let (first, rest) = workers.split_at_mut(1);
        let others: Vec<&GridGrad> = rest.iter().collect();
        first[0].merge_from_all(&others);
        let merged = &mut first[0];
        let listed: Vec<u32> = merged.touched().collect();
        assert_eq!(listed.len(), union.len(), "each touched voxel listed once");
        assert!(listed.iter().all(|v| union.contains(v)));
        for (i, (e, m)) in expected.iter().zip(&merged.grad).enumerate() {
            assert!((e - m).abs() <= 1e-6 * e.abs().max(1.0), "entry {i}: {m} vs {e}");
        }
        merged.clear();
        assert!(merged.grad.iter().all(|v| *v == 0.0) && merged.touched_count() == 0);
    }
}
