//! Masks from clicks on synthetic hand-held scans, scored against the rendered ground-truth masks:
//! one click segments the first frame, the tracker carries it on, and a correction click on a bad
//! frame repairs it and the frames after it without touching the other keyframe.

mod common;

use common::{copy_tree, first_frames, synthetic_scan};
use fmov_core::masks::history::{redo_last_undo, undo_last_run};
use fmov_core::masks::keyframe::segment_keyframe;
use fmov_core::masks::propagate::{Keyframes, MasksSummary, masks_from_clicks};
use fmov_core::masks::segment::{GraphCutConfig, GraphCutSegmenter, Segmenter};
use fmov_core::masks::track::BuiltinTracker;
use fmov_core::masks::{Click, Mask};
use fmov_core::scan::Scan;
use fmov_core::synth::SynthOptions;
use image::RgbImage;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

/// A scan whose rendered masks are moved to `truth/`, leaving it without masks.
fn scan_without_masks(frames: usize) -> (tempfile::TempDir, Scan, Vec<Mask>) {
    let options = SynthOptions { frames: 100, seed: 5, occluder: true, moving_camera: true, ..SynthOptions::default() };
    let (dir, scan) = synthetic_scan("005_tomato_soup_can", &options);
    let scan = first_frames(scan, frames);
    let truth: Vec<Mask> =
        (0..frames).map(|i| Mask::from_grey(&scan.load_mask(i).expect("mask").expect("present"))).collect();
    std::fs::remove_dir_all(scan.root.join("masks")).expect("remove masks");
    let scan = Scan::open(&scan.root).expect("reopen");
    (dir, scan, truth)
}

/// The pixel deepest inside a mask: where a user would click on the object.
fn centre_click(mask: &Mask) -> Click {
    let d = fmov_core::masks::distance::distance_to(&mask.data, mask.width, mask.height, true);
    let (i, _) = d.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).expect("pixels");
    Click { x: (i % mask.width) as f32, y: (i / mask.width) as f32, positive: true }
}

/// Clicks as a user gives them on `frame`: one on the object, then up to two more on the largest
/// mistake of the mask they give (a negative click on a wrongly included part; with `positive_fixes`,
/// a positive click on a missed part when that is the larger mistake).
fn user_clicks(scan: &Scan, frame: usize, truth: &Mask, positive_fixes: bool) -> Vec<Click> {
    let image = scan.load_frame(frame).expect("frame");
    // As `fmov masks`: a frame with no mask yet may be cut with the motion to its neighbour too.
    let fresh = scan.load_mask(frame).expect("mask").is_none();
    let neighbour = fmov_core::masks::keyframe::neighbour_of(frame, scan.len())
        .filter(|_| fresh && segmenter().weighs_evidence())
        .map(|k| scan.load_frame(k).expect("frame"));
    user_clicks_on(&image, neighbour.as_ref(), truth, positive_fixes)
}

/// The built-in segmenter; `FMOV_KEYFRAME_MOTION=1` turns on its keyframe motion (`fmov masks
/// --keyframe-motion`) in the measuring tables.
fn segmenter() -> GraphCutSegmenter {
    let keyframe_motion = std::env::var_os("FMOV_KEYFRAME_MOTION").is_some();
    GraphCutSegmenter::new(GraphCutConfig { keyframe_motion, ..GraphCutConfig::default() })
}

/// [`user_clicks`] on an image (and the frame after it, when it has no mask yet).
fn user_clicks_on(image: &RgbImage, neighbour: Option<&RgbImage>, truth: &Mask, positive_fixes: bool) -> Vec<Click> {
    let seg = segmenter();
    let mut clicks = vec![centre_click(truth)];
    for _ in 0..2 {
        let mask = segment_keyframe(&seg, image, &clicks, None, neighbour).expect("segment");
        if mask.iou(truth) >= 0.95 {
            break;
        }
        let deepest = |wrong: Vec<bool>| {
            let d = fmov_core::masks::distance::distance_to(&wrong, mask.width, mask.height, true);
            let (i, depth) = d.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, d)| (i, *d)).expect("px");
            (Click { x: (i % mask.width) as f32, y: (i / mask.width) as f32, positive: false }, depth)
        };
        let (neg, neg_depth) = deepest(mask.data.iter().zip(&truth.data).map(|(m, t)| *m && !*t).collect());
        let (mut pos, pos_depth) = deepest(mask.data.iter().zip(&truth.data).map(|(m, t)| !*m && *t).collect());
        pos.positive = true;
        let (click, depth) = if positive_fixes && pos_depth > neg_depth { (pos, pos_depth) } else { (neg, neg_depth) };
        if depth < 2.0 {
            break;
        }
        clicks.push(click);
    }
    clicks
}

