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
    #[error("{}: ffmpeg cannot read this video: {reason}; check that the file is a complete video (copy or export it again), or extract its frames with another tool and import the image folder", path.display())]
    Ffmpeg { path: PathBuf, reason: String },
    #[error(transparent)]
    Scan(#[from] ScanError),
}

/// What a source to import is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceKind {
    /// `transforms.json` (the file or its folder).
    Nerfstudio,
    /// A COLMAP text model (its folder, or a dataset folder with `sparse/0/`).
    Colmap,
    Images,
    Video,
}

const VIDEO_EXTENSIONS: [&str; 9] = ["mp4", "mov", "mkv", "avi", "webm", "m4v", "mpg", "mpeg", "wmv"];

/// Decides from the path: a .json file or a folder with transforms.json, a folder with a COLMAP
/// model, a video file (any other file), else an image folder.
pub fn detect_source(source: &Path) -> SourceKind {
    let ext = source.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if source.is_file() {
        return if ext.as_deref() == Some("json") { SourceKind::Nerfstudio } else { SourceKind::Video };
    }
    if source.join("transforms.json").is_file() {
        SourceKind::Nerfstudio
    } else if ["cameras.txt", "sparse/0/cameras.txt", "sparse/cameras.txt", "cameras.bin", "sparse/0/cameras.bin"]
        .iter()
        .any(|f| source.join(f).is_file())
    {
        SourceKind::Colmap
    } else if ext.as_deref().is_some_and(|e| VIDEO_EXTENSIONS.contains(&e)) {
        SourceKind::Video // a video file that is not there: the video import names it
    } else {
        SourceKind::Images
    }
}

/// Imports `source` of `kind` into a new scan folder `out`. `images` is the COLMAP image folder
/// (default: the dataset's `images/`); `camera` and `selection` apply to image folders and videos.
pub fn import_source(
    source: &Path,
    kind: SourceKind,
    out: &Path,
    images: Option<&Path>,
    camera: &images::CameraSource,
    selection: images::FrameSelection,
    overwrite: bool,
) -> Result<nerfstudio::ImportSummary, InteropError> {
    match kind {
        SourceKind::Nerfstudio => {
            let json = if source.is_dir() { source.join("transforms.json") } else { source.to_path_buf() };
            nerfstudio::import_transforms(&json, out, overwrite)
        }
        SourceKind::Colmap => colmap::import_colmap(source, images, out, overwrite),
        SourceKind::Images => images::import_image_folder(source, out, camera, selection, overwrite),
        SourceKind::Video => video::import_video(source, out, camera, selection, overwrite),
    }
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
