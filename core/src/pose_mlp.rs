//! The Pose MLP (METHOD.md, "Pose MLP"): frame index -> Gaussian Fourier features -> GELU MLP ->
//! a 4-DoF virtual-camera pose (axis-angle rotation and distance). Sharing one network across frames
//! lets a new frame start from its neighbours' poses. Forward and backward passes by hand.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr_normal::standard_normal;
use serde::{Deserialize, Serialize};

/// Sizes: reference 128 frequencies (sigma 10) -> 256 features -> 64 -> 64 -> 4.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct PoseMlpConfig {
    pub frequencies: usize,
    pub sigma: f32,
    pub hidden: [usize; 2],
    /// Two more outputs: the object centre's offset from the optical axis (the 6-DoF ablation, and
    /// the real-camera-only variant, where the object is not on the axis).
    #[serde(default)]
    pub six_dof: bool,
}

impl Default for PoseMlpConfig {
    fn default() -> Self {
        Self { frequencies: 128, sigma: 10.0, hidden: [64, 64], six_dof: false }
    }
}

/// A 4-DoF pose: the object's rotation (axis-angle, radians) and its distance along the optical axis;
/// with six DoF also the centre's offset (x / z, y / z) from the axis (zero otherwise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualPose {
    pub rotation: [f32; 3],
    pub distance: f32,
    pub offset: [f32; 2],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PoseMlp {
    pub config: PoseMlpConfig,
    /// Gaussian frequencies b_k (fixed, not trained).
    pub frequencies: Vec<f32>,
    /// Layer widths, input first.
    pub sizes: Vec<usize>,
    /// Per layer: weights (out x in, row-major), then biases.
    pub params: Vec<f32>,
    /// Distance = base_distance * exp(output 3): positive, and scale-free to learn.
    pub base_distance: f32,
    /// Frames in the sequence: the input is t = frame / (frames - 1) in [0, 1].
    pub frames: usize,
}

/// Forward activations for one frame, kept for the backward pass.
#[derive(Debug, Clone, Default)]
pub struct PoseScratch {
    /// Pre-activations (z) and activations (a) per layer; a[0] is the feature vector.
    z: Vec<Vec<f32>>,
    a: Vec<Vec<f32>>,
}

const GELU_C: f32 = 0.797_884_6; // sqrt(2 / pi)

fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + (GELU_C * (x + 0.044715 * x * x * x)).tanh())
}

fn gelu_grad(x: f32) -> f32 {
    let u = GELU_C * (x + 0.044715 * x * x * x);
    let t = u.tanh();
    0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * GELU_C * (1.0 + 3.0 * 0.044715 * x * x)
}

/// Minimal standard-normal sampling (Box-Muller), to avoid a dependency for this one use.
mod rand_distr_normal {
    use rand::Rng;
    pub fn standard_normal(rng: &mut impl Rng) -> f32 {
        let u1: f32 = rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
    }
}

impl PoseMlp {
    /// A network whose every frame starts at the identity rotation and `base_distance`.
    pub fn new(config: PoseMlpConfig, frames: usize, base_distance: f32, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let frequencies: Vec<f32> = (0..config.frequencies).map(|_| config.sigma * standard_normal(&mut rng)).collect();
        let outputs = if config.six_dof { 6 } else { 4 };
        let sizes = vec![2 * config.frequencies, config.hidden[0], config.hidden[1], outputs];
        let mut params = Vec::new();
        for (l, w) in sizes.windows(2).enumerate() {
            let (n_in, n_out) = (w[0], w[1]);
            // The output layer starts at zero, so the initial pose is the same for every frame.
            let bound = if l + 2 == sizes.len() { 0.0 } else { (6.0 / n_in as f32).sqrt() };
            params.extend(
                (0..n_in * n_out)
                    .map(|_| if bound > 0.0 { rand::Rng::random_range(&mut rng, -bound..bound) } else { 0.0 }),
            );
            params.extend(std::iter::repeat_n(0.0, n_out));
        }
        Self { config, frequencies, sizes, params, base_distance, frames }
    }

