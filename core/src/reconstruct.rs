//! The reconstruction driver: scan -> training -> mesh + poses, emitting progress messages, checking
//! a cancel flag between steps. The CLI and the studio both run it.

use crate::field::fields::{EvalScratch, Fields};
use crate::mesh::extract::{extract_surface, remove_floaters};
use crate::mesh::{LengthUnit, TriMesh};
use crate::scan::{Scan, ScanError};
use crate::train::checkpoint;
use crate::train::data::{DataError, Normalisation, RayFrame, TrainData};
use crate::train::trainer::{StepStats, TrainConfig, Trainer};
use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ReconstructError {
    #[error("{}: no ground-truth poses (gt/poses.json), but --poses gt asks for them", path.display())]
    NoGroundTruthPoses { path: std::path::PathBuf },
    #[error(
        "training diverged at step {step} (non-finite values) and did not recover after rolling back three times; lower the learning rates with --config (e.g. {{\"lr_sdf\": 1e-3}})"
    )]
    Diverged { step: usize },
    #[error(
        "training diverged at step {step} while adding frame {frame} (non-finite values) and did not recover after rolling back three times; check that frame's mask, or lower the learning rates with --config"
    )]
    DivergedAt { step: usize, frame: usize },
    #[error("cancelled at step {step}; the state is checkpointed: run the same command again to resume")]
    Cancelled { step: usize },
    #[error("the optimisation produced no surface (the SDF has no zero crossing); check the masks")]
    NoSurface,
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    #[error(transparent)]
    Scan(#[from] ScanError),
}

/// Named settings shared by the CLI and the studio.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    Fast,
    Default,
    Quality,
}

impl Preset {
    /// The known-pose settings of a preset. All three keep the surface sharp (a floor under NeuS's
    /// sharpness) and bound the pull of rays outside the mask (a hand in front of the object): without
    /// both, the surface drifts ~2 mm outwards and longer training does not pay off (README).
    pub fn config(self) -> TrainConfig {
        let base = TrainConfig { min_inv_s_end: 100.0, mask_negative_knee: 0.5, ..TrainConfig::default() };
        match self {
            // 600 steps x 768 rays were enough on the 640 x 480 scans but left the 480 x 360 demo
            // inflated (4.1 mm against 2.26 mm at these settings).
            Preset::Fast => base,
            Preset::Default => TrainConfig { steps: 2000, upsample: vec![(800, 64, 64), (1400, 128, 96)], ..base },
            Preset::Quality => TrainConfig { steps: 4000, upsample: vec![(1600, 64, 64), (2800, 128, 96)], ..base },
        }
    }

    /// The pose-free settings of a preset (the CLI's and the studio's).
    pub fn pose_free_config(self) -> crate::pose_free::PoseFreeConfig {
        let base = crate::pose_free::PoseFreeConfig::default();
        match self {
            // The surface fit keeps the default's 2000 steps: on the 40-frame can the fast
            // known-pose settings gave 1.60 mm HD_RMSE, the default's 1.23, the refinement's own
            // surface 1.37.
            Preset::Fast => crate::pose_free::PoseFreeConfig { steps_per_group: 25, first_steps: 200, ..base }
                .with_refine_steps(2400),
            Preset::Default => base,
            Preset::Quality => crate::pose_free::PoseFreeConfig {
                steps_per_group: 80,
                surface_fit: Some(Preset::Quality.config()),
                ..base
            },
        }
    }
}

