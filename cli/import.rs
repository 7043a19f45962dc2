//! `fmov import SOURCE --out SCAN`: a scan folder from a transforms.json dataset, a COLMAP text model,
//! an image folder or a video file.

use anyhow::{Result, bail};
use fmov_core::interop::images::{CameraSource, FrameSelection};
use fmov_core::interop::{SourceKind, detect_source, import_source};
use fmov_core::scan::read_camera;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Kind {
    /// Decide from SOURCE: a .json file or a folder with transforms.json, a folder with cameras.txt
    /// (or sparse/0/), a video file, else an image folder.
    Auto,
    Nerfstudio,
    Colmap,
    Images,
    Video,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// transforms.json (or its folder), a COLMAP model folder, an image folder or a video file.
    source: PathBuf,
    /// The scan folder to create.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    format: Kind,
    /// COLMAP: the folder of the images the model names (default: the dataset's images/).
    #[arg(long)]
    images: Option<PathBuf>,
    /// Image folder / video: the horizontal field of view in degrees, when the images carry no EXIF
    /// focal length (the camera is then uncalibrated, and the scan says so).
    #[arg(long)]
    fov: Option<f64>,
    /// Image folder / video: a known camera.json (e.g. from a calibration or another scan).
    #[arg(long)]
    camera: Option<PathBuf>,
    /// Image folder / video: keep every N-th frame.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Image folder / video: keep at most this many frames.
    #[arg(long)]
    max_frames: Option<usize>,
    /// Replace a scan already in --out.
    #[arg(long)]
    force: bool,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if !args.source.exists() {
        bail!("{}: no such file or folder", args.source.display());
    }
    let kind = match args.format {
        Kind::Auto => detect_source(&args.source),
        Kind::Nerfstudio => SourceKind::Nerfstudio,
        Kind::Colmap => SourceKind::Colmap,
        Kind::Images => SourceKind::Images,
        Kind::Video => SourceKind::Video,
    };
    let source = CameraSource { camera: args.camera.as_deref().map(read_camera).transpose()?, fov_deg: args.fov };
    let selection = FrameSelection { every: args.every.max(1), max_frames: args.max_frames };
    let summary = import_source(&args.source, kind, &args.out, args.images.as_deref(), &source, selection, args.force)?;
    for w in &summary.warnings {
        eprintln!("warning: {w}");
    }
    outln!(
        "imported {} ({kind:?}) into {}: {} frames, {} masks{}",
        args.source.display(),
        args.out.display(),
        summary.frames,
        summary.masks,
        if summary.poses { ", poses in gt/poses.json" } else { "" }
    );
    if summary.masks == 0 {
        outln!("next: fmov masks {} --frame 0 --click X,Y", args.out.display());
    }
    Ok(ExitCode::SUCCESS)
}
