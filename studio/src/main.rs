//! fmov studio: opens the scan folder given as the argument, or the bundled demo scan.

use fmov_studio::demo_scan;
use std::path::PathBuf;

fn main() -> eframe::Result {
    let scan_path = std::env::args_os().nth(1).map(PathBuf::from).unwrap_or_else(demo_scan);
    fmov_studio::run(scan_path)
}
