//! COLMAP text models (`cameras.txt`, `images.txt`, `points3D.txt`), in the standard dataset layout
//! `DIR/images/` + `DIR/sparse/0/`, which COLMAP, pycolmap, gsplat and nerfstudio's loaders read.
//!
//! COLMAP's world is fmov's object frame and its image poses are world -> OpenCV camera, so fmov's
//! object-to-camera poses go in unchanged. The points are mesh vertices with their colours, each with
//! the track of the frames that see it (in front, inside the mask, not hidden by the mesh).

use super::images::{copy_frames_and_masks, import_frames};
use super::nerfstudio::ImportSummary;
use super::{InteropError, io_error};
use crate::camera::{Camera, Distortion, Intrinsics};
use crate::mesh::{LengthUnit, TriMesh};
use crate::scan::{Scan, ScanWriter};
use crate::synth::raster::{rasterise, unoccluded};
use nalgebra::{Isometry3, Point2, Quaternion, Translation3, UnitQuaternion};
use std::fmt::Write as _;
use std::path::Path;

/// At most this many mesh vertices become COLMAP points.
const MAX_POINTS: usize = 20_000;

/// What an export wrote.
#[derive(Debug, Clone, Copy)]
pub struct ColmapSummary {
    pub images: usize,
    pub points: usize,
    pub observations: usize,
}

/// Writes the model of `scan` with `poses` (frames without one are left out) and points from `mesh`
/// (object frame, same units as the poses) to `dir/sparse/0/`, the frames to `dir/images/`.
pub fn write_colmap(
    scan: &Scan,
    poses: &[Option<Isometry3<f64>>],
    mesh: &TriMesh,
    unit: LengthUnit,
    dir: &Path,
) -> Result<ColmapSummary, InteropError> {
    let copied = copy_frames_and_masks(scan, poses, dir)?;
    let model = dir.join("sparse").join("0");
    std::fs::create_dir_all(&model).map_err(io_error(&model))?;
    let camera = &scan.camera;
    let k = camera.intrinsics;
    let d = camera.distortion;
    let header = format!("# written by fmov; unit: {}\n", unit.as_str());

    let mut cameras = header.clone() + "# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n";
    // COLMAP puts the centre of the top-left pixel at (0.5, 0.5), OpenCV (and fmov) at (0, 0).
    let (cx, cy) = (k.cx + 0.5, k.cy + 0.5);
    if d.is_none() {
        let _ = writeln!(cameras, "1 PINHOLE {} {} {} {} {cx} {cy}", k.width, k.height, k.fx, k.fy);
    } else if d.k3 == 0.0 {
        let _ = writeln!(
            cameras,
            "1 OPENCV {} {} {} {} {cx} {cy} {} {} {} {}",
            k.width, k.height, k.fx, k.fy, d.k1, d.k2, d.p1, d.p2
        );
    } else {
        let _ = writeln!(
            cameras,
            "1 FULL_OPENCV {} {} {} {} {cx} {cy} {} {} {} {} {} 0 0 0",
            k.width, k.height, k.fx, k.fy, d.k1, d.k2, d.p1, d.p2, d.k3
        );
    }

    // Points: an even subset of the vertices; tracks from a z-buffer and the mask of every frame.
    let colors = mesh.colors.clone().unwrap_or_else(|| vec![[180, 180, 180]; mesh.positions.len()]);
    let stride = mesh.positions.len().div_ceil(MAX_POINTS).max(1);
    let candidates: Vec<usize> = (0..mesh.positions.len()).step_by(stride).collect();
    let mut tracks: Vec<Vec<(usize, usize)>> = vec![Vec::new(); candidates.len()];
    let mut points2d: Vec<Vec<(Point2<f64>, usize)>> = vec![Vec::new(); copied.len()];
    for (image, c) in copied.iter().enumerate() {
        let depth = rasterise(mesh, &c.pose, &k);
        let mask = scan.load_mask(c.frame)?;
        for (p, &v) in candidates.iter().enumerate() {
            let x = c.pose.transform_point(&mesh.positions[v]);
            let Some(pixel) = camera.project(&x) else { continue };
            if !camera.contains(pixel) {
                continue;
            }
            let (px, py) = (pixel.x.round() as u32, pixel.y.round() as u32);
            if mask.as_ref().is_some_and(|m| m.get_pixel(px.min(k.width - 1), py.min(k.height - 1)).0[0] <= 127) {
                continue;
            }
            if !unoccluded(&depth.depth, &k, &x, 0.01) {
                continue; // hidden behind another part of the mesh
            }
            tracks[p].push((image + 1, points2d[image].len()));
            points2d[image].push((pixel, p + 1));
        }
    }
    // Points no frame sees are dropped (COLMAP models keep only triangulated, observed points); ids
    // are renumbered so they stay contiguous.
    let mut new_id = vec![0usize; candidates.len()];
    let mut points = header.clone() + "# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n";
    let mut kept = 0;
    for (p, track) in tracks.iter().enumerate() {
        if track.is_empty() {
            continue;
        }
        kept += 1;
        new_id[p] = kept;
        let (x, c) = (mesh.positions[candidates[p]], colors[candidates[p]]);
        let _ = write!(points, "{kept} {} {} {} {} {} {} 0", x.x, x.y, x.z, c[0], c[1], c[2]);
        for (image, index) in track {
            let _ = write!(points, " {image} {index}");
        }
        points.push('\n');
    }

    let mut images =
        header + "# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n# POINTS2D[] as (X, Y, POINT3D_ID)\n";
    let mut observations = 0;
    for (image, c) in copied.iter().enumerate() {
        let q = c.pose.rotation.quaternion();
        let t = c.pose.translation.vector;
        let name = c.image.trim_start_matches("images/");
        let _ = writeln!(images, "{} {} {} {} {} {} {} {} 1 {name}", image + 1, q.w, q.i, q.j, q.k, t.x, t.y, t.z);
        let line: Vec<String> =
            points2d[image].iter().map(|(px, p)| format!("{} {} {}", px.x + 0.5, px.y + 0.5, new_id[p - 1])).collect();
        observations += line.len();
        images.push_str(&line.join(" "));
        images.push('\n');
    }
    for (name, text) in [("cameras.txt", cameras), ("images.txt", images), ("points3D.txt", points)] {
        let path = model.join(name);
        std::fs::write(&path, text).map_err(io_error(&path))?;
    }
    Ok(ColmapSummary { images: copied.len(), points: kept, observations })
}