fn ious(scan: &Scan, truth: &[Mask]) -> Vec<f64> {
    let scan = Scan::open(&scan.root).expect("reopen");
    (0..truth.len())
        .map(|i| scan.load_mask(i).expect("mask").map_or(0.0, |m| Mask::from_grey(&m).iou(&truth[i])))
        .collect()
}

fn run(scan: &Scan, frame: usize, clicks: &[Click]) -> MasksSummary {
    masks_from_clicks(
        scan,
        frame,
        clicks,
        &segmenter(),
        &BuiltinTracker::default(),
        &mut |_, _| {},
        &AtomicBool::new(false),
    )
    .expect("masks")
}

#[test]
fn one_click_segments_and_tracks_the_object() {
    let (_dir, scan, truth) = scan_without_masks(20);
    // The protocol: one positive click, at most two negative ones.
    let clicks = user_clicks(&scan, 0, &truth[0], false);
    assert!(clicks.len() <= 3 && clicks.iter().filter(|c| c.positive).count() == 1);
    run(&scan, 0, &clicks);
    let iou = ious(&scan, &truth);
    let mean = iou.iter().sum::<f64>() / iou.len() as f64;
    println!("IoU per frame: {:?}", iou.iter().map(|v| (v * 1000.0).round() / 1000.0).collect::<Vec<_>>());
    assert!(mean >= 0.9, "mean IoU {mean:.3}");
    assert!(iou.iter().all(|&v| v >= 0.7), "a frame below 0.7: {iou:?}");
}

/// A hand holding the can from above, skin beside its red label: the first cut takes the hand in,
/// and GrabCut's re-estimation then learns it as the object's colour. The protocol's negative clicks
/// must take it out: 0.35 while the pixels they marked counted in the background model only as their
/// share of the image.
#[test]
fn negative_clicks_take_out_a_hand_the_first_cut_took_in() {
    use fmov_core::masks::segment::Segmenter;
    let options = SynthOptions { frames: 2, seed: 2, occluder: true, moving_camera: true, ..SynthOptions::default() };
    let (_dir, scan) = synthetic_scan("005_tomato_soup_can", &options);
    let truth = Mask::from_grey(&scan.load_mask(0).expect("mask").expect("present"));
    let clicks = user_clicks(&scan, 0, &truth, false);
    assert!(clicks.len() <= 3 && clicks.iter().filter(|c| c.positive).count() == 1);
    let image = scan.load_frame(0).expect("frame");
    let one = GraphCutSegmenter::default().segment(&image, &clicks[..1], None).expect("segment").iou(&truth);
    let all = GraphCutSegmenter::default().segment(&image, &clicks, None).expect("segment").iou(&truth);
    assert!(one < 0.8, "the first cut no longer takes the hand in ({one:.3}): this test tests nothing");
    assert!(all >= 0.9, "IoU {all:.3} after the negative clicks {:?} (one click: {one:.3})", &clicks[1..]);
}

