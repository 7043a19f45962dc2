//! fmov studio: the desktop app as a library, so that tests drive it headless (egui_kittest) and the
//! binary is a thin `main`.

pub mod app;
pub mod capture;
pub mod jobs;
pub mod settings;
pub mod timeline;
pub mod view3d;
pub mod view3d_gpu;

pub use app::StudioApp;

/// Opens the studio window on `scan_path` and runs it until the window closes. The `fmov-studio`
/// binary and `fmov` (with no command, or `fmov studio`) both start the app here.
pub fn run(scan_path: std::path::PathBuf) -> eframe::Result {
    let options = eframe::NativeOptions {
        viewport: eframe::egui::ViewportBuilder::default().with_inner_size([1280.0, 800.0]),
        ..Default::default()
    };
    eframe::run_native(
        "fmov studio",
        options,
        Box::new(move |cc| Ok(Box::new(StudioApp::open(scan_path).with_gpu_view(cc.wgpu_render_state.as_ref())))),
    )
}

/// Whether a desktop session is there to open a window in. Linux and the BSDs need an X11 or Wayland
/// display; elsewhere the system always has one.
pub fn display_available() -> bool {
    if cfg!(any(target_os = "linux", target_os = "freebsd", target_os = "openbsd", target_os = "netbsd")) {
        ["DISPLAY", "WAYLAND_DISPLAY"].iter().any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()))
    } else {
        true
    }
}

/// The bundled demo scan, relative to the workspace root.
pub fn demo_scan() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/demo_scan")
}
