//! What can be wrong with a scan folder. Every variant names the file it is about.

use crate::geometry::RigidError;
use crate::mesh::MeshError;
use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ScanError {
    #[error("{}: not a folder (a scan is a folder with camera.json and frames/)", path.display())]
    NotAFolder { path: PathBuf },
    #[error("{}: missing; a scan needs its intrinsics there, e.g. {{\"width\": 640, \"height\": 480, \"fx\": 614.0, \"fy\": 614.0, \"cx\": 319.5, \"cy\": 239.5}}", path.display())]
    MissingCamera { path: PathBuf },
    #[error("{}: invalid camera: {reason}", path.display())]
    InvalidCamera { path: PathBuf, reason: String },
    #[error("{}: missing; put the video's frames there as 000000.png, 000001.png, ...", path.display())]
    MissingFrames { path: PathBuf },
    #[error("{}: holds no .png or .jpg frames", path.display())]
    NoFrames { path: PathBuf },
    #[error("{}: cannot read the image ({reason}); the file is corrupt or truncated, re-export it", path.display())]
    UnreadableImage { path: PathBuf, reason: String },
    #[error("{}: image is {found_w} x {found_h} px, but camera.json says {expected_w} x {expected_h}; all frames and masks must have the camera's size", path.display())]
    WrongSize { path: PathBuf, expected_w: u32, expected_h: u32, found_w: u32, found_h: u32 },
    #[error("{}: mask without a frame (no frames/{stem}.png or .jpg); rename or remove it", path.display())]
    MaskWithoutFrame { path: PathBuf, stem: String },
    #[error("{}: masks must be .png (a lossy format blurs the object boundary)", path.display())]
    MaskNotPng { path: PathBuf },
    #[error("{}: mask must be 8-bit greyscale, found {found}; convert it (e.g. `convert in.png -colorspace Gray -depth 8 out.png`)", path.display())]
    MaskNotGrey { path: PathBuf, found: String },
    #[error("{}: two frames share the stem `{stem}` (e.g. .png and .jpg); keep one", path.display())]
    DuplicateStem { path: PathBuf, stem: String },
    #[error("{}: cannot parse poses: {reason}", path.display())]
    InvalidPoses { path: PathBuf, reason: String },
    #[error("{}: {found} poses for {expected} frames; there must be one per frame, in frame order", path.display())]
    PoseCount { path: PathBuf, expected: usize, found: usize },
    #[error("{}: pose of frame {frame} is missing (null); ground truth needs every frame", path.display())]
    MissingPose { path: PathBuf, frame: usize },
    #[error("{}: pose of frame {frame} is not a rigid motion: {source}", path.display())]
    NonRigidPose { path: PathBuf, frame: usize, source: RigidError },
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

impl ScanError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }
}