const SUPPORTED: &str = "SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV";

/// Makes a scan at `out` from a COLMAP text model (a folder holding `cameras.txt` and `images.txt`,
/// or a dataset folder holding `sparse/0/`) and its images (`images`, default: the dataset's
/// `images/`). Frames are ordered by image name; the poses go to `gt/poses.json`.
pub fn import_colmap(
    model: &Path,
    images: Option<&Path>,
    out: &Path,
    overwrite: bool,
) -> Result<ImportSummary, InteropError> {
    let model_dir = [model.to_path_buf(), model.join("sparse/0"), model.join("sparse")]
        .into_iter()
        .find(|d| d.join("cameras.txt").is_file())
        .ok_or_else(|| {
            let binary = [model.to_path_buf(), model.join("sparse/0")].iter().any(|d| d.join("cameras.bin").is_file());
            InteropError::Parse {
                path: model.to_path_buf(),
                reason: if binary {
                    "holds a binary COLMAP model; convert it with `colmap model_converter --input_path DIR --output_path DIR --output_type TXT`".into()
                } else {
                    "no cameras.txt here or in sparse/0/; point to a COLMAP text model".into()
                },
            }
        })?;
    let cameras_path = model_dir.join("cameras.txt");
    let images_path = model_dir.join("images.txt");
    let cameras = parse_cameras(&cameras_path)?;
    let mut entries = parse_images(&images_path)?;
    if entries.is_empty() {
        return Err(InteropError::Parse { path: images_path, reason: "lists no images".into() });
    }
    entries.sort_by(|a, b| a.name.cmp(&b.name));
    let camera_id = entries[0].camera;
    if let Some(other) = entries.iter().find(|e| e.camera != camera_id) {
        return Err(InteropError::Parse {
            path: images_path.clone(),
            reason: format!(
                "images use several cameras ({camera_id} and {}); fmov scans have one camera (undistort to one with COLMAP first)",
                other.camera
            ),
        });
    }
    let camera =
        cameras.iter().find(|(id, _)| *id == camera_id).map(|(_, c)| *c).ok_or_else(|| InteropError::Parse {
            path: cameras_path.clone(),
            reason: format!("no camera {camera_id} (used by images.txt)"),
        })?;
    let images_dir = match images {
        Some(dir) => dir.to_path_buf(),
        None => {
            // Dataset layout: DIR/images next to DIR/sparse/0.
            let mut dir = model_dir.clone();
            while dir.file_name().is_some_and(|n| n == "0" || n == "sparse") {
                dir.pop();
            }
            dir.join("images")
        }
    };
    let mut paths = Vec::with_capacity(entries.len());
    for e in &entries {
        let image = images_dir.join(&e.name);
        if !image.is_file() {
            return Err(InteropError::MissingImage { path: images_path.clone(), image, name: e.name.clone() });
        }
        paths.push(image);
    }
    // Masks beside the images (as `fmov export` writes them): DATASET/masks/STEM.png.
    let masks_dir = images_dir.parent().map(|p| p.join("masks"));
    let masks: Vec<Option<std::path::PathBuf>> = entries
        .iter()
        .map(|e| {
            let stem = Path::new(&e.name).file_stem()?.to_string_lossy().into_owned();
            masks_dir.as_ref().map(|d| d.join(format!("{stem}.png"))).filter(|m| m.is_file())
        })
        .collect();
    let writer = ScanWriter::create(out, &camera, overwrite)?;
    let (frames, masks) = import_frames(&writer, &paths, &masks)?;
    let poses: Vec<Isometry3<f64>> = entries.iter().map(|e| e.pose).collect();
    writer.write_gt_poses(&poses)?;
    Ok(ImportSummary { frames, masks, poses: true, warnings: Vec::new() })
}

