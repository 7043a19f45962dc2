//! Mask propagator: previous frame + its mask + the current frame -> the current frame's mask logits.

use crate::PluginError;
use crate::input_frame::{InputFrame, plane_size};
use crate::manifest::{Manifest, PluginRole};
use crate::runtime::{Dim, InputWant, OnnxModel, OutputWant};
use crate::segmenter::image_dims;
use fmov_core::masks::track::{MaskTracker, Reference};
use fmov_core::masks::{Mask, MaskError};
use image::RgbImage;
use std::path::Path;

#[derive(Debug)]
pub struct OnnxPropagator {
    manifest: Manifest,
    model: OnnxModel,
}

impl OnnxPropagator {
    pub fn load(path: &Path) -> Result<Self, PluginError> {
        let manifest = Manifest::read_for(path, PluginRole::Propagator)?;
        let Some(spec) = &manifest.model else { unreachable!("Manifest::read validates a propagator's model") };
        let image = image_dims(&manifest, 3);
        let mask: Vec<Dim> = image_dims(&manifest, 1);
        let model = OnnxModel::load(
            path,
            &manifest.model_path(spec),
            spec,
            &[
                InputWant::new("prev_image", image.clone(), true),
                InputWant::new("prev_mask", mask, true),
                InputWant::new("image", image, true),
            ],
            &[OutputWant { meaning: "mask_logits", required: true }],
        )?;
        Ok(Self { manifest, model })
    }
}

impl MaskTracker for OnnxPropagator {
    fn name(&self) -> String {
        format!("onnx:{}", self.manifest.name)
    }

    fn propagate(
        &self,
        from: &RgbImage,
        from_mask: &Mask,
        to: &RgbImage,
        _reference: Reference,
    ) -> Result<Mask, MaskError> {
        let (w, h) = (to.width() as usize, to.height() as usize);
        if from.dimensions() != to.dimensions() || (from_mask.width, from_mask.height) != (w, h) {
            return Err(MaskError::SizeMismatch { expected: (w, h), found: (from_mask.width, from_mask.height) });
        }
        let frame = InputFrame::new(&self.manifest, w, h);
        let prev_image = frame.rgb_tensor(&self.manifest, from);
        let prev_mask = frame.mask_tensor(self.manifest.layout, from_mask);
        let image = frame.rgb_tensor(&self.manifest, to);
        let out = self.model.run(&|meaning, _| match meaning {
            "prev_image" => prev_image.clone(),
            "prev_mask" => prev_mask.clone(),
            _ => image.clone(),
        })?;
        let logits = out.require("mask_logits")?;
        let Some((oh, ow)) = plane_size(&logits.shape, self.manifest.layout).filter(|_| !logits.data.is_empty()) else {
            return Err(out.bad_shape(logits, "[..., height, width] mask logits").into());
        };
        Ok(frame.logits_to_mask(&logits.data[..oh * ow], ow, oh, self.manifest.mask_threshold))
    }
}
