//! Mask propagation from one frame to the next: the object's 2D motion from Lucas-Kanade tracks of
//! points inside the mask (a robust similarity fit), the mask warped by it, then re-segmented by the
//! graph cut around the warped boundary, which follows the object as it turns and lets the
//! background model claim fingers that now cover it.

use super::gmm::Gmm;
use super::segment::{GraphCutConfig, GraphCutSegmenter, Segmenter};
use super::{Mask, MaskError};
use image::RgbImage;
use kornia_image::{Image, ImageSize};
use kornia_imgproc::optical_flow_pyr_lk::{PyrLKParams, calc_optical_flow_pyr_lk};

/// A frame whose mask the user made or checked (the keyframe propagation starts from): the
/// appearance memory that keeps a tracker from drifting.
#[derive(Debug, Clone, Copy)]
pub struct Reference<'a> {
    pub image: &'a RgbImage,
    pub mask: &'a Mask,
}

/// Carries a mask from one frame to the next (either direction in time).
pub trait MaskTracker: Send + Sync {
    fn name(&self) -> String;
    fn propagate(
        &self,
        from: &RgbImage,
        from_mask: &Mask,
        to: &RgbImage,
        reference: Reference,
    ) -> Result<Mask, MaskError>;
}

#[derive(Debug, Default)]
pub struct BuiltinTracker {
    pub segmenter: GraphCutSegmenter,
}

/// 2D similarity x' = s R x + t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub a: f64, // s cos
    pub b: f64, // s sin
    pub tx: f64,
    pub ty: f64,
}

impl Similarity {
    pub const IDENTITY: Self = Self { a: 1.0, b: 0.0, tx: 0.0, ty: 0.0 };

    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        (self.a * x - self.b * y + self.tx, self.b * x + self.a * y + self.ty)
    }

    pub fn inverse(&self) -> Self {
        let d = self.a * self.a + self.b * self.b;
        let (a, b) = (self.a / d, -self.b / d);
        Self { a, b, tx: -(a * self.tx - b * self.ty), ty: -(b * self.tx + a * self.ty) }
    }

    /// Least-squares fit to point pairs (closed form).
    pub fn fit(pairs: &[([f32; 2], [f32; 2])]) -> Option<Self> {
        if pairs.len() < 2 {
            return None;
        }
        let n = pairs.len() as f64;
        let (mut mx, mut my, mut nx, mut ny) = (0.0, 0.0, 0.0, 0.0);
        for (p, q) in pairs {
            mx += f64::from(p[0]);
            my += f64::from(p[1]);
            nx += f64::from(q[0]);
            ny += f64::from(q[1]);
        }
        (mx, my, nx, ny) = (mx / n, my / n, nx / n, ny / n);
        let (mut sxx, mut sab, mut sba) = (0.0, 0.0, 0.0);
        for (p, q) in pairs {
            let (px, py) = (f64::from(p[0]) - mx, f64::from(p[1]) - my);
            let (qx, qy) = (f64::from(q[0]) - nx, f64::from(q[1]) - ny);
            sxx += px * px + py * py;
            sab += px * qx + py * qy;
            sba += px * qy - py * qx;
        }
        if sxx < 1e-9 {
            return None;
        }
        let (a, b) = (sab / sxx, sba / sxx);
        Some(Self { a, b, tx: nx - (a * mx - b * my), ty: ny - (b * mx + a * my) })
    }
}

fn grey(img: &RgbImage) -> Result<Image<f32, 1>, MaskError> {
    let data: Vec<f32> = img.pixels().map(|p| crate::matching::luma(p.0) / 255.0).collect();
    Image::new(ImageSize { width: img.width() as usize, height: img.height() as usize }, data)
        .map_err(|e| MaskError::Frame { frame: 0, reason: e.to_string() })
}

