//! The 2D motion of the object and of the background between two frames (Lucas-Kanade tracks of
//! grid points inside and outside the mask, robust similarity fits), the mask moved by it, and what
//! the two motions say about each pixel of the next frame: the cue a colour model lacks when a side
//! of the object turns into view in colours the scene also has.

use super::segment::Evidence;
use super::{Mask, MaskError};
use image::RgbImage;
use kornia_image::{Image, ImageSize};
use kornia_imgproc::filter::scharr_spatial_gradient_float;
use kornia_imgproc::optical_flow_pyr_lk::{
    PyrLKParams, PyrLKPrecomputed, build_lk_precomputed, calc_optical_flow_pyr_lk_with_precomputed,
};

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

    /// How far the motion puts `p` from where it was tracked to.
    pub fn residual(&self, (p, q): &([f32; 2], [f32; 2])) -> f64 {
        let (x, y) = self.apply(f64::from(p[0]), f64::from(p[1]));
        (x - f64::from(q[0])).hypot(y - f64::from(q[1]))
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

/// Pixels added on every side of the images LK tracks in (their edges repeated: what LK's clamped
/// border reads there anyway), for pyramid levels up to `max_level`. LK samples a 21 px window at
/// every level, and a window that crosses the image's edge takes a per-pixel slow path: at the
/// coarsest level (1/8) of a tracker window a few hundred pixels wide that was nearly every point,
/// and most of LK's time (with it, the whole tracker took 47.7 ms a frame in the mean over seeds 1-3,
/// without 37). 10 px (the half window) and a margin of 2 at the coarsest level keep every point of
/// the unpadded image off that path.
fn lk_pad(max_level: usize) -> usize {
    12 << max_level
}

/// Grey levels in 0..1, `pad` pixels of repeated edge added on every side.
fn grey(img: &RgbImage, pad: usize) -> Result<Image<f32, 1>, MaskError> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (pw, ph) = (w + 2 * pad, h + 2 * pad);
    let row: Vec<f32> = img.pixels().map(|p| crate::matching::luma(p.0) / 255.0).collect();
    let mut data = Vec::with_capacity(pw * ph);
    for y in 0..ph {
        let line = &row[y.saturating_sub(pad).min(h.saturating_sub(1)) * w..][..w];
        data.extend(std::iter::repeat_n(line[0], pad));
        data.extend_from_slice(line);
        data.extend(std::iter::repeat_n(line[w - 1], pad));
    }
    Image::new(ImageSize { width: pw, height: ph }, data)
        .map_err(|e| MaskError::Frame { frame: 0, reason: e.to_string() })
}

/// The object's and the background's motion from `from` to `to`, and `from`'s mask's distance maps
/// (for [`Motions::evidence`]): [`motions`].
#[derive(Debug, Clone)]
pub struct Motions {
    pub object: Similarity,
    /// From points on a coarser grid well outside the mask, by consensus (a hand's points move
    /// otherwise); None when too few of them track.
    pub background: Option<Similarity>,
    /// Per pixel of `from`: its distance to the mask's outside, and to the mask.
    inside: Vec<f32>,
    outside: Vec<f32>,
}

