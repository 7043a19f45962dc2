//! `--segmenter`, `--tracker` and `--matcher`: an ONNX plugin (a manifest path) in the slot, or the
//! built-in method when the flag is absent.

use anyhow::Result;
use fmov_core::masks::segment::{GraphCutConfig, GraphCutSegmenter, Segmenter};
use fmov_core::masks::track::{BuiltinTracker, MaskTracker};
use fmov_core::matching::Matcher;
use fmov_core::matching::builtin::BuiltinMatcher;
use std::path::Path;

/// `keyframe_motion` is the built-in segmenter's `--keyframe-motion`.
pub fn segmenter(manifest: Option<&Path>, keyframe_motion: bool) -> Result<Box<dyn Segmenter>> {
    let Some(path) = manifest else {
        let config = GraphCutConfig { keyframe_motion, ..GraphCutConfig::default() };
        return Ok(Box::new(GraphCutSegmenter::new(config)));
    };
    #[cfg(feature = "onnx")]
    return Ok(Box::new(fmov_plugins::OnnxSegmenter::load(path)?));
    #[cfg(not(feature = "onnx"))]
    Err(without_plugins("--segmenter", path))
}

pub fn tracker(manifest: Option<&Path>) -> Result<Box<dyn MaskTracker>> {
    let Some(path) = manifest else { return Ok(Box::new(BuiltinTracker::default())) };
    #[cfg(feature = "onnx")]
    return Ok(Box::new(fmov_plugins::OnnxPropagator::load(path)?));
    #[cfg(not(feature = "onnx"))]
    Err(without_plugins("--tracker", path))
}

pub fn matcher(manifest: Option<&Path>, interval: usize) -> Result<Box<dyn Matcher>> {
    let Some(path) = manifest else { return Ok(Box::new(BuiltinMatcher::new(interval))) };
    #[cfg(feature = "onnx")]
    return Ok(Box::new(fmov_plugins::OnnxMatcher::load(path)?));
    #[cfg(not(feature = "onnx"))]
    Err(without_plugins("--matcher", path))
}

#[cfg(not(feature = "onnx"))]
fn without_plugins(flag: &str, path: &Path) -> anyhow::Error {
    anyhow::anyhow!(
        "{flag} {}: this fmov was built without ONNX plugins (--no-default-features); rebuild it with the \
         default features, e.g. `cargo build --release`",
        path.display()
    )
}
