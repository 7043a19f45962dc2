//! A tiny fully connected network (ReLU hidden layers, sigmoid output) with a hand-written backward
//! pass. Per-sample calls reuse a caller-owned scratch, so the hot loop allocates nothing; batched
//! calls (all samples of a ray at once) keep the samples side by side, so that every inner loop
//! runs over eight samples and fills the SIMD lanes at any layer width (here 14 -> 32 -> 3).

use rand::Rng;
use serde::{Deserialize, Serialize};
use wide::f32x8;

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

/// Samples a batch computes at once: its buffers are padded to a multiple of this.
const LANES: usize = 8;

/// Activations of one batched forward pass, kept for its backward pass. Every buffer is feature-major
/// (value f of sample j at `f * stride + j`), so each inner loop runs over eight samples at once with
/// no horizontal sums, whatever the layer widths.
#[derive(Debug, Clone, Default)]
pub struct MlpBatch {
    /// The batch's sample count rounded up to a multiple of `LANES`; the padding samples are zeros
    /// and get no gradient.
    stride: usize,
    /// Layer widths, input first (the network's `sizes`).
    widths: Vec<usize>,
    /// Post-activation outputs of every layer, input first.
    acts: Vec<Vec<f32>>,
    /// dL/d(pre-activation) of the layer being back-propagated; before `backward_batch` the caller
    /// writes dL/doutput here, after it holds dL/dinput.
    delta: Vec<f32>,
    delta_below: Vec<f32>,
}

impl MlpBatch {
    /// Buffers for `rows` samples; they grow to the largest batch seen, then stay.
    pub fn resize(&mut self, mlp: &Mlp, rows: usize) {
        self.stride = rows.div_ceil(LANES) * LANES;
        self.widths.clone_from(&mlp.sizes);
        self.acts.resize(mlp.sizes.len(), Vec::new());
        for (a, &width) in self.acts.iter_mut().zip(&mlp.sizes) {
            a.resize(width * self.stride, 0.0);
        }
        let widest = mlp.sizes.iter().copied().max().unwrap_or(0) * self.stride;
        self.delta.resize(widest, 0.0);
        self.delta_below.resize(widest, 0.0);
        // Padding samples: zero input (finite activations) and zero dL/doutput (no gradient).
        let (n_in, n_out) = (self.widths[0], self.widths[self.widths.len() - 1]);
        for f in 0..n_in {
            self.acts[0][f * self.stride + rows..(f + 1) * self.stride].fill(0.0);
        }
        for o in 0..n_out {
            self.delta[o * self.stride + rows..(o + 1) * self.stride].fill(0.0);
        }
    }

    /// Sets sample `j`'s input, before `forward_batch`.
    pub fn set_input(&mut self, j: usize, input: &[f32]) {
        for (f, &v) in input.iter().enumerate().take(self.widths[0]) {
            self.acts[0][f * self.stride + j] = v;
        }
    }

    /// Output `k` of sample `j` after `forward_batch`.
    pub fn output(&self, j: usize, k: usize) -> f32 {
        self.acts[self.widths.len() - 1][k * self.stride + j]
    }

    /// Sets sample `j`'s dL/doutput, before `backward_batch`.
    pub fn set_d_output(&mut self, j: usize, d_output: &[f32]) {
        let n_out = self.widths[self.widths.len() - 1];
        for (k, &v) in d_output.iter().enumerate().take(n_out) {
            self.delta[k * self.stride + j] = v;
        }
    }

    /// dL/dinput `f` of sample `j` after `backward_batch`.
    pub fn d_input(&self, j: usize, f: usize) -> f32 {
        self.delta[f * self.stride + j]
    }
}

impl Mlp {
    /// Forward pass of the batch's inputs, layer by layer: y_o = b_o + sum_i W_oi x_i, eight samples
    /// of it at a time in registers.
    pub fn forward_batch(&self, s: &mut MlpBatch) {
        let layers = self.sizes.len() - 1;
        let stride = s.stride;
        let mut p = 0;
        for l in 0..layers {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = self.params[p..p + n_in * n_out + n_out].split_at(n_in * n_out);
            let (below, above) = s.acts.split_at_mut(l + 1);
            let x = &below[l][..n_in * stride];
            let last = l + 1 == layers;
            for ((y_o, w_o), &b_o) in
                above[0][..n_out * stride].chunks_exact_mut(stride).zip(w.chunks_exact(n_in)).zip(b)
            {
                combine_rows(y_o, b_o, n_in, |i| w_o[i], |i| &x[i * stride..(i + 1) * stride]);
                for y in y_o.iter_mut() {
                    *y = if last { sigmoid(*y) } else { y.max(0.0) };
                }
            }
            p += n_in * n_out + n_out;
        }
    }

