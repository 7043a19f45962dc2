//! `fmov reconstruct SCAN --out OUT` without `--poses`: the pose-free method, with the paper's
//! ablation switches.

use crate::outputs::{self, OutputArgs, Written};
use anyhow::{Context, Result};
use fmov_core::matching::{MATCHES_FILE, MatchSet, match_scan_builtin};
use fmov_core::mesh::TriMesh;
use fmov_core::pose_free::cameras::CameraModel;
use fmov_core::pose_free::{
    POSE_FREE_CHECKPOINT, POSE_GRAPH_DEPTH_UNCERTAINTY, POSE_GRAPH_GUARD_IOU, PROGRESSIVE_ADJUST_EVERY, PoseFreeConfig,
    PoseFreeResult, reconstruct_pose_free_resumable,
};
use fmov_core::reconstruct::Progress;
use fmov_core::scan::Scan;
use fmov_core::texturing::{PhotoFrames, texture_mesh};
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// The method's switches (the paper's ablations).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct MethodArgs {
    /// Poses in the real camera only (6 DoF), no virtual camera (the "RC" ablation).
    #[arg(long)]
    pub(crate) no_virtual_camera: bool,
    /// The physically exact virtual camera (turned to look at the mask centre) instead of the paper's crop.
    #[arg(long)]
    pub(crate) exact_virtual_camera: bool,
    /// Skip the global refinement in the real camera (the "VC only" ablation).
    #[arg(long)]
    pub(crate) no_refine: bool,
    /// Train without the match loss.
    #[arg(long)]
    pub(crate) no_match_loss: bool,
    /// Never reset the shape networks.
    #[arg(long)]
    pub(crate) no_reset: bool,
    /// Six DoF in the virtual camera instead of four.
    #[arg(long)]
    pub(crate) six_dof: bool,
    /// Frames added per group in progressive training.
    #[arg(long)]
    pub(crate) group_size: Option<usize>,
    /// Rotation (degrees) since the last reset that triggers a shape reset.
    #[arg(long)]
    pub(crate) reset_degrees: Option<f64>,
    /// Use matches between frames up to this far apart (and compute them that far when missing).
    #[arg(long)]
    pub(crate) match_interval: Option<usize>,
    /// Ignore the loop closures in the matches (pairs farther apart that see the same side again).
    #[arg(long)]
    pub(crate) no_loop_closures: bool,
    /// Skip solving the rotations again from the matched pairs before the refinement.
    #[arg(long)]
    pub(crate) no_pose_graph: bool,
    /// Keep every solve of the rotations, even where the silhouettes then agree worse with the masks
    /// (the default since the guard cost the seed-4 sugar box 2.8 AUC_ATE; kept for scripts).
    #[arg(long, conflicts_with = "pose_graph_guard")]
    pub(crate) no_pose_graph_guard: bool,
    /// Undo a solve of the rotations with few loop closures when the silhouettes then agree worse
    /// with the masks (mean IoU 0.04 worse).
    #[arg(long)]
    pub(crate) pose_graph_guard: bool,
    /// Measure the solves' relative rotations with each marched surface point's depth uncertain
    /// (takes out the turn a fixed-point fit loses on a thin object; see the README).
    #[arg(long)]
    pub(crate) uncertain_depth_rotations: bool,
    /// Keep the refinement's poses as they are: skip the bundle adjustment on the matches after it.
    #[arg(long)]
    pub(crate) no_bundle_adjust: bool,
    /// Adjust progressive training's poses to the matches every 5 frames (a bundle adjustment in the
    /// ray cameras; off by default: see the README's "progressive adjustment").
    #[arg(long)]
    pub(crate) progressive_adjust: bool,
}

