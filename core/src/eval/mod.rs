//! Benchmark metrics (`fmov eval`): trajectory (ATE, AUC_ATE, RPE after Sim(3) alignment) and surface
//! (HD_RMSE after scale-aware ICP) accuracy of a result against a scan's ground truth.
//!
//! Both are invariant to the unknown scale and frame of a monocular result: the trajectory alignment
//! maps the predicted object frame onto the true one and initialises the ICP.

mod icp;
pub mod surface;
mod trajectory;

pub use icp::{IcpResult, scale_aware_icp};
pub use surface::SurfaceIndex;
pub use trajectory::{AUC_MAX_CM, TrajectoryMetrics, align_trajectory, trajectory_metrics};

use crate::mesh::{MeshError, TriMesh};
use crate::scan::{Scan, ScanError, read_poses};
use nalgebra::{Isometry3, Point3, Similarity3, Translation3, UnitQuaternion};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum EvalError {
    #[error("{}: the scan has no ground truth (gt/poses.json); only scans with ground truth can be scored", path.display())]
    NoGroundTruth { path: PathBuf },
    #[error("{}: missing; a result folder holds poses.json (and mesh.ply, mesh.obj or mesh.glb)", path.display())]
    MissingPoses { path: PathBuf },
    #[error("{}: {found} poses for a scan of {expected} frames; write one entry per frame (null where there is no estimate)", path.display())]
    PoseCount { path: PathBuf, expected: usize, found: usize },
    #[error(transparent)]
    Scan(#[from] ScanError),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{}: cannot write the metrics ({reason}); check that the folder exists and is writable", path.display())]
    Write { path: PathBuf, reason: String },
}

/// The file in a result folder that holds its `Metrics`.
pub const METRICS_FILE: &str = "metrics.json";

/// How the surface is sampled.
#[derive(Debug, Clone, Copy)]
pub struct EvalOptions {
    /// Surface samples per mesh for the distances.
    pub samples: usize,
    /// Samples of the predicted surface used by the ICP.
    pub icp_samples: usize,
    pub icp_iterations: usize,
    pub seed: u64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self { samples: 100_000, icp_samples: 20_000, icp_iterations: 100, seed: 0 }
    }
}

/// Surface accuracy after alignment, millimetres (the ground truth is in metres).
#[derive(Debug, Clone, Serialize)]
pub struct MeshMetrics {
    /// RMS over both sample sets of the distance to the other surface.
    pub hd_rmse_mm: f64,
    pub hd_pred_to_gt_mm: f64,
    pub hd_gt_to_pred_mm: f64,
    /// Mean of the two mean distances.
    pub chamfer_mm: f64,
    /// Scale of the final similarity (predicted units -> metres).
    pub icp_scale: f64,
    pub icp_iterations: usize,
    /// One-way ICP changed the initial scale by more than 1.5x: the symmetric variant was used.
    pub icp_symmetric: bool,
}

/// Everything `fmov eval` reports; `metrics.json` holds it (absent figures are `null`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Metrics {
    pub hd_rmse_mm: Option<f64>,
    pub hd_pred_to_gt_mm: Option<f64>,
    pub hd_gt_to_pred_mm: Option<f64>,
    pub chamfer_mm: Option<f64>,
    pub ate_rmse_cm: Option<f64>,
    pub auc_ate: f64,
    pub rpe_t_cm: Option<f64>,
    pub rpe_r_deg: Option<f64>,
    pub frames_total: usize,
    pub frames_estimated: usize,
    pub icp_scale: Option<f64>,
    pub icp_iterations: Option<usize>,
    pub per_frame_ate_cm: Vec<Option<f64>>,
    /// Things the reader should know (no mesh, alignment fell back, ...).
    pub notes: Vec<String>,
}

impl Metrics {
    /// Writes `folder/metrics.json`; returns its path.
    pub fn write(&self, folder: &Path) -> Result<PathBuf, EvalError> {
        let path = folder.join(METRICS_FILE);
        let err = |reason: String| EvalError::Write { path: path.clone(), reason };
        let text = serde_json::to_string_pretty(self).map_err(|e| err(e.to_string()))?;
        std::fs::write(&path, text).map_err(|e| err(e.to_string()))?;
        Ok(path)
    }

