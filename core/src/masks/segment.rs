//! Click segmentation: image + positive/negative clicks (+ optionally a prior mask) -> object mask.
//!
//! The built-in [`GraphCutSegmenter`] is GrabCut-style: colour mixtures for object and background,
//! a contrast-sensitive Potts smoothness term, the minimum cut by [`super::maxflow`], re-estimated a
//! few rounds. Clicks are hard constraints; the object is the part of the cut connected to the
//! positive clicks (or to the prior).

use super::gmm::Gmm;
use super::maxflow::Graph;
use super::{Click, Mask, MaskError};
use image::RgbImage;
use rayon::prelude::*;

/// What something other than colour says about each pixel (by row-major index), from -1 (the
/// background) to 1 (the object): in tracking, the motions (`motion::MotionEvidence`).
pub trait Evidence: Sync {
    fn at(&self, pixel: usize) -> f32;
}

/// Proposes a mask for one image.
pub trait Segmenter: Send + Sync {
    fn name(&self) -> String;
    /// `prior`, when given, is where the object probably is (a tracker's prediction, or the frame's
    /// mask before a correction); `clicks` then correct it.
    fn segment(&self, image: &RgbImage, clicks: &[Click], prior: Option<&Mask>) -> Result<Mask, MaskError>;

    /// Whether [`Segmenter::segment_with_evidence`] weighs its evidence (a learned model that does
    /// not, as a SAM plugin, is not asked twice).
    fn weighs_evidence(&self) -> bool {
        false
    }

    /// As [`Segmenter::segment`], with what something other than colour says about each pixel (on a
    /// fresh keyframe: the motion to its neighbouring frame, `keyframe::flow_evidence`).
    fn segment_with_evidence(
        &self,
        image: &RgbImage,
        clicks: &[Click],
        prior: Option<&Mask>,
        _evidence: &dyn Evidence,
    ) -> Result<Mask, MaskError> {
        self.segment(image, clicks, prior)
    }
}

#[derive(Debug, Clone, Copy)]
pub struct GraphCutConfig {
    /// Mixture components per model.
    pub components: usize,
    /// Rounds of model re-estimation and cut.
    pub rounds: usize,
    /// Weight of the smoothness term (GrabCut's gamma).
    pub smoothness: f32,
    /// Radius (pixels) around a click that is fixed to its label.
    pub click_radius: f32,
    /// Without a prior: the first object model comes from this radius around the positive clicks,
    /// as a fraction of the image diagonal, the first background model from everything else.
    pub seed_radius: f32,
    /// With a prior: only this band (fraction of the prior's bounding-box diagonal, at least 6 px)
    /// around its boundary is decided again; the rest keeps the prior's label.
    pub prior_band: f32,
    /// Colour tolerance (8-bit levels) of the patch a negative click fixes to the background.
    pub negative_patch_colour: f32,
    /// With models learned elsewhere (tracking): the lowest object log-likelihood a colour gets, so
    /// that a colour neither model knows (a side of the object turning into view) is the object's
    /// unless the background, learned from the frame itself, explains it. RGB in 0..1: a uniform
    /// density over the colour cube is 0.
    pub unknown_colour_floor: f64,
    /// In tracking: the cost (log-likelihood units) of going against [`Evidence`] of 1 or -1 (the
    /// motions': a side of the object turning into view, whose colours the background model may
    /// know from elsewhere in the scene, newly covers the background).
    pub evidence_weight: f32,
    /// Cut a fresh keyframe again with the motion to the next frame (`keyframe::segment_keyframe`;
    /// `fmov masks --keyframe-motion`). Off by default: better first cuts, tracked scans no better
    /// (README, "Masks").
    pub keyframe_motion: bool,
    /// The weight of that motion's evidence, which must outweigh colour models learned from one
    /// click's disk (3, 6 and 12 measured: 6 best).
    pub keyframe_evidence_weight: f32,
}

