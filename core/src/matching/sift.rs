//! The built-in matcher: SIFT keypoints and descriptors (kornia-imgproc's port of OpenCV's SIFT) on
//! the object's crop of each frame, matched with Lowe's ratio test and a mutual-nearest check.

use super::{Match, MatchError, MatchFrame, Matcher};
use kornia_imgproc::features::{FirstOctave, SiftConfig, SiftWorkspace, l2_sq, sift_detect_and_compute};
use rayon::prelude::*;

/// Pixels of image around the mask's bounding box that the detector sees (SIFT's descriptor window).
const CROP_MARGIN: usize = 16;

#[derive(Debug, Clone, Copy)]
pub struct SiftMatcherConfig {
    /// Lowe's ratio on descriptor distances.
    pub ratio: f32,
    /// Upsample the crop 2x first (OpenCV's default): about twice the keypoints on small objects.
    pub double_resolution: bool,
    pub contrast_threshold: f64,
}

impl Default for SiftMatcherConfig {
    fn default() -> Self {
        Self { ratio: 0.75, double_resolution: true, contrast_threshold: 0.02 }
    }
}

#[derive(Debug, Clone, Default)]
struct Features {
    points: Vec<[f32; 2]>,
    descriptors: Vec<f32>,
}

impl Features {
    fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * 128..(i + 1) * 128]
    }

    /// The nearest and second-nearest of these features to descriptor `q`: (index of the nearest,
    /// its squared distance, the second's squared distance); the first of equals wins.
    fn nearest_two(&self, q: &[f32]) -> (usize, f32, f32) {
        let (mut best, mut second, mut bi) = (f32::MAX, f32::MAX, 0);
        for i in 0..self.points.len() {
            let d = l2_sq(q, self.descriptor(i));
            if d < best {
                (second, best, bi) = (best, d, i);
            } else if d < second {
                second = d;
            }
        }
        (bi, best, second)
    }
}

/// Keypoints inside the mask only: one frame's features, computed once by `prepare`.
#[derive(Debug, Default)]
pub struct SiftMatcher {
    pub config: SiftMatcherConfig,
    features: Vec<Features>,
}

impl SiftMatcher {
    pub fn new(config: SiftMatcherConfig) -> Self {
        Self { config, features: Vec::new() }
    }

    fn detect(&self, frame: &MatchFrame, ws: &mut SiftWorkspace) -> Result<Features, MatchError> {
        let Some((x0, y0, x1, y1)) = frame.mask_box() else { return Ok(Features::default()) };
        let (x0, y0) = (x0.saturating_sub(CROP_MARGIN), y0.saturating_sub(CROP_MARGIN));
        let (x1, y1) = ((x1 + CROP_MARGIN).min(frame.width - 1), (y1 + CROP_MARGIN).min(frame.height - 1));
        let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
        let mut crop = Vec::with_capacity(cw * ch);
        for y in y0..=y1 {
            crop.extend_from_slice(&frame.grey[y * frame.width + x0..=y * frame.width + x1]);
        }
        let cfg = SiftConfig { contrast_threshold: self.config.contrast_threshold, ..SiftConfig::default() };
        let octave = if self.config.double_resolution { FirstOctave::Double } else { FirstOctave::Native };
        let found = sift_detect_and_compute(ws, &crop, cw, ch, &cfg, octave, usize::MAX, false)
            .map_err(|e| MatchError::Matcher { frame: frame.index, reason: e.to_string() })?;
        let mut out = Features::default();
        for (k, kp) in found.keypoints.iter().enumerate() {
            let (x, y) = (kp.x + x0 as f32, kp.y + y0 as f32);
            if frame.in_mask(x, y) {
                out.points.push([x, y]);
                out.descriptors.extend_from_slice(&found.descriptors[k * 128..(k + 1) * 128]);
            }
        }
        Ok(out)
    }

    /// Ratio-test passes of `sample` of b's descriptors (evenly spread over its list) against all of a's.
    pub fn probe_features(&self, a: usize, b: usize, sample: usize) -> Option<usize> {
        let (fa, fb) = (self.features.get(a)?, self.features.get(b)?);
        let (na, nb) = (fa.points.len(), fb.points.len());
        if na < 2 || nb == 0 || sample == 0 {
            return Some(0);
        }
        let r2 = self.config.ratio * self.config.ratio;
        let stride = (nb as f64 / sample as f64).max(1.0);
        let picks = (0..sample.min(nb)).map(|k| ((k as f64 * stride) as usize).min(nb - 1));
        Some(
            picks
                .filter(|&j| {
                    let (_, best, second) = fa.nearest_two(fb.descriptor(j));
                    best < r2 * second
                })
                .count(),
        )
    }
}

impl Matcher for SiftMatcher {
    fn name(&self) -> String {
        "sift".into()
    }

    fn prepare(&mut self, frames: &[MatchFrame]) -> Result<(), MatchError> {
        let features: Result<Vec<Features>, MatchError> =
            frames.par_iter().map_init(SiftWorkspace::new, |ws, f| self.detect(f, ws)).collect();
        self.features = features?;
        Ok(())
    }

    fn match_pair(&self, a: &MatchFrame, b: &MatchFrame) -> Result<Vec<Match>, MatchError> {
        let missing = |f: &MatchFrame| MatchError::Matcher { frame: f.index, reason: "not prepared".into() };
        let fa = self.features.get(a.index).ok_or_else(|| missing(a))?;
        let fb = self.features.get(b.index).ok_or_else(|| missing(b))?;
        let (na, nb) = (fa.points.len(), fb.points.len());
        if na < 2 || nb < 2 {
            return Ok(Vec::new());
        }
        // Each of a's features' best and second-best neighbour in b; the mutual check needs b's
        // nearest neighbour in a only for the matches that pass the ratio test (a few hundred of b's
        // features, not all: half the work of a full second pass).
        let ab: Vec<(usize, f32, f32)> = (0..na).map(|i| fb.nearest_two(fa.descriptor(i))).collect();
        let nearest_in_a = |j: usize| fa.nearest_two(fb.descriptor(j)).0;
        let r2 = self.config.ratio * self.config.ratio;
        let mut out = Vec::new();
        for (i, &(j, best, second)) in ab.iter().enumerate() {
            if best >= r2 * second || nearest_in_a(j) != i {
                continue;
            }
            // Confidence from the ratio test's margin: 1 for an unambiguous match, 0 at the threshold.
            let ratio = (best / second.max(f32::MIN_POSITIVE)).sqrt();
            let confidence = (1.0 - ratio / self.config.ratio).clamp(0.0, 1.0);
            out.push(Match { a: fa.points[i], b: fb.points[j], confidence });
        }
        Ok(out)
    }

    fn probe(&self, a: &MatchFrame, b: &MatchFrame, sample: usize) -> Option<usize> {
        self.probe_features(a.index, b.index, sample)
    }
}
