//! fmov studio: the desktop app. For now a window that opens a scan folder and shows its summary;
//! the capture, masking, reconstruction and export panels land with the studio issue.

use eframe::egui;
use fmov_core::scan::Scan;
use std::path::PathBuf;

fn main() -> eframe::Result {
    let scan_path = std::env::args_os().nth(1).map(PathBuf::from).unwrap_or_else(default_scan);
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default().with_inner_size([1024.0, 720.0]),
        ..Default::default()
    };
    eframe::run_native("fmov studio", options, Box::new(move |_cc| Ok(Box::new(StudioApp::open(scan_path)))))
}

/// The bundled demo scan, relative to the workspace root.
fn default_scan() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/demo_scan")
}

struct StudioApp {
    path: PathBuf,
    /// The opened scan, or the message explaining why it could not be opened.
    scan: Result<Scan, String>,
}

impl StudioApp {
    fn open(path: PathBuf) -> Self {
        let scan = Scan::open(&path).map_err(|e| e.to_string());
        Self { path, scan }
    }
}

impl eframe::App for StudioApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        egui::CentralPanel::default().show(ui, |ui| {
            ui.heading("fmov studio");
            ui.label(format!("Scan: {}", self.path.display()));
            match &self.scan {
                Ok(scan) => {
                    let k = &scan.camera.intrinsics;
                    ui.label(format!("{} frames, {} x {} px", scan.len(), k.width, k.height));
                    ui.label(format!("fx {:.1}  fy {:.1}  cx {:.1}  cy {:.1}", k.fx, k.fy, k.cx, k.cy));
                    ui.label(format!("masks: {}", scan.mask_count()));
                    ui.label(format!("ground truth: {}", if scan.gt_poses_path().is_some() { "yes" } else { "no" }));
                }
                Err(message) => {
                    ui.colored_label(egui::Color32::LIGHT_RED, message);
                }
            }
        });
    }
}
