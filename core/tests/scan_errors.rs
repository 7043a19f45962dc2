//! Every kind of bad scan gets an error that names the file and the problem.

use fmov_core::camera::{Camera, Intrinsics};
use fmov_core::scan::{Scan, ScanError, ScanWriter};
use image::{GrayImage, Luma, RgbImage};
use nalgebra::Isometry3;
use std::path::Path;

const W: u32 = 32;
const H: u32 = 24;

/// A valid 3-frame scan with masks and ground truth.
fn valid_scan(root: &Path) {
    let camera = Camera::pinhole(Intrinsics { width: W, height: H, fx: 30.0, fy: 30.0, cx: 15.5, cy: 11.5 });
    let w = ScanWriter::create(root, &camera, false).expect("create");
    for i in 0..3 {
        w.write_frame(i, &RgbImage::from_pixel(W, H, image::Rgb([10, 20, 30]))).expect("frame");
        let mut mask = GrayImage::new(W, H);
        mask.put_pixel(10, 10, Luma([255]));
        w.write_mask(i, &mask).expect("mask");
    }
    let mesh = fmov_core::mesh::TriMesh {
        positions: vec![[0.0, 0.0, 0.0].into(), [0.1, 0.0, 0.0].into(), [0.0, 0.1, 0.0].into()],
        triangles: vec![[0, 1, 2]],
        ..Default::default()
    };
    w.write_gt(&[Isometry3::identity(); 3], &mesh).expect("gt");
}

fn open_and_validate(root: &Path) -> Result<(), ScanError> {
    Scan::open(root)?.validate().map(|_| ())
}

/// Breaks a fresh valid scan with `damage` and returns the error message.
fn error_after(damage: impl FnOnce(&Path)) -> String {
    let dir = tempfile::tempdir().expect("tempdir");
    valid_scan(dir.path());
    open_and_validate(dir.path()).expect("the undamaged scan is valid");
    damage(dir.path());
    let err = open_and_validate(dir.path()).expect_err("damaged scan must be rejected");
    err.to_string()
}

#[test]
fn missing_camera_json() {
    let msg = error_after(|r| std::fs::remove_file(r.join("camera.json")).expect("rm"));
    assert!(msg.contains("camera.json") && msg.contains("missing"), "{msg}");
}

#[test]
fn invalid_camera_json() {
    let msg = error_after(|r| std::fs::write(r.join("camera.json"), "{\"width\": 32}").expect("write"));
    assert!(msg.contains("camera.json") && msg.contains("invalid camera"), "{msg}");
    let msg = error_after(|r| {
        std::fs::write(r.join("camera.json"), r#"{"width": 32, "height": 24, "fx": -1, "fy": 30, "cx": 1, "cy": 1}"#)
            .expect("write")
    });
    assert!(msg.contains("fx"), "{msg}");
}

#[test]
fn frame_of_the_wrong_size() {
    let msg = error_after(|r| RgbImage::new(W + 1, H).save(r.join("frames/000001.png")).expect("save"));
    assert!(msg.contains("000001.png") && msg.contains("33 x 24") && msg.contains("32 x 24"), "{msg}");
}

#[test]
fn truncated_frame() {
    let msg = error_after(|r| {
        let path = r.join("frames/000002.png");
        let bytes = std::fs::read(&path).expect("read");
        std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("write");
    });
    assert!(msg.contains("000002.png") && msg.contains("corrupt or truncated"), "{msg}");
}

#[test]
fn unreadable_frame() {
    let msg = error_after(|r| std::fs::write(r.join("frames/000000.png"), b"not an image").expect("write"));
    assert!(msg.contains("000000.png"), "{msg}");
}

#[test]
fn mask_without_a_frame() {
    let msg = error_after(|r| GrayImage::new(W, H).save(r.join("masks/000007.png")).expect("save"));
    assert!(msg.contains("000007.png") && msg.contains("mask without a frame"), "{msg}");
}

#[test]
fn mask_that_is_not_grey() {
    let msg = error_after(|r| RgbImage::new(W, H).save(r.join("masks/000001.png")).expect("save"));
    assert!(msg.contains("000001.png") && msg.contains("8-bit greyscale"), "{msg}");
}

#[test]
fn mask_of_the_wrong_size() {
    let msg = error_after(|r| GrayImage::new(W, H - 2).save(r.join("masks/000000.png")).expect("save"));
    assert!(msg.contains("masks/000000.png") && msg.contains("32 x 22"), "{msg}");
}

#[test]
fn no_frames() {
    let msg = error_after(|r| {
        for i in 0..3 {
            std::fs::remove_file(r.join(format!("frames/{i:06}.png"))).expect("rm");
        }
        std::fs::remove_dir_all(r.join("masks")).expect("rm");
    });
    assert!(msg.contains("frames") && msg.contains("no .png or .jpg"), "{msg}");
    let msg = error_after(|r| std::fs::remove_dir_all(r.join("frames")).expect("rm"));
    assert!(msg.contains("frames") && msg.contains("missing"), "{msg}");
}

fn write_poses(root: &Path, json: &str) {
    std::fs::write(root.join("gt/poses.json"), json).expect("write");
}

const I: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,0.5],[0,0,0,1]]";

