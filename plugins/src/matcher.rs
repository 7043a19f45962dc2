//! Matcher: two grey frames -> matched keypoints, in either of the two output layouts of the field:
//! LoFTR-style (`keypoints0`, `keypoints1`, `confidence`: row i of each is one match) or
//! LightGlue-style (`keypoints0`, `keypoints1` per image plus `matches` index pairs and `scores`).

use crate::PluginError;
use crate::input_frame::InputFrame;
use crate::manifest::{Manifest, PluginRole};
use crate::runtime::{InputWant, OnnxModel, OutputWant, Outputs};
use crate::segmenter::image_dims;
use fmov_core::matching::{Match, MatchError, MatchFrame, Matcher};
use std::path::Path;

#[derive(Debug)]
pub struct OnnxMatcher {
    manifest: Manifest,
    model: OnnxModel,
}

impl OnnxMatcher {
    pub fn load(path: &Path) -> Result<Self, PluginError> {
        let manifest = Manifest::read_for(path, PluginRole::Matcher)?;
        let Some(spec) = &manifest.model else { unreachable!("Manifest::read validates a matcher's model") };
        let image = image_dims(&manifest, 1);
        let model = OnnxModel::load(
            path,
            &manifest.model_path(spec),
            spec,
            &[InputWant::new("image0", image.clone(), true), InputWant::new("image1", image, true)],
            &[
                OutputWant { meaning: "keypoints0", required: true },
                OutputWant { meaning: "keypoints1", required: true },
                OutputWant { meaning: "matches", required: false },
                OutputWant { meaning: "scores", required: false },
                OutputWant { meaning: "confidence", required: false },
            ],
        )?;
        Ok(Self { manifest, model })
    }

    /// Matches between two grey frames (levels 0..255) of the same size, in frame pixels.
    pub fn match_grey(&self, a: &MatchFrame, b: &MatchFrame) -> Result<Vec<Match>, PluginError> {
        let frame = InputFrame::new(&self.manifest, a.width, a.height);
        let image0 = frame.grey_tensor(&self.manifest, &a.grey);
        let image1 = frame.grey_tensor(&self.manifest, &b.grey);
        let out = self.model.run(&|meaning, _| if meaning == "image0" { image0.clone() } else { image1.clone() })?;
        let points = |meaning: &str| -> Result<Vec<[f32; 2]>, PluginError> {
            let o = out.require(meaning)?;
            if o.shape.last() != Some(&2) {
                return Err(out.bad_shape(o, "[N, 2] or [1, N, 2] keypoints (x, y)"));
            }
            Ok(o.data
                .chunks_exact(2)
                .map(|p| {
                    let (x, y) = frame.to_frame(f64::from(p[0]), f64::from(p[1]));
                    [x as f32, y as f32]
                })
                .collect())
        };
        let (k0, k1) = (points("keypoints0")?, points("keypoints1")?);
        let pairs = pairs(&out, k0.len(), k1.len())?;
        Ok(pairs
            .into_iter()
            .filter(|(_, _, c)| *c >= self.manifest.min_confidence)
            .map(|(i, j, confidence)| Match { a: k0[i], b: k1[j], confidence: confidence.clamp(0.0, 1.0) })
            .collect())
    }
}

/// (index in keypoints0, index in keypoints1, confidence) for every match the model reports.
fn pairs(out: &Outputs, n0: usize, n1: usize) -> Result<Vec<(usize, usize, f32)>, PluginError> {
    let confidence = out.get("scores").or_else(|| out.get("confidence"));
    let conf = |k: usize| confidence.and_then(|c| c.data.get(k).copied()).unwrap_or(1.0);
    let Some(matches) = out.get("matches") else {
        if n0 != n1 {
            return Err(PluginError::Run {
                path: out.path().to_path_buf(),
                reason: format!(
                    "keypoints0 has {n0} points and keypoints1 {n1}: without a `matches` output, row i of both is one match"
                ),
            });
        }
        return Ok((0..n0).map(|i| (i, i, conf(i))).collect());
    };
    let cols = *matches.shape.last().unwrap_or(&0);
    if cols < 2 {
        return Err(out.bad_shape(matches, "[M, 2] (or [M, 3] with a batch column first) index pairs"));
    }
    let mut result = Vec::new();
    for (k, row) in matches.data.chunks_exact(cols).enumerate() {
        let (i, j) = (row[cols - 2], row[cols - 1]);
        // LightGlue pads with -1 for unmatched points.
        if i < 0.0 || j < 0.0 {
            continue;
        }
        let (i, j) = (i as usize, j as usize);
        if i >= n0 || j >= n1 {
            return Err(PluginError::Run {
                path: out.path().to_path_buf(),
                reason: format!("match {k} pairs keypoint {i} with {j}, but there are {n0} and {n1} keypoints"),
            });
        }
        result.push((i, j, conf(k)));
    }
    Ok(result)
}

impl Matcher for OnnxMatcher {
    fn name(&self) -> String {
        format!("onnx:{}", self.manifest.name)
    }

    fn match_pair(&self, a: &MatchFrame, b: &MatchFrame) -> Result<Vec<Match>, MatchError> {
        self.match_grey(a, b).map_err(|e| MatchError::Matcher { frame: a.index, reason: e.to_string() })
    }
}