#[test]
fn a_correction_repairs_the_frames_after_it_and_keeps_the_other_keyframe() {
    let (_dir, scan, truth) = scan_without_masks(16);
    // A bad start: the click lands on the background beside the object, so every mask is wrong.
    let (x0, y0, _, _) = truth[0].bounding_box().expect("object");
    let bad = Click { x: x0.saturating_sub(30) as f32, y: y0 as f32, positive: true };
    run(&scan, 0, &[bad]);
    let before = ious(&scan, &truth);
    let first_mask = std::fs::read(scan.root.join("masks/000000.png")).expect("keyframe mask");
    // The user corrects frame 8.
    let scan = Scan::open(&scan.root).expect("reopen");
    run(&scan, 8, &user_clicks(&scan, 8, &truth[8], true));
    let after = ious(&scan, &truth);
    println!("before {before:?}\nafter {after:?}");
    for i in 8..16 {
        assert!(after[i] >= before[i] + 0.3 && after[i] >= 0.75, "frame {i}: {:.3} -> {:.3}", before[i], after[i]);
    }
    assert_eq!(std::fs::read(scan.root.join("masks/000000.png")).expect("mask"), first_mask, "keyframe 0 kept");
    let keys = Keyframes::read(&Scan::open(&scan.root).expect("reopen")).expect("keyframes");
    assert_eq!(keys.keyframes.iter().map(|k| k.frame).collect::<Vec<_>>(), vec![0, 8]);
    let backups = std::fs::read_dir(&scan.root)
        .expect("list")
        .filter(|e| e.as_ref().is_ok_and(|e| e.file_name().to_string_lossy().starts_with("masks.backup-")))
        .count();
    assert_eq!(backups, 1, "the first run had nothing to back up, the correction backed up its masks");
}

/// A correction that changes nothing on its frame (a negative click on the scene beside a right
/// mask) re-makes no more than the few frames after which the masks agree, and spoils none: the
/// build before re-made every frame back to the first keyframe.
#[test]
fn a_correction_that_changes_nothing_leaves_the_other_frames_alone() {
    let (_dir, scan, truth) = scan_without_masks(16);
    run(&scan, 0, &user_clicks(&scan, 0, &truth[0], false));
    let before = ious(&scan, &truth);
    assert!(before[15] >= 0.9, "the tracked mask of frame 15 is off ({:.3}): this tests nothing", before[15]);
    let (x0, y0, _, _) = truth[15].bounding_box().expect("object");
    let scene = Click { x: x0.saturating_sub(40) as f32, y: y0 as f32, positive: false };
    let scan = Scan::open(&scan.root).expect("reopen");
    let summary = run(&scan, 15, &[scene]);
    let after = ious(&scan, &truth);
    println!("written {:?}\nbefore {before:?}\nafter {after:?}", summary.written);
    assert!(summary.written.len() <= 4, "frames re-made: {:?}", summary.written);
    for i in 0..16 {
        assert!(after[i] >= before[i] - 0.01, "frame {i}: {:.3} -> {:.3}", before[i], after[i]);
    }
}

/// A run cut short (here: its last masks deleted, as a Ctrl-C or a corrupt frame leaves it) and
/// started again with the same click makes the masks it did not reach (agreeing with the masks
/// already there stops a correction only where no frame beyond lacks one) and keeps the keyframe's
/// mask (cut again as a correction of itself, this one went from 0.805 to 0.487).
#[test]
fn a_run_started_again_after_it_was_cut_short_makes_the_missing_masks() {
    let (_dir, scan, truth) = scan_without_masks(10);
    let clicks = user_clicks(&scan, 0, &truth[0], false);
    run(&scan, 0, &clicks);
    let keyframe_mask = std::fs::read(scan.root.join("masks/000000.png")).expect("mask");
    for f in &Scan::open(&scan.root).expect("reopen").frames[6..] {
        std::fs::remove_file(f.mask.as_ref().expect("mask")).expect("remove");
    }
    run(&Scan::open(&scan.root).expect("reopen"), 0, &clicks);
    let after = ious(&scan, &truth);
    println!("{after:?}");
    assert!(mask_files(&scan).iter().all(Option::is_some), "every frame has a mask again");
    assert!(after[6..].iter().all(|&iou| iou >= 0.8), "{after:?}");
    let again = std::fs::read(scan.root.join("masks/000000.png")).expect("mask");
    assert!(again == keyframe_mask, "the same clicks again keep the keyframe's mask");
}

/// Every mask of the scan, by frame (None: no mask).
fn mask_files(scan: &Scan) -> Vec<Option<Vec<u8>>> {
    let scan = Scan::open(&scan.root).expect("reopen");
    scan.frames.iter().map(|f| f.mask.as_ref().map(|p| std::fs::read(p).expect("mask"))).collect()
}

fn keyframe_list(scan: &Scan) -> Vec<usize> {
    let keys = Keyframes::read(&Scan::open(&scan.root).expect("reopen")).expect("keyframes");
    keys.keyframes.iter().map(|k| k.frame).collect()
}