#[test]
fn non_finite_pose() {
    // JSON has no NaN, but Python's json module writes it.
    let msg = error_after(|r| {
        write_poses(r, &format!("{{\"object_to_camera\": [{I}, [[1,0,0,NaN],[0,1,0,0],[0,0,1,0.5],[0,0,0,1]], {I}]}}"))
    });
    assert!(msg.contains("poses.json") && msg.contains("non-finite") && msg.contains("line 1"), "{msg}");
}

#[test]
fn non_rigid_pose() {
    let msg = error_after(|r| {
        write_poses(r, &format!("{{\"object_to_camera\": [{I}, {I}, [[2,0,0,0],[0,1,0,0],[0,0,1,0.5],[0,0,0,1]]]}}"))
    });
    assert!(msg.contains("poses.json") && msg.contains("frame 2") && msg.contains("not a rigid motion"), "{msg}");
    let msg = error_after(|r| {
        write_poses(r, &format!("{{\"object_to_camera\": [[[-1,0,0,0],[0,1,0,0],[0,0,1,0.5],[0,0,0,1]], {I}, {I}]}}"))
    });
    assert!(msg.contains("frame 0") && msg.contains("reflection"), "{msg}");
}

#[test]
fn wrong_number_of_poses_or_missing_pose() {
    let msg = error_after(|r| write_poses(r, &format!("{{\"object_to_camera\": [{I}, {I}]}}")));
    assert!(msg.contains("2 poses for 3 frames"), "{msg}");
    let msg = error_after(|r| write_poses(r, &format!("{{\"object_to_camera\": [{I}, null, {I}]}}")));
    assert!(msg.contains("frame 1") && msg.contains("null"), "{msg}");
    let msg = error_after(|r| write_poses(r, "{\"poses\": []}"));
    assert!(msg.contains("poses.json") && msg.contains("cannot parse"), "{msg}");
}

#[test]
fn corrupt_ground_truth_mesh() {
    let msg = error_after(|r| {
        std::fs::write(r.join("gt/mesh.ply"), "ply\nformat ascii 1.0\nelement vertex 2\n").expect("write")
    });
    assert!(msg.contains("mesh.ply"), "{msg}");
}

#[test]
fn empty_mask_is_valid_and_reported() {
    let dir = tempfile::tempdir().expect("tempdir");
    valid_scan(dir.path());
    GrayImage::new(W, H).save(dir.path().join("masks/000001.png")).expect("save");
    let report = Scan::open(dir.path()).expect("open").validate().expect("valid");
    assert_eq!(report.empty_mask_frames(), vec![1]);
    assert_eq!(report.per_frame[0].mask_area, Some(1));
    assert!(report.gt_poses && report.gt_mesh && report.masks == 3);
}

#[test]
fn writer_refuses_to_replace_a_scan() {
    let dir = tempfile::tempdir().expect("tempdir");
    valid_scan(dir.path());
    let camera = Camera::pinhole(Intrinsics::ho3d_like(W, H));
    let err = ScanWriter::create(dir.path(), &camera, false).expect_err("must not overwrite");
    assert!(err.to_string().contains("already holds a scan"), "{err}");
}
