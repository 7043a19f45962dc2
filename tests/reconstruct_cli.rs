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

/// The first `keep` frames of a 100-frame soup-can scan (4 degrees per frame, as a hand turns an
/// object; a short synthetic scan would turn 400 degrees in fewer, larger steps).
fn can_scan_head(dir: &std::path::Path, keep: usize) -> std::path::PathBuf {
    let scan = dir.join("can");
    let mesh = assets().join("ycb/005_tomato_soup_can/mesh.obj");
    let o = fmov(&["synth", path_str(&mesh), "--out", path_str(&scan), "--frames", "100", "--seed", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for i in keep..100 {
        for folder in ["frames", "masks"] {
            std::fs::remove_file(scan.join(format!("{folder}/{i:06}.png"))).expect("remove a frame");
        }
    }
    let poses_path = scan.join("gt/poses.json");
    let mut poses: serde_json::Value = read_json(&poses_path);
    if let Some(list) = poses["object_to_camera"].as_array_mut() {
        list.truncate(keep);
    }
    std::fs::write(&poses_path, poses.to_string()).expect("write poses");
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

/// The method end to end without any pose input: masks and frames in, mesh and trajectory out,
/// scored against the ground truth the run never saw.
#[test]
fn pose_free_reconstruction_recovers_the_trajectory_and_shape() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = can_scan_head(dir.path(), 40);
    let out = dir.path().join("out");
    // The can's real size (its longest side) makes the result metric.
    let gt_mesh = fmov_core::mesh::TriMesh::load(&scan.join("gt/mesh.ply")).expect("gt mesh");
    let (lo, hi) = gt_mesh.bounds();
    let size_mm = format!("{:.3}", 1000.0 * (hi - lo).amax());
    let trace = dir.path().join("trace.jsonl");
    let o = fmov(&[
        "reconstruct",
        path_str(&scan),
        "--out",
        path_str(&out),
        "--preset",
        "fast",
        "--object-size",
        &size_mm,
        "--trace-poses",
        path_str(&trace),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // One line per frame as it joined, holding every frame added by then.
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&trace)
        .expect("trace")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(lines.len(), 40);
    for (i, line) in lines.iter().enumerate() {
        let poses = line["poses"].as_array().expect("poses");
        assert_eq!((line["added"].as_u64(), poses.len()), (Some(i as u64 + 1), i + 1));
        assert_eq!(poses[i][1].as_array().map(Vec::len), Some(9), "a 3 x 3 rotation");
    }
    for f in ["mesh.glb", "mesh.ply", "mesh_textured.glb", "poses.json", "virtual_poses.json", "report.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(out.join("matches.json").is_file(), "the matches are computed and kept with the result");
    assert!(!scan.join("matches.json").exists(), "the scan folder is left as it was");
    let report: serde_json::Value = read_json(&out.join("report.json"));
    let phases: Vec<&str> =
        report["phases"].as_array().expect("phases").iter().filter_map(|p| p["phase"].as_str()).collect();
    for p in
        ["progressive training", "virtual to real", "global refinement", "bundle adjustment", "surface fit", "meshing"]
    {
        assert!(phases.contains(&p), "phase {p} missing from {phases:?}");
    }
    // One entry per phase: the two adjustments and their two surface fits are one phase each.
    let mut unique = phases.clone();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), phases.len(), "a phase listed twice in {phases:?}");
    let virtual_poses: serde_json::Value = read_json(&out.join("virtual_poses.json"));
    assert_eq!(virtual_poses["frames"].as_array().map(Vec::len), Some(40));
    // Measured (release, AMD EPYC): auc_ate 9.73, rpe_r 0.18 deg, hd_rmse 1.23 mm with the bundle
    // adjustment and the surface fitted afresh to its poses (9.72, 0.18, 1.37 mm before them; 9.56,
    // 0.27, 1.61 mm in 18b2513, one rotation solve in the refinement instead of three; 8.95, 0.60,
    // 1.74 mm before the 0.3 initial sphere and the second rotation solve; 8.07, 1.05, 2.09 mm before
    // `pose_graph`).
    const AUC_MIN: f64 = 8.5;
    const RPE_R_MAX: f64 = 0.6;
    const HD_MAX: f64 = 2.5;
    let o = fmov(&["eval", "--scan", path_str(&scan), "--result", path_str(&out), "--samples", "30000"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = read_json(&out.join("metrics.json"));
    let (auc, rpe_r, hd) = (
        m["auc_ate"].as_f64().expect("auc"),
        m["rpe_r_deg"].as_f64().expect("rpe"),
        m["hd_rmse_mm"].as_f64().expect("hd"),
    );
    println!("auc_ate {auc:.2}, rpe_r {rpe_r:.2} deg, hd_rmse {hd:.2} mm");
    assert!(auc > AUC_MIN && rpe_r < RPE_R_MAX && hd < HD_MAX, "auc {auc}, rpe_r {rpe_r}, hd {hd}");
    assert!(report["lost_frames"].as_array().is_some_and(Vec::is_empty), "{}", report["lost_frames"]);
    assert_eq!(report["blurred_surface"], false, "final sharpness {}", report["final"]["inv_s"]);
    assert_eq!(report["unit"], "metre");
    assert_eq!(read_json(&out.join("poses.json"))["unit"], "metre");
    let mesh = fmov_core::mesh::TriMesh::load(&out.join("mesh.ply")).expect("mesh");
    let (lo, hi) = mesh.bounds();
    let longest_mm = 1000.0 * (hi - lo).amax();
    let wanted: f64 = size_mm.parse().expect("number");
    assert!((longest_mm - wanted).abs() < 1e-3, "mesh longest side {longest_mm} mm, asked for {wanted} mm");
}

/// A scan the method cannot follow (its frames shuffled, so the object jumps tens of degrees between
/// neighbours) ends with the frames that lost track named, not a silent bad mesh.
#[test]
fn a_scan_that_cannot_be_tracked_is_diagnosed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = can_scan_head(dir.path(), 20);
    let order = [0, 10, 3, 17, 6, 13, 1, 19, 8, 15, 4, 11, 2, 18, 7, 14, 5, 12, 9, 16];
    for folder in ["frames", "masks"] {
        let from = scan.join(folder);
        let to = dir.path().join(format!("shuffled_{folder}"));
        std::fs::create_dir_all(&to).expect("mkdir");
        for (new, old) in order.iter().enumerate() {
            std::fs::rename(from.join(format!("{old:06}.png")), to.join(format!("{new:06}.png"))).expect("mv");
        }
        std::fs::remove_dir(&from).expect("rmdir");
        std::fs::rename(&to, &from).expect("mv dir");
    }
    let out = dir.path().join("out");
    let o = fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out), "--preset", "fast"]);
    let err = stderr(&o);
    assert!(err.contains("lost track"), "{err}");
    // Frames that disagree on the shape leave the refined surface soft, and the command says so.
    assert!(err.contains("surface stayed blurred"), "{err}");
    let report: serde_json::Value = read_json(&out.join("report.json"));
    let lost = report["lost_frames"].as_array().map_or(0, Vec::len);
    assert!(lost >= 4, "only {lost} frames reported lost");
    assert_eq!(report["blurred_surface"], true, "final sharpness {}", report["final"]["inv_s"]);
    // Without --object-size a monocular result has no scale, and its files say so.
    assert_eq!(report["unit"], "arbitrary");
    assert_eq!(read_json(&out.join("poses.json"))["unit"], "arbitrary");
    // More than a fifth lost: the command fails, and says why.
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains("the reconstruction failed"), "{err}");
    // With fewer steps a frame than fast turns need, it says how to give them more.
    assert!(err.contains("--steps 80"), "{err}");
    assert!(err.contains("--progressive-adjust"), "{err}");
}

#[test]
fn reconstruct_rejects_bad_input_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = small_scan(dir.path(), &[]);
    let out = dir.path().join("out");
    std::fs::rename(scan.join("masks"), dir.path().join("masks_away")).expect("mv");
    // Pose-free (the default) needs masks too.
    let err = assert_clean_failure(&fmov(&["reconstruct", path_str(&scan), "--out", path_str(&out)]));
    assert!(err.contains("no masks"), "{err}");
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
