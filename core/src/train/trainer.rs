//! The optimiser as a plain struct: `Trainer::step()` renders a batch of rays, back-propagates the
//! losses by hand and applies Adam; it returns the step's statistics. Poses are fixed here (known-pose
//! reconstruction); the ray frames are the only place they enter.

use super::adam::{Adam, Schedule};
use super::data::Normalisation;
use super::data::{RayFrame, TrainData};
use super::mlp_poses::MlpPoses;
use super::pose::PoseDelta;
use super::ray::MatchTarget;
use super::ray::{PoseContext, RayJob, Scales, StepContext, Worker, render_and_backprop};
use crate::field::fields::{FieldConfig, Fields};
use crate::field::grid::GridGrad;
use crate::render::occupancy::Occupancy;
use crate::render::sampler::SamplerConfig;
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Optimisation settings (the presets fill these).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainConfig {
    pub steps: usize,
    pub rays_per_step: usize,
    pub samples_per_ray: usize,
    pub fields: FieldConfig,
    /// (step, SDF resolution, colour resolution): coarse-to-fine upsampling.
    pub upsample: Vec<(usize, usize, usize)>,
    pub lr_sdf: f32,
    pub lr_colour: f32,
    pub lr_mlp: f32,
    pub lr_variance: f32,
    pub warmup_steps: usize,
    pub weight_eikonal: f32,
    pub weight_mask: f32,
    /// Opacity is clamped to [c, 1 - c] in the mask BCE: bounds the pull of any single ray, so that
    /// frames where an occluder hides part of the object (mask 0 there) are outvoted by the others.
    pub mask_clamp: f32,
    /// Weight of mask-loss rays outside the mask relative to those inside: below one, since "not the
    /// object" there may also mean "hidden by the hand".
    pub mask_negative_weight: f32,
    /// Opacity above which a ray outside the mask pulls no harder (1: plain BCE).
    #[serde(default = "one")]
    pub mask_negative_knee: f32,
    /// Laplacian smoothness of the SDF grid, on the voxels a step touches.
    pub weight_smooth: f32,
    /// Fraction of the steps over which NeuS's cosine is annealed from half-transparent to true.
    pub anneal_fraction: f32,
    /// Fraction of rays drawn anywhere in the image instead of near the object.
    pub background_rays: f32,
    pub occupancy_every: usize,
    pub seed: u64,
    /// Match loss (Eq. 4) weight and match rays per step, when matches are given.
    #[serde(default = "default_weight_match")]
    pub weight_match: f32,
    #[serde(default = "default_match_rays")]
    pub match_rays: usize,
    /// NeuS sharpness floor at the end of training (0: none). Left alone, the learned sharpness
    /// settles near 30, where a silhouette blurs over ~5 mm and the down-weighted rays outside the
    /// mask let the surface drift outwards; the floor rises geometrically from the initial sharpness
    /// to this value over the first 70 % of the steps.
    #[serde(default)]
    pub min_inv_s_end: f32,
}

fn default_weight_match() -> f32 {
    0.01
}

fn one() -> f32 {
    1.0
}

fn default_match_rays() -> usize {
    256
}

