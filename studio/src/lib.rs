//! fmov studio: the desktop app as a library, so that tests drive it headless (egui_kittest) and the
//! binary is a thin `main`.

pub mod app;
pub mod capture;
pub mod jobs;
pub mod timeline;
pub mod view3d;
pub mod view3d_gpu;

pub use app::StudioApp;

/// The bundled demo scan, relative to the workspace root.
pub fn demo_scan() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/demo_scan")
}
