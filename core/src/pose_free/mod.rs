//! Pose-free reconstruction (METHOD.md, Secs. 3.3-3.5): per-frame virtual cameras, segment-free
//! progressive training with the Pose MLP, the match loss and shape resets, then virtual -> real by
//! RANSAC EPnP and a global refinement with per-frame 6-DoF poses in the real camera.

pub mod bundle;
pub mod cameras;
pub mod checkpoint;
pub mod diagnose;
pub mod pose_graph;
pub mod progressive_bundle;
pub mod register;
pub mod to_real;

use crate::field::fields::Fields;
use crate::matching::{MatchSet, PairMatches};
use crate::mesh::extract::{extract_surface, remove_floaters};
use crate::mesh::{LengthUnit, TriMesh};
use crate::pose_mlp::PoseMlpConfig;
use crate::reconstruct::{FramesProgress, PhaseTime, Progress, ReconstructError, extract_coloured_mesh, warn_skipped};
use crate::scan::Scan;
use crate::train::adam::Schedule;
use crate::train::data::{Normalisation, RayFrame, TrainData};
use crate::train::mlp_poses::MlpPoses;
use crate::train::trainer::{MatchEnds, PairRays, RayPool, StepStats, TrainConfig, Trainer};
use cameras::{CameraModel, RayCamera, ray_camera};
use nalgebra::{Isometry3, Matrix3, Point2, UnitQuaternion, Vector3};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// File name of a pose-free run's checkpoint in its output folder (its loop state sits beside it, as
/// `.json`).
pub const POSE_FREE_CHECKPOINT: &str = "checkpoint_pose_free.bin";

/// The method's settings; the defaults are what the README's figures were measured with.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default)]
pub struct PoseFreeConfig {
    /// Field settings of progressive training (its `steps` is ignored: the schedule below rules).
    pub train: TrainConfig,
    pub camera: CameraModel,
    /// Six DoF in the virtual camera (the centre may leave the axis); always six in the real one.
    pub six_dof: bool,
    pub match_loss: bool,
    /// Matches between frames up to this far apart are used.
    pub match_interval: usize,
    /// Loop closures in the matches (pairs farther apart that see the same side again) are used too.
    pub loop_closures: bool,
    pub reset: bool,
    pub reset_degrees: f64,
    pub group_size: usize,
    /// Steps on the first group alone, then per added group.
    pub first_steps: usize,
    pub steps_per_group: usize,
    /// Steps to re-learn the shape after a reset, poses held.
    pub recovery_steps: usize,
    /// Steps with all frames at the end of progressive training.
    pub final_steps: usize,
    /// Every this many groups, a block of `consolidate_steps` with rays from all frames so far alike
    /// (poses free): early frames, whose turn the first thin-baseline shape mis-scales, keep being
    /// corrected as the shape improves. 0: never. Measured on the 100-frame occluded can: every 5
    /// groups took AUC_ATE from 3.48 to 4.27; every 2 lost frames 90-98.
    pub consolidate_every: usize,
    /// Every this many groups (0: never, the default), the poses of the frames added so far are
    /// adjusted to their matches (`progressive_bundle`: the bundle adjustment of step 7, in the ray
    /// cameras, with `bundle`'s settings), the shape re-fitted to them with the poses held
    /// (`consolidate_steps`), and training goes on from there. It kept the two fast-turning boxes
    /// the default loses and left most steady scans as they were, but lost the seed-4 gelatin box
    /// the default keeps (its distances drift), so it is off by default (README, "the bundle
    /// adjustment during progressive training").
    #[serde(default)]
    pub progressive_bundle_every: usize,
    pub consolidate_steps: usize,
    /// A new frame starts where its matches to trained frames place it on the current surface
    /// (RANSAC EPnP, `register`) rather than at constant velocity, when enough of them agree.
    pub register: bool,
    /// EPnP inlier threshold of that registration, pixels.
    pub register_threshold_px: f64,
    /// Steps per new group with the fields frozen before joint training: the new frames are first
    /// registered to the current shape, so the shape cannot bend to absorb their misalignment.
    pub track_steps: usize,
    pub newest_fraction: f32,
    /// Frames whose group trained with its poses held stay there for the rest of progressive
    /// training (the other frames' steps would otherwise move them through the shared Pose MLP).
    /// Off by default: measured on one scan only (the 100-frame occluded mustard: RPE_r 5.2 -> 2.1
    /// degrees, the flip across its textureless base gone), and an object with few matches
    /// everywhere would then follow constant velocity alone.
    pub pin_held: bool,
    /// During progressive training, a frame that joined more than this many frames before the
    /// newest stays where it is (0: never): an incremental reconstruction's window. Without it,
    /// the shared Pose MLP lets every later group nudge every earlier frame, and those nudges add
    /// up (on the 100-frame occluded can, steps of 4 degrees became 16-30 long after they were
    /// trained, and the run lost track; with 20: AUC_ATE 6.6, RPE_r 1.5 degrees, HD_RMSE 2.2 mm).
    /// Its cost: the 100-frame occluded mustard, which kept track to the end without it, loses its
    /// frames after ~76 with it (README, pose-free figures).
    pub pin_after: usize,
    /// At a shape reset, every frame added so far stays where it is for the rest of progressive
    /// training: their poses came from the trained shape, and the fresh one is too weak to revise
    /// them (without it, on the 100-frame occluded can, the 40 steps after a reset moved the frames
    /// of the window by up to 12 degrees, and the next ones ran away).
    pub pin_at_reset: bool,
    pub pose_lr: f32,
    pub pose_mlp: PoseMlpConfig,
    /// The real-camera refinement (off: the "VC only" ablation).
    pub refine: bool,
    pub refine_train: TrainConfig,
    pub refine_pose_lr: f32,
    /// The refinement holds the first frame's pose fixed (off: every frame is corrected, and the
    /// trained fields keep the reconstruction's frame in place).
    pub refine_hold_first: bool,
    /// Progressive training starts at the first frame with matches to the next two (see
    /// `start_index`), and the frames before it join last, backwards. Off by default: on the
    /// Blender mustard it kept progressive training on track better (one step thrown instead of
    /// nine), but the refinement lost the frames joined backwards, and more (README).
    pub start_where_matched: bool,
    /// In the global refinement, frames with fewer than [`MIN_MATCHES`] matches to any other frame
    /// are not corrected: they are put between their matched neighbours at constant velocity (after
    /// each solve of the rotations, and at the end), and hold there (see `unmatched_frames`). Off by
    /// default: on the Blender and the synthetic mustard it improved RPE but not the shape (README).
    pub refine_interpolate_unmatched: bool,
    /// Before the refinement, the rotations are solved again from the chain and the matched pairs'
    /// relative rotations measured on the trained surface (`pose_graph`): a loop closure's
    /// correction spread over the frames between its ends, which the refinement cannot do.
    pub pose_graph: bool,
    /// Refinement steps after which the rotations are solved again the same way, on the refined
    /// surface (with `pose_graph`; empty: only before the refinement). By default at a quarter, a half
    /// and three quarters of the steps: each solve moves the frames less than the one before (on the
    /// sugar box 12, 6, 4 and 2 degrees in the median), and once in the middle left the sugar box's
    /// drift where three solves take it out (AUC_ATE 6.76 -> 8.61).
    pub pose_graph_again: Vec<usize>,
    /// A solve of the rotations that uses fewer than `pose_graph_guard_loops` measurements across
    /// loop closures is kept only if the trained surface's silhouettes under the solved poses agree
    /// with the masks at most this much (mean IoU) worse than before (None: every solve kept).
    /// Without loop closures a solve has no evidence beyond the adjacent pairs, whose biases add up
    /// along the scan: on the seed-4 gelatin box (one loop-closure pair) the solves moved the frames
    /// by 59 degrees in the median, cost 0.14-0.16 of the IoU and lost 31 frames (README). The
    /// silhouettes cannot judge a solve that closes loops: the surface was fitted to the poses
    /// before, so any large correction costs IoU: the seed-3 gelatin box's (8 loop-closure pairs, 39
    /// degrees, 0.12-0.15 of the IoU) were right, and undoing them took its AUC_ATE from 8.32 to
    /// 6.66. Kept or not as a whole: undone frame by frame, the frames left solved and those undone
    /// tear apart where they meet. Off by default: it undid the seed-4 sugar box's right solves (no
    /// loop closures; AUC_ATE 7.07 -> 4.26) and took the mustard and the Blender scan further off
    /// (0.50 -> 0.28, 0.32 -> 0.16); `POSE_GRAPH_GUARD_IOU` is the tolerance it had (README).
    pub pose_graph_guard: Option<f64>,
    /// Measurements across loop closures from which a solve is kept without the guard above.
    pub pose_graph_guard_loops: usize,
    /// The solves' relative rotations fitted with each marched surface point's depth uncertain by
    /// this fraction of the object's size as the pair's matches see it (None: the points as
    /// marched). On noisy depths a fixed-point fit turns too little, the more so the thinner the
    /// object (the errors-in-variables bias of `pnp::refine_pose_uncertain_depth`): 15-19 % on
    /// the seed-4 gelatin box, and a solve with no loop closures takes the bias on. Off by
    /// default: with 0.15 the gelatin box's turns came out right (and its AUC_ATE went from 4.40 to
    /// 6.97 without the guard), but the seed-4 sugar box's gap-1 turns 27 % too large (README).
    pub pose_graph_depth_uncertainty: Option<f64>,
    /// After the refinement, the poses are bundle-adjusted on the matches alone (`bundle`): every
    /// point matched into several frames gets its own depth, so the surface the refinement measured
    /// the matches on no longer trades against the turn. Off: the "no bundle adjustment" ablation.
    pub bundle_adjust: bool,
    pub bundle: bundle::BundleConfig,
    /// A second bundle adjustment with this looser translation prior (a fraction of the camera
    /// distance, as `bundle.translation_sigma`), its own surface fitted; the masks take it where
    /// its silhouettes agree clearly better (None: the one adjustment).
    pub bundle_loose_translation_sigma: Option<f64>,
    /// After the bundle adjustment, the fields are trained afresh with the adjusted poses held
    /// fixed, as with known poses (None: the mesh is the refinement's). The refinement's surface was
    /// fitted to its own poses, whose turn it traded against (the seed-4 cracker box: 3.49 mm
    /// HD_RMSE, 1.18 mm fitted afresh to the adjusted poses).
    pub surface_fit: Option<TrainConfig>,
    /// EPnP inlier threshold, pixels.
    pub pnp_threshold_px: f64,
    /// A frame whose silhouette IoU with its mask falls below this is reported as lost.
    pub lost_iou: f64,
    /// So is a frame whose silhouette covers less than this fraction of its mask
    /// ([`diagnose::Agreement::coverage`]): a hand lowers the IoU of a right pose, not its
    /// coverage. Every frame of four runs that kept track (the seed-3 boxes, default and guided
    /// matches) covered at least 0.986 of its mask, the ground truth at least 0.998; the Blender
    /// scan's run (AUC_ATE 0.32, HD_RMSE 8.6 mm) fell to 0.83-0.85 over frames 20-29 and to 0.26
    /// at frame 50, where the IoU named 6 frames. A mask that takes in background lowers it too
    /// (what the frame is flagged for then is the disagreement), hence the margin below 0.98.
    pub lost_coverage: f64,
    /// The refinement ending with a NeuS sharpness (`inv_s`) below this is reported as a blurred
    /// surface: frames that disagree on where the surface is keep it soft, while a trajectory the
    /// shape has followed passes the silhouette check above. At the end of the refinement, runs
    /// that kept track reached 220-476 (default preset, eight runs, AUC_ATE 6.35-9.00) and 449-791
    /// (fast); runs that did not, 3-158: the Blender scan 37-63, the seed-4 gelatin box 51, the
    /// 40-frame can without the match loss 117 (AUC_ATE 0.69, no frame flagged), the drifting
    /// seed-3 mustard 158 (AUC_ATE 0.50). Between the highest of those and the lowest good run (a
    /// thin margin: a warning, not a failure).
    pub blurred_inv_s: f32,
    pub seed: u64,
    /// With a checkpoint path: seconds between checkpoints of progressive training (taken between
    /// groups; 0: after every group).
    pub checkpoint_every_s: f64,
}