/// Undo goes back one run at a time, to the masks and keyframes exactly as they were, and keeps
/// what it replaced; with nothing left to undo it says so.
#[test]
fn undo_puts_back_the_masks_of_each_run_in_turn_and_redo_takes_it_back() {
    let (_dir, scan, truth) = scan_without_masks(8);
    run(&scan, 0, &user_clicks(&scan, 0, &truth[0], false));
    let first = mask_files(&scan);
    // A correction that changes frame 7's mask (a click on the scene beside the object).
    let (x0, y0, _, _) = truth[7].bounding_box().expect("object");
    let wrong = Click { x: x0.saturating_sub(30) as f32, y: y0 as f32, positive: true };
    run(&Scan::open(&scan.root).expect("reopen"), 7, &[wrong]);
    let second = mask_files(&scan);
    assert_ne!(first, second, "the correction changed nothing: this tests nothing");
    assert_eq!(keyframe_list(&scan), vec![0, 7]);

    let undone = undo_last_run(&scan.root).expect("undo the correction");
    assert_eq!(mask_files(&scan), first, "the first run's masks, byte for byte");
    assert_eq!(keyframe_list(&scan), vec![0]);
    assert_eq!(undone.masks, 8);
    assert!(undone.restored.as_ref().is_some_and(|b| !b.exists()), "the snapshot is consumed");
    let kept = Scan::open(&scan.root).expect("reopen").frames.iter().map(|f| f.stem.clone()).collect::<Vec<_>>();
    let kept: Vec<Option<Vec<u8>>> =
        kept.iter().map(|stem| std::fs::read(undone.kept_in.join(format!("{stem}.png"))).ok()).collect();
    assert_eq!(kept, second, "the undone masks are kept");
    assert!(undone.kept_in.join("keyframes.json").is_file());

    let undone = undo_last_run(&scan.root).expect("undo the first run");
    assert_eq!(undone.restored, None);
    assert!(mask_files(&scan).iter().all(Option::is_none), "no masks before the first click");
    assert!(keyframe_list(&scan).is_empty());
    let err = undo_last_run(&scan.root).expect_err("nothing left");
    assert!(err.to_string().contains("nothing to undo"), "{err}");

    // Redo walks the same chain forward, byte for byte, and undo goes back along it again.
    redo_last_undo(&scan.root).expect("redo the first run");
    assert_eq!((mask_files(&scan), keyframe_list(&scan)), (first.clone(), vec![0]));
    let redone = redo_last_undo(&scan.root).expect("redo the correction");
    assert_eq!((mask_files(&scan), keyframe_list(&scan)), (second.clone(), vec![0, 7]));
    assert!(redone.kept_in.is_some_and(|k| k.is_dir()));
    let err = redo_last_undo(&scan.root).expect_err("nothing left to redo");
    assert!(err.to_string().contains("nothing to redo"), "{err}");
    undo_last_run(&scan.root).expect("undo the correction again");
    assert_eq!((mask_files(&scan), keyframe_list(&scan)), (first.clone(), vec![0]));

    // A new run ends the chain: the correction cannot be redone over it, and is kept aside.
    run(&Scan::open(&scan.root).expect("reopen"), 3, &[wrong]);
    let err = redo_last_undo(&scan.root).expect_err("the chain ended");
    assert!(err.to_string().contains("nothing to redo"), "{err}");
    let dropped = std::fs::read_dir(&scan.root)
        .expect("scan folder")
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().starts_with("masks.dropped-"))
        .count();
    assert_eq!(dropped, 1);
    undo_last_run(&scan.root).expect("undo the new run");
    assert_eq!(mask_files(&scan), first);
}

#[test]
fn bad_clicks_are_refused_clearly() {
    let (_dir, scan, _truth) = scan_without_masks(3);
    let seg = GraphCutSegmenter::default();
    let tracker = BuiltinTracker::default();
    let none = AtomicBool::new(false);
    let outside = Click { x: 5000.0, y: 10.0, positive: true };
    let err = masks_from_clicks(&scan, 0, &[outside], &seg, &tracker, &mut |_, _| {}, &none).expect_err("outside");
    assert!(err.to_string().contains("outside the 640 x 480 image"), "{err}");
    let neg_only = Click { x: 10.0, y: 10.0, positive: false };
    let err = masks_from_clicks(&scan, 0, &[neg_only], &seg, &tracker, &mut |_, _| {}, &none).expect_err("no pos");
    assert!(err.to_string().contains("positive click"), "{err}");
    let err = masks_from_clicks(&scan, 7, &[neg_only], &seg, &tracker, &mut |_, _| {}, &none).expect_err("frame");
    assert!(err.to_string().contains("frame 7 does not exist"), "{err}");
}

