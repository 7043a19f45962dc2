//! `fmov export OUT --format nerfstudio|colmap --scan SCAN --to DIR`

use crate::outputs::ScaleArgs;
use anyhow::{Context, Result, bail};
use fmov_core::eval::result_mesh_path;
use fmov_core::interop::colmap::write_colmap;
use fmov_core::interop::nerfstudio::write_transforms;
use fmov_core::mesh::{LengthUnit, TriMesh};
use fmov_core::scan::{Scan, read_poses, read_poses_unit};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// nerfstudio / instant-ngp `transforms.json` (camera-to-world, OpenGL axes) + images/ + masks/.
    Nerfstudio,
    /// COLMAP text model in sparse/0/ (cameras.txt, images.txt, points3D.txt) + images/.
    Colmap,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Result folder of `fmov reconstruct` (poses.json, mesh.ply).
    result: PathBuf,
    #[arg(long, value_enum)]
    format: Format,
    /// The scan the result was made from (its frames, masks and camera).
    #[arg(long)]
    scan: PathBuf,
    /// Folder to write (created if needed).
    #[arg(long)]
    to: PathBuf,
    #[command(flatten)]
    scale: ScaleArgs,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let scan = Scan::open(&args.scan)?;
    let poses_path = args.result.join("poses.json");
    let mut poses = read_poses(&poses_path)?;
    if poses.len() != scan.frames.len() {
        bail!(
            "{} has {} poses but {} has {} frames: was the result made from this scan?",
            poses_path.display(),
            poses.len(),
            args.scan.display(),
            scan.frames.len()
        );
    }
    let mesh_path = result_mesh_path(&args.result)
        .with_context(|| format!("{}: no mesh.ply, mesh.obj or mesh.glb", args.result.display()))?;
    let mut mesh = TriMesh::load(&mesh_path)?;
    // A scan's own gt/ folder is metric by the scan format; results state their unit (older ones
    // do not: take them as arbitrary).
    let is_ground_truth = args.result.file_name().is_some_and(|n| n == "gt")
        && args.result.parent().is_some_and(|p| p.join("camera.json").is_file());
    let stated = read_poses_unit(&poses_path)?.or(mesh.unit);
    let unit = stated.unwrap_or(if is_ground_truth { LengthUnit::Metre } else { LengthUnit::Arbitrary });
    mesh.unit = Some(unit);
    args.scale.apply(&mut mesh, &mut [], &mut poses)?;
    let unit = mesh.unit.unwrap_or(unit);
    std::fs::create_dir_all(&args.to).with_context(|| format!("creating {}", args.to.display()))?;
    match args.format {
        Format::Nerfstudio => {
            let n = write_transforms(&scan, &poses, unit, &args.to)?;
            outln!("wrote {} with {n} frames (unit: {})", args.to.join("transforms.json").display(), unit.as_str());
        }
        Format::Colmap => {
            let s = write_colmap(&scan, &poses, &mesh, unit, &args.to)?;
            outln!(
                "wrote a COLMAP text model to {}: {} images, {} points, {} observations (unit: {})",
                args.to.join("sparse/0").display(),
                s.images,
                s.points,
                s.observations,
                unit.as_str()
            );
        }
    }
    let skipped = poses.iter().filter(|p| p.is_none()).count();
    if skipped > 0 {
        eprintln!("warning: {skipped} frames have no pose in {} and were left out", poses_path.display());
    }
    Ok(ExitCode::SUCCESS)
}
