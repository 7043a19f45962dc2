//! The plugin slots run the tiny models of `models/` (made by `models/make_models.py`): tract agrees
//! with onnxruntime on them, each role gives the output its model's known behaviour implies, and every
//! mismatch between a manifest and its model is an error naming the file and the tensor.

use fmov_core::masks::segment::Segmenter;
use fmov_core::masks::track::{MaskTracker, Reference};
use fmov_core::masks::{Click, Mask};
use fmov_core::matching::{MatchFrame, Matcher};
use fmov_plugins::manifest::ModelSpec;
use fmov_plugins::runtime::{Dim, InputWant, OnnxModel, OutputWant};
use fmov_plugins::{OnnxMatcher, OnnxPropagator, OnnxSegmenter, PluginError};
use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/models")
}

#[derive(serde::Deserialize)]
struct RefTensor {
    name: String,
    shape: Vec<usize>,
    data: Vec<f32>,
}

#[derive(serde::Deserialize)]
struct RefCase {
    inputs: Vec<RefTensor>,
    outputs: Vec<RefTensor>,
}

fn leak(s: &str) -> &'static str {
    Box::leak(s.to_string().into_boxed_str())
}

#[test]
fn tract_agrees_with_onnxruntime_on_every_model() {
    let text = std::fs::read_to_string(models().join("reference.json")).expect("reference.json");
    let cases: std::collections::BTreeMap<String, RefCase> = serde_json::from_str(&text).expect("reference json");
    assert_eq!(cases.len(), 6);
    for (file, case) in &cases {
        let spec = ModelSpec {
            file: file.into(),
            inputs: case.inputs.iter().map(|t| (t.name.clone(), t.name.clone())).collect(),
            outputs: case.outputs.iter().map(|t| (t.name.clone(), t.name.clone())).collect(),
        };
        // Inputs listed in reverse: the loader must feed them by name, not by position.
        let wants: Vec<InputWant> = case
            .inputs
            .iter()
            .rev()
            .map(|t| InputWant {
                // SAM's orig_im_size decides the output's shape: frozen, as the segmenter freezes it.
                frozen: (t.name == "orig_im_size").then(|| t.data.clone()),
                ..InputWant::new(leak(&t.name), t.shape.iter().map(|d| Dim::Exact(*d)).collect(), true)
            })
            .collect();
        let reads: Vec<OutputWant> =
            case.outputs.iter().map(|t| OutputWant { meaning: leak(&t.name), required: true }).collect();
        let model = OnnxModel::load(Path::new("test.json"), &models().join(file), &spec, &wants, &reads)
            .unwrap_or_else(|e| panic!("{file}: {e}"));
        let out = model
            .run(&|meaning, _| {
                case.inputs.iter().find(|t| t.name == meaning).map(|t| t.data.clone()).unwrap_or_default()
            })
            .unwrap_or_else(|e| panic!("{file}: {e}"));
        for expected in &case.outputs {
            let got = out.require(&expected.name).expect("output");
            assert_eq!(got.shape, expected.shape, "{file} {}", expected.name);
            // Relative to the value: the disc's logits reach the hundreds.
            let worst = got
                .data
                .iter()
                .zip(&expected.data)
                .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{file} {}: off by {worst} (relative)", expected.name);
        }
    }
}

/// A frame whose left half is bright and right half dark.
fn half_bright(w: u32, h: u32, split: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, _| if x < split { Rgb([210, 200, 190]) } else { Rgb([40, 50, 45]) })
}

#[test]
fn the_segmenter_maps_clicks_and_masks_through_the_models_input_frame() {
    let seg = OnnxSegmenter::load(&models().join("segmenter.json")).expect("segmenter");
    assert_eq!(seg.name(), "onnx:tiny test segmenter");
    // 64 x 48 into 32 x 32, longest side: scale 0.5, rows 24..32 of the input are padding.
    let image = half_bright(64, 48, 32);
    let click = Click { x: 26.0, y: 20.0, positive: true };
    let mask = seg.segment(&image, &[click], None).expect("segment");
    // The model's disc has radius 8 input pixels = 16 frame pixels, cut to the bright half.
    let mut expected = Mask::empty(64, 48);
    for y in 0..48 {
        for x in 0..32 {
            let (dx, dy) = (x as f32 - click.x, y as f32 - click.y);
            expected.data[y * 64 + x] = dx * dx + dy * dy < 16.0 * 16.0;
        }
    }
    let iou = mask.iou(&expected);
    assert!(iou > 0.9, "iou {iou}");
    assert!((32..64).all(|x| (0..48).all(|y| !mask.data[y * 64 + x])), "the dark half is never object");
    // On the dark half the (normalised) embeddings are negative: nothing is object.
    let dark = seg.segment(&image, &[Click { x: 50.0, y: 20.0, positive: true }], None).expect("segment");
    assert!(dark.data.iter().all(|v| !v), "normalisation lost: dark pixels came out as object");
    // The same frame again uses the cached embeddings and gives the same mask.
    assert_eq!(seg.segment(&image, &[click], None).expect("segment"), mask);
}