/// The motions from `from` to `to`: LK on grids of points inside and outside the mask (one set of
/// pyramids), forward-backward checked. The object's is a similarity fitted with iterative outlier
/// trimming, identity when the object has too little texture to track.
pub fn motions(from: &RgbImage, mask: &Mask, to: &RgbImage) -> Result<Motions, MaskError> {
    let (w, h) = (mask.width, mask.height);
    let still = |inside, outside| Motions { object: Similarity::IDENTITY, background: None, inside, outside };
    let Some((x0, y0, x1, y1)) = mask.bounding_box() else { return Ok(still(Vec::new(), Vec::new())) };
    let (inner, outer) = rayon::join(
        || super::distance::distance_to(&mask.data, w, h, true),
        || super::distance::distance_to(&mask.data, w, h, false),
    );
    let step = (((x1 - x0).max(y1 - y0)) / 16).max(3);
    let grid = |xs: (usize, usize), ys: (usize, usize), keep: &dyn Fn(usize) -> bool| {
        let mut points = Vec::new();
        for y in (ys.0..=ys.1).step_by(step) {
            for x in (xs.0..=xs.1).step_by(step) {
                if keep(y * w + x) {
                    points.push([x as f32, y as f32]);
                }
            }
        }
        points
    };
    let object = grid((x0, x1), (y0, y1), &|i| inner[i] > 4.0);
    // Background points stay clear of the object by more than a frame's motion usually is, so that
    // few of them land on it in `to`.
    // About 100 background points: a coarser grid, the window being several times the object.
    let background = {
        let step_bg = (((w * h) as f64 / 150.0).sqrt() as usize).max(step);
        let on = |i: usize| outer[i] > 12.0 && (i % w) % step_bg < step && (i / w) % step_bg < step;
        grid((step / 2, w - 1), (step / 2, h - 1), &on)
    };
    if object.len() < 6 {
        return Ok(still(inner, outer));
    }
    let points: Vec<[f32; 2]> = object.iter().chain(&background).copied().collect();
    let next = track_points(from, to, &points)?;
    let tracked = |range: std::ops::Range<usize>| -> Vec<([f32; 2], [f32; 2])> {
        range.filter_map(|i| next[i].map(|q| (points[i], q))).collect()
    };
    Ok(Motions {
        object: trimmed_fit(tracked(0..object.len())).unwrap_or(Similarity::IDENTITY),
        background: consensus_fit(&tracked(object.len()..points.len())),
        inside: inner,
        outside: outer,
    })
}

/// Where each of `points` of `from` is in `to`: pyramidal LK (one set of pyramids), kept only where
/// tracking the result back lands within a pixel of the start. Each half of the points runs on its
/// own thread (LK's cost is per point).
pub fn track_points(from: &RgbImage, to: &RgbImage, points: &[[f32; 2]]) -> Result<Vec<Option<[f32; 2]>>, MaskError> {
    let params = PyrLKParams::default();
    let pad = lk_pad(params.max_level);
    let (a, b) = (grey(from, pad)?, grey(to, pad)?);
    let err = |e: kornia_imgproc::optical_flow_pyr_lk::PyrLKError| MaskError::Frame { frame: 0, reason: e.to_string() };
    // The backward check reuses the forward pass's pyramids; only its gradients are new.
    let forward = build_lk_precomputed(&a, &b, params.max_level).map_err(err)?;
    let backward = reversed(&forward).map_err(|e| MaskError::Frame { frame: 0, reason: e.to_string() })?;
    let pad = pad as f32;
    let padded: Vec<[f32; 2]> = points.iter().map(|p| [p[0] + pad, p[1] + pad]).collect();
    let there_and_back = |points: &[[f32; 2]]| -> Result<Vec<Option<[f32; 2]>>, MaskError> {
        if points.is_empty() {
            return Ok(Vec::new());
        }
        let ahead = calc_optical_flow_pyr_lk_with_precomputed(&forward, points, None, &params).map_err(err)?;
        let back = calc_optical_flow_pyr_lk_with_precomputed(&backward, &ahead.next_pts, None, &params).map_err(err)?;
        Ok((0..points.len())
            .map(|i| {
                let (p, r) = (points[i], back.next_pts[i]);
                let ok = ahead.status[i] == 1 && back.status[i] == 1 && (p[0] - r[0]).hypot(p[1] - r[1]) < 1.0;
                let q = ahead.next_pts[i];
                ok.then_some([q[0] - pad, q[1] - pad])
            })
            .collect())
    };
    let (first, second) = padded.split_at(padded.len() / 2);
    let (first, second) = rayon::join(|| there_and_back(first), || there_and_back(second));
    Ok(first?.into_iter().chain(second?).collect())
}

impl Motions {
    /// Per pixel of `from`, its distance to the outside of `from`'s mask (empty for an empty mask).
    pub fn depth_inside(&self) -> &[f32] {
        &self.inside
    }

    /// What the two motions say about each pixel of `to`; None without a background motion.
    pub fn evidence<'a>(&'a self, from: &'a RgbImage, to: &'a RgbImage) -> Option<MotionEvidence<'a>> {
        let background = self.background?;
        (from.dimensions() == to.dimensions() && self.inside.len() == (from.width() * from.height()) as usize).then(
            || MotionEvidence {
                motions: self,
                from: from.as_raw(),
                to: to.as_raw(),
                width: from.width() as usize,
                height: from.height() as usize,
                to_object: self.object.inverse(),
                to_background: background.inverse(),
            },
        )
    }
}