/// Lines that are not comments or blank.
fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().filter(|(_, l)| !l.trim_start().starts_with('#') && !l.trim().is_empty())
}

fn numbers(path: &Path, line: usize, tokens: &[&str]) -> Result<Vec<f64>, InteropError> {
    tokens
        .iter()
        .map(|t| {
            t.parse::<f64>().map_err(|_| InteropError::Parse {
                path: path.to_path_buf(),
                reason: format!("line {}: {t:?} is not a number", line + 1),
            })
        })
        .collect()
}

fn parse_cameras(path: &Path) -> Result<Vec<(u64, Camera)>, InteropError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    let mut cameras = Vec::new();
    for (line, l) in content_lines(&text) {
        let tokens: Vec<&str> = l.split_whitespace().collect();
        let bad = |reason: String| InteropError::Parse {
            path: path.to_path_buf(),
            reason: format!("line {}: {reason}", line + 1),
        };
        if tokens.len() < 5 {
            return Err(bad("expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS...".into()));
        }
        let id: u64 = tokens[0].parse().map_err(|_| bad(format!("{:?} is not a camera id", tokens[0])))?;
        let model = tokens[1];
        let size = numbers(path, line, &tokens[2..4])?;
        let p = numbers(path, line, &tokens[4..])?;
        let (width, height) = (size[0] as u32, size[1] as u32);
        let expected = match model {
            "SIMPLE_PINHOLE" => 3,
            "PINHOLE" | "SIMPLE_RADIAL" => 4,
            "RADIAL" => 5,
            "OPENCV" => 8,
            _ => {
                return Err(InteropError::UnknownCameraModel {
                    path: path.to_path_buf(),
                    model: model.to_string(),
                    supported: SUPPORTED,
                });
            }
        };
        if p.len() != expected {
            return Err(bad(format!("{model} takes {expected} parameters, found {}", p.len())));
        }
        let (fx, fy, cx, cy, distortion) = match model {
            "SIMPLE_PINHOLE" => (p[0], p[0], p[1], p[2], Distortion::default()),
            "PINHOLE" => (p[0], p[1], p[2], p[3], Distortion::default()),
            "SIMPLE_RADIAL" => (p[0], p[0], p[1], p[2], Distortion { k1: p[3], ..Distortion::default() }),
            "RADIAL" => (p[0], p[0], p[1], p[2], Distortion { k1: p[3], k2: p[4], ..Distortion::default() }),
            _ => (p[0], p[1], p[2], p[3], Distortion { k1: p[4], k2: p[5], p1: p[6], p2: p[7], k3: 0.0 }),
        };
        // COLMAP puts pixel centres at +0.5, OpenCV (and fmov) at 0: shift the principal point.
        let intrinsics = Intrinsics { width, height, fx, fy, cx: cx - 0.5, cy: cy - 0.5 };
        cameras.push((id, Camera { intrinsics, distortion }));
    }
    Ok(cameras)
}

