//! ONNX model slots of fmov: a promptable segmenter (SAM-style encoder + decoder), a mask propagator
//! and a matcher (LoFTR / LightGlue style), each described by a JSON manifest (README, "ONNX plugins")
//! and run by tract, pure Rust, offline. Each implements the core's trait for its role, so the CLI
//! and the studio use a plugin wherever they use the built-in method. Kept as its own crate so that
//! tract (a ~13 min build) never slows down the core's build and tests.

pub mod input_frame;
pub mod manifest;
pub mod matcher;
pub mod propagator;
pub mod runtime;
pub mod segmenter;

pub use manifest::{Manifest, PluginRole};
pub use matcher::OnnxMatcher;
pub use propagator::OnnxPropagator;
pub use segmenter::OnnxSegmenter;

use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PluginError {
    #[error("{}: {reason}", path.display())]
    Manifest { path: PathBuf, reason: String },
    #[error("{}: model file not found (named in {}; paths are relative to the manifest's folder)", path.display(), manifest.display())]
    ModelFile { path: PathBuf, manifest: PathBuf },
    #[error("{}: not a model tract can load: {reason}", path.display())]
    Load { path: PathBuf, reason: String },
    #[error("{}: {reason}; fix the tensor names in the manifest", path.display())]
    Tensor { path: PathBuf, reason: String },
    #[error(
        "{}: input `{tensor}` ({meaning}) is {model} in the model, but the manifest implies {expected}; \
         fix \"input_size\" / \"layout\" in the manifest or export the model for that shape",
        path.display()
    )]
    Shape { path: PathBuf, tensor: String, meaning: String, model: String, expected: String },
    #[error("{}: running the model failed: {reason}", path.display())]
    Run { path: PathBuf, reason: String },
}

impl From<PluginError> for fmov_core::masks::MaskError {
    fn from(e: PluginError) -> Self {
        Self::Model(e.to_string())
    }
}
