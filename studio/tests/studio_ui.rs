//! The studio driven as a user would, headless (egui_kittest on Mesa's software Vulkan): open the demo
//! scan, click to seed a mask, let the tracker run, reconstruct, see the poses, export a GLB.

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use fmov_studio::StudioApp;
use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::{Duration, Instant};

/// A copy of the bundled demo scan (the studio writes masks into the scan it opens).
fn demo_copy(dir: &Path, with_masks: bool) -> PathBuf {
    let demo = fmov_studio::demo_scan();
    let scan = dir.join("scan");
    for sub in ["frames", "gt"] {
        copy_dir(&demo.join(sub), &scan.join(sub));
    }
    if with_masks {
        copy_dir(&demo.join("masks"), &scan.join("masks"));
    }
    std::fs::copy(demo.join("camera.json"), scan.join("camera.json")).expect("camera");
    scan
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for entry in std::fs::read_dir(from).expect("read dir") {
        let path = entry.expect("entry").path();
        std::fs::copy(&path, to.join(path.file_name().expect("name"))).expect("copy");
    }
}

fn harness(scan: PathBuf) -> Harness<'static, StudioApp> {
    timed_harness(scan, Rc::new(RefCell::new(Vec::new())))
}

/// A harness that records how long each of the app's UI passes takes (the UI thread's own work).
fn timed_harness(scan: PathBuf, times: Rc<RefCell<Vec<Duration>>>) -> Harness<'static, StudioApp> {
    // The app's 3D view installs its wgpu pipelines into the renderer, as it does in eframe.
    let render_state = egui_kittest::wgpu::create_render_state(
        egui_kittest::wgpu::default_wgpu_setup(),
        eframe::egui_wgpu::RendererOptions::PREDICTABLE,
    );
    let app = StudioApp::open(scan).with_gpu_view(Some(&render_state));
    // Thumbnails load a few per pass, so the UI settles in up to ~10 passes.
    Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .with_max_steps(16)
        .renderer(egui_kittest::wgpu::WgpuTestRenderer::from_render_state(render_state))
        .build_ui_state(
            move |ui, app: &mut StudioApp| {
                let t0 = Instant::now();
                app.ui(ui);
                times.borrow_mut().push(t0.elapsed());
            },
            app,
        )
}

/// Steps the UI until the background job is done (the UI keeps running meanwhile).
fn wait_idle(h: &mut Harness<'_, StudioApp>, limit: Duration) {
    let t0 = Instant::now();
    h.step();
    while h.state().busy() {
        assert!(t0.elapsed() < limit, "the job did not finish in {limit:?}; log: {:?}", h.state().log());
        std::thread::sleep(Duration::from_millis(50));
        h.step();
    }
    h.run();
}

fn result_folder(scan: &Path) -> PathBuf {
    scan.join("studio/result")
}

/// Centre of the object in the demo's ground-truth mask of frame 0, in image pixels.
fn object_centre() -> (f32, f32) {
    let mask = image::open(fmov_studio::demo_scan().join("masks/000000.png")).expect("mask").to_luma8();
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for (x, y, p) in mask.enumerate_pixels() {
        if p.0[0] > 127 {
            sx += x as f32;
            sy += y as f32;
            n += 1.0;
        }
    }
    (sx / n, sy / n)
}

/// A left click on the frame view at image pixel (x, y) of the demo's 480 x 360 frames (the frame is
/// fitted and centred in the view).
fn click_frame_at(h: &mut Harness<'_, StudioApp>, x: f32, y: f32) {
    let view = h.get_by_label("frame view").rect();
    let scale = (view.width() / 480.0).min(view.height() / 360.0);
    let pos = view.center() + (egui::vec2(x, y) - egui::vec2(240.0, 180.0)) * scale;
    h.hover_at(pos);
    for pressed in [true, false] {
        h.event(egui::Event::PointerButton {
            pos,
            button: egui::PointerButton::Primary,
            pressed,
            modifiers: Default::default(),
        });
    }
}

/// The scan's mask files by name, with their bytes.
fn masks_of(scan: &Path) -> Vec<(std::ffi::OsString, Vec<u8>)> {
    let Ok(entries) = std::fs::read_dir(scan.join("masks")) else { return Vec::new() };
    let mut masks: Vec<_> = entries
        .map(|e| e.expect("entry").path())
        .map(|p| (p.file_name().expect("name").to_owned(), std::fs::read(&p).expect("mask")))
        .collect();
    masks.sort();
    masks
}