#[test]
fn a_sam_style_decoder_sizes_its_masks_from_orig_im_size() {
    // SAM's full decoder interface: mask_input and has_mask_input fed empty, orig_im_size frozen per
    // frame size, masks returned at the frame's size. Stretched 64 x 48 -> 32 x 32, the model's disc
    // of radius 8 is an ellipse of 16 x 12 frame pixels.
    let seg = OnnxSegmenter::load(&models().join("segmenter_sam.json")).expect("segmenter");
    let click = Click { x: 22.0, y: 24.0, positive: true };
    for (w, h) in [(64, 48), (48, 64)] {
        let image = half_bright(w, h, w / 2);
        let mask = seg.segment(&image, &[click], None).expect("segment");
        let (rx, ry) = (16.0 * w as f32 / 64.0, 12.0 * h as f32 / 48.0);
        let mut expected = Mask::empty(w as usize, h as usize);
        for y in 0..h as usize {
            for x in 0..(w / 2) as usize {
                let (dx, dy) = ((x as f32 - click.x) / rx, (y as f32 - click.y) / ry);
                expected.data[y * w as usize + x] = dx * dx + dy * dy < 1.0;
            }
        }
        let iou = mask.iou(&expected);
        assert!(iou > 0.9, "{w} x {h}: iou {iou}");
    }
}

#[test]
fn the_segmenter_refuses_clicks_it_cannot_use() {
    let seg = OnnxSegmenter::load(&models().join("segmenter.json")).expect("segmenter");
    let image = half_bright(64, 48, 32);
    let neg_only = seg.segment(&image, &[Click { x: 5.0, y: 5.0, positive: false }], None);
    assert!(neg_only.is_err());
    let outside = seg.segment(&image, &[Click { x: 70.0, y: 5.0, positive: true }], None);
    assert!(outside.expect_err("outside").to_string().contains("outside"));
    // More clicks than the decoder's 4 points: the first positive click and the latest others are used.
    let many: Vec<Click> = (0..7).map(|i| Click { x: 20.0 + i as f32, y: 20.0, positive: i % 2 == 0 }).collect();
    assert!(seg.segment(&image, &many, None).is_ok());
}

fn square(w: u32, h: u32, x0: u32, y0: u32, side: u32) -> (RgbImage, Mask) {
    let inside = |x: u32, y: u32| (x0..x0 + side).contains(&x) && (y0..y0 + side).contains(&y);
    let image = RgbImage::from_fn(w, h, |x, y| if inside(x, y) { Rgb([230, 220, 200]) } else { Rgb([30, 40, 35]) });
    let mut mask = Mask::empty(w as usize, h as usize);
    for y in 0..h {
        for x in 0..w {
            mask.data[(y * w + x) as usize] = inside(x, y);
        }
    }
    (image, mask)
}

#[test]
fn the_propagator_carries_the_mask_as_its_model_moves_it() {
    let prop = OnnxPropagator::load(&models().join("propagator.json")).expect("propagator");
    // 64 x 64 into 32 x 32 (stretch): the model's 2-pixel shift is 4 frame pixels.
    let (from, from_mask) = square(64, 64, 16, 16, 24);
    let (to, to_mask) = square(64, 64, 20, 16, 24);
    let reference = Reference { image: &from, mask: &from_mask, clicks: &[] };
    let mask = prop.propagate(&from, &from_mask, &to, reference).expect("propagate");
    let (moved, stayed) = (mask.iou(&to_mask), mask.iou(&from_mask));
    assert!(moved > 0.9 && moved > stayed + 0.1, "iou with the moved square {moved}, with the old one {stayed}");
}

fn grey_frame(index: usize, level: f32, mask: bool) -> MatchFrame {
    MatchFrame { index, width: 64, height: 64, grey: vec![level; 64 * 64], mask: vec![mask; 64 * 64] }
}

#[test]
fn the_matcher_reads_loftr_and_lightglue_outputs_in_frame_pixels() {
    // image1 is brighter by 0.1 (normalised): the models move their keypoints by 1 input pixel = 2
    // frame pixels to the right.
    let (a, b) = (grey_frame(0, 100.0, true), grey_frame(1, 125.5, true));
    let grid: Vec<f32> = (4..32).step_by(4).map(|u| (u as f32 + 0.5) * 2.0 - 0.5).collect();
    let loftr = OnnxMatcher::load(&models().join("matcher_loftr.json")).expect("loftr");
    let matches = loftr.match_pair(&a, &b).expect("match");
    // Confidences run 0.5..1 in steps of 0.5 / 48 over the 49 grid points; min_confidence 0.6 keeps
    // points 10..48.
    assert_eq!(matches.len(), 39);
    for m in &matches {
        assert!(grid.iter().any(|g| (g - m.a[0]).abs() < 1e-3) && grid.iter().any(|g| (g - m.a[1]).abs() < 1e-3));
        assert!((m.b[0] - m.a[0] - 2.0).abs() < 0.02 && (m.b[1] - m.a[1]).abs() < 1e-4, "{m:?}");
        assert!(m.confidence >= 0.6);
    }
    let lightglue = OnnxMatcher::load(&models().join("matcher_lightglue.json")).expect("lightglue");
    let matches = lightglue.match_pair(&a, &b).expect("match");
    assert_eq!(matches.len(), 25, "every other of the 49 points is matched");
    for m in &matches {
        assert!((m.b[0] - m.a[0] - 2.0).abs() < 1e-4 && (m.b[1] - m.a[1]).abs() < 1e-4, "{m:?}");
        assert!((m.confidence - 0.8).abs() < 1e-6);
    }
}

