//! The studio driven as a user would, headless (egui_kittest on Mesa's software Vulkan): open the demo
//! scan, click to seed a mask, let the tracker run, reconstruct, see the poses, export a GLB.

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use fmov_studio::StudioApp;
use std::path::{Path, PathBuf};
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
    Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .wgpu()
        .build_ui_state(|ui, app: &mut StudioApp| app.ui(ui), StudioApp::open(scan))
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

#[test]
fn a_user_seeds_a_mask_reconstructs_and_exports() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = demo_copy(tmp.path(), false);
    let mut h = harness(scan.clone());
    h.run();
    h.snapshot("opened_without_masks");

    // A left click on the object in the frame view seeds the mask; the tracker carries it through.
    let view = h.get_by_label("frame view").rect();
    let (cx, cy) = object_centre();
    let scale = view.width() / 480.0;
    let pos = view.min + egui::vec2(cx, cy) * scale;
    h.hover_at(pos);
    h.event(egui::Event::PointerButton {
        pos,
        button: egui::PointerButton::Primary,
        pressed: true,
        modifiers: Default::default(),
    });
    h.event(egui::Event::PointerButton {
        pos,
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: Default::default(),
    });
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
    wait_idle(&mut h, Duration::from_secs(300));
    let result = h.state().result().unwrap_or_else(|| panic!("no result; log: {:?}", h.state().log()));
    assert_eq!(result.poses.iter().flatten().count(), 60);
    assert!(result.folder.join("mesh.glb").is_file());

    h.get_by_label("Export GLB").click();
    h.run();
    let exported = scan.join("studio/result/export.glb");
    assert!(exported.is_file(), "{:?}", h.state().log());
    let mesh = fmov_core::mesh::TriMesh::load(&exported).expect("the exported GLB loads");
    assert!(mesh.triangles.len() > 1000 && mesh.colors.is_some());
}

#[test]
fn a_folder_that_is_not_a_scan_says_why() {
    // A fixed path, so that the message (which names it) is the same in every run.
    let mut h = harness(PathBuf::from("/nonexistent/fmov-studio-test/scan"));
    h.run();
    h.get_by_label("This folder cannot be opened as a scan");
    h.snapshot("not_a_scan");
}