/// Per pixel of `to`, what the two motions say it is, from -1 (background) to 1 (object). A motion
/// explains a pixel when it brings there what `from` showed (to within a pixel) from its own side of
/// `from`'s mask: the object's from well inside it, the background's from outside it (grown by
/// 3 px). Explained by the object's motion and not by the background's: the object; the other way
/// round: background. Where the background's source is outside the mask but does not match,
/// something has newly covered the background: a side of the object turning into view (or a hand,
/// which the colours then tell apart). A motion whose source is not on its side of the mask (the
/// background coming out from behind the object) says nothing.
pub struct MotionEvidence<'a> {
    motions: &'a Motions,
    from: &'a [u8],
    to: &'a [u8],
    width: usize,
    height: usize,
    /// Where in `from` a pixel of `to` comes from, under either motion.
    to_object: Similarity,
    to_background: Similarity,
}

impl std::fmt::Debug for MotionEvidence<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MotionEvidence")
            .field("object", &self.motions.object)
            .field("background", &self.motions.background)
            .field("size", &(self.width, self.height))
            .finish()
    }
}

/// Mean colour difference (8-bit levels) below which a motion explains a pixel, and above which it
/// does not at all.
const MOTION_MISMATCH: (f32, f32) = (12.0, 30.0);

impl MotionEvidence<'_> {
    /// The pixel of `from` at a point a motion brings a pixel of `to` from, if off `from`'s border.
    fn source(&self, (sx, sy): (f64, f64)) -> Option<usize> {
        let (w, h) = (self.width, self.height);
        let (sx, sy) = (sx.round(), sy.round());
        (sx >= 1.0 && sy >= 1.0 && sx + 1.0 < w as f64 && sy + 1.0 < h as f64).then(|| sy as usize * w + sx as usize)
    }

    /// How well `to` at `i` matches `from` within a pixel of `s`: 1 (a match) to 0.
    fn fit(&self, i: usize, s: usize) -> f32 {
        let w = self.width;
        let c = &self.to[3 * i..3 * i + 3];
        let (lo, hi) = MOTION_MISMATCH;
        let mut best = i32::MAX;
        // The centre first: most pixels match there, and any match within `lo` is a full one.
        for j in [s, s - 1, s + 1, s - w, s + w, s - w - 1, s - w + 1, s + w - 1, s + w + 1] {
            let q = &self.from[3 * j..3 * j + 3];
            best = best.min((0..3).map(|k| (i32::from(c[k]) - i32::from(q[k])).abs()).sum::<i32>());
            if best as f32 <= 3.0 * lo {
                return 1.0;
            }
        }
        1.0 - ((best as f32 / 3.0 - lo) / (hi - lo)).clamp(0.0, 1.0)
    }
}

impl Evidence for MotionEvidence<'_> {
    fn at(&self, i: usize) -> f32 {
        let (x, y) = ((i % self.width) as f64, (i / self.width) as f64);
        let (from_object, from_background) = (self.to_object.apply(x, y), self.to_background.apply(x, y));
        let (o, b) = (self.source(from_object), self.source(from_background));
        // Where the two motions bring x from (nearly) the same place, a match tells them apart no
        // better than `from`'s mask did: the evidence either way counts by how far apart they are.
        let d = (from_object.0 - from_background.0).hypot(from_object.1 - from_background.1);
        let apart = ((d - 2.0) / 3.0).clamp(0.0, 1.0) as f32;
        let by_object = o.filter(|&s| self.motions.inside[s] > 2.0).map(|s| self.fit(i, s));
        let by_background = b.filter(|&s| self.motions.outside[s] >= 3.0).map(|s| self.fit(i, s));
        match (by_object, by_background) {
            (Some(o), Some(b)) => (o - b) * apart,
            // Not what the background showed: newly covered, however the object moved.
            (None, Some(b)) => (1.0 - b) - b * apart,
            (Some(o), None) => o * apart,
            (None, None) => 0.0,
        }
    }
}

