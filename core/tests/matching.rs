//! The built-in matcher against ground truth: matches on a synthetic hand-held scan land where the
//! true pose and mesh put them, and there are enough of them.

mod common;

use common::{bundled_mesh, copy_tree, first_frames, synthetic_scan};
use fmov_core::matching::builtin::BuiltinMatcher;
use fmov_core::matching::guided::GuidedConfig;
use fmov_core::matching::sift::SiftMatcher;
use fmov_core::matching::tracks::{TrackConfig, track_matches};
use fmov_core::matching::{MATCHES_FILE, Match, MatchConfig, MatchError, MatchFrame, MatchSet, Matcher, match_scan};
use fmov_core::synth::SynthOptions;
use fmov_core::synth::raster::{GBuffer, rasterise};
use nalgebra::{Point2, Point3};
use std::collections::HashMap;
use std::sync::atomic::AtomicBool;

/// Where the ground truth puts pixel `a` of frame `fa` in frame `fb`: the exact viewing ray of `a`
/// intersected with the triangles the rasteriser saw around that pixel (the nearest hit), or else with
/// the plane of the one at that pixel.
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
    // Moeller-Trumbore from the camera centre: (u, v, distance along the ray) of the triangle's plane.
    let hit = |t: u32| -> Option<(f64, f64, f64)> {
        let [i, j, k] = mesh.triangles[t as usize].map(|v| poses[fa] * mesh.positions[v as usize]);
        let (e1, e2) = (j - i, k - i);
        let p = dir.cross(&e2);
        let det = e1.dot(&p);
        if det.abs() < 1e-15 {
            return None;
        }
        let s = -i.coords;
        let q = s.cross(&e1);
        Some((s.dot(&p) / det, dir.dot(&q) / det, e2.dot(&q) / det))
    };
    let at = |px: i64, py: i64| {
        (px >= 0 && py >= 0 && px < w && py < i64::from(g.height))
            .then(|| g.triangle[(py * w + px) as usize])
            .filter(|&t| t != u32::MAX)
    };
    let slack = 1e-6;
    let nearest = (-1..=1)
        .flat_map(|dx| (-1..=1).map(move |dy| (x + dx, y + dy)))
        .filter_map(|(px, py)| at(px, py))
        .filter_map(hit)
        .filter(|&(u, v, d)| u >= -slack && v >= -slack && u + v <= 1.0 + slack && d > 0.0)
        .map(|(_, _, d)| d)
        .min_by(f64::total_cmp)
        // Where the mesh's triangles are much smaller than a pixel, the one the exact ray hits need not
        // be one rasterised at the pixel centres around it: the plane of the nearest pixel's triangle
        // stands in for the surface there.
        .or_else(|| at(x, y).and_then(hit).map(|(_, _, d)| d).filter(|&d| d > 0.0));
    let p_cam = Point3::from(dir * nearest?);
    scan.camera.project(&(poses[fb] * poses[fa].inverse_transform_point(&p_cam)))
}

/// How many matches a scan's pairs have and how many land within 3 px of the truth, by gap.
struct Accuracy {
    /// Per gap (index 0 unused): matches within 3 px, all matches, and the matches of each pair (a
    /// pair dropped for too few matches as 0).
    within: Vec<(usize, usize)>,
    per_pair: Vec<Vec<usize>>,
    /// Per gap: each match's distance from the truth, in pixels (where the truth is known).
    errors: Vec<Vec<f64>>,
    /// Loop closures (pairs more than twice the interval apart): pairs, matches within 3 px, all matches.
    loops: (usize, usize, usize),
}

impl Accuracy {
    fn loop_fraction(&self) -> f64 {
        self.loops.1 as f64 / self.loops.2.max(1) as f64
    }

    fn fraction(&self) -> f64 {
        let (good, total) = self.within.iter().fold((0, 0), |(g, t), (a, b)| (g + a, t + b));
        good as f64 / total.max(1) as f64
    }

