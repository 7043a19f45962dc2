//! The README's first command, `cargo run --release`: `fmov` with no command opens the studio on the
//! bundled demo scan, and on a machine with no display (CI, a server) runs the headless demo instead.

mod common;
use common::*;
use std::process::{Command, Output};

/// `fmov args...` in `dir` with no X11 or Wayland display.
fn fmov_without_display(dir: &std::path::Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fmov"))
        .args(args)
        .current_dir(dir)
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .expect("the fmov binary runs")
}

#[test]
fn fmov_with_no_command_and_no_display_runs_the_demo_and_scores_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let o = fmov_without_display(dir.path(), &[]);
    let (out, err) = (stdout(&o), stderr(&o));
    assert!(o.status.success(), "stdout: {out}\nstderr: {err}");
    let why = if cfg!(feature = "studio") { "no display" } else { "without the studio" };
    assert!(err.contains(why) && err.contains("headless demo"), "{err}");
    assert!(out.contains("hd_rmse_mm") && out.contains("auc_ate"), "{out}");
    let result = dir.path().join("fmov-demo-output");
    for file in ["mesh.glb", "mesh.ply", "poses.json", "metrics.json"] {
        assert!(result.join(file).is_file(), "no {file} in {}", result.display());
    }
    // Known poses on the bundled 60-frame scan (fast preset): the mesh must be close to the truth.
    let metrics = read_json(&result.join("metrics.json"));
    let hd = metrics["hd_rmse_mm"].as_f64().expect("hd_rmse_mm");
    assert!(hd < 3.0, "demo HD_RMSE {hd} mm");
    assert_eq!(metrics["frames_estimated"], metrics["frames_total"], "{metrics}");
}

#[cfg(feature = "studio")]
#[test]
fn the_studio_without_a_display_or_a_scan_says_why() {
    let dir = tempfile::tempdir().expect("tempdir");
    let err = assert_clean_failure(&fmov_without_display(dir.path(), &["studio"]));
    assert!(err.contains("no display") && err.contains("fmov demo"), "{err}");
    let missing = dir.path().join("no-such-scan");
    let err = assert_clean_failure(&fmov_without_display(dir.path(), &["studio", path_str(&missing)]));
    assert!(err.contains("no-such-scan") && err.contains("not a folder"), "{err}");
}