impl Default for PoseFreeConfig {
    fn default() -> Self {
        // Both phases start from the same grids; the refinement takes over the progressive fields.
        let fields = crate::field::fields::FieldConfig {
            sdf_res: 48,
            colour_res: 48,
            view_dependent: false,
            // The first frames' turn is only as large as the initial shape's depth allows: a small
            // turn of a deep surface moves the texture as far as a larger one of a shallow surface.
            // The 0.5 sphere (the object's mask is 0.7 across) put a flat box's face three times too
            // far in front of its centre, and progressive training turned its first frames at a third
            // to a half of their true speed (sugar box: 1-2 degrees a frame for 4); a smaller sphere
            // errs less on flat objects and, as measured, not on round ones either.
            init_radius: 0.3,
            ..Default::default()
        };
        let train = TrainConfig {
            rays_per_step: 1024,
            fields,
            upsample: Vec::new(),
            warmup_steps: 10,
            // Measured on 40 frames of the can scan: 0.01 -> 0.2 cut the drift by a quarter.
            weight_match: 0.2,
            ..TrainConfig::default()
        };
        // Three times the steps and eight times the pose learning rate of the first version: the
        // poses were the slow part (100-frame occluded sugar box: HD_RMSE 4.91 -> 2.99 mm at 2400
        // steps, 2.77 at 4000; the box's thickness 37 % -> 19 % too large at 2400; eight times the
        // rate alone: 3.85 mm, sixteen: 4.08). The grids are upsampled and the rotations solved
        // again at the same fractions of the steps (`with_refine_steps`).
        let refine_train = TrainConfig {
            steps: REFINE_STEPS,
            fields,
            upsample: refine_upsampling(REFINE_STEPS),
            warmup_steps: 50,
            anneal_fraction: 0.0,
            // The paper's refinement has no match loss; with the loop closures it is what ties the
            // scan's ends together (100-frame occluded can: RPE_r 1.61 -> 1.45 degrees, HD 2.32 -> 1.99 mm).
            weight_match: 0.2,
            ..TrainConfig::default()
        };
        Self {
            train,
            camera: CameraModel::Paper,
            six_dof: false,
            match_loss: true,
            match_interval: 10,
            loop_closures: true,
            reset: true,
            reset_degrees: 60.0,
            group_size: 1,
            first_steps: 300,
            steps_per_group: 40,
            recovery_steps: 150,
            final_steps: 200,
            consolidate_every: 5,
            consolidate_steps: 60,
            progressive_bundle_every: 0,
            track_steps: 0,
            register: true,
            register_threshold_px: 4.0,
            newest_fraction: 0.8,
            pin_held: false,
            pin_after: 20,
            pin_at_reset: true,
            pose_lr: 1e-3,
            pose_mlp: PoseMlpConfig::default(),
            refine: true,
            refine_train,
            refine_pose_lr: 4e-3,
            refine_hold_first: false,
            start_where_matched: false,
            refine_interpolate_unmatched: false,
            pose_graph: true,
            pose_graph_again: vec![REFINE_STEPS / 4, REFINE_STEPS / 2, 3 * REFINE_STEPS / 4],
            pose_graph_guard: None,
            pose_graph_guard_loops: 6,
            pose_graph_depth_uncertainty: None,
            bundle_adjust: true,
            bundle: bundle::BundleConfig::default(),
            bundle_loose_translation_sigma: Some(0.1),
            surface_fit: Some(crate::reconstruct::Preset::Default.config()),
            pnp_threshold_px: 3.0,
            lost_iou: 0.5,
            lost_coverage: 0.85,
            blurred_inv_s: 180.0,
            seed: 0,
            checkpoint_every_s: crate::reconstruct::CHECKPOINT_EVERY_S,
        }
    }
}

/// The global refinement's steps by default (the fast preset runs 2400).
const REFINE_STEPS: usize = 4000;

/// Where a refinement of `steps` upsamples its grids: to 96^3 at a quarter of its steps (once the
/// poses have settled on the coarse grid), to 128^3 at three fifths.
fn refine_upsampling(steps: usize) -> Vec<(usize, usize, usize)> {
    vec![(steps / 4, 96, 64), (steps * 3 / 5, 128, 96)]
}

impl PoseFreeConfig {
    /// The same settings with a refinement of `steps` steps: its grids upsampled and its rotations
    /// solved again at the same fractions of them.
    pub fn with_refine_steps(mut self, steps: usize) -> Self {
        let old = self.refine_train.steps.max(1);
        self.refine_train.upsample = refine_upsampling(steps);
        self.pose_graph_again = self.pose_graph_again.iter().map(|&s| s * steps / old).collect();
        self.refine_train.steps = steps;
        self
    }
}

/// A frame's virtual-camera result, for `virtual_poses.json`.
#[derive(Debug, Clone, Serialize)]
pub struct VirtualFrame {
    pub frame: usize,
    /// Object (normalised) -> ray camera, 4x4 rows.
    pub pose: [[f64; 4]; 4],
    pub rotation_deg: f64,
    pub distance: f64,
    pub camera: RayCamera,
}

/// Per-frame diagnosis after the run.
#[derive(Debug, Clone, Serialize)]
pub struct FrameReport {
    pub frame: usize,
    pub silhouette_iou: Option<f64>,
    /// The fraction of the mask the silhouette covers (see [`PoseFreeConfig::lost_coverage`]).
    pub mask_coverage: Option<f64>,
    pub pnp_inliers: Option<f64>,
    pub lost: bool,
    /// Progressive training held its pose at constant velocity: few matches to the frames before,
    /// or its group's first training threw a frame (a step several times the recent ones).
    pub held: bool,
}

#[derive(Debug, Clone)]
pub struct PoseFreeResult {
    /// In normalised units (the scale of a monocular result is unknown).
    pub mesh: TriMesh,
    /// Real camera, object (normalised) -> camera; None where the frame has no estimate.
    pub poses: Vec<Option<Isometry3<f64>>>,
    pub virtual_frames: Vec<VirtualFrame>,
    pub frames: Vec<FrameReport>,
    pub resets: Vec<usize>,
    pub last: StepStats,
    pub phases: Vec<PhaseTime>,
    pub samples_per_second: f64,
    pub skipped_frames: Vec<usize>,
    pub matches_used: usize,
    /// The refinement ended on a blurred surface ([`PoseFreeConfig::blurred_inv_s`]; never without
    /// a refinement, whose progressive training ends soft after a shape reset).
    pub blurred_surface: bool,
    /// The trained fields, for baking a texture or re-meshing; `normalisation` maps their unit
    /// sphere to the mesh's units (the identity unless the surface was fitted afresh).
    pub fields: Fields,
    pub normalisation: Normalisation,
}

impl PoseFreeResult {
    pub fn lost_frames(&self) -> Vec<usize> {
        self.frames.iter().filter(|f| f.lost).map(|f| f.frame).collect()
    }

    /// The frames whose poses progressive training held at constant velocity (see `FrameReport`).
    pub fn held_frames(&self) -> Vec<usize> {
        self.frames.iter().filter(|f| f.held).map(|f| f.frame).collect()
    }

    /// The poses of the frames that kept track (None for lost ones): what may paint a texture.
    pub fn trusted_poses(&self) -> Vec<Option<Isometry3<f64>>> {
        self.poses.iter().enumerate().map(|(f, p)| p.filter(|_| !self.frames.get(f).is_some_and(|r| r.lost))).collect()
    }
}

/// Each frame's diagnosis: the silhouette of `mesh` under its pose against its mask.
fn frame_reports(
    mesh: &TriMesh,
    poses: &[Option<Isometry3<f64>>],
    data: &TrainData,
    real: &[Option<to_real::RealPose>],
    held_frames: &[bool],
    config: &PoseFreeConfig,
) -> Vec<FrameReport> {
    // Its own generator: a run resumed in the refinement has not drawn EPnP's points.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(1));
    let check_points = mesh.sample_surface(8000, &mut rng);
    (0..poses.len())
        .map(|f| {
            let agreement =
                poses[f].map(|p| diagnose::agreement(&check_points, &p, &data.camera, &data.frames[f].mask));
            let off = |a: &diagnose::Agreement| a.iou < config.lost_iou || a.coverage < config.lost_coverage;
            FrameReport {
                frame: f,
                silhouette_iou: agreement.map(|a| a.iou),
                mask_coverage: agreement.map(|a| a.coverage),
                pnp_inliers: real[f].map(|r| r.inlier_fraction),
                lost: data.frames[f].mask_area > 0 && agreement.as_ref().is_none_or(off),
                held: held_frames[f],
            }
        })
        .collect()
}

/// The mean silhouette IoU with the masks over the frames with a pose.
fn mean_iou(frames: &[FrameReport]) -> f64 {
    let ious: Vec<f64> = frames.iter().filter_map(|f| f.silhouette_iou).collect();
    if ious.is_empty() { 0.0 } else { ious.iter().sum::<f64>() / ious.len() as f64 }
}

/// How much better (mean silhouette IoU) the looser translation prior's adjustment must agree with
/// the masks to be taken: the two measured differences were 0.05 and 0.07.
const LOOSE_PRIOR_IOU_GAIN: f64 = 0.02;

/// Which adjustment to take, from each one's (frames lost, mean silhouette IoU), the default's
/// first: a later one where it loses no more frames and agrees clearly better with the masks.
fn chosen_adjustment(scores: &[(usize, f64)]) -> Option<usize> {
    let mut chosen: Option<usize> = None;
    for (i, &(lost, iou)) in scores.iter().enumerate() {
        let better = chosen.is_none_or(|c| lost <= scores[c].0 && iou > scores[c].1 + LOOSE_PRIOR_IOU_GAIN);
        if better {
            chosen = Some(i);
        }
    }
    chosen
}

const IDENTITY: Normalisation = Normalisation::IDENTITY;
/// A bundle adjustment whose poses leave the matches further off than this (pixels, median) is not
/// kept: the matcher's checks keep matches within about a pixel of one epipolar geometry, and the
/// adjusted synthetic and Blender scans end at 0.15-0.39 px.
pub(crate) const MAX_BUNDLE_MEDIAN_PX: f64 = 2.0;
const MAX_ROLLBACKS: usize = 3;
/// A frame with fewer matches than this to the frames trained before it has "few matches": its pose
/// is held while its group trains, and a shape reset waits for a newest frame with more.
pub const MIN_MATCHES: usize = 20;
/// How many of the last frames trained set a new frame's constant velocity (and its cap).
const RECENT_FRAMES: usize = 6;
/// Progressive training sends a mesh preview every this many groups.
const PREVIEW_EVERY: usize = 5;

/// Reconstructs the object of `scan` and its pose in every frame from the masks (and `matches`, when
/// the match loss is on) alone.
pub fn reconstruct_pose_free(
    scan: &Scan,
    config: &PoseFreeConfig,
    matches: Option<&MatchSet>,
    progress: &mut dyn FnMut(Progress),
    cancel: &AtomicBool,
) -> Result<PoseFreeResult, ReconstructError> {
    reconstruct_pose_free_resumable(scan, config, matches, None, progress, cancel)
}