    fn median(&self, gap: usize) -> usize {
        let mut v = self.per_pair[gap].clone();
        v.sort_unstable();
        v.get(v.len() / 2).copied().unwrap_or(0)
    }

    fn report(&self) -> String {
        let gaps = 1..self.per_pair.len();
        let medians: Vec<String> = gaps.clone().map(|g| self.median(g).to_string()).collect();
        let within: Vec<String> =
            gaps.map(|g| format!("{:.1}", 100.0 * self.within[g].0 as f64 / self.within[g].1.max(1) as f64)).collect();
        let quantiles: Vec<String> = (1..self.errors.len())
            .map(|g| {
                let mut e = self.errors[g].clone();
                e.sort_by(f64::total_cmp);
                let q = |f: f64| e.get((f * e.len() as f64) as usize).copied().unwrap_or(f64::NAN);
                format!("{:.2}/{:.2}/{:.1}", q(0.25), q(0.5), q(0.9))
            })
            .collect();
        format!(
            "{:.1} % within 3 px; by gap: median matches per pair {}, % within 3 px {}; error px q25/q50/q90 {}; \
             loop closures: {} pairs, {} matches, {:.1} % within 3 px",
            100.0 * self.fraction(),
            medians.join(" / "),
            within.join(" / "),
            quantiles.join(" , "),
            self.loops.0,
            self.loops.2,
            100.0 * self.loop_fraction()
        )
    }
}

/// Matches a scan with the built-in matcher and checks every match against the ground truth.
fn measure(scan: &fmov_core::scan::Scan, interval: usize) -> Accuracy {
    measure_with(scan, &mut BuiltinMatcher::new(interval), interval)
}

/// [`measure`] with any matcher.
fn measure_with(scan: &fmov_core::scan::Scan, matcher: &mut dyn Matcher, interval: usize) -> Accuracy {
    let mut config = MatchConfig { interval, ..MatchConfig::default() };
    // FMOV_MATCH_GUIDED=1: the benchmarks with guided matching.
    if std::env::var_os("FMOV_MATCH_GUIDED").is_some() {
        config.guided = Some(GuidedConfig::default());
    }
    measure_config(scan, matcher, &config)
}

