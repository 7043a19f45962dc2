//! `poses.json`: one object-to-camera 4x4 per frame, `null` where a result has no estimate.

use super::ScanError;
use crate::geometry::{isometry_from_matrix, isometry_to_rows, matrix_from_rows};
use crate::mesh::LengthUnit;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Serialize, Deserialize)]
struct PosesFile {
    object_to_camera: Vec<Option<[[f64; 4]; 4]>>,
    /// The translations' unit; absent in scans (metres by the format) and older results.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    unit: Option<LengthUnit>,
}

/// Reads a poses file. Rows must form rigid motions (rotation + translation, any translation scale).
/// `null` entries come back as `None`.
pub fn read_poses(path: &Path) -> Result<Vec<Option<Isometry3<f64>>>, ScanError> {
    let text = std::fs::read_to_string(path).map_err(ScanError::io(path))?;
    let file: PosesFile = serde_json::from_str(&text).map_err(|e| {
        // Python's json module writes NaN / Infinity, which JSON (and serde_json) reject.
        let non_finite = ["NaN", "Infinity", "1e999"].iter().any(|t| text.contains(t));
        let reason = if non_finite {
            format!("a pose holds a non-finite value (NaN or infinity), at {e}; the estimate diverged there")
        } else {
            format!("{e} (expected {{\"object_to_camera\": [[[r00, r01, r02, tx], ...4 rows], ...]}})")
        };
        ScanError::InvalidPoses { path: path.to_path_buf(), reason }
    })?;
    file.object_to_camera
        .iter()
        .enumerate()
        .map(|(frame, rows)| {
            rows.as_ref()
                .map(|rows| {
                    isometry_from_matrix(&matrix_from_rows(rows)).map_err(|source| ScanError::NonRigidPose {
                        path: path.to_path_buf(),
                        frame,
                        source,
                    })
                })
                .transpose()
        })
        .collect()
}

/// Reads poses that must exist for every one of `frames` frames (ground truth).
pub fn read_complete_poses(path: &Path, frames: usize) -> Result<Vec<Isometry3<f64>>, ScanError> {
    let poses = read_poses(path)?;
    if poses.len() != frames {
        return Err(ScanError::PoseCount { path: path.to_path_buf(), expected: frames, found: poses.len() });
    }
    poses
        .into_iter()
        .enumerate()
        .map(|(frame, p)| p.ok_or(ScanError::MissingPose { path: path.to_path_buf(), frame }))
        .collect()
}

pub fn write_poses(path: &Path, poses: &[Option<Isometry3<f64>>]) -> Result<(), ScanError> {
    write_poses_in(path, poses, None)
}

/// The unit stated in a poses file (`"unit"`), if any.
pub fn read_poses_unit(path: &Path) -> Result<Option<LengthUnit>, ScanError> {
    let text = std::fs::read_to_string(path).map_err(ScanError::io(path))?;
    let file: PosesFile = serde_json::from_str(&text)
        .map_err(|e| ScanError::InvalidPoses { path: path.to_path_buf(), reason: e.to_string() })?;
    Ok(file.unit)
}

/// Writes poses stating their translations' `unit` (a result: metres, or arbitrary without a known size).
pub fn write_poses_in(
    path: &Path,
    poses: &[Option<Isometry3<f64>>],
    unit: Option<LengthUnit>,
) -> Result<(), ScanError> {
    let file = PosesFile { object_to_camera: poses.iter().map(|p| p.as_ref().map(isometry_to_rows)).collect(), unit };
    let text = serde_json::to_string_pretty(&file)
        .map_err(|e| ScanError::InvalidPoses { path: path.to_path_buf(), reason: e.to_string() })?;
    std::fs::write(path, text).map_err(ScanError::io(path))
}
