//! Hierarchical sampling along a ray: a cheap coarse march (SDF values only, occupied cells only), NeuS
//! weights from it with a fixed sharpness, then importance samples drawn from those weights.

use super::occupancy::Occupancy;
use crate::field::fields::Fields;
use crate::field::mlp::sigmoid;
use nalgebra::Vector3;
use rand::Rng;

/// Reusable per-thread buffers (no allocation per ray once warmed up).
#[derive(Debug, Default, Clone)]
pub struct SamplerScratch {
    coarse_t: Vec<f32>,
    coarse_sdf: Vec<f32>,
    cdf: Vec<f32>,
}

#[derive(Debug, Clone, Copy)]
pub struct SamplerConfig {
    /// Coarse step along the ray (normalised units).
    pub step: f32,
    /// Importance samples per ray.
    pub samples: usize,
    /// Sharpness of the weights the importance samples are drawn from (at least the field's own).
    pub coarse_inv_s: f32,
}

/// Fills `t_out` with sorted sample distances (the coarse samples and `samples` importance samples) and `delta_out` with their section lengths.
/// Returns false when the ray meets no occupied space.
#[allow(clippy::too_many_arguments)]
pub fn sample_ray(
    fields: &Fields,
    occupancy: &Occupancy,
    origin: &Vector3<f32>,
    dir: &Vector3<f32>,
    (t_near, t_far): (f32, f32),
    config: &SamplerConfig,
    rng: &mut impl Rng,
    scratch: &mut SamplerScratch,
    t_out: &mut Vec<f32>,
    delta_out: &mut Vec<f32>,
) -> bool {
    t_out.clear();
    delta_out.clear();
    scratch.coarse_t.clear();
    scratch.coarse_sdf.clear();
    let step = config.step;
    if !(t_near.is_finite() && t_far.is_finite() && step > 0.0) {
        return false;
    }
    // Counted steps, not `t += step`: far from the origin (a pose run away to a huge distance) an
    // f32 `t` stops growing and the march would never end. A chord of the unit sphere is at most 2.
    let jitter = rng.random::<f32>() * step;
    let steps = (((t_far - t_near).min(2.0) / step).ceil() as usize).min(4096);
    for i in 0..steps {
        let t = t_near + jitter + i as f32 * step;
        if t >= t_far {
            break;
        }
        let x = origin + dir * t;
        if occupancy.is_occupied(&x) {
            scratch.coarse_t.push(t);
            scratch.coarse_sdf.push(fields.sdf_at(&x));
        }
    }
    let n = scratch.coarse_t.len();
    if n == 0 {
        return false;
    }
    // NeuS weights of the coarse sections, cosine estimated from consecutive samples (as NeuS's
    // up-sampling does), clamped to "entering".
    scratch.cdf.clear();
    let inv_s = config.coarse_inv_s;
    let mut transmittance = 1.0;
    let mut total = 0.0;
    for i in 0..n {
        let (t_i, d_i) = (scratch.coarse_t[i], scratch.coarse_sdf[i]);
        let contiguous = i + 1 < n && (scratch.coarse_t[i + 1] - t_i) < 1.5 * step;
        let cos = if contiguous { ((scratch.coarse_sdf[i + 1] - d_i) / step).min(0.0) } else { 0.0 };
        let prev = sigmoid((d_i - cos * step * 0.5) * inv_s);
        let next = sigmoid((d_i + cos * step * 0.5) * inv_s);
        let alpha = ((prev - next + 1e-5) / (prev + 1e-5)).clamp(0.0, 1.0);
        let w = transmittance * alpha + 1e-4; // a floor keeps every occupied section reachable
        transmittance *= 1.0 - alpha;
        total += w;
        scratch.cdf.push(total);
    }
    // Stratified inverse-CDF draws, each jittered inside its coarse section.
    let k = config.samples;
    for s in 0..k {
        let u = (s as f32 + rng.random::<f32>()) / k as f32 * total;
        let i = scratch.cdf.partition_point(|&c| c < u).min(n - 1);
        let lo = if i == 0 { 0.0 } else { scratch.cdf[i - 1] };
        let frac = ((u - lo) / (scratch.cdf[i] - lo).max(1e-12)).clamp(0.0, 1.0);
        t_out.push(scratch.coarse_t[i] + (frac - 0.5) * step);
    }
    // The coarse samples are rendered too (as NeuS does), so the sections cover the whole occupied
    // stretch of the ray and the opacity can reach one.
    t_out.extend_from_slice(&scratch.coarse_t);
    t_out.sort_by(f32::total_cmp);
    for i in 0..t_out.len() {
        let next_gap = if i + 1 < t_out.len() { t_out[i + 1] - t_out[i] } else { step };
        delta_out.push(next_gap.clamp(1e-5, step));
    }
    true
}