/// [`reconstruct_pose_free`] with a checkpoint: progressive training saves its state at `checkpoint`
/// between groups (every `config.checkpoint_every_s`), and a run that finds a checkpoint made with the
/// same settings on the same data continues from it. The checkpoint is removed when the run ends.
pub fn reconstruct_pose_free_resumable(
    scan: &Scan,
    config: &PoseFreeConfig,
    matches: Option<&MatchSet>,
    checkpoint: Option<&Path>,
    progress: &mut dyn FnMut(Progress),
    cancel: &AtomicBool,
) -> Result<PoseFreeResult, ReconstructError> {
    let mut phases = Vec::new();
    let t0 = Instant::now();
    progress(Progress::Phase("loading"));
    let data = TrainData::load(scan)?;
    warn_skipped(&data, progress);
    let n = data.frames.len();
    let width = data.camera.intrinsics.width as usize;
    let cameras: Vec<Option<RayCamera>> =
        data.frames.iter().map(|f| ray_camera(config.camera, &data.camera, &f.mask, width)).collect();
    let views: Vec<Matrix3<f64>> = cameras.iter().map(|c| c.map_or_else(Matrix3::identity, |c| c.view)).collect();
    let fallback = cameras.iter().flatten().next().map_or(1.0, |c| c.base_distance);
    let base: Vec<f64> = cameras.iter().map(|c| c.map_or(fallback, |c| c.base_distance)).collect();
    // Pixel thresholds (registration, EPnP) on the normalised image plane.
    let focal = data.camera.intrinsics.fx.min(data.camera.intrinsics.fy);
    let mut pair_rays = Arc::new(if config.match_loss { match_rays(&data, matches, config) } else { Vec::new() });
    let matches_used: usize = pair_rays.iter().map(|p| p.points.len()).sum();
    if config.match_loss && matches_used == 0 {
        progress(Progress::Warning("no matches between the frames: training without the match loss".into()));
    }
    let usable = data.usable.clone();
    let skipped_frames = data.skipped.clone();
    let fingerprint = format!(
        "{}; {matches_used} matches; {}",
        crate::reconstruct::fingerprint(&data),
        serde_json::to_string(config).unwrap_or_default()
    );
    let data = Arc::new(data);
    phases.push(PhaseTime { phase: "loading", wall_s: t0.elapsed().as_secs_f64() });

    // Progressive training in the ray cameras.
    let t1 = Instant::now();
    let six_dof = config.six_dof || config.camera == CameraModel::Real;
    let mlp_config = PoseMlpConfig { six_dof, ..config.pose_mlp };
    let identity_frames = vec![RayFrame::new(&Isometry3::identity(), &IDENTITY); n];
    let mut train = config.train.clone();
    train.seed = config.seed;
    let resume = match checkpoint.map(|p| checkpoint::load(p, &fingerprint)) {
        Some(Ok(found)) => found,
        Some(Err(why)) => {
            progress(Progress::Warning(format!("{why}: starting afresh")));
            None
        }
        None => None,
    };
    let (mut trainer, state) = match resume {
        Some((trainer_state, state)) => {
            // (A checkpoint of the refinement says so below.)
            if state.refinement.is_none() {
                progress(Progress::Warning(format!(
                    "resuming progressive training from its checkpoint: {} frames added, step {}",
                    state.added.len(),
                    state.step
                )));
            }
            (Trainer::from_state(trainer_state, data.clone(), identity_frames.clone()), state)
        }
        None => {
            let poses = MlpPoses::new(mlp_config, base, config.pose_lr, config.seed);
            let state = checkpoint::Progressive::start(fingerprint.clone(), poses, Some(config.first_steps.max(1)));
            (Trainer::new(train, data.clone(), identity_frames.clone()), state)
        }
    };
    let checkpoint::Progressive {
        next_group,
        mut added,
        mut resets,
        mut reset_ref,
        mut samples,
        anneal_steps,
        poses,
        mut thrown,
        mut dropped_loops,
        refinement: resumed,
        ..
    } = state;
    if !dropped_loops.is_empty() {
        pair_rays = Arc::new(pair_rays.iter().filter(|p| !dropped_loops.contains(&(p.a, p.b))).cloned().collect());
    }
    let mut last = resumed.as_ref().map_or_else(StepStats::default, |r| r.last);
    let mut last_save = Instant::now();
    let start = if config.start_where_matched { start_index(&usable, &pair_rays) } else { 0 };
    if start > 0 {
        progress(Progress::Warning(format!(
            "frames {}-{} have too few matches to start on: progressive training starts at frame {} and adds them last, backwards",
            usable[0],
            usable[start - 1],
            usable[start]
        )));
    }
    let groups = training_groups(&usable, start, config.group_size);
    // The frame the shape is built around: the gauge when the rotations are solved again.
    let first = usable.get(start).copied().unwrap_or(0);
    let mut held_groups = hold_poses(&groups, &pair_rays);
    for &g in &thrown {
        held_groups[g] = true;
    }
    // Progressive training and EPnP, unless the checkpoint found is of the refinement after them
    // (its trainer is then the refinement's, `refine_done` its steps done).
    let (mlp, real, progressive_s, to_real_s, refine_done) = match resumed {
        Some(r) => {
            progress(Progress::Warning(format!(
                "resuming the global refinement from its checkpoint: step {} of {}",
                r.done, trainer.config.steps
            )));
            trainer.resume_pose_refinement(r.poses);
            (poses, r.real, r.progressive_s, r.to_real_s, Some(r.done))
        }
        None => {
            progress(Progress::Phase("progressive training"));
            trainer.use_pose_mlp(poses, (config.camera != CameraModel::Real).then(|| views.clone()));
            trainer.set_matches(pair_rays.clone());
            trainer.anneal_steps = anneal_steps;
            let mut adjustments = ProgressiveAdjustments::default();
            for (g, group) in groups.iter().enumerate().skip(next_group) {
                // Where the group starts from: the motion so far, and the state to go back to if training
                // throws a frame (below). A held group cannot: its poses do not move.
                let mut tail = nearest_in_time(&added, group[0], RECENT_FRAMES);
                tail.sort_unstable();
                // The recent median step, once three frames tell the motion; both guards measure against it.
                let typical = trainer.pose_mlp().filter(|_| tail.len() >= 3).map(|m| m.median_step(&tail));
                let saved =
                    (typical.is_some() && !held_groups[g]).then(|| Snapshot::take(&trainer, &fingerprint)).flatten();
                let steps = if g == 0 { config.first_steps } else { config.steps_per_group };
                // A group whose training throws a frame or drags an earlier one is trained again: first
                // without its loop closures, if it has any (a loop that disagrees with the trajectory by
                // more than the guards allow is more likely wrong than the whole trajectory), then with
                // its poses held at constant velocity.
                loop {
                    add_group(&mut trainer, group, &mut added, &cameras, six_dof)?;
                    let flipped = if g > 0 && config.loop_closures {
                        flipped_loops(&trainer, config, group, &pair_rays, &views, focal)
                    } else {
                        Vec::new()
                    };
                    if !flipped.is_empty() {
                        for (a, b, angle) in &flipped {
                            progress(Progress::Warning(format!(
                                "loop closure ({a}, {b}) alone puts frame {b} {angle:.0} degrees from where the \
                                 motion so far does: it matched a repeated print elsewhere on the object, dropped"
                            )));
                        }
                        let flip = |p: &PairRays| flipped.iter().any(|&(a, b, _)| (p.a, p.b) == (a, b));
                        drop_pairs(&mut trainer, &mut pair_rays, &mut dropped_loops, flip);
                    }
                    if g > 0 && config.register {
                        register_group(&mut trainer, config, group, &pair_rays, &views, focal, typical);
                    }
                    reset_ref.get_or_insert(group[0]);
                    let block = GroupBlock { group, added: &added, steps, track: g > 0, hold: held_groups[g] };
                    train_group(&mut trainer, config, &block, cancel, &mut samples, &mut last, progress)?;
                    if held_groups[g] {
                        pin(&mut trainer, config, group);
                    }
                    let held_frame = |f: usize| groups.iter().zip(&held_groups).any(|(gr, &h)| h && gr.contains(&f));
                    let (Some(saved), Some(typical)) = (saved.as_ref(), typical) else { break };
                    let Some(why) = trainer.pose_mlp().and_then(|m| {
                        let thrown = thrown_step(&saved.mlp, m, &added, typical)
                            .map(|(f, d)| format!("frame {f} turned {d:.0} degrees in one step"));
                        let trained = &added[..added.len() - group.len()];
                        thrown.or_else(|| {
                            dragged_frame(&saved.mlp, m, trained, typical, &held_frame)
                                .map(|(f, d)| format!("frame {f}, trained before, was moved {d:.0} degrees"))
                        })
                    }) else {
                        break;
                    };
                    saved.clone().restore(&mut trainer);
                    added.truncate(added.len() - group.len());
                    // The group's loop closures to frames trained before it (those to later frames are not
                    // in play yet).
                    let closing = |p: &PairRays| {
                        p.loop_closure
                            && ((group.contains(&p.a) && added.contains(&p.b))
                                || (group.contains(&p.b) && added.contains(&p.a)))
                    };
                    // (Once dropped, none are left: the second time round this goes on to hold the poses.)
                    if pair_rays.iter().any(closing) {
                        progress(Progress::Warning(format!(
                            "{why} (typical step {:.1}): group trained again without its loop closures",
                            typical.to_degrees()
                        )));
                        drop_pairs(&mut trainer, &mut pair_rays, &mut dropped_loops, closing);
                        continue;
                    }
                    progress(Progress::Warning(format!(
                        "{why} (typical step {:.1}): group trained again with its poses held at constant velocity",
                        typical.to_degrees()
                    )));
                    add_group(&mut trainer, group, &mut added, &cameras, six_dof)?;
                    held_groups[g] = true;
                    thrown.push(g);
                    let block = GroupBlock { group, added: &added, steps, track: false, hold: true };
                    train_group(&mut trainer, config, &block, cancel, &mut samples, &mut last, progress)?;
                    pin(&mut trainer, config, group);
                    break;
                }
                if let Some(m) = trainer.pose_mlp_mut() {
                    pin_outside_window(m, &added, config.pin_after);
                }
                if let Some(mlp) = trainer.pose_mlp() {
                    let mut virtual_poses = vec![None; n];
                    for &f in &added {
                        virtual_poses[f] = Some(mlp.pose(f));
                    }
                    // A mesh now and then (the grid is coarse here: tens of milliseconds).
                    let preview =
                        (g % PREVIEW_EVERY == 0).then(|| extract_coloured_mesh(&trainer, &IDENTITY).ok()).flatten();
                    progress(Progress::Frames(Box::new(FramesProgress {
                        added: added.len(),
                        total: usable.len(),
                        colour_l1: last.colour_l1,
                        match_px: last.match_px,
                        virtual_poses,
                        preview,
                    })));
                }
                if config.progressive_bundle_every > 0
                    && g > 0
                    && g % config.progressive_bundle_every == 0
                    && added.len() >= PROGRESSIVE_BUNDLE_MIN_FRAMES
                {
                    let t = Instant::now();
                    let mut is_added = vec![false; n];
                    added.iter().for_each(|&f| is_added[f] = true);
                    let pairs = progressive_bundle::in_ray_cameras(&pair_rays, &views, &is_added);
                    let before = trainer.pose_mlp().cloned();
                    let mut done =
                        progressive_bundle::adjust_added(&mut trainer, &pairs, focal, first, &added, &config.bundle);
                    // Undone where it throws a step, as a group's training would be: a frame with
                    // few matches is barely held by the solve, and its neighbours' evidence can
                    // swing it far (the Blender scan's held stretches: a frame turned 104 degrees).
                    if let (Ok(_), Some(before), Some(typical)) = (&done, before, typical)
                        && let Some((f, d)) = trainer.pose_mlp().and_then(|m| thrown_step(&before, m, &added, typical))
                    {
                        progress(Progress::Warning(format!(
                            "adjusting the poses to the matches after frame {} turned frame {f} {d:.0} degrees in one \
                             step (typical step {:.1}): undone",
                            group[group.len() - 1],
                            typical.to_degrees()
                        )));
                        if let Some(m) = trainer.pose_mlp_mut() {
                            *m = before;
                        }
                        done = Err(progressive_bundle::NotAdjusted::ThrewStep);
                    }
                    adjustments.record(done.as_ref(), t.elapsed().as_secs_f64());
                    if done.is_ok() && config.consolidate_steps > 0 {
                        // The shape follows the adjusted poses before they may move again: fitted to
                        // the old ones, it would pull them back (or throw a frame) in the next groups.
                        fit_shape_to_poses(&mut trainer, &added, config.consolidate_steps, cancel, &mut |s| {
                            samples += s.samples;
                            progress(Progress::Step(*s));
                        })
                        .map_err(|e| e.at_frame(group[0]))?;
                    }
                }
                if config.consolidate_every > 0 && g > 0 && g % config.consolidate_every == 0 {
                    // Undone if it throws a step, as a group's training would be: with every frame's
                    // pose free, the frames held on a textureless stretch have nothing but the colour
                    // to keep them (the mustard's base: steps of 6 degrees became 24-32).
                    let saved = typical.and_then(|t| Some((t, Snapshot::take(&trainer, &fingerprint)?)));
                    let pool = RayPool { newest: added.clone(), earlier: Vec::new(), newest_fraction: 1.0 };
                    run_block(&mut trainer, pool, config.consolidate_steps, cancel, &mut |s| {
                        samples += s.samples;
                        progress(Progress::Step(*s));
                    })
                    .map_err(|e| e.at_frame(group[0]))?;
                    if let Some((typical, saved)) = saved
                        && let Some((f, d)) =
                            trainer.pose_mlp().and_then(|m| thrown_step(&saved.mlp, m, &added, typical))
                    {
                        progress(Progress::Warning(format!(
                            "training all frames after frame {} turned frame {f} {d:.0} degrees in one step \
                             (typical step {:.1}): undone",
                            group[group.len() - 1],
                            typical.to_degrees()
                        )));
                        saved.restore(&mut trainer);
                    }
                }
                // Shape reset once the object has turned far enough since the last one (poses kept).
                let newest = *group.last().unwrap_or(&group[0]);
                let mlp = trainer.pose_mlp().ok_or(ReconstructError::NoSurface)?;
                let turned = reset_ref.map_or(0.0, |r| mlp.angle_between(r, newest));
                // Not while the newest frame has too few matches to the frames before it: there the trained
                // shape is what carries the pose (a textureless side), and a fresh one would let it go.
                let anchored = !config.match_loss || matches_to_earlier(&pair_rays, newest, &added) >= MIN_MATCHES;
                // Nor on the way back over the frames before the start: the shape has seen the object
                // all round by then, and the turn from the last reset's frame says nothing.
                let forward = newest >= first;
                if config.reset && turned > config.reset_degrees && anchored && forward && g + 1 < groups.len() {
                    resets.push(newest);
                    reset_ref = Some(newest);
                    trainer.reset_fields();
                    progress(Progress::Warning(format!(
                        "shape reset after frame {newest} (turned {turned:.0} degrees)"
                    )));
                    if config.pin_at_reset
                        && let Some(m) = trainer.pose_mlp_mut()
                    {
                        added.iter().for_each(|&f| m.pin(f));
                    }
                    let anneal_from = trainer.step;
                    trainer.anneal_steps = Some(anneal_from + config.recovery_steps / 2);
                    fit_shape_to_poses(&mut trainer, &added, config.recovery_steps, cancel, &mut |s| {
                        samples += s.samples;
                        progress(Progress::Step(*s));
                    })
                    .map_err(|e| e.at_frame(newest))?;
                }
                if let Some(path) = checkpoint
                    && last_save.elapsed().as_secs_f64() >= config.checkpoint_every_s
                    && let Some(poses) = trainer.pose_mlp()
                {
                    let state = checkpoint::Progressive {
                        fingerprint: fingerprint.clone(),
                        step: trainer.step,
                        next_group: g + 1,
                        added: added.clone(),
                        resets: resets.clone(),
                        reset_ref,
                        samples,
                        anneal_steps: trainer.anneal_steps,
                        poses: poses.clone(),
                        thrown: thrown.clone(),
                        dropped_loops: dropped_loops.clone(),
                        refinement: None,
                    };
                    checkpoint::save(path, &trainer.state(&fingerprint), &state)?;
                    last_save = Instant::now();
                }
            }
            if let Some(summary) = adjustments.summary() {
                progress(Progress::Warning(summary));
            }
            // All frames together, newest and oldest alike.
            let pool = RayPool { newest: added.clone(), earlier: Vec::new(), newest_fraction: 1.0 };
            run_block(&mut trainer, pool, config.final_steps, cancel, &mut |s| {
                samples += s.samples;
                last = *s;
                progress(Progress::Step(*s));
            })
            .map_err(|e| e.at_frame(*usable.last().unwrap_or(&0)))?;
            let progressive_s = t1.elapsed().as_secs_f64();

            // Virtual -> real.
            progress(Progress::Phase("virtual to real (EPnP)"));
            let t2 = Instant::now();
            let mlp = trainer.pose_mlp().ok_or(ReconstructError::NoSurface)?.clone();
            let mesh = extract_coloured_mesh(&trainer, &IDENTITY)?;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed);
            let points = mesh.sample_surface(1000, &mut rng);
            let mut real: Vec<Option<to_real::RealPose>> = vec![None; n];
            for &f in &usable {
                let view = if config.camera == CameraModel::Real { Matrix3::identity() } else { views[f] };
                let threshold = config.pnp_threshold_px / focal;
                real[f] = to_real::real_pose(&points, &mlp.pose(f), &view, threshold, config.seed + f as u64);
            }
            (mlp, real, progressive_s, t2.elapsed().as_secs_f64(), None)
        }
    };
    phases.push(PhaseTime { phase: "progressive training", wall_s: progressive_s });
    phases.push(PhaseTime { phase: "virtual to real", wall_s: to_real_s });
    let virtual_frames: Vec<VirtualFrame> = usable
        .iter()
        .filter_map(|&f| {
            let pose = mlp.pose(f);
            Some(VirtualFrame {
                frame: f,
                pose: rows(&pose),
                rotation_deg: pose.rotation.angle().to_degrees(),
                distance: pose.translation.vector.norm(),
                camera: cameras[f]?,
            })
        })
        .collect();

    // Global refinement w.r.t. the real camera: 6-DoF per frame, all frames.
    let mut poses: Vec<Option<Isometry3<f64>>> = real.iter().map(|r| r.map(|r| r.pose)).collect();
    let mut final_trainer = trainer;
    // The bundle adjustments' poses, each with the translation prior it had.
    let mut candidates: Vec<(f64, Vec<Option<Isometry3<f64>>>)> = Vec::new();
    let mut refined_poses = poses.clone();
    if config.refine {
        progress(Progress::Phase("global refinement"));
        let t3 = Instant::now();
        let held = config.refine_hold_first.then_some(0);
        let unmatched =
            if config.refine_interpolate_unmatched { unmatched_frames(&usable, &pair_rays) } else { Vec::new() };
        let done = match refine_done {
            Some(done) => done,
            None => {
                if config.pose_graph {
                    let (solved, report) =
                        solve_pose_graph(&final_trainer, &data, &pair_rays, &poses, config, focal, first);
                    report_pose_graph(&report, "before the refinement", progress);
                    poses = solved;
                }
                poses = between_neighbours(&poses, &unmatched);
                let initial = fill_missing(&poses);
                let mut refine = config.refine_train.clone();
                refine.seed = config.seed;
                refine.fields.sdf_res = final_trainer.fields.sdf.res;
                refine.fields.colour_res = final_trainer.fields.colour.res;
                let mut t = Trainer::new(refine, data.clone(), identity_frames);
                t.restore(final_trainer.fields.clone());
                t.optimise_poses(initial, held, IDENTITY, config.refine_pose_lr, 0);
                t.pin_refined_poses(&unmatched);
                final_trainer = t;
                0
            }
        };
        // The match loss, where the refinement has a weight for it (the paper's has none), with the
        // loop closures that tie the scan's ends together.
        if final_trainer.config.weight_match > 0.0 {
            final_trainer.set_matches(pair_rays.clone());
        }
        let good: Vec<usize> = usable.iter().copied().filter(|&f| poses[f].is_some()).collect();
        let pool = RayPool { newest: good, earlier: Vec::new(), newest_fraction: 1.0 };
        let steps = final_trainer.config.steps;
        // The refinement in blocks, the rotations solved again between them on the refined surface
        // (a run resumed past a block's end does not solve again: its checkpoint holds the result).
        let mut stops: Vec<usize> =
            config.pose_graph_again.iter().copied().filter(|&s| config.pose_graph && s < steps).collect();
        stops.sort_unstable();
        stops.dedup();
        stops.push(steps);
        let mut at = done;
        for (k, &stop) in stops.iter().enumerate() {
            if at >= stop {
                continue;
            }
            // After each step: the step's figures, and now and then a checkpoint of the refinement.
            let mut after_step = |t: &Trainer, s: &StepStats, done: usize| -> Result<(), ReconstructError> {
                samples += s.samples;
                last = *s;
                progress(Progress::Step(*s));
                let due = last_save.elapsed().as_secs_f64() >= config.checkpoint_every_s;
                let (Some(path), Some(refined), true) = (checkpoint, t.pose_refinement(), due) else {
                    return Ok(());
                };
                let state = checkpoint::Progressive {
                    fingerprint: fingerprint.clone(),
                    step: t.step,
                    next_group: groups.len(),
                    added: added.clone(),
                    resets: resets.clone(),
                    reset_ref,
                    samples,
                    anneal_steps: None,
                    poses: mlp.clone(),
                    thrown: thrown.clone(),
                    dropped_loops: dropped_loops.clone(),
                    refinement: Some(checkpoint::Refinement {
                        done,
                        poses: refined.clone(),
                        real: real.clone(),
                        last,
                        progressive_s,
                        to_real_s,
                    }),
                };
                checkpoint::save(path, &t.state(&fingerprint), &state)?;
                last_save = Instant::now();
                Ok(())
            };
            run_block_from(&mut final_trainer, pool.clone(), stop, at, cancel, &mut after_step)
                .map_err(|e| e.at_frame(0))?;
            at = stop;
            if k + 1 < stops.len() {
                let current = final_trainer.current_poses().unwrap_or_default();
                let now: Vec<Option<Isometry3<f64>>> = (0..n).map(|f| poses[f].and(current.get(f).copied())).collect();
                let when = format!("at refinement step {stop}");
                let (solved, report) = solve_pose_graph(&final_trainer, &data, &pair_rays, &now, config, focal, first);
                report_pose_graph(&report, &when, progress);
                let solved = between_neighbours(&solved, &unmatched);
                let step = final_trainer.step;
                final_trainer.optimise_poses(fill_missing(&solved), held, IDENTITY, config.refine_pose_lr, step);
                final_trainer.pin_refined_poses(&unmatched);
            }
        }
        let refined = final_trainer.current_poses().unwrap_or_default();
        for f in 0..n {
            if poses[f].is_some() {
                poses[f] = refined.get(f).copied();
            }
        }
        // The held frames follow where their neighbours' refinement went.
        poses = between_neighbours(&poses, &unmatched);
        refined_poses = poses.clone();
        phases.push(PhaseTime { phase: "global refinement", wall_s: t3.elapsed().as_secs_f64() });
        if config.bundle_adjust && !pair_rays.is_empty() {
            progress(Progress::Phase("bundle adjustment"));
            let t = Instant::now();
            // One adjustment per translation prior; the masks choose between them below.
            let sigmas = [Some(config.bundle.translation_sigma), config.bundle_loose_translation_sigma];
            for sigma in sigmas.into_iter().flatten() {
                let settings = bundle::BundleConfig { translation_sigma: sigma, ..config.bundle };
                let prior = format!("translation prior {:.1} %", 100.0 * sigma);
                match bundle::bundle_adjust(&poses, &pair_rays, focal, first, &settings) {
                    // Poses that leave the matches pixels off explain them no better than the
                    // refinement's (the shuffled test scan: 77 -> 45 px); the refinement's stay.
                    Some((_, report)) if report.median_px_after > MAX_BUNDLE_MEDIAN_PX => {
                        progress(Progress::Warning(format!(
                            "bundle adjustment ({prior}) not kept: its poses leave the matches {:.1} px off in the median (more than {MAX_BUNDLE_MEDIAN_PX}); the refinement's poses stay",
                            report.median_px_after
                        )));
                    }
                    Some((adjusted, report)) => {
                        progress(Progress::Warning(format!(
                            "bundle adjustment ({prior}) on {} points ({} matches): median reprojection error {:.2} -> {:.2} px in {} iterations ({} of {} restarts from a steady turn kept); the frames turned by {:.1} degrees in the median ({:.1} at most)",
                            report.points,
                            report.observations,
                            report.median_px_before,
                            report.median_px_after,
                            report.iterations,
                            report.restarts_kept,
                            report.restarts_tried,
                            report.moved_median_deg,
                            report.moved_max_deg
                        )));
                        candidates.push((sigma, adjusted));
                    }
                    None => {
                        progress(Progress::Warning(
                            "bundle adjustment skipped: no point is matched into two or more other frames".into(),
                        ));
                        break;
                    }
                }
            }
            phases.push(PhaseTime { phase: "bundle adjustment", wall_s: t.elapsed().as_secs_f64() });
        }
    }
    let sharpness = final_trainer.fields.inv_s();
    let blurred_surface = config.refine && sharpness < config.blurred_inv_s;
    if blurred_surface {
        progress(Progress::Warning(format!(
            "the refined surface stayed blurred (NeuS sharpness {sharpness:.0}, below {:.0}): the frames disagree on where it is, so their poses are likely off even where the silhouettes match the masks",
            config.blurred_inv_s
        )));
    }
    // The surface fitted afresh to each adjustment's poses, held fixed (None: the fit failed, or
    // there is none to do, and the refinement's surface stands in).
    // One phase for all the fits (one per adjustment), as the adjustments are one phase.
    let mut fitted_surfaces = Vec::new();
    let fits_start = Instant::now();
    for (_, adjusted) in &candidates {
        let Some(fit) = &config.surface_fit else {
            fitted_surfaces.push(None);
            continue;
        };
        if fitted_surfaces.is_empty() {
            progress(Progress::Phase("surface fit"));
        }
        let fixed = fill_missing(adjusted);
        let mut fit = fit.clone();
        fit.seed = config.seed;
        let fitted = data.normalisation(&fixed).map_err(ReconstructError::from).and_then(|norm| {
            let frames = fixed.iter().map(|p| RayFrame::new(p, &norm)).collect();
            crate::reconstruct::train_with_poses(data.clone(), frames, fit, None, progress, cancel).map(|t| (norm, t))
        });
        match fitted {
            Ok((norm, trained)) => {
                samples += trained.samples;
                fitted_surfaces.push(Some((norm, trained.trainer)));
            }
            Err(e @ ReconstructError::Cancelled { .. }) => return Err(e),
            // The refinement's surface is still there: a failed fit costs the better surface, not the run.
            Err(e) => {
                progress(Progress::Warning(format!("the surface fit failed ({e}); the refinement's surface is kept")));
                fitted_surfaces.push(None);
            }
        }
    }
    if config.surface_fit.is_some() && !candidates.is_empty() {
        phases.push(PhaseTime { phase: "surface fit", wall_s: fits_start.elapsed().as_secs_f64() });
    }
    progress(Progress::Phase("meshing"));
    let t4 = Instant::now();
    let mut held_frames = vec![false; n];
    for (group, _) in groups.iter().zip(&held_groups).filter(|(_, h)| **h) {
        group.iter().for_each(|&f| held_frames[f] = true);
    }
    let diagnose_with = |mesh: &TriMesh, poses: &[Option<Isometry3<f64>>]| {
        frame_reports(mesh, poses, &data, &real, &held_frames, config)
    };
    let refined_mesh = extract_coloured_mesh(&final_trainer, &IDENTITY)?;
    let mut frames = diagnose_with(&refined_mesh, &refined_poses);
    let lost = |frames: &[FrameReport]| frames.iter().filter(|f| f.lost).count();
    // Each adjustment with the surface fitted to it (or the refinement's), diagnosed as step 9 does.
    let mut judged = Vec::new();
    for ((sigma, adjusted), surface) in candidates.into_iter().zip(fitted_surfaces) {
        let fitted = match surface {
            Some((norm, trainer)) => Some((extract_coloured_mesh(&trainer, &norm)?, norm, trainer)),
            None => None,
        };
        let adjusted_frames = diagnose_with(fitted.as_ref().map_or(&refined_mesh, |f| &f.0), &adjusted);
        judged.push((sigma, adjusted, fitted, adjusted_frames));
    }
    // The looser prior lets the translations follow the matches, which takes the turn out of a
    // drift the tight one holds (the seed-4 gelatin box: AUC_ATE 8.15 -> 9.04, HD_RMSE 3.60 -> 1.48
    // mm) but can also let them wander off what the masks say (the seed-3 mustard: 2.81 -> 4.44
    // mm). The silhouettes tell which: mean IoU 0.72 -> 0.77 on the box, 0.83 -> 0.77 on the
    // mustard. It is taken where its silhouettes agree clearly better, without losing more frames.
    let scores: Vec<(usize, f64)> = judged.iter().map(|(_, _, _, f)| (lost(f), mean_iou(f))).collect();
    let chosen = chosen_adjustment(&scores);
    if judged.len() > 1 {
        let summary: Vec<String> = judged
            .iter()
            .zip(&scores)
            .map(|((sigma, ..), (lost, iou))| format!("{:.1} %: mean IoU {iou:.3}, {lost} lost", 100.0 * sigma))
            .collect();
        let pick = chosen.map_or(0.0, |c| judged[c].0);
        progress(Progress::Warning(format!(
            "the masks chose the adjustment with the {:.1} % translation prior ({})",
            100.0 * pick,
            summary.join("; ")
        )));
    }
    let mut outcome = (refined_mesh, IDENTITY, final_trainer);
    if let Some((_, adjusted, fitted, adjusted_frames)) = chosen.map(|c| judged.swap_remove(c)) {
        // The adjustment sees the matches alone; the masks judge it. Where its poses (with the
        // surface fitted to them) lose clearly more frames than the refinement's did (by more than
        // a twentieth of the scan: a frame or two at the threshold is noise), the matches were too
        // few to hold them (the Blender scan: 876 points, 16 frames lost before, 58 after) and the
        // refinement's poses and surface stay.
        let (adjusted_lost, refined_lost) = (lost(&adjusted_frames), lost(&frames));
        if adjusted_lost > refined_lost + n / 20 {
            progress(Progress::Warning(format!(
                "bundle adjustment not kept: with its poses {adjusted_lost} frames lose track, with the refinement's {refined_lost}; the refinement's poses and surface stay"
            )));
            poses = refined_poses;
        } else {
            poses = adjusted;
            outcome = fitted.unwrap_or(outcome);
            frames = adjusted_frames;
        }
    }
    let (mut mesh, normalisation, mesh_trainer) = outcome;
    mesh.unit = Some(LengthUnit::Arbitrary); // monocular: the scale is unknown
    phases.push(PhaseTime { phase: "meshing", wall_s: t4.elapsed().as_secs_f64() });
    let train_s = progressive_s
        + phases
            .iter()
            .filter(|p| p.phase == "global refinement" || p.phase == "surface fit")
            .map(|p| p.wall_s)
            .sum::<f64>();
    if let Some(path) = checkpoint {
        checkpoint::remove(path);
    }
    Ok(PoseFreeResult {
        mesh,
        poses,
        virtual_frames,
        frames,
        resets,
        last,
        phases,
        samples_per_second: samples as f64 / train_s.max(1e-9),
        skipped_frames,
        matches_used,
        blurred_surface,
        fields: mesh_trainer.fields,
        normalisation,
    })
}