    fn input(&self, frame: usize) -> f32 {
        frame as f32 / (self.frames.max(2) - 1) as f32
    }

    /// The pose of `frame`, keeping activations in `s` for `backward`.
    pub fn forward(&self, frame: usize, s: &mut PoseScratch) -> VirtualPose {
        let t = self.input(frame);
        let two_pi = 2.0 * std::f32::consts::PI;
        let mut feat = Vec::with_capacity(2 * self.frequencies.len());
        feat.extend(self.frequencies.iter().map(|b| (two_pi * b * t).sin()));
        feat.extend(self.frequencies.iter().map(|b| (two_pi * b * t).cos()));
        s.z.clear();
        s.a.clear();
        s.a.push(feat);
        let layers = self.sizes.len() - 1;
        let mut p = 0;
        for l in 0..layers {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = self.params[p..p + n_in * n_out + n_out].split_at(n_in * n_out);
            let x = &s.a[l];
            let z: Vec<f32> = (0..n_out)
                .map(|o| b[o] + w[o * n_in..(o + 1) * n_in].iter().zip(x).map(|(a, b)| a * b).sum::<f32>())
                .collect();
            let a: Vec<f32> = if l + 1 == layers { z.clone() } else { z.iter().map(|v| gelu(*v)).collect() };
            s.z.push(z);
            s.a.push(a);
            p += n_in * n_out + n_out;
        }
        let out = &s.a[layers];
        let offset = if out.len() > 4 { [out[4], out[5]] } else { [0.0; 2] };
        VirtualPose { rotation: [out[0], out[1], out[2]], distance: self.base_distance * out[3].exp(), offset }
    }

