//! `fmov masks SCAN --frame K --click X,Y [--click X,Y,neg ...]`: segment frame K from clicks and
//! propagate its mask through the scan (up to the neighbouring corrected keyframes).
//! `fmov masks SCAN --undo`: put back the masks and keyframes from before the last such run;
//! `fmov masks SCAN --redo`: take the last undo back.

use anyhow::{Context, Result, bail};
use fmov_core::masks::history::{redo_last_undo, undo_last_run};
use fmov_core::masks::propagate::masks_from_clicks;
use fmov_core::masks::{Click, Mask};
use fmov_core::scan::Scan;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scan folder (camera.json, frames/).
    scan: PathBuf,
    /// The frame the clicks are on (0-based index in frame order).
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// A click in pixels: X,Y on the object, or X,Y,neg on something that is not the object. Repeatable.
    #[arg(long = "click", required_unless_present_any = ["undo", "redo"])]
    clicks: Vec<String>,
    /// Undo the last run instead (one run further back each time): the masks and keyframes from
    /// before it are put back, and the ones it made are kept in SCAN/masks.undone-<time>/.
    #[arg(long, conflicts_with_all = ["clicks", "frame", "segmenter", "tracker", "keyframe_motion"])]
    undo: bool,
    /// Redo the last undo (until a new run): its masks and keyframes come back, and the ones they
    /// replace become the newest backup, which --undo puts back.
    #[arg(long, conflicts_with_all = ["undo", "clicks", "frame", "segmenter", "tracker", "keyframe_motion"])]
    redo: bool,
    /// Print each frame's IoU against the masks in this folder (e.g. ground-truth masks).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// An ONNX segmenter plugin (its manifest; README, "ONNX plugins") instead of the built-in graph cut.
    #[arg(long)]
    segmenter: Option<PathBuf>,
    /// An ONNX mask-propagation plugin (its manifest) instead of the built-in tracker.
    #[arg(long)]
    tracker: Option<PathBuf>,
    /// Built-in segmenter: on a frame with no mask yet, cut again with the motion to the next frame
    /// (takes in faces of the object the colours gave to the scene, and sometimes the hand: README,
    /// "Masks"). Off by default: better first cuts, but tracked scans came out no better with it.
    #[arg(long, conflicts_with = "segmenter")]
    keyframe_motion: bool,
}

fn parse_click(s: &str) -> Result<Click> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad = || format!("--click {s:?}: expected X,Y or X,Y,neg (pixels), e.g. --click 320,240");
    if !(2..=3).contains(&parts.len()) {
        bail!(bad());
    }
    let x: f32 = parts[0].parse().with_context(bad)?;
    let y: f32 = parts[1].parse().with_context(bad)?;
    let positive = match parts.get(2) {
        None | Some(&"pos") => true,
        Some(&"neg") => false,
        Some(_) => bail!(bad()),
    };
    Ok(Click { x, y, positive })
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if args.undo {
        undo(&args.scan)?;
        print_ious(args)?;
        return Ok(ExitCode::SUCCESS);
    }
    if args.redo {
        redo(&args.scan)?;
        print_ious(args)?;
        return Ok(ExitCode::SUCCESS);
    }
    let clicks: Vec<Click> = args.clicks.iter().map(|c| parse_click(c)).collect::<Result<_>>()?;
    let scan = Scan::open(&args.scan)?;
    let bar = ProgressBar::new(scan.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("masks {bar:30} {pos}/{len} [{elapsed} < {eta}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let cancel = Arc::new(AtomicBool::new(false));
    let flag = cancel.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    let segmenter = crate::plugins::segmenter(args.segmenter.as_deref(), args.keyframe_motion)?;
    let tracker = crate::plugins::tracker(args.tracker.as_deref())?;
    let summary = masks_from_clicks(
        &scan,
        args.frame,
        &clicks,
        segmenter.as_ref(),
        tracker.as_ref(),
        &mut |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
        &cancel,
    )?;
    bar.finish_and_clear();
    if summary.kept_keyframe {
        outln!("frame {}: the same clicks as its keyframe's, so its mask was kept (--undo goes back)", args.frame);
    }
    outln!(
        "{} masks written to {} by {} + {} ({:.0} ms per frame){}",
        summary.written.len(),
        scan.root.join("masks").display(),
        segmenter.name(),
        tracker.name(),
        1000.0 * summary.seconds_per_frame,
        summary.backup.map(|b| format!("; earlier masks backed up in {}", b.display())).unwrap_or_default()
    );
    print_ious(args)?;
    Ok(ExitCode::SUCCESS)
}

fn undo(scan: &std::path::Path) -> Result<()> {
    // Opened first so that a folder that is not a scan is refused before anything moves.
    Scan::open(scan)?;
    let undone = undo_last_run(scan)?;
    match &undone.restored {
        Some(b) => outln!("undone: {} masks put back from {}", undone.masks, b.display()),
        None => outln!("undone: the first run on this scan; it has no masks now"),
    }
    outln!("the masks and keyframes undone are kept in {}", undone.kept_in.display());
    if undone.keyframes_left {
        eprintln!("warning: that backup predates keyframe backups, so keyframes.json was left as it was");
    }
    Ok(())
}

fn redo(scan: &std::path::Path) -> Result<()> {
    Scan::open(scan)?;
    let redone = redo_last_undo(scan)?;
    outln!("redone: {} masks put back from {}", redone.masks, redone.restored.display());
    if let Some(k) = &redone.kept_in {
        outln!("the masks and keyframes they replace are kept in {} (--undo puts them back)", k.display());
    }
    Ok(())
}

/// With `--reference`, each frame's IoU against the reference masks, the mean and the worst.
fn print_ious(args: &Args) -> Result<()> {
    if let Some(dir) = &args.reference {
        let scan = Scan::open(&args.scan)?;
        let mut ious = Vec::new();
        for (i, f) in scan.frames.iter().enumerate() {
            let path = dir.join(format!("{}.png", f.stem));
            let reference = image::open(&path).with_context(|| format!("{}: reference mask", path.display()))?;
            let ours = scan.load_mask(i)?.map(|m| Mask::from_grey(&m));
            let theirs = Mask::from_grey(&reference.to_luma8());
            let iou = ours.map_or(0.0, |m| m.iou(&theirs));
            outln!("frame {i:4} {}  iou {iou:.3}", f.stem);
            ious.push(iou);
        }
        let mean = ious.iter().sum::<f64>() / ious.len().max(1) as f64;
        let worst = ious.iter().copied().fold(1.0, f64::min);
        outln!("mean iou {mean:.3}, worst {worst:.3}");
    }
    Ok(())
}