/// A progressive adjustment needs a few frames' matches to tell a turn from relief.
const PROGRESSIVE_BUNDLE_MIN_FRAMES: usize = 8;

/// What the adjustments during progressive training did, for one line at its end.
#[derive(Debug, Default)]
struct ProgressiveAdjustments {
    applied: usize,
    /// Those not applied, by why: nothing to adjust on, the matches left too far off, a step thrown,
    /// the solve diverged.
    not_applied: [usize; 4],
    /// Each applied one's median and largest turn of a frame, degrees.
    moved: Vec<(f64, f64)>,
    seconds: f64,
}

impl ProgressiveAdjustments {
    fn record(&mut self, done: Result<&bundle::BundleReport, &progressive_bundle::NotAdjusted>, seconds: f64) {
        use progressive_bundle::NotAdjusted;
        self.seconds += seconds;
        match done {
            Ok(r) => {
                self.applied += 1;
                self.moved.push((r.moved_median_deg, r.moved_max_deg));
            }
            Err(why) => {
                let i = match why {
                    NotAdjusted::Nothing => 0,
                    NotAdjusted::TooFarOff => 1,
                    NotAdjusted::ThrewStep => 2,
                    NotAdjusted::Diverged => 3,
                };
                self.not_applied[i] += 1;
            }
        }
    }

