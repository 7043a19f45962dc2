//! The JSON manifest that describes a plugin: its role, model files, image input size, pre-processing,
//! and which of each model's tensors means what (README, "ONNX plugins").

use crate::PluginError;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Manifest format version this build reads.
pub const MANIFEST_VERSION: u32 = 1;

/// The roles a plugin model can fill.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PluginRole {
    /// SAM-style promptable segmenter: image encoder + prompt decoder.
    Segmenter,
    /// Previous frame + previous mask + current frame -> mask logits.
    Propagator,
    /// Two grey images -> keypoints, matches and confidences.
    Matcher,
}

impl PluginRole {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Segmenter => "segmenter",
            Self::Propagator => "propagator",
            Self::Matcher => "matcher",
        }
    }
}

/// How a frame is fitted into the model's input size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Resize {
    /// Scaled to the input size in both directions (aspect ratio not kept).
    #[default]
    Stretch,
    /// Longest side scaled to the input size, the rest padded with zeros at the bottom / right (SAM).
    LongestSide,
}

/// Memory layout of image tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    #[default]
    Nchw,
    Nhwc,
}

/// value = (pixel / 255 - mean) / std, per channel (3 values for colour inputs, 1 for grey).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Normalise {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// One ONNX file and the meaning of its tensors: role-defined meaning -> the model's tensor name.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    pub file: PathBuf,
    pub inputs: BTreeMap<String, String>,
    pub outputs: BTreeMap<String, String>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always "fmov-plugin".
    pub format: String,
    pub version: u32,
    pub role: PluginRole,
    /// Shown in progress output and recorded in matches.json.
    pub name: String,
    /// Width and height of the model's image inputs.
    pub input_size: [usize; 2],
    #[serde(default)]
    pub resize: Resize,
    #[serde(default)]
    pub layout: Layout,
    pub normalise: Normalise,
    /// Mask logits above this are object (segmenter, propagator).
    #[serde(default)]
    pub mask_threshold: f32,
    /// Matches below this confidence are dropped (matcher).
    #[serde(default)]
    pub min_confidence: f32,
    /// Segmenter: the image encoder and the prompt decoder. Propagator and matcher: `model`.
    #[serde(default)]
    pub encoder: Option<ModelSpec>,
    #[serde(default)]
    pub decoder: Option<ModelSpec>,
    #[serde(default)]
    pub model: Option<ModelSpec>,
    /// Where the manifest was read from: model files are relative to its folder.
    #[serde(skip)]
    pub path: PathBuf,
}

impl Manifest {
    pub fn read(path: &Path) -> Result<Self, PluginError> {
        let invalid = |reason: String| PluginError::Manifest { path: path.to_path_buf(), reason };
        let text = std::fs::read_to_string(path).map_err(|e| invalid(format!("cannot read it: {e}")))?;
        let mut manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| invalid(format!("not a valid plugin manifest: {e}")))?;
        manifest.path = path.to_path_buf();
        manifest.validate().map_err(invalid)?;
        Ok(manifest)
    }

    fn validate(&self) -> Result<(), String> {
        if self.format != "fmov-plugin" {
            return Err(format!("\"format\" is {:?}; a plugin manifest has \"format\": \"fmov-plugin\"", self.format));
        }
        if self.version != MANIFEST_VERSION {
            return Err(format!(
                "version {} is not supported; this fmov reads version {MANIFEST_VERSION}",
                self.version
            ));
        }
        if self.input_size.contains(&0) {
            return Err("\"input_size\" must be [width, height] with both above 0".into());
        }
        let channels = self.image_channels();
        let n = &self.normalise;
        if n.mean.len() != channels || n.std.len() != channels {
            return Err(format!(
                "a {} takes {channels}-channel images: \"normalise\" needs {channels} mean and {channels} std values",
                self.role.as_str()
            ));
        }
        if n.std.iter().any(|s| !s.is_finite() || *s == 0.0) || n.mean.iter().any(|m| !m.is_finite()) {
            return Err("\"normalise\": std values must be finite and non-zero, means finite".into());
        }
        let wanted: &[&str] = match self.role {
            PluginRole::Segmenter => &["encoder", "decoder"],
            PluginRole::Propagator | PluginRole::Matcher => &["model"],
        };
        for (key, spec) in [("encoder", &self.encoder), ("decoder", &self.decoder), ("model", &self.model)] {
            match (wanted.contains(&key), spec.is_some()) {
                (true, false) => return Err(format!("a {} needs a \"{key}\" entry", self.role.as_str())),
                (false, true) => {
                    return Err(format!(
                        "a {} has no \"{key}\" entry (it takes {})",
                        self.role.as_str(),
                        wanted.join(" and ")
                    ));
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// Colour channels of the image inputs: the matcher sees grey images, the others RGB.
    pub fn image_channels(&self) -> usize {
        if self.role == PluginRole::Matcher { 1 } else { 3 }
    }

    /// A model file's path (relative paths are relative to the manifest's folder).
    pub fn model_path(&self, spec: &ModelSpec) -> PathBuf {
        if spec.file.is_absolute() {
            spec.file.clone()
        } else {
            self.path.parent().unwrap_or(Path::new(".")).join(&spec.file)
        }
    }

    /// Reads a manifest and checks it is for `role`.
    pub fn read_for(path: &Path, role: PluginRole) -> Result<Self, PluginError> {
        let manifest = Self::read(path)?;
        if manifest.role != role {
            return Err(PluginError::Manifest {
                path: path.to_path_buf(),
                reason: format!("this is a {} plugin; this slot takes a {}", manifest.role.as_str(), role.as_str()),
            });
        }
        Ok(manifest)
    }
}