/// With `FMOV_STUDIO_SCREENS=DIR`, saves the current screen as DIR/NAME.png (for the README; the
/// screens after a reconstruction hold timings, so they are not compared as snapshots).
fn save_screen(h: &mut Harness<'_, StudioApp>, name: &str) {
    if let Some(dir) = std::env::var_os("FMOV_STUDIO_SCREENS") {
        let image = h.render().expect("render");
        image.save(Path::new(&dir).join(format!("{name}.png"))).expect("save screen");
    }
}

#[test]
fn a_user_seeds_a_mask_reconstructs_and_exports() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = demo_copy(tmp.path(), false);
    let times = Rc::new(RefCell::new(Vec::new()));
    let mut h = timed_harness(scan.clone(), times.clone());
    h.run();
    h.snapshot("opened_without_masks");

    // A left click on the object in the frame view seeds the mask; the tracker carries it through.
    let (cx, cy) = object_centre();
    click_frame_at(&mut h, cx, cy);
    wait_idle(&mut h, Duration::from_secs(120));
    assert!(h.state().log().iter().any(|l| l.contains("masks written")), "{:?}", h.state().log());
    let masks = std::fs::read_dir(scan.join("masks")).expect("masks").count();
    assert_eq!(masks, 60, "every frame got a mask");
    assert!(scan.join("keyframes.json").is_file(), "the click is kept as a keyframe");
    h.snapshot("mask_seeded");

    // A short known-pose reconstruction in the background; the poses then show in the timeline.
    h.state_mut().set_steps(120);
    h.get_by_label("known poses").click();
    h.get_by_label("Reconstruct").click();
    h.run_steps(2);
    assert!(h.state().busy(), "the reconstruction runs in the background");
    times.borrow_mut().clear();
    // Pause holds the optimiser between two steps; Resume lets it go on.
    h.get_by_label("Pause").click();
    let settle = |h: &mut Harness<'_, StudioApp>| {
        for _ in 0..6 {
            std::thread::sleep(Duration::from_millis(50));
            h.step();
        }
        h.state().progress()
    };
    let held = settle(&mut h);
    assert_eq!(settle(&mut h), held, "no step while paused");
    h.get_by_label("Resume").click();
    wait_idle(&mut h, Duration::from_secs(300));
    // The UI thread never waits for the optimiser: its passes stay within a 60 Hz frame meanwhile.
    let mut passes = times.borrow().clone();
    passes.sort();
    let p95 = passes[passes.len() * 95 / 100];
    println!(
        "{} UI passes during the reconstruction: median {:?}, 95th percentile {p95:?}",
        passes.len(),
        passes[passes.len() / 2]
    );
    assert!(passes.len() > 10 && p95 < Duration::from_millis(16), "95th percentile {p95:?}");
    let result = h.state().result().unwrap_or_else(|| panic!("no result; log: {:?}", h.state().log()));
    assert_eq!(result.poses.iter().flatten().count(), 60);
    assert!(result.folder.join("mesh.glb").is_file());
    let metrics = result.metrics.as_ref().expect("the demo has ground truth: metrics are shown");
    assert!(metrics.auc_ate > 9.9, "known poses: {}", metrics.auc_ate);
    assert!(metrics.hd_rmse_mm.is_some());
    let scored_auc = metrics.auc_ate;
    // The 3D view opens on the result: every frame's camera is drawn.
    assert_eq!(h.state().cameras_in_view(), 60);
    let view = h.get_by_label("3D view").rect();
    save_screen(&mut h, "reconstructed_3d");
    // The GPU view draws the mesh as solid shaded triangles: around the view's centre (the scene's
    // centre) every pixel is surface, in several shades; the painter's points would leave gaps.
    let screen = h.render().expect("render");
    let ppp = h.ctx.pixels_per_point();
    let (cx, cy) = ((view.center().x * ppp) as i64, (view.center().y * ppp) as i64);
    let mut shades = std::collections::BTreeSet::new();
    for dy in -6..=6 {
        for dx in -6..=6 {
            let p = screen.get_pixel((cx + dx) as u32, (cy + dy) as u32).0;
            assert!(p[..3].iter().any(|&v| v.abs_diff(25) > 12), "background at ({dx}, {dy}) from the centre: {p:?}");
            shades.insert(p[..3].to_vec());
        }
    }
    assert!(shades.len() > 5, "a flat patch, not a shaded surface: {shades:?}");

    h.get_by_label("Export GLB").click();
    h.run();
    let exported = scan.join("studio/result/export.glb");
    assert!(exported.is_file(), "{:?}", h.state().log());
    let mesh = fmov_core::mesh::TriMesh::load(&exported).expect("the exported GLB loads");
    assert!(mesh.triangles.len() > 1000 && mesh.colors.is_some());

    // The textured mesh and the poses for other tools.
    assert!(result_folder(&scan).join("mesh_textured.glb").is_file(), "{:?}", h.state().log());
    let textured = tmp.path().join("textured.obj");
    h.state_mut().export_textured(&textured);
    assert!(textured.is_file() && tmp.path().join("textured.png").is_file(), "{:?}", h.state().log());
    h.state_mut().export_poses(false, &tmp.path().join("ns"));
    assert!(tmp.path().join("ns/transforms.json").is_file(), "{:?}", h.state().log());
    h.state_mut().export_poses(true, &tmp.path().join("colmap"));
    assert!(tmp.path().join("colmap/sparse/0/images.txt").is_file(), "{:?}", h.state().log());

    // An export path that cannot be written is reported, and nothing else changes.
    h.state_mut().export_mesh(Path::new("/nonexistent/folder/mesh.glb"));
    assert!(h.state().log().last().is_some_and(|l| l.starts_with("error: export failed")), "{:?}", h.state().log());

    // The user picks pose-free and frame 23: both are kept for the next session.
    h.get_by_label("pose-free").click();
    h.state_mut().select_frame(23);
    h.run();

    // Reopening the scan reopens the project where it was left: clicks, masks, the last result, the
    // mode and the frame.
    let reopened = StudioApp::open(scan.clone());
    assert_eq!((reopened.mode(), reopened.frame()), (fmov_studio::jobs::Mode::PoseFree, 23));
    assert_eq!(reopened.result().map(|r| r.poses.iter().flatten().count()), Some(60));
    assert_eq!(reopened.cameras_in_view(), 60);
    let again = reopened.result().and_then(|r| r.metrics.as_ref()).expect("the reopened result keeps its metrics");
    assert_eq!(again.auc_ate, scored_auc);
}

