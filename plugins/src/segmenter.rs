//! SAM-style promptable segmenter: an image encoder run once per frame (cached for repeated clicks)
//! and a prompt decoder taking the clicks as points with labels.

use crate::PluginError;
use crate::input_frame::{InputFrame, plane_size};
use crate::manifest::{Layout, Manifest, PluginRole};
use crate::runtime::{Dim, InputWant, OnnxModel, OutputWant};
use fmov_core::masks::segment::Segmenter;
use fmov_core::masks::{Click, Mask, MaskError};
use image::RgbImage;
use std::hash::{Hash, Hasher};
use std::path::Path;
use std::sync::Mutex;

/// Points the decoder takes when the model leaves the count open; clicks beyond it keep the first
/// positive click and the latest others.
const DEFAULT_POINTS: usize = 8;

#[derive(Debug)]
pub struct OnnxSegmenter {
    manifest: Manifest,
    encoder: OnnxModel,
    decoder: OnnxModel,
    points: usize,
    /// The last frame's embeddings: clicking again on the same frame skips the encoder.
    cache: Mutex<Option<(u64, Vec<f32>)>>,
}

pub fn image_dims(manifest: &Manifest, channels: usize) -> Vec<Dim> {
    let [w, h] = manifest.input_size;
    match manifest.layout {
        Layout::Nchw => vec![Dim::Exact(1), Dim::Exact(channels), Dim::Exact(h), Dim::Exact(w)],
        Layout::Nhwc => vec![Dim::Exact(1), Dim::Exact(h), Dim::Exact(w), Dim::Exact(channels)],
    }
}

impl OnnxSegmenter {
    pub fn load(path: &Path) -> Result<Self, PluginError> {
        let manifest = Manifest::read_for(path, PluginRole::Segmenter)?;
        let (Some(enc), Some(dec)) = (&manifest.encoder, &manifest.decoder) else {
            unreachable!("Manifest::read validates a segmenter's encoder and decoder")
        };
        let encoder = OnnxModel::load(
            path,
            &manifest.model_path(enc),
            enc,
            &[InputWant::new("image", image_dims(&manifest, 3), true)],
            &[OutputWant { meaning: "embeddings", required: true }],
        )?;
        let embedding_dims = match encoder.output_shape("embeddings") {
            Some(shape) => shape.into_iter().map(Dim::Exact).collect(),
            None => vec![Dim::Model; 4],
        };
        let decoder = OnnxModel::load(
            path,
            &manifest.model_path(dec),
            dec,
            &[
                InputWant::new("embeddings", embedding_dims, true),
                InputWant::new("point_coords", vec![Dim::Exact(1), Dim::Default(DEFAULT_POINTS), Dim::Exact(2)], true),
                InputWant::new("point_labels", vec![Dim::Exact(1), Dim::Default(DEFAULT_POINTS)], true),
                InputWant::new("mask_input", vec![Dim::Model; 4], false),
                InputWant::new("has_mask_input", vec![Dim::Default(1)], false),
                // Its value sizes the output masks: frozen, checked at load with the input size.
                InputWant {
                    frozen: Some(vec![manifest.input_size[1] as f32, manifest.input_size[0] as f32]),
                    ..InputWant::new("orig_im_size", vec![Dim::Default(2)], false)
                },
            ],
            &[OutputWant { meaning: "mask_logits", required: true }, OutputWant { meaning: "scores", required: false }],
        )?;
        let points = decoder.input_shape("point_coords").map_or(DEFAULT_POINTS, |s| s[1]);
        let labels = decoder.input_shape("point_labels").map_or(points, |s| s[1]);
        if labels != points {
            return Err(PluginError::Manifest {
                path: path.to_path_buf(),
                reason: format!("the decoder takes {points} point coordinates but {labels} point labels"),
            });
        }
        Ok(Self { manifest, encoder, decoder, points, cache: Mutex::new(None) })
    }