    /// Adds d loss / d params into `grad`, given d loss / d rotation and d loss / d distance for the
    /// pose the last `forward` with `s` returned (and d loss / d offset, ignored with four DoF).
    pub fn backward(
        &self,
        s: &PoseScratch,
        d_rotation: [f32; 3],
        d_distance: f32,
        d_offset: [f32; 2],
        grad: &mut [f32],
    ) {
        let layers = self.sizes.len() - 1;
        let distance = self.base_distance * s.a[layers][3].exp();
        let mut delta = vec![d_rotation[0], d_rotation[1], d_rotation[2], d_distance * distance];
        if self.sizes[layers] > 4 {
            delta.extend(d_offset);
        }
        let mut p_end = self.params.len();
        for l in (0..layers).rev() {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let p = p_end - (n_in * n_out + n_out);
            let x = &s.a[l];
            let w = &self.params[p..p + n_in * n_out];
            let (gw, gb) = grad[p..p_end].split_at_mut(n_in * n_out);
            let mut below = vec![0.0f32; n_in];
            for o in 0..n_out {
                let d = delta[o];
                gb[o] += d;
                for i in 0..n_in {
                    gw[o * n_in + i] += d * x[i];
                    below[i] += d * w[o * n_in + i];
                }
            }
            if l > 0 {
                // Through the GELU of the layer below.
                for (i, b) in below.iter_mut().enumerate() {
                    *b *= gelu_grad(s.z[l - 1][i]);
                }
            }
            delta = below;
            p_end = p;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loss(pose: &VirtualPose) -> f32 {
        // Any smooth function of all the outputs.
        let [a, b, c] = pose.rotation;
        let [x, y] = pose.offset;
        (a - 0.3).powi(2) + 0.5 * (b + 0.2).powi(2) + a * c + (pose.distance - 0.45).powi(2) + x * y + 0.3 * x
    }

    fn d_loss(pose: &VirtualPose) -> ([f32; 3], f32, [f32; 2]) {
        let [a, b, c] = pose.rotation;
        let [x, y] = pose.offset;
        ([2.0 * (a - 0.3) + c, b + 0.2, a], 2.0 * (pose.distance - 0.45), [y + 0.3, x])
    }

    #[test]
    fn gelu_gradient_matches_finite_differences() {
        for x in [-3.0f32, -1.0, -0.2, 0.0, 0.4, 1.5, 3.0] {
            let fd = (gelu(x + 1e-3) - gelu(x - 1e-3)) / 2e-3;
            assert!((fd - gelu_grad(x)).abs() < 1e-3, "x {x}: {fd} vs {}", gelu_grad(x));
        }
    }

    #[test]
    fn a_fresh_network_gives_every_frame_the_same_pose() {
        let net = PoseMlp::new(PoseMlpConfig::default(), 100, 0.5, 1);
        let mut s = PoseScratch::default();
        let a = net.forward(3, &mut s);
        let b = net.forward(77, &mut s);
        assert_eq!(a, b);
        assert_eq!(a.rotation, [0.0; 3]);
        assert!((a.distance - 0.5).abs() < 1e-6);
    }

    #[test]
    fn parameter_gradients_match_finite_differences() {
        for six_dof in [false, true] {
            check_parameter_gradients(six_dof);
        }
    }

    fn check_parameter_gradients(six_dof: bool) {
        let mut net = PoseMlp::new(PoseMlpConfig { frequencies: 8, sigma: 2.0, hidden: [6, 5], six_dof }, 20, 0.5, 3);
        // Move the output layer off zero so every path carries gradient.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for p in net.params.iter_mut() {
            *p += 0.3 * rand::Rng::random_range(&mut rng, -1.0f32..1.0);
        }
        let mut s = PoseScratch::default();
        let frame = 7;
        let pose = net.forward(frame, &mut s);
        let (dr, dd, doff) = d_loss(&pose);
        let mut grad = vec![0.0; net.params.len()];
        net.backward(&s, dr, dd, doff, &mut grad);
        let eps = 1e-3;
        let mut checked = 0;
        for k in (0..net.params.len()).step_by(3) {
            let orig = net.params[k];
            net.params[k] = orig + eps;
            let lp = loss(&net.forward(frame, &mut s));
            net.params[k] = orig - eps;
            let lm = loss(&net.forward(frame, &mut s));
            net.params[k] = orig;
            let fd = (lp - lm) / (2.0 * eps);
            assert!((fd - grad[k]).abs() < 2e-3 * (1.0 + fd.abs()), "param {k}: fd {fd} vs {}", grad[k]);
            checked += 1;
        }
        assert!(checked > 30);
    }

    #[test]
    fn it_can_fit_a_smooth_trajectory() {
        // Gradient descent with Adam on 30 frames of a turning object.
        let mut net =
            PoseMlp::new(PoseMlpConfig { frequencies: 32, sigma: 2.0, hidden: [32, 32], six_dof: false }, 30, 0.5, 5);
        let target = |f: usize| ([0.05 * f as f32, 0.3 * (f as f32 * 0.2).sin(), 0.0], 0.5 + 0.002 * f as f32);
        let mut adam = crate::train::adam::Adam::new(net.params.len());
        let mut s = PoseScratch::default();
        let mut last = f32::INFINITY;
        for it in 0..600 {
            let mut grad = vec![0.0; net.params.len()];
            let mut total = 0.0;
            for f in 0..30 {
                let p = net.forward(f, &mut s);
                let (r, d) = target(f);
                let dr = [0, 1, 2].map(|k| 2.0 * (p.rotation[k] - r[k]) / 30.0);
                total += (0..3).map(|k| (p.rotation[k] - r[k]).powi(2)).sum::<f32>() + (p.distance - d).powi(2);
                net.backward(&s, dr, 2.0 * (p.distance - d) / 30.0, [0.0; 2], &mut grad);
            }
            adam.update(&mut net.params, &grad, 3e-3);
            if it == 599 {
                last = total / 30.0;
            }
        }
        assert!(last < 1e-4, "mean squared error {last}");
    }
}
