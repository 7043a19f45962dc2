//! `fmov check SCAN`

use anyhow::Result;
use fmov_core::scan::Scan;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scan folder (camera.json, frames/, optional masks/ and gt/).
    scan: PathBuf,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let scan = Scan::open(&args.scan)?;
    let report = scan.validate()?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(ExitCode::SUCCESS);
    }
    let first = &report.per_frame[0].stem;
    let last = &report.per_frame[report.frames - 1].stem;
    outln!("scan          {}", args.scan.display());
    outln!("frames        {} ({first} .. {last}), {} x {} px", report.frames, report.width, report.height);
    outln!(
        "intrinsics    fx {:.2}  fy {:.2}  cx {:.2}  cy {:.2}  ({})",
        report.fx,
        report.fy,
        report.cx,
        report.cy,
        if report.distorted { "with distortion" } else { "no distortion" }
    );
    outln!("masks         {} of {} frames", report.masks, report.frames);
    outln!(
        "ground truth  poses: {}, mesh: {}",
        if report.gt_poses { "yes" } else { "no" },
        if report.gt_mesh { "yes" } else { "no" }
    );
    if report.masks > 0 {
        outln!("mask area per frame (object pixels):");
        for chunk in report.per_frame.chunks(8) {
            let line: Vec<String> = chunk
                .iter()
                .map(|f| format!("{}:{:>7}", f.stem, f.mask_area.map_or("-".to_string(), |a| a.to_string())))
                .collect();
            outln!("  {}", line.join("  "));
        }
        let empty = report.empty_mask_frames();
        if !empty.is_empty() {
            outln!(
                "warning: {} frame(s) have an empty mask (object not visible; training skips them): {}",
                empty.len(),
                stems(&report, &empty)
            );
        }
        let border: Vec<usize> =
            report.per_frame.iter().enumerate().filter(|(_, f)| f.touches_border).map(|(i, _)| i).collect();
        if !border.is_empty() {
            outln!(
                "warning: the object touches the image border (may be partly out of view) in {} frame(s): {}",
                border.len(),
                stems(&report, &border)
            );
        }
    }
    outln!("valid");
    Ok(ExitCode::SUCCESS)
}

fn stems(report: &fmov_core::scan::ScanReport, frames: &[usize]) -> String {
    let mut names: Vec<&str> = frames.iter().take(20).map(|&i| report.per_frame[i].stem.as_str()).collect();
    if frames.len() > 20 {
        names.push("...");
    }
    names.join(" ")
}