    /// Backward pass of the last `forward_batch`, from the dL/doutput set with `set_d_output`: adds
    /// dL/dparams into `grad`; dL/dinput is then read with `d_input`.
    pub fn backward_batch(&self, s: &mut MlpBatch, grad: &mut [f32]) {
        let layers = self.sizes.len() - 1;
        let stride = s.stride;
        let n_last = self.output_size();
        for (d, y) in s.delta[..n_last * stride].iter_mut().zip(&s.acts[layers][..n_last * stride]) {
            *d *= y * (1.0 - y); // through the sigmoid (padding samples have d = 0)
        }
        let mut p_end = self.params.len();
        for l in (0..layers).rev() {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let p = p_end - (n_in * n_out + n_out);
            let w = &self.params[p..p + n_in * n_out];
            let (gw, gb) = grad[p..p_end].split_at_mut(n_in * n_out);
            let x = &s.acts[l][..n_in * stride];
            let delta = &s.delta[..n_out * stride];
            // dL/dW_oi = sum_j delta_oj x_ij, dL/db_o = sum_j delta_oj.
            for ((d_o, gw_o), gb_o) in delta.chunks_exact(stride).zip(gw.chunks_exact_mut(n_in)).zip(gb.iter_mut()) {
                *gb_o += lanes_sum(d_o);
                add_row_dots(gw_o, d_o, x, stride);
            }
            // dL/dx_i = sum_o W_oi delta_o, through the ReLU of the layer below (the input has none).
            let below = &mut s.delta_below[..n_in * stride];
            for (i, (dx_i, x_i)) in below.chunks_exact_mut(stride).zip(x.chunks_exact(stride)).enumerate() {
                combine_rows(dx_i, 0.0, n_out, |o| w[o * n_in + i], |o| &delta[o * stride..(o + 1) * stride]);
                if l > 0 {
                    // A lane mask, not a branch per sample: dx where x > 0, else 0.
                    for (dx, xk) in dx_i.as_chunks_mut::<LANES>().0.iter_mut().zip(x_i.as_chunks::<LANES>().0) {
                        *dx = (f32x8::new(*dx) & f32x8::new(*xk).simd_gt(f32x8::ZERO)).to_array();
                    }
                }
            }
            std::mem::swap(&mut s.delta, &mut s.delta_below);
            p_end = p;
        }
    }
}

/// Chunks of `LANES` samples summed side by side: independent chains that hide the add latency.
const BLOCK: usize = 4;

/// `out = init + sum_t coeff(t) row(t)` over feature rows (lengths multiples of `LANES`).
#[inline]
fn combine_rows<'r>(
    out: &mut [f32],
    init: f32,
    terms: usize,
    coeff: impl Fn(usize) -> f32,
    row: impl Fn(usize) -> &'r [f32],
) {
    let chunks = out.len() / LANES;
    let mut c0 = 0;
    while c0 + BLOCK <= chunks {
        combine_block::<BLOCK>(out, c0, init, terms, &coeff, &row);
        c0 += BLOCK;
    }
    for c in c0..chunks {
        combine_block::<1>(out, c, init, terms, &coeff, &row);
    }
}

/// `combine_rows` on chunks `c0 .. c0 + B`, their sums in registers.
#[inline(always)]
fn combine_block<'r, const B: usize>(
    out: &mut [f32],
    c0: usize,
    init: f32,
    terms: usize,
    coeff: &impl Fn(usize) -> f32,
    row: &impl Fn(usize) -> &'r [f32],
) {
    let span = c0 * LANES..(c0 + B) * LANES;
    let mut acc = [f32x8::splat(init); B];
    for t in 0..terms {
        let c = f32x8::splat(coeff(t));
        for (a, x) in acc.iter_mut().zip(row(t)[span.clone()].as_chunks::<LANES>().0) {
            *a += f32x8::new(*x) * c;
        }
    }
    for (a, o) in acc.iter().zip(out[span].as_chunks_mut::<LANES>().0) {
        *o = a.to_array();
    }
}

/// Sum of a feature row (length a multiple of `LANES`): a plain `sum()` is one serial chain.
#[inline]
fn lanes_sum(a: &[f32]) -> f32 {
    a.as_chunks::<LANES>().0.iter().fold(f32x8::ZERO, |s, x| s + f32x8::new(*x)).reduce_add()
}

/// `g_i += d . x_i` for every feature row x_i of `x` (rows of `stride`, a multiple of `LANES`):
/// `BLOCK` rows at a time, so each chunk of `d` is loaded once for them and their sums run as
/// independent chains.
#[inline]
fn add_row_dots(g: &mut [f32], d: &[f32], x: &[f32], stride: usize) {
    let mut i0 = 0;
    while i0 + BLOCK <= g.len() {
        add_block_dots::<BLOCK>(&mut g[i0..i0 + BLOCK], d, &x[i0 * stride..(i0 + BLOCK) * stride]);
        i0 += BLOCK;
    }
    for i in i0..g.len() {
        add_block_dots::<1>(&mut g[i..=i], d, &x[i * stride..(i + 1) * stride]);
    }
}

