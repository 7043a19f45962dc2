//! Guided matching: more matches for a pair whose verified matches already tie its two frames
//! together. Each corner of the first frame that no match holds yet is predicted in the second frame
//! by the affine map of its nearest verified matches, and its patch, warped by that map, is aligned
//! there by Gauss-Newton (translation, gain and bias). A track's fixed square window drifts where a
//! turning object foreshortens its surface; the warped patch does not. Where a feature is too plain
//! for SIFT to match on its own, the neighbours' prediction says where to look.
//!
//! Matches found in one round join the neighbours of the next, so the matches grow outwards from
//! where the matcher found them.

use super::epipolar::sampson_distance;
use super::local::{Affine, LocalConfig, robust_affine};
use super::{Match, MatchFrame};
use nalgebra::{Matrix3, Matrix4, Point2, Vector4};

#[derive(Debug, Clone, Copy)]
pub struct GuidedConfig {
    /// Verified matches (nearest in the first frame) whose affine map predicts a corner.
    pub neighbours: usize,
    /// A corner is predicted only if all its neighbours lie this close, in pixels: farther out, the map
    /// may be another surface's.
    pub max_neighbour_px: f32,
    /// The patch is (2 h + 1)^2 pixels of the first frame, those inside its mask.
    pub half_window: i32,
    pub iterations: usize,
    /// Whole-pixel offsets up to this far around the prediction are tried before the refinement.
    pub search_px: i32,
    /// The refined position may lie this far from the best offset, in pixels.
    pub max_shift_px: f64,
    /// Zero-mean normalised cross-correlation of the patch and its aligned image, at least.
    pub min_zncc: f64,
    /// Sampson distance to the pair's fundamental matrix (fitted on the verified matches), at most.
    pub max_sampson_px: f64,
    /// Rounds of growth.
    pub rounds: usize,
    /// Pairs more than a frame apart also get the matches carried through a frame between ([`chain`]).
    pub through: bool,
}

/// How a point's neighbours are chosen and fitted, as [`GuidedConfig`] sets it.
#[derive(Debug, Clone, Copy)]
struct Neighbourhood {
    /// Matches an affine map is fitted to (at least 3).
    k: usize,
    /// Of them, the best-fitting ones it is fitted again to (as the neighbour check does).
    refit: usize,
    /// Squared distance in pixels within which all `k` must lie.
    reach: f32,
}

impl GuidedConfig {
    fn neighbourhood(&self) -> Neighbourhood {
        let k = self.neighbours.max(3);
        let refit = ((k as f64 * LocalConfig::default().keep_fraction).ceil() as usize).clamp(3, k);
        Neighbourhood { k, refit, reach: self.max_neighbour_px * self.max_neighbour_px }
    }
}

impl Default for GuidedConfig {
    fn default() -> Self {
        Self {
            neighbours: 8,
            max_neighbour_px: 30.0,
            half_window: 5,
            iterations: 12,
            search_px: 3,
            max_shift_px: 2.0,
            min_zncc: 0.9,
            max_sampson_px: 0.75,
            rounds: 2,
            through: true,
        }
    }
}

/// New matches for the pair (a, b) from `corners` of frame a (none already in `verified`, within 1.5
/// px); `f` is the pair's fundamental matrix (x_b^T F x_a = 0).
pub fn densify(
    a: &MatchFrame,
    b: &MatchFrame,
    corners: &[[f32; 2]],
    verified: &[Match],
    f: &Matrix3<f64>,
    config: &GuidedConfig,
) -> Vec<Match> {
    let hood = config.neighbourhood();
    let mut seeds: Vec<Match> = verified.to_vec();
    let mut open: Vec<[f32; 2]> = corners
        .iter()
        .filter(|c| !verified.iter().any(|m| (m.a[0] - c[0]).abs() < 1.5 && (m.a[1] - c[1]).abs() < 1.5))
        .copied()
        .collect();
    let mut order: Vec<(f32, usize)> = Vec::new();
    for _ in 0..config.rounds {
        if seeds.len() < hood.k {
            break;
        }
        let mut found = Vec::new();
        let mut still_open = Vec::new();
        for &c in &open {
            // Too far from the matches so far: perhaps within reach of the next round's.
            let Some(near) = nearest(&seeds, c, &hood, &mut order) else {
                still_open.push(c);
                continue;
            };
            let Some(map) = robust_affine(&seeds, &near, c, hood.refit) else { continue };
            let Some(m) = aligned(a, b, c, &map, config) else { continue };
            let (pa, pb) =
                (Point2::new(f64::from(c[0]), f64::from(c[1])), Point2::new(f64::from(m.b[0]), f64::from(m.b[1])));
            if sampson_distance(f, &pa, &pb) <= config.max_sampson_px {
                found.push(m);
            }
        }
        if found.is_empty() {
            break;
        }
        seeds.extend_from_slice(&found);
        open = still_open;
    }
    seeds.split_off(verified.len())
}