/// Ctrl+Z undoes the last click's masks, whichever frame it was on, back to the first click.
#[test]
fn ctrl_z_undoes_the_last_click_and_ctrl_shift_z_redoes_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = demo_copy(tmp.path(), false);
    let mut h = harness(scan.clone());
    h.run();
    let (cx, cy) = object_centre();
    click_frame_at(&mut h, cx, cy);
    wait_idle(&mut h, Duration::from_secs(120));
    let seeded = masks_of(&scan);
    assert_eq!(seeded.len(), 60, "{:?}", h.state().log());
    // A second click, on the scene in a corner: masks the user wants back as they were.
    click_frame_at(&mut h, 12.0, 12.0);
    wait_idle(&mut h, Duration::from_secs(120));
    let second = masks_of(&scan);
    assert_ne!(second, seeded, "the second click changed nothing: this tests nothing");

    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run();
    assert_eq!(masks_of(&scan), seeded, "the first click's masks are back; log: {:?}", h.state().log());
    assert!(h.state().log().iter().any(|l| l.starts_with("undone")), "{:?}", h.state().log());
    save_screen(&mut h, "undone");
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run();
    assert!(masks_of(&scan).is_empty(), "no masks before the first click");
    assert!(!scan.join("keyframes.json").exists());
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run();
    assert!(h.state().log().last().is_some_and(|l| l.contains("nothing to undo")), "{:?}", h.state().log());

    // Ctrl+Shift+Z walks the same chain forward: the first click's masks, then the second's.
    let redo = egui::Modifiers::COMMAND | egui::Modifiers::SHIFT;
    h.key_press_modifiers(redo, egui::Key::Z);
    h.run();
    assert_eq!(masks_of(&scan), seeded, "redo brings the first click's masks back; log: {:?}", h.state().log());
    h.key_press_modifiers(redo, egui::Key::Z);
    h.run();
    assert_eq!(masks_of(&scan), second, "redo brings the second click's masks back");
    h.key_press_modifiers(redo, egui::Key::Z);
    h.run();
    assert!(h.state().log().last().is_some_and(|l| l.contains("nothing to redo")), "{:?}", h.state().log());
    assert_eq!(masks_of(&scan), second);
}

