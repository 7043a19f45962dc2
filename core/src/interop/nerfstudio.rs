//! nerfstudio / instant-ngp `transforms.json`: camera-to-world matrices in OpenGL axes (x right, y up,
//! z backwards), one shared pinhole (+ OpenCV distortion), per-frame `file_path` and `mask_path`.
//!
//! fmov's "world" is the object frame, so the static camera of a hand-held scan becomes a camera
//! circling the object, which is what radiance-field and splatting tools expect.

use super::images::{copy_frames_and_masks, import_frames};
use super::{InteropError, io_error};
use crate::camera::{Camera, Distortion, Intrinsics};
use crate::geometry::isometry_from_matrix;
use crate::mesh::LengthUnit;
use crate::scan::{Scan, ScanWriter};
use nalgebra::{Isometry3, Matrix4};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// OpenCV camera axes (x right, y down, z forward) -> OpenGL's (x right, y up, z backwards).
fn cv_to_gl() -> Matrix4<f64> {
    Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0))
}

/// The nerfstudio `transform_matrix` of an fmov pose (object -> OpenCV camera).
pub fn transform_matrix(object_to_camera: &Isometry3<f64>) -> Matrix4<f64> {
    object_to_camera.inverse().to_homogeneous() * cv_to_gl()
}

/// The fmov pose (object -> OpenCV camera) of a nerfstudio camera-to-world matrix.
pub fn object_to_camera(transform: &Matrix4<f64>) -> Result<Isometry3<f64>, crate::geometry::RigidError> {
    Ok(isometry_from_matrix(&(transform * cv_to_gl()))?.inverse())
}

/// Writes `dir/transforms.json` with the frames and masks copied to `dir/images/` and `dir/masks/`.
/// Frames without a pose are left out. Returns the number of frames written.
pub fn write_transforms(
    scan: &Scan,
    poses: &[Option<Isometry3<f64>>],
    unit: LengthUnit,
    dir: &Path,
) -> Result<usize, InteropError> {
    let copied = copy_frames_and_masks(scan, poses, dir)?;
    let k = scan.camera.intrinsics;
    let d = scan.camera.distortion;
    let frames: Vec<Value> = copied
        .iter()
        .map(|c| {
            let m = transform_matrix(&c.pose);
            let rows: Vec<Vec<f64>> = (0..4).map(|i| (0..4).map(|j| m[(i, j)]).collect()).collect();
            let mut frame = json!({ "file_path": c.image, "transform_matrix": rows, "fmov_frame": c.frame });
            if let Some(mask) = &c.mask {
                frame["mask_path"] = json!(mask);
            }
            frame
        })
        .collect();
    let transforms = json!({
        "camera_model": "OPENCV",
        // nerfstudio and instant-ngp cast rays through pixel centres at +0.5, OpenCV (fmov) at 0.
        "fl_x": k.fx, "fl_y": k.fy, "cx": k.cx + 0.5, "cy": k.cy + 0.5,
        "w": k.width, "h": k.height,
        "k1": d.k1, "k2": d.k2, "k3": d.k3, "p1": d.p1, "p2": d.p2,
        // instant-ngp reads the field of view rather than the focal length.
        "camera_angle_x": 2.0 * (f64::from(k.width) / (2.0 * k.fx)).atan(),
        "camera_angle_y": 2.0 * (f64::from(k.height) / (2.0 * k.fy)).atan(),
        "unit": unit.as_str(),
        "frames": frames,
    });
    let path = dir.join("transforms.json");
    let text = serde_json::to_string_pretty(&transforms)
        .map_err(|e| InteropError::Parse { path: path.clone(), reason: e.to_string() })?;
    std::fs::write(&path, text).map_err(io_error(&path))?;
    Ok(copied.len())
}

/// What an import brought in.
#[derive(Debug, Clone, Default)]
pub struct ImportSummary {
    pub frames: usize,
    pub masks: usize,
    pub poses: bool,
    /// Things the user should know (an uncalibrated camera, an arbitrary pose unit, ...).
    pub warnings: Vec<String>,
}

