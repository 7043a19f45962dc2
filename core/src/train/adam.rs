//! Adam with a linear warm-up and cosine decay (the reference schedule), and its sparse variant for
//! voxel grids (only voxels that received a gradient this step are updated).

use serde::{Deserialize, Serialize};
use wide::f32x8;

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Schedule {
    pub warmup_steps: usize,
    pub total_steps: usize,
    /// Final learning rate as a fraction of the peak (reference: 0.05 for the fields).
    pub alpha: f32,
}

impl Schedule {
    /// Learning-rate multiplier at `step`.
    pub fn factor(&self, step: usize) -> f32 {
        if step < self.warmup_steps {
            return (step + 1) as f32 / self.warmup_steps as f32;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1);
        let progress = ((step - self.warmup_steps) as f32 / span as f32).min(1.0);
        let cosine = 0.5 * (1.0 + (std::f32::consts::PI * progress).cos());
        (1.0 - self.alpha) * cosine + self.alpha
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Adam {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// Steps taken per entry group (bias correction uses the global step count).
    pub step: u32,
}

impl Adam {
    pub fn new(len: usize) -> Self {
        Self { m: vec![0.0; len], v: vec![0.0; len], beta1: 0.9, beta2: 0.99, eps: 1e-15, step: 0 }
    }

    /// One dense update of all parameters.
    pub fn update(&mut self, params: &mut [f32], grad: &[f32], lr: f32) {
        let h = self.next_step(lr);
        adam_row(params, &mut self.m, &mut self.v, grad, &h);
    }

    /// Sparse update of the rows listed in `blocks` only (`row_len` parameters per row, e.g. a voxel's
    /// channels): block b lists rows of b * block_rows .. (b + 1) * block_rows, as
    /// [`GridGrad`](crate::field::grid::GridGrad) keeps them. The blocks own disjoint slices, so they
    /// are updated in parallel; each entry's update is the same as a serial pass's.
    pub fn update_blocks(
        &mut self,
        params: &mut [f32],
        grad: &[f32],
        blocks: &[Vec<u32>],
        block_rows: usize,
        row_len: usize,
        lr: f32,
    ) {
        use rayon::prelude::*;
        let h = self.next_step(lr);
        let chunk = block_rows * row_len;
        params
            .par_chunks_mut(chunk)
            .zip(self.m.par_chunks_mut(chunk))
            .zip(self.v.par_chunks_mut(chunk))
            .zip(grad.par_chunks(chunk))
            .zip(blocks.par_iter())
            .enumerate()
            .for_each(|(b, ((((params, m), v), grad), rows))| {
                let first = b * block_rows;
                for &r in rows {
                    let row = (r as usize - first) * row_len..(r as usize - first + 1) * row_len;
                    adam_row(&mut params[row.clone()], &mut m[row.clone()], &mut v[row.clone()], &grad[row], &h);
                }
            });
    }

    /// Counts a step and returns its constants (bias corrections from the global step count).
    fn next_step(&mut self, lr: f32) -> Step {
        self.step += 1;
        let t = self.step as i32;
        let (c1, c2) = (1.0 - self.beta1.powi(t), 1.0 - self.beta2.powi(t));
        Step { b1: self.beta1, b2: self.beta2, eps: self.eps, lr, c1, c2 }
    }
}

/// The constants of one Adam step.
struct Step {
    b1: f32,
    b2: f32,
    eps: f32,
    lr: f32,
    c1: f32,
    c2: f32,
}

/// Adam on one contiguous run of entries: eight at a time in SIMD lanes (a voxel's colour features
/// are one row of eight), the rest one by one. Both round exactly alike (IEEE sqrt and division).
fn adam_row(p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], h: &Step) {
    let (p8, p_rest) = p.as_chunks_mut::<8>();
    let (m8, m_rest) = m.as_chunks_mut::<8>();
    let (v8, v_rest) = v.as_chunks_mut::<8>();
    let (g8, g_rest) = g.as_chunks::<8>();
    let (b1, b2, eps) = (f32x8::splat(h.b1), f32x8::splat(h.b2), f32x8::splat(h.eps));
    let (a1, a2) = (f32x8::splat(1.0 - h.b1), f32x8::splat(1.0 - h.b2));
    let (lr, c1, c2) = (f32x8::splat(h.lr), f32x8::splat(h.c1), f32x8::splat(h.c2));
    for (((p, m), v), g) in p8.iter_mut().zip(m8).zip(v8).zip(g8) {
        let g = f32x8::new(*g);
        let mn = b1 * f32x8::new(*m) + a1 * g;
        let vn = b2 * f32x8::new(*v) + a2 * g * g;
        *m = mn.to_array();
        *v = vn.to_array();
        *p = (f32x8::new(*p) - lr * (mn / c1) / ((vn / c2).sqrt() + eps)).to_array();
    }
    for (((p, m), v), g) in p_rest.iter_mut().zip(m_rest).zip(v_rest).zip(g_rest) {
        *m = h.b1 * *m + (1.0 - h.b1) * g;
        *v = h.b2 * *v + (1.0 - h.b2) * g * g;
        *p -= h.lr * (*m / h.c1) / ((*v / h.c2).sqrt() + h.eps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_warms_up_then_decays_to_alpha() {
        let s = Schedule { warmup_steps: 10, total_steps: 110, alpha: 0.05 };
        assert!((s.factor(0) - 0.1).abs() < 1e-6 && (s.factor(9) - 1.0).abs() < 1e-6);
        assert!((s.factor(60) - 0.525).abs() < 1e-3);
        assert!((s.factor(110) - 0.05).abs() < 1e-6 && (s.factor(500) - 0.05).abs() < 1e-6);
    }

    #[test]
    fn adam_minimises_a_quadratic() {
        let mut p = vec![3.0_f32, -2.0];
        let mut adam = Adam::new(2);
        adam.eps = 1e-8;
        for _ in 0..2000 {
            let g = vec![2.0 * (p[0] - 1.0), 2.0 * (p[1] + 0.5)];
            adam.update(&mut p, &g, 0.01);
        }
        assert!((p[0] - 1.0).abs() < 1e-2 && (p[1] + 0.5).abs() < 1e-2, "{p:?}");
    }

    /// The block-parallel sparse update moves the listed rows exactly as a dense update of those rows
    /// would, and leaves every other row (and its moments) alone.
    #[test]
    fn sparse_block_update_matches_a_dense_one_on_the_listed_rows() {
        for row_len in [1, 3, 8, 11] {
            check_sparse_against_dense(row_len);
        }
    }

    fn check_sparse_against_dense(row_len: usize) {
        let (rows, block_rows) = (10, 4); // blocks of 4, 4 and 2 rows
        let listed: Vec<Vec<u32>> = vec![vec![2, 0], vec![], vec![9]];
        let grad: Vec<f32> = (0..rows * row_len).map(|i| ((i + 1) as f32 * 0.7).sin()).collect();
        let start: Vec<f32> = (0..rows * row_len).map(|i| i as f32 * 0.1).collect();
        let (mut sparse, mut dense) = (start.clone(), start.clone());
        let (mut a, mut b) = (Adam::new(sparse.len()), Adam::new(dense.len()));
        for _ in 0..3 {
            a.update_blocks(&mut sparse, &grad, &listed, block_rows, row_len, 0.05);
            b.update(&mut dense, &grad, 0.05);
        }
        for r in 0..rows {
            let on = listed.iter().flatten().any(|&l| l as usize == r);
            for i in r * row_len..(r + 1) * row_len {
                let want = if on { dense[i] } else { start[i] };
                assert_eq!(sparse[i], want, "row {r} entry {i}");
                assert_eq!(a.m[i] == 0.0, !on, "row {r}: moments moved only where listed");
            }
        }
    }
}
