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
        self.step_entries(params, grad, lr, std::iter::once(0..params.len()));
    }

    /// Update of the parameters in `rows` only (`row_len` parameters per row, e.g. a voxel's channels).
    pub fn update_rows(&mut self, params: &mut [f32], grad: &[f32], rows: &[u32], row_len: usize, lr: f32) {
        let ranges = rows.iter().map(|&r| r as usize * row_len..(r as usize + 1) * row_len);
        self.step_entries(params, grad, lr, ranges);
    }

    fn step_entries(
        &mut self,
        params: &mut [f32],
        grad: &[f32],
        lr: f32,
        ranges: impl Iterator<Item = std::ops::Range<usize>>,
    ) {
        self.step += 1;
        let (c1, c2) = self.corrections();
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        for range in ranges {
            for i in range {
                let g = grad[i];
                let m = &mut self.m[i];
                let v = &mut self.v[i];
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                params[i] -= lr * (*m / c1) / ((*v / c2).sqrt() + eps);
            }
        }
    }

    fn corrections(&self) -> (f32, f32) {
        let t = self.step as i32;
        (1.0 - self.beta1.powi(t), 1.0 - self.beta2.powi(t))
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