/// Makes a scan folder at `out` from a `transforms.json` dataset: frames (in the file's order), masks
/// where frames have a `mask_path`, and the poses as `gt/poses.json`.
pub fn import_transforms(path: &Path, out: &Path, overwrite: bool) -> Result<ImportSummary, InteropError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    let parse = |reason: String| InteropError::Parse { path: path.to_path_buf(), reason };
    let root: Value = serde_json::from_str(&text).map_err(|e| parse(format!("not JSON: {e}")))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let frames = root.get("frames").and_then(Value::as_array).ok_or_else(|| parse("no \"frames\" array".into()))?;
    if frames.is_empty() {
        return Err(parse("\"frames\" is empty".into()));
    }
    let model = root.get("camera_model").and_then(Value::as_str).unwrap_or("OPENCV");
    if !matches!(model, "OPENCV" | "PINHOLE") {
        return Err(InteropError::UnknownCameraModel {
            path: path.to_path_buf(),
            model: model.to_string(),
            supported: "OPENCV, PINHOLE",
        });
    }

    let mut images = Vec::with_capacity(frames.len());
    let mut masks = Vec::with_capacity(frames.len());
    let mut poses = Vec::with_capacity(frames.len());
    for (i, frame) in frames.iter().enumerate() {
        let name = frame
            .get("file_path")
            .and_then(Value::as_str)
            .ok_or_else(|| parse(format!("frame {i} has no \"file_path\"")))?;
        images.push(resolve_image(path, base, name)?);
        masks.push(frame.get("mask_path").and_then(Value::as_str).map(|m| resolve_image(path, base, m)).transpose()?);
        let rows = frame
            .get("transform_matrix")
            .and_then(|m| serde_json::from_value::<[[f64; 4]; 4]>(m.clone()).ok())
            .ok_or_else(|| parse(format!("frame {i}: \"transform_matrix\" is not a 4 x 4 array of numbers")))?;
        let pose = object_to_camera(&Matrix4::from_fn(|r, c| rows[r][c]))
            .map_err(|e| parse(format!("frame {i}: transform_matrix {e}")))?;
        poses.push(pose);
        for key in ["fl_x", "fl_y", "cx", "cy"] {
            if let (Some(a), Some(b)) = (frame.get(key), root.get(key))
                && a != b
            {
                return Err(parse(format!("frame {i} has its own {key}; fmov scans share one camera")));
            }
        }
    }

    // The image size: w/h when given, else the first image's.
    let first = image::image_dimensions(&images[0])
        .map_err(|e| InteropError::Parse { path: images[0].clone(), reason: e.to_string() })?;
    let number =
        |key: &str| root.get(key).and_then(Value::as_f64).or_else(|| frames[0].get(key).and_then(Value::as_f64));
    let width = number("w").map_or(first.0, |w| w as u32);
    let height = number("h").map_or(first.1, |h| h as u32);
    let fx = number("fl_x")
        .or_else(|| number("camera_angle_x").map(|a| 0.5 * f64::from(width) / (0.5 * a).tan()))
        .ok_or_else(|| parse("no focal length (\"fl_x\" or \"camera_angle_x\")".into()))?;
    let fy = number("fl_y")
        .or_else(|| number("camera_angle_y").map(|a| 0.5 * f64::from(height) / (0.5 * a).tan()))
        .unwrap_or(fx);
    let intrinsics = Intrinsics {
        width,
        height,
        fx,
        fy,
        cx: number("cx").unwrap_or(f64::from(width) / 2.0) - 0.5,
        cy: number("cy").unwrap_or(f64::from(height) / 2.0) - 0.5,
    };
    let distortion = Distortion {
        k1: number("k1").unwrap_or(0.0),
        k2: number("k2").unwrap_or(0.0),
        k3: number("k3").unwrap_or(0.0),
        p1: number("p1").unwrap_or(0.0),
        p2: number("p2").unwrap_or(0.0),
    };
    let mut summary = ImportSummary { poses: true, ..ImportSummary::default() };
    if root.get("unit").and_then(Value::as_str) == Some("arbitrary") {
        summary.warnings.push(format!(
            "{}: the poses have an arbitrary unit; gt/poses.json holds them as they are (not metres)",
            path.display()
        ));
    }
    let writer = ScanWriter::create(out, &Camera { intrinsics, distortion }, overwrite)?;
    (summary.frames, summary.masks) = import_frames(&writer, &images, &masks)?;
    writer.write_gt_poses(&poses)?;
    Ok(summary)
}

/// `name` relative to the dataset folder; instant-ngp's Blender sets may leave the extension out.
fn resolve_image(json: &Path, base: &Path, name: &str) -> Result<PathBuf, InteropError> {
    let candidate = base.join(name);
    if candidate.is_file() {
        return Ok(candidate);
    }
    for ext in ["png", "jpg", "jpeg"] {
        let with_ext = base.join(format!("{name}.{ext}"));
        if with_ext.is_file() {
            return Ok(with_ext);
        }
    }
    Err(InteropError::MissingImage { path: json.to_path_buf(), image: candidate, name: name.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

    #[test]
    fn transform_matrix_is_camera_to_world_in_opengl_axes() {
        let pose = Isometry3::from_parts(
            Translation3::new(0.05, -0.02, 0.4),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3),
        );
        let m = transform_matrix(&pose);
        // The camera centre in the object (world) frame is the matrix's translation.
        let centre = pose.inverse().transform_point(&Point3::origin());
        assert!((m.fixed_view::<3, 1>(0, 3) - centre.coords).norm() < 1e-12);
        // OpenGL cameras look down -z: the object (in front of the OpenCV camera) is along -z_gl.
        let to_object = -centre.coords.normalize();
        let forward = -m.fixed_view::<3, 1>(0, 2).into_owned();
        assert!(forward.dot(&to_object) > 0.9);
        let back = object_to_camera(&m).expect("rigid");
        assert!((back.to_homogeneous() - pose.to_homogeneous()).norm() < 1e-12);
    }
}
