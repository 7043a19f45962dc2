//! Synthetic scans: deterministic per seed, valid, and moving as a person scanning moves the object.

mod common;

use fmov_core::mesh::TriMesh;
use fmov_core::scan::Scan;
use fmov_core::synth::{SynthError, SynthOptions, synthesize};

fn soup_can() -> TriMesh {
    common::bundled_mesh("005_tomato_soup_can")
}

fn small(seed: u64) -> SynthOptions {
    SynthOptions {
        frames: 12,
        seed,
        width: 160,
        height: 120,
        focal: 154.0,
        occluder: true,
        moving_camera: true,
        ..Default::default()
    }
}

#[test]
fn same_seed_same_scan_other_seed_other_scan() {
    let mesh = soup_can();
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().expect("tempdir")).collect();
    for (dir, seed) in dirs.iter().zip([5, 5, 6]) {
        synthesize(&mesh, &small(seed), dir.path(), false, &|_| {}).expect("synth");
    }
    let read = |d: &tempfile::TempDir, f: &str| std::fs::read(d.path().join(f)).expect("read");
    for f in ["frames/000000.png", "frames/000011.png", "masks/000007.png", "gt/poses.json"] {
        assert_eq!(read(&dirs[0], f), read(&dirs[1], f), "{f} differs for the same seed");
        assert_ne!(read(&dirs[0], f), read(&dirs[2], f), "{f} equal for another seed");
    }
}

#[test]
fn frames_rendered_in_memory_are_the_scans_frames() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mesh, options) = (soup_can(), small(4));
    synthesize(&mesh, &options, dir.path(), false, &|_| {}).expect("synth");
    let scan = Scan::open(dir.path()).expect("open");
    let rendered = fmov_core::synth::render_frames(&mesh, &options, &[0, 7, 40]).expect("render");
    // Frame 40 is past the scan's end: left out.
    assert_eq!(rendered.len(), 2);
    for ((image, mask), i) in rendered.iter().zip([0, 7]) {
        assert!(*image == scan.load_frame(i).expect("frame"), "frame {i} differs");
        assert!(*mask == scan.load_mask(i).expect("mask").expect("present"), "mask {i} differs");
    }
}

#[test]
fn scan_is_valid_and_turns_a_full_turn() {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = SynthOptions { frames: 40, ..small(3) };
    let summary = synthesize(&soup_can(), &options, dir.path(), false, &|_| {}).expect("synth");
    let scan = Scan::open(dir.path()).expect("open");
    let report = scan.validate().expect("valid");
    assert_eq!((report.frames, report.masks, report.width), (40, 40, 160));
    assert!(report.gt_poses && report.gt_mesh);
    assert!(summary.mask_areas.iter().all(|&a| a > 0), "object visible in every frame: {:?}", summary.mask_areas);
    let poses = scan.gt_poses().expect("poses").expect("present");
    let total: f64 = poses.windows(2).map(|p| p[0].rotation.angle_to(&p[1].rotation).to_degrees()).sum();
    assert!(total >= 360.0, "turned {total} degrees");
}

#[test]
fn refuses_bad_options_and_existing_scans() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mesh = soup_can();
    let zero = SynthOptions { frames: 0, ..small(1) };
    assert!(matches!(synthesize(&mesh, &zero, dir.path(), false, &|_| {}), Err(SynthError::InvalidOptions { .. })));
    for bad in [
        SynthOptions { speed_variation: 1.0, ..small(1) },
        SynthOptions { speed_variation: -0.1, ..small(1) },
        SynthOptions { turn_degrees: Some(0.0), ..small(1) },
        SynthOptions { turn_degrees: Some(f64::NAN), ..small(1) },
    ] {
        let err = synthesize(&mesh, &bad, dir.path(), false, &|_| {}).expect_err("invalid motion");
        assert!(matches!(err, SynthError::InvalidOptions { .. }), "{err}");
    }
    synthesize(&mesh, &small(1), dir.path(), false, &|_| {}).expect("first");
    let err = synthesize(&mesh, &small(1), dir.path(), false, &|_| {}).expect_err("second must not overwrite");
    assert!(err.to_string().contains("already holds a scan"), "{err}");
    synthesize(&mesh, &small(2), dir.path(), true, &|_| {}).expect("overwrite allowed");
    // A mesh collapsed to a point cannot be framed.
    let point = mesh.transformed(|_| nalgebra::Point3::origin());
    let other = tempfile::tempdir().expect("tempdir");
    assert!(matches!(
        synthesize(&point, &small(1), other.path(), false, &|_| {}),
        Err(SynthError::DegenerateMesh { .. })
    ));
}
