//! A tiny fully connected network (ReLU hidden layers, sigmoid output) with a hand-written backward
//! pass. Per-sample calls reuse a caller-owned scratch, so the hot loop allocates nothing.

use rand::Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Mlp {
    /// Layer widths, input first: e.g. [14, 32, 32, 3].
    pub sizes: Vec<usize>,
    /// Per layer: weights (out x in, row-major) then biases (out).
    pub params: Vec<f32>,
}

/// Activations of one forward pass, kept for the backward pass.
#[derive(Debug, Clone)]
pub struct MlpScratch {
    /// Post-activation outputs of every layer, input included, concatenated.
    acts: Vec<f32>,
    offsets: Vec<usize>,
    delta: Vec<f32>,
    delta_next: Vec<f32>,
}

impl Mlp {
    /// He-uniform weights for ReLU layers, zero biases; the output bias starts at `output_bias`.
    pub fn new(sizes: &[usize], output_bias: f32, rng: &mut impl Rng) -> Self {
        let mut params = Vec::new();
        for (l, w) in sizes.windows(2).enumerate() {
            let (n_in, n_out) = (w[0], w[1]);
            let bound = (6.0 / n_in as f32).sqrt();
            params.extend((0..n_in * n_out).map(|_| rng.random_range(-bound..bound)));
            let last = l == sizes.len() - 2;
            params.extend((0..n_out).map(|_| if last { output_bias } else { 0.0 }));
        }
        Self { sizes: sizes.to_vec(), params }
    }

    pub fn input_size(&self) -> usize {
        self.sizes[0]
    }

    pub fn output_size(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    pub fn scratch(&self) -> MlpScratch {
        let mut offsets = vec![0];
        for s in &self.sizes {
            offsets.push(offsets[offsets.len() - 1] + s);
        }
        let widest = self.sizes.iter().copied().max().unwrap_or(0);
        MlpScratch {
            acts: vec![0.0; offsets[offsets.len() - 1]],
            offsets,
            delta: vec![0.0; widest],
            delta_next: vec![0.0; widest],
        }
    }

    /// Forward pass; the output (after the sigmoid) is returned from the scratch.
    pub fn forward<'s>(&self, input: &[f32], s: &'s mut MlpScratch) -> &'s [f32] {
        let layers = self.sizes.len() - 1;
        s.acts[..self.sizes[0]].copy_from_slice(&input[..self.sizes[0]]);
        let mut p = 0;
        for l in 0..layers {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (head, tail) = s.acts.split_at_mut(s.offsets[l + 1]);
            let x = &head[s.offsets[l]..];
            let y = &mut tail[..n_out];
            let (w, b) = self.params[p..p + n_in * n_out + n_out].split_at(n_in * n_out);
            for (o, yo) in y.iter_mut().enumerate() {
                let row = &w[o * n_in..(o + 1) * n_in];
                let z = b[o] + dot(row, x);
                *yo = if l + 1 == layers { sigmoid(z) } else { z.max(0.0) };
            }
            p += n_in * n_out + n_out;
        }
        &s.acts[s.offsets[layers]..s.offsets[layers + 1]]
    }

    /// Backward pass of the last `forward` with this scratch: adds dL/dparams into `grad` and writes
    /// dL/dinput into `d_input`.
    pub fn backward(&self, s: &mut MlpScratch, d_output: &[f32], grad: &mut [f32], d_input: &mut [f32]) {
        let layers = self.sizes.len() - 1;
        let out = &s.acts[s.offsets[layers]..s.offsets[layers + 1]];
        for (o, (d, y)) in d_output.iter().zip(out).enumerate() {
            s.delta[o] = d * y * (1.0 - y); // through the sigmoid
        }
        let mut p_end = self.params.len();
        for l in (0..layers).rev() {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let p = p_end - (n_in * n_out + n_out);
            let x = &s.acts[s.offsets[l]..s.offsets[l + 1]];
            let (gw, gb) = grad[p..p_end].split_at_mut(n_in * n_out);
            let w = &self.params[p..p + n_in * n_out];
            s.delta_next[..n_in].iter_mut().for_each(|v| *v = 0.0);
            for o in 0..n_out {
                let d = s.delta[o];
                if d == 0.0 {
                    continue;
                }
                gb[o] += d;
                let row_g = &mut gw[o * n_in..(o + 1) * n_in];
                let row_w = &w[o * n_in..(o + 1) * n_in];
                // Zipped slices of one length: no bounds checks, so the loop vectorises.
                for ((g, &xi), (dn, &wi)) in row_g.iter_mut().zip(x).zip(s.delta_next[..n_in].iter_mut().zip(row_w)) {
                    *g += d * xi;
                    *dn += d * wi;
                }
            }
            // Through the ReLU of the layer below (the input layer has none).
            for i in 0..n_in {
                let keep = l == 0 || x[i] > 0.0;
                s.delta[i] = if keep { s.delta_next[i] } else { 0.0 };
            }
            p_end = p;
        }
        d_input[..self.sizes[0]].copy_from_slice(&s.delta[..self.sizes[0]]);
    }
}

/// Dot product with eight independent partial sums: a single running sum is a dependency chain
/// the compiler may not reorder, eight of them fill the SIMD lanes. This is the colour MLP's
/// innermost loop, the largest share of a training step.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let (a_chunks, a_rest) = a.as_chunks::<8>();
    let (b_chunks, b_rest) = b[..a.len()].as_chunks::<8>();
    let mut acc = [0.0_f32; 8];
    for (x, y) in a_chunks.iter().zip(b_chunks) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let rest: f32 = a_rest.iter().zip(b_rest).map(|(x, y)| x * y).sum();
    (acc[0] + acc[4]) + (acc[1] + acc[5]) + (acc[2] + acc[6]) + (acc[3] + acc[7]) + rest
}

#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut mlp = Mlp::new(&[5, 7, 6, 3], 0.1, &mut rng);
        let input = [0.3_f32, -0.8, 0.5, 0.9, -0.2];
        let weights = [0.7_f32, -1.3, 0.4]; // L = weights . output
        let loss = |m: &Mlp, x: &[f32]| -> f64 {
            let mut s = m.scratch();
            m.forward(x, &mut s).iter().zip(weights).map(|(y, w)| f64::from(y * w)).sum()
        };
        let mut s = mlp.scratch();
        mlp.forward(&input, &mut s);
        let mut grad = vec![0.0; mlp.params.len()];
        let mut d_input = [0.0; 5];
        mlp.backward(&mut s, &weights, &mut grad, &mut d_input);
        let h = 1e-3;
        for i in 0..mlp.params.len() {
            let orig = mlp.params[i];
            mlp.params[i] = orig + h;
            let up = loss(&mlp, &input);
            mlp.params[i] = orig - h;
            let down = loss(&mlp, &input);
            mlp.params[i] = orig;
            let fd = (up - down) / (2.0 * f64::from(h));
            assert!((fd - f64::from(grad[i])).abs() < 2e-3, "param {i}: {fd} vs {}", grad[i]);
        }
        for i in 0..5 {
            let mut x = input;
            x[i] += h;
            let up = loss(&mlp, &x);
            x[i] -= 2.0 * h;
            let down = loss(&mlp, &x);
            let fd = (up - down) / (2.0 * f64::from(h));
            assert!((fd - f64::from(d_input[i])).abs() < 2e-3, "input {i}: {fd} vs {}", d_input[i]);
        }
    }
}
