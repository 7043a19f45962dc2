//! Gaussian mixture colour models (full covariance, RGB in 0..1), fitted by k-means++ seeding and a few
//! EM rounds: the appearance models of GrabCut.

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone)]
struct Component {
    weight: f64,
    mean: Vector3<f64>,
    inv_cov: Matrix3<f64>,
    /// log(weight) - 0.5 log det(2 pi cov)
    log_norm: f64,
}

#[derive(Debug, Clone)]
pub struct Gmm {
    components: Vec<Component>,
}

/// Components a mixture has at most (more are asked for in vain).
pub const MAX_COMPONENTS: usize = 16;

/// Samples the model is fitted on, at most (drawn evenly from the input).
const MAX_SAMPLES: usize = 20_000;

fn to_vec(c: [u8; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2])) / 255.0
}

impl Gmm {
    /// Fits `k` components to the colours. None when there are no colours.
    pub fn fit(colours: &[[u8; 3]], k: usize, seed: u64) -> Option<Self> {
        if colours.is_empty() {
            return None;
        }
        let stride = colours.len().div_ceil(MAX_SAMPLES).max(1);
        let x: Vec<Vector3<f64>> = colours.iter().step_by(stride).map(|c| to_vec(*c)).collect();
        let k = k.clamp(1, x.len().min(MAX_COMPONENTS));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // k-means++ seeding.
        let mut means = vec![x[rng.random_range(0..x.len())]];
        let mut d2: Vec<f64> = x.iter().map(|p| (p - means[0]).norm_squared()).collect();
        while means.len() < k {
            let total: f64 = d2.iter().sum();
            if total <= 1e-12 {
                break;
            }
            let mut r = rng.random::<f64>() * total;
            let mut pick = x.len() - 1;
            for (i, d) in d2.iter().enumerate() {
                r -= d;
                if r <= 0.0 {
                    pick = i;
                    break;
                }
            }
            means.push(x[pick]);
            for (i, p) in x.iter().enumerate() {
                d2[i] = d2[i].min((p - x[pick]).norm_squared());
            }
        }
        // Hard assignments (k-means rounds), then Gaussians from the clusters.
        let mut label = vec![0usize; x.len()];
        for _ in 0..5 {
            for (i, p) in x.iter().enumerate() {
                let mut best = (f64::INFINITY, 0);
                for (j, m) in means.iter().enumerate() {
                    let d = (p - m).norm_squared();
                    if d < best.0 {
                        best = (d, j);
                    }
                }
                label[i] = best.1;
            }
            let mut sums = vec![(Vector3::zeros(), 0usize); means.len()];
            for (p, &l) in x.iter().zip(&label) {
                sums[l].0 += p;
                sums[l].1 += 1;
            }
            for (m, (s, n)) in means.iter_mut().zip(sums) {
                if n > 0 {
                    *m = s / n as f64;
                }
            }
        }
        let mut scatter = vec![(Matrix3::zeros(), 0usize); means.len()];
        for (p, &l) in x.iter().zip(&label) {
            let d = p - means[l];
            scatter[l].0 += d * d.transpose();
            scatter[l].1 += 1;
        }
        let mut components = Vec::new();
        for (mean, (cov, members)) in means.iter().zip(scatter) {
            if members == 0 {
                continue;
            }
            // Regularised: sensor noise and JPEG keep real colours from being exactly degenerate.
            let cov = cov / members as f64 + Matrix3::identity() * 1e-4;
            let weight = members as f64 / x.len() as f64;
            let Some(inv_cov) = cov.try_inverse() else { continue };
            let det = cov.determinant().max(1e-30);
            let log_norm = weight.ln() - 0.5 * ((2.0 * std::f64::consts::PI).powi(3) * det).ln();
            components.push(Component { weight, mean: *mean, inv_cov, log_norm });
        }
        (!components.is_empty()).then_some(Self { components })
    }

    /// Log-likelihood of a colour under the mixture.
    pub fn log_likelihood(&self, c: [u8; 3]) -> f64 {
        let x = to_vec(c);
        let term = |k: &Component| {
            let d = x - k.mean;
            k.log_norm - 0.5 * (d.transpose() * k.inv_cov * d)[0]
        };
        // Called for every pixel of a cut: the terms stay on the stack.
        let mut terms = [0.0f64; MAX_COMPONENTS];
        for (t, k) in terms.iter_mut().zip(&self.components) {
            *t = term(k);
        }
        let terms = &terms[..self.components.len()];
        let m = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        m + terms.iter().map(|t| (t - m).exp()).sum::<f64>().ln()
    }

    pub fn components(&self) -> usize {
        self.components.len()
    }

    /// Total weight (1 up to rounding): for tests.
    pub fn total_weight(&self) -> f64 {
        self.components.iter().map(|c| c.weight).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_colour_populations_are_told_apart() {
        let mut yellow = Vec::new();
        let mut grey = Vec::new();
        for i in 0..500u32 {
            let n = (i % 7) as u8;
            yellow.push([220 + n, 200 - n, 30 + n]);
            grey.push([140 + n, 150 + n, 145 - n]);
            grey.push([200 - n, 150 + n, 170]);
        }
        let fy = Gmm::fit(&yellow, 3, 0).expect("model");
        let fg = Gmm::fit(&grey, 3, 0).expect("model");
        assert!((fy.total_weight() - 1.0).abs() < 1e-9);
        assert!(fy.log_likelihood([222, 198, 32]) > fg.log_likelihood([222, 198, 32]));
        assert!(fg.log_likelihood([142, 152, 143]) > fy.log_likelihood([142, 152, 143]));
        assert!(fg.log_likelihood([198, 152, 170]) > fy.log_likelihood([198, 152, 170]));
    }

    #[test]
    fn no_colours_no_model() {
        assert!(Gmm::fit(&[], 5, 0).is_none());
    }
}