    fn summary(&self) -> Option<String> {
        if self.applied + self.not_applied.iter().sum::<usize>() == 0 {
            return None;
        }
        let mut medians: Vec<f64> = self.moved.iter().map(|m| m.0).collect();
        medians.sort_by(f64::total_cmp);
        let median = medians.get(medians.len() / 2).copied().unwrap_or(0.0);
        let most = self.moved.iter().map(|m| m.1).fold(0.0, f64::max);
        let [nothing, far, thrown, diverged] = self.not_applied;
        Some(format!(
            "progressive training's poses adjusted to the matches {} times ({nothing} more found nothing to adjust on, {far} left the matches too far off, {thrown} threw a step, {diverged} diverged), in {:.1} s: the frames turned by {median:.1} degrees in the median adjustment's median, {most:.1} at most",
            self.applied, self.seconds
        ))
    }
}

/// Why a block of steps stopped.
enum BlockError {
    Cancelled(usize),
    Diverged(usize),
    /// The caller's step hook failed (a checkpoint that could not be written).
    Failed(ReconstructError),
}

impl BlockError {
    fn at_frame(self, frame: usize) -> ReconstructError {
        match self {
            BlockError::Cancelled(step) => ReconstructError::Cancelled { step },
            BlockError::Diverged(step) => ReconstructError::DivergedAt { step, frame },
            BlockError::Failed(e) => e,
        }
    }
}

/// Which groups keep their poses where constant velocity puts them while they train (the shape
/// learns them, the poses stay): those with a frame that has few matches to the frames trained
/// before, once there are three of those to set the velocity. On a textureless stretch the colour
/// alone lets the turn creep up and drags the earlier frames along (the mustard's base: 4 degrees a
/// frame became 7.5 over nine frames). Without matches at all, nothing is held.
fn hold_poses(groups: &[Vec<usize>], pairs: &[PairRays]) -> Vec<bool> {
    let mut added = Vec::new();
    groups
        .iter()
        .enumerate()
        .map(|(g, group)| {
            let hold = g > 0
                && added.len() >= 3
                && !pairs.is_empty()
                && group.iter().any(|&f| matches_to_earlier(pairs, f, &added) < MIN_MATCHES);
            added.extend(group);
            hold
        })
        .collect()
}

/// Everything a block of progressive training changes, to undo it: the fields and optimisers, the
/// Pose MLP and the annealing schedule.
#[derive(Clone)]
struct Snapshot {
    state: crate::train::checkpoint::TrainerState,
    mlp: MlpPoses,
    anneal_steps: Option<usize>,
}

impl Snapshot {
    /// None while the trainer has no Pose MLP (known poses: nothing to guard).
    fn take(trainer: &Trainer, fingerprint: &str) -> Option<Self> {
        let mlp = trainer.pose_mlp()?.clone();
        Some(Self { state: trainer.state(fingerprint), mlp, anneal_steps: trainer.anneal_steps })
    }

    fn restore(self, trainer: &mut Trainer) {
        trainer.rewind(self.state);
        trainer.anneal_steps = self.anneal_steps;
        if let Some(m) = trainer.pose_mlp_mut() {
            *m = self.mlp;
        }
    }
}

/// One group's training: which frames, after which, for how many steps, whether the new frames'
/// poses first track the fixed shape alone, and whether the poses are held (see [`hold_poses`]).
struct GroupBlock<'a> {
    group: &'a [usize],
    /// All frames added so far, the group's last.
    added: &'a [usize],
    steps: usize,
    track: bool,
    hold: bool,
}

/// Places each new frame of `group` where its matches to trained frames put it on the current
/// surface (RANSAC EPnP), when that is near where constant velocity would.
fn register_group(
    trainer: &mut Trainer,
    config: &PoseFreeConfig,
    group: &[usize],
    pair_rays: &[PairRays],
    views: &[Matrix3<f64>],
    focal: f64,
    typical: Option<f64>,
) {
    let threshold = config.register_threshold_px / focal;
    for &f in group {
        let Some(mlp) = trainer.pose_mlp() else { break };
        let trained = |j: usize| (mlp.added[j] && !group.contains(&j)).then(|| (mlp.pose(j), views[j]));
        let seed = config.seed ^ f as u64;
        let fit = register::Fit::plain(threshold, seed);
        let found = register::register_frame(&trainer.fields, pair_rays, f, &views[f], &trained, &fit);
        if let Some(r) = found.filter(|r| near_constant_velocity(mlp, f, &r.pose, typical))
            && let Some(m) = trainer.pose_mlp_mut()
        {
            // Beside frames the progressive adjustment moved off the axis, the measured offset too.
            if config.progressive_bundle_every > 0 {
                m.move_frame_to(f, &r.pose);
            } else {
                m.add_frame_at(f, &r.pose, None);
            }
        }
    }
}

/// A loop closure whose matches alone place its new frame farther than this from where the motion
/// so far puts it (its starting pose) did not see the same side again. The true loops measured were
/// 2-86 degrees off (the drift since their earlier frame: up to 47 on the seed-3 synthetic can, 86 on
/// a Blender-rendered sugar box), the wrong ones 115-147 (the Blender-rendered cracker box, whose two
/// narrow sides carry the same print: four loop pairs with every match wrong).
const LOOP_FLIP_DEG: f64 = 100.0;

/// The loop closures from the group's frames to frames trained before it that place the group's
/// frame more than [`LOOP_FLIP_DEG`] from its starting pose, registered on each loop's matches
/// alone: (earlier frame, later frame, degrees).
fn flipped_loops(
    trainer: &Trainer,
    config: &PoseFreeConfig,
    group: &[usize],
    pair_rays: &[PairRays],
    views: &[Matrix3<f64>],
    focal: f64,
) -> Vec<(usize, usize, f64)> {
    let Some(mlp) = trainer.pose_mlp() else { return Vec::new() };
    let trained = |j: usize| (mlp.added[j] && !group.contains(&j)).then(|| (mlp.pose(j), views[j]));
    let check = LoopCheck { threshold: config.register_threshold_px / focal, seed: config.seed };
    check.flipped(&trainer.fields, pair_rays, group, &|f| mlp.pose(f), &trained, views)
}

/// [`flipped_loops`] on any fields and poses.
struct LoopCheck {
    /// EPnP's inlier threshold on the normalised image plane.
    threshold: f64,
    seed: u64,
}