/// [`measure`] with any matcher and checks.
fn measure_config(scan: &fmov_core::scan::Scan, matcher: &mut dyn Matcher, config: &MatchConfig) -> Accuracy {
    let interval = config.interval;
    let mut reports = Vec::new();
    let set =
        match_scan(scan, matcher, config, &mut |done, total| reports.push((done, total)), &AtomicBool::new(false))
            .expect("matches");
    // Progress comes before the matcher prepares, then every few pairs (not once per gap), and ends
    // at the total.
    let total: usize = (1..=interval).map(|g| scan.len().saturating_sub(g)).sum();
    let chunk = 4 * rayon::current_num_threads();
    let expected: usize = 1 + (1..=interval).map(|g| scan.len().saturating_sub(g).div_ceil(chunk)).sum::<usize>();
    assert_eq!(reports.len(), expected, "{reports:?}");
    assert!(reports.windows(2).all(|w| w[0].0 < w[1].0) && reports.last() == Some(&(total, total)), "{reports:?}");
    assert_eq!(reports[0], (0, total));

    // Stored and read back as the training will read it.
    set.write(&scan.root.join(MATCHES_FILE)).expect("write");
    let read = MatchSet::read(scan).expect("read").expect("present");
    assert_eq!(read, set);

    let poses = scan.gt_poses().expect("gt").expect("gt poses");
    let mesh = fmov_core::mesh::TriMesh::load(&scan.gt_mesh_path().expect("gt mesh")).expect("load gt mesh");
    let buffers: Vec<GBuffer> = poses.iter().map(|p| rasterise(&mesh, p, &scan.camera.intrinsics)).collect();
    let mut out = Accuracy {
        within: vec![(0, 0); interval + 1],
        per_pair: vec![Vec::new(); interval + 1],
        errors: vec![Vec::new(); interval + 1],
        loops: (0, 0, 0),
    };
    // Every pair within the interval counts, a dropped one (too few matches left) as 0.
    let n = scan.len();
    for gap in 1..=interval.min(n.saturating_sub(1)) {
        out.per_pair[gap] = (0..n - gap).map(|a| set.pair(a, a + gap).map_or(0, |p| p.matches.len())).collect();
    }
    // FMOV_MATCH_LOOPS=1: each loop closure's share of matches within 3 px.
    let print_loops = std::env::var_os("FMOV_MATCH_LOOPS").is_some();
    for pair in &set.pairs {
        let gap = pair.b - pair.a;
        assert_eq!(gap > interval, pair.loop_closure, "pair ({}, {})", pair.a, pair.b);
        out.loops.0 += usize::from(pair.loop_closure);
        if print_loops && pair.loop_closure {
            let good = pair
                .matches
                .iter()
                .filter(|m| {
                    true_position(scan, &mesh, &buffers[pair.a], &poses, pair.a, pair.b, m.a)
                        .is_some_and(|t| (t - Point2::new(f64::from(m.b[0]), f64::from(m.b[1]))).norm() <= 3.0)
                })
                .count();
            println!("loop closure ({}, {}): {} of {} matches within 3 px", pair.a, pair.b, good, pair.matches.len());
        }
        for m in &pair.matches {
            let truth = true_position(scan, &mesh, &buffers[pair.a], &poses, pair.a, pair.b, m.a);
            let error = truth.map(|t| (t - Point2::new(f64::from(m.b[0]), f64::from(m.b[1]))).norm());
            let within = error.is_some_and(|e| e <= 3.0);
            if pair.loop_closure {
                out.loops.1 += usize::from(within);
                out.loops.2 += 1;
                continue;
            }
            out.within[gap].1 += 1;
            if let Some(e) = error {
                out.errors[gap].push(e);
            }
            out.within[gap].0 += usize::from(within);
        }
    }
    out
}

#[test]
fn matches_are_many_and_land_where_the_ground_truth_puts_them() {
    // A full-length scan (the object turns about 4 degrees a frame), cut to its first frames for speed.
    let options = SynthOptions { frames: 100, seed: 4, occluder: true, moving_camera: true, ..SynthOptions::default() };
    let (_dir, scan) = synthetic_scan("005_tomato_soup_can", &options);
    let scan = first_frames(scan, 20);
    let accuracy = measure(&scan, 5);
    println!("{}", accuracy.report());
    let fraction = accuracy.fraction();
    assert!(fraction >= 0.95, "only {:.1} % of the matches are within 3 px of the truth", 100.0 * fraction);
    for gap in 1..=5 {
        assert!(accuracy.median(gap) >= 100, "gap {gap}: median {} matches per pair", accuracy.median(gap));
    }
    // Guided matching: more matches at every gap, as right.
    let config = MatchConfig { interval: 5, guided: Some(GuidedConfig::default()), ..MatchConfig::default() };
    let guided = measure_config(&scan, &mut BuiltinMatcher::new(5), &config);
    println!("guided: {}", guided.report());
    let fraction = guided.fraction();
    assert!(fraction >= 0.95, "guided: only {:.1} % of the matches are within 3 px of the truth", 100.0 * fraction);
    for gap in 1..=5 {
        let (more, base) = (guided.median(gap), accuracy.median(gap));
        assert!(more > base, "gap {gap}: guided matching gave {more} matches per pair, the matcher alone {base}");
    }
    // Loop closures come more than twice the interval apart: at interval 2, frames 5-19 apart (20-76
    // degrees), many of which still share a side; their matches must be as right as the rest.
    let near = measure(&scan, 2);
    println!("interval 2: {}", near.report());
    assert!(near.loops.0 > 0, "no loop closure");
    let loops = near.loop_fraction();
    assert!(loops >= 0.95, "only {:.1} % of the loop closures' matches are within 3 px", 100.0 * loops);
}

