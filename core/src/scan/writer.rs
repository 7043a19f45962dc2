//! Writes a scan folder frame by frame (synthetic scans, imports, capture).

use super::{ScanError, write_camera, write_poses};
use crate::camera::Camera;
use crate::mesh::TriMesh;
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};

#[derive(Debug)]
pub struct ScanWriter {
    root: PathBuf,
}

impl ScanWriter {
    /// Creates `root` with `frames/` and writes `camera.json`. Refuses a folder that already holds a scan
    /// unless `overwrite`, so that nobody's scan is replaced by accident.
    pub fn create(root: &Path, camera: &Camera, overwrite: bool) -> Result<Self, ScanError> {
        let camera_path = root.join("camera.json");
        if camera_path.exists() && !overwrite {
            return Err(ScanError::Io {
                path: root.to_path_buf(),
                source: std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "already holds a scan; choose another folder or allow overwriting",
                ),
            });
        }
        for sub in ["frames", "masks", "gt"] {
            let dir = root.join(sub);
            if overwrite && dir.is_dir() {
                std::fs::remove_dir_all(&dir).map_err(ScanError::io(&dir))?;
            }
        }
        std::fs::create_dir_all(root.join("frames")).map_err(ScanError::io(root))?;
        write_camera(&camera_path, camera)?;
        Ok(Self { root: root.to_path_buf() })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn frame_path(&self, index: usize) -> PathBuf {
        self.root.join("frames").join(format!("{index:06}.png"))
    }

    pub fn mask_path(&self, index: usize) -> PathBuf {
        self.root.join("masks").join(format!("{index:06}.png"))
    }

    pub fn write_frame(&self, index: usize, image: &image::RgbImage) -> Result<(), ScanError> {
        save_png(&self.frame_path(index), image)
    }

    /// Writes frame `index` as `NNNNNN.jpg` (quality clamped to 1-100).
    pub fn write_frame_jpeg(&self, index: usize, image: &image::RgbImage, quality: u8) -> Result<(), ScanError> {
        let path = self.root.join("frames").join(format!("{index:06}.jpg"));
        let file = std::fs::File::create(&path).map_err(ScanError::io(&path))?;
        let mut encoder =
            image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(file), quality.clamp(1, 100));
        encoder
            .encode_image(image)
            .map_err(|e| ScanError::Io { path: path.clone(), source: std::io::Error::other(e.to_string()) })
    }

    pub fn write_mask(&self, index: usize, mask: &image::GrayImage) -> Result<(), ScanError> {
        let dir = self.root.join("masks");
        std::fs::create_dir_all(&dir).map_err(ScanError::io(&dir))?;
        save_png(&self.mask_path(index), mask)
    }

    /// Writes `gt/poses.json` alone (imports: poses from another tool, no mesh).
    pub fn write_gt_poses(&self, poses: &[Isometry3<f64>]) -> Result<(), ScanError> {
        let dir = self.root.join("gt");
        std::fs::create_dir_all(&dir).map_err(ScanError::io(&dir))?;
        let poses: Vec<_> = poses.iter().copied().map(Some).collect();
        write_poses(&dir.join("poses.json"), &poses)
    }

    pub fn write_gt(&self, poses: &[Isometry3<f64>], mesh: &TriMesh) -> Result<(), ScanError> {
        let dir = self.root.join("gt");
        std::fs::create_dir_all(&dir).map_err(ScanError::io(&dir))?;
        let poses: Vec<_> = poses.iter().copied().map(Some).collect();
        write_poses(&dir.join("poses.json"), &poses)?;
        mesh.geometry().save(&dir.join("mesh.ply"))?;
        Ok(())
    }
}

fn save_png<P, C>(path: &Path, image: &image::ImageBuffer<P, C>) -> Result<(), ScanError>
where
    P: image::Pixel + image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    image
        .save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| ScanError::Io { path: path.to_path_buf(), source: std::io::Error::other(e.to_string()) })
}
