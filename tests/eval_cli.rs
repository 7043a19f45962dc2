//! `fmov eval` end to end: a result folder scored against a synthetic scan's ground truth.

mod common;
use common::*;
use fmov_core::mesh::TriMesh;
use fmov_core::scan::{Scan, write_poses};
use nalgebra::{Isometry3, Similarity3, Translation3, UnitQuaternion};
use std::path::Path;

/// Writes the scan's ground truth, seen through `sim`, as a result folder (some frames left out).
fn write_result(scan_dir: &Path, out: &Path, sim: &Similarity3<f64>, missing: &[usize]) {
    let scan = Scan::open(scan_dir).expect("open");
    let gt = scan.gt_poses().expect("poses").expect("present");
    let mesh = TriMesh::load(&scan.gt_mesh_path().expect("mesh")).expect("mesh");
    std::fs::create_dir_all(out).expect("mkdir");
    mesh.transformed(|p| sim.transform_point(p)).save(&out.join("mesh.ply")).expect("mesh");
    let poses: Vec<Option<Isometry3<f64>>> = gt
        .iter()
        .enumerate()
        .map(|(i, g)| {
            let rotation = g.rotation * sim.isometry.rotation.inverse();
            let translation = g.translation.vector * sim.scaling() - rotation * sim.isometry.translation.vector;
            (!missing.contains(&i)).then(|| Isometry3::from_parts(Translation3::from(translation), rotation))
        })
        .collect();
    write_poses(&out.join("poses.json"), &poses).expect("poses");
}

#[test]
fn eval_scores_ground_truth_in_another_frame_and_scale_as_perfect() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan");
    synth_mustard(&scan, &["--frames", "20", "--width", "320", "--height", "240", "--focal", "307", "--seed", "2"]);
    let result = dir.path().join("result");
    let sim = Similarity3::from_parts(
        Translation3::new(1.0, -2.0, 0.5),
        UnitQuaternion::from_euler_angles(2.0, -0.3, 0.8),
        7.5,
    );
    write_result(&scan, &result, &sim, &[]);
    let o = fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&result)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("frames estimated   20 of 20"), "{}", stdout(&o));
    let metrics: serde_json::Value = read_json(&result.join("metrics.json"));
    for key in [
        "hd_rmse_mm",
        "hd_pred_to_gt_mm",
        "hd_gt_to_pred_mm",
        "chamfer_mm",
        "ate_rmse_cm",
        "auc_ate",
        "rpe_t_cm",
        "rpe_r_deg",
    ] {
        assert!(metrics[key].is_number(), "{key} missing in metrics.json");
    }
    let get = |k: &str| metrics[k].as_f64().expect("number");
    assert!(get("hd_rmse_mm") < 0.5, "{}", get("hd_rmse_mm"));
    assert!(get("auc_ate") > 9.99, "{}", get("auc_ate"));
    assert!(get("rpe_r_deg") < 0.01, "{}", get("rpe_r_deg"));

    // Frames without an estimate are failures, and the table says how many frames were estimated.
    write_result(&scan, &result, &sim, &[3, 4, 11, 19]);
    let o = fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&result)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("frames estimated   16 of 20"), "{}", stdout(&o));
    let metrics: serde_json::Value = read_json(&result.join("metrics.json"));
    let auc = metrics["auc_ate"].as_f64().expect("auc");
    assert!((auc - 8.0).abs() < 1e-3, "{auc}");
}

#[test]
fn eval_rejects_bad_results_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan");
    synth_mustard(&scan, &["--frames", "4", "--width", "64", "--height", "48", "--focal", "61"]);
    let result = dir.path().join("result");
    std::fs::create_dir_all(&result).expect("mkdir");
    let err = assert_clean_failure(&fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&result)]));
    assert!(err.contains("poses.json") && err.contains("missing"), "{err}");
    std::fs::write(result.join("poses.json"), r#"{"object_to_camera": [null, null]}"#).expect("write");
    let err = assert_clean_failure(&fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&result)]));
    assert!(err.contains("2 poses for a scan of 4 frames"), "{err}");
    std::fs::write(result.join("poses.json"), r#"{"object_to_camera": [null, null, null, null]}"#).expect("write");
    std::fs::write(result.join("mesh.ply"), "ply\nbroken").expect("write");
    let err = assert_clean_failure(&fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&result)]));
    assert!(err.contains("mesh.ply"), "{err}");
    // No estimate at all is a valid (if hopeless) result: scored, not crashed.
    std::fs::remove_file(result.join("mesh.ply")).expect("rm");
    let o = fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&result)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("frames estimated   0 of 4"), "{}", stdout(&o));
    // A scan without ground truth cannot be scored.
    std::fs::remove_dir_all(scan.join("gt")).expect("rm");
    let err = assert_clean_failure(&fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&result)]));
    assert!(err.contains("no ground truth"), "{err}");
}