/// What the driver tells its caller while it works.
#[derive(Debug, Clone)]
pub enum Progress {
    Phase(&'static str),
    Step(StepStats),
    Warning(String),
    /// Pose-free progressive training added a frame (group): for live views of the poses and shape.
    Frames(Box<FramesProgress>),
}

/// Where progressive training stands after adding a group of frames.
#[derive(Debug, Clone)]
pub struct FramesProgress {
    /// Frames added so far, of `total` usable ones.
    pub added: usize,
    pub total: usize,
    pub colour_l1: f32,
    pub match_px: f32,
    /// Per frame of the scan: object (normalised units) -> that frame's ray camera (its virtual
    /// camera, or the real one without), for the frames added so far.
    pub virtual_poses: Vec<Option<Isometry3<f64>>>,
    /// The current shape every few frames (normalised units), else None.
    pub preview: Option<TriMesh>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PhaseTime {
    pub phase: &'static str,
    pub wall_s: f64,
}

#[derive(Debug, Clone)]
pub struct Reconstruction {
    /// In the scan's units (metres) when the poses were metric.
    pub mesh: TriMesh,
    pub poses: Vec<Option<Isometry3<f64>>>,
    pub normalisation: Normalisation,
    pub last: StepStats,
    pub phases: Vec<PhaseTime>,
    pub samples_per_second: f64,
    pub skipped_frames: Vec<usize>,
    /// The trained fields (unit sphere = `normalisation`), for baking a texture or re-meshing.
    pub fields: Fields,
}

const SNAPSHOT_EVERY: usize = 100;
/// Seconds of training between checkpoints.
pub const CHECKPOINT_EVERY_S: f64 = 20.0;

pub(crate) fn fingerprint(data: &TrainData) -> String {
    let k = data.camera.intrinsics;
    let areas: usize = data.frames.iter().map(|f| f.mask_area).sum();
    format!("{} frames, {} x {}, fx {}, mask pixels {areas}", data.frames.len(), k.width, k.height, k.fx)
}

fn same_settings(a: &TrainConfig, b: &TrainConfig) -> bool {
    serde_json::to_value(a).ok() == serde_json::to_value(b).ok()
}
const MAX_ROLLBACKS: usize = 3;

fn fields_finite(trainer: &Trainer) -> bool {
    let f = &trainer.fields;
    f.variance.is_finite() && f.mlp.params.iter().all(|v| v.is_finite())
}

/// Tells the caller which frames training skips (empty masks).
pub(crate) fn warn_skipped(data: &TrainData, progress: &mut dyn FnMut(Progress)) {
    if !data.skipped.is_empty() {
        progress(Progress::Warning(format!(
            "{} frame(s) with an empty mask are skipped: {:?}",
            data.skipped.len(),
            data.skipped
        )));
    }
}

/// Reconstructs the object of `scan` with its ground-truth poses held fixed.
///
/// With `checkpoint`, the state is saved there every [`CHECKPOINT_EVERY_S`] seconds and when cancelled,
/// and a run that finds a checkpoint made with the same settings on the same data continues from it.
pub fn reconstruct_known_poses(
    scan: &Scan,
    config: TrainConfig,
    checkpoint: Option<&Path>,
    progress: &mut dyn FnMut(Progress),
    cancel: &AtomicBool,
) -> Result<Reconstruction, ReconstructError> {
    let mut phases = Vec::new();
    let t0 = Instant::now();
    progress(Progress::Phase("loading"));
    let poses = scan
        .gt_poses()?
        .ok_or_else(|| ReconstructError::NoGroundTruthPoses { path: scan.root.join("gt/poses.json") })?;
    let data = TrainData::load(scan)?;
    warn_skipped(&data, progress);
    let norm = data.normalisation(&poses)?;
    let frames: Vec<RayFrame> = poses.iter().map(|p| RayFrame::new(p, &norm)).collect();
    let skipped_frames = data.skipped.clone();
    phases.push(PhaseTime { phase: "loading", wall_s: t0.elapsed().as_secs_f64() });

    progress(Progress::Phase("training"));
    let trained = train_with_poses(Arc::new(data), frames, config, checkpoint, progress, cancel)?;
    let (trainer, last, samples, train_s) = (trained.trainer, trained.last, trained.samples, trained.train_s);
    phases.push(PhaseTime { phase: "training", wall_s: train_s });

    progress(Progress::Phase("meshing"));
    let t2 = Instant::now();
    let mut mesh = extract_coloured_mesh(&trainer, &norm)?;
    mesh.unit = Some(LengthUnit::Metre); // the ground-truth poses are metric (scan format)
    phases.push(PhaseTime { phase: "meshing", wall_s: t2.elapsed().as_secs_f64() });
    Ok(Reconstruction {
        mesh,
        poses: poses.into_iter().map(Some).collect(),
        normalisation: norm,
        last,
        phases,
        samples_per_second: samples as f64 / train_s.max(1e-9),
        skipped_frames,
        fields: trainer.fields,
    })
}

/// A known-pose training run's trainer and figures.
pub(crate) struct Trained {
    pub trainer: Trainer,
    pub last: StepStats,
    pub samples: usize,
    pub train_s: f64,
}

/// Trains the fields on `data` with every frame's pose held fixed (`frames`), checkpointing as
/// [`reconstruct_known_poses`] does; shared with pose-free reconstruction's last phase, which fits
/// the surface afresh to the bundle-adjusted poses.
pub(crate) fn train_with_poses(
    data: Arc<TrainData>,
    frames: Vec<RayFrame>,
    config: TrainConfig,
    checkpoint: Option<&Path>,
    progress: &mut dyn FnMut(Progress),
    cancel: &AtomicBool,
) -> Result<Trained, ReconstructError> {
    let t1 = Instant::now();
    let steps = config.steps;
    let fingerprint = fingerprint(&data);
    let mut trainer = match checkpoint.filter(|p| p.is_file()).map(checkpoint::load) {
        Some(Ok(state)) if state.fingerprint == fingerprint && same_settings(&state.config, &config) => {
            progress(Progress::Warning(format!("resuming from the checkpoint at step {}", state.step)));
            Trainer::from_state(state, data, frames)
        }
        Some(Ok(_)) => {
            progress(Progress::Warning("the checkpoint was made with other settings or data: starting afresh".into()));
            Trainer::new(config, data, frames)
        }
        Some(Err(e)) => {
            progress(Progress::Warning(format!("{e}: starting afresh")));
            Trainer::new(config, data, frames)
        }
        None => Trainer::new(config, data, frames),
    };
    let mut last_save = Instant::now();
    let save = |trainer: &Trainer| -> Result<(), ReconstructError> {
        match checkpoint {
            Some(path) => Ok(checkpoint::save(path, &trainer.state(&fingerprint))?),
            None => Ok(()),
        }
    };
    let mut last = StepStats::default();
    let mut samples = 0usize;
    // Last state known to be good, for rolling back a divergence instead of producing garbage.
    let mut good = (trainer.step, trainer.fields.clone());
    let mut rollbacks = 0;
    while trainer.step < steps {
        if cancel.load(Ordering::Relaxed) {
            save(&trainer)?;
            return Err(ReconstructError::Cancelled { step: trainer.step });
        }
        if last_save.elapsed().as_secs_f64() > CHECKPOINT_EVERY_S {
            save(&trainer)?;
            last_save = Instant::now();
        }
        let stats = trainer.step();
        if !stats.is_finite() || !fields_finite(&trainer) {
            rollbacks += 1;
            if rollbacks > MAX_ROLLBACKS {
                return Err(ReconstructError::Diverged { step: stats.step });
            }
            trainer.restore(good.1.clone());
            trainer.lr_scale *= 0.5;
            progress(Progress::Warning(format!(
                "non-finite values at step {}: rolled back to step {} and halved the learning rates",
                stats.step, good.0
            )));
            continue;
        }
        if trainer.step.is_multiple_of(SNAPSHOT_EVERY) {
            good = (trainer.step, trainer.fields.clone());
        }
        samples += stats.samples;
        last = stats;
        progress(Progress::Step(stats));
    }
    let train_s = t1.elapsed().as_secs_f64();
    if let Some(path) = checkpoint {
        // The run is complete; a stale checkpoint would only confuse the next one.
        let _ = std::fs::remove_file(path);
    }
    Ok(Trained { trainer, last, samples, train_s })
}

/// Zero level set, floaters removed, coloured by the colour field seen along the normal, in metric units.
pub(crate) fn extract_coloured_mesh(trainer: &Trainer, norm: &Normalisation) -> Result<TriMesh, ReconstructError> {
    let fields = &trainer.fields;
    let raw = extract_surface(&fields.sdf);
    let mut mesh = remove_floaters(&raw, 0.05);
    if mesh.triangles.is_empty() {
        return Err(ReconstructError::NoSurface);
    }
    let mut scratch = EvalScratch::new(fields);
    let colors = mesh.positions.iter().map(|p| to_u8(surface_colour(fields, p, &mut scratch))).collect();
    mesh.colors = Some(colors);
    Ok(mesh.transformed(|p| norm.from_unit(&Point3::from(p.coords))))
}

/// The colour field at a surface point (unit coordinates), seen along the SDF normal: view-independent,
/// the colour both the vertex colours and the baked texture use.
pub(crate) fn surface_colour(fields: &Fields, p: &Point3<f64>, scratch: &mut EvalScratch) -> [f32; 3] {
    let x: Vector3<f32> = p.coords.cast();
    let g = fields.sdf.gradient(&fields.sdf.cell(&x), 0);
    let view = -g / g.norm().max(1e-6);
    fields.colour_at(&x, &view, scratch)
}

fn to_u8(rgb: [f32; 3]) -> [u8; 3] {
    rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)
}
