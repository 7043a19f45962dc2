//! The scan folder (`docs/SCAN_FORMAT.md` in the shared docs; summarised in the README):
//!
//! ```text
//! SCAN/camera.json  frames/NNNNNN.png|jpg  masks/NNNNNN.png (optional)  gt/poses.json, gt/mesh.ply|obj (optional)
//! ```
//!
//! [`Scan::open`] reads the layout and the small files; [`Scan::validate`] additionally decodes every image.

mod camera_file;
mod error;
mod poses;
mod validate;
mod writer;

pub use camera_file::{read_camera, write_camera};
pub use error::ScanError;
pub use poses::{read_complete_poses, read_poses, read_poses_unit, write_poses, write_poses_in};
pub use validate::{FrameReport, ScanReport};
pub use writer::ScanWriter;

use crate::camera::Camera;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One frame of a scan: its image and, when present, its mask.
#[derive(Debug, Clone)]
pub struct FrameEntry {
    /// File stem shared by the frame and its mask, e.g. `000042`.
    pub stem: String,
    pub image: PathBuf,
    pub mask: Option<PathBuf>,
}

/// An opened scan folder.
#[derive(Debug, Clone)]
pub struct Scan {
    pub root: PathBuf,
    pub camera: Camera,
    /// Frames in time order (sorted by file name).
    pub frames: Vec<FrameEntry>,
}

const FRAME_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

impl Scan {
    /// Opens a scan: reads `camera.json`, lists frames and masks, pairs them by stem.
    pub fn open(root: &Path) -> Result<Self, ScanError> {
        if !root.is_dir() {
            return Err(ScanError::NotAFolder { path: root.to_path_buf() });
        }
        let camera = read_camera(&root.join("camera.json"))?;
        let frames_dir = root.join("frames");
        if !frames_dir.is_dir() {
            return Err(ScanError::MissingFrames { path: frames_dir });
        }
        let images = list_by_stem(&frames_dir, &FRAME_EXTENSIONS)?;
        if images.is_empty() {
            return Err(ScanError::NoFrames { path: frames_dir });
        }
        let masks_dir = root.join("masks");
        let mut masks =
            if masks_dir.is_dir() { list_by_stem(&masks_dir, &["png", "jpg", "jpeg"])? } else { BTreeMap::new() };
        for (stem, path) in &masks {
            if !images.contains_key(stem) {
                return Err(ScanError::MaskWithoutFrame { path: path.clone(), stem: stem.clone() });
            }
            if !has_extension(path, &["png"]) {
                return Err(ScanError::MaskNotPng { path: path.clone() });
            }
        }
        let frames = images
            .into_iter()
            .map(|(stem, image)| {
                let mask = masks.remove(&stem);
                FrameEntry { stem, image, mask }
            })
            .collect();
        Ok(Self { root: root.to_path_buf(), camera, frames })
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    pub fn mask_count(&self) -> usize {
        self.frames.iter().filter(|f| f.mask.is_some()).count()
    }

    /// `gt/poses.json`, when the scan has ground-truth poses.
    pub fn gt_poses_path(&self) -> Option<PathBuf> {
        Some(self.root.join("gt/poses.json")).filter(|p| p.is_file())
    }

    /// `gt/mesh.ply` (or `.obj`), when the scan has a ground-truth mesh.
    pub fn gt_mesh_path(&self) -> Option<PathBuf> {
        ["gt/mesh.ply", "gt/mesh.obj"].iter().map(|p| self.root.join(p)).find(|p| p.is_file())
    }

    /// Ground-truth object-to-camera poses, one per frame, checked for count and rigidity.
    pub fn gt_poses(&self) -> Result<Option<Vec<nalgebra::Isometry3<f64>>>, ScanError> {
        self.gt_poses_path().map(|p| read_complete_poses(&p, self.len())).transpose()
    }

    /// Decodes frame `i` as RGB, checking its size against the camera.
    pub fn load_frame(&self, i: usize) -> Result<image::RgbImage, ScanError> {
        let path = &self.frames[i].image;
        let img = decode(path)?;
        self.check_size(path, img.width(), img.height())?;
        Ok(img.to_rgb8())
    }

    /// Decodes the mask of frame `i` (`None` when it has none); 8-bit grey, > 127 = object.
    pub fn load_mask(&self, i: usize) -> Result<Option<image::GrayImage>, ScanError> {
        let Some(path) = &self.frames[i].mask else { return Ok(None) };
        let img = decode(path)?;
        self.check_size(path, img.width(), img.height())?;
        match img {
            image::DynamicImage::ImageLuma8(m) => Ok(Some(m)),
            other => Err(ScanError::MaskNotGrey { path: path.clone(), found: format!("{:?}", other.color()) }),
        }
    }

    fn check_size(&self, path: &Path, w: u32, h: u32) -> Result<(), ScanError> {
        let k = &self.camera.intrinsics;
        if (w, h) != (k.width, k.height) {
            return Err(ScanError::WrongSize {
                path: path.to_path_buf(),
                expected_w: k.width,
                expected_h: k.height,
                found_w: w,
                found_h: h,
            });
        }
        Ok(())
    }
}

fn decode(path: &Path) -> Result<image::DynamicImage, ScanError> {
    let reader = image::ImageReader::open(path).map_err(ScanError::io(path))?;
    let reader = reader.with_guessed_format().map_err(ScanError::io(path))?;
    reader.decode().map_err(|e| ScanError::UnreadableImage { path: path.to_path_buf(), reason: e.to_string() })
}

fn has_extension(path: &Path, extensions: &[&str]) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| extensions.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// Files of a folder with one of `extensions`, keyed (and so sorted) by stem.
fn list_by_stem(dir: &Path, extensions: &[&str]) -> Result<BTreeMap<String, PathBuf>, ScanError> {
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(ScanError::io(dir))? {
        let path = entry.map_err(ScanError::io(dir))?.path();
        if !path.is_file() || !has_extension(&path, extensions) {
            continue;
        }
        let Some(stem) = path.file_stem().and_then(|s| s.to_str()).map(str::to_owned) else { continue };
        if out.insert(stem.clone(), path.clone()).is_some() {
            return Err(ScanError::DuplicateStem { path, stem });
        }
    }
    Ok(out)
}
