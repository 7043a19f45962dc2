//! `fmov synth` + `fmov check` end to end, and the masks checked against an independent projection of
//! the ground-truth mesh by the ground-truth poses.

mod common;
use common::*;
use fmov_core::camera::Camera;
use fmov_core::mesh::TriMesh;
use fmov_core::scan::Scan;
use rand::SeedableRng;
use std::time::Instant;

/// Pixels hit by dense surface samples of the GT mesh projected with the GT pose: the object's full
/// silhouette, computed without the rasteriser.
fn projected_silhouette(
    pose: &nalgebra::Isometry3<f64>,
    camera: &Camera,
    samples: &[nalgebra::Point3<f64>],
) -> Vec<bool> {
    let k = camera.intrinsics;
    let mut sil = vec![false; (k.width * k.height) as usize];
    for p in samples {
        if let Some(px) = camera.project(&pose.transform_point(p)) {
            let (x, y) = (px.x.round(), px.y.round());
            if x >= 0.0 && y >= 0.0 && x < f64::from(k.width) && y < f64::from(k.height) {
                sil[(y as u32 * k.width + x as u32) as usize] = true;
            }
        }
    }
    sil
}

struct Agreement {
    /// Fraction of mask pixels inside the projected silhouette.
    precision: f64,
    /// Fraction of silhouette pixels covered by the mask (within one pixel).
    recall: f64,
}

fn mask_agreement(scan: &Scan) -> Vec<Agreement> {
    let mesh = TriMesh::load(&scan.gt_mesh_path().expect("gt mesh")).expect("mesh");
    let poses = scan.gt_poses().expect("poses").expect("present");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let samples = mesh.sample_surface(400_000, &mut rng);
    (0..scan.len())
        .map(|i| {
            let sil = projected_silhouette(&poses[i], &scan.camera, &samples);
            let mask = scan.load_mask(i).expect("mask").expect("present");
            let (w, h) = (mask.width() as i64, mask.height() as i64);
            let m: Vec<bool> = mask.pixels().map(|p| p.0[0] > 127).collect();
            // Samples splat into the pixels their triangles touch, the rasteriser fills the pixels whose
            // centres they cover: the two differ by at most a one-pixel ring at the boundary.
            let near_mask = |i: usize| {
                let (x, y) = ((i as i64) % w, (i as i64) / w);
                (-1..=1).any(|dy| {
                    (-1..=1).any(|dx| {
                        let (u, v) = (x + dx, y + dy);
                        u >= 0 && v >= 0 && u < w && v < h && m[(v * w + u) as usize]
                    })
                })
            };
            let mask_n = m.iter().filter(|v| **v).count() as f64;
            let sil_n = sil.iter().filter(|v| **v).count() as f64;
            let inside = m.iter().zip(&sil).filter(|(a, b)| **a && **b).count() as f64;
            let covered = sil.iter().enumerate().filter(|(i, s)| **s && near_mask(*i)).count() as f64;
            Agreement { precision: inside / mask_n.max(1.0), recall: covered / sil_n.max(1.0) }
        })
        .collect()
}

/// The acceptance run: 100 frames, occluder and moving camera, in under 20 s, valid, and the
/// masks are the visible part of the projected ground truth.
#[test]
fn synth_full_scan_is_fast_valid_and_consistent_with_ground_truth() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("s");
    let start = Instant::now();
    synth_mustard(&out, &["--frames", "100", "--seed", "1", "--occluder", "--moving-camera"]);
    let seconds = start.elapsed().as_secs_f64();
    assert!(seconds < 20.0, "took {seconds:.1} s");
    let check = fmov(&["check", path_str(&out)]);
    assert!(check.status.success(), "{}", stderr(&check));
    let text = stdout(&check);
    for expected in
        ["frames        100", "640 x 480", "fx 614.00", "masks         100 of 100", "poses: yes, mesh: yes", "valid"]
    {
        assert!(text.contains(expected), "`{expected}` not in:\n{text}");
    }

    let scan = Scan::open(&out).expect("open");
    let agreement = mask_agreement(&scan);
    let worst_precision = agreement.iter().map(|a| a.precision).fold(1.0, f64::min);
    let mean_recall = agreement.iter().map(|a| a.recall).sum::<f64>() / agreement.len() as f64;
    println!("mask precision (worst) {worst_precision:.4}, recall (mean) {mean_recall:.3}");
    // Every mask pixel is the object (hands are excluded, never added) ...
    assert!(worst_precision > 0.99, "{worst_precision}");
    // ... and the hands hide part of it, but not most of it.
    assert!(mean_recall > 0.6 && mean_recall < 0.99, "{mean_recall}");
}

