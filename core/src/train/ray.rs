//! One ray through the fields: render it (NeuS), add its losses, back-propagate them by hand into a
//! worker's gradient accumulators. Optionally also the gradient with respect to the ray's origin and
//! direction, through which camera poses are optimised.

use crate::field::fields::{Fields, PointEval};
use crate::field::grid::{GridGrad, values_spatial_grad};
use crate::field::mlp::MlpBatch;
use crate::render::neus::{Sample, SampleGrad, SampleState, composite, composite_backward, section_alpha};
use crate::render::occupancy::{Occupancy, sphere_bounds};
use crate::render::sampler::{SamplerConfig, SamplerScratch, sample_ray};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A ray to render: where it comes from and what it should see.
#[derive(Debug, Clone, Copy)]
pub(super) struct RayJob {
    pub(super) origin: Vector3<f32>,
    pub(super) dir: Vector3<f32>,
    pub(super) rgb: [f32; 3],
    pub(super) inside_mask: bool,
    /// No mask loss on this ray (it falls where an occluder may hide the object).
    pub(super) mask_unknown: bool,
    pub(super) seed: u64,
    /// Frame the ray belongs to and its camera-frame direction (for pose gradients).
    pub(super) frame: u32,
    pub(super) d_cam: Vector3<f32>,
    /// A match ray: only the match loss (no colour, no mask) against where frame `other` saw it.
    pub(super) matched: Option<MatchTarget>,
}

/// The other end of a 2D match: frame and point on its normalised (undistorted) image plane.
#[derive(Debug, Clone, Copy)]
pub(super) struct MatchTarget {
    pub(super) frame: u32,
    pub(super) point: [f64; 2],
}

/// Where a match ray's samples are projected to: the other frame's pose (ray camera) and the map from
/// its ray camera to its real camera (the inverse of the virtual camera's direction map).
#[derive(Debug, Clone, Copy)]
pub(super) struct MatchProjection {
    pub(super) pose: nalgebra::Isometry3<f64>,
    pub(super) unview: nalgebra::Matrix3<f64>,
    pub(super) target: [f64; 2],
}

/// Per-thread state: gradient accumulators and scratch buffers.
#[derive(Debug, Clone)]
pub(super) struct Worker {
    pub(super) sdf_grad: GridGrad,
    pub(super) colour_grad: GridGrad,
    pub(super) mlp_grad: Vec<f32>,
    pub(super) d_variance: f32,
    pub(super) colour_l1: f64,
    pub(super) mask_bce: f64,
    pub(super) eikonal: f64,
    /// Sum over match rays of the weighted reprojection error (pixels), and their count.
    pub(super) match_px: f64,
    pub(super) match_rays: usize,
    pub(super) samples: usize,
    pub(super) composited: usize,
    /// The colour MLP's activations for all samples of the ray being rendered.
    pub(super) colour: MlpBatch,
    /// One sample's colour MLP input on its way into the batch, then its dL/dinput on the way out.
    pub(super) mlp_row: Vec<f32>,
    pub(super) sampler: SamplerScratch,
    pub(super) t: Vec<f32>,
    pub(super) delta: Vec<f32>,
    pub(super) points: Vec<PointEval>,
    pub(super) neus: Vec<Sample>,
    pub(super) states: Vec<SampleState>,
    pub(super) grads: Vec<SampleGrad>,
    /// d loss / d pose correction per frame (omega, v / scale), when poses are optimised.
    pub(super) pose_grad: Vec<[f64; 6]>,
}

impl Worker {
    pub(super) fn new(fields: &Fields, samples: usize) -> Self {
        Self {
            sdf_grad: GridGrad::new(&fields.sdf),
            colour_grad: GridGrad::new(&fields.colour),
            mlp_grad: vec![0.0; fields.mlp.params.len()],
            d_variance: 0.0,
            colour_l1: 0.0,
            mask_bce: 0.0,
            eikonal: 0.0,
            match_px: 0.0,
            match_rays: 0,
            samples: 0,
            composited: 0,
            colour: MlpBatch::default(),
            mlp_row: vec![0.0; fields.mlp.input_size()],
            sampler: SamplerScratch::default(),
            t: Vec::with_capacity(samples),
            delta: Vec::with_capacity(samples),
            points: Vec::with_capacity(samples),
            neus: Vec::with_capacity(samples),
            states: Vec::with_capacity(samples),
            grads: Vec::with_capacity(samples),
            pose_grad: Vec::new(),
        }
    }

