//! fmov studio: opens the scan folder given as the argument, or the bundled demo scan.

use eframe::egui;
use fmov_studio::{StudioApp, demo_scan};
use std::path::PathBuf;

fn main() -> eframe::Result {
    let scan_path = std::env::args_os().nth(1).map(PathBuf::from).unwrap_or_else(demo_scan);
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default().with_inner_size([1280.0, 800.0]),
        ..Default::default()
    };
    eframe::run_native(
        "fmov studio",
        options,
        Box::new(move |cc| Ok(Box::new(StudioApp::open(scan_path).with_gpu_view(cc.wgpu_render_state.as_ref())))),
    )
}