/// The shared YCB objects the mask tables measure (comma-separated, as `FMOV_MASK_OBJECTS` takes them).
const YCB_OBJECTS: &str =
    "005_tomato_soup_can,006_mustard_bottle,009_gelatin_box,003_cracker_box,004_sugar_box,011_banana";

/// The measurement on 100-frame occluded scans with a moving camera and on the Blender scan:
/// one positive click on frame 0 (plus up to two negative ones), the per-frame IoU curve, the mean,
/// the worst frame and the time per frame. Needs `../shared/data`; run it in a release build:
/// `cargo test --release -p fmov-core --test masks -- --ignored --nocapture`. `FMOV_MASK_OBJECTS`
/// (comma-separated; `blender` is the Blender scan) and `FMOV_MASK_SEED` (default 3) pick the scans,
/// `FMOV_MASK_KEEP=DIR` keeps the frames, the masks made and the ground truth (`DIR/NAME/{frames,masks,truth}`).
#[test]
#[ignore = "minutes; measures the README's mask table on the shared scans"]
fn shared_scans_iou_table() {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    let objects = std::env::var("FMOV_MASK_OBJECTS").unwrap_or_else(|_| format!("{YCB_OBJECTS},blender"));
    let mut rows = Vec::new();
    for name in objects.split(',') {
        let dir = tempfile::tempdir().expect("tempdir");
        let source = if name == "blender" {
            let src = shared.join("scans/006_mustard_blender");
            for entry in ["camera.json", "frames", "gt", "masks"] {
                copy_tree(&src.join(entry), &dir.path().join(entry));
            }
            Scan::open(dir.path()).expect("blender scan")
        } else {
            let mesh = fmov_core::mesh::TriMesh::load(&shared.join("ycb").join(name).join("mesh.obj")).expect("mesh");
            let seed = std::env::var("FMOV_MASK_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(3);
            let options =
                SynthOptions { frames: 100, seed, occluder: true, moving_camera: true, ..SynthOptions::default() };
            fmov_core::synth::synthesize(&mesh, &options, dir.path(), false, &|_| {}).expect("synth");
            Scan::open(dir.path()).expect("synthetic scan")
        };
        let truth: Vec<Mask> = (0..source.len())
            .map(|i| Mask::from_grey(&source.load_mask(i).expect("mask").expect("ground-truth mask")))
            .collect();
        let keep = std::env::var_os("FMOV_MASK_KEEP").map(|k| PathBuf::from(k).join(name));
        if let Some(keep) = &keep {
            copy_tree(&source.root.join("masks"), &keep.join("truth"));
            copy_tree(&source.root.join("frames"), &keep.join("frames"));
        }
        std::fs::remove_dir_all(source.root.join("masks")).expect("remove masks");
        let scan = Scan::open(dir.path()).expect("reopen");
        let clicks = user_clicks(&scan, 0, &truth[0], false);
        let summary = run(&scan, 0, &clicks);
        let iou = ious(&scan, &truth);
        let mean = iou.iter().sum::<f64>() / iou.len() as f64;
        let worst = iou.iter().copied().fold(1.0, f64::min);
        println!("{name}: clicks {clicks:?}");
        println!("{name}: IoU per frame {:?}", iou.iter().map(|v| (v * 1000.0).round() / 1000.0).collect::<Vec<_>>());
        if let Some(keep) = &keep {
            copy_tree(&scan.root.join("masks"), &keep.join("masks"));
        }
        rows.push(format!(
            "| {name} | 1{} | {mean:.3} | {worst:.3} | {:.0} ms |",
            match clicks.len() - 1 {
                0 => String::new(),
                n => format!(" + {n} negative"),
            },
            summary.seconds_per_frame * 1000.0
        ));
    }
    println!("| scan | clicks | mean IoU | worst frame | per frame |\n|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
}

/// The seeds a measuring table runs: the comma-separated list in `var`, or `default`.
fn seeds_from_env(var: &str, default: std::ops::RangeInclusive<u64>) -> Vec<u64> {
    std::env::var(var)
        .ok()
        .map(|s| s.split(',').filter_map(|v| v.parse().ok()).collect())
        .unwrap_or_else(|| default.collect())
}

/// The first cut alone (frame 0, the clicks `user_clicks` gives), over many seeds: the start every
/// tracked scan depends on. `FMOV_FIRST_CUT_SEEDS` (default 1-20) and `FMOV_MASK_OBJECTS` pick the
/// scans. Prints each scan's IoU and clicks, then the count at or above 0.9.
#[test]
#[ignore = "a minute or two; measures the first cut on many synthetic scans"]
fn first_cut_iou_table() {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    let objects = std::env::var("FMOV_MASK_OBJECTS").unwrap_or_else(|_| YCB_OBJECTS.into());
    let seeds = seeds_from_env("FMOV_FIRST_CUT_SEEDS", 1..=20);
    let (mut good, mut all, mut sum) = (0, 0, 0.0);
    for name in objects.split(',') {
        let mesh = fmov_core::mesh::TriMesh::load(&shared.join("ycb").join(name).join("mesh.obj")).expect("mesh");
        for &seed in &seeds {
            // Frames 0 and 1 of a 100-frame scan of the seed (the second for the motion).
            let options =
                SynthOptions { frames: 100, seed, occluder: true, moving_camera: true, ..SynthOptions::default() };
            let mut frames = fmov_core::synth::render_frames(&mesh, &options, &[0, 1]).expect("synth").into_iter();
            let (image, truth) = frames.next().expect("frame 0");
            let truth = Mask::from_grey(&truth);
            let neighbour = frames.next().map(|(f, _)| f);
            let clicks = user_clicks_on(&image, neighbour.as_ref(), &truth, false);
            let mask = segment_keyframe(&segmenter(), &image, &clicks, None, neighbour.as_ref()).expect("segment");
            let iou = mask.iou(&truth);
            println!("first cut {name} seed {seed}: IoU {iou:.3}, clicks {clicks:?}");
            if let Some(keep) =
                std::env::var_os("FMOV_MASK_KEEP").map(|k| PathBuf::from(k).join(format!("{name}_{seed}")))
            {
                std::fs::create_dir_all(&keep).expect("keep");
                image.save(keep.join("frame.png")).expect("frame");
                mask.to_grey().save(keep.join("mask.png")).expect("mask");
                truth.to_grey().save(keep.join("truth.png")).expect("truth");
            }
            all += 1;
            sum += iou;
            good += usize::from(iou >= 0.9);
        }
    }
    println!("first cut: {good} of {all} at IoU >= 0.9, mean {:.3}", sum / all as f64);
}

/// The click a user gives to correct a frame's mask: on the deepest point of its largest mistake,
/// positive on a part it missed, negative on a part it wrongly took; None when no mistake is 2 px deep.
fn correction_click(mask: &Mask, truth: &Mask) -> Option<Click> {
    let deepest = |wrong: Vec<bool>, positive: bool| {
        let d = fmov_core::masks::distance::distance_to(&wrong, mask.width, mask.height, true);
        let (i, depth) = d.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, d)| (i, *d))?;
        Some((Click { x: (i % mask.width) as f32, y: (i / mask.width) as f32, positive }, depth))
    };
    let missed = deepest(mask.data.iter().zip(&truth.data).map(|(m, t)| !*m && *t).collect(), true)?;
    let taken = deepest(mask.data.iter().zip(&truth.data).map(|(m, t)| *m && !*t).collect(), false)?;
    let (click, depth) = if missed.1 >= taken.1 { missed } else { taken };
    (depth >= 2.0).then_some(click)
}

