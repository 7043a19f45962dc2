//! NeuS volume rendering along one ray (Wang et al. 2021, Eq. 13): discrete opacity from the SDF at the
//! two ends of each section, alpha compositing, and the exact backward pass.
//!
//! alpha_i = clip((Phi(d_i^-) - Phi(d_i^+) + eps) / (Phi(d_i^-) + eps), 0, 1), Phi(x) = sigmoid(s x),
//! d^-/+ = d_i -/+ cos_i * delta_i / 2 with cos the annealed ray-normal cosine;
//! w_i = alpha_i prod_{j<i} (1 - alpha_j); colour = sum w_i c_i; opacity = sum w_i.

use crate::field::mlp::sigmoid;

const EPS: f32 = 1e-5;

/// What the field says at one sample of a ray.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sample {
    pub sdf: f32,
    /// dot(ray direction, SDF gradient): negative where the ray enters the surface.
    pub cos: f32,
    /// Length of the section this sample stands for.
    pub delta: f32,
    pub rgb: [f32; 3],
    /// A loss's direct gradient with respect to this sample's weight (the match loss, a weighted sum
    /// of per-sample reprojection errors); zero for colour and mask alone.
    pub d_weight: f32,
}

/// Per-sample values kept from the forward pass.
#[derive(Debug, Clone, Copy, Default)]
pub struct SampleState {
    pub alpha: f32,
    /// Transmittance before this sample.
    pub transmittance: f32,
    pub weight: f32,
    prev_cdf: f32,
    next_cdf: f32,
    prev_sdf: f32,
    next_sdf: f32,
    clipped: bool,
}

