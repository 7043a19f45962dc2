//! `fmov reconstruct --poses gt` end to end on a small synthetic scan, scored by `fmov eval`.

mod common;
use common::*;

fn small_scan(dir: &std::path::Path, extra: &[&str]) -> std::path::PathBuf {
    let scan = dir.join("scan");
    let mut args = vec!["--frames", "40", "--seed", "5", "--width", "320", "--height", "240", "--focal", "307"];
    args.extend_from_slice(extra);
    synth_mustard(&scan, &args);
    scan
}

#[test]
fn known_pose_reconstruction_is_accurate_and_complete() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = small_scan(dir.path(), &[]);
    let out = dir.path().join("out");
    let o = fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out), "--poses", "gt", "--preset", "fast"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["mesh.glb", "mesh.ply", "mesh.obj", "poses.json", "report.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let report: serde_json::Value = read_json(&out.join("report.json"));
    assert!(report["wall_s"].as_f64().is_some_and(|w| w > 0.0));
    assert!(report["samples_per_second"].as_f64().is_some_and(|s| s > 0.0));
    let o = fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&out), "--samples", "30000"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let metrics: serde_json::Value = read_json(&out.join("metrics.json"));
    let hd = metrics["hd_rmse_mm"].as_f64().expect("hd");
    println!("hd_rmse_mm {hd:.3}");
    // A 40-frame, 320 x 240 scan (half the resolution of the benchmark scans): a few millimetres.
    assert!(hd < 4.0, "hd_rmse {hd} mm");
    // The GLB is read back by an independent reader (the gltf crate) with its colours.
    let glb = fmov_core::mesh::TriMesh::load(&out.join("mesh.glb")).expect("glb");
    assert!(glb.colors.is_some() && glb.triangles.len() > 1000);
}

#[test]
fn reconstruct_rejects_bad_input_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = small_scan(dir.path(), &[]);
    let out = dir.path().join("out");
    let err = assert_clean_failure(&fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out)]));
    assert!(err.contains("--poses gt"), "{err}");
    std::fs::rename(scan.join("masks"), dir.path().join("masks_away")).expect("mv");
    let err = assert_clean_failure(&fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out), "--poses", "gt"]));
    assert!(err.contains("no masks"), "{err}");
    std::fs::rename(dir.path().join("masks_away"), scan.join("masks")).expect("mv");
    // Empty masks (object not visible) are skipped with a warning, not a failure.
    let empty = image::GrayImage::new(320, 240);
    for i in 0..3 {
        empty.save(scan.join(format!("masks/{i:06}.png"))).expect("save");
    }
    let o = fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out), "--poses", "gt", "--steps", "20"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("empty mask are skipped"), "{}", stderr(&o));
    // Masks that fill the whole image: the object is not inside the view.
    let full = image::GrayImage::from_pixel(320, 240, image::Luma([255]));
    let masks = dir.path().join("masks_saved");
    std::fs::create_dir_all(&masks).expect("mkdir");
    for i in 0..40 {
        let name = format!("{i:06}.png");
        std::fs::copy(scan.join("masks").join(&name), masks.join(&name)).expect("copy");
        full.save(scan.join("masks").join(&name)).expect("save");
    }
    let err = assert_clean_failure(&fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out), "--poses", "gt"]));
    assert!(err.contains("not inside the view"), "{err}");
    for i in 0..40 {
        let name = format!("{i:06}.png");
        std::fs::copy(masks.join(&name), scan.join("masks").join(&name)).expect("copy");
    }
    let text = std::fs::read_to_string(scan.join("gt/poses.json")).expect("read");
    let mut value: serde_json::Value = serde_json::from_str(&text).expect("json");
    value["object_to_camera"][3][0][0] = serde_json::json!(3.0);
    std::fs::write(scan.join("gt/poses.json"), value.to_string()).expect("write");
    let err = assert_clean_failure(&fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out), "--poses", "gt"]));
    assert!(err.contains("frame 3") && err.contains("not a rigid motion"), "{err}");
    std::fs::remove_dir_all(scan.join("gt")).expect("rm");
    let err = assert_clean_failure(&fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out), "--poses", "gt"]));
    assert!(err.contains("no ground-truth poses"), "{err}");
}