impl LoopCheck {
    fn flipped(
        &self,
        fields: &crate::field::fields::Fields,
        pair_rays: &[PairRays],
        group: &[usize],
        start: &dyn Fn(usize) -> Isometry3<f64>,
        trained: &dyn Fn(usize) -> Option<(Isometry3<f64>, Matrix3<f64>)>,
        views: &[Matrix3<f64>],
    ) -> Vec<(usize, usize, f64)> {
        let mut out = Vec::new();
        for p in pair_rays.iter().filter(|p| p.loop_closure) {
            let f = match (group.contains(&p.a), group.contains(&p.b)) {
                (true, false) if trained(p.b).is_some() => p.a,
                (false, true) if trained(p.a).is_some() => p.b,
                _ => continue,
            };
            let fit = register::Fit::plain(self.threshold, self.seed ^ f as u64);
            let one = std::slice::from_ref(p);
            let Some(r) = register::register_frame(fields, one, f, &views[f], trained, &fit) else { continue };
            let angle = start(f).rotation.angle_to(&r.pose.rotation).to_degrees();
            if angle > LOOP_FLIP_DEG {
                out.push((p.a, p.b, angle));
            }
        }
        out
    }
}

/// Drops the loop closures `drop` picks from the matches for the rest of the run (the refinement
/// included; `dropped` goes into the checkpoint).
fn drop_pairs(
    trainer: &mut Trainer,
    pair_rays: &mut Arc<Vec<PairRays>>,
    dropped: &mut Vec<(usize, usize)>,
    drop: impl Fn(&PairRays) -> bool,
) {
    dropped.extend(pair_rays.iter().filter(|p| drop(p)).map(|p| (p.a, p.b)));
    *pair_rays = Arc::new(pair_rays.iter().filter(|p| !drop(p)).cloned().collect());
    trainer.set_matches(pair_rays.clone());
}

/// With `config.pin_held`, keeps a held group's poses where they are from now on.
fn pin(trainer: &mut Trainer, config: &PoseFreeConfig, group: &[usize]) {
    if let Some(m) = trainer.pose_mlp_mut().filter(|_| config.pin_held) {
        group.iter().for_each(|&f| m.pin(f));
    }
}

/// The poses with their rotations made consistent with the matched pairs' (see `pose_graph`),
/// frame `gauge` held; with `config.pose_graph_guard` and few loop closures, unless the silhouettes
/// then disagree more with the masks.
fn solve_pose_graph(
    trainer: &Trainer,
    data: &TrainData,
    pair_rays: &[PairRays],
    poses: &[Option<Isometry3<f64>>],
    config: &PoseFreeConfig,
    focal: f64,
    gauge: usize,
) -> (Vec<Option<Isometry3<f64>>>, SolveReport) {
    let threshold = config.register_threshold_px / focal;
    let uncertain = config
        .pose_graph_depth_uncertainty
        .map(|depth_fraction| register::UncertainDepth { image_sigma: MATCH_SIGMA_PX / focal, depth_fraction });
    let measured =
        pose_graph::measure_relative_rotations(&trainer.fields, pair_rays, poses, threshold, uncertain, config.seed);
    let (solved, graph) = pose_graph::average_rotations(poses, &measured, gauge, &pose_graph::GraphConfig::default());
    let tolerance = config.pose_graph_guard.filter(|_| graph.loops_used < config.pose_graph_guard_loops);
    let Some(tolerance) = tolerance else { return (solved, SolveReport { graph, silhouettes: None }) };
    let mesh = remove_floaters(&extract_surface(&trainer.fields.sdf), 0.05);
    if mesh.triangles.is_empty() {
        return (solved, SolveReport { graph, silhouettes: None });
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(2));
    let points = mesh.sample_surface(GUARD_POINTS, &mut rng);
    let masks: Vec<&[bool]> = data.frames.iter().map(|d| d.mask.as_slice()).collect();
    let before = diagnose::mean_silhouette_iou(&points, poses, &data.camera, &masks);
    let after = diagnose::mean_silhouette_iou(&points, &solved, &data.camera, &masks);
    let kept = after >= before - tolerance;
    let report = SolveReport { graph, silhouettes: Some((before, after, kept)) };
    (if kept { solved } else { poses.to_vec() }, report)
}

/// `pose_graph_guard` as `--pose-graph-guard` sets it.
pub const POSE_GRAPH_GUARD_IOU: f64 = 0.04;

/// `progressive_bundle_every` as `--progressive-adjust` sets it (the consolidation's cadence).
pub const PROGRESSIVE_ADJUST_EVERY: usize = 5;

/// `pose_graph_depth_uncertainty` as `--uncertain-depth-rotations` sets it (not tuned: the one value
/// tried, about the gelatin box's depth noise).
pub const POSE_GRAPH_DEPTH_UNCERTAINTY: f64 = 0.15;

/// The matches' noise, pixels (the image side of the fit with uncertain depths).
const MATCH_SIGMA_PX: f64 = 0.5;

/// Surface samples for the guard of [`solve_pose_graph`]: enough to fill a silhouette's cells.
const GUARD_POINTS: usize = 4000;

/// What [`solve_pose_graph`] did.
struct SolveReport {
    graph: pose_graph::GraphReport,
    /// With the guard: the mean silhouette IoU before and after the solve, and whether it was kept.
    silhouettes: Option<(f64, f64, bool)>,
}

/// Says what [`solve_pose_graph`] did, and `when`.
fn report_pose_graph(report: &SolveReport, when: &str, progress: &mut dyn FnMut(Progress)) {
    let graph = &report.graph;
    let mut line = format!(
        "rotations solved again {when} from {} measured relative rotations ({} across loops, {} ignored as too \
         far off): frames moved by {:.1} degrees at most, {:.1} in the median",
        graph.used, graph.loops_used, graph.ignored, graph.max_change_deg, graph.median_change_deg
    );
    if let Some((before, after, kept)) = report.silhouettes {
        let verdict = if kept { "kept" } else { "not kept: the silhouettes agree worse with the masks" };
        line += &format!("; silhouette IoU {before:.3} before, {after:.3} solved: {verdict}");
    }
    progress(Progress::Warning(line));
}

/// Pins the frames that joined more than `window` frames before the newest of `added` (0: none).
fn pin_outside_window(mlp: &mut MlpPoses, added: &[usize], window: usize) {
    if window > 0 {
        added.iter().rev().skip(window).for_each(|&f| mlp.pin(f));
    }
}

/// Adds the group's frames to the Pose MLP at constant velocity from the last frames trained.
fn add_group(
    trainer: &mut Trainer,
    group: &[usize],
    added: &mut Vec<usize>,
    cameras: &[Option<RayCamera>],
    six_dof: bool,
) -> Result<(), ReconstructError> {
    let mlp = trainer.pose_mlp_mut().ok_or(ReconstructError::NoSurface)?;
    for &f in group {
        let tail = nearest_in_time(added, f, RECENT_FRAMES);
        let hint = cameras[f].map(|c| c.centre_offset);
        mlp.add_frame(f, &tail, hint.filter(|_| six_dof));
        added.push(f);
    }
    Ok(())
}

/// Where progressive training starts (an index into `usable`): the first frame that, with the next
/// two, has at least [`MIN_MATCHES`] matches to its successor. A scan that opens on a textureless
/// side (the Blender mustard's plain base: 0-2 matches between its first frames) gives the first
/// frames nothing but the colour of a barely known shape, and their turn ran away (47 degrees where
/// the ground truth turns 7); started where the matches are, those frames join last, going
/// backwards at the velocity of the frames after them, against a shape seen all round. 0 without
/// matches or without such a frame.
fn start_index(usable: &[usize], pairs: &[PairRays]) -> usize {
    let count = |a: usize, b: usize| -> usize {
        pairs.iter().filter(|p| (p.a, p.b) == (a.min(b), a.max(b))).map(|p| p.points.len()).sum()
    };
    usable.windows(3).position(|w| count(w[0], w[1]) >= MIN_MATCHES && count(w[1], w[2]) >= MIN_MATCHES).unwrap_or(0)
}

/// The groups of frames in the order they join: from `usable[start]` to the end, then the frames
/// before it backwards.
fn training_groups(usable: &[usize], start: usize, group_size: usize) -> Vec<Vec<usize>> {
    let size = group_size.max(1);
    let forward = usable[start..].chunks(size).map(<[usize]>::to_vec);
    let backward: Vec<usize> = usable[..start].iter().rev().copied().collect();
    forward.chain(backward.chunks(size).map(<[usize]>::to_vec)).collect()
}

/// Up to `k` frames of `added` nearest to frame `f` in time, the nearest last (the order
/// [`MlpPoses::add_frame`] extrapolates from): while frames join in order, the last `k` to join.
fn nearest_in_time(added: &[usize], f: usize, k: usize) -> Vec<usize> {
    let mut near: Vec<usize> = added.iter().copied().filter(|&a| a != f).collect();
    near.sort_by_key(|&a| (a.abs_diff(f), std::cmp::Reverse(a)));
    near.truncate(k);
    near.reverse();
    near
}

/// Trains one group: `newest_fraction` of the rays from it and the rest from the frames before,
/// after `track_steps` with the shape fixed when `block.track`; with `block.hold` the Pose MLP does
/// not move (and there is nothing to track).
fn train_group(
    trainer: &mut Trainer,
    config: &PoseFreeConfig,
    block: &GroupBlock,
    cancel: &AtomicBool,
    samples: &mut usize,
    last: &mut StepStats,
    progress: &mut dyn FnMut(Progress),
) -> Result<(), ReconstructError> {
    // Held: the Pose MLP takes no steps in this group (an error ends the run, so only the way out
    // that goes on needs to let it go again).
    if let Some(m) = trainer.pose_mlp_mut() {
        m.frozen = block.hold;
    }
    let group = block.group.to_vec();
    let frame = group[0];
    if block.track && !block.hold && config.track_steps > 0 {
        trainer.freeze_fields = true;
        let only_new = RayPool { newest: group.clone(), earlier: Vec::new(), newest_fraction: 1.0 };
        let tracked = run_block(trainer, only_new, config.track_steps, cancel, &mut |s| {
            *samples += s.samples;
            progress(Progress::Step(*s));
        });
        trainer.freeze_fields = false;
        tracked.map_err(|e| e.at_frame(frame))?;
    }
    let earlier = block.added[..block.added.len() - group.len()].to_vec();
    let pool = RayPool { newest: group, earlier, newest_fraction: config.newest_fraction };
    run_block(trainer, pool, block.steps, cancel, &mut |s| {
        *samples += s.samples;
        *last = *s;
        progress(Progress::Step(*s));
    })
    .map_err(|e| e.at_frame(frame))?;
    if let Some(m) = trainer.pose_mlp_mut() {
        m.frozen = false;
    }
    Ok(())
}

/// `steps` steps on the rays of all of `added` alike with the Pose MLP held: the shape follows
/// poses that have just moved (an adjustment) or a shape that has just been reset, before either
/// may pull the other again.
fn fit_shape_to_poses(
    trainer: &mut Trainer,
    added: &[usize],
    steps: usize,
    cancel: &AtomicBool,
    on_step: &mut dyn FnMut(&StepStats),
) -> Result<(), BlockError> {
    if let Some(m) = trainer.pose_mlp_mut() {
        m.frozen = true;
    }
    let pool = RayPool { newest: added.to_vec(), earlier: Vec::new(), newest_fraction: 1.0 };
    let fitted = run_block(trainer, pool, steps, cancel, on_step);
    if let Some(m) = trainer.pose_mlp_mut() {
        m.frozen = false;
    }
    fitted
}

/// `steps` steps on `pool` with a fresh warm-up + cosine schedule; a non-finite step rolls the
/// fields and poses back to the block's start with halved learning rates (three times at most).
fn run_block(
    trainer: &mut Trainer,
    pool: RayPool,
    steps: usize,
    cancel: &AtomicBool,
    on_step: &mut dyn FnMut(&StepStats),
) -> Result<(), BlockError> {
    run_block_from(trainer, pool, steps, 0, cancel, &mut |_, s, _| {
        on_step(s);
        Ok(())
    })
}

