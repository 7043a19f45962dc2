//! `fmov demo`: reconstructs the bundled demo scan (known poses, fast preset) and scores it.

use crate::{eval, reconstruct};
use anyhow::{Result, bail};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scan to run on (default: the bundled `assets/demo_scan`).
    #[arg(long)]
    scan: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = DEFAULT_OUT)]
    out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Run the pose-free method instead of the known-pose reconstruction (on the demo's mustard
    /// bottle, 6.7 degrees per frame, it keeps track of all but 2 frames, but its trajectory is
    /// poor: see the README).
    #[arg(long)]
    pose_free: bool,
}

/// The command line's defaults (what `fmov demo` with no options does).
impl Default for Args {
    fn default() -> Self {
        Args { scan: None, out: PathBuf::from(DEFAULT_OUT), threads: None, pose_free: false }
    }
}

const DEFAULT_OUT: &str = "fmov-demo-output";

/// The bundled demo scan (`assets/demo_scan` in the source tree).
pub fn demo_scan() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/demo_scan")
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let scan = args.scan.clone().unwrap_or_else(demo_scan);
    if !scan.is_dir() {
        bail!("{}: the demo scan is not there; pass --scan with a scan folder", scan.display());
    }
    let mode = if args.pose_free { "pose-free" } else { "known poses" };
    outln!("fmov demo: reconstructing {} ({mode}, fast preset)", scan.display());
    let code = reconstruct::run(&reconstruct::Args {
        scan: scan.clone(),
        out: args.out.clone(),
        poses: (!args.pose_free).then_some(reconstruct::PoseSource::Gt),
        preset: reconstruct::PresetArg::Fast,
        threads: args.threads,
        steps: None,
        log_every: 0,
        config: None,
        trace_poses: None,
        method: Default::default(),
        output: Default::default(),
    })?;
    if code != ExitCode::SUCCESS {
        return Ok(code);
    }
    eval::run(&eval::Args { scan, result: args.out.clone(), samples: 100_000 })
}