impl Default for TrainConfig {
    /// The base the presets (`Preset::config`) and pose-free training build on. Measured choices
    /// (see the README): the SDF grid starts coarse (32^3) and is upsampled, because a fine grid
    /// trained from the start gets noisy voxel by voxel; a Laplacian pull keeps it smooth; rays
    /// outside the mask pull with 0.15 of the weight of rays inside, because there "not the object"
    /// may mean "hidden by the hand".
    fn default() -> Self {
        Self {
            steps: 1000,
            rays_per_step: 1024,
            samples_per_ray: 32,
            fields: FieldConfig { sdf_res: 32, ..FieldConfig::default() },
            upsample: vec![(400, 64, 64), (700, 128, 96)],
            lr_sdf: 3e-3,
            lr_colour: 2e-2,
            lr_mlp: 5e-3,
            lr_variance: 1e-3,
            warmup_steps: 100,
            weight_eikonal: 0.1,
            weight_mask: 5.0,
            mask_clamp: 1e-4,
            mask_negative_weight: 0.15,
            mask_negative_knee: 1.0,
            weight_smooth: 1.0,
            anneal_fraction: 0.2,
            background_rays: 0.1,
            occupancy_every: 16,
            seed: 0,
            weight_match: default_weight_match(),
            match_rays: default_match_rays(),
            min_inv_s_end: 0.0,
        }
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct StepStats {
    pub step: usize,
    pub loss: f32,
    pub colour_l1: f32,
    pub mask_bce: f32,
    pub eikonal: f32,
    /// Mean weighted reprojection error of the match rays, pixels (0 without matches).
    pub match_px: f32,
    pub inv_s: f32,
    pub rays: usize,
    pub samples: usize,
    /// Of those, the samples coloured and composited (the rest lie past early ray termination).
    #[serde(default)]
    pub composited: usize,
    pub occupied: f32,
    pub lr_factor: f32,
}

impl StepStats {
    pub fn is_finite(&self) -> bool {
        self.loss.is_finite() && self.inv_s.is_finite()
    }
}

pub struct Trainer {
    pub config: TrainConfig,
    pub fields: Fields,
    data: Arc<TrainData>,
    frames: Vec<RayFrame>,
    occupancy: Occupancy,
    adam_sdf: Adam,
    adam_colour: Adam,
    adam_mlp: Adam,
    adam_variance: Adam,
    workers: Vec<Worker>,
    pub step: usize,
    /// Multiplies every learning rate; lowered after a divergence.
    pub lr_scale: f32,
    poses: PoseModel,
    /// Per frame, raw camera ray direction -> ray-camera direction (virtual cameras); None: real.
    views: Option<Vec<nalgebra::Matrix3<f64>>>,
    /// Their inverses (ray camera -> real camera), for projecting match-ray samples.
    unview: Option<Vec<nalgebra::Matrix3<f64>>>,
    /// Which frames rays come from; None: all usable frames alike.
    pool: Option<RayPool>,
    matches: Arc<Vec<PairRays>>,
    /// Progressive training restarts the learning-rate schedule for each group of frames: (first
    /// step, schedule); None: the run's schedule over `config.steps`.
    pub phase_schedule: Option<(usize, Schedule)>,
    /// Steps over which NeuS's cosine is annealed, when not a fraction of `config.steps`.
    pub anneal_steps: Option<usize>,
    /// Only the poses move (tracking a new frame against the current shape).
    pub freeze_fields: bool,
}

/// Where poses come from.
#[derive(Debug, Clone)]
enum PoseModel {
    Fixed,
    /// Per-frame 6-DoF corrections of initial poses (known-pose refinement, the real-camera phase).
    Corrections(PoseRefinement),
    /// The Pose MLP (progressive training).
    Mlp(Box<MlpPoses>),
}

/// Progressive training's ray split: a fraction of the rays from the newest frames, the rest from the
/// frames trained before.
#[derive(Debug, Clone)]
pub struct RayPool {
    pub newest: Vec<usize>,
    pub earlier: Vec<usize>,
    pub newest_fraction: f32,
}

/// The matches of one frame pair as rays: raw-camera unit directions through both ends, and the ends
/// on the normalised image plane.
#[derive(Debug, Clone)]
pub struct PairRays {
    pub a: usize,
    pub b: usize,
    pub points: Vec<MatchEnds>,
    /// A loop closure (frames farther apart than the matching interval).
    pub loop_closure: bool,
}

#[derive(Debug, Clone, Copy)]
pub struct MatchEnds {
    pub dir_a: Vector3<f32>,
    pub dir_b: Vector3<f32>,
    pub norm_a: [f64; 2],
    pub norm_b: [f64; 2],
}

/// Poses as parameters: corrections exp(xi) T0 of initial poses; `held` is held fixed (it sets the
/// frame of the reconstruction, which is otherwise free but for the fields, which move slowly).
/// Serialisable for the checkpoints of a refinement (its fields stay private: only a trainer makes or
/// reads one).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PoseRefinement {
    initial: Vec<Isometry3<f64>>,
    #[serde(default = "first_frame")]
    held: Option<usize>,
    /// Frames whose corrections stay zero: their poses are the initial ones ([`Trainer::pin_refined_poses`]).
    #[serde(default)]
    pinned: Vec<usize>,
    norm: Normalisation,
    /// (omega, v / scale) per frame, flattened.
    params: Vec<f32>,
    adam: Adam,
    lr: f32,
    /// Poses stay put until the fields have taken shape (their early gradients are noise).
    start_step: usize,
}

fn first_frame() -> Option<usize> {
    Some(0)
}

impl PoseRefinement {
    fn delta(&self, f: usize) -> PoseDelta {
        let p = &self.params[6 * f..6 * f + 6];
        PoseDelta {
            omega: nalgebra::Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])),
            v: nalgebra::Vector3::new(f64::from(p[3]), f64::from(p[4]), f64::from(p[5])) * self.norm.scale,
        }
    }

    fn current(&self) -> Vec<Isometry3<f64>> {
        (0..self.initial.len()).map(|f| self.delta(f).apply(&self.initial[f])).collect()
    }
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer").field("step", &self.step).field("config", &self.config).finish_non_exhaustive()
    }
}