/// Without occluders the mask is the whole projected silhouette.
#[test]
fn masks_without_occluder_match_the_projected_silhouette() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("s");
    synth_mustard(&out, &["--frames", "8", "--seed", "4", "--moving-camera"]);
    let scan = Scan::open(&out).expect("open");
    for (i, a) in mask_agreement(&scan).iter().enumerate() {
        let iou = 1.0 / (1.0 / a.precision + 1.0 / a.recall - 1.0);
        assert!(iou > 0.995, "frame {i}: IoU {iou:.4} (precision {:.4}, recall {:.4})", a.precision, a.recall);
    }
}

#[test]
fn synth_rejects_bad_input_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("s");
    let err = assert_clean_failure(&fmov(&["synth", "/nonexistent/mesh.obj", "--out", path_str(&out)]));
    assert!(err.contains("/nonexistent/mesh.obj"), "{err}");
    let bad = dir.path().join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nf 1 2 3\n").expect("write");
    let err = assert_clean_failure(&fmov(&["synth", path_str(&bad), "--out", path_str(&out)]));
    assert!(err.contains("bad.obj"), "{err}");
    let err =
        assert_clean_failure(&fmov(&["synth", path_str(&mustard_obj()), "--out", path_str(&out), "--frames", "0"]));
    assert!(err.contains("frames"), "{err}");
    let err =
        assert_clean_failure(&fmov(&["synth", path_str(&mustard_obj()), "--out", path_str(&out), "--width", "100000"]));
    assert!(err.contains("100000 x 480"), "{err}");
    synth_mustard(&out, &["--frames", "2", "--width", "64", "--height", "48", "--focal", "61"]);
    let err =
        assert_clean_failure(&fmov(&["synth", path_str(&mustard_obj()), "--out", path_str(&out), "--frames", "2"]));
    assert!(err.contains("already holds a scan"), "{err}");
}

#[test]
fn check_rejects_bad_scans_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let err = assert_clean_failure(&fmov(&["check", path_str(&dir.path().join("nope"))]));
    assert!(err.contains("not a folder"), "{err}");
    let err = assert_clean_failure(&fmov(&["check", path_str(dir.path())]));
    assert!(err.contains("camera.json"), "{err}");
    let out = dir.path().join("s");
    synth_mustard(&out, &["--frames", "3", "--width", "64", "--height", "48", "--focal", "61"]);
    std::fs::write(out.join("frames/000001.png"), b"garbage").expect("write");
    let err = assert_clean_failure(&fmov(&["check", path_str(&out)]));
    assert!(err.contains("000001.png"), "{err}");
}

/// `fmov check SCAN | head -0`: standard output is a pipe whose reader has gone. The command ends
/// quietly with success, as Unix tools do, rather than panicking on the first line it prints.
#[test]
fn output_to_a_closed_pipe_ends_quietly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("s");
    synth_mustard(&out, &["--frames", "3", "--width", "64", "--height", "48", "--focal", "61"]);
    let (reader, writer) = std::io::pipe().expect("pipe");
    drop(reader); // closed before the command starts: its first write fails, deterministically
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_fmov"))
        .args(["check", path_str(&out)])
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .expect("the fmov binary runs");
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{err}");
    assert!(o.status.success(), "status {:?}: {err}", o.status);
}

#[test]
fn synth_renders_a_textured_glb() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("s");
    let glb = assets().join("fixtures/gltf/box.glb");
    let o = fmov(&[
        "synth",
        path_str(&glb),
        "--out",
        path_str(&out),
        "--frames",
        "3",
        "--width",
        "160",
        "--height",
        "120",
        "--focal",
        "154",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let frame = image::open(out.join("frames/000000.png")).expect("frame").to_rgb8();
    let mask = image::open(out.join("masks/000000.png")).expect("mask").to_luma8();
    // The box's checker texture (yellow and blue squares) is what fills the mask.
    let object: Vec<[u8; 3]> =
        frame.pixels().zip(mask.pixels()).filter(|(_, m)| m.0[0] > 127).map(|(p, _)| p.0).collect();
    assert!(object.len() > 500, "{} object pixels", object.len());
    let yellow = object
        .iter()
        .filter(|p| i32::from(p[0]) > i32::from(p[2]) + 40 && i32::from(p[1]) > i32::from(p[2]) + 40)
        .count();
    let blue = object.iter().filter(|p| i32::from(p[2]) > i32::from(p[0]) + 40).count();
    assert!(yellow > object.len() / 5 && blue > object.len() / 5, "yellow {yellow}, blue {blue} of {}", object.len());
    assert!(fmov(&["check", path_str(&out)]).status.success());
}
