//! ONNX model slots of fmov: promptable segmenter, mask propagator and matcher, each described by a JSON
//! manifest. Filled in by the masks-and-matches issue; kept as its own crate so that the ONNX runtime
//! (tract, a ~13 min build) never slows down the core's build and tests.

/// The roles a plugin model can fill.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PluginRole {
    /// SAM-style promptable segmenter: image encoder + prompt decoder.
    Segmenter,
    /// Previous frame + previous mask + current frame -> mask logits.
    Propagator,
    /// Two grey images -> keypoints, matches and confidences.
    Matcher,
}