    pub(super) fn reset(&mut self) {
        self.sdf_grad.clear();
        self.colour_grad.clear();
        self.mlp_grad.iter_mut().for_each(|g| *g = 0.0);
        self.d_variance = 0.0;
        self.colour_l1 = 0.0;
        self.mask_bce = 0.0;
        self.eikonal = 0.0;
        self.match_px = 0.0;
        self.match_rays = 0;
        self.samples = 0;
        self.composited = 0;
        self.pose_grad.iter_mut().for_each(|g| *g = [0.0; 6]);
    }
}

/// Loss weights normalised per ray / per sample for this batch.
#[derive(Debug, Clone, Copy)]
pub(super) struct Scales {
    pub(super) mask_clamp: f32,
    pub(super) mask_negative: f32,
    /// Above this opacity a ray outside the mask pulls no harder (see `negative_bce`).
    pub(super) mask_negative_knee: f32,
    pub(super) colour: f32,
    pub(super) mask: f32,
    pub(super) eikonal: f32,
    /// Match loss per match ray (L1 of the reprojection error in pixels).
    pub(super) matching: f32,
    /// Focal length in pixels: the match loss is measured in pixels of the raw image.
    pub(super) focal: f32,
}

/// What every ray of a step shares.
#[derive(Debug)]
pub(super) struct StepContext<'a> {
    pub(super) fields: &'a Fields,
    pub(super) occupancy: &'a Occupancy,
    pub(super) sampler: &'a SamplerConfig,
    pub(super) anneal: f32,
    pub(super) scales: &'a Scales,
    pub(super) poses: Option<&'a PoseContext>,
}

/// Renders one ray, adds its losses and back-propagates them into the worker's accumulators.
pub(super) fn render_and_backprop(ctx: &StepContext, job: &RayJob, w: &mut Worker) {
    let StepContext { fields, occupancy, sampler, anneal, scales, poses } = *ctx;
    let target_opacity = if job.inside_mask { 1.0 } else { 0.0 };
    let mut rng = ChaCha8Rng::seed_from_u64(job.seed);
    let hit = sphere_bounds(&job.origin, &job.dir, 1.0).is_some_and(|bounds| {
        sample_ray(
            fields,
            occupancy,
            &job.origin,
            &job.dir,
            bounds,
            sampler,
            &mut rng,
            &mut w.sampler,
            &mut w.t,
            &mut w.delta,
        )
    });
    if !hit {
        // Nothing to render: opacity 0. Right outside the mask; inside it there is no gradient to give.
        if !job.mask_unknown && job.matched.is_none() {
            w.mask_bce += f64::from(bce(0.0, target_opacity));
        }
        return;
    }
    match poses {
        None => {
            render_samples(fields, anneal, job, scales, w, None, None);
        }
        Some(ctx) => {
            let mut g = RayGrad::default();
            let projection = job.matched.map(|m| MatchProjection {
                pose: ctx.poses[m.frame as usize],
                unview: ctx.unview.as_ref().map_or_else(nalgebra::Matrix3::identity, |u| u[m.frame as usize]),
                target: m.point,
            });
            let matching = projection.as_ref().map(|p| (p, &ctx.norm));
            let other = render_samples(fields, anneal, job, scales, w, Some(&mut g), matching);
            if let (Some(m), Some(d)) = (job.matched, other) {
                let acc = &mut w.pose_grad[m.frame as usize];
                for k in 0..6 {
                    acc[k] += d[k];
                }
            }
            let f = job.frame as usize;
            let d = super::pose::pose_gradient(&ctx.poses[f], &ctx.norm, &job.d_cam.cast::<f64>(), &g);
            let acc = &mut w.pose_grad[f];
            for k in 0..3 {
                acc[k] += d.omega[k];
                acc[k + 3] += d.v[k] * ctx.norm.scale; // per unit of normalised translation
            }
        }
    }
}