/// The README's table: every shared YCB object, 100 frames, occluder and moving camera.
/// `[FMOV_MATCH_OBJECTS=004_sugar_box,...] cargo test --release -p fmov-core --test matching -- --ignored --nocapture`
#[test]
#[ignore = "a benchmark over the shared YCB meshes (minutes); run by hand"]
fn match_accuracy_on_the_shared_objects() {
    let shared = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/ycb");
    // FMOV_MATCH_OBJECTS=a,b measures only those.
    let only = std::env::var("FMOV_MATCH_OBJECTS").ok();
    let chosen = |o: &str| only.as_ref().is_none_or(|list| list.split(',').any(|x| x == o));
    let objects = ["005_tomato_soup_can", "003_cracker_box", "004_sugar_box", "006_mustard_bottle", "011_banana"];
    for object in objects.into_iter().filter(|o| chosen(o)) {
        let Ok(mesh) = fmov_core::mesh::TriMesh::load(&shared.join(object).join("mesh.obj")) else {
            println!("{object}: not found under {}", shared.display());
            continue;
        };
        let dir = tempfile::tempdir().expect("tempdir");
        let options =
            SynthOptions { frames: 100, seed: 3, occluder: true, moving_camera: true, ..SynthOptions::default() };
        fmov_core::synth::synthesize(&mesh, &options, dir.path(), false, &|_| {}).expect("synth");
        let scan = fmov_core::scan::Scan::open(dir.path()).expect("open");
        let start = std::time::Instant::now();
        let accuracy = measure(&scan, 5);
        println!("{object}: {:.1} s (with the check), {}", start.elapsed().as_secs_f64(), accuracy.report());
    }
}

/// The feature tracks alone, to tell their share of the errors from SIFT's.
#[derive(Default)]
struct TracksOnly {
    interval: usize,
    tracked: HashMap<(usize, usize), Vec<Match>>,
}

impl Matcher for TracksOnly {
    fn name(&self) -> String {
        "klt tracks".into()
    }

    fn prepare(&mut self, frames: &[MatchFrame]) -> Result<(), MatchError> {
        self.tracked = track_matches(frames, self.interval, &TrackConfig::default())?;
        Ok(())
    }

    fn match_pair(&self, a: &MatchFrame, b: &MatchFrame) -> Result<Vec<Match>, MatchError> {
        Ok(self.tracked.get(&(a.index, b.index)).cloned().unwrap_or_default())
    }
}

/// The README's figures for the Blender scan (another renderer, JPEG frames, a small plain bottle),
/// with the two sources of the built-in matcher also measured alone.
/// `cargo test --release -p fmov-core --test matching -- --ignored --nocapture blender`;
/// `FMOV_MATCH_SCAN=DIR` measures another scan with ground truth instead (e.g. one rendered by
/// `tests/tools/blender_scan.py`); `FMOV_MATCH_LOOPS=1` also prints each loop closure's share of
/// matches within 3 px.
#[test]
#[ignore = "a benchmark on ../shared/data/scans/006_mustard_blender (a minute); run by hand"]
fn match_accuracy_on_the_blender_scan() {
    let shared = std::env::var_os("FMOV_MATCH_SCAN").map(std::path::PathBuf::from).unwrap_or_else(|| {
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/scans/006_mustard_blender")
    });
    if !shared.is_dir() {
        println!("{}: not found", shared.display());
        return;
    }
    // A copy: measuring writes matches.json into the scan.
    let dir = tempfile::tempdir().expect("tempdir");
    copy_tree(&shared, dir.path());
    let scan = fmov_core::scan::Scan::open(dir.path()).expect("open");
    let interval = 5;
    let start = std::time::Instant::now();
    println!("built-in: {}", measure(&scan, interval).report());
    println!("sift only: {}", measure_with(&scan, &mut SiftMatcher::default(), interval).report());
    println!(
        "tracks only: {}",
        measure_with(&scan, &mut TracksOnly { interval, ..TracksOnly::default() }, interval).report()
    );
    println!("{:.1} s", start.elapsed().as_secs_f64());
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
