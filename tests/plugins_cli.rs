//! `fmov masks --segmenter/--tracker` and `fmov matches --matcher` with the tiny ONNX plugins of
//! `plugins/tests/models`: the models' known behaviour shows up in the scan's masks and matches, and a
//! plugin that does not fit its model fails cleanly, naming the tensor.

#![cfg(feature = "onnx")]

mod common;

use common::*;
use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};

fn plugin(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("plugins/tests/models").join(name)
}

const FRAMES: u32 = 6;
const SIDE: u32 = 24;

/// Where the bright square of frame k starts: it moves 4 px right per frame, as the tiny propagator
/// moves masks (2 pixels of its 32 x 32 input).
fn square_x(k: u32) -> u32 {
    8 + 4 * k
}

/// A 64 x 64 scan of a bright square moving right on a dark background.
fn square_scan(dir: &Path) -> PathBuf {
    let scan = dir.join("square");
    std::fs::create_dir_all(scan.join("frames")).expect("frames");
    std::fs::write(
        scan.join("camera.json"),
        r#"{"fx": 60, "fy": 60, "cx": 31.5, "cy": 31.5, "width": 64, "height": 64}"#,
    )
    .expect("camera");
    for k in 0..FRAMES {
        let x0 = square_x(k);
        let img = RgbImage::from_fn(64, 64, |x, y| {
            if (x0..x0 + SIDE).contains(&x) && (20..20 + SIDE).contains(&y) { Rgb([220; 3]) } else { Rgb([30, 35, 40]) }
        });
        img.save(scan.join(format!("frames/{k:06}.png"))).expect("frame");
    }
    scan
}

#[test]
fn masks_and_matches_run_through_onnx_plugins() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = square_scan(dir.path());
    let click = format!("{},{}", square_x(0) + SIDE / 2, 20 + SIDE / 2);
    let out = fmov(&[
        "masks",
        path_str(&scan),
        "--click",
        &click,
        "--segmenter",
        path_str(&plugin("segmenter.json")),
        "--tracker",
        path_str(&plugin("propagator.json")),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("onnx:tiny test segmenter") && text.contains("onnx:tiny test propagator"), "{text}");
    // Frame 0 is the segmenter's disc (radius 16 px) cut to the square; the propagator then carries it
    // along with the square, frame by frame.
    for k in 0..FRAMES {
        let mask = image::open(scan.join(format!("masks/{k:06}.png"))).expect("mask").to_luma8();
        let inside = |x: u32, y: u32| (square_x(k)..square_x(k) + SIDE).contains(&x) && (20..20 + SIDE).contains(&y);
        let (mut hit, mut outside) = (0, 0);
        for (x, y, p) in mask.enumerate_pixels() {
            match (p.0[0] > 127, inside(x, y)) {
                (true, true) => hit += 1,
                (true, false) => outside += 1,
                _ => {}
            }
        }
        assert!(hit > 300 && outside < 30, "frame {k}: {hit} pixels on the square, {outside} off it");
    }

    // The tiny matchers move their keypoint grid right by the change in mean brightness: frames that
    // get brighter, with masks over the whole grid.
    for k in 0..FRAMES {
        RgbImage::from_pixel(64, 64, Rgb([60 + 13 * k as u8; 3]))
            .save(scan.join(format!("frames/{k:06}.png")))
            .expect("frame");
        image::GrayImage::from_pixel(64, 64, image::Luma([255]))
            .save(scan.join(format!("masks/{k:06}.png")))
            .expect("mask");
    }
    let out =
        fmov(&["matches", path_str(&scan), "--interval", "2", "--matcher", path_str(&plugin("matcher_loftr.json"))]);
    assert!(out.status.success(), "{}", stderr(&out));
    let set = read_json(&scan.join("matches.json"));
    assert_eq!(set["matcher"], "onnx:tiny test matcher (LoFTR outputs)");
    let pairs = set["pairs"].as_array().expect("pairs");
    assert!(!pairs.is_empty(), "no pair kept: {set}");
    for pair in pairs {
        for m in pair["matches"].as_array().expect("matches") {
            let v: Vec<f64> = m.as_array().expect("match").iter().map(|x| x.as_f64().expect("number")).collect();
            // 13 / 255 brighter per frame: 10 x 0.051 = 0.51 input pixels = 1.02 frame pixels per frame.
            let gap = pair["b"].as_f64().expect("b") - pair["a"].as_f64().expect("a");
            assert!((v[2] - v[0] - 1.02 * gap).abs() < 0.05 && (v[3] - v[1]).abs() < 1e-3, "{v:?}");
        }
    }
}

#[test]
fn a_plugin_that_does_not_fit_its_model_fails_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = square_scan(dir.path());
    let text = std::fs::read_to_string(plugin("segmenter.json")).expect("manifest");
    let models = plugin("").display().to_string();
    let wrong = text.replace("[32, 32]", "[48, 48]").replace("\"seg_", &format!("\"{models}/seg_"));
    let manifest = dir.path().join("wrong.json");
    std::fs::write(&manifest, wrong).expect("write");
    let out = fmov(&["masks", path_str(&scan), "--click", "20,30", "--segmenter", path_str(&manifest)]);
    let err = assert_clean_failure(&out);
    assert!(err.contains("`image`") && err.contains("[1, 3, 32, 32]") && err.contains("[1, 3, 48, 48]"), "{err}");
    assert!(!scan.join("masks").exists(), "nothing is written when the plugin cannot load");

    let out = fmov(&["matches", path_str(&scan), "--matcher", path_str(&dir.path().join("none.json"))]);
    let err = assert_clean_failure(&out);
    assert!(err.contains("none.json") && err.contains("cannot read"), "{err}");
}
