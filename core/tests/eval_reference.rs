//! `fmov eval`'s metrics against an independent reference (numpy + Open3D, made by
//! `assets/fixtures/eval/make_reference.py`), and their invariance to the frame and scale of a result.

mod common;

use fmov_core::eval::{EvalOptions, evaluate};
use fmov_core::mesh::TriMesh;
use fmov_core::scan::{read_complete_poses, read_poses};
use nalgebra::{Isometry3, Similarity3, Translation3, UnitQuaternion, Vector3};
use std::path::PathBuf;

fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets")
}

fn mustard() -> TriMesh {
    common::bundled_mesh("006_mustard_bottle")
}

#[test]
fn metrics_agree_with_the_independent_reference() {
    let dir = assets().join("fixtures/eval");
    let reference: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("reference.json")).expect("reference")).expect("json");
    let gt_poses = read_complete_poses(&dir.join("gt_poses.json"), 40).expect("gt poses");
    let pred_poses = read_poses(&dir.join("pred_poses.json")).expect("pred poses");
    let pred_mesh = TriMesh::load(&dir.join("pred_mesh.ply")).expect("pred mesh");
    let m = evaluate(&gt_poses, Some(&mustard()), &pred_poses, Some(&pred_mesh), &EvalOptions::default());

    assert_eq!(m.frames_estimated, 38);
    assert_eq!(m.frames_total, 40);
    let figures = [
        ("hd_rmse_mm", m.hd_rmse_mm),
        ("hd_pred_to_gt_mm", m.hd_pred_to_gt_mm),
        ("hd_gt_to_pred_mm", m.hd_gt_to_pred_mm),
        ("chamfer_mm", m.chamfer_mm),
        ("ate_rmse_cm", m.ate_rmse_cm),
        ("auc_ate", Some(m.auc_ate)),
        ("rpe_t_cm", m.rpe_t_cm),
        ("rpe_r_deg", m.rpe_r_deg),
        ("icp_scale", m.icp_scale),
    ];
    for (key, ours) in figures {
        let ours = ours.unwrap_or_else(|| panic!("{key} missing"));
        let theirs = reference[key].as_f64().unwrap_or_else(|| panic!("{key} not in reference"));
        let rel = (ours - theirs).abs() / theirs.abs();
        println!("{key:18} fmov {ours:10.5}  reference {theirs:10.5}  ({:.2} %)", rel * 100.0);
        assert!(rel < 0.05, "{key}: fmov {ours} vs reference {theirs}");
    }
}

/// A result that is the ground truth seen through any similarity scores perfectly.
#[test]
fn ground_truth_under_a_similarity_scores_perfectly() {
    let gt_mesh = mustard();
    let gt_poses: Vec<Isometry3<f64>> = (0..60)
        .map(|k| {
            let k = f64::from(k);
            Isometry3::from_parts(
                Translation3::new(0.04 * (0.1 * k).sin(), 0.03 * (0.07 * k).cos(), 0.55 + 0.03 * (0.05 * k).sin()),
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), (5.0 * k).to_radians())
                    * UnitQuaternion::from_euler_angles(0.3, 0.0, 0.1 * (0.1 * k).sin()),
            )
        })
        .collect();
    for (scale, seed) in [(3.7, 0.4), (0.02, -1.3), (1.0, 2.2)] {
        let sim = Similarity3::from_parts(
            Translation3::new(seed, -0.5, 1.5),
            UnitQuaternion::from_euler_angles(seed, 0.9, -seed),
            scale,
        );
        let pred_mesh = gt_mesh.transformed(|p| sim.transform_point(p));
        // Object-to-camera in the result's frame, camera coordinates in the result's units.
        let pred_poses: Vec<Option<Isometry3<f64>>> = gt_poses
            .iter()
            .map(|g| {
                let rotation = g.rotation * sim.isometry.rotation.inverse();
                let translation = g.translation.vector * scale - rotation * sim.isometry.translation.vector;
                Some(Isometry3::from_parts(Translation3::from(translation), rotation))
            })
            .collect();
        let m = evaluate(&gt_poses, Some(&gt_mesh), &pred_poses, Some(&pred_mesh), &EvalOptions::default());
        let hd = m.hd_rmse_mm.expect("hd");
        let rpe_r = m.rpe_r_deg.expect("rpe");
        assert!(hd < 0.5, "scale {scale}: hd_rmse {hd} mm");
        assert!(m.auc_ate > 9.99, "scale {scale}: auc {}", m.auc_ate);
        assert!(rpe_r < 0.01, "scale {scale}: rpe_r {rpe_r}");
        assert!(m.rpe_t_cm.expect("rpe") < 0.01);

        // Frames without an estimate are failures: with 6 of 60 missing, AUC drops to 9.
        let mut partial = pred_poses.clone();
        for k in (0..60).step_by(10) {
            partial[k] = None;
        }
        let m = evaluate(&gt_poses, Some(&gt_mesh), &partial, Some(&pred_mesh), &EvalOptions::default());
        assert_eq!(m.frames_estimated, 54);
        assert!((m.auc_ate - 9.0).abs() < 1e-3, "auc with failures {}", m.auc_ate);
    }
}
