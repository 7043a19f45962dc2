//! Interoperability: poses and points out in other tools' formats (nerfstudio / instant-ngp
//! `transforms.json`, COLMAP text models), and scan folders in from them, from image folders and
//! from videos.

pub mod colmap;
pub mod images;
pub mod nerfstudio;
pub mod video;

use crate::scan::ScanError;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum InteropError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {reason}", path.display())]
    Parse { path: PathBuf, reason: String },
    #[error("{}: camera model {model} is not supported; use one of {supported} (undistort the images to PINHOLE with COLMAP's image_undistorter otherwise)", path.display())]
    UnknownCameraModel { path: PathBuf, model: String, supported: &'static str },
    #[error("{}: missing image {} (referenced as {name:?}); check the images folder (--images)", path.display(), image.display())]
    MissingImage { path: PathBuf, image: PathBuf, name: String },
    #[error("{}: holds no images (.png, .jpg)", path.display())]
    NoImages { path: PathBuf },
    #[error("{}: no focal length in its EXIF data; pass --fov DEGREES (the horizontal field of view) or --camera camera.json", path.display())]
    NoFocalLength { path: PathBuf },
    #[error("{}: is {found_w} x {found_h}, but the first image is {expected_w} x {expected_h}; all frames must have one size", path.display())]
    WrongSize { path: PathBuf, expected_w: u32, expected_h: u32, found_w: u32, found_h: u32 },
    #[error(
        "the `ffmpeg` program is not installed (or not on PATH): install the Debian package `ffmpeg` (apt-get install ffmpeg), or extract the frames yourself and import the image folder"
    )]
    FfmpegMissing,
    #[error("{}: ffmpeg cannot read this video: {reason}", path.display())]
    Ffmpeg { path: PathBuf, reason: String },
    #[error(transparent)]
    Scan(#[from] ScanError),
}

pub(crate) fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> InteropError + '_ {
    move |source| InteropError::Io { path: path.to_path_buf(), source }
}

/// Copies `from` to `to` (a hard link where the file system allows it, so big scans cost no space).
pub(crate) fn link_or_copy(from: &Path, to: &Path) -> Result<(), InteropError> {
    if to.exists() {
        std::fs::remove_file(to).map_err(io_error(to))?;
    }
    if std::fs::hard_link(from, to).is_ok() {
        return Ok(());
    }
    std::fs::copy(from, to).map(|_| ()).map_err(io_error(to))
}
