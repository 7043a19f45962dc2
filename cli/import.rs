//! `fmov import SOURCE --out SCAN`: a scan folder from a transforms.json dataset, a COLMAP text model,
//! an image folder or a video file.

use anyhow::{Result, bail};
use fmov_core::interop::colmap::import_colmap;
use fmov_core::interop::images::{CameraSource, FrameSelection, import_image_folder};
use fmov_core::interop::nerfstudio::import_transforms;
use fmov_core::interop::video::import_video;
use fmov_core::scan::read_camera;
use std::path::{Path, PathBuf};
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

const VIDEO_EXTENSIONS: [&str; 9] = ["mp4", "mov", "mkv", "avi", "webm", "m4v", "mpg", "mpeg", "wmv"];

fn detect(source: &Path) -> Kind {
    let ext = source.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if source.is_file() {
        return match ext.as_deref() {
            Some("json") => Kind::Nerfstudio,
            _ => Kind::Video,
        };
    }
    if source.join("transforms.json").is_file() {
        Kind::Nerfstudio
    } else if ["cameras.txt", "sparse/0/cameras.txt", "sparse/cameras.txt", "cameras.bin", "sparse/0/cameras.bin"]
        .iter()
        .any(|f| source.join(f).is_file())
    {
        Kind::Colmap
    } else if ext.as_deref().is_some_and(|e| VIDEO_EXTENSIONS.contains(&e)) {
        Kind::Video // a missing video file: let the video import name it
    } else {
        Kind::Images
    }
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if !args.source.exists() {
        bail!("{}: no such file or folder", args.source.display());
    }
    let kind = if args.format == Kind::Auto { detect(&args.source) } else { args.format };
    let source = CameraSource { camera: args.camera.as_deref().map(read_camera).transpose()?, fov_deg: args.fov };
    let selection = FrameSelection { every: args.every.max(1), max_frames: args.max_frames };
    let summary = match kind {
        Kind::Nerfstudio => {
            let json = if args.source.is_dir() { args.source.join("transforms.json") } else { args.source.clone() };
            import_transforms(&json, &args.out, args.force)?
        }
        Kind::Colmap => import_colmap(&args.source, args.images.as_deref(), &args.out, args.force)?,
        Kind::Images => import_image_folder(&args.source, &args.out, &source, selection, args.force)?,
        Kind::Video => import_video(&args.source, &args.out, &source, selection, args.force)?,
        Kind::Auto => unreachable!("resolved above"),
    };
    for w in &summary.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "imported {} ({kind:?}) into {}: {} frames, {} masks{}",
        args.source.display(),
        args.out.display(),
        summary.frames,
        summary.masks,
        if summary.poses { ", poses in gt/poses.json" } else { "" }
    );
    if summary.masks == 0 {
        println!("next: fmov masks {} --frame 0 --click X,Y", args.out.display());
    }
    Ok(ExitCode::SUCCESS)
}