/// A user correcting tracked scans: after the first frame's clicks (as in `shared_scans_iou_table`),
/// up to `FMOV_CORRECTIONS` (default 3) single clicks, each on the worst frame at the deepest point of
/// its largest mistake (`correction_click`), each re-propagating the masks (`fmov masks --frame K
/// --click ...`), until the scan meets the targets (mean IoU >= 0.9, no frame below 0.7).
/// `FMOV_MASK_OBJECTS` and `FMOV_CORRECTION_SEEDS` (default 4-7) pick the scans. Prints each scan's
/// mean / worst IoU after each click, then how many scans pass after 0, 1, 2, ... corrections.
#[test]
#[ignore = "minutes; measures corrections on many synthetic scans"]
fn corrections_table() {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    let objects = std::env::var("FMOV_MASK_OBJECTS").unwrap_or_else(|_| YCB_OBJECTS.into());
    let seeds = seeds_from_env("FMOV_CORRECTION_SEEDS", 4..=7);
    let corrections: usize = std::env::var("FMOV_CORRECTIONS").ok().and_then(|s| s.parse().ok()).unwrap_or(3);
    let mut passing = vec![0usize; corrections + 1];
    let mut scans = 0;
    for name in objects.split(',') {
        let mesh = fmov_core::mesh::TriMesh::load(&shared.join("ycb").join(name).join("mesh.obj")).expect("mesh");
        for &seed in &seeds {
            let dir = tempfile::tempdir().expect("tempdir");
            let options =
                SynthOptions { frames: 100, seed, occluder: true, moving_camera: true, ..SynthOptions::default() };
            fmov_core::synth::synthesize(&mesh, &options, dir.path(), false, &|_| {}).expect("synth");
            let source = Scan::open(dir.path()).expect("synthetic scan");
            let truth: Vec<Mask> = (0..source.len())
                .map(|i| Mask::from_grey(&source.load_mask(i).expect("mask").expect("ground-truth mask")))
                .collect();
            std::fs::remove_dir_all(source.root.join("masks")).expect("remove masks");
            let scan = Scan::open(dir.path()).expect("reopen");
            run(&scan, 0, &user_clicks(&scan, 0, &truth[0], false));
            let mut line = format!("{name} seed {seed}:");
            scans += 1;
            for k in 0..=corrections {
                let iou = ious(&scan, &truth);
                let mean = iou.iter().sum::<f64>() / iou.len() as f64;
                let (worst_frame, worst) =
                    iou.iter().copied().enumerate().min_by(|a, b| a.1.total_cmp(&b.1)).expect("frames");
                line += &format!(" {mean:.3} / {worst:.3}");
                if mean >= 0.9 && worst >= 0.7 {
                    for p in &mut passing[k..] {
                        *p += 1;
                    }
                    break;
                }
                if k == corrections {
                    break;
                }
                let scan = Scan::open(dir.path()).expect("reopen");
                let mask = Mask::from_grey(&scan.load_mask(worst_frame).expect("mask").expect("tracked mask"));
                let Some(click) = correction_click(&mask, &truth[worst_frame]) else { break };
                run(&scan, worst_frame, &[click]);
                if let Some(keep) = std::env::var_os("FMOV_MASK_KEEP")
                    .map(|dir| PathBuf::from(dir).join(format!("{name}_{seed}_{k}_frame{worst_frame}")))
                {
                    std::fs::create_dir_all(&keep).expect("keep");
                    scan.load_frame(worst_frame).expect("frame").save(keep.join("frame.png")).expect("frame");
                    mask.to_grey().save(keep.join("before.png")).expect("mask");
                    let corrected = Scan::open(dir.path()).expect("reopen").load_mask(worst_frame).expect("mask");
                    corrected.expect("corrected mask").save(keep.join("after.png")).expect("mask");
                    truth[worst_frame].to_grey().save(keep.join("truth.png")).expect("truth");
                    std::fs::write(keep.join("click.txt"), format!("{click:?}")).expect("click");
                }
                let after = ious(&scan, &truth);
                let worse = iou.iter().zip(&after).filter(|(b, a)| **a < **b - 0.05).count();
                line += &format!(
                    " -> frame {worst_frame} {} ({worst:.3} -> {:.3}, {worse} frames worse) ->",
                    if click.positive { "+" } else { "-" },
                    after[worst_frame]
                );
            }
            println!("{line}");
        }
    }
    for (k, p) in passing.iter().enumerate() {
        println!("after {k} correction clicks: {p} of {scans} scans pass");
    }
}
