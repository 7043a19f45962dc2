//! `fmov synth MESH --out SCAN`

use anyhow::{Context, Result};
use fmov_core::mesh::TriMesh;
use fmov_core::synth::{SynthOptions, synthesize};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Textured mesh in metres: .obj (+ .mtl + texture), .gltf or .glb.
    mesh: PathBuf,
    /// Scan folder to write.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 100)]
    frames: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Focal length fx = fy in pixels (HO3D-like default).
    #[arg(long, default_value_t = 614.0)]
    focal: f64,
    /// Add finger-like occluders that hold the object and re-grasp halfway.
    #[arg(long)]
    occluder: bool,
    /// Add head-like camera motion.
    #[arg(long)]
    moving_camera: bool,
    /// Sensor noise, standard deviation in 8-bit grey levels.
    #[arg(long, default_value_t = 1.5)]
    noise: f32,
    /// Write frames as JPEG of this quality (1-100) instead of PNG.
    #[arg(long)]
    jpeg_quality: Option<u8>,
    /// Total turn of the object over the scan, in degrees (default: 400, or 3.5 a frame on longer scans).
    #[arg(long)]
    turn_degrees: Option<f64>,
    /// How much the turn's speed varies over the scan, as a fraction of its mean (0: a steady turn;
    /// 0.6: from about 0.4 to 1.6 times the mean, changing smoothly, as a hand speeds up and slows down).
    #[arg(long, default_value_t = 0.0)]
    speed_variation: f64,
    /// Replace a scan already in --out.
    #[arg(long)]
    force: bool,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let start = Instant::now();
    let mesh = TriMesh::load(&args.mesh)?;
    if mesh.texture.is_none() && mesh.colors.is_none() {
        eprintln!("warning: {} has no texture or vertex colours; rendering it plain grey", args.mesh.display());
    }
    let options = SynthOptions {
        frames: args.frames,
        seed: args.seed,
        width: args.width,
        height: args.height,
        focal: args.focal,
        occluder: args.occluder,
        moving_camera: args.moving_camera,
        noise: args.noise,
        jpeg_quality: args.jpeg_quality,
        speed_variation: args.speed_variation,
        turn_degrees: args.turn_degrees,
    };
    let bar = ProgressBar::new(args.frames as u64);
    bar.set_style(
        ProgressStyle::with_template("rendering {bar:40} {pos}/{len} frames [{elapsed}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let summary = synthesize(&mesh, &options, &args.out, args.force, &|done| bar.set_position(done as u64))
        .with_context(|| format!("writing the synthetic scan into {}", args.out.display()))?;
    bar.finish_and_clear();
    let min_area = summary.mask_areas.iter().min().copied().unwrap_or(0);
    let max_area = summary.mask_areas.iter().max().copied().unwrap_or(0);
    outln!(
        "wrote {} frames to {} in {:.1} s (visible object: {min_area} to {max_area} px)",
        summary.frames,
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