    /// Removes `folder/metrics.json`, if there is one: a new result is about to replace the one it
    /// scored, and stale metrics must not be shown for it.
    pub fn discard(folder: &Path) -> Result<(), EvalError> {
        let path = folder.join(METRICS_FILE);
        match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(EvalError::Write { path, reason: format!("cannot remove the old metrics: {e}") })
            }
            _ => Ok(()),
        }
    }

    /// The metrics a result folder was scored with, if it has been (and the file is readable).
    pub fn read(folder: &Path) -> Option<Self> {
        let text = std::fs::read_to_string(folder.join(METRICS_FILE)).ok()?;
        serde_json::from_str(&text).ok()
    }
}

/// Scores predicted poses (and mesh) against ground truth.
pub fn evaluate(
    gt_poses: &[Isometry3<f64>],
    gt_mesh: Option<&TriMesh>,
    pred_poses: &[Option<Isometry3<f64>>],
    pred_mesh: Option<&TriMesh>,
    options: &EvalOptions,
) -> Metrics {
    let mut notes = Vec::new();
    let alignment = align_trajectory(pred_poses, gt_poses);
    if alignment.is_none() {
        notes.push(
            "trajectory could not be aligned (fewer than 3 estimated frames, or collinear camera centres): AUC_ATE = 0"
                .into(),
        );
    }
    let traj = trajectory_metrics(pred_poses, gt_poses, alignment.as_ref());
    let mesh = match (pred_mesh, gt_mesh) {
        (Some(pred), Some(gt)) => {
            let init = alignment.unwrap_or_else(|| {
                notes.push("mesh alignment initialised from centroids and sizes, not from the trajectory".into());
                centroid_alignment(pred, gt)
            });
            let m = mesh_metrics(pred, gt, init, options);
            if m.icp_symmetric {
                notes.push(
                    "one-way scale-aware ICP collapsed the scale; the symmetric variant (pairs both ways) was used"
                        .into(),
                );
            }
            Some(m)
        }
        (None, _) => {
            notes.push("no predicted mesh: surface metrics not computed".into());
            None
        }
        (_, None) => {
            notes.push("the scan has no ground-truth mesh: surface metrics not computed".into());
            None
        }
    };
    Metrics {
        hd_rmse_mm: mesh.as_ref().map(|m| m.hd_rmse_mm),
        hd_pred_to_gt_mm: mesh.as_ref().map(|m| m.hd_pred_to_gt_mm),
        hd_gt_to_pred_mm: mesh.as_ref().map(|m| m.hd_gt_to_pred_mm),
        chamfer_mm: mesh.as_ref().map(|m| m.chamfer_mm),
        ate_rmse_cm: traj.ate_rmse_cm,
        auc_ate: traj.auc_ate,
        rpe_t_cm: traj.rpe_t_cm,
        rpe_r_deg: traj.rpe_r_deg,
        frames_total: traj.frames_total,
        frames_estimated: traj.frames_estimated,
        icp_scale: mesh.as_ref().map(|m| m.icp_scale),
        icp_iterations: mesh.as_ref().map(|m| m.icp_iterations),
        per_frame_ate_cm: traj.per_frame_error_cm,
        notes,
    }
}