/// The similarity most of the points agree with (to 1.5 px), refitted to them: RANSAC on pairs of
/// points. The background's points include a hand's, which may be as many as the wall's but move
/// together less. None with fewer than six points or six agreeing.
fn consensus_fit(pairs: &[([f32; 2], [f32; 2])]) -> Option<Similarity> {
    const TOLERANCE: f64 = 1.5;
    if pairs.len() < 6 {
        return None;
    }
    let agreeing = |m: &Similarity| -> Vec<([f32; 2], [f32; 2])> {
        pairs.iter().filter(|pair| m.residual(pair) < TOLERANCE).copied().collect()
    };
    // A fixed sequence of pairs (a linear congruential walk): the same frames give the same motion.
    let n = pairs.len();
    let mut state = 0x9e37_79b9_u64;
    let mut best: Vec<([f32; 2], [f32; 2])> = Vec::new();
    for _ in 0..64 {
        state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        let (i, j) = ((state >> 33) as usize % n, (state >> 13) as usize % n);
        if i == j {
            continue;
        }
        let Some(m) = Similarity::fit(&[pairs[i], pairs[j]]) else { continue };
        let inliers = agreeing(&m);
        if inliers.len() > best.len() {
            best = inliers;
        }
    }
    if best.len() < 6 {
        return None;
    }
    let model = Similarity::fit(&best)?;
    Similarity::fit(&agreeing(&model)).or(Some(model))
}

