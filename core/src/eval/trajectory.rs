//! Trajectory metrics of a monocular result: Sim(3) alignment of camera centres, ATE, AUC_ATE, RPE.

use crate::geometry::{camera_centre_in_object, similarity_on_pose, umeyama};
use nalgebra::{Isometry3, Point3, Similarity3};
use serde::Serialize;

/// AUC_ATE's upper threshold, centimetres: AUC = mean(max(0, 10 - e_cm)), so 10 is perfect.
pub const AUC_MAX_CM: f64 = 10.0;

#[derive(Debug, Clone, Serialize)]
pub struct TrajectoryMetrics {
    pub frames_total: usize,
    pub frames_estimated: usize,
    /// RMS of the aligned camera-centre errors over estimated frames (cm); `None` without alignment.
    pub ate_rmse_cm: Option<f64>,
    /// Frames without an estimate count as failures (0).
    pub auc_ate: f64,
    pub rpe_t_cm: Option<f64>,
    pub rpe_r_deg: Option<f64>,
    /// Per-frame aligned centre error (cm), `None` for frames without an estimate.
    pub per_frame_error_cm: Vec<Option<f64>>,
}

/// Aligns the predicted trajectory to the ground truth: the similarity that maps predicted camera
/// centres (in the predicted object frame) onto the true ones (in the true object frame), and so also
/// the predicted object frame onto the true one. `None` with fewer than 3 estimated frames or when the
/// centres are degenerate (collinear).
pub fn align_trajectory(pred: &[Option<Isometry3<f64>>], gt: &[Isometry3<f64>]) -> Option<Similarity3<f64>> {
    let (src, dst): (Vec<Point3<f64>>, Vec<Point3<f64>>) = pred
        .iter()
        .zip(gt)
        .filter_map(|(p, g)| p.as_ref().map(|p| (camera_centre_in_object(p), camera_centre_in_object(g))))
        .unzip();
    umeyama(&src, &dst, true)
}

/// Metrics for object-to-camera poses `pred` (any scale, `None` = no estimate) against `gt` (metres).
pub fn trajectory_metrics(
    pred: &[Option<Isometry3<f64>>],
    gt: &[Isometry3<f64>],
    alignment: Option<&Similarity3<f64>>,
) -> TrajectoryMetrics {
    let frames_total = gt.len();
    let frames_estimated = pred.iter().take(frames_total).filter(|p| p.is_some()).count();
    let Some(s) = alignment else {
        return TrajectoryMetrics {
            frames_total,
            frames_estimated,
            ate_rmse_cm: None,
            auc_ate: 0.0,
            rpe_t_cm: None,
            rpe_r_deg: None,
            per_frame_error_cm: vec![None; frames_total],
        };
    };
    let per_frame_error_cm: Vec<Option<f64>> = (0..frames_total)
        .map(|i| {
            pred.get(i).copied().flatten().map(|p| {
                let c = s.transform_point(&camera_centre_in_object(&p));
                (c - camera_centre_in_object(&gt[i])).norm() * 100.0
            })
        })
        .collect();
    let errors: Vec<f64> = per_frame_error_cm.iter().flatten().copied().collect();
    let ate_rmse_cm =
        (!errors.is_empty()).then(|| (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt());
    let auc_ate = per_frame_error_cm.iter().map(|e| e.map_or(0.0, |e| (AUC_MAX_CM - e).max(0.0))).sum::<f64>()
        / frames_total.max(1) as f64;

    // RPE (as nope-nerf): camera-to-object poses, the predicted ones mapped by the alignment; relative
    // motion between consecutive frames; error = inv(gt_rel) * pred_rel.
    let (mut sum_t, mut sum_r, mut pairs) = (0.0, 0.0, 0usize);
    for i in 0..frames_total.saturating_sub(1) {
        let (Some(p0), Some(p1)) = (pred.get(i).copied().flatten(), pred.get(i + 1).copied().flatten()) else {
            continue;
        };
        let (q0, q1) = (similarity_on_pose(s, &p0.inverse()), similarity_on_pose(s, &p1.inverse()));
        let (g0, g1) = (gt[i].inverse(), gt[i + 1].inverse());
        let err = (g0.inverse() * g1).inverse() * (q0.inverse() * q1);
        sum_t += err.translation.vector.norm() * 100.0;
        sum_r += err.rotation.angle().to_degrees();
        pairs += 1;
    }
    TrajectoryMetrics {
        frames_total,
        frames_estimated,
        ate_rmse_cm,
        auc_ate,
        rpe_t_cm: (pairs > 0).then(|| sum_t / pairs as f64),
        rpe_r_deg: (pairs > 0).then(|| sum_r / pairs as f64),
        per_frame_error_cm,
    }
}