impl MethodArgs {
    pub fn apply(&self, mut c: PoseFreeConfig) -> PoseFreeConfig {
        if self.no_virtual_camera {
            c.camera = CameraModel::Real;
        } else if self.exact_virtual_camera {
            c.camera = CameraModel::Exact;
        }
        c.refine &= !self.no_refine;
        c.match_loss &= !self.no_match_loss;
        c.reset &= !self.no_reset;
        c.six_dof |= self.six_dof;
        c.loop_closures &= !self.no_loop_closures;
        c.pose_graph &= !self.no_pose_graph;
        c.bundle_adjust &= !self.no_bundle_adjust;
        if self.progressive_adjust {
            c.progressive_bundle_every = PROGRESSIVE_ADJUST_EVERY;
        }
        if self.no_pose_graph_guard {
            c.pose_graph_guard = None;
        } else if self.pose_graph_guard {
            c.pose_graph_guard = Some(POSE_GRAPH_GUARD_IOU);
        }
        if self.uncertain_depth_rotations {
            c.pose_graph_depth_uncertainty = Some(POSE_GRAPH_DEPTH_UNCERTAINTY);
        }
        if let Some(g) = self.group_size {
            c.group_size = g.max(1);
        }
        if let Some(d) = self.reset_degrees {
            c.reset_degrees = d;
        }
        if let Some(n) = self.match_interval {
            c.match_interval = n.max(1);
        }
        c
    }
}

/// The scan's matches.json (from `fmov matches`), else those of an earlier run in `out`, else the
/// built-in matcher's, written to `out` (the scan folder is input and is left as it is).
pub fn load_or_match(scan: &Scan, interval: usize, out: &Path, quiet: bool) -> Result<MatchSet> {
    if let Some(set) = MatchSet::read(scan)? {
        return Ok(set);
    }
    let cached = out.join(MATCHES_FILE);
    if let Some(set) = std::fs::read_to_string(&cached).ok().and_then(|t| serde_json::from_str::<MatchSet>(&t).ok()) {
        let stems: Vec<String> = scan.frames.iter().map(|f| f.stem.clone()).collect();
        if set.frames == stems && set.interval >= interval {
            return Ok(set);
        }
    }
    if !quiet {
        eprintln!("no {MATCHES_FILE} in the scan: matching frames up to {interval} apart (as `fmov matches` would)");
    }
    let set = match_scan_builtin(scan, interval, &mut |_, _| {}, &AtomicBool::new(false))?;
    std::fs::create_dir_all(out)?;
    set.write(&cached)?;
    Ok(set)
}

/// Runs the method and writes OUT: meshes, poses.json (real camera), virtual_poses.json, frames.json.
/// `matches`: already loaded ones (the bench shares them between rows); None: `load_or_match`.
pub fn run_and_write(
    scan: &Scan,
    config: &PoseFreeConfig,
    matches: Option<&MatchSet>,
    out: &Path,
    output: &OutputArgs,
    on_progress: &mut dyn FnMut(Progress),
    cancel: &AtomicBool,
) -> Result<(PoseFreeResult, Written)> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let loaded = match (config.match_loss, matches) {
        (false, _) | (true, Some(_)) => None,
        (true, None) => Some(load_or_match(scan, config.match_interval, out, false)?),
    };
    let matches = if config.match_loss { matches.or(loaded.as_ref()) } else { None };
    // Progressive training and the global refinement checkpoint here; a cancelled or killed run
    // resumes when run again.
    let checkpoint = out.join(POSE_FREE_CHECKPOINT);
    let result = reconstruct_pose_free_resumable(scan, config, matches, Some(&checkpoint), on_progress, cancel)?;
    // Frames that lost track would paint the texture with the wrong surface: project only the others.
    let trusted = result.trusted_poses();
    let bake = |mesh: &TriMesh, size: u32| -> Result<TriMesh> {
        // The result's normalisation maps the fields' unit sphere to the mesh's units.
        let frames = PhotoFrames { scan, poses: &trusted };
        Ok(texture_mesh(&result.fields, mesh, &result.normalisation, size, Some(&frames))?)
    };
    let written = outputs::write(out, output, result.mesh.clone(), Some(&bake), result.poses.clone())?;
    let virtual_poses = serde_json::json!({
        "camera": config.camera,
        "note": "object (normalised units) -> ray camera; the ray camera is the frame's virtual camera (crop) or the real one",
        "frames": result.virtual_frames,
    });
    std::fs::write(out.join("virtual_poses.json"), serde_json::to_string_pretty(&virtual_poses)?)?;
    Ok((result, written))
}