/// Matches for the pair (a, b) carried through a frame c between them: each match of (a, c) is
/// taken on to b by the affine map of its nearest matches of (c, b), and then aligned straight from
/// a to b (warped by the map of its nearest carried neighbours), so that the steps' errors do not add
/// up. For pairs too far apart for the matcher alone; they still face the epipolar check.
pub fn chain(a: &MatchFrame, b: &MatchFrame, ac: &[Match], cb: &[Match], config: &GuidedConfig) -> Vec<Match> {
    let hood = config.neighbourhood();
    let mut order: Vec<(f32, usize)> = Vec::new();
    // Carried on by (c, b): a's point and where it should be in b.
    let carried: Vec<Match> = ac
        .iter()
        .filter_map(|m| {
            let near = nearest(cb, m.b, &hood, &mut order)?;
            let q = robust_affine(cb, &near, m.b, hood.refit)?.apply(m.b, m.b);
            Some(Match { a: m.a, b: [q[0] as f32, q[1] as f32], confidence: m.confidence })
        })
        .collect();
    carried
        .iter()
        .filter_map(|m| {
            let near = nearest(&carried, m.a, &hood, &mut order)?;
            aligned(a, b, m.a, &robust_affine(&carried, &near, m.a, hood.refit)?, config)
        })
        .collect()
}

/// Indices of the `hood.k` matches of `set` whose first-frame points lie nearest to `p`; None unless
/// all of them lie within its reach. `order` is scratch space.
fn nearest(set: &[Match], p: [f32; 2], hood: &Neighbourhood, order: &mut Vec<(f32, usize)>) -> Option<Vec<usize>> {
    let (k, reach) = (hood.k, hood.reach);
    if set.len() < k {
        return None;
    }
    order.clear();
    order.extend(set.iter().enumerate().map(|(j, m)| ((m.a[0] - p[0]).powi(2) + (m.a[1] - p[1]).powi(2), j)));
    order.select_nth_unstable_by(k - 1, |x, y| x.0.total_cmp(&y.0));
    order[..k].iter().all(|&(d, _)| d <= reach).then(|| order[..k].iter().map(|&(_, j)| j).collect())
}

/// The match of a's point `c` that `map` (of its neighbours, centred on `c`) predicts, once aligned
/// ([`align`]) and well inside b's mask; its confidence is the ZNCC's margin over the threshold.
fn aligned(a: &MatchFrame, b: &MatchFrame, c: [f32; 2], map: &Affine, config: &GuidedConfig) -> Option<Match> {
    let linear = [[map.rows[0].x, map.rows[0].y], [map.rows[1].x, map.rows[1].y]];
    let (q, zncc) = align(a, b, c, linear, [map.rows[0].z, map.rows[1].z], config)?;
    let q = [q[0] as f32, q[1] as f32];
    let confidence = ((zncc - config.min_zncc) / (1.0 - config.min_zncc)).clamp(0.0, 1.0) as f32;
    b.well_inside(q[0], q[1]).then_some(Match { a: c, b: q, confidence })
}

