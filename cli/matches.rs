//! `fmov matches SCAN [--interval N]`: 2D matches between frames, written to SCAN/matches.json.

use anyhow::{Context, Result};
use fmov_core::matching::{MATCHES_FILE, MatchConfig, match_scan};
use fmov_core::scan::Scan;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scan folder with masks (see `fmov masks`).
    scan: PathBuf,
    /// Match each frame with the next N frames.
    #[arg(long, default_value_t = 10)]
    interval: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// An ONNX matcher plugin (its manifest; README, "ONNX plugins") instead of the built-in matcher.
    #[arg(long)]
    matcher: Option<PathBuf>,
    /// No loop closures: only pairs up to --interval apart (by default the built-in matcher also
    /// matches farther pairs that see the same side of the object again).
    #[arg(long)]
    no_loop_closures: bool,
    /// Guided matching: each pair also gets matches that its verified ones predict (and pairs more
    /// than a frame apart those carried through the frames between), each aligned and checked. More
    /// matches, at large gaps above all; off by default, as pose-free training was tuned without it.
    #[arg(long)]
    guided: bool,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n.max(1)).build_global().context("setting --threads")?;
    }
    if args.interval == 0 {
        anyhow::bail!("--interval must be at least 1");
    }
    let scan = Scan::open(&args.scan)?;
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("matching {bar:30} pair {pos}/{len} [{elapsed} < {eta}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let cancel = Arc::new(AtomicBool::new(false));
    let flag = cancel.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    let t0 = Instant::now();
    let mut matcher = crate::plugins::matcher(args.matcher.as_deref(), args.interval)?;
    let mut config = MatchConfig { interval: args.interval, ..MatchConfig::default() };
    if args.no_loop_closures {
        config.loops = None;
    }
    if args.guided {
        config.guided = Some(fmov_core::matching::guided::GuidedConfig::default());
    }
    // The frames load and the matcher prepares before the first pair (the built-in one tracks
    // features through the whole scan: tens of seconds), and loop closures come after the last.
    let then = if config.loops.is_some() { "(loop closures)" } else { "" };
    let set = match_scan(
        &scan,
        matcher.as_mut(),
        &config,
        &mut |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
            bar.set_message(match done {
                0 => "(preparing)",
                d if d == total => then,
                _ => "",
            });
        },
        &cancel,
    );
    bar.finish_and_clear();
    let set = set?;
    let path = scan.root.join(MATCHES_FILE);
    set.write(&path)?;
    let total: usize = set.pairs.iter().map(|p| p.matches.len()).sum();
    let adjacent: Vec<usize> = set.pairs.iter().filter(|p| p.b == p.a + 1).map(|p| p.matches.len()).collect();
    let loops = set.pairs.iter().filter(|p| p.loop_closure).count();
    let median = |mut v: Vec<usize>| {
        v.sort_unstable();
        v.get(v.len() / 2).copied().unwrap_or(0)
    };
    outln!(
        "{} pairs ({loops} loop closures), {total} matches ({} per adjacent pair, median) by {} in {:.1} s -> {}",
        set.pairs.len(),
        median(adjacent),
        set.matcher,
        t0.elapsed().as_secs_f64(),
        path.display()
    );
    Ok(ExitCode::SUCCESS)
}