impl Trainer {
    /// `frames[i]` is frame i's camera in the normalised object frame.
    pub fn new(config: TrainConfig, data: Arc<TrainData>, frames: Vec<RayFrame>) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let fields = Fields::new(&config.fields, &mut rng);
        let mut t = Self {
            occupancy: Occupancy::from_sdf(&fields.sdf, 0.2),
            adam_sdf: Adam::new(fields.sdf.data.len()),
            adam_colour: Adam::new(fields.colour.data.len()),
            adam_mlp: Adam::new(fields.mlp.params.len()),
            adam_variance: Adam::new(1),
            workers: Vec::new(),
            fields,
            data,
            frames,
            step: 0,
            lr_scale: 1.0,
            poses: PoseModel::Fixed,
            views: None,
            unview: None,
            pool: None,
            matches: Arc::new(Vec::new()),
            phase_schedule: None,
            anneal_steps: None,
            freeze_fields: false,
            config,
        };
        t.rebuild_workers();
        t
    }

    fn rebuild_workers(&mut self) {
        let n = rayon::current_num_threads().max(1);
        let frames = self.frames.len();
        self.workers = (0..n)
            .map(|_| {
                let mut w = Worker::new(&self.fields, self.config.samples_per_ray);
                w.pose_grad = vec![[0.0; 6]; frames];
                w
            })
            .collect();
    }

    pub fn schedule(&self) -> Schedule {
        Schedule { warmup_steps: self.config.warmup_steps, total_steps: self.config.steps, alpha: 0.05 }
    }

    /// The variance below which the sharpness floor (`min_inv_s_end`) does not let it fall now.
    fn variance_floor(&self) -> f32 {
        let end = self.config.min_inv_s_end;
        if end <= 0.0 {
            return f32::NEG_INFINITY;
        }
        let start = FieldConfig::INITIAL_VARIANCE;
        let progress = (self.step as f32 / (0.7 * self.config.steps.max(1) as f32)).min(1.0);
        start + progress * (end.ln() / 10.0 - start).max(0.0)
    }

    fn occupancy_band(&self) -> f32 {
        (3.0 * self.fields.sdf.cell_size()).max(4.0 / self.fields.inv_s()).min(0.2)
    }

    /// One optimisation step.
    pub fn step(&mut self) -> StepStats {
        for &(at, sdf_res, colour_res) in &self.config.upsample.clone() {
            if self.step == at {
                self.fields.upsample_sdf(sdf_res);
                self.fields.upsample_colour(colour_res);
                self.adam_sdf = Adam::new(self.fields.sdf.data.len());
                self.adam_colour = Adam::new(self.fields.colour.data.len());
                self.rebuild_workers();
            }
        }
        if self.step.is_multiple_of(self.config.occupancy_every.max(1)) {
            self.occupancy = Occupancy::from_sdf(&self.fields.sdf, self.occupancy_band());
        }
        // Poses being optimised: rays come from the current poses.
        let pose_ctx =
            self.current_poses_and_norm().map(|(poses, norm)| PoseContext { poses, norm, unview: self.unview.clone() });
        if let Some(ctx) = &pose_ctx {
            self.frames = ctx.poses.iter().map(|p| RayFrame::new(p, &ctx.norm)).collect();
        }
        let mut jobs = self.draw_rays();
        let inside = jobs.iter().filter(|j| j.inside_mask).count().max(1);
        let n = jobs.len().max(1);
        if pose_ctx.is_some() {
            jobs.extend(self.draw_match_rays());
        }
        let match_rays = (jobs.len() - n).max(1);
        let k = self.data.camera.intrinsics;
        let scales = Scales {
            mask_clamp: self.config.mask_clamp.clamp(1e-6, 0.45),
            mask_negative: self.config.mask_negative_weight.max(0.0),
            mask_negative_knee: self.config.mask_negative_knee.clamp(0.0, 1.0),
            colour: 1.0 / inside as f32,
            mask: self.config.weight_mask / n as f32,
            eikonal: self.config.weight_eikonal / (jobs.len() * 2 * self.config.samples_per_ray) as f32,
            matching: self.config.weight_match / match_rays as f32,
            focal: (0.5 * (k.fx + k.fy)) as f32,
        };
        let sampler = SamplerConfig {
            step: self.fields.sdf.cell_size() * 0.5,
            samples: self.config.samples_per_ray,
            coarse_inv_s: self.fields.inv_s().max(32.0),
        };
        let anneal_steps =
            self.anneal_steps.map_or(self.config.anneal_fraction * self.config.steps as f32, |n| n as f32);
        let anneal = (self.step as f32 / anneal_steps.max(1.0)).min(1.0);
        let (fields, occupancy) = (&self.fields, &self.occupancy);
        let ctx =
            StepContext { fields, occupancy, sampler: &sampler, anneal, scales: &scales, poses: pose_ctx.as_ref() };
        // Worker i takes every n-th ray from the i-th, so each gets its share of the match rays (they
        // come last) and of the misses. (Against contiguous halves no change in wall time could be
        // measured on the 2-core machine: its speed varies more than that from minute to minute.)
        let workers = self.workers.len();
        self.workers.par_iter_mut().enumerate().for_each(|(i, w)| {
            w.reset();
            for job in jobs.iter().skip(i).step_by(workers) {
                render_and_backprop(&ctx, job, w);
            }
        });
        let stats = self.apply_gradients(inside, n);
        self.step += 1;
        stats
    }

    /// Puts back fields saved earlier (after a divergence) with fresh optimiser state.
    pub fn restore(&mut self, fields: Fields) {
        self.fields = fields;
        self.adam_sdf = Adam::new(self.fields.sdf.data.len());
        self.adam_colour = Adam::new(self.fields.colour.data.len());
        self.adam_mlp = Adam::new(self.fields.mlp.params.len());
        self.adam_variance = Adam::new(1);
        self.rebuild_workers();
        self.occupancy = Occupancy::from_sdf(&self.fields.sdf, self.occupancy_band());
    }

    /// Optimises the poses too, starting from `initial` (object-to-camera, scan units) with learning
    /// rate `lr` (radians and normalised units per step); frame `held`, if any, stays where it is.
    pub fn optimise_poses(
        &mut self,
        initial: Vec<Isometry3<f64>>,
        held: Option<usize>,
        norm: Normalisation,
        lr: f32,
        start_step: usize,
    ) {
        let n = initial.len();
        self.poses = PoseModel::Corrections(PoseRefinement {
            initial,
            held: held.filter(|&h| h < n),
            pinned: Vec::new(),
            norm,
            params: vec![0.0; 6 * n],
            adam: Adam::new(6 * n),
            lr,
            start_step,
        });
        for w in &mut self.workers {
            w.pose_grad = vec![[0.0; 6]; n];
        }
    }

    /// Keeps `frames` at their initial poses while [`Trainer::optimise_poses`] corrects the others
    /// (nothing to do for other pose models).
    pub fn pin_refined_poses(&mut self, frames: &[usize]) {
        if let PoseModel::Corrections(p) = &mut self.poses {
            p.pinned = frames.iter().copied().filter(|&f| f < p.initial.len()).collect();
        }
    }

    /// The pose corrections being optimised (after [`Trainer::optimise_poses`]), for a checkpoint.
    pub fn pose_refinement(&self) -> Option<&PoseRefinement> {
        match &self.poses {
            PoseModel::Corrections(p) => Some(p),
            _ => None,
        }
    }

    /// Goes on optimising the poses from a checkpointed [`Trainer::pose_refinement`].
    pub fn resume_pose_refinement(&mut self, refinement: PoseRefinement) {
        let n = refinement.initial.len();
        self.poses = PoseModel::Corrections(refinement);
        for w in &mut self.workers {
            w.pose_grad = vec![[0.0; 6]; n];
        }
    }

    /// Takes poses from the Pose MLP (normalised object frame -> ray camera), with `views` mapping raw
    /// camera directions into each frame's ray camera (virtual cameras) when given.
    pub fn use_pose_mlp(&mut self, poses: MlpPoses, views: Option<Vec<nalgebra::Matrix3<f64>>>) {
        let n = poses.frames();
        self.poses = PoseModel::Mlp(Box::new(poses));
        self.unview = views
            .as_ref()
            .map(|v| v.iter().map(|m| m.try_inverse().unwrap_or_else(nalgebra::Matrix3::identity)).collect());
        self.views = views;
        for w in &mut self.workers {
            w.pose_grad = vec![[0.0; 6]; n];
        }
    }

    pub fn pose_mlp(&self) -> Option<&MlpPoses> {
        match &self.poses {
            PoseModel::Mlp(p) => Some(p),
            _ => None,
        }
    }

    pub fn pose_mlp_mut(&mut self) -> Option<&mut MlpPoses> {
        match &mut self.poses {
            PoseModel::Mlp(p) => Some(p),
            _ => None,
        }
    }

    /// Restricts (or, with None, frees) the frames rays are drawn from.
    pub fn set_pool(&mut self, pool: Option<RayPool>) {
        self.pool = pool;
    }

    /// Matches to draw match-loss rays from (only between frames the pool allows).
    pub fn set_matches(&mut self, matches: Arc<Vec<PairRays>>) {
        self.matches = matches;
    }

    /// Re-initialises the shape and colour networks (the method's shape reset); poses are kept.
    pub fn reset_fields(&mut self) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed ^ (self.step as u64).wrapping_mul(0x2545_f491));
        self.restore(Fields::new(&self.config.fields, &mut rng));
    }

    /// The current object-to-camera poses, when they are optimised (ray cameras for the Pose MLP).
    pub fn current_poses(&self) -> Option<Vec<Isometry3<f64>>> {
        self.current_poses_and_norm().map(|(p, _)| p)
    }

    fn current_poses_and_norm(&self) -> Option<(Vec<Isometry3<f64>>, Normalisation)> {
        match &self.poses {
            PoseModel::Fixed => None,
            PoseModel::Corrections(p) => Some((p.current(), p.norm)),
            PoseModel::Mlp(p) => Some((p.poses(), Normalisation { centre: [0.0; 3], scale: 1.0 })),
        }
    }

    fn ray_camera_dir(&self, frame: usize, raw: &Vector3<f32>) -> Vector3<f32> {
        match &self.views {
            Some(v) => (v[frame] * raw.cast::<f64>()).normalize().cast::<f32>(),
            None => *raw,
        }
    }

    /// The optimiser's whole state, for a checkpoint.
    pub fn state(&self, fingerprint: &str) -> super::checkpoint::TrainerState {
        super::checkpoint::TrainerState {
            step: self.step,
            lr_scale: self.lr_scale,
            config: self.config.clone(),
            fingerprint: fingerprint.to_string(),
            fields: self.fields.clone(),
            adam: [self.adam_sdf.clone(), self.adam_colour.clone(), self.adam_mlp.clone(), self.adam_variance.clone()],
            occupancy_cells: self.occupancy.cells(),
            occupancy: self.occupancy.bits().to_vec(),
        }
    }

    /// Goes back to `state` (taken with [`Trainer::state`] from this trainer): fields, optimisers,
    /// step and occupancy; the data, frames, pool and poses stay as they are.
    pub fn rewind(&mut self, state: super::checkpoint::TrainerState) {
        let [sdf, colour, mlp, variance] = state.adam;
        self.fields = state.fields;
        self.adam_sdf = sdf;
        self.adam_colour = colour;
        self.adam_mlp = mlp;
        self.adam_variance = variance;
        self.step = state.step;
        self.lr_scale = state.lr_scale;
        self.rebuild_workers();
        self.occupancy = Occupancy::from_bits(state.occupancy_cells, state.occupancy)
            .unwrap_or_else(|| Occupancy::from_sdf(&self.fields.sdf, self.occupancy_band()));
    }

    /// A trainer that continues from a checkpointed state.
    pub fn from_state(state: super::checkpoint::TrainerState, data: Arc<TrainData>, frames: Vec<RayFrame>) -> Self {
        let mut t = Self::new(state.config.clone(), data, frames);
        t.rewind(state);
        t
    }

    fn draw_rays(&mut self) -> Vec<RayJob> {
        // Seeded by the step, so that a run resumed from a checkpoint draws the same rays.
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.config.seed ^ (self.step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let data = &self.data;
        let (w, h) = (data.camera.intrinsics.width as usize, data.camera.intrinsics.height as usize);
        (0..self.config.rays_per_step)
            .map(|_| {
                let f = match &self.pool {
                    Some(pool) if !pool.newest.is_empty() => {
                        if pool.earlier.is_empty() || rng.random::<f32>() < pool.newest_fraction {
                            pool.newest[rng.random_range(0..pool.newest.len())]
                        } else {
                            pool.earlier[rng.random_range(0..pool.earlier.len())]
                        }
                    }
                    _ => data.usable[rng.random_range(0..data.usable.len())],
                };
                let frame = &data.frames[f];
                let pixel = if rng.random::<f32>() < self.config.background_rays || frame.near_pixels.is_empty() {
                    rng.random_range(0..w * h)
                } else {
                    frame.near_pixels[rng.random_range(0..frame.near_pixels.len())] as usize
                };
                let rf = &self.frames[f];
                let rgb = frame.rgb[pixel].map(|c| f32::from(c) / 255.0);
                let d_cam = self.ray_camera_dir(f, &data.directions[pixel]);
                RayJob {
                    origin: rf.origin,
                    dir: rf.camera_to_object * d_cam,
                    rgb,
                    inside_mask: frame.mask[pixel],
                    mask_unknown: frame.uncertain[pixel],
                    seed: rng.random(),
                    frame: f as u32,
                    d_cam,
                    matched: None,
                }
            })
            .collect()
    }

    /// Match-loss rays: from pairs whose frames the pool allows, favouring pairs with a newest frame
    /// as the ray split does; each match gives a ray from either end.
    fn draw_match_rays(&self) -> Vec<RayJob> {
        if self.config.weight_match <= 0.0 || self.matches.is_empty() || self.config.match_rays == 0 {
            return Vec::new();
        }
        let allowed = |f: usize| self.pool.as_ref().is_none_or(|p| p.newest.contains(&f) || p.earlier.contains(&f));
        let newest = |f: usize| self.pool.as_ref().is_some_and(|p| p.newest.contains(&f));
        let pairs: Vec<&PairRays> =
            self.matches.iter().filter(|p| allowed(p.a) && allowed(p.b) && !p.points.is_empty()).collect();
        if pairs.is_empty() {
            return Vec::new();
        }
        let fresh: Vec<&PairRays> = pairs.iter().copied().filter(|p| newest(p.a) || newest(p.b)).collect();
        let fraction = self.pool.as_ref().map_or(0.0, |p| p.newest_fraction);
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.config.seed ^ (self.step as u64 + 7).wrapping_mul(0x51_7cc1_b727_220a));
        (0..self.config.match_rays)
            .map(|_| {
                let set = if !fresh.is_empty() && rng.random::<f32>() < fraction { &fresh } else { &pairs };
                let pair = set[rng.random_range(0..set.len())];
                let m = pair.points[rng.random_range(0..pair.points.len())];
                let (from, to, dir, target) = if rng.random::<bool>() {
                    (pair.a, pair.b, m.dir_a, m.norm_b)
                } else {
                    (pair.b, pair.a, m.dir_b, m.norm_a)
                };
                let rf = &self.frames[from];
                let d_cam = self.ray_camera_dir(from, &dir);
                RayJob {
                    origin: rf.origin,
                    dir: rf.camera_to_object * d_cam,
                    rgb: [0.0; 3],
                    inside_mask: true,
                    mask_unknown: true,
                    seed: rng.random(),
                    frame: from as u32,
                    d_cam,
                    matched: Some(MatchTarget { frame: to as u32, point: target }),
                }
            })
            .collect()
    }

    fn apply_gradients(&mut self, inside: usize, rays: usize) -> StepStats {
        let f = match self.phase_schedule {
            Some((origin, s)) => s.factor(self.step.saturating_sub(origin)),
            None => self.schedule().factor(self.step),
        } * self.lr_scale;
        let variance_floor = self.variance_floor();
        let (first, rest) = self.workers.split_at_mut(1);
        let smooth = self.config.weight_smooth;
        let master = &mut first[0];
        let others: Vec<&GridGrad> = rest.iter().map(|w| &w.sdf_grad).collect();
        master.sdf_grad.merge_from_all(&others);
        let others: Vec<&GridGrad> = rest.iter().map(|w| &w.colour_grad).collect();
        master.colour_grad.merge_from_all(&others);
        for w in rest.iter() {
            for (a, b) in master.mlp_grad.iter_mut().zip(&w.mlp_grad) {
                *a += b;
            }
            master.d_variance += w.d_variance;
            master.colour_l1 += w.colour_l1;
            master.mask_bce += w.mask_bce;
            master.eikonal += w.eikonal;
            master.match_px += w.match_px;
            master.match_rays += w.match_rays;
            master.samples += w.samples;
            master.composited += w.composited;
            for (a, b) in master.pose_grad.iter_mut().zip(&w.pose_grad) {
                for k in 0..6 {
                    a[k] += b[k];
                }
            }
        }
        if smooth > 0.0 {
            add_laplacian_grad(&self.fields.sdf, &mut master.sdf_grad, smooth);
        }
        let c = &self.config;
        // Adam moves every touched voxel by about the learning rate: keep that a fixed fraction of a
        // cell as the grid is refined, or a fine grid turns noisy.
        let cell_scale = (c.fields.sdf_res.max(2) - 1) as f32 / (self.fields.sdf.res - 1) as f32;
        if !self.freeze_fields {
            let lr_sdf = c.lr_sdf * f * cell_scale;
            let block = GridGrad::BLOCK_VOXELS;
            let (sdf, colour) = (&master.sdf_grad, &master.colour_grad);
            self.adam_sdf.update_blocks(&mut self.fields.sdf.data, &sdf.grad, sdf.blocks(), block, 1, lr_sdf);
            let ch = self.fields.colour.channels;
            let lr_colour = c.lr_colour * f;
            self.adam_colour.update_blocks(
                &mut self.fields.colour.data,
                &colour.grad,
                colour.blocks(),
                block,
                ch,
                lr_colour,
            );
            self.adam_mlp.update(&mut self.fields.mlp.params, &master.mlp_grad, c.lr_mlp * f);
            let mut variance = [self.fields.variance];
            self.adam_variance.update(&mut variance, &[master.d_variance], c.lr_variance * f);
            self.fields.variance = variance[0].max(variance_floor);
        }
        match &mut self.poses {
            PoseModel::Corrections(p) if self.step >= p.start_step => {
                let mut grad: Vec<f32> = master.pose_grad.iter().flat_map(|g| g.map(|v| v as f32)).collect();
                for h in p.held.iter().chain(&p.pinned) {
                    grad[6 * h..6 * h + 6].iter_mut().for_each(|g| *g = 0.0);
                }
                p.adam.update(&mut p.params, &grad, p.lr * f);
            }
            PoseModel::Mlp(p) => p.apply_gradients(&master.pose_grad, f),
            _ => {}
        }
        let match_px = if master.match_rays > 0 { (master.match_px / master.match_rays as f64) as f32 } else { 0.0 };
        let colour_l1 = (master.colour_l1 / inside as f64) as f32;
        let mask_bce = (master.mask_bce / rays as f64) as f32;
        let eikonal = (master.eikonal / master.samples.max(1) as f64) as f32;
        StepStats {
            step: self.step,
            loss: colour_l1 + c.weight_mask * mask_bce + c.weight_eikonal * eikonal,
            colour_l1,
            mask_bce,
            eikonal,
            match_px,
            inv_s: self.fields.inv_s(),
            rays,
            samples: master.samples,
            composited: master.composited,
            occupied: self.occupancy.fraction(),
            lr_factor: f,
        }
    }
}

/// Gradient of (weight / 2) sum_v |V_v - mean of its 6 neighbours|^2 over the touched voxels
/// (the neighbours' own terms are left out: a cheap, local smoothing pull).
fn add_laplacian_grad(grid: &crate::field::grid::Grid, grad: &mut GridGrad, weight: f32) {
    let r = grid.res;
    let n = grad.touched_count().max(1) as f32;
    let d = &grid.data;
    grad.for_each_touched(|v, g| {
        let v = v as usize;
        let (i, j, k) = (v % r, (v / r) % r, v / (r * r));
        if i == 0 || j == 0 || k == 0 || i + 1 == r || j + 1 == r || k + 1 == r {
            return;
        }
        let mean = (d[v - 1] + d[v + 1] + d[v - r] + d[v + r] + d[v - r * r] + d[v + r * r]) / 6.0;
        g[0] += weight * (d[v] - mean) / n;
    });
}
