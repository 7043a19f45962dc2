//! `fmov export` (nerfstudio, COLMAP) and `fmov import` (transforms.json, COLMAP, image folder,
//! video): round trips that must give the same poses and frames, and bad input refused by name.

mod common;
use common::*;
use std::path::Path;

/// A small synthetic scan (PNG frames, masks, ground truth) in `dir`.
fn small_scan(dir: &Path) {
    synth_mustard(dir, &["--frames", "8", "--width", "160", "--height", "120", "--focal", "160", "--seed", "4"]);
}

/// `fmov export SCAN/gt --format FORMAT --scan SCAN --to TO EXTRA...`, which must succeed.
fn export_gt(scan: &Path, format: &str, to: &Path, extra: &[&str]) {
    let gt = scan.join("gt");
    let mut args = vec!["export", path_str(&gt), "--format", format, "--scan", path_str(scan), "--to", path_str(to)];
    args.extend_from_slice(extra);
    let o = fmov(&args);
    assert!(o.status.success(), "{}", stderr(&o));
}

fn poses(path: &Path) -> Vec<[[f64; 4]; 4]> {
    let v = read_json(path);
    serde_json::from_value(v["object_to_camera"].clone()).expect("4 x 4 poses")
}

fn assert_same_poses(a: &Path, b: &Path) {
    let (pa, pb) = (poses(a), poses(b));
    assert_eq!(pa.len(), pb.len());
    for (x, y) in pa.iter().zip(&pb) {
        for r in 0..4 {
            for c in 0..4 {
                assert!((x[r][c] - y[r][c]).abs() < 1e-9, "{} vs {}: {x:?} {y:?}", a.display(), b.display());
            }
        }
    }
}

/// Frames (and masks) decode to the same pixels, in the same order.
fn assert_same_images(a: &Path, b: &Path) {
    let list = |d: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(d).expect("dir").map(|e| e.expect("entry").path()).collect();
        v.sort();
        v
    };
    let (la, lb) = (list(a), list(b));
    assert_eq!(la.len(), lb.len(), "{} vs {}", a.display(), b.display());
    for (x, y) in la.iter().zip(&lb) {
        let (ix, iy) = (image::open(x).expect("image").to_rgb8(), image::open(y).expect("image").to_rgb8());
        assert!(ix == iy, "{} and {} differ", x.display(), y.display());
    }
}

fn assert_same_camera(a: &Path, b: &Path) {
    let (ca, cb) = (read_json(&a.join("camera.json")), read_json(&b.join("camera.json")));
    for key in ["width", "height", "fx", "fy", "cx", "cy"] {
        let (x, y) = (ca[key].as_f64().expect("number"), cb[key].as_f64().expect("number"));
        assert!((x - y).abs() < 1e-9, "{key}: {x} vs {y}");
    }
}