/// The object's motion between the frames: LK on a grid of points well inside the mask, forward-
/// backward checked, and a similarity fitted with iterative outlier trimming. Identity when the
/// object has too little texture to track.
pub fn object_motion(from: &RgbImage, mask: &Mask, to: &RgbImage) -> Result<Similarity, MaskError> {
    let Some((x0, y0, x1, y1)) = mask.bounding_box() else { return Ok(Similarity::IDENTITY) };
    let inner = super::distance::distance_to(&mask.data, mask.width, mask.height, true);
    let step = (((x1 - x0).max(y1 - y0)) / 24).max(3);
    let mut points = Vec::new();
    for y in (y0..=y1).step_by(step) {
        for x in (x0..=x1).step_by(step) {
            if inner[y * mask.width + x] > 4.0 {
                points.push([x as f32, y as f32]);
            }
        }
    }
    if points.len() < 6 {
        return Ok(Similarity::IDENTITY);
    }
    let (a, b) = (grey(from)?, grey(to)?);
    let params = PyrLKParams::default();
    let err = |e: kornia_imgproc::optical_flow_pyr_lk::PyrLKError| MaskError::Frame { frame: 0, reason: e.to_string() };
    let ahead = calc_optical_flow_pyr_lk(&a, &b, &points, None, &params).map_err(err)?;
    let back = calc_optical_flow_pyr_lk(&b, &a, &ahead.next_pts, None, &params).map_err(err)?;
    let mut pairs: Vec<([f32; 2], [f32; 2])> = (0..points.len())
        .filter(|&i| {
            let (p, r) = (points[i], back.next_pts[i]);
            ahead.status[i] == 1 && back.status[i] == 1 && (p[0] - r[0]).hypot(p[1] - r[1]) < 1.0
        })
        .map(|i| (points[i], ahead.next_pts[i]))
        .collect();
    let mut model = match Similarity::fit(&pairs) {
        Some(m) if pairs.len() >= 6 => m,
        _ => return Ok(Similarity::IDENTITY),
    };
    // Trim the worst residuals (points on fingers that moved differently) and refit.
    for _ in 0..3 {
        let mut res: Vec<f64> = pairs
            .iter()
            .map(|(p, q)| {
                let (x, y) = model.apply(f64::from(p[0]), f64::from(p[1]));
                (x - f64::from(q[0])).hypot(y - f64::from(q[1]))
            })
            .collect();
        let mut sorted = res.clone();
        sorted.sort_by(f64::total_cmp);
        let cut = (sorted[sorted.len() / 2] * 3.0).max(1.0);
        let kept: Vec<_> = pairs.iter().zip(res.iter_mut()).filter(|(_, r)| **r <= cut).map(|(p, _)| *p).collect();
        if kept.len() < 6 {
            break;
        }
        pairs = kept;
        model = Similarity::fit(&pairs).unwrap_or(model);
    }
    Ok(model)
}

/// The mask moved by a similarity (nearest-neighbour inverse mapping).
pub fn warp(mask: &Mask, motion: &Similarity) -> Mask {
    let inv = motion.inverse();
    let mut out = Mask::empty(mask.width, mask.height);
    let Some((x0, y0, x1, y1)) = mask.bounding_box() else { return out };
    // Only the forward image of the bounding box can be inside.
    let corners = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)].map(|(x, y)| motion.apply(x as f64, y as f64));
    let bx0 = corners.iter().map(|c| c.0).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
    let by0 = corners.iter().map(|c| c.1).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
    let bx1 = (corners.iter().map(|c| c.0).fold(f64::NEG_INFINITY, f64::max).ceil() as usize).min(mask.width - 1);
    let by1 = (corners.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max).ceil() as usize).min(mask.height - 1);
    for y in by0..=by1 {
        for x in bx0..=bx1 {
            let (sx, sy) = inv.apply(x as f64, y as f64);
            let (sx, sy) = (sx.round(), sy.round());
            if sx >= 0.0 && sy >= 0.0 && (sx as usize) < mask.width && (sy as usize) < mask.height {
                out.data[y * mask.width + x] = mask.data[sy as usize * mask.width + sx as usize];
            }
        }
    }
    out
}

/// Colour models for the cut in `to`: the object's mostly from the reference keyframe (the user's
/// mask, so errors made along the way feed back only weakly), the background's from `to` itself,
/// around and away from the predicted mask (the background changes as the object and camera move).
fn appearance(
    reference: Reference,
    previous: Reference,
    to: &RgbImage,
    predicted: &Mask,
    components: usize,
) -> Option<(Gmm, Gmm)> {
    // The object: the keyframe's mask, plus the previous frame's well inside its mask (sides of the
    // object the keyframe did not see), the two in equal measure.
    let interior = |r: Reference, depth: f32| -> Vec<[u8; 3]> {
        let d = super::distance::distance_to(&r.mask.data, r.mask.width, r.mask.height, true);
        r.image.pixels().zip(&d).filter(|(_, d)| **d > depth).map(|(p, _)| p.0).collect()
    };
    let mut fg = interior(reference, 1.5);
    let recent = interior(previous, 3.0);
    let n = fg.len().max(1);
    fg.extend(recent.iter().step_by((recent.len() / n).max(1)));
    let (w, h) = (predicted.width, predicted.height);
    let (x0, y0, x1, y1) = predicted.bounding_box()?;
    let (mx, my) = ((x1 - x0) / 2 + 8, (y1 - y0) / 2 + 8);
    let (bx0, by0, bx1, by1) =
        (x0.saturating_sub(mx), y0.saturating_sub(my), (x1 + mx).min(w - 1), (y1 + my).min(h - 1));
    let outside = super::distance::distance_to(&predicted.data, w, h, false);
    let margin = 4.0;
    let mut bg = Vec::new();
    for y in by0..=by1 {
        for x in bx0..=bx1 {
            if outside[y * w + x] > margin {
                bg.push(to.get_pixel(x as u32, y as u32).0);
            }
        }
    }
    Some((Gmm::fit(&fg, components, 0)?, Gmm::fit(&bg, components, 7)?))
}

/// Below this IoU between the cut and the predicted mask, the cut is redone over a wider band.
const WIDEN_BELOW_IOU: f64 = 0.8;