/// [`run_block`] continued after `done` of its `steps` (a block resumed from a checkpoint: the
/// schedule goes on where it was), with the trainer after each step and the steps done by then.
fn run_block_from(
    trainer: &mut Trainer,
    pool: RayPool,
    steps: usize,
    done: usize,
    cancel: &AtomicBool,
    after_step: &mut dyn FnMut(&Trainer, &StepStats, usize) -> Result<(), ReconstructError>,
) -> Result<(), BlockError> {
    trainer.set_pool(Some(pool));
    let start_fields = trainer.fields.clone();
    let start_mlp = trainer.pose_mlp().cloned();
    let start_done = done;
    let mut done = done;
    let mut rollbacks = 0;
    let warmup = trainer.config.warmup_steps.min(steps / 4);
    let first_step = trainer.step.saturating_sub(done);
    trainer.phase_schedule = Some((first_step, Schedule { warmup_steps: warmup, total_steps: steps, alpha: 0.5 }));
    while done < steps {
        if cancel.load(Ordering::Relaxed) {
            return Err(BlockError::Cancelled(trainer.step));
        }
        let stats = trainer.step();
        let finite = stats.is_finite() && trainer.fields.variance.is_finite();
        if !finite {
            rollbacks += 1;
            if rollbacks > MAX_ROLLBACKS {
                return Err(BlockError::Diverged(stats.step));
            }
            trainer.restore(start_fields.clone());
            if let (Some(m), Some(saved)) = (trainer.pose_mlp_mut(), start_mlp.clone()) {
                *m = saved;
            }
            trainer.lr_scale *= 0.5;
            done = start_done;
            continue;
        }
        done += 1;
        after_step(trainer, &stats, done).map_err(BlockError::Failed)?;
    }
    Ok(())
}

/// A trained step faster than this many times the typical one, plus `JUMP_FLOOR_DEG`, throws the
/// frame: a hand turns an object smoothly, and a step several times the recent ones is the
/// optimisation running away (the mustard's first frames after its textureless base: 4 degrees a
/// frame in the ground truth became 35 in one group, and every later frame followed).
const JUMP_FACTOR: f64 = 3.0;
const JUMP_FLOOR_DEG: f64 = 2.0;
/// A registration may put a new frame this much further from constant velocity than the recent
/// median step (the turn may speed up, slow down or reverse smoothly, not jump).
const REGISTER_SLACK_DEG: f64 = 1.5;

/// Whether `pose` (a registration of frame f, just added at constant velocity) turns no further
/// from constant velocity than `typical` (the recent median step; None: too early to know the
/// motion, anything goes) plus `REGISTER_SLACK_DEG`. A few
/// matches near the edge of a region the shape has barely seen can agree on a wrong pose (on the
/// mustard, 12 degrees from its predecessor where the ground truth turns 4).
fn near_constant_velocity(mlp: &MlpPoses, f: usize, pose: &Isometry3<f64>, typical: Option<f64>) -> bool {
    typical.is_none_or(|t| mlp.pose(f).rotation.angle_to(&pose.rotation) <= t + REGISTER_SLACK_DEG.to_radians())
}

/// The trained step that grew the most (frame, degrees per frame) while `after` was trained from
/// `before`, when it grew by more than `JUMP_FACTOR` times `typical` (radians per frame) plus
/// `JUMP_FLOOR_DEG`: over all of `added` (between neighbours in time), since the shared network
/// can move any frame; a frame new in `after` counts its whole step. A step that was already fast
/// before does not count again: only what this training did.
fn thrown_step(before: &MlpPoses, after: &MlpPoses, added: &[usize], typical: f64) -> Option<(usize, f64)> {
    let limit = jump_limit(typical);
    let step =
        |m: &MlpPoses, a: usize, b: usize| m.angle_between(a, b).to_radians() / (b as f64 - a as f64).abs().max(1.0);
    let mut in_time = added.to_vec();
    in_time.sort_unstable();
    in_time
        .windows(2)
        .map(|w| {
            let was = if before.added[w[0]] && before.added[w[1]] { step(before, w[0], w[1]) } else { 0.0 };
            (w[1], step(after, w[0], w[1]), was)
        })
        .filter(|&(_, now, was)| now - was > limit)
        .max_by(|a, b| (a.1 - a.2).total_cmp(&(b.1 - b.2)))
        .map(|(f, now, _)| (f, now.to_degrees()))
}

/// The frame of `trained` (frames trained before this group) that `after`'s training moved the
/// most from where it was in `before` (frame, degrees), when that is more than a thrown step's
/// limit. A frame's pose settles within a few groups; training that moves one by several typical
/// steps is the new frame dragging its predecessors along through the shared Pose MLP, which the
/// step guard misses when they bend together (on the 100-frame occluded sugar box, frames 35-42
/// moved 6-28 degrees in one group while no step between neighbours grew by more than 6). Frames
/// whose group was held (`held`) are left out: their constant-velocity poses are meant to move.
fn dragged_frame(
    before: &MlpPoses,
    after: &MlpPoses,
    trained: &[usize],
    typical: f64,
    held: &dyn Fn(usize) -> bool,
) -> Option<(usize, f64)> {
    let limit = jump_limit(typical);
    trained
        .iter()
        .filter(|&&f| before.added[f] && !held(f))
        .map(|&f| (f, before.pose(f).rotation.angle_to(&after.pose(f).rotation)))
        .filter(|&(_, moved)| moved > limit)
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(f, moved)| (f, moved.to_degrees()))
}

/// How far (radians) a group's training may move a step ([`thrown_step`]) or a trained frame
/// ([`dragged_frame`]) when the recent median step is `typical` (radians per frame).
fn jump_limit(typical: f64) -> f64 {
    JUMP_FACTOR * typical + JUMP_FLOOR_DEG.to_radians()
}

/// The usable frames with fewer than [`MIN_MATCHES`] matches to all other frames together. The
/// refinement has only their colour and silhouette to correct them by, and where that is all
/// progressive training had it held them; on the Blender mustard (plain yellow, 0 matches on the
/// base and where the fingers cover the label) the refinement turned such stretches 16-21 degrees
/// against their matched neighbours (frames 12-13, 33, 41, 47), and frames 0-2 (joined backwards)
/// by 50-86.
fn unmatched_frames(usable: &[usize], pairs: &[PairRays]) -> Vec<usize> {
    if pairs.is_empty() {
        return Vec::new();
    }
    usable.iter().copied().filter(|&f| matches_to_earlier(pairs, f, usable) < MIN_MATCHES).collect()
}

/// `poses` with each run of consecutive `unmatched` frames put between the matched frames on either
/// side at constant velocity (rotation along the geodesic, translation on the line), or, at either
/// end of the scan, continued at the mean velocity of the (up to three) steps after or before it.
/// Frames without a pose, and runs with no matched frame to go by, are left as they are.
fn between_neighbours(poses: &[Option<Isometry3<f64>>], unmatched: &[usize]) -> Vec<Option<Isometry3<f64>>> {
    let n = poses.len();
    let free = |f: usize| poses[f].is_some() && !unmatched.contains(&f);
    let mut out = poses.to_vec();
    let mut f = 0;
    while f < n {
        if free(f) || poses[f].is_none() {
            f += 1;
            continue;
        }
        let end = (f..n).find(|&g| free(g) || poses[g].is_none()).unwrap_or(n);
        let before = f.checked_sub(1).filter(|&g| free(g));
        let after = Some(end).filter(|&g| g < n && free(g));
        // The pose at frame g from pose `a` at frame i moving at `velocity` (rotation vector and
        // translation per frame).
        let go = |a: &Isometry3<f64>, i: usize, w: &Vector3<f64>, v: &Vector3<f64>, g: usize| {
            let k = g as f64 - i as f64;
            Isometry3::from_parts(
                (a.translation.vector + v * k).into(),
                UnitQuaternion::from_scaled_axis(w * k) * a.rotation,
            )
        };
        let velocity = |a: usize, b: usize| -> Option<(Vector3<f64>, Vector3<f64>)> {
            let (pa, pb) = (poses[a]?, poses[b]?);
            let k = b as f64 - a as f64;
            Some((
                (pb.rotation * pa.rotation.inverse()).scaled_axis() / k,
                (pb.translation.vector - pa.translation.vector) / k,
            ))
        };
        let placed = match (before, after) {
            (Some(a), Some(b)) => velocity(a, b).map(|(w, v)| (a, w, v)),
            (Some(a), None) => {
                let from = (a.saturating_sub(3)..a).find(|&g| free(g) && (g..=a).all(free));
                from.and_then(|g| velocity(g, a)).map(|(w, v)| (a, w, v))
            }
            (None, Some(b)) => {
                let to = ((b + 1)..=(b + 3).min(n - 1)).rev().find(|&g| (b..=g).all(free));
                to.and_then(|g| velocity(b, g)).map(|(w, v)| (b, w, v))
            }
            (None, None) => None,
        };
        if let Some((a, w, v)) = placed
            && let Some(pa) = poses[a]
        {
            for (g, slot) in out.iter_mut().enumerate().take(end).skip(f) {
                *slot = Some(go(&pa, a, &w, &v, g));
            }
        }
        f = end;
    }
    out
}

/// Frames without a pose take their nearest neighbour's (they are not trained on, only carried).
fn fill_missing(poses: &[Option<Isometry3<f64>>]) -> Vec<Isometry3<f64>> {
    (0..poses.len())
        .map(|f| {
            (0..poses.len())
                .flat_map(|d| [f.checked_sub(d), Some(f + d)])
                .flatten()
                .find_map(|g| poses.get(g).copied().flatten())
                .unwrap_or_else(Isometry3::identity)
        })
        .collect()
}

/// How many matches frame `f` has with the frames of `added` (other than itself).
fn matches_to_earlier(pairs: &[PairRays], f: usize, added: &[usize]) -> usize {
    pairs
        .iter()
        .filter(|p| (p.a == f && added.contains(&p.b)) || (p.b == f && added.contains(&p.a)))
        .map(|p| p.points.len())
        .sum()
}

/// The scan's matches as rays between usable frames up to `interval` apart.
fn match_rays(data: &TrainData, matches: Option<&MatchSet>, config: &PoseFreeConfig) -> Vec<PairRays> {
    let Some(set) = matches else { return Vec::new() };
    let usable = |f: usize| data.frames.get(f).is_some_and(|fr| fr.mask_area > 0);
    let wanted = |p: &&PairMatches| {
        if p.loop_closure { config.loop_closures } else { p.b - p.a <= config.match_interval }
    };
    set.pairs
        .iter()
        .filter(wanted)
        .filter(|p| usable(p.a) && usable(p.b))
        .map(|p| PairRays {
            a: p.a,
            b: p.b,
            loop_closure: p.loop_closure,
            points: p
                .matches
                .iter()
                .map(|m| {
                    let (ua, ub) = (
                        Point2::new(f64::from(m.a[0]), f64::from(m.a[1])),
                        Point2::new(f64::from(m.b[0]), f64::from(m.b[1])),
                    );
                    let (na, nb) = (data.camera.undistort_to_normalised(ua), data.camera.undistort_to_normalised(ub));
                    MatchEnds {
                        dir_a: data.camera.unproject(ua).cast(),
                        dir_b: data.camera.unproject(ub).cast(),
                        norm_a: [na.x, na.y],
                        norm_b: [nb.x, nb.y],
                    }
                })
                .collect(),
        })
        .collect()
}