/// A copy of a committed manifest with its model paths made absolute and `edit` applied.
fn edited_manifest(dir: &Path, name: &str, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let text = std::fs::read_to_string(models().join(name)).expect("manifest");
    let mut json: serde_json::Value = serde_json::from_str(&text).expect("json");
    for key in ["encoder", "decoder", "model"] {
        if let Some(file) = json.get_mut(key).and_then(|m| m.get_mut("file")) {
            let absolute = models().join(file.as_str().expect("file"));
            *file = serde_json::Value::String(absolute.display().to_string());
        }
    }
    edit(&mut json);
    let path = dir.join(name);
    std::fs::write(&path, json.to_string()).expect("write");
    path
}

fn error_of<T: std::fmt::Debug>(r: Result<T, PluginError>) -> String {
    r.expect_err("must be refused").to_string()
}

#[test]
fn a_model_that_does_not_match_its_manifest_is_refused_naming_the_tensor_and_shapes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let wrong_size = edited_manifest(dir.path(), "segmenter.json", |j| j["input_size"] = serde_json::json!([16, 16]));
    let e = error_of(OnnxSegmenter::load(&wrong_size));
    assert!(e.contains("seg_encoder.onnx") && e.contains("`image`"), "{e}");
    assert!(e.contains("[1, 3, 32, 32]") && e.contains("[1, 3, 16, 16]"), "{e}");

    let wrong_layout = edited_manifest(dir.path(), "propagator.json", |j| j["layout"] = serde_json::json!("nhwc"));
    let e = error_of(OnnxPropagator::load(&wrong_layout));
    assert!(e.contains("propagator.onnx") && e.contains("[1, 32, 32, 3]"), "{e}");

    let wrong_name =
        edited_manifest(dir.path(), "matcher_loftr.json", |j| j["model"]["inputs"]["image1"] = "pixels".into());
    let e = error_of(OnnxMatcher::load(&wrong_name));
    assert!(e.contains("`pixels`") && e.contains("image0") && e.contains("image1"), "{e}");

    let wrong_output =
        edited_manifest(dir.path(), "matcher_loftr.json", |j| j["model"]["outputs"]["confidence"] = "conf".into());
    let e = error_of(OnnxMatcher::load(&wrong_output));
    assert!(e.contains("`conf`") && e.contains("keypoints0"), "{e}");

    let unknown_meaning =
        edited_manifest(dir.path(), "propagator.json", |j| j["model"]["inputs"]["depth"] = "image".into());
    let e = error_of(OnnxPropagator::load(&unknown_meaning));
    assert!(e.contains("\"depth\"") && e.contains("prev_mask"), "{e}");
}

#[test]
fn broken_plugins_get_errors_that_name_the_file_and_the_fix() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = edited_manifest(dir.path(), "propagator.json", |j| j["model"]["file"] = "nowhere.onnx".into());
    let e = error_of(OnnxPropagator::load(&missing));
    assert!(e.contains("nowhere.onnx") && e.contains("not found"), "{e}");

    let garbage = dir.path().join("garbage.onnx");
    std::fs::write(&garbage, b"this is not a protobuf at all").expect("write");
    let corrupt =
        edited_manifest(dir.path(), "propagator.json", |j| j["model"]["file"] = garbage.display().to_string().into());
    let e = error_of(OnnxPropagator::load(&corrupt));
    assert!(e.contains("garbage.onnx") && e.contains("not a model"), "{e}");

    let e = error_of(OnnxMatcher::load(&models().join("segmenter.json")));
    assert!(e.contains("segmenter plugin") && e.contains("takes a matcher"), "{e}");

    let bad_json = dir.path().join("bad.json");
    std::fs::write(&bad_json, "{ \"format\": ").expect("write");
    let e = error_of(OnnxSegmenter::load(&bad_json));
    assert!(e.contains("bad.json") && e.contains("not a valid plugin manifest"), "{e}");

    let grey_means =
        edited_manifest(dir.path(), "propagator.json", |j| j["normalise"]["mean"] = serde_json::json!([0.5]));
    let e = error_of(OnnxPropagator::load(&grey_means));
    assert!(e.contains("3 mean"), "{e}");
}
