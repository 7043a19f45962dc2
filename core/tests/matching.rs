//! The built-in matcher against ground truth: matches on a synthetic hand-held scan land where the
//! true pose and mesh put them, and there are enough of them.

mod common;

use common::{bundled_mesh, first_frames, synthetic_scan};
use fmov_core::matching::builtin::BuiltinMatcher;
use fmov_core::matching::{MATCHES_FILE, MatchConfig, MatchSet, match_scan};
use fmov_core::synth::SynthOptions;
use fmov_core::synth::raster::{GBuffer, rasterise};
use nalgebra::{Point2, Point3};
use std::sync::atomic::AtomicBool;

/// Where the ground truth puts pixel `a` of frame `fa` in frame `fb`: the exact viewing ray of `a`
/// intersected with the triangles the rasteriser saw around that pixel (the nearest hit).
fn true_position(
    scan: &fmov_core::scan::Scan,
    mesh: &fmov_core::mesh::TriMesh,
    g: &GBuffer,
    poses: &[nalgebra::Isometry3<f64>],
    fa: usize,
    fb: usize,
    a: [f32; 2],
) -> Option<Point2<f64>> {
    let w = g.width as i64;
    let (x, y) = (a[0].round() as i64, a[1].round() as i64);
    let dir = scan.camera.unproject(Point2::new(f64::from(a[0]), f64::from(a[1])));
    let mut nearest: Option<f64> = None;
    for (dx, dy) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy))) {
        let (px, py) = (x + dx, y + dy);
        if px < 0 || py < 0 || px >= w || py >= i64::from(g.height) {
            continue;
        }
        let t = g.triangle[(py * w + px) as usize];
        if t == u32::MAX {
            continue;
        }
        let [i, j, k] = mesh.triangles[t as usize].map(|v| poses[fa] * mesh.positions[v as usize]);
        // Moeller-Trumbore from the camera centre.
        let (e1, e2) = (j - i, k - i);
        let p = dir.cross(&e2);
        let det = e1.dot(&p);
        if det.abs() < 1e-15 {
            continue;
        }
        let s = -i.coords;
        let u = s.dot(&p) / det;
        let q = s.cross(&e1);
        let v = dir.dot(&q) / det;
        let dist = e2.dot(&q) / det;
        let slack = 1e-6;
        if u >= -slack && v >= -slack && u + v <= 1.0 + slack && dist > 0.0 && nearest.is_none_or(|n| dist < n) {
            nearest = Some(dist);
        }
    }
    let p_cam = Point3::from(dir * nearest?);
    scan.camera.project(&(poses[fb] * poses[fa].inverse_transform_point(&p_cam)))
}

#[test]
fn matches_are_many_and_land_where_the_ground_truth_puts_them() {
    // A full-length scan (the object turns about 4 degrees a frame), cut to its first frames for speed.
    let options = SynthOptions { frames: 100, seed: 4, occluder: true, moving_camera: true, ..SynthOptions::default() };
    let (_dir, scan) = synthetic_scan("005_tomato_soup_can", &options);
    let scan = first_frames(scan, 20);
    let mut matcher = BuiltinMatcher::new(5);
    let config = MatchConfig { interval: 5, ..MatchConfig::default() };
    let set = match_scan(&scan, &mut matcher, &config, &mut |_, _| {}, &AtomicBool::new(false)).expect("matches");

    // Stored and read back as the training will read it.
    set.write(&scan.root.join(MATCHES_FILE)).expect("write");
    let read = MatchSet::read(&scan).expect("read").expect("present");
    assert_eq!(read, set);

    let poses = scan.gt_poses().expect("gt").expect("gt poses");
    let mesh = fmov_core::mesh::TriMesh::load(&scan.gt_mesh_path().expect("gt mesh")).expect("load gt mesh");
    let buffers: Vec<GBuffer> = poses.iter().map(|p| rasterise(&mesh, p, &scan.camera.intrinsics)).collect();
    let (mut total, mut good) = (0usize, 0usize);
    let mut per_gap: Vec<Vec<usize>> = vec![Vec::new(); 6];
    for pair in &set.pairs {
        per_gap[pair.b - pair.a].push(pair.matches.len());
        for m in &pair.matches {
            total += 1;
            let truth = true_position(&scan, &mesh, &buffers[pair.a], &poses, pair.a, pair.b, m.a);
            if truth.is_some_and(|t| (t - Point2::new(f64::from(m.b[0]), f64::from(m.b[1]))).norm() <= 3.0) {
                good += 1;
            }
        }
    }
    let fraction = good as f64 / total.max(1) as f64;
    let median = |v: &[usize]| {
        let mut v = v.to_vec();
        v.sort_unstable();
        v.get(v.len() / 2).copied().unwrap_or(0)
    };
    let medians: Vec<usize> = per_gap.iter().skip(1).map(|v| median(v)).collect();
    println!("{total} matches, {:.1} % within 3 px; median per pair by gap 1..5: {medians:?}", 100.0 * fraction);
    assert!(fraction >= 0.95, "only {:.1} % of the matches are within 3 px of the truth", 100.0 * fraction);
    for gap in 1..=3 {
        assert!(medians[gap - 1] >= 100, "gap {gap}: median {} matches per pair", medians[gap - 1]);
    }
    for gap in 4..=5 {
        assert!(medians[gap - 1] >= 30, "gap {gap}: median {} matches per pair", medians[gap - 1]);
    }
}

#[test]
fn a_scan_without_masks_is_refused_by_name() {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = SynthOptions { frames: 3, width: 160, height: 120, focal: 150.0, ..SynthOptions::default() };
    fmov_core::synth::synthesize(&bundled_mesh("005_tomato_soup_can"), &options, dir.path(), false, &|_| {})
        .expect("synth");
    std::fs::remove_dir_all(dir.path().join("masks")).expect("remove masks");
    let scan = fmov_core::scan::Scan::open(dir.path()).expect("open");
    let err = match_scan(
        &scan,
        &mut BuiltinMatcher::new(2),
        &MatchConfig::default(),
        &mut |_, _| {},
        &AtomicBool::new(false),
    )
    .expect_err("no masks");
    assert!(err.to_string().contains("fmov masks"), "{err}");
}
