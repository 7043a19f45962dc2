//! `fmov bench SCAN... --out DIR`: the paper's ablations (Tables 3-4) on each scan, with the
//! known-pose row as the upper bound, printed as one table and written to DIR/bench.json.

use crate::outputs::OutputArgs;
use crate::pose_free::{MethodArgs, load_or_match, run_and_write};
use crate::reconstruct::{PresetArg, pose_free_preset};
use anyhow::{Context, Result, bail};
use fmov_core::eval::{EvalOptions, evaluate_folder};
use fmov_core::reconstruct::{Preset, reconstruct_known_poses};
use fmov_core::scan::{Scan, write_poses};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scan folders with masks and ground truth.
    #[arg(required = true)]
    scans: Vec<PathBuf>,
    /// Where each run's output goes (DIR/<scan>/<row>/) and bench.json.
    #[arg(long)]
    out: PathBuf,
    /// Rows to run (default: all): rc, vc, vc+rc, no-match, no-reset, 6dof, exact, no-ba, gt.
    #[arg(long, value_delimiter = ',')]
    rows: Option<Vec<String>>,
    #[arg(long, value_enum, default_value = "default")]
    preset: PresetArg,
    #[arg(long)]
    threads: Option<usize>,
}

/// The rows of the table: name, what the paper calls it, and the switches.
fn rows() -> Vec<(&'static str, &'static str, MethodArgs)> {
    let base = MethodArgs::default;
    vec![
        ("rc", "RC (real camera only)", MethodArgs { no_virtual_camera: true, ..base() }),
        ("vc", "VC (no refinement)", MethodArgs { no_refine: true, ..base() }),
        ("vc+rc", "VC + RC (full)", base()),
        ("no-match", "full, no match loss", MethodArgs { no_match_loss: true, ..base() }),
        ("no-reset", "full, no reset", MethodArgs { no_reset: true, ..base() }),
        ("6dof", "full, 6-DoF virtual poses", MethodArgs { six_dof: true, ..base() }),
        ("exact", "full, exact virtual camera", MethodArgs { exact_virtual_camera: true, ..base() }),
        ("no-ba", "full, no bundle adjustment", MethodArgs { no_bundle_adjust: true, ..base() }),
    ]
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n.max(1)).build_global().context("setting --threads")?;
    }
    let wanted = |name: &str| args.rows.as_ref().is_none_or(|r| r.iter().any(|w| w == name));
    let known: Vec<&str> = rows().iter().map(|r| r.0).chain(["gt"]).collect();
    if let Some(bad) = args.rows.iter().flatten().find(|r| !known.contains(&r.as_str())) {
        bail!("unknown row {bad:?}; the rows are {}", known.join(", "));
    }
    let cancel = Arc::new(AtomicBool::new(false));
    let flag = cancel.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    let mut table = Vec::new();
    for path in &args.scans {
        let scan = Scan::open(path)?;
        let name = path.file_name().map_or_else(|| "scan".into(), |n| n.to_string_lossy().to_string());
        let out = args.out.join(&name);
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        // Matches once per scan, shared by the rows.
        let matches = load_or_match(&scan, 10, &out, false)?;
        let options = EvalOptions::default();
        for (row, label, method) in rows() {
            if !wanted(row) {
                continue;
            }
            eprintln!("{name}: {label}");
            let config = method.apply(pose_free_preset(args.preset));
            let dir = out.join(row);
            let t0 = Instant::now();
            // Rows are compared by their metrics: no textures.
            let output = OutputArgs { texture_size: 0, ..OutputArgs::default() };
            let outcome = run_and_write(&scan, &config, Some(&matches), &dir, &output, &mut |_| {}, &cancel)
                .map(|(result, _)| result);
            let wall_s = t0.elapsed().as_secs_f64();
            let entry = match outcome {
                Ok(result) => {
                    let m = evaluate_folder(&scan, &dir, &options)?;
                    serde_json::json!({
                        "scan": name,
                        "row": row,
                        "label": label,
                        "metrics": m,
                        "wall_s": wall_s,
                        "lost_frames": result.lost_frames(),
                        "held_frames": result.held_frames(),
                        "blurred_surface": result.blurred_surface,
                        "final_inv_s": result.last.inv_s,
                        "frames": result.frames,
                    })
                }
                Err(e) => {
                    serde_json::json!({"scan": name, "row": row, "label": label, "error": format!("{e:#}"), "wall_s": wall_s})
                }
            };
            print_row(&entry);
            table.push(entry);
        }
        if wanted("gt") && scan.gt_poses()?.is_some() {
            eprintln!("{name}: known poses");
            let dir = out.join("gt");
            std::fs::create_dir_all(&dir)?;
            let t0 = Instant::now();
            let result = reconstruct_known_poses(&scan, Preset::Default.config(), None, &mut |_| {}, &cancel)?;
            result.mesh.save(&dir.join("mesh.ply"))?;
            write_poses(&dir.join("poses.json"), &result.poses)?;
            let wall_s = t0.elapsed().as_secs_f64();
            let m = evaluate_folder(&scan, &dir, &options)?;
            let entry = serde_json::json!({"scan": name, "row": "gt", "label": "known poses (upper bound)", "metrics": m, "wall_s": wall_s});
            print_row(&entry);
            table.push(entry);
        }
    }
    std::fs::write(args.out.join("bench.json"), serde_json::to_string_pretty(&table)?)?;
    outln!(
        "\n| scan | method | AUC_ATE | RPE_t cm | RPE_r deg | HD_RMSE mm | wall s | diagnosis |\n|---|---|---|---|---|---|---|---|"
    );
    for e in &table {
        outln!("{}", markdown_row(e));
    }
    Ok(ExitCode::SUCCESS)
}

fn figure(e: &serde_json::Value, key: &str) -> String {
    e["metrics"][key].as_f64().map_or_else(|| "-".into(), |v| format!("{v:.2}"))
}

fn markdown_row(e: &serde_json::Value) -> String {
    let scan = e["scan"].as_str().unwrap_or("?");
    let label = e["label"].as_str().unwrap_or("?");
    if let Some(err) = e["error"].as_str() {
        return format!("| {scan} | {label} | failed: {err} | | | | {:.0} | |", e["wall_s"].as_f64().unwrap_or(0.0));
    }
    format!(
        "| {scan} | {label} | {} | {} | {} | {} | {:.0} | {} |",
        figure(e, "auc_ate"),
        figure(e, "rpe_t_cm"),
        figure(e, "rpe_r_deg"),
        figure(e, "hd_rmse_mm"),
        e["wall_s"].as_f64().unwrap_or(0.0),
        diagnosis(e)
    )
}

/// What `fmov reconstruct` would have said of the row: frames lost, a blurred surface.
fn diagnosis(e: &serde_json::Value) -> String {
    let Some(lost) = e["lost_frames"].as_array() else {
        return String::new(); // the known-pose row has nothing to diagnose
    };
    let mut parts = vec![format!("{} lost", lost.len())];
    if e["blurred_surface"].as_bool() == Some(true) {
        parts.push(format!("blurred (inv_s {:.0})", e["final_inv_s"].as_f64().unwrap_or(0.0)));
    }
    parts.join(", ")
}

fn print_row(e: &serde_json::Value) {
    eprintln!("{}", markdown_row(e));
}