/// Bilinear value of frame b at (x, y) and its gradient (the interpolant's, piecewise linear); None
/// outside the frame.
fn sample(frame: &MatchFrame, x: f64, y: f64) -> Option<(f64, f64, f64)> {
    let (x0, y0) = (x.floor(), y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= frame.width as f64 || y0 + 1.0 >= frame.height as f64 {
        return None;
    }
    let (fx, fy) = (x - x0, y - y0);
    let i = y0 as usize * frame.width + x0 as usize;
    let g = &frame.grey;
    let (v00, v10, v01, v11) =
        (f64::from(g[i]), f64::from(g[i + 1]), f64::from(g[i + frame.width]), f64::from(g[i + frame.width + 1]));
    let top = v00 + fx * (v10 - v00);
    let bottom = v01 + fx * (v11 - v01);
    let value = top + fy * (bottom - top);
    let dx = (1.0 - fy) * (v10 - v00) + fy * (v11 - v01);
    let dy = bottom - top;
    Some((value, dx, dy))
}

/// Aligns the patch of frame a around corner `c` in frame b: x_b = p + A (x_a - c), with A fixed and
/// p, a gain and a bias solved by Gauss-Newton from `predicted`. Returns p and the patches' ZNCC.
fn align(
    a: &MatchFrame,
    b: &MatchFrame,
    c: [f32; 2],
    linear: [[f64; 2]; 2],
    predicted: [f64; 2],
    config: &GuidedConfig,
) -> Option<([f64; 2], f64)> {
    let h = config.half_window;
    let (cx, cy) = (c[0].round() as i64, c[1].round() as i64);
    let (w, hgt) = (a.width as i64, a.height as i64);
    let mut offsets = Vec::new();
    let mut template = Vec::new();
    for dy in -h..=h {
        for dx in -h..=h {
            let (x, y) = (cx + i64::from(dx), cy + i64::from(dy));
            if x >= 0 && y >= 0 && x < w && y < hgt && a.mask[(y * w + x) as usize] {
                offsets.push(((x as f32 - c[0]) as f64, (y as f32 - c[1]) as f64));
                template.push(f64::from(a.grey[(y * w + x) as usize]));
            }
        }
    }
    let side = (2 * h + 1) as usize;
    if offsets.len() * 2 < side * side {
        return None;
    }
    let warp = |p: [f64; 2], (dx, dy): (f64, f64)| {
        (p[0] + linear[0][0] * dx + linear[0][1] * dy, p[1] + linear[1][0] * dx + linear[1][1] * dy)
    };
    // The neighbours' prediction may be off by more than Gauss-Newton's basin on fine texture (a
    // label's print): the best ZNCC over whole-pixel offsets around it starts the refinement.
    let search = config.search_px;
    let mut start = (f64::NEG_INFINITY, predicted);
    let mut values = vec![0.0; offsets.len()];
    for oy in -search..=search {
        for ox in -search..=search {
            let q = [predicted[0] + f64::from(ox), predicted[1] + f64::from(oy)];
            let mut ok = true;
            for (v, o) in values.iter_mut().zip(&offsets) {
                let (x, y) = warp(q, *o);
                match sample(b, x, y) {
                    Some(s) => *v = s.0,
                    None => ok = false,
                }
            }
            if let Some(score) = ok.then(|| zncc(&template, &values)).flatten()
                && score > start.0
            {
                start = (score, q);
            }
        }
    }
    let predicted = start.1;
    let (mut p, mut gain, mut bias) = (predicted, 1.0, 0.0);
    for _ in 0..config.iterations {
        let mut normal = Matrix4::<f64>::zeros();
        let mut rhs = Vector4::<f64>::zeros();
        for (o, t) in offsets.iter().zip(&template) {
            let (x, y) = warp(p, *o);
            let (v, gx, gy) = sample(b, x, y)?;
            let r = gain * v + bias - t;
            let j = Vector4::new(gain * gx, gain * gy, v, 1.0);
            normal += j * j.transpose();
            rhs += j * r;
        }
        let step = normal.lu().solve(&(-rhs))?;
        p = [p[0] + step[0], p[1] + step[1]];
        gain += step[2];
        bias += step[3];
        if (p[0] - predicted[0]).hypot(p[1] - predicted[1]) > 2.0 * config.max_shift_px || gain <= 0.0 {
            return None;
        }
        if step[0].hypot(step[1]) < 0.01 {
            break;
        }
    }
    if (p[0] - predicted[0]).hypot(p[1] - predicted[1]) > config.max_shift_px {
        return None;
    }
    let warped: Option<Vec<f64>> =
        offsets.iter().map(|o| warp(p, *o)).map(|(x, y)| sample(b, x, y).map(|s| s.0)).collect();
    let zncc = zncc(&template, &warped?)?;
    (zncc >= config.min_zncc).then_some((p, zncc))
}

/// Zero-mean normalised cross-correlation; None for a flat patch.
fn zncc(u: &[f64], v: &[f64]) -> Option<f64> {
    let n = u.len() as f64;
    let (mu, mv) = (u.iter().sum::<f64>() / n, v.iter().sum::<f64>() / n);
    let (mut uv, mut uu, mut vv) = (0.0, 0.0, 0.0);
    for (x, y) in u.iter().zip(v) {
        uv += (x - mu) * (y - mv);
        uu += (x - mu) * (x - mu);
        vv += (y - mv) * (y - mv);
    }
    (uu > 1e-9 && vv > 1e-9).then(|| uv / (uu * vv).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth texture seen through an affine map x = M u + s (u: the texture's coordinates), grey
    /// levels scaled and shifted (the light changes as the object turns). The identity view has a box
    /// mask; a moved one is masked everywhere (wherever the map takes the box).
    fn view(index: usize, m: [[f64; 2]; 2], s: [f64; 2], gain: f64, bias: f64) -> MatchFrame {
        let (width, height) = (320, 240);
        let texture = |x: f64, y: f64| {
            let waves = [(0.31, 0.17, 0.0), (-0.13, 0.41, 1.0), (0.23, -0.29, 2.0), (0.07, 0.11, 0.5)];
            waves.iter().map(|(a, b, c)| (a * x + b * y + c).sin()).sum::<f64>()
        };
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        let inv = [[m[1][1] / det, -m[0][1] / det], [-m[1][0] / det, m[0][0] / det]];
        let grey = (0..width * height)
            .map(|i| {
                let (u, v) = ((i % width) as f64 - s[0], (i / width) as f64 - s[1]);
                let (x, y) = (inv[0][0] * u + inv[0][1] * v, inv[1][0] * u + inv[1][1] * v);
                (gain * (128.0 + 28.0 * texture(x, y)) + bias) as f32
            })
            .collect();
        let moved = index > 0;
        let mask = (0..width * height)
            .map(|i| moved || ((60..260).contains(&(i % width)) && (40..200).contains(&(i / width))))
            .collect();
        MatchFrame { index, width, height, grey, mask }
    }

    const IDENTITY: [[f64; 2]; 2] = [[1.0, 0.0], [0.0, 1.0]];

    fn frames(m: [[f64; 2]; 2], s: [f64; 2]) -> (MatchFrame, MatchFrame) {
        (view(0, IDENTITY, [0.0; 2], 1.0, 0.0), view(1, m, s, 0.8, 20.0))
    }

    fn apply(m: [[f64; 2]; 2], s: [f64; 2], p: [f32; 2]) -> [f64; 2] {
        let (x, y) = (f64::from(p[0]), f64::from(p[1]));
        [m[0][0] * x + m[0][1] * y + s[0], m[1][0] * x + m[1][1] * y + s[1]]
    }

    fn grid(n: (usize, usize), origin: [f32; 2], step: f32) -> Vec<[f32; 2]> {
        (0..n.0)
            .flat_map(|i| (0..n.1).map(move |j| [origin[0] + step * i as f32, origin[1] + step * j as f32]))
            .collect()
    }

    /// With F = 0 every Sampson distance is infinite: the tests leave that check out (their frames
    /// have no epipolar geometry) by an infinite threshold.
    fn any_f() -> Matrix3<f64> {
        Matrix3::zeros()
    }

    #[test]
    fn matches_carried_through_a_frame_between_are_aligned_straight_to_the_last() {
        // a -> c: a turn and a shift; c -> b: another turn, a shear and a shrink.
        let (m1, s1) = ([[0.97, -0.24], [0.24, 0.97]], [20.0, -8.0]);
        let (m2, s2) = ([[0.9, -0.3], [0.25, 0.95]], [45.0, -20.0]);
        // Frame c's pixels are never read: chain works from the pairs' matches and frames a and b.
        let b = {
            // b = M2 (M1 u + s1) + s2
            let m = [
                [m2[0][0] * m1[0][0] + m2[0][1] * m1[1][0], m2[0][0] * m1[0][1] + m2[0][1] * m1[1][1]],
                [m2[1][0] * m1[0][0] + m2[1][1] * m1[1][0], m2[1][0] * m1[0][1] + m2[1][1] * m1[1][1]],
            ];
            let s = apply(m2, s2, [s1[0] as f32, s1[1] as f32]);
            (view(2, m, s, 0.8, 20.0), m, s)
        };
        let (b, m, s) = b;
        let a = view(0, IDENTITY, [0.0; 2], 1.0, 0.0);
        let exact = |m: [[f64; 2]; 2], s: [f64; 2], p: [f32; 2]| {
            let q = apply(m, s, p);
            Match { a: p, b: [q[0] as f32, q[1] as f32], confidence: 1.0 }
        };
        // (a, c) on one grid, (c, b) on another, off by up to a pixel: carried, each lands off the truth.
        let ac: Vec<Match> = grid((12, 9), [100.0, 70.0], 9.0).into_iter().map(|p| exact(m1, s1, p)).collect();
        let cb: Vec<Match> = grid((14, 12), [90.0, 60.0], 9.0)
            .into_iter()
            .enumerate()
            .map(|(i, p)| {
                let mut t = exact(m2, s2, p);
                t.b[0] += 0.9 * ((i % 3) as f32 - 1.0);
                t
            })
            .collect();
        let config = GuidedConfig::default();
        let found = chain(&a, &b, &ac, &cb, &config);
        assert!(found.len() > ac.len() * 3 / 4, "only {} of {} carried", found.len(), ac.len());
        // Bilinear sampling of this fine texture biases a patch by up to a few tenths of a pixel;
        // the carried errors (up to a pixel) are gone.
        let errors: Vec<f64> = found
            .iter()
            .map(|f| {
                let q = apply(m, s, f.a);
                (f64::from(f.b[0]) - q[0]).hypot(f64::from(f.b[1]) - q[1])
            })
            .collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let worst = errors.iter().copied().fold(0.0, f64::max);
        assert!(mean < 0.1 && worst < 0.4, "errors: mean {mean} px, worst {worst} px");
    }

    #[test]
    fn a_warped_patch_is_aligned_where_the_affine_motion_puts_it() {
        let (angle, scale) = (0.35f64, 1.1);
        let m = [[scale * angle.cos(), -scale * angle.sin() + 0.05], [scale * angle.sin(), scale * angle.cos()]];
        let s = [30.0, -12.0];
        let (a, b) = frames(m, s);
        let truth = |p: [f32; 2]| apply(m, s, p);
        // A few verified matches on a coarse grid; corners on a fine one between them.
        let verified: Vec<Match> = (0..6)
            .flat_map(|i| (0..5).map(move |j| [110.0 + 18.0 * i as f32, 80.0 + 18.0 * j as f32]))
            .map(|p| {
                let q = truth(p);
                Match { a: p, b: [q[0] as f32, q[1] as f32], confidence: 1.0 }
            })
            .collect();
        let corners: Vec<[f32; 2]> =
            (0..20).flat_map(|i| (0..15).map(move |j| [104.0 + 5.0 * i as f32, 74.0 + 5.0 * j as f32])).collect();
        // Verified matches perturbed by up to a pixel: the prediction is off, the alignment is not.
        let noisy: Vec<Match> = verified
            .iter()
            .enumerate()
            .map(|(i, m)| Match { b: [m.b[0] + 0.8 * ((i % 3) as f32 - 1.0), m.b[1] - 0.6 * ((i % 2) as f32)], ..*m })
            .collect();
        let config = GuidedConfig { max_sampson_px: f64::INFINITY, ..GuidedConfig::default() };
        let found = densify(&a, &b, &corners, &noisy, &any_f(), &config);
        assert!(found.len() > 200, "only {} of {} corners matched", found.len(), corners.len());
        for m in &found {
            let q = truth(m.a);
            let error = (f64::from(m.b[0]) - q[0]).hypot(f64::from(m.b[1]) - q[1]);
            assert!(error < 0.25, "corner {:?}: {error} px off", m.a);
        }
        // None repeats a verified match.
        assert!(
            found
                .iter()
                .all(|m| !verified.iter().any(|v| (v.a[0] - m.a[0]).abs() < 1.5 && (v.a[1] - m.a[1]).abs() < 1.5))
        );
    }

    #[test]
    fn a_patch_that_does_not_correlate_is_not_matched() {
        let m = [[1.0, 0.0], [0.0, 1.0]];
        let (a, mut b) = frames(m, [10.0, 5.0]);
        // Frame b's content replaced by another texture: nothing there is the patch.
        for (i, g) in b.grey.iter_mut().enumerate() {
            let (x, y) = ((i % b.width) as f32, (i / b.width) as f32);
            *g = 128.0 + 40.0 * (0.9 * x - 0.7 * y).sin() * (0.5 * y).cos();
        }
        let verified: Vec<Match> = (0..6)
            .flat_map(|i| (0..5).map(move |j| [110.0 + 18.0 * i as f32, 80.0 + 18.0 * j as f32]))
            .map(|p| Match { a: p, b: [p[0] + 10.0, p[1] + 5.0], confidence: 1.0 })
            .collect();
        let corners: Vec<[f32; 2]> = (0..10).map(|i| [115.0 + 7.0 * i as f32, 100.0]).collect();
        let config = GuidedConfig { max_sampson_px: f64::INFINITY, ..GuidedConfig::default() };
        assert!(densify(&a, &b, &corners, &verified, &any_f(), &config).is_empty());
    }
}
