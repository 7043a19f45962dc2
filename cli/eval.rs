//! `fmov eval --scan SCAN --result OUT`

use anyhow::Result;
use fmov_core::eval::{EvalOptions, Metrics, evaluate_folder};
use fmov_core::scan::Scan;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scan with ground truth (gt/poses.json, gt/mesh.ply).
    #[arg(long)]
    pub(crate) scan: PathBuf,
    /// Result folder: poses.json and mesh.ply | mesh.obj | mesh.glb. metrics.json is written there.
    #[arg(long)]
    pub(crate) result: PathBuf,
    /// Surface samples per mesh for the distances.
    #[arg(long, default_value_t = 100_000)]
    pub(crate) samples: usize,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let scan = Scan::open(&args.scan)?;
    let options = EvalOptions { samples: args.samples.max(1000), ..EvalOptions::default() };
    // The surface ICP takes seconds, up to a quarter of a minute on a result far off the truth.
    outln!(
        "scoring {} against the ground truth of {} (trajectory, then surface)",
        args.result.display(),
        args.scan.display()
    );
    let metrics = evaluate_folder(&scan, &args.result, &options)?;
    print_table(&metrics);
    let path = metrics.write(&args.result)?;
    outln!("wrote {}", path.display());
    Ok(ExitCode::SUCCESS)
}

fn print_table(m: &Metrics) {
    let f = |v: Option<f64>, digits: usize| v.map_or("n/a".to_string(), |v| format!("{v:.digits$}"));
    outln!("frames estimated   {} of {}", m.frames_estimated, m.frames_total);
    outln!("metric             value");
    outln!("hd_rmse_mm         {}", f(m.hd_rmse_mm, 3));
    outln!("hd_pred_to_gt_mm   {}", f(m.hd_pred_to_gt_mm, 3));
    outln!("hd_gt_to_pred_mm   {}", f(m.hd_gt_to_pred_mm, 3));
    outln!("chamfer_mm         {}", f(m.chamfer_mm, 3));
    outln!("ate_rmse_cm        {}", f(m.ate_rmse_cm, 3));
    outln!("auc_ate            {:.3}  (0..10, 10 = perfect)", m.auc_ate);
    outln!("rpe_t_cm           {}", f(m.rpe_t_cm, 3));
    outln!("rpe_r_deg          {}", f(m.rpe_r_deg, 3));
    for note in &m.notes {
        outln!("note: {note}");
    }
}