/// Aligns `pred` to `gt` (from `init`) by scale-aware ICP, then measures surface distances both ways.
pub fn mesh_metrics(pred: &TriMesh, gt: &TriMesh, init: Similarity3<f64>, options: &EvalOptions) -> MeshMetrics {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(options.seed);
    let gt_index = SurfaceIndex::new(gt);
    let icp_source = pred.sample_surface(options.icp_samples, &mut rng);
    let mut icp = scale_aware_icp(&icp_source, &gt_index, init, options.icp_iterations);
    // One-way ICP collapsed or blew up the scale: redo it with pairs both ways.
    let ratio = icp.transform.scaling() / init.scaling();
    let symmetric = !(0.67..=1.5).contains(&ratio);
    if symmetric {
        let gt_points = gt.sample_surface(options.icp_samples, &mut rng);
        let pred_index = SurfaceIndex::new(pred);
        icp = icp::symmetric_scale_aware_icp(
            &icp_source,
            &pred_index,
            &gt_points,
            &gt_index,
            init,
            options.icp_iterations,
        );
    }
    let aligned = pred.transformed(|p| icp.transform.transform_point(p));
    let pred_samples = aligned.sample_surface(options.samples, &mut rng);
    let gt_samples = gt.sample_surface(options.samples, &mut rng);
    let d_pg = gt_index.distances(&pred_samples);
    let d_gp = SurfaceIndex::new(&aligned).distances(&gt_samples);
    let rms = |d: &[f64]| (d.iter().map(|v| v * v).sum::<f64>() / d.len().max(1) as f64).sqrt();
    let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len().max(1) as f64;
    let both: Vec<f64> = d_pg.iter().chain(&d_gp).copied().collect();
    MeshMetrics {
        hd_rmse_mm: rms(&both) * 1000.0,
        hd_pred_to_gt_mm: rms(&d_pg) * 1000.0,
        hd_gt_to_pred_mm: rms(&d_gp) * 1000.0,
        chamfer_mm: 0.5 * (mean(&d_pg) + mean(&d_gp)) * 1000.0,
        icp_scale: icp.transform.scaling(),
        icp_iterations: icp.iterations,
        icp_symmetric: symmetric,
    }
}

/// Fallback initial alignment: match centroids and RMS radii (no rotation).
fn centroid_alignment(pred: &TriMesh, gt: &TriMesh) -> Similarity3<f64> {
    let stats = |m: &TriMesh| {
        let n = m.positions.len().max(1) as f64;
        let c = m.positions.iter().fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords) / n;
        let r = (m.positions.iter().map(|p| (p.coords - c).norm_squared()).sum::<f64>() / n).sqrt();
        (Point3::from(c), r)
    };
    let ((cp, rp), (cg, rg)) = (stats(pred), stats(gt));
    let scale = if rp > 0.0 { rg / rp } else { 1.0 };
    let t = cg.coords - scale * cp.coords;
    Similarity3::from_parts(Translation3::from(t), UnitQuaternion::identity(), scale)
}

/// The mesh file of a result folder: `mesh.ply`, `mesh.obj` or `mesh.glb`, in that order.
pub fn result_mesh_path(result: &Path) -> Option<PathBuf> {
    ["mesh.ply", "mesh.obj", "mesh.glb"].iter().map(|n| result.join(n)).find(|p| p.is_file())
}

/// Reads a scan's ground truth and a result folder and scores it.
pub fn evaluate_folder(scan: &Scan, result: &Path, options: &EvalOptions) -> Result<Metrics, EvalError> {
    let gt_poses =
        scan.gt_poses()?.ok_or_else(|| EvalError::NoGroundTruth { path: scan.root.join("gt/poses.json") })?;
    let gt_mesh = scan.gt_mesh_path().map(|p| TriMesh::load(&p)).transpose()?;
    let poses_path = result.join("poses.json");
    if !poses_path.is_file() {
        return Err(EvalError::MissingPoses { path: poses_path });
    }
    let pred_poses = read_poses(&poses_path)?;
    if pred_poses.len() != gt_poses.len() {
        return Err(EvalError::PoseCount { path: poses_path, expected: gt_poses.len(), found: pred_poses.len() });
    }
    let pred_mesh = result_mesh_path(result).map(|p| TriMesh::load(&p)).transpose()?;
    Ok(evaluate(&gt_poses, gt_mesh.as_ref(), &pred_poses, pred_mesh.as_ref(), options))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_are_kept_read_back_and_discarded() -> Result<(), EvalError> {
        let dir = tempfile::tempdir().map_err(|e| EvalError::Write { path: PathBuf::new(), reason: e.to_string() })?;
        let gt = vec![Isometry3::identity(); 3];
        let metrics = evaluate(&gt, None, &[Some(gt[0]), Some(gt[1]), None], None, &EvalOptions::default());
        metrics.write(dir.path())?;
        let back = Metrics::read(dir.path()).ok_or(EvalError::Write { path: PathBuf::new(), reason: "gone".into() })?;
        assert_eq!((back.frames_total, back.frames_estimated), (3, 2));
        Metrics::discard(dir.path())?;
        assert!(Metrics::read(dir.path()).is_none());
        // Nothing to discard is not an error.
        Metrics::discard(dir.path())
    }
}