fn rows(p: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = p.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Matches between frame 0 (pose `seen`) and frame 1 on the fields' initial sphere, where frame 1
    /// sees the object at `truth` turned by `turn` about its centre: a loop pair (0, 1) that matched
    /// the same print on another side when `turn` is not the identity.
    fn sphere_loop(seen: &Isometry3<f64>, truth: &Isometry3<f64>, turn: &UnitQuaternion<f64>) -> PairRays {
        use crate::train::trainer::MatchEnds;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let radius = f64::from(crate::field::fields::FieldConfig::default().init_radius);
        let other = truth * Isometry3::from_parts(Default::default(), *turn);
        let mut points = Vec::new();
        while points.len() < 60 {
            let v = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let x = nalgebra::Point3::from(v.normalize() * radius);
            let (pa, pb) = (seen * x, other * x);
            // Only points on the sphere's near side in both views (no self-occlusion).
            if pa.z < seen.translation.z && pb.z < other.translation.z {
                points.push(MatchEnds {
                    dir_a: pa.coords.normalize().cast::<f32>(),
                    dir_b: pb.coords.normalize().cast::<f32>(),
                    norm_a: [pa.x / pa.z, pa.y / pa.z],
                    norm_b: [pb.x / pb.z, pb.y / pb.z],
                });
            }
        }
        PairRays { a: 0, b: 1, points, loop_closure: true }
    }

    #[test]
    fn a_loop_closure_that_matched_another_side_is_found_and_a_true_one_is_not() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let fields = crate::field::fields::Fields::new(
            &crate::field::fields::FieldConfig { sdf_res: 64, ..Default::default() },
            &mut rng,
        );
        let seen = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 3.0),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.0),
        );
        let truth = Isometry3::from_parts(
            nalgebra::Translation3::new(0.05, -0.02, 3.1),
            UnitQuaternion::from_euler_angles(0.1, 0.9, 0.1),
        );
        // Where the motion so far puts frame 1: drifted 25 degrees from the truth.
        let drift = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 25f64.to_radians());
        let start = Isometry3::from_parts(truth.translation, drift * truth.rotation);
        let views = [Matrix3::identity(); 2];
        let trained = |j: usize| (j == 0).then_some((seen, views[0]));
        // The default inlier threshold: 4 px at a focal length of 614 px.
        let check = LoopCheck { threshold: 4.0 / 614.0, seed: 1 };
        let found = |pair: PairRays| check.flipped(&fields, &[pair], &[1], &|_| start, &trained, &views);

        assert!(found(sphere_loop(&seen, &truth, &UnitQuaternion::identity())).is_empty(), "a drifted true loop");
        let flip = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 120f64.to_radians());
        let flipped = found(sphere_loop(&seen, &truth, &flip));
        assert!(flipped.len() == 1 && (flipped[0].2 - 120.0).abs() < 30.0, "{flipped:?}");
        // Only loops into the group from frames trained before it are checked.
        let mut near = sphere_loop(&seen, &truth, &flip);
        near.loop_closure = false;
        assert!(found(near).is_empty());
    }

    #[test]
    fn the_looser_prior_is_taken_only_where_the_masks_agree_clearly_better() {
        // The seed-4 gelatin box: fewer frames lost and the silhouettes 0.05 better.
        assert_eq!(chosen_adjustment(&[(8, 0.716), (0, 0.767)]), Some(1));
        // The seed-3 mustard: the looser prior's silhouettes agree worse.
        assert_eq!(chosen_adjustment(&[(0, 0.833), (0, 0.768)]), Some(0));
        // Better by less than the margin, or better but losing more frames: the default.
        assert_eq!(chosen_adjustment(&[(0, 0.850), (0, 0.860)]), Some(0));
        assert_eq!(chosen_adjustment(&[(0, 0.80), (2, 0.90)]), Some(0));
        assert_eq!(chosen_adjustment(&[]), None);
    }

    #[test]
    fn a_shorter_refinement_upsamples_and_solves_again_at_the_same_fractions() {
        let full = PoseFreeConfig::default();
        assert_eq!(full.refine_train.upsample, refine_upsampling(full.refine_train.steps));
        assert_eq!(full.pose_graph_again, vec![1000, 2000, 3000]);
        let short = full.with_refine_steps(2400);
        assert_eq!(short.refine_train.steps, 2400);
        assert_eq!(short.refine_train.upsample, vec![(600, 96, 64), (1440, 128, 96)]);
        assert_eq!(short.pose_graph_again, vec![600, 1200, 1800]);
    }

    fn pair(a: usize, b: usize, count: usize) -> PairRays {
        use nalgebra::Vector3;
        let end = MatchEnds { dir_a: Vector3::z(), dir_b: Vector3::z(), norm_a: [0.0; 2], norm_b: [0.0; 2] };
        PairRays { a, b, points: vec![end; count], loop_closure: false }
    }

    #[test]
    fn training_starts_where_the_matches_do_and_adds_the_frames_before_it_backwards() {
        // Frames 0-2 have almost no matches (a textureless side), 3 on do.
        let mut pairs = vec![pair(0, 1, 2), pair(2, 3, 12)];
        pairs.extend((3..7).map(|f| pair(f, f + 1, 40)));
        let usable: Vec<usize> = (0..8).collect();
        let start = start_index(&usable, &pairs);
        assert_eq!(start, 3);
        let groups = training_groups(&usable, start, 1);
        let order: Vec<usize> = groups.iter().map(|g| g[0]).collect();
        assert_eq!(order, [3, 4, 5, 6, 7, 2, 1, 0]);
        assert_eq!(training_groups(&usable, start, 3), vec![vec![3, 4, 5], vec![6, 7], vec![2, 1, 0]]);
        // Matched from the first frame, or not at all: in order.
        let all: Vec<PairRays> = (0..7).map(|f| pair(f, f + 1, 40)).collect();
        assert_eq!(start_index(&usable, &all), 0);
        assert_eq!(start_index(&usable, &[]), 0);
    }

    #[test]
    fn a_frame_extrapolates_from_the_frames_nearest_it_in_time() {
        // Joining in order: the last frames to join.
        assert_eq!(nearest_in_time(&[0, 1, 2, 3, 4, 5, 6, 7], 8, 3), [5, 6, 7]);
        // Joining backwards after the end: the frames just after it, the nearest last.
        assert_eq!(nearest_in_time(&[3, 4, 5, 6, 7, 8, 9], 2, 3), [5, 4, 3]);
        assert_eq!(nearest_in_time(&[3, 4], 2, 6), [4, 3]);
    }

    #[test]
    fn unmatched_frames_are_put_between_their_matched_neighbours() {
        use nalgebra::Translation3;
        // Truth: 5 degrees a frame about y, 1 cm a frame along x.
        let truth = |f: usize| {
            Isometry3::from_parts(
                Translation3::new(0.01 * f as f64, 0.0, 0.5),
                UnitQuaternion::from_euler_angles(0.0, (5.0 * f as f64).to_radians(), 0.0),
            )
        };
        let mut poses: Vec<Option<Isometry3<f64>>> = (0..12).map(|f| Some(truth(f))).collect();
        // Frames 0-1 (the start), 5-7 (the middle) and 11 (the end) unmatched, and thrown off.
        let unmatched = [0, 1, 5, 6, 7, 11];
        for &f in &unmatched {
            poses[f] = Some(Isometry3::from_parts(Translation3::new(0.3, 0.0, 0.5), UnitQuaternion::identity()));
        }
        poses[9] = None;
        let placed = between_neighbours(&poses, &unmatched);
        for f in [0, 1, 5, 6, 7] {
            let p = placed[f].expect("pose");
            assert!(p.rotation.angle_to(&truth(f).rotation).to_degrees() < 1e-6, "frame {f}");
            assert!((p.translation.vector - truth(f).translation.vector).norm() < 1e-9, "frame {f}");
        }
        // Frame 11 has one matched frame before it (10; 9 has no pose): nothing to take a velocity from.
        assert_eq!(placed[11], poses[11]);
        assert_eq!(placed[9], None);
        for f in [2, 3, 4, 8, 10] {
            assert_eq!(placed[f], poses[f]);
        }
        let pairs: Vec<PairRays> = (2..5).map(|f| pair(f, f + 1, 40)).chain([pair(8, 10, 40)]).collect();
        assert_eq!(unmatched_frames(&(0..12).collect::<Vec<_>>(), &pairs), [0, 1, 6, 7, 9, 11]);
        assert!(unmatched_frames(&[0, 1, 2], &[]).is_empty());
    }

    /// Poses turning about y by the given steps (degrees), frame after frame.
    fn turning(steps: &[f64]) -> MlpPoses {
        use nalgebra::UnitQuaternion;
        let mut poses = MlpPoses::new(PoseMlpConfig::default(), vec![2.0; steps.len() + 2], 1e-3, 1);
        poses.add_frame(0, &[], None);
        for (f, step) in steps.iter().enumerate().map(|(i, s)| (i + 1, s)) {
            let before = poses.pose(f - 1);
            let turn = UnitQuaternion::from_euler_angles(0.0, step.to_radians(), 0.0);
            poses.add_frame_at(f, &Isometry3::from_parts(before.translation, turn * before.rotation), None);
        }
        poses
    }

    #[test]
    fn a_step_that_training_made_several_times_the_typical_one_is_found() {
        let before = turning(&[4.0, 4.2, 3.8, 4.1]);
        let typical = before.median_step(&[0, 1, 2, 3, 4]);
        assert!((typical.to_degrees() - 4.1).abs() < 0.01, "{}", typical.to_degrees());
        let added = [0, 1, 2, 3, 4, 5];
        assert_eq!(thrown_step(&before, &turning(&[4.0, 4.2, 3.8, 4.1, 5.0]), &added, typical), None);
        // The new frame 35 degrees on (limit 3 x 4.1 + 2 = 14.3), a dragged predecessor at 16 after it.
        let thrown = turning(&[4.0, 4.2, 3.8, 16.0, 35.0]);
        let (frame, degrees) = thrown_step(&before, &thrown, &added, typical).expect("a jump");
        assert_eq!(frame, 5);
        assert!((degrees - 35.0).abs() < 1e-6, "{degrees}");
        // An early frame the shared network moved, far from the newest.
        let (frame, _) = thrown_step(&before, &turning(&[4.0, 20.0, 3.8, 4.1, 4.0]), &added, typical).expect("a jump");
        assert_eq!(frame, 2);
        // A step that was already fast before this training does not count again.
        let fast = turning(&[4.0, 20.0, 3.8, 4.1]);
        assert_eq!(thrown_step(&fast, &turning(&[4.0, 20.0, 3.8, 4.1, 4.0]), &added, typical), None);
    }

    #[test]
    fn a_trained_frame_that_a_group_moved_several_typical_steps_is_found() {
        use nalgebra::UnitQuaternion;
        let before = turning(&[4.0, 4.2, 3.8, 4.1]);
        let typical = before.median_step(&[0, 1, 2, 3, 4]);
        let trained = [0, 1, 2, 3, 4];
        let none = |_: usize| false;
        // Frames 2-4 turned together by 8 / 12 / 16 degrees: no step grows by more than 8, below the
        // limit (3 x 4.1 + 2 = 14.3), but frame 4 moved past it.
        let mut bent = before.clone();
        for (f, extra) in [(2, 8.0_f64), (3, 12.0), (4, 16.0)] {
            let p = bent.pose(f);
            let turn = UnitQuaternion::from_euler_angles(0.0, extra.to_radians(), 0.0);
            bent.add_frame_at(f, &Isometry3::from_parts(p.translation, turn * p.rotation), None);
        }
        assert_eq!(thrown_step(&before, &bent, &trained, typical), None);
        let (frame, degrees) = dragged_frame(&before, &bent, &trained, typical, &none).expect("dragged");
        assert_eq!(frame, 4);
        assert!((degrees - 16.0).abs() < 1e-6, "{degrees}");
        // A held frame may move; so may every frame by less than the limit.
        assert_eq!(dragged_frame(&before, &bent, &trained, typical, &|f| f == 4), None);
        assert_eq!(dragged_frame(&before, &before.clone(), &trained, typical, &none), None);
    }

    #[test]
    fn only_frames_outside_the_window_are_pinned() {
        let mut poses = turning(&[4.0; 29]);
        let added: Vec<usize> = (0..30).collect();
        pin_outside_window(&mut poses, &added, 0);
        assert!((0..30).all(|f| !poses.is_pinned(f)));
        pin_outside_window(&mut poses, &added, 20);
        assert!((0..10).all(|f| poses.is_pinned(f)) && (10..30).all(|f| !poses.is_pinned(f)));
    }

    #[test]
    fn a_registration_far_from_constant_velocity_is_refused() {
        use nalgebra::UnitQuaternion;
        let mut poses = turning(&[4.0, 4.0, 4.0, 4.0]);
        let tail = [0, 1, 2, 3, 4];
        poses.add_frame(5, &tail, None);
        let cv = poses.pose(5);
        let off = |degrees: f64| {
            let turn = UnitQuaternion::from_euler_angles(degrees.to_radians(), 0.0, 0.0);
            Isometry3::from_parts(cv.translation, turn * cv.rotation)
        };
        // Allowed: the median step (4) plus 1.5 degrees.
        let typical = Some(poses.median_step(&tail));
        assert!(near_constant_velocity(&poses, 5, &off(5.0), typical));
        assert!(!near_constant_velocity(&poses, 5, &off(6.0), typical));
        // Too early to know the motion: anything goes.
        assert!(near_constant_velocity(&poses, 5, &off(30.0), None));
    }

    #[test]
    fn only_groups_with_few_matches_hold_their_poses_once_the_motion_is_known() {
        let groups: Vec<Vec<usize>> = (0..8).map(|f| vec![f]).collect();
        // Frames 1-7 match their predecessor well, except frame 2 (too early to hold: two frames
        // trained before it) and frame 5 (few matches, and only to a frame two back).
        let pairs: Vec<PairRays> = [(0, 1, 50), (1, 2, 5), (2, 3, 50), (3, 4, 50), (3, 5, 10), (5, 6, 50), (6, 7, 50)]
            .iter()
            .map(|&(a, b, n)| pair(a, b, n))
            .collect();
        let held = hold_poses(&groups, &pairs);
        assert_eq!(held, [false, false, false, false, false, true, false, false]);
        // Without matches at all (the match loss off) nothing is held.
        assert!(hold_poses(&groups, &[]).iter().all(|h| !h));
    }
}