#[test]
fn importing_an_image_folder_opens_the_new_scan() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let photos = tmp.path().join("photos");
    copy_dir(&fmov_studio::demo_scan().join("frames"), &photos);
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).expect("mkdir");
    let mut h = harness(demo_copy(tmp.path(), true));
    h.run();

    // A folder with no images: a clear message, and the open scan stays.
    h.state_mut().import(empty.clone());
    wait_idle(&mut h, Duration::from_secs(30));
    let log = h.state().log().join("\n");
    assert!(log.contains("holds no images") && log.contains("empty"), "{log}");

    h.state_mut().import(photos);
    wait_idle(&mut h, Duration::from_secs(120));
    let log = h.state().log().join("\n");
    assert!(log.contains("uncalibrated"), "no EXIF: the 60-degree guess is announced: {log}");
    let scan = tmp.path().join("photos_scan");
    assert_eq!(fmov_core::scan::Scan::open(&scan).expect("the new scan").len(), 60);
    h.get_by_label("photos_scan");
    // The guess is corrected from a calibration: camera.json holds the new intrinsics.
    let k = fmov_core::camera::Intrinsics::centred(480, 360, 460.0);
    h.state_mut().set_intrinsics(k);
    let saved = fmov_core::scan::Scan::open(&scan).expect("scan").camera.intrinsics;
    assert_eq!((saved.fx, saved.fy, saved.cx, saved.cy), (460.0, 460.0, 239.5, 179.5));
}

/// A project reopened with a result that lost track of frames and ended blurred: the Result panel
/// says so (the lost frames are also marked on the timeline).
#[test]
fn a_reopened_result_says_it_lost_track() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = demo_copy(tmp.path(), true);
    let result = result_folder(&scan);
    std::fs::create_dir_all(&result).expect("result folder");
    // The demo's own mesh and poses stand in for a reconstruction; the diagnosis is what is tested.
    let mesh = fmov_core::mesh::TriMesh::load(&scan.join("gt/mesh.ply")).expect("demo mesh");
    mesh.save(&result.join("mesh.glb")).expect("mesh.glb");
    std::fs::copy(scan.join("gt/poses.json"), result.join("poses.json")).expect("poses");
    std::fs::write(
        result.join("frames.json"),
        r#"{"lost_frames": [3, 4, 5], "held_frames": [], "blurred_surface": true}"#,
    )
    .expect("frames.json");
    let mut h = harness(scan);
    h.run();
    h.get_by_label("3 frames lost track (marked on the timeline)");
    h.get_by_label("The surface stayed blurred: the poses are likely off");
    save_screen(&mut h, "result_lost_track");
}

#[test]
fn a_folder_that_is_not_a_scan_says_why() {
    // A fixed path, so that the message (which names it) is the same in every run.
    let mut h = harness(PathBuf::from("/nonexistent/fmov-studio-test/scan"));
    h.run();
    h.get_by_label("This folder cannot be opened as a scan");
    h.snapshot("not_a_scan");
}

#[test]
fn a_capture_is_previewed_and_recorded_into_a_new_scan() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = demo_copy(tmp.path(), true);
    let mut h = harness(scan.clone());
    h.run();
    // These machines have no camera: the search says so (a machine with one lists it instead).
    h.get_by_label("Find webcams").click();
    h.run();
    let listed =
        h.query_by_label_contains("no camera found").is_some() || h.query_by_label_contains("Preview").is_some();
    assert!(listed, "the webcam search shows its outcome");

    // A stand-in source (the capture path is the same as a webcam's after opening it).
    let frames: Vec<image::RgbImage> =
        (0..5).map(|i| image::open(scan.join(format!("frames/{i:06}.jpg"))).expect("frame").to_rgb8()).collect();
    h.state_mut().start_capture(Box::new(move || {
        Ok(Box::new(fmov_studio::capture::FrameList::new(frames)) as Box<dyn fmov_studio::capture::FrameSource>)
    }));
    let step_for = |h: &mut Harness<'_, StudioApp>, ms: u64| {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(ms) {
            std::thread::sleep(Duration::from_millis(20));
            h.step();
        }
    };
    step_for(&mut h, 200);
    assert!(h.state().capturing());
    h.get_by_label("Record").click();
    step_for(&mut h, 300);
    h.get_by_label("Stop recording").click();
    step_for(&mut h, 300);
    let log = h.state().log().join("\n");
    assert!(log.contains("recorded") && log.contains("uncalibrated"), "{log}");
    // The recording opened as the current scan: frames with an uncalibrated 60-degree camera.
    let recorded = std::fs::read_dir(tmp.path())
        .expect("dir")
        .map(|e| e.expect("entry").path())
        .find(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("capture-")))
        .expect("a capture folder beside the scan");
    let opened = fmov_core::scan::Scan::open(&recorded).expect("the recording is a scan");
    assert!(opened.len() >= 3, "{} frames recorded", opened.len());
    let k = opened.camera.intrinsics;
    assert!((k.fx - 0.5 * 480.0 / 30f64.to_radians().tan()).abs() < 1e-6);
    assert!(!h.state().capturing());
}