/// `add_row_dots` on `B` consecutive rows, their partial sums in registers.
#[inline(always)]
fn add_block_dots<const B: usize>(g: &mut [f32], d: &[f32], x: &[f32]) {
    let d = d.as_chunks::<LANES>().0;
    let rows: [&[[f32; LANES]]; B] = std::array::from_fn(|k| &x.as_chunks::<LANES>().0[k * d.len()..(k + 1) * d.len()]);
    let mut acc = [f32x8::ZERO; B];
    for (c, dc) in d.iter().enumerate() {
        let dc = f32x8::new(*dc);
        for (a, row) in acc.iter_mut().zip(&rows) {
            *a += dc * f32x8::new(row[c]);
        }
    }
    for (gk, a) in g.iter_mut().zip(acc) {
        *gk += a.reduce_add();
    }
}

/// Dot product with eight independent partial sums: a single running sum is a dependency chain
/// the compiler may not reorder, eight of them fill the SIMD lanes. The per-sample passes' innermost
/// loop (texture baking, surface colours; training runs the batched passes).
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

    /// The batched passes against central differences, and against the per-sample passes.
    #[test]
    fn batched_gradients_match_finite_differences_and_the_per_sample_passes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let mut mlp = Mlp::new(&[6, 9, 7, 3], 0.1, &mut rng);
        let inputs: Vec<[f32; 6]> =
            (0..7).map(|j| std::array::from_fn(|i| ((j * 6 + i) as f32 * 0.61 + 0.3).sin())).collect();
        let weights = |j: usize| [0.7_f32 - 0.1 * j as f32, -1.3, 0.4 + 0.2 * j as f32];
        let loss = |m: &Mlp, x: &[[f32; 6]]| -> f64 {
            let mut s = MlpBatch::default();
            s.resize(m, x.len());
            x.iter().enumerate().for_each(|(j, xj)| s.set_input(j, xj));
            m.forward_batch(&mut s);
            (0..x.len()).map(|j| (0..3).map(|k| f64::from(s.output(j, k) * weights(j)[k])).sum::<f64>()).sum()
        };
        let mut s = MlpBatch::default();
        s.resize(&mlp, inputs.len());
        inputs.iter().enumerate().for_each(|(j, xj)| s.set_input(j, xj));
        mlp.forward_batch(&mut s);
        let mut one = mlp.scratch();
        let mut grad_one = vec![0.0; mlp.params.len()];
        let mut d_in_one = vec![[0.0_f32; 6]; inputs.len()];
        for (j, xj) in inputs.iter().enumerate() {
            let y = mlp.forward(xj, &mut one).to_vec();
            for (a, b) in y.iter().zip((0..3).map(|k| s.output(j, k))) {
                assert!((a - b).abs() < 1e-5, "sample {j}: output {a} vs batched {b}");
            }
            mlp.backward(&mut one, &weights(j), &mut grad_one, &mut d_in_one[j]);
            s.set_d_output(j, &weights(j));
        }
        let mut grad = vec![0.0; mlp.params.len()];
        mlp.backward_batch(&mut s, &mut grad);
        for (i, (a, b)) in grad.iter().zip(&grad_one).enumerate() {
            assert!((a - b).abs() < 1e-4, "param {i}: batched {a} vs per sample {b}");
        }
        for (j, d) in d_in_one.iter().enumerate() {
            for (a, b) in (0..6).map(|i| s.d_input(j, i)).zip(d) {
                assert!((a - b).abs() < 1e-5, "sample {j}: dL/dinput batched {a} vs per sample {b}");
            }
        }
        // Seven samples put some hidden unit near its ReLU kink, where a step across it spoils the
        // difference on that side: one of the two one-sided differences must agree.
        let h = 1e-3;
        let base = loss(&mlp, &inputs);
        let agrees = |up: f64, down: f64, a: f32| {
            let a = f64::from(a);
            let tol = 0.01 * a.abs() + 3e-3;
            ((up - base) / f64::from(h) - a).abs() < tol || ((base - down) / f64::from(h) - a).abs() < tol
        };
        for i in 0..mlp.params.len() {
            let orig = mlp.params[i];
            mlp.params[i] = orig + h;
            let up = loss(&mlp, &inputs);
            mlp.params[i] = orig - h;
            let down = loss(&mlp, &inputs);
            mlp.params[i] = orig;
            assert!(agrees(up, down, grad[i]), "param {i}: {up} / {down} around {base} vs {}", grad[i]);
        }
        for j in 0..inputs.len() {
            for i in 0..6 {
                let mut x = inputs.clone();
                x[j][i] += h;
                let up = loss(&mlp, &x);
                x[j][i] -= 2.0 * h;
                let down = loss(&mlp, &x);
                let a = s.d_input(j, i);
                assert!(agrees(up, down, a), "sample {j} input {i}: {up} / {down} around {base} vs {a}");
            }
        }
    }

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