/// The current poses, when rays must also back-propagate into them.
#[derive(Debug)]
pub(super) struct PoseContext {
    pub(super) poses: Vec<nalgebra::Isometry3<f64>>,
    pub(super) norm: super::data::Normalisation,
    /// Per frame, ray camera -> real camera (virtual cameras); None: the ray camera is the real one.
    pub(super) unview: Option<Vec<nalgebra::Matrix3<f64>>>,
}

/// Gradient of a ray's losses with respect to its origin and direction (normalised object frame).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RayGrad {
    pub origin: Vector3<f32>,
    pub dir: Vector3<f32>,
}

/// Renders the ray at the distances already in `w.t` / `w.delta`, adds its losses and back-propagates
/// them; with `ray_grad`, also accumulates the gradient with respect to the ray itself (the sample
/// distances are held fixed, as the sampler's choices are). A match ray (with `matching`) carries the
/// match loss only and returns its gradient with respect to the other frame's pose, as
/// (omega, v per normalised unit), the layout of `Worker::pose_grad`.
pub(super) fn render_samples(
    fields: &Fields,
    anneal: f32,
    job: &RayJob,
    scales: &Scales,
    w: &mut Worker,
    mut ray_grad: Option<&mut RayGrad>,
    matching: Option<(&MatchProjection, &super::data::Normalisation)>,
) -> Option<[f64; 6]> {
    let target_opacity = if job.inside_mask { 1.0 } else { 0.0 };
    let inv_s = fields.inv_s();
    // The SDF at every sample; the colour and the compositing only up to where the transmittance
    // runs out. Past that point a sample's weight, and every gradient through it, is below
    // TERMINATION: a ray through a solid object marches through its back as far as through its
    // front, so this leaves out a large share of the colour MLP's work. Those samples keep their
    // Eikonal term (below).
    let all = w.t.len();
    w.points.clear();
    let mut k = all;
    let mut transmittance = 1.0f32;
    for i in 0..all {
        let x = job.origin + job.dir * w.t[i];
        let p = fields.sdf_point(&x);
        if k == all {
            if transmittance < TERMINATION {
                k = i;
            } else {
                transmittance *= 1.0 - section_alpha(p.sdf, job.dir.dot(&p.gradient), w.delta[i], inv_s, anneal);
            }
        }
        w.points.push(p);
    }
    // Buffers grow to the longest ray seen, then stay (no allocation in the steady state).
    if w.states.len() < k {
        w.states.resize(k, SampleState::default());
        w.grads.resize(k, SampleGrad::default());
    }
    w.colour.resize(&fields.mlp, k);
    w.neus.clear();
    for i in 0..k {
        let x = job.origin + job.dir * w.t[i];
        fields.colour_input(&x, &job.dir, &mut w.points[i], &mut w.mlp_row);
        w.colour.set_input(i, &w.mlp_row);
    }
    // The colour of the ray's samples in one batched pass.
    fields.mlp.forward_batch(&mut w.colour);
    for (i, p) in w.points[..k].iter().enumerate() {
        let rgb = [w.colour.output(i, 0), w.colour.output(i, 1), w.colour.output(i, 2)];
        w.neus.push(Sample { sdf: p.sdf, cos: job.dir.dot(&p.gradient), delta: w.delta[i], rgb, d_weight: 0.0 });
    }
    w.samples += all;
    w.composited += k;
    let out = composite(&w.neus, inv_s, anneal, &mut w.states[..k]);

    // Match loss (Eq. 4): sum_k w_k |project_b(x_k) - u_b|_1. Its gradient with respect to the weights
    // goes through the compositing (d_weight); with respect to the sample positions and the other
    // pose, directly (below).
    let mut other_pose = [0.0f64; 6];
    let mut d_points: Vec<Vector3<f64>> = Vec::new();
    if let Some((proj, norm)) = matching {
        let mut total = 0.0;
        d_points.resize(k, Vector3::zeros());
        let focal = f64::from(scales.focal);
        for i in 0..k {
            let x = (job.origin + job.dir * w.t[i]).cast::<f64>();
            let x_scan = Vector3::from(norm.centre) + x * norm.scale;
            let cam = proj.pose.rotation * x_scan + proj.pose.translation.vector;
            let y = proj.unview * cam;
            if y.z <= 1e-6 {
                continue;
            }
            let r = [focal * (y.x / y.z - proj.target[0]), focal * (y.y / y.z - proj.target[1])];
            let e = (r[0].abs() + r[1].abs()).min(MATCH_CAP_PX);
            let weight = f64::from(w.states[i].weight);
            total += weight * e;
            w.neus[i].d_weight = (f64::from(scales.matching) * e) as f32;
            if r[0].abs() + r[1].abs() >= MATCH_CAP_PX {
                continue;
            }
            let c = f64::from(scales.matching) * weight * focal;
            let d_y = Vector3::new(c * r[0].signum() / y.z, c * r[1].signum() / y.z, 0.0);
            let d_y = Vector3::new(d_y.x, d_y.y, -(d_y.x * y.x + d_y.y * y.y) / y.z);
            let d_cam = proj.unview.transpose() * d_y;
            let om = cam.cross(&d_cam);
            for a in 0..3 {
                other_pose[a] += om[a];
                other_pose[a + 3] += d_cam[a] * norm.scale;
            }
            d_points[i] = (proj.pose.rotation.inverse() * d_cam) * norm.scale;
        }
        w.match_px += total;
        w.match_rays += 1;
    }

    // Losses and their gradients with respect to the ray's colour and opacity.
    let mut d_rgb = [0.0; 3];
    let plain = matching.is_none();
    if job.inside_mask && plain {
        let mut l1 = 0.0;
        for c in 0..3 {
            let e = out.rgb[c] - job.rgb[c];
            l1 += e.abs() / 3.0;
            d_rgb[c] = e.signum() / 3.0 * scales.colour;
        }
        w.colour_l1 += f64::from(l1);
    }
    let c = scales.mask_clamp;
    let o = out.opacity.clamp(c, 1.0 - c);
    let knee = scales.mask_negative_knee;
    if !job.mask_unknown && plain {
        let loss = if job.inside_mask { bce(o, target_opacity) } else { negative_bce(o, knee) };
        w.mask_bce += f64::from(loss);
    }
    let d_opacity = if plain && !job.mask_unknown && out.opacity > c && out.opacity < 1.0 - c {
        if job.inside_mask {
            scales.mask * (o - target_opacity) / (o * (1.0 - o))
        } else {
            scales.mask_negative * scales.mask / (1.0 - o.min(knee))
        }
    } else {
        0.0
    };
    let d_inv_s = composite_backward(&w.neus, inv_s, anneal, &w.states[..k], d_rgb, d_opacity, &mut w.grads[..k]);
    if inv_s < 1.0e4 {
        w.d_variance += d_inv_s * 10.0 * inv_s;
    }

    // Colour MLP, batched: back to the features, the normal and the view input of every sample.
    for i in 0..k {
        w.colour.set_d_output(i, &w.grads[i].rgb);
    }
    fields.mlp.backward_batch(&mut w.colour, &mut w.mlp_grad);
    let f = fields.colour.channels;
    for i in 0..k {
        let p = &w.points[i];
        for (c, d) in w.mlp_row.iter_mut().enumerate() {
            *d = w.colour.d_input(i, c);
        }
        let d_input = &w.mlp_row;
        let g = p.gradient;
        let norm = g.norm().max(1e-6);
        let (eikonal, mut d_g) = eikonal(&g, scales.eikonal);
        w.eikonal += eikonal;
        d_g += job.dir * w.grads[i].cos;
        let n = g / norm;
        let mut d_n = Vector3::new(d_input[f], d_input[f + 1], d_input[f + 2]);
        if !fields.view_dependent {
            // The view slot holds cos = n . dir.
            d_n += job.dir * d_input[f + 3];
        }
        d_g += (d_n - n * n.dot(&d_n)) / norm;
        w.sdf_grad.add_value_and_gradient(&p.sdf_cell, 0, w.grads[i].sdf, &d_g);
        w.colour_grad.add_values(&p.colour_cell, &d_input[..f]);
        if let Some(rg) = ray_grad.as_deref_mut() {
            // x = origin + t dir: through the SDF value, its gradient (Hessian) and the colour features.
            let d_x = g * w.grads[i].sdf
                + fields.sdf.hessian(&p.sdf_cell, 0) * d_g
                + values_spatial_grad(&fields.colour, &p.colour_cell, &d_input[..f]);
            let d_x = if d_points.is_empty() { d_x } else { d_x + d_points[i].cast::<f32>() };
            rg.origin += d_x;
            // The direction also enters the cosine and the colour MLP's view input directly.
            let d_view = if fields.view_dependent {
                Vector3::new(d_input[f + 3], d_input[f + 4], d_input[f + 5])
            } else {
                n * d_input[f + 3]
            };
            rg.dir += d_x * w.t[i] + g * w.grads[i].cos + d_view;
        }
    }
    // Past the cut: the Eikonal term alone.
    for i in k..all {
        let p = &w.points[i];
        let (eikonal, d_g) = eikonal(&p.gradient, scales.eikonal);
        w.eikonal += eikonal;
        w.sdf_grad.add_value_and_gradient(&p.sdf_cell, 0, 0.0, &d_g);
        if let Some(rg) = ray_grad.as_deref_mut() {
            let d_x = fields.sdf.hessian(&p.sdf_cell, 0) * d_g;
            rg.origin += d_x;
            rg.dir += d_x * w.t[i];
        }
    }
    matching.map(|_| other_pose)
}

