//! `camera.json`: intrinsics and optional OpenCV distortion.

use super::ScanError;
use crate::camera::{Camera, Distortion, Intrinsics};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Serialize, Deserialize)]
struct CameraFile {
    #[serde(flatten)]
    intrinsics: Intrinsics,
    #[serde(flatten)]
    distortion: Distortion,
}

pub fn read_camera(path: &Path) -> Result<Camera, ScanError> {
    if !path.is_file() {
        return Err(ScanError::MissingCamera { path: path.to_path_buf() });
    }
    let text = std::fs::read_to_string(path).map_err(ScanError::io(path))?;
    let invalid = |reason: String| ScanError::InvalidCamera { path: path.to_path_buf(), reason };
    let file: CameraFile = serde_json::from_str(&text).map_err(|e| invalid(e.to_string()))?;
    let k = file.intrinsics;
    if k.width == 0 || k.height == 0 {
        return Err(invalid(format!("image size {} x {} must be positive", k.width, k.height)));
    }
    for (name, v) in [("fx", k.fx), ("fy", k.fy)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(format!("{name} = {v} must be a positive number of pixels")));
        }
    }
    for (name, v) in [("cx", k.cx), ("cy", k.cy)] {
        if !v.is_finite() {
            return Err(invalid(format!("{name} = {v} must be finite")));
        }
    }
    let d = file.distortion;
    if ![d.k1, d.k2, d.p1, d.p2, d.k3].iter().all(|v| v.is_finite()) {
        return Err(invalid("distortion coefficients must be finite".into()));
    }
    Ok(Camera { intrinsics: k, distortion: d })
}

pub fn write_camera(path: &Path, camera: &Camera) -> Result<(), ScanError> {
    let mut value = serde_json::to_value(camera.intrinsics)
        .map_err(|e| ScanError::InvalidCamera { path: path.to_path_buf(), reason: e.to_string() })?;
    if !camera.distortion.is_none()
        && let (Some(obj), Ok(serde_json::Value::Object(d))) =
            (value.as_object_mut(), serde_json::to_value(camera.distortion))
    {
        obj.extend(d);
    }
    let text = serde_json::to_string_pretty(&value)
        .map_err(|e| ScanError::InvalidCamera { path: path.to_path_buf(), reason: e.to_string() })?;
    std::fs::write(path, text).map_err(ScanError::io(path))
}