/// A similarity fitted to tracked points, refitted three times without the worst residuals (points
/// on fingers that moved differently). None with fewer than six points.
fn trimmed_fit(mut pairs: Vec<([f32; 2], [f32; 2])>) -> Option<Similarity> {
    let mut model = match Similarity::fit(&pairs) {
        Some(m) if pairs.len() >= 6 => m,
        _ => return None,
    };
    for _ in 0..3 {
        let mut res: Vec<f64> = pairs.iter().map(|pair| model.residual(pair)).collect();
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
    Some(model)
}

/// LK data for tracking from the next image back to the previous one: the same pyramids swapped,
/// with the gradients of the other image.
fn reversed(forward: &PyrLKPrecomputed) -> Result<PyrLKPrecomputed, kornia_image::ImageError> {
    let (mut grad_x_pyr, mut grad_y_pyr) = (Vec::new(), Vec::new());
    for img in &forward.next_pyr {
        let mut ix = Image::from_size_val(img.size(), 0.0f32)?;
        let mut iy = Image::from_size_val(img.size(), 0.0f32)?;
        scharr_spatial_gradient_float(img, &mut ix, &mut iy)?;
        grad_x_pyr.push(ix);
        grad_y_pyr.push(iy);
    }
    Ok(PyrLKPrecomputed {
        prev_pyr: forward.next_pyr.clone(),
        next_pyr: forward.prev_pyr.clone(),
        grad_x_pyr,
        grad_y_pyr,
    })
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

#[cfg(test)]
mod tests {
    use super::*;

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

    /// A wall whose colour changes along x, and on it a textured square at `x0`; `strip` paints a
    /// band right of the square in the wall's colour from far away (a face turning into view).
    fn scene(x0: u32, strip: bool) -> RgbImage {
        RgbImage::from_fn(200, 120, |x, y| {
            if (x0..x0 + 30).contains(&x) && (40..70).contains(&y) {
                let t = ((x - x0) * 7 + y * 13) % 40;
                return image::Rgb([200, 60 + t as u8, 40]);
            }
            if strip && (x0 + 30..x0 + 34).contains(&x) && (40..70).contains(&y) {
                return image::Rgb([90, 110, 180]);
            }
            image::Rgb([(x / 2) as u8, 200 - (x / 2) as u8, 180])
        })
    }

    fn square(x0: usize) -> Mask {
        Mask {
            width: 200,
            height: 120,
            data: (0..200 * 120).map(|i| (x0..x0 + 30).contains(&(i % 200)) && (40..70).contains(&(i / 200))).collect(),
        }
    }

    #[test]
    fn the_padding_repeats_the_edges() {
        let img = RgbImage::from_fn(3, 2, |x, y| image::Rgb([(40 * x + 100 * y) as u8; 3]));
        let g = grey(&img, 2).expect("grey");
        assert_eq!((g.cols(), g.rows()), (7, 6));
        let at = |x: usize, y: usize| g.as_slice()[y * 7 + x] * 255.0;
        for (x, y, v) in [(0, 0, 0.0), (2, 2, 0.0), (4, 2, 80.0), (6, 5, 180.0), (3, 5, 140.0), (6, 1, 80.0)] {
            assert!((at(x, y) - v).abs() < 1e-3, "({x}, {y}): {} against {v}", at(x, y));
        }
    }

    #[test]
    fn motions_are_tracked_up_to_the_images_edges() {
        // A smooth texture moved by (3, -2) everywhere; the mask in a corner, so that the object's
        // points and the background's both reach the image's edges.
        let texture = |x: f32, y: f32| 128.0 + 60.0 * (0.31 * x + 0.1 * y).sin() + 50.0 * (0.27 * y - 0.13 * x).cos();
        let frame = |dx: f32, dy: f32| {
            RgbImage::from_fn(140, 100, |x, y| image::Rgb([texture(x as f32 - dx, y as f32 - dy) as u8; 3]))
        };
        let (w, h) = (140, 100);
        let mask = Mask { width: w, height: h, data: (0..w * h).map(|i| i % w < 50 && i / w < 45).collect() };
        let m = motions(&frame(0.0, 0.0), &mask, &frame(3.0, -2.0)).expect("motions");
        let near = |s: &Similarity| (s.tx - 3.0).abs() < 0.3 && (s.ty + 2.0).abs() < 0.3 && (s.a - 1.0).abs() < 0.01;
        assert!(near(&m.object), "object {:?}", m.object);
        assert!(m.background.is_some_and(|b| near(&b)), "background {:?}", m.background);
    }

    #[test]
    fn evidence_follows_the_motions_and_flags_what_newly_covers_the_wall() {
        let (from, to) = (scene(60, false), scene(64, true));
        let mask = square(60);
        let (w, h) = (200, 120);
        let motions = Motions {
            object: Similarity { tx: 4.0, ..Similarity::IDENTITY },
            background: Some(Similarity::IDENTITY),
            inside: super::super::distance::distance_to(&mask.data, w, h, true),
            outside: super::super::distance::distance_to(&mask.data, w, h, false),
        };
        let evidence = motions.evidence(&from, &to).expect("a background motion");
        let at = |x: usize, y: usize| evidence.at(y * w + x);
        // The square's inside, moved with it.
        assert!(at(80, 55) > 0.5, "object {}", at(80, 55));
        // The wall beside it, still.
        assert!(at(110, 55) < -0.5, "wall {}", at(110, 55));
        // The band in a colour the wall has elsewhere, where the wall showed another: newly covered.
        assert!(at(96, 55) > 0.5, "new face {}", at(96, 55));
        // Where the wall comes out from behind the square, the motions say nothing.
        assert!(at(61, 55).abs() < 1e-6, "uncovered {}", at(61, 55));
    }

    #[test]
    fn consensus_fit_takes_the_motion_most_points_share() {
        let wall = Similarity { tx: 1.5, ty: -0.5, ..Similarity::IDENTITY };
        let hand = Similarity { a: 0.99, b: 0.05, tx: 6.0, ty: 3.0 };
        let pairs: Vec<([f32; 2], [f32; 2])> = (0..50)
            .map(|i| {
                let p = [(i * 17 % 190) as f32, (i * 29 % 110) as f32];
                let m = if i % 5 < 3 { wall } else { hand };
                let (x, y) = m.apply(f64::from(p[0]), f64::from(p[1]));
                (p, [x as f32, y as f32])
            })
            .collect();
        let fit = consensus_fit(&pairs).expect("fit");
        assert!(
            (fit.tx - wall.tx).abs() < 1e-3 && (fit.ty - wall.ty).abs() < 1e-3 && (fit.a - 1.0).abs() < 1e-4,
            "{fit:?}"
        );
        // Too few points to tell.
        assert!(consensus_fit(&pairs[..5]).is_none());
    }
}