    fn embeddings(&self, frame: &InputFrame, image: &RgbImage) -> Result<Vec<f32>, PluginError> {
        let mut hasher = std::collections::hash_map::DefaultHasher::new();
        image.as_raw().hash(&mut hasher);
        image.dimensions().hash(&mut hasher);
        let key = hasher.finish();
        if let Ok(cache) = self.cache.lock()
            && let Some((k, e)) = cache.as_ref()
            && *k == key
        {
            return Ok(e.clone());
        }
        let tensor = frame.rgb_tensor(&self.manifest, image);
        let out = self.encoder.run(&|_, _| tensor.clone())?;
        let embeddings = out.require("embeddings")?.data.clone();
        if let Ok(mut cache) = self.cache.lock() {
            *cache = Some((key, embeddings.clone()));
        }
        Ok(embeddings)
    }

    /// The clicks as the decoder's points: at most `points`, padded with SAM's (0, 0, -1).
    fn prompt(&self, frame: &InputFrame, clicks: &[Click]) -> (Vec<f32>, Vec<f32>) {
        let mut chosen: Vec<&Click> = clicks.iter().collect();
        if chosen.len() > self.points {
            let first = clicks.iter().position(|c| c.positive).unwrap_or(0);
            let mut rest: Vec<&Click> =
                clicks.iter().enumerate().filter(|(i, _)| *i != first).map(|(_, c)| c).collect();
            rest.drain(..rest.len() + 1 - self.points);
            chosen = std::iter::once(&clicks[first]).chain(rest).collect();
        }
        let mut coords = Vec::with_capacity(2 * self.points);
        let mut labels = Vec::with_capacity(self.points);
        for c in &chosen {
            let (u, v) = frame.to_input(f64::from(c.x), f64::from(c.y));
            coords.extend([u as f32, v as f32]);
            labels.push(if c.positive { 1.0 } else { 0.0 });
        }
        while labels.len() < self.points {
            coords.extend([0.0, 0.0]);
            labels.push(-1.0);
        }
        (coords, labels)
    }

    pub fn segment_image(&self, image: &RgbImage, clicks: &[Click]) -> Result<Mask, MaskError> {
        let (w, h) = (image.width() as usize, image.height() as usize);
        if !clicks.iter().any(|c| c.positive) {
            return Err(MaskError::NoObjectClick);
        }
        if let Some(c) = clicks.iter().find(|c| !(c.x >= 0.0 && c.y >= 0.0 && c.x < w as f32 && c.y < h as f32)) {
            return Err(MaskError::ClickOutside { x: c.x, y: c.y, width: w, height: h });
        }
        let frame = InputFrame::new(&self.manifest, w, h);
        let embeddings = self.embeddings(&frame, image)?;
        let (coords, labels) = self.prompt(&frame, clicks);
        let out = self.decoder.run(&|meaning, shape| match meaning {
            "embeddings" => embeddings.clone(),
            "point_coords" => coords.clone(),
            "point_labels" => labels.clone(),
            "orig_im_size" => vec![h as f32, w as f32],
            // No mask prompt: SAM's has_mask_input = 0 with an all-zero mask_input.
            _ => vec![0.0; shape.iter().product()],
        })?;
        let logits = out.require("mask_logits")?;
        let Some((oh, ow)) = plane_size(&logits.shape, self.manifest.layout).filter(|_| !logits.data.is_empty()) else {
            return Err(out.bad_shape(logits, "[..., height, width] mask logits").into());
        };
        let planes = logits.data.len() / (oh * ow);
        // Multi-mask output: the plane the model scores best.
        let best = out
            .get("scores")
            .filter(|s| s.data.len() == planes)
            .and_then(|s| s.data.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i))
            .unwrap_or(0);
        let plane = &logits.data[best * oh * ow..(best + 1) * oh * ow];
        Ok(frame.logits_to_mask(plane, ow, oh, self.manifest.mask_threshold))
    }
}

impl Segmenter for OnnxSegmenter {
    fn name(&self) -> String {
        format!("onnx:{}", self.manifest.name)
    }

    /// A promptable model decides from the clicks alone; the prior is not fed back to it.
    fn segment(&self, image: &RgbImage, clicks: &[Click], _prior: Option<&Mask>) -> Result<Mask, MaskError> {
        self.segment_image(image, clicks)
    }
}
