//! Checkpoints of progressive training, taken between two groups of frames: the trainer's own
//! checkpoint (fields, optimisers, occupancy; `train::checkpoint`) at `path`, and beside it, as
//! `path.json`, what the pose-free loop adds (the Pose MLP with its anchors and optimiser, the frames
//! added, the resets). The two are tied by the trainer's step; a pair that does not match, or was made
//! with other settings or data, is ignored with a warning and training starts afresh.
//! Once the global refinement has begun, the trainer's checkpoint is the refinement's and the sidecar
//! carries what progressive training and EPnP ended with (`Progressive::refinement`).

use super::to_real::RealPose;
use crate::reconstruct::ReconstructError;
use crate::train::checkpoint::{self, TrainerState};
use crate::train::mlp_poses::MlpPoses;
use crate::train::trainer::{PoseRefinement, StepStats};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The pose-free loop's state after a group.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Progressive {
    /// The settings and data it was made with.
    pub fingerprint: String,
    /// The trainer checkpoint's step (the pair belongs together).
    pub step: usize,
    /// The first group still to add.
    pub next_group: usize,
    pub added: Vec<usize>,
    pub resets: Vec<usize>,
    pub reset_ref: Option<usize>,
    pub samples: usize,
    pub anneal_steps: Option<usize>,
    pub poses: MlpPoses,
    /// Groups trained again with their poses held after a frame was thrown (`fastest_step`).
    #[serde(default)]
    pub thrown: Vec<usize>,
    /// Loop closures (frame pairs) dropped because training with them tripped a guard.
    #[serde(default)]
    pub dropped_loops: Vec<(usize, usize)>,
    /// Set once the global refinement has begun: progressive training is over (`poses` is its final
    /// Pose MLP) and the trainer checkpoint is the refinement's.
    #[serde(default)]
    pub refinement: Option<Refinement>,
}

/// The global refinement under way, and what the phases before it ended with.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Refinement {
    /// Refinement steps done.
    pub done: usize,
    pub poses: PoseRefinement,
    /// EPnP's real-camera poses, per frame.
    pub real: Vec<Option<RealPose>>,
    pub last: StepStats,
    /// Wall seconds of progressive training and of virtual -> real, for the report.
    pub progressive_s: f64,
    pub to_real_s: f64,
}

impl Progressive {
    /// The state before the first group.
    pub fn start(fingerprint: String, poses: MlpPoses, anneal_steps: Option<usize>) -> Self {
        Self {
            fingerprint,
            step: 0,
            next_group: 0,
            added: Vec::new(),
            resets: Vec::new(),
            reset_ref: None,
            samples: 0,
            anneal_steps,
            poses,
            thrown: Vec::new(),
            dropped_loops: Vec::new(),
            refinement: None,
        }
    }
}

fn sidecar(path: &Path) -> PathBuf {
    path.with_extension("json")
}

/// Writes both files (each to a temporary file renamed into place).
pub fn save(path: &Path, trainer: &TrainerState, progressive: &Progressive) -> Result<(), ReconstructError> {
    checkpoint::save(path, trainer)?;
    let io = |source| checkpoint::CheckpointError::Io { path: sidecar(path), source };
    let json = serde_json::to_vec(progressive).map_err(|e| io(std::io::Error::other(e)))?;
    crate::atomic_file::write(&sidecar(path), &json).map_err(io)?;
    Ok(())
}

/// The checkpoint at `path` when there is one made with `fingerprint`; Err(why) when there is one
/// that cannot be used (the caller warns and starts afresh).
pub fn load(path: &Path, fingerprint: &str) -> Result<Option<(TrainerState, Progressive)>, String> {
    if !path.is_file() || !sidecar(path).is_file() {
        return Ok(None);
    }
    let trainer = checkpoint::load(path).map_err(|e| e.to_string())?;
    let text = std::fs::read(sidecar(path)).map_err(|e| format!("{}: {e}", sidecar(path).display()))?;
    let progressive: Progressive = serde_json::from_slice(&text)
        .map_err(|e| format!("{}: not a pose-free checkpoint of this version ({e})", sidecar(path).display()))?;
    if progressive.fingerprint != fingerprint || trainer.fingerprint != fingerprint {
        return Err("the checkpoint was made with other settings or data".into());
    }
    if progressive.step != trainer.step {
        return Err("the checkpoint's two files are from different steps (killed while writing)".into());
    }
    Ok(Some((trainer, progressive)))
}

/// Removes a finished run's checkpoint (a stale one would only confuse the next run).
pub fn remove(path: &Path) {
    let _ = std::fs::remove_file(path);
    let _ = std::fs::remove_file(sidecar(path));
}
