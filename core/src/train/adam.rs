//! Adam with a linear warm-up and cosine decay (the reference schedule), and its sparse variant for
//! voxel grids (only voxels that received a gradient this step are updated).

use serde::{Deserialize, Serialize};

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
        self.step += 1;
        let (c1, c2) = self.corrections();
        for i in 0..params.len() {
            Self::update_one(
                &mut self.m[i],
                &mut self.v[i],
                &mut params[i],
                grad[i],
                lr,
                self.beta1,
                self.beta2,
                self.eps,
                c1,
                c2,
            );
        }
    }

    /// Update of the parameters in `rows` only (`row_len` parameters per row, e.g. a voxel's channels).
    pub fn update_rows(&mut self, params: &mut [f32], grad: &[f32], rows: &[u32], row_len: usize, lr: f32) {
        self.step += 1;
        let (c1, c2) = self.corrections();
        for &r in rows {
            let base = r as usize * row_len;
            for i in base..base + row_len {
                Self::update_one(
                    &mut self.m[i],
                    &mut self.v[i],
                    &mut params[i],
                    grad[i],
                    lr,
                    self.beta1,
                    self.beta2,
                    self.eps,
                    c1,
                    c2,
                );
            }
        }
    }

    fn corrections(&self) -> (f32, f32) {
        let t = self.step as i32;
        (1.0 - self.beta1.powi(t), 1.0 - self.beta2.powi(t))
    }

    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn update_one(
        m: &mut f32,
        v: &mut f32,
        p: &mut f32,
        g: f32,
        lr: f32,
        b1: f32,
        b2: f32,
        eps: f32,
        c1: f32,
        c2: f32,
    ) {
        *m = b1 * *m + (1.0 - b1) * g;
        *v = b2 * *v + (1.0 - b2) * g * g;
        *p -= lr * (*m / c1) / ((*v / c2).sqrt() + eps);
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
}