#[derive(Debug)]
struct ImageEntry {
    name: String,
    camera: u64,
    pose: Isometry3<f64>,
}

fn parse_images(path: &Path) -> Result<Vec<ImageEntry>, InteropError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    // Each image takes two lines; the second (its 2D points) may be empty, so blank lines count here.
    let lines: Vec<(usize, &str)> =
        text.lines().enumerate().filter(|(_, l)| !l.trim_start().starts_with('#')).collect();
    let mut entries = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let (line, l) = lines[i];
        let tokens: Vec<&str> = l.split_whitespace().collect();
        if tokens.is_empty() {
            i += 1;
            continue;
        }
        if tokens.len() < 10 {
            return Err(InteropError::Parse {
                path: path.to_path_buf(),
                reason: format!("line {}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", line + 1),
            });
        }
        let v = numbers(path, line, &tokens[1..8])?;
        let camera = tokens[8].parse::<u64>().map_err(|_| InteropError::Parse {
            path: path.to_path_buf(),
            reason: format!("line {}: {:?} is not a camera id", line + 1, tokens[8]),
        })?;
        let q = Quaternion::new(v[0], v[1], v[2], v[3]);
        if !(q.norm() > 1e-9 && q.coords.iter().all(|c| c.is_finite())) {
            return Err(InteropError::Parse {
                path: path.to_path_buf(),
                reason: format!("line {}: the rotation quaternion is zero or not finite", line + 1),
            });
        }
        let pose = Isometry3::from_parts(Translation3::new(v[4], v[5], v[6]), UnitQuaternion::from_quaternion(q));
        // NAME may contain spaces: it is the rest of the line.
        let name = tokens[9..].join(" ");
        entries.push(ImageEntry { name, camera, pose });
        i += 2;
    }
    Ok(entries)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_supported_camera_model_parses_and_others_are_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("cameras.txt");
        std::fs::write(
            &path,
            "# comment\n1 SIMPLE_PINHOLE 640 480 500 320.5 240.5\n2 PINHOLE 640 480 500 510 320 240\n3 SIMPLE_RADIAL 640 480 500 320 240 0.1\n4 RADIAL 640 480 500 320 240 0.1 0.01\n5 OPENCV 640 480 500 510 320 240 0.1 0.01 0.001 0.002\n",
        )
        .expect("write");
        let cameras = parse_cameras(&path).expect("parse");
        assert_eq!(cameras.len(), 5);
        let k = cameras[0].1.intrinsics;
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (500.0, 500.0, 320.0, 240.0));
        assert_eq!(cameras[4].1.distortion.p2, 0.002);
        assert_eq!(cameras[3].1.distortion.k2, 0.01);
        std::fs::write(&path, "1 OPENCV_FISHEYE 640 480 500 500 320 240 0 0 0 0\n").expect("write");
        let err = parse_cameras(&path).expect_err("fisheye").to_string();
        assert!(err.contains("OPENCV_FISHEYE") && err.contains("cameras.txt") && err.contains("PINHOLE"), "{err}");
        std::fs::write(&path, "1 PINHOLE 640 480 500 320 240\n").expect("write");
        assert!(parse_cameras(&path).expect_err("3 of 4 params").to_string().contains("4 parameters"));
    }

    #[test]
    fn images_with_empty_point_lines_and_spaces_in_names_parse() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("images.txt");
        std::fs::write(
            &path,
            "# header\n2 1 0 0 0 0.1 0.2 0.3 1 frame 2.png\n\n1 0.7071068 0.7071068 0 0 0 0 1 1 a.png\n10 20 -1 30 40 5\n",
        )
        .expect("write");
        let images = parse_images(&path).expect("parse");
        assert_eq!(images.len(), 2);
        assert_eq!(images[0].name, "frame 2.png");
        assert!((images[0].pose.translation.vector.z - 0.3).abs() < 1e-12);
        assert!((images[1].pose.rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
    }
}