impl Default for GraphCutConfig {
    fn default() -> Self {
        Self {
            components: 5,
            rounds: 3,
            smoothness: 50.0,
            click_radius: 4.0,
            seed_radius: 0.04,
            prior_band: 0.12,
            negative_patch_colour: 30.0,
            unknown_colour_floor: -3.0,
            evidence_weight: 3.0,
            keyframe_motion: false,
            keyframe_evidence_weight: 6.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fixed {
    Free,
    Object,
    Background,
}

#[derive(Debug, Default)]
pub struct GraphCutSegmenter {
    pub config: GraphCutConfig,
}

impl GraphCutSegmenter {
    pub fn new(config: GraphCutConfig) -> Self {
        Self { config }
    }

    /// Re-decides the band around `prior`'s boundary with colour models learned elsewhere and,
    /// when given, other evidence (weighed by [`GraphCutConfig::evidence_weight`]).
    pub fn refine_with_models(
        &self,
        image: &RgbImage,
        prior: &Mask,
        models: (&Gmm, &Gmm),
        evidence: Option<&dyn Evidence>,
    ) -> Result<Mask, MaskError> {
        self.segment_inner(image, &[], Some(prior), Some(Models { fg: models.0, bg: models.1, evidence }), None)
    }
}

/// The pixels no farther than `r` from a point.
fn disc_pixels(w: usize, h: usize, (px, py): (f32, f32), r: f32) -> Vec<usize> {
    let (x0, y0) = ((px - r).floor().max(0.0) as usize, (py - r).floor().max(0.0) as usize);
    let (x1, y1) = (((px + r).ceil() as usize).min(w - 1), ((py + r).ceil() as usize).min(h - 1));
    (y0..=y1)
        .flat_map(|y| (x0..=x1).map(move |x| (x, y)))
        .filter(|&(x, y)| near_any(x, y, &[(px, py)], r))
        .map(|(x, y)| y * w + x)
        .collect()
}

/// Chessboard-free Euclidean-ish distance: exact distance to the nearest of a few points.
fn near_any(x: usize, y: usize, points: &[(f32, f32)], r: f32) -> bool {
    points.iter().any(|&(px, py)| (x as f32 - px).powi(2) + (y as f32 - py).powi(2) <= r * r)
}

impl Segmenter for GraphCutSegmenter {
    fn name(&self) -> String {
        if self.config.keyframe_motion { "builtin graph cut + keyframe motion" } else { "builtin graph cut" }.into()
    }

    fn segment(&self, image: &RgbImage, clicks: &[Click], prior: Option<&Mask>) -> Result<Mask, MaskError> {
        self.segment_inner(image, clicks, prior, None, None)
    }

    fn weighs_evidence(&self) -> bool {
        self.config.keyframe_motion
    }

    fn segment_with_evidence(
        &self,
        image: &RgbImage,
        clicks: &[Click],
        prior: Option<&Mask>,
        evidence: &dyn Evidence,
    ) -> Result<Mask, MaskError> {
        self.segment_inner(image, clicks, prior, None, Some(evidence))
    }
}

/// Models learned elsewhere, for a cut without re-estimation (tracking).
#[derive(Clone, Copy)]
struct Models<'a> {
    fg: &'a Gmm,
    bg: &'a Gmm,
    evidence: Option<&'a dyn Evidence>,
}

impl GraphCutSegmenter {
    fn segment_inner(
        &self,
        image: &RgbImage,
        clicks: &[Click],
        prior: Option<&Mask>,
        models: Option<Models>,
        evidence: Option<&dyn Evidence>,
    ) -> Result<Mask, MaskError> {
        let (w, h) = (image.width() as usize, image.height() as usize);
        if let Some(p) = prior
            && (p.width != w || p.height != h)
        {
            return Err(MaskError::SizeMismatch { expected: (w, h), found: (p.width, p.height) });
        }
        for c in clicks {
            if !(c.x >= 0.0 && c.y >= 0.0 && (c.x as usize) < w && (c.y as usize) < h) {
                return Err(MaskError::ClickOutside { x: c.x, y: c.y, width: w, height: h });
            }
        }
        let pos: Vec<(f32, f32)> = clicks.iter().filter(|c| c.positive).map(|c| (c.x, c.y)).collect();
        let neg: Vec<(f32, f32)> = clicks.iter().filter(|c| !c.positive).map(|c| (c.x, c.y)).collect();
        let prior = prior.filter(|p| p.area() > 0);
        if pos.is_empty() && prior.is_none() {
            return Err(MaskError::NoObjectClick);
        }
        let rgb: Vec<[u8; 3]> = image.pixels().map(|p| p.0).collect();
        let cfg = &self.config;
        let diag = ((w * w + h * h) as f32).sqrt();

        // What is fixed, and the first labelling.
        let mut fixed = vec![Fixed::Free; w * h];
        match prior {
            // Tracking: the prior is right but for its boundary, which is decided again in a band.
            Some(p) if clicks.is_empty() => {
                fix_all_but_a_band(&p.data, w, h, cfg.prior_band, &mut fixed);
                let label = p.data.clone();
                self.rounds(&rgb, w, h, fixed, label, models, None, true, &pos, &neg)
            }
            // A correction with negative clicks only: the mask is right but for what they land on.
            // That goes (the part of the mask a click lands in when it is not the mask's largest, or
            // else the smooth region and the patch of its colour around the click), and nothing else
            // changes: cutting again, over the frame or a band, with models learned from this frame
            // alone put back the fingers that tracking (the keyframe's colours, the motions) had
            // left out.
            Some(p) if pos.is_empty() => {
                let trimmed = without_stray_parts_clicked(&p.data, w, h, &neg);
                let mut marked = marked_smooth_regions(&rgb, w, h, &trimmed, &neg);
                // And the patch of the click's colour around it, as on a fresh frame (a textured
                // region has no smooth one).
                let r = patch_radius(cfg, w, h);
                for &(x, y) in &neg {
                    for i in similar_patch(&rgb, w, h, (x as usize, y as usize), cfg.negative_patch_colour, r) {
                        marked[i] = true;
                    }
                }
                let data = trimmed.iter().zip(&marked).map(|(t, m)| *t && !*m).collect();
                Ok(Mask { width: w, height: h, data })
            }
            // Positive clicks, on a fresh frame or as a correction of its mask: the whole image is
            // decided again, starting from the mask (if any) and discs around the clicks.
            _ => {
                // Of an old mask, at first, only the parts the positive clicks land in are trusted,
                // less what its negative clicks land on (as far as that reaches smoothly); its other
                // parts are weighed against the cut the clicks give (`parts_kept_beside`).
                let clicked: Vec<usize> = pos.iter().map(|&(x, y)| y as usize * w + x as usize).collect();
                let marked = prior.map(|p| marked_smooth_regions(&rgb, w, h, &p.data, &neg));
                let kept = prior.zip(marked.as_ref()).map(|(p, marked)| {
                    let clicked = super::distance::connected_to(&p.data, w, h, &clicked);
                    clicked.iter().zip(marked).map(|(k, m)| *k && !*m).collect::<Vec<bool>>()
                });
                for (f, m) in fixed.iter_mut().zip(marked.iter().flatten()) {
                    if *m {
                        *f = Fixed::Background;
                    }
                }
                for i in 0..w * h {
                    let (x, y) = (i % w, i / w);
                    if x < 2 || y < 2 || x + 2 >= w || y + 2 >= h {
                        fixed[i] = Fixed::Background;
                    }
                }
                // The first object model: a disc around each positive click; beside parts of an old
                // mask kept, only the disc's pixels of the clicked colour (the rest of the model comes
                // from the old mask, and a click between fingers took the hand in from its disc). The
                // object is then what connects to the clicks, or to the parts of the old mask kept (a
                // finger may lie between them).
                let seeded = |seed: f32, kept: Option<&Vec<bool>>| -> Vec<bool> {
                    let mut disc = vec![false; w * h];
                    let beside_old = kept.is_some_and(|k| k.iter().any(|k| *k));
                    for &(x, y) in &pos {
                        let patch = if beside_old {
                            similar_patch(&rgb, w, h, (x as usize, y as usize), cfg.negative_patch_colour, seed)
                        } else {
                            disc_pixels(w, h, (x, y), seed)
                        };
                        for i in patch {
                            disc[i] = true;
                        }
                    }
                    disc
                };
                let attempt = |seed: f32, kept: Option<&Vec<bool>>| {
                    let disc = seeded(seed, kept);
                    let label = (0..w * h).map(|i| disc[i] || kept.is_some_and(|k| k[i])).collect();
                    self.rounds(&rgb, w, h, fixed.clone(), label, None, evidence, kept.is_some(), &pos, &neg)
                };
                // A thin object (a banana, a pen) fills little of the first model's disc, whose colours
                // are then mostly the background's: the cut takes in the scene around it. Such a mask is
                // no hand-held object, so the disc is shrunk until the cut is one (or kept if none is).
                let cut_from = |kept: Option<&Vec<bool>>| -> Result<Mask, MaskError> {
                    let first = attempt(cfg.seed_radius * diag, kept)?;
                    if !swallows_the_scene(&first) {
                        return Ok(first);
                    }
                    for shrink in [2.0, 4.0] {
                        let smaller = attempt(cfg.seed_radius * diag / shrink, kept)?;
                        if !swallows_the_scene(&smaller) {
                            return Ok(smaller);
                        }
                    }
                    Ok(first)
                };
                let first = cut_from(kept.as_ref())?;
                let (Some(old), Some(kept), Some(marked)) = (prior, kept.as_ref(), marked.as_ref()) else {
                    return Ok(first);
                };
                let rest: Vec<bool> = (0..w * h).map(|i| old.data[i] && !kept[i] && !marked[i]).collect();
                let beside = parts_kept_beside(&rgb, &rest, &first, cfg.components);
                if beside.iter().all(|b| !b) {
                    return Ok(first);
                }
                let kept: Vec<bool> = kept.iter().zip(&beside).map(|(k, b)| *k || *b).collect();
                cut_from(Some(&kept))
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn rounds(
        &self,
        rgb: &[[u8; 3]],
        w: usize,
        h: usize,
        mut fixed: Vec<Fixed>,
        mut label: Vec<bool>,
        models: Option<Models>,
        evidence: Option<&dyn Evidence>,
        keep_initial: bool,
        pos: &[(f32, f32)],
        neg: &[(f32, f32)],
    ) -> Result<Mask, MaskError> {
        let cfg = &self.config;
        for i in 0..w * h {
            let (x, y) = (i % w, i / w);
            if near_any(x, y, neg, cfg.click_radius) {
                fixed[i] = Fixed::Background;
            } else if near_any(x, y, pos, cfg.click_radius) {
                fixed[i] = Fixed::Object;
            }
        }
        // A negative click says "this thing is not the object": the whole patch of its colour around
        // it (a fingertip, a strip of wall) is fixed to the background, not just the pixel.
        let mut marked = Vec::new();
        for &(x, y) in neg {
            for i in
                similar_patch(rgb, w, h, (x as usize, y as usize), cfg.negative_patch_colour, patch_radius(cfg, w, h))
            {
                if fixed[i] != Fixed::Object {
                    fixed[i] = Fixed::Background;
                    marked.push(i);
                }
            }
        }
        // The graph covers the free pixels' bounding box plus one pixel (fixed neighbours as terminals).
        let free: Vec<usize> = (0..w * h).filter(|&i| fixed[i] == Fixed::Free).collect();
        let Some(roi) = bounds(&free, w, h) else {
            return Ok(Mask { width: w, height: h, data: fixed.iter().map(|f| *f == Fixed::Object).collect() });
        };
        let beta = contrast_beta(rgb, w, roi);
        let initial = label.clone();
        if let Some(models) = models {
            // Models learned elsewhere (the previous frame): one cut, no re-estimation, so that what the
            // prior got wrong (a finger now over the object) cannot leak into the object model.
            let unary = Unary {
                fg: models.fg,
                bg: models.bg,
                fg_floor: cfg.unknown_colour_floor,
                evidence: models.evidence.map(|e| (e, cfg.evidence_weight)),
            };
            label = cut(rgb, w, roi, &fixed, &label, &unary, cfg.smoothness, beta);
        } else {
            for round in 0..cfg.rounds.max(1) {
                let fitted = fit_models_marked(rgb, &label, &marked, cfg.components, round as u64);
                let Some((fg_model, bg_model)) = fitted else { break };
                let unary = Unary {
                    fg: &fg_model,
                    bg: &bg_model,
                    fg_floor: f64::NEG_INFINITY,
                    evidence: evidence.map(|e| (e, cfg.keyframe_evidence_weight)),
                };
                label = cut(rgb, w, roi, &fixed, &label, &unary, cfg.smoothness, beta);
            }
        }
        // The object is what is connected to the seeds.
        // Seeds: the positive clicks, and in tracking everything the prior and the cut agree on, so
        // that parts a finger splits off the prior are kept.
        let mut seeds: Vec<usize> = pos.iter().map(|&(x, y)| y as usize * w + x as usize).collect();
        if keep_initial {
            seeds.extend((0..w * h).filter(|&i| initial[i] && label[i]));
        }
        let data = super::distance::connected_to(&label, w, h, &seeds);
        Ok(Mask { width: w, height: h, data })
    }
}

/// Whether a mask is the scene rather than an object in it: over a third of the frame and reaching
/// (to within a few pixels of the fixed border) at least three of its four sides. An object held
/// close to the camera may fill much of the frame or run off one or two sides, not wrap around.
fn swallows_the_scene(mask: &Mask) -> bool {
    let (w, h) = (mask.width, mask.height);
    if mask.area() * 3 <= w * h {
        return false;
    }
    let Some((x0, y0, x1, y1)) = mask.bounding_box() else { return false };
    let near = 4;
    let sides = [x0 <= near, y0 <= near, x1 + near + 1 >= w, y1 + near + 1 >= h];
    sides.iter().filter(|s| **s).count() >= 3
}

/// In a correction, which parts of the rest of the old mask stay (`rest`: the parts the positive
/// clicks did not land in, less what negative clicks marked): those beside the cut the clicks give
/// (within half its bounding-box diagonal) whose pixels mostly look like it (its colour model over
/// the rest of the frame's). A click that adds a part the mask missed (a face beyond a finger) keeps
/// the rest of the mask; a click on the object where the mask had slid onto the scene drops what the
/// mask had taken. Parts under 20 px go.
fn parts_kept_beside(rgb: &[[u8; 3]], rest: &[bool], cut: &Mask, components: usize) -> Vec<bool> {
    let (w, h) = (cut.width, cut.height);
    let Some((x0, y0, x1, y1)) = cut.bounding_box() else { return vec![false; w * h] };
    let reach = ((x1 - x0).pow(2) as f32 + (y1 - y0).pow(2) as f32).sqrt() / 2.0;
    let Some((fg, bg)) = fit_models(rgb, &cut.data, components, 0) else { return vec![false; w * h] };
    let to_cut = super::distance::distance_to(&cut.data, w, h, false);
    let (part, sizes) = super::distance::parts(rest, w, h);
    // Per part: how near it comes to the cut, and how many of its pixels look like the cut.
    let (mut nearest, mut alike) = (vec![f32::INFINITY; sizes.len()], vec![0usize; sizes.len()]);
    for i in (0..w * h).filter(|&i| part[i] != 0) {
        let p = part[i] as usize;
        nearest[p] = nearest[p].min(to_cut[i]);
        alike[p] += usize::from(fg.log_likelihood(rgb[i]) >= bg.log_likelihood(rgb[i]));
    }
    let stays: Vec<bool> =
        (0..sizes.len()).map(|p| p > 0 && sizes[p] >= 20 && nearest[p] <= reach && 2 * alike[p] >= sizes[p]).collect();
    part.iter().map(|&p| stays[p as usize]).collect()
}

/// Fixes to their label the pixels of `mask` farther than a band (`band` of its bounding box's
/// diagonal, at least 6 px) from its boundary: the cut decides only the band.
fn fix_all_but_a_band(mask: &[bool], w: usize, h: usize, band: f32, fixed: &mut [Fixed]) {
    let (x0, y0, x1, y1) = super::distance::bounding_box(mask, w).unwrap_or((0, 0, w - 1, h - 1));
    let bdiag = (((x1 - x0).pow(2) + (y1 - y0).pow(2)) as f32).sqrt();
    let band = (band * bdiag).max(6.0);
    let (inside, outside) = rayon::join(
        || super::distance::distance_to(mask, w, h, false),
        || super::distance::distance_to(mask, w, h, true),
    );
    for i in 0..w * h {
        if mask[i] && outside[i] > band {
            fixed[i] = Fixed::Object;
        } else if !mask[i] && inside[i] > band {
            fixed[i] = Fixed::Background;
        }
    }
}

/// A mask less the parts of it (4-connected) that negative clicks land in, unless the part is its
/// largest: a click on a stray patch of the scene the mask took says none of that patch is the object.
fn without_stray_parts_clicked(mask: &[bool], w: usize, h: usize, neg: &[(f32, f32)]) -> Vec<bool> {
    let (part, sizes) = super::distance::parts(mask, w, h);
    let largest = sizes.iter().copied().max().unwrap_or(0);
    let stray: Vec<u32> = neg
        .iter()
        .map(|&(x, y)| part[y as usize * w + x as usize])
        .filter(|&p| p != 0 && sizes[p as usize] < largest)
        .collect();
    mask.iter().zip(&part).map(|(m, p)| *m && !stray.contains(p)).collect()
}

/// In a correction, the part of the old mask each negative click lands in: grown from the click
/// through neighbours within a few levels of each other (a shaded arm, a finger), so stopping at the
/// edges between it and the object. The patch of the click's own colour took only a disc out of a
/// shaded arm, and the object model learned from the rest of the mask put it back.
fn marked_smooth_regions(rgb: &[[u8; 3]], w: usize, h: usize, mask: &[bool], neg: &[(f32, f32)]) -> Vec<bool> {
    const STEP: f32 = 8.0;
    let mut region = vec![false; w * h];
    let mut stack = Vec::new();
    for &(x, y) in neg {
        let s = y as usize * w + x as usize;
        if mask[s] && !region[s] {
            region[s] = true;
            stack.push(s);
        }
    }
    while let Some(i) = stack.pop() {
        for j in super::distance::neighbours(i, w, h).into_iter().flatten() {
            if !region[j] && mask[j] && colour_dist2(rgb[j], rgb[i]) <= STEP * STEP {
                region[j] = true;
                stack.push(j);
            }
        }
    }
    region
}

/// How far from a negative click the patch of its colour reaches.
fn patch_radius(cfg: &GraphCutConfig, w: usize, h: usize) -> f32 {
    2.0 * cfg.seed_radius * ((w * w + h * h) as f32).sqrt()
}

/// The colours of the patches the negative clicks on `image` mark as not the object, for
/// appearance models that remember them.
pub fn negative_patches(image: &RgbImage, clicks: &[Click], cfg: &GraphCutConfig) -> Vec<[u8; 3]> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let rgb: Vec<[u8; 3]> = image.pixels().map(|p| p.0).collect();
    clicks
        .iter()
        .filter(|c| !c.positive && c.x >= 0.0 && c.y >= 0.0 && (c.x as usize) < w && (c.y as usize) < h)
        .flat_map(|c| {
            similar_patch(&rgb, w, h, (c.x as usize, c.y as usize), cfg.negative_patch_colour, patch_radius(cfg, w, h))
        })
        .map(|i| rgb[i])
        .collect()
}

/// Pixels whose colour is within `tolerance` (8-bit levels, Euclidean) of the start pixel's, no
/// farther than `radius` from it. Not only those connected to it: a click on one finger marks the
/// fingers beside it too.
fn similar_patch(
    rgb: &[[u8; 3]],
    w: usize,
    h: usize,
    start: (usize, usize),
    tolerance: f32,
    radius: f32,
) -> Vec<usize> {
    let s = start.1 * w + start.0;
    let reference = rgb[s];
    let t2 = tolerance * tolerance;
    // Only the square around the disc can be in it (in row-major order, as over the whole image).
    let r = radius.max(0.0).ceil() as usize;
    let (x0, y0) = (start.0.saturating_sub(r), start.1.saturating_sub(r));
    let (x1, y1) = ((start.0 + r).min(w - 1), (start.1 + r).min(h - 1));
    (y0..=y1)
        .flat_map(|y| (x0..=x1).map(move |x| y * w + x))
        .filter(|&j| {
            let (jx, jy) = ((j % w) as f32, (j / w) as f32);
            let near = (jx - start.0 as f32).powi(2) + (jy - start.1 as f32).powi(2) <= radius * radius;
            j == s || (near && colour_dist2(rgb[j], reference) <= t2)
        })
        .collect()
}

/// Object and background colour models from a labelling.
pub fn fit_models(rgb: &[[u8; 3]], label: &[bool], components: usize, seed: u64) -> Option<(Gmm, Gmm)> {
    fit_models_marked(rgb, label, &[], components, seed)
}

/// [`fit_models`] with the pixels the negative clicks marked making at least a fifth of the
/// background model, as in tracking (`track::appearance`): the user said that colour is not the
/// object. Left to their share of the image they are a few thousand pixels among hundreds of
/// thousands, and a hand the first cut took in beside a red label stays the object's in every
/// re-estimation however the user clicks.
fn fit_models_marked(
    rgb: &[[u8; 3]],
    label: &[bool],
    marked: &[usize],
    components: usize,
    seed: u64,
) -> Option<(Gmm, Gmm)> {
    let fg: Vec<[u8; 3]> = rgb.iter().zip(label).filter(|(_, l)| **l).map(|(c, _)| *c).collect();
    let mut bg: Vec<[u8; 3]> = rgb.iter().zip(label).filter(|(_, l)| !**l).map(|(c, _)| *c).collect();
    let patch: Vec<[u8; 3]> = marked.iter().map(|&i| rgb[i]).collect();
    for _ in 0..bg.len().checked_div(4 * patch.len()).unwrap_or(0) {
        bg.extend_from_slice(&patch);
    }
    Some((Gmm::fit(&fg, components, seed)?, Gmm::fit(&bg, components, seed + 7)?))
}

/// (x0, y0, x1, y1) of the pixels, grown by one and clipped.
fn bounds(pixels: &[usize], w: usize, h: usize) -> Option<(usize, usize, usize, usize)> {
    let mut b: Option<(usize, usize, usize, usize)> = None;
    for &i in pixels {
        let (x, y) = (i % w, i / w);
        b = Some(b.map_or((x, y, x, y), |(x0, y0, x1, y1)| (x0.min(x), y0.min(y), x1.max(x), y1.max(y))));
    }
    b.map(|(x0, y0, x1, y1)| (x0.saturating_sub(1), y0.saturating_sub(1), (x1 + 1).min(w - 1), (y1 + 1).min(h - 1)))
}

fn colour_dist2(a: [u8; 3], b: [u8; 3]) -> f32 {
    (0..3).map(|c| (f32::from(a[c]) - f32::from(b[c])).powi(2)).sum()
}

/// GrabCut's beta: 1 / (2 E[|c_p - c_q|^2]) over neighbouring pixels of the region.
fn contrast_beta(rgb: &[[u8; 3]], w: usize, (x0, y0, x1, y1): (usize, usize, usize, usize)) -> f32 {
    let (mut s, mut n) = (0.0f64, 0usize);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let i = y * w + x;
            if x < x1 {
                s += f64::from(colour_dist2(rgb[i], rgb[i + 1]));
                n += 1;
            }
            if y < y1 {
                s += f64::from(colour_dist2(rgb[i], rgb[i + w]));
                n += 1;
            }
        }
    }
    let mean = (s / n.max(1) as f64).max(1e-6);
    (0.5 / mean) as f32
}

/// The per-pixel terms of the cut: object and background colour models.
struct Unary<'a> {
    fg: &'a Gmm,
    bg: &'a Gmm,
    /// Lowest object log-likelihood: a colour neither model knows counts as the object's.
    fg_floor: f64,
    /// Evidence other than colour, and its weight.
    evidence: Option<(&'a dyn Evidence, f32)>,
}

/// One graph cut over the region: returns the new labelling (outside the region and on fixed pixels
/// the labels are kept).
#[allow(clippy::too_many_arguments)]
fn cut(
    rgb: &[[u8; 3]],
    w: usize,
    (x0, y0, x1, y1): (usize, usize, usize, usize),
    fixed: &[Fixed],
    label: &[bool],
    unary: &Unary,
    gamma: f32,
    beta: f32,
) -> Vec<bool> {
    const HARD: f32 = 1.0e6;
    let (rw, rh) = (x1 - x0 + 1, y1 - y0 + 1);
    let mut g = Graph::with_capacity(rw * rh, 2 * rw * rh);
    for _ in 0..rw * rh {
        g.add_node();
    }
    let node = |x: usize, y: usize| (y - y0) * rw + (x - x0);
    // The terms, computed on both threads (the mixtures' log-likelihoods and the edge weights are
    // most of the cut's time): per node its source and sink capacities and its right and down edges.
    let terms: Vec<([f32; 2], [f32; 2])> = (0..rw * rh)
        .into_par_iter()
        .with_min_len(rw)
        .map(|n| {
            let (x, y) = (x0 + n % rw, y0 + n / rw);
            let i = y * w + x;
            let tlink = match fixed[i] {
                Fixed::Object => [HARD, 0.0],
                Fixed::Background => [0.0, HARD],
                Fixed::Free => {
                    // Source = object: cutting the source link means "background" and costs -log p_bg.
                    let said = unary.evidence.map_or(0.0, |(e, weight)| e.at(i) * weight);
                    let cost_bg = (-unary.bg.log_likelihood(rgb[i])) as f32 + said.max(0.0);
                    let cost_fg = (-unary.fg.log_likelihood(rgb[i]).max(unary.fg_floor)) as f32 - said.min(0.0);
                    let m = cost_bg.min(cost_fg);
                    [cost_bg - m, cost_fg - m]
                }
            };
            let edge = |j: usize| gamma * (-beta * colour_dist2(rgb[i], rgb[j])).exp();
            let right = if x < x1 { edge(i + 1) } else { 0.0 };
            let down = if y < y1 { edge(i + w) } else { 0.0 };
            (tlink, [right, down])
        })
        .collect();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let n = node(x, y);
            let ([source, sink], [right, down]) = terms[n];
            g.add_terminal(n, source, sink);
            if x < x1 {
                g.add_edge(n, node(x + 1, y), right, right);
            }
            if y < y1 {
                g.add_edge(n, node(x, y + 1), down, down);
            }
        }
    }
    g.max_flow();
    let mut out = label.to_vec();
    for y in y0..=y1 {
        for x in x0..=x1 {
            out[y * w + x] = g.is_source_side(node(x, y));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A thin yellow bar across a mottled olive floor strewn with coloured tiles: a banana on the
    /// scan's ground. The bar is narrower than the first model's disk around a click on it.
    fn thin_bar_scene() -> (RgbImage, Mask) {
        let (w, h) = (320u32, 240u32);
        let on_bar = |x: u32, y: u32| {
            let d = (f64::from(y) - 60.0 - 0.5 * f64::from(x)).abs() / 1.25f64.sqrt();
            (60..260).contains(&x) && d < 4.0
        };
        let image = RgbImage::from_fn(w, h, |x, y| {
            if on_bar(x, y) {
                return image::Rgb([205, 185, 40 + ((x * 3 + y * 5) % 25) as u8]);
            }
            let tile = (x / 40 + 3 * (y / 40)) % 5;
            if (x % 40) > 8 && (y % 40) > 8 && tile < 2 {
                let c = [[40, 200, 160], [160, 90, 200]][tile as usize];
                return image::Rgb(c.map(|v: u8| v.saturating_add(((x * 7 + y * 13) % 20) as u8)));
            }
            let n = ((x * 37 + y * 91) % 29) as u8;
            image::Rgb([120 + n, 110 + n, 70 + n / 2])
        });
        let data = (0..w * h).map(|i| on_bar(i % w, i / w)).collect();
        (image, Mask { width: w as usize, height: h as usize, data })
    }

    #[test]
    fn a_click_on_a_thin_object_does_not_take_in_the_floor_around_it() {
        let (image, truth) = thin_bar_scene();
        let click = Click { x: 160.0, y: 140.0, positive: true };
        assert!(truth.data[140 * 320 + 160], "the click is on the bar");
        let mask = GraphCutSegmenter::default().segment(&image, &[click], None).expect("segment");
        assert!(mask.iou(&truth) > 0.8, "IoU {} (area {} of {})", mask.iou(&truth), mask.area(), truth.area());
    }

    /// A printed box on an olive floor, its white face (red stripes) and its red face (white stripes)
    /// split by a finger across it: the mask a correction starts from, and the frame.
    fn box_behind_a_finger() -> (RgbImage, Mask) {
        let (w, h) = (240u32, 180u32);
        let on_box = |x: u32, y: u32| (40..200).contains(&x) && (50..130).contains(&y);
        let image = RgbImage::from_fn(w, h, |x, y| {
            let n = ((x * 37 + y * 91) % 23) as u8;
            if (104..122).contains(&x) && (20..170).contains(&y) {
                return image::Rgb([225 - n, 170 - n, 140 - n]);
            }
            if on_box(x, y) {
                let stripe = y % 5 < 2;
                let white = if x < 104 { !stripe } else { stripe };
                return image::Rgb(if white { [235 - n, 232 - n, 228 - n] } else { [200 - n, 30 + n, 35] });
            }
            image::Rgb([120 + n, 112 + n, 70 + n / 2])
        });
        let data = (0..w * h).map(|i| on_box(i % w, i / w) && !(104..122).contains(&(i % w))).collect();
        (image, Mask { width: w as usize, height: h as usize, data })
    }

    #[test]
    fn a_correction_click_on_a_missed_part_keeps_the_rest_of_the_mask() {
        let (image, truth) = box_behind_a_finger();
        // The tracker kept the red face and lost the white one beyond the finger.
        let mut old = truth.clone();
        for (i, m) in old.data.iter_mut().enumerate() {
            *m &= i % 240 >= 122;
        }
        let click = Click { x: 70.0, y: 90.0, positive: true };
        let seg = GraphCutSegmenter::default();
        let fresh = seg.segment(&image, &[click], None).expect("segment");
        assert!(fresh.iou(&old) < 0.1, "the click's own cut takes the red face too: this tests nothing");
        let mask = seg.segment(&image, &[click], Some(&old)).expect("segment");
        assert!(mask.iou(&truth) > 0.9, "IoU {} (the click's own cut: {})", mask.iou(&truth), fresh.iou(&truth));
    }

    #[test]
    fn a_correction_click_on_the_object_drops_the_scene_the_mask_had_slid_onto() {
        let (image, truth) = box_behind_a_finger();
        // A mask on the floor beside the box.
        let old = Mask {
            width: 240,
            height: 180,
            data: (0..240 * 180).map(|i| (i % 240 < 35) && (60..120).contains(&(i / 240))).collect(),
        };
        let mask = GraphCutSegmenter::default()
            .segment(&image, &[Click { x: 160.0, y: 90.0, positive: true }], Some(&old))
            .expect("segment");
        assert_eq!(mask.iou(&old), 0.0, "the floor kept");
        assert!(mask.data.iter().zip(&truth.data).filter(|(m, t)| **m && **t).count() > truth.area() / 3);
    }

    #[test]
    fn a_correction_click_on_a_shaded_arm_the_mask_took_in_takes_all_of_it_out() {
        // The printed box, and an arm along its right side shaded from dark to light skin.
        let (w, h) = (240u32, 180u32);
        let on_box = |x: u32, y: u32| (30..110).contains(&x) && (50..130).contains(&y);
        let on_arm = |x: u32, y: u32| (110..235).contains(&x) && (70..115).contains(&y);
        let image = RgbImage::from_fn(w, h, |x, y| {
            let n = ((x * 37 + y * 91) % 5) as u8;
            if on_box(x, y) {
                return image::Rgb(if y % 5 < 2 { [235 - n, 232 - n, 228 - n] } else { [200 - n, 30 + n, 35] });
            }
            if on_arm(x, y) {
                let t = (x - 110) as u8;
                return image::Rgb([120 + t / 2 + n, 85 + t / 3 + n, 60 + t / 4]);
            }
            image::Rgb([80 + 3 * n, 112 + 3 * n, 120 + n])
        });
        let mask = |f: &dyn Fn(u32, u32) -> bool| Mask {
            width: w as usize,
            height: h as usize,
            data: (0..w * h).map(|i| f(i % w, i / w)).collect(),
        };
        let truth = mask(&on_box);
        let old = mask(&|x, y| on_box(x, y) || on_arm(x, y));
        let click = Click { x: 200.0, y: 90.0, positive: false };
        let out = GraphCutSegmenter::default().segment(&image, &[click], Some(&old)).expect("segment");
        assert!(out.iou(&truth) > 0.9, "IoU {} (the old mask: {})", out.iou(&truth), old.iou(&truth));
    }

    #[test]
    fn a_mask_that_wraps_the_frame_is_the_scene_and_a_large_close_object_is_not() {
        let frame = |f: &dyn Fn(usize, usize) -> bool| Mask {
            width: 100,
            height: 80,
            data: (0..8000).map(|i| f(i % 100, i / 100)).collect(),
        };
        // Everything but a hole where the object is.
        assert!(swallows_the_scene(&frame(&|x, y| !(40..60).contains(&x) || !(30..50).contains(&y))));
        // A close object running off the bottom and left: half the frame, two sides.
        assert!(!swallows_the_scene(&frame(&|x, y| x < 60 && y > 20)));
        // A small object away from the sides.
        assert!(!swallows_the_scene(&frame(&|x, y| (40..60).contains(&x) && (30..50).contains(&y))));
    }
}