impl MaskTracker for BuiltinTracker {
    fn name(&self) -> String {
        "builtin (lk motion + graph cut)".into()
    }

    fn propagate(
        &self,
        from: &RgbImage,
        from_mask: &Mask,
        to: &RgbImage,
        reference: Reference,
    ) -> Result<Mask, MaskError> {
        if from.dimensions() != to.dimensions() {
            return Err(MaskError::SizeMismatch {
                expected: (from.width() as usize, from.height() as usize),
                found: (to.width() as usize, to.height() as usize),
            });
        }
        if from_mask.area() == 0 {
            return Ok(Mask::empty(from_mask.width, from_mask.height));
        }
        let motion = object_motion(from, from_mask, to)?;
        let predicted = warp(from_mask, &motion);
        if predicted.area() == 0 {
            // The object left the view.
            return Ok(predicted);
        }
        let previous = Reference { image: from, mask: from_mask };
        let Some((fg, bg)) = appearance(reference, previous, to, &predicted, self.segmenter.config.components) else {
            return self.segmenter.segment(to, &[], Some(&predicted));
        };
        let first = self.segmenter.refine_with_models(to, &predicted, (&fg, &bg))?;
        // A cut that disagrees much with the prediction means the prediction was off (a fast turn, a
        // re-grasp): decide again over a band wide enough to reach the object.
        if first.iou(&predicted) >= WIDEN_BELOW_IOU {
            return Ok(first);
        }
        let wide = GraphCutSegmenter::new(GraphCutConfig {
            prior_band: self.segmenter.config.prior_band * 3.0,
            ..self.segmenter.config
        });
        // Around the first cut, unless it found nothing (then around the prediction).
        let around = if first.area() > 0 { &first } else { &predicted };
        wide.refine_with_models(to, around, (&fg, &bg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A yellow square on a grey wall with a little texture.
    fn square_scene(w: u32, h: u32, square: Option<(u32, u32)>, side: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            if let Some((sx, sy)) = square
                && (sx..sx + side).contains(&x)
                && (sy..sy + side).contains(&y)
            {
                return image::Rgb([230, 200, 30 + ((x * 7 + y * 3) % 20) as u8]);
            }
            image::Rgb([120 + ((x * 5 + y * 11) % 16) as u8, 125, 122])
        })
    }

    /// The mask of `square_scene`'s square.
    fn square_mask(w: usize, h: usize, (sx, sy): (usize, usize), side: usize) -> Mask {
        let data =
            (0..w * h).map(|i| (sx..sx + side).contains(&(i % w)) && (sy..sy + side).contains(&(i / w))).collect();
        Mask { width: w, height: h, data }
    }

    #[test]
    fn a_moving_square_is_followed() {
        let from = square_scene(120, 90, Some((30, 20)), 30);
        let to = square_scene(120, 90, Some((34, 23)), 30);
        let mask = square_mask(120, 90, (30, 20), 30);
        let truth = square_mask(120, 90, (34, 23), 30);
        let reference = Reference { image: &from, mask: &mask };
        let out = BuiltinTracker::default().propagate(&from, &mask, &to, reference).expect("tracked");
        assert!(out.iou(&truth) > 0.9, "IoU {}", out.iou(&truth));
    }

    #[test]
    fn an_object_that_vanishes_gives_an_empty_mask_not_an_error() {
        // Small enough that the whole mask lies in the band the cut decides again.
        let from = square_scene(120, 90, Some((30, 20)), 10);
        let to = square_scene(120, 90, None, 10);
        let mask = square_mask(120, 90, (30, 20), 10);
        let reference = Reference { image: &from, mask: &mask };
        let out = BuiltinTracker::default().propagate(&from, &mask, &to, reference).expect("no error");
        assert!(out.area() < 50, "area {}", out.area());
    }

    #[test]
    fn similarity_fit_recovers_a_known_motion() {
        let truth = Similarity { a: 1.02 * 0.1f64.cos(), b: 1.02 * 0.1f64.sin(), tx: 5.0, ty: -3.0 };
        let pairs: Vec<_> = (0..20)
            .map(|i| {
                let p = [(i * 7 % 50) as f32, (i * 13 % 40) as f32];
                let (x, y) = truth.apply(f64::from(p[0]), f64::from(p[1]));
                (p, [x as f32, y as f32])
            })
            .collect();
        let fit = Similarity::fit(&pairs).expect("fit");
        assert!((fit.a - truth.a).abs() < 1e-5 && (fit.b - truth.b).abs() < 1e-5);
        assert!((fit.tx - truth.tx).abs() < 1e-3 && (fit.ty - truth.ty).abs() < 1e-3);
        let back = fit.inverse();
        let (x, y) = back.apply(truth.apply(3.0, 4.0).0, truth.apply(3.0, 4.0).1);
        assert!((x - 3.0).abs() < 1e-3 && (y - 4.0).abs() < 1e-3);
    }
}