/// Gradients reaching one sample.
#[derive(Debug, Clone, Copy, Default)]
pub struct SampleGrad {
    pub sdf: f32,
    pub cos: f32,
    pub rgb: [f32; 3],
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RayOutput {
    pub rgb: [f32; 3],
    pub opacity: f32,
}

/// The cosine NeuS uses: annealed from "half-transparent" (|cos| / 2 + 1/2) to the true cosine as
/// `anneal` goes 0 -> 1, never positive (a section always counts as entering).
#[inline]
pub fn annealed_cos(cos: f32, anneal: f32) -> (f32, f32) {
    let a = (-cos * 0.5 + 0.5).max(0.0);
    let b = (-cos).max(0.0);
    let value = -(a * (1.0 - anneal) + b * anneal);
    let dvalue =
        (if -cos * 0.5 + 0.5 > 0.0 { 0.5 * (1.0 - anneal) } else { 0.0 }) + if cos < 0.0 { anneal } else { 0.0 };
    (value, dvalue)
}

/// The opacity of one section (`alpha_i` above) from its SDF, cosine and length alone: what tells,
/// before any colour is evaluated, where a ray's transmittance runs out (`composite` computes the
/// same value).
#[inline]
pub fn section_alpha(sdf: f32, cos: f32, delta: f32, inv_s: f32, anneal: f32) -> f32 {
    section(sdf, cos, delta, inv_s, anneal).alpha
}

/// One section's opacity and the values its backward pass needs (weight and transmittance are the
/// caller's).
#[inline]
fn section(sdf: f32, cos: f32, delta: f32, inv_s: f32, anneal: f32) -> SampleState {
    let (c, _) = annealed_cos(cos, anneal);
    let prev_sdf = sdf - c * delta * 0.5;
    let next_sdf = sdf + c * delta * 0.5;
    let prev_cdf = sigmoid(prev_sdf * inv_s);
    let next_cdf = sigmoid(next_sdf * inv_s);
    let raw = (prev_cdf - next_cdf + EPS) / (prev_cdf + EPS);
    let alpha = raw.clamp(0.0, 1.0);
    SampleState {
        alpha,
        transmittance: 0.0,
        weight: 0.0,
        prev_cdf,
        next_cdf,
        prev_sdf,
        next_sdf,
        clipped: raw != alpha,
    }
}

/// Forward pass; `states` must have the length of `samples`.
pub fn composite(samples: &[Sample], inv_s: f32, anneal: f32, states: &mut [SampleState]) -> RayOutput {
    let mut t = 1.0;
    let mut out = RayOutput::default();
    for (s, st) in samples.iter().zip(states.iter_mut()) {
        let section = section(s.sdf, s.cos, s.delta, inv_s, anneal);
        let (alpha, weight) = (section.alpha, t * section.alpha);
        *st = SampleState { transmittance: t, weight, ..section };
        for k in 0..3 {
            out.rgb[k] += weight * s.rgb[k];
        }
        out.opacity += weight;
        t *= 1.0 - alpha;
    }
    out
}

/// Backward pass: from dL/d(colour) and dL/d(opacity) to each sample's gradients; returns dL/d(inv_s).
pub fn composite_backward(
    samples: &[Sample],
    inv_s: f32,
    anneal: f32,
    states: &[SampleState],
    d_rgb: [f32; 3],
    d_opacity: f32,
    grads: &mut [SampleGrad],
) -> f32 {
    // G_i = dL/dw_i; R_i = sum_{j>i} alpha_j G_j prod_{i<k<j} (1 - alpha_k): dL/dalpha_i = T_i (G_i - R_i).
    let g = |s: &Sample| d_rgb[0] * s.rgb[0] + d_rgb[1] * s.rgb[1] + d_rgb[2] * s.rgb[2] + d_opacity + s.d_weight;
    let mut rest = 0.0;
    let mut d_inv_s = 0.0;
    for i in (0..samples.len()).rev() {
        let (s, st) = (&samples[i], &states[i]);
        let gi = g(s);
        let d_alpha = st.transmittance * (gi - rest);
        rest = st.alpha * gi + (1.0 - st.alpha) * rest;
        let mut out = SampleGrad { rgb: [0.0; 3], ..Default::default() };
        for k in 0..3 {
            out.rgb[k] = st.weight * d_rgb[k];
        }
        if !st.clipped {
            let denom = st.prev_cdf + EPS;
            let d_prev_cdf = d_alpha * (st.next_cdf / (denom * denom));
            let d_next_cdf = -d_alpha / denom;
            let d_prev_sdf = d_prev_cdf * st.prev_cdf * (1.0 - st.prev_cdf) * inv_s;
            let d_next_sdf = d_next_cdf * st.next_cdf * (1.0 - st.next_cdf) * inv_s;
            d_inv_s += d_prev_cdf * st.prev_cdf * (1.0 - st.prev_cdf) * st.prev_sdf
                + d_next_cdf * st.next_cdf * (1.0 - st.next_cdf) * st.next_sdf;
            let (_, dc) = annealed_cos(s.cos, anneal);
            out.sdf = d_prev_sdf + d_next_sdf;
            out.cos = (d_next_sdf - d_prev_sdf) * s.delta * 0.5 * dc;
        }
        grads[i] = out;
    }
    d_inv_s
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn ray(rng: &mut impl Rng, n: usize) -> Vec<Sample> {
        // An SDF crossing zero near the middle of the ray, with noise.
        (0..n)
            .map(|i| Sample {
                sdf: 0.3 - 0.6 * i as f32 / n as f32 + rng.random_range(-0.02..0.02),
                cos: rng.random_range(-0.95..0.3),
                delta: rng.random_range(0.01..0.05),
                rgb: [rng.random(), rng.random(), rng.random()],
                d_weight: rng.random_range(-1.0..1.0),
            })
            .collect()
    }

    fn loss(samples: &[Sample], inv_s: f32, anneal: f32) -> f64 {
        let mut st = vec![SampleState::default(); samples.len()];
        let o = composite(samples, inv_s, anneal, &mut st);
        // The d_weight term stands for a loss that weights per-sample values (the match loss).
        let weighted: f32 = samples.iter().zip(&st).map(|(s, st)| s.d_weight * st.weight).sum();
        f64::from(0.3 * o.rgb[0] - 0.8 * o.rgb[1] + 0.5 * o.rgb[2] + 1.7 * o.opacity + weighted)
    }

    #[test]
    fn section_alpha_is_the_alpha_composite_uses() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for (inv_s, anneal) in [(20.0, 0.3), (300.0, 1.0), (5.0, 0.0)] {
            let samples = ray(&mut rng, 24);
            let mut st = vec![SampleState::default(); samples.len()];
            composite(&samples, inv_s, anneal, &mut st);
            for (s, st) in samples.iter().zip(&st) {
                assert_eq!(section_alpha(s.sdf, s.cos, s.delta, inv_s, anneal), st.alpha);
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for (inv_s, anneal) in [(20.0, 0.3), (60.0, 1.0), (5.0, 0.0)] {
            let mut samples = ray(&mut rng, 24);
            let mut st = vec![SampleState::default(); samples.len()];
            composite(&samples, inv_s, anneal, &mut st);
            let mut grads = vec![SampleGrad::default(); samples.len()];
            let d_inv_s = composite_backward(&samples, inv_s, anneal, &st, [0.3, -0.8, 0.5], 1.7, &mut grads);
            let h = 1e-3_f32;
            let check = |fd: f64, an: f32, what: &str| {
                assert!((fd - f64::from(an)).abs() < 2e-3 * (1.0 + fd.abs()), "{what}: fd {fd} vs {an}");
            };
            for i in 0..samples.len() {
                let orig = samples[i];
                samples[i].sdf = orig.sdf + h;
                let up = loss(&samples, inv_s, anneal);
                samples[i].sdf = orig.sdf - h;
                let down = loss(&samples, inv_s, anneal);
                samples[i] = orig;
                check((up - down) / (2.0 * f64::from(h)), grads[i].sdf, &format!("sdf {i}"));
                samples[i].cos = orig.cos + h;
                let up = loss(&samples, inv_s, anneal);
                samples[i].cos = orig.cos - h;
                let down = loss(&samples, inv_s, anneal);
                samples[i] = orig;
                // Skip the kinks of the annealed cosine.
                if (orig.cos.abs() > 2.0 * h) && ((orig.cos - 1.0).abs() > 2.0 * h) {
                    check((up - down) / (2.0 * f64::from(h)), grads[i].cos, &format!("cos {i}"));
                }
                samples[i].rgb[1] = orig.rgb[1] + h;
                let up = loss(&samples, inv_s, anneal);
                samples[i].rgb[1] = orig.rgb[1] - h;
                let down = loss(&samples, inv_s, anneal);
                samples[i] = orig;
                check((up - down) / (2.0 * f64::from(h)), grads[i].rgb[1], &format!("rgb {i}"));
            }
            let hs = 1e-2;
            let fd = (loss(&samples, inv_s + hs, anneal) - loss(&samples, inv_s - hs, anneal)) / (2.0 * f64::from(hs));
            check(fd, d_inv_s, "inv_s");
        }
    }

    #[test]
    fn opaque_surface_gives_full_opacity() {
        let samples: Vec<Sample> = (0..64)
            .map(|i| Sample {
                sdf: 0.5 - i as f32 / 64.0,
                cos: -1.0,
                delta: 1.0 / 64.0,
                rgb: [0.2, 0.4, 0.6],
                d_weight: 0.0,
            })
            .collect();
        let mut st = vec![SampleState::default(); samples.len()];
        let o = composite(&samples, 400.0, 1.0, &mut st);
        assert!((o.opacity - 1.0).abs() < 1e-3, "{}", o.opacity);
        assert!((o.rgb[1] - 0.4).abs() < 1e-3);
        // The weight peaks at the zero crossing (sample 32).
        let peak = st.iter().enumerate().max_by(|a, b| a.1.weight.total_cmp(&b.1.weight)).map(|(i, _)| i);
        assert!(matches!(peak, Some(31..=33)), "{peak:?}");
    }
}