/// The Eikonal term (|grad| - 1)^2 at one sample, and its gradient with respect to the SDF gradient
/// scaled by `weight`.
fn eikonal(g: &Vector3<f32>, weight: f32) -> (f64, Vector3<f32>) {
    let norm = g.norm().max(1e-6);
    let eik = norm - 1.0;
    (f64::from(eik * eik), g * (weight * 2.0 * eik / norm))
}

/// Transmittance below which a ray's remaining samples are neither coloured nor composited (as
/// Instant-NGP's early ray termination).
const TERMINATION: f32 = 1e-4;

/// Reprojection errors beyond this (pixels, L1) count as this much and pull no further: a wrong
/// match, or a sample far from the surface, should not drag a pose across the image.
const MATCH_CAP_PX: f64 = 40.0;

pub(super) fn bce(opacity: f32, target: f32) -> f32 {
    let o = opacity.clamp(1e-4, 1.0 - 1e-4);
    -(target * o.ln() + (1.0 - target) * (1.0 - o).ln())
}

/// The mask BCE of a ray outside the mask (target 0), growing linearly above opacity `knee`: a ray
/// that is opaque there is either a wrong surface or the object hidden by a hand, and one such ray
/// should not pull with BCE's unbounded 1 / (1 - o).
pub(super) fn negative_bce(opacity: f32, knee: f32) -> f32 {
    let o = opacity.clamp(1e-4, 1.0 - 1e-4);
    if o <= knee { bce(o, 0.0) } else { -(1.0 - knee).ln() + (o - knee) / (1.0 - knee) }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::field::fields::FieldConfig;
    use rand::SeedableRng;

    pub(in crate::train) fn setup() -> (Fields, Worker, RayJob) {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let config = FieldConfig { sdf_res: 24, colour_res: 12, ..FieldConfig::default() };
        let mut fields = Fields::new(&config, &mut rng);
        // A bumpy sphere and smoothly varying colour features, so every term has a gradient.
        fields.sdf = crate::field::grid::Grid::new(24, 1, |p| {
            vec![
                (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.5 + 0.05 * (3.0 * p[0]).sin() * (2.0 * p[1]).cos(),
            ]
        });
        fields.colour = crate::field::grid::Grid::new(12, config.colour_features, |p| {
            (0..config.colour_features).map(|c| (p[0] * (c as f32 + 1.0) + p[1] - 0.5 * p[2]).sin()).collect()
        });
        let w = Worker::new(&fields, 32);
        let job = RayJob {
            origin: Vector3::new(0.12, -0.21, -2.5),
            dir: Vector3::new(0.03, 0.08, 1.0).normalize(),
            rgb: [0.3, 0.5, 0.7],
            inside_mask: true,
            mask_unknown: false,
            seed: 1,
            frame: 0,
            d_cam: Vector3::z(),
            matched: None,
        };
        (fields, w, job)
    }

    pub(in crate::train) fn loss(
        fields: &Fields,
        w: &mut Worker,
        job: &RayJob,
        t: &[f32],
        grad: Option<&mut RayGrad>,
    ) -> f64 {
        match_loss(fields, w, job, t, grad, None).0
    }

    /// The loss of one ray: colour + mask + Eikonal, or with `projection` the match loss + Eikonal;
    /// also the gradient with respect to the other frame's pose for a match ray.
    pub(in crate::train) fn match_loss(
        fields: &Fields,
        w: &mut Worker,
        job: &RayJob,
        t: &[f32],
        grad: Option<&mut RayGrad>,
        projection: Option<&MatchProjection>,
    ) -> (f64, Option<[f64; 6]>) {
        let scales = Scales {
            mask_clamp: 1e-4,
            mask_negative: 1.0,
            mask_negative_knee: 0.6,
            colour: 1.0,
            mask: 1.0,
            eikonal: 1.0,
            matching: 1.0,
            focal: 100.0,
        };
        w.reset();
        w.t.clear();
        w.t.extend_from_slice(t);
        w.delta.clear();
        w.delta.extend(t.windows(2).map(|p| p[1] - p[0]).chain(std::iter::once(0.02)));
        let norm = crate::train::data::Normalisation { centre: [0.01, -0.02, 0.03], scale: 0.5 };
        let other = render_samples(fields, 0.7, job, &scales, w, grad, projection.map(|p| (p, &norm)));
        (w.colour_l1 + w.mask_bce + w.eikonal + w.match_px, other)
    }

    /// The match loss's gradients (ray origin and direction, the other frame's pose) against central
    /// differences.
    #[test]
    fn match_loss_gradient_matches_finite_differences() {
        use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion};
        let (fields, mut w, job) = setup();
        let t: Vec<f32> = (0..40).map(|i| 1.8 + 1.4 * i as f32 / 40.0).collect();
        let pose = Isometry3::from_parts(
            Translation3::new(0.05, 0.02, 1.3),
            UnitQuaternion::from_euler_angles(0.05, 0.15, -0.1),
        );
        // A sheared virtual camera (the paper's), so the unview map is exercised too.
        let unview = Matrix3::new(1.0, 0.0, 0.08, 0.0, 1.0, -0.05, 0.0, 0.0, 1.0);
        // Off to one side of every sample's projection: no sign change of the L1 along the ray.
        let target = [0.0, -0.12];
        let proj = |pose: Isometry3<f64>| MatchProjection { pose, unview, target };
        let mut grad = RayGrad::default();
        let (base, other) = match_loss(&fields, &mut w, &job, &t, Some(&mut grad), Some(&proj(pose)));
        let other = other.expect("a match ray returns the other pose's gradient");
        assert!(w.match_px > 0.5, "the test needs a non-trivial error: {}", w.match_px);
        let h = 1e-4_f32;
        let close = |forward: f64, backward: f64, a: f64, what: &str| {
            let tol = 0.03 * a.abs() + 5e-3;
            assert!(
                (forward - a).abs() < tol || (backward - a).abs() < tol,
                "{what}: differences {forward} / {backward} vs analytic {a}"
            );
        };
        for axis in 0..3 {
            for (which, analytic) in [("origin", grad.origin[axis]), ("dir", grad.dir[axis])] {
                let shifted = |s: f32| {
                    let mut j = job;
                    if which == "origin" {
                        j.origin[axis] += s
                    } else {
                        j.dir[axis] += s
                    }
                    j
                };
                let mut l = |s: f32| match_loss(&fields, &mut w, &shifted(s), &t, None, Some(&proj(pose))).0;
                let (forward, backward) = ((l(h) - base) / f64::from(h), (base - l(-h)) / f64::from(h));
                close(forward, backward, f64::from(analytic), &format!("{which}[{axis}]"));
            }
        }
        // The other pose, perturbed as exp(xi) T (xi's translation per normalised unit: scale 0.5).
        let hp = 1e-5;
        for k in 0..6 {
            let moved = |s: f64| {
                let mut d = crate::train::pose::PoseDelta::default();
                if k < 3 {
                    d.omega[k] = s
                } else {
                    d.v[k - 3] = s * 0.5
                }
                d.apply(&pose)
            };
            let mut l = |s: f64| match_loss(&fields, &mut w, &job, &t, None, Some(&proj(moved(s)))).0;
            let (forward, backward) = ((l(hp) - base) / hp, (base - l(-hp)) / hp);
            close(forward, backward, other[k], &format!("pose[{k}]"));
        }
    }

    /// The ray gradient (what pose optimisation consumes) against central differences.
    #[test]
    fn ray_gradient_matches_finite_differences() {
        for view_dependent in [true, false] {
            check_ray_gradient(view_dependent, true, 0.0, None);
        }
        // Rays outside the mask: through the object (opacity above the knee, where the BCE turns
        // linear) and grazing its edge (below the knee).
        for offset in [0.0, 0.4] {
            check_ray_gradient(false, false, offset, None);
        }
    }

    /// A sharp surface: the ray's transmittance runs out inside the object, the samples behind the
    /// cut keep only their Eikonal term, and the gradient still matches the loss.
    #[test]
    fn ray_gradient_matches_finite_differences_past_early_termination() {
        let sharp = 400f32.ln() / 10.0; // inv_s = 400
        check_ray_gradient(true, true, 0.0, Some(sharp));
        check_ray_gradient(false, false, 0.0, Some(sharp));
    }

    /// The negative BCE is continuous at the knee, and its slope there is BCE's.
    #[test]
    fn negative_bce_turns_linear_at_the_knee() {
        let knee = 0.6_f32;
        let (below, above) = (negative_bce(knee - 1e-4, knee), negative_bce(knee + 1e-4, knee));
        assert!((above - below).abs() < 1e-3, "{below} vs {above}");
        let slope = (negative_bce(0.9, knee) - negative_bce(0.8, knee)) / 0.1;
        assert!((slope - 1.0 / (1.0 - knee)).abs() < 1e-3, "{slope}");
        assert_eq!(negative_bce(0.3, 1.0), bce(0.3, 0.0));
    }

    /// `variance`: the field's sharpness; with one, the ray must also end early (the cut in
    /// `render_samples`).
    fn check_ray_gradient(view_dependent: bool, inside_mask: bool, offset: f32, variance: Option<f32>) {
        let (mut fields, mut w, mut job) = setup();
        fields.view_dependent = view_dependent;
        if let Some(v) = variance {
            fields.variance = v;
        }
        job.inside_mask = inside_mask;
        job.origin.x += offset;
        let t: Vec<f32> = (0..40).map(|i| 1.8 + 1.4 * i as f32 / 40.0).collect();
        let mut grad = RayGrad::default();
        let base = loss(&fields, &mut w, &job, &t, Some(&mut grad));
        assert!(base.is_finite());
        if variance.is_some() {
            assert!(w.neus.len() < t.len() / 2, "composited {} of {} samples", w.neus.len(), t.len());
        } else {
            assert_eq!(w.neus.len(), t.len(), "a soft surface: every sample composited");
        }
        // Trilinear interpolation has kinks at cell faces (the gradient jumps there): a sample crossing
        // one spoils the difference on that side, so each side is tried and one of them must agree.
        let h = 1e-4_f32;
        for axis in 0..3 {
            for (which, analytic) in [("origin", grad.origin[axis]), ("dir", grad.dir[axis])] {
                let shifted = |s: f32| {
                    let mut j = job;
                    if which == "origin" {
                        j.origin[axis] += s
                    } else {
                        j.dir[axis] += s
                    }
                    j
                };
                let forward = (loss(&fields, &mut w, &shifted(h), &t, None) - base) / f64::from(h);
                let backward = (base - loss(&fields, &mut w, &shifted(-h), &t, None)) / f64::from(h);
                let a = f64::from(analytic);
                let tol = 0.03 * a.abs() + 5e-3;
                let ok = (forward - a).abs() < tol || (backward - a).abs() < tol;
                assert!(
                    ok,
                    "{which}[{axis}] (inside mask {inside_mask}, offset {offset}): differences {forward} / {backward} vs analytic {a}"
                );
            }
        }
    }
}