#[test]
fn nerfstudio_transforms_round_trip_gives_the_same_scan() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = tmp.path().join("scan");
    small_scan(&scan);
    let ns = tmp.path().join("ns");
    export_gt(&scan, "nerfstudio", &ns, &[]);
    let t = read_json(&ns.join("transforms.json"));
    assert_eq!(t["frames"].as_array().expect("frames").len(), 8);
    assert_eq!(t["unit"], "metre", "a scan's gt/ is metric");
    assert_eq!(t["camera_model"], "OPENCV");
    for key in ["fl_x", "fl_y", "cx", "cy", "w", "h", "k1", "k2", "p1", "p2"] {
        assert!(t[key].is_number(), "{key}");
    }
    let frame = &t["frames"][0];
    assert!(ns.join(frame["file_path"].as_str().expect("file_path")).is_file());
    assert!(ns.join(frame["mask_path"].as_str().expect("mask_path")).is_file());

    let back = tmp.path().join("back");
    let o = fmov(&["import", path_str(&ns.join("transforms.json")), "--out", path_str(&back)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_same_poses(&scan.join("gt/poses.json"), &back.join("gt/poses.json"));
    assert_same_camera(&scan, &back);
    assert_same_images(&scan.join("frames"), &back.join("frames"));
    assert_same_images(&scan.join("masks"), &back.join("masks"));
    assert!(fmov(&["check", path_str(&back)]).status.success());
}

#[test]
fn colmap_export_is_read_by_pycolmap_and_imports_back() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = tmp.path().join("scan");
    small_scan(&scan);
    let col = tmp.path().join("colmap");
    export_gt(&scan, "colmap", &col, &[]);
    let model = col.join("sparse/0");
    for f in ["cameras.txt", "images.txt", "points3D.txt"] {
        assert!(model.join(f).is_file(), "{f}");
    }
    let points = std::fs::read_to_string(model.join("points3D.txt")).expect("points");
    assert!(points.lines().filter(|l| !l.starts_with('#')).count() > 100, "the mesh's visible vertices become points");
    if let Some(python) = reference_python() {
        let summary =
            run_python_check(&python, "check_colmap.py", &[path_str(&model), path_str(&scan.join("gt/poses.json"))]);
        println!("pycolmap: {summary}");
        assert!(summary.contains("\"images\": 8"), "{summary}");
    }
    let back = tmp.path().join("back");
    let o = fmov(&["import", path_str(&col), "--out", path_str(&back)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_same_poses(&scan.join("gt/poses.json"), &back.join("gt/poses.json"));
    assert_same_camera(&scan, &back);
    assert_same_images(&scan.join("frames"), &back.join("frames"));
    assert_same_images(&scan.join("masks"), &back.join("masks"));
}

#[test]
fn a_video_of_the_frames_imports_as_the_same_scan() {
    if !ffmpeg_available() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = tmp.path().join("scan");
    small_scan(&scan);
    // Lossless (FFV1, RGB) so that decoding must give the frames back bit for bit.
    let video = tmp.path().join("scan.mkv");
    let o = std::process::Command::new("ffmpeg")
        .args(["-loglevel", "error", "-framerate", "30", "-i"])
        .arg(scan.join("frames/%06d.png"))
        .args(["-c:v", "ffv1", "-pix_fmt", "bgr0"])
        .arg(&video)
        .output()
        .expect("ffmpeg runs");
    assert!(o.status.success(), "{}", stderr(&o));
    let back = tmp.path().join("back");
    let camera = scan.join("camera.json");
    let o = fmov(&["import", path_str(&video), "--out", path_str(&back), "--camera", path_str(&camera)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_same_camera(&scan, &back);
    assert_same_images(&scan.join("frames"), &back.join("frames"));

    // --every / --max-frames pick frames 0, 3 of the 8.
    let sub = tmp.path().join("sub");
    let o = fmov(&[
        "import",
        path_str(&video),
        "--out",
        path_str(&sub),
        "--camera",
        path_str(&camera),
        "--every",
        "3",
        "--max-frames",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let frames: Vec<_> =
        (0..2).map(|i| image::open(sub.join(format!("frames/{i:06}.png"))).expect("frame").to_rgb8()).collect();
    assert!(!sub.join("frames/000002.png").exists());
    for (i, f) in [0, 3].iter().enumerate() {
        let original = image::open(scan.join(format!("frames/{f:06}.png"))).expect("frame").to_rgb8();
        assert!(frames[i] == original, "subsampled frame {i} is source frame {f}");
    }

    // Without a camera, a video has no EXIF: --fov gives an uncalibrated camera, with a warning.
    let guess = tmp.path().join("guess");
    let o = fmov(&["import", path_str(&video), "--out", path_str(&guess), "--fov", "60"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("uncalibrated"), "{}", stderr(&o));
    let err = assert_clean_failure(&fmov(&["import", path_str(&video), "--out", path_str(&tmp.path().join("no"))]));
    assert!(err.contains("--fov"), "{err}");

    // A file ffmpeg cannot read is named, with what ffmpeg said.
    let broken = tmp.path().join("broken.mp4");
    std::fs::write(&broken, b"this is not a video").expect("write");
    let err = assert_clean_failure(&fmov(&[
        "import",
        path_str(&broken),
        "--out",
        path_str(&tmp.path().join("b")),
        "--fov",
        "60",
    ]));
    assert!(err.contains("broken.mp4") && err.contains("ffmpeg"), "{err}");
}

#[test]
fn an_image_folder_imports_in_name_order() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = tmp.path().join("scan");
    small_scan(&scan);
    let back = tmp.path().join("back");
    let o = fmov(&[
        "import",
        path_str(&scan.join("frames")),
        "--out",
        path_str(&back),
        "--camera",
        path_str(&scan.join("camera.json")),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_same_images(&scan.join("frames"), &back.join("frames"));
    let err = assert_clean_failure(&fmov(&[
        "import",
        path_str(&scan.join("frames")),
        "--out",
        path_str(&tmp.path().join("x")),
    ]));
    assert!(err.contains("EXIF") && err.contains("--fov"), "{err}");
}

#[test]
fn bad_imports_name_the_file_and_the_fix() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = tmp.path().join("scan");
    small_scan(&scan);
    let col = tmp.path().join("colmap");
    export_gt(&scan, "colmap", &col, &[]);
    let out = |name: &str| tmp.path().join(name);

    // An unknown camera model.
    let cameras = col.join("sparse/0/cameras.txt");
    let original = std::fs::read_to_string(&cameras).expect("cameras");
    std::fs::write(&cameras, original.replace("PINHOLE 160 120", "OPENCV_FISHEYE 160 120")).expect("write");
    let err = assert_clean_failure(&fmov(&["import", path_str(&col), "--out", path_str(&out("a"))]));
    assert!(err.contains("cameras.txt") && err.contains("OPENCV_FISHEYE") && err.contains("PINHOLE"), "{err}");
    std::fs::write(&cameras, original).expect("restore");

    // An image the model names but the folder lacks.
    std::fs::remove_file(col.join("images/000003.png")).expect("remove");
    let err = assert_clean_failure(&fmov(&["import", path_str(&col), "--out", path_str(&out("b"))]));
    assert!(err.contains("000003.png") && err.contains("--images"), "{err}");

    // transforms.json with a missing image, and one that is not JSON.
    let ns = tmp.path().join("ns");
    export_gt(&scan, "nerfstudio", &ns, &[]);
    std::fs::remove_file(ns.join("images/000005.png")).expect("remove");
    let err = assert_clean_failure(&fmov(&["import", path_str(&ns), "--out", path_str(&out("c"))]));
    assert!(err.contains("transforms.json") && err.contains("000005"), "{err}");
    std::fs::write(ns.join("transforms.json"), "{ not json").expect("write");
    let err = assert_clean_failure(&fmov(&["import", path_str(&ns), "--out", path_str(&out("d"))]));
    assert!(err.contains("transforms.json"), "{err}");

    // Nothing there at all; an existing scan is not overwritten without --force.
    let err = assert_clean_failure(&fmov(&["import", path_str(&out("nowhere")), "--out", path_str(&out("e"))]));
    assert!(err.contains("nowhere"), "{err}");
    let err = assert_clean_failure(&fmov(&[
        "import",
        path_str(&scan.join("frames")),
        "--out",
        path_str(&scan),
        "--fov",
        "60",
    ]));
    assert!(err.contains("already holds a scan"), "{err}");
}

#[test]
fn object_size_scales_an_export_to_metres() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = tmp.path().join("scan");
    small_scan(&scan);
    let ns = tmp.path().join("ns");
    // The mustard's longest side is about 0.19 m; say it is 380 mm: every translation doubles.
    let (lo, hi) = {
        let m = fmov_core::mesh::TriMesh::load(&scan.join("gt/mesh.ply")).expect("mesh");
        m.bounds()
    };
    let longest = (hi - lo).amax();
    let size = format!("{}", 2000.0 * longest);
    export_gt(&scan, "nerfstudio", &ns, &["--object-size", &size]);
    let t = read_json(&ns.join("transforms.json"));
    assert_eq!(t["unit"], "metre");
    let gt = poses(&scan.join("gt/poses.json"));
    let m: [[f64; 4]; 4] = serde_json::from_value(t["frames"][0]["transform_matrix"].clone()).expect("matrix");
    let centre = |p: &[[f64; 4]; 4]| {
        let (r, t) = (|i: usize, j: usize| p[i][j], [p[0][3], p[1][3], p[2][3]]);
        (0..3).map(|j| -(0..3).map(|i| r(i, j) * t[i]).sum::<f64>()).collect::<Vec<_>>()
    };
    let c = centre(&gt[0]);
    for k in 0..3 {
        assert!((m[k][3] - 2.0 * c[k]).abs() < 1e-9, "camera centre scaled by 2: {} vs {}", m[k][3], 2.0 * c[k]);
    }
    let gt = scan.join("gt");
    let err = assert_clean_failure(&fmov(&[
        "export",
        path_str(&gt),
        "--format",
        "colmap",
        "--scan",
        path_str(&scan),
        "--to",
        path_str(&ns),
        "--object-size",
        "0",
    ]));
    assert!(err.contains("--object-size") && err.contains("positive"), "{err}");
}
