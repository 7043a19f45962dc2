//! Dense short-baseline matches from feature tracks: Shi-Tomasi corners inside the mask of each frame,
//! followed through the next frames with pyramidal Lucas-Kanade (kornia-imgproc), keeping a track only
//! while the forward-backward check holds and it stays inside the masks. Every frame a track reaches
//! gives a match with the frame it started in.

use super::{Match, MatchError, MatchFrame};
use kornia_image::{Image, ImageSize};
use kornia_imgproc::features::gftt_response;
use kornia_imgproc::optical_flow_pyr_lk::{
    PyrLKError, PyrLKParams, build_lk_precomputed, calc_optical_flow_pyr_lk_with_precomputed,
};
use std::collections::{HashMap, VecDeque};

#[derive(Debug, Clone, Copy)]
pub struct TrackConfig {
    /// Corners seeded per frame, at most.
    pub max_corners: usize,
    /// Minimum distance between seeded corners, in pixels.
    pub min_distance: usize,
    /// Corner response relative to the frame's strongest corner.
    pub quality: f32,
    /// A track survives a step only if tracking back lands within this many pixels of where it was.
    pub max_forward_backward_px: f32,
    /// Tracks are followed at most this many frames; SIFT covers the longer gaps.
    pub max_length: usize,
    /// From the second step on, a track's position is re-solved by LK straight from the frame it
    /// started in (seeded with the chained position), so chained steps do not add up their drift
    /// along the epipolar line, which RANSAC cannot see. A track whose direct solve fails, or lands
    /// further than this from the chained position, ends (on the can's test scan 0.75 px keeps 10 %
    /// fewer matches at gap 3 for no gain, 3 px lets the share within 3 px of the truth fall to 94 %).
    /// A direct backward check as well was tried: fewer matches, no more accurate.
    pub max_direct_shift_px: f32,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            max_corners: 600,
            min_distance: 5,
            quality: 0.01,
            max_forward_backward_px: 0.3,
            max_length: 6,
            max_direct_shift_px: 1.5,
        }
    }
}

fn image(frame: &MatchFrame) -> Result<Image<f32, 1>, MatchError> {
    let data: Vec<f32> = frame.grey.iter().map(|g| g / 255.0).collect();
    Image::new(ImageSize { width: frame.width, height: frame.height }, data)
        .map_err(|e| MatchError::Matcher { frame: frame.index, reason: e.to_string() })
}

/// Strong, well-spread corners inside the mask (not within 3 px of its border, where the window
/// straddles the background).
fn corners(frame: &MatchFrame, img: &Image<f32, 1>, config: &TrackConfig) -> Result<Vec<[f32; 2]>, MatchError> {
    let err = |e: kornia_image::ImageError| MatchError::Matcher { frame: frame.index, reason: e.to_string() };
    let mut response = Image::from_size_val(img.size(), 0.0f32).map_err(err)?;
    gftt_response(img, &mut response, 3, 5, true).map_err(err)?;
    let (w, h) = (frame.width, frame.height);
    let r = response.as_slice();
    let inner = |x: usize, y: usize| {
        x >= 3
            && y >= 3
            && x + 3 < w
            && y + 3 < h
            && [(0, 0), (3, 0), (0, 3)]
                .iter()
                .all(|&(dx, dy)| frame.mask[(y - dy) * w + x - dx] && frame.mask[(y + dy) * w + x + dx])
    };
    let mut candidates: Vec<(f32, usize, usize)> = Vec::new();
    let Some((x0, y0, x1, y1)) = frame.mask_box() else { return Ok(Vec::new()) };
    for y in y0..=y1 {
        for x in x0..=x1 {
            let v = r[y * w + x];
            if v > 0.0 && inner(x, y) {
                candidates.push((v, x, y));
            }
        }
    }
    let best = candidates.iter().map(|c| c.0).fold(0.0, f32::max);
    candidates.retain(|c| c.0 >= config.quality * best);
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0));
    // Greedy spread: a corner is taken unless a stronger one lies within min_distance (cell grid).
    let cell = config.min_distance.max(1);
    let (gw, gh) = (w / cell + 1, h / cell + 1);
    let mut taken: Vec<Vec<[f32; 2]>> = vec![Vec::new(); gw * gh];
    let mut out = Vec::new();
    let d2 = (config.min_distance * config.min_distance) as f32;
    for (_, x, y) in candidates {
        let (cx, cy) = (x / cell, y / cell);
        let near = (cy.saturating_sub(1)..=(cy + 1).min(gh - 1)).any(|gy| {
            (cx.saturating_sub(1)..=(cx + 1).min(gw - 1)).any(|gx| {
                taken[gy * gw + gx].iter().any(|p| (p[0] - x as f32).powi(2) + (p[1] - y as f32).powi(2) < d2)
            })
        });
        if !near {
            let p = [x as f32, y as f32];
            taken[cy * gw + cx].push(p);
            out.push(p);
            if out.len() >= config.max_corners {
                break;
            }
        }
    }
    Ok(out)
}

/// A track seeded in frame `start`: where it began and where it is now.
struct Seeded {
    start: usize,
    origin: Vec<[f32; 2]>,
    current: Vec<[f32; 2]>,
    error: Vec<f32>,
    alive: Vec<bool>,
}

/// Matches (start frame, later frame) -> matches, for every pair up to `interval` apart.
pub fn track_matches(
    frames: &[MatchFrame],
    interval: usize,
    config: &TrackConfig,
) -> Result<HashMap<(usize, usize), Vec<Match>>, MatchError> {
    let params = PyrLKParams::default();
    let interval = interval.min(config.max_length);
    let mut out = HashMap::new();
    let mut active: Vec<Seeded> = Vec::new();
    let lk_err = |frame: usize| move |e: PyrLKError| MatchError::Matcher { frame, reason: e.to_string() };
    // The images of the frames live tracks started in, for the direct solves.
    let mut recent: VecDeque<(usize, Image<f32, 1>)> = VecDeque::new();
    let mut next_img = match frames.first() {
        Some(f) => image(f)?,
        None => return Ok(out),
    };
    for t in 0..frames.len().saturating_sub(1) {
        let img = next_img;
        next_img = image(&frames[t + 1])?;
        let seeds = corners(&frames[t], &img, config)?;
        if !seeds.is_empty() {
            let n = seeds.len();
            active.push(Seeded {
                start: t,
                origin: seeds.clone(),
                current: seeds,
                error: vec![0.0; n],
                alive: vec![true; n],
            });
        }
        active.retain(|s| t + 1 - s.start <= interval && s.alive.iter().any(|a| *a));
        recent.retain(|(f, _)| active.iter().any(|s| s.start == *f));
        // All live tracks advance together: one forward and one backward LK solve per step.
        let points: Vec<[f32; 2]> =
            active.iter().flat_map(|s| s.current.iter().zip(&s.alive).filter(|(_, a)| **a).map(|(p, _)| *p)).collect();
        if points.is_empty() {
            recent.push_back((t, img));
            continue;
        }
        let forward = build_lk_precomputed(&img, &next_img, params.max_level).map_err(lk_err(t))?;
        let ahead = calc_optical_flow_pyr_lk_with_precomputed(&forward, &points, None, &params).map_err(lk_err(t))?;
        drop(forward);
        let backward = build_lk_precomputed(&next_img, &img, params.max_level).map_err(lk_err(t + 1))?;
        let back = calc_optical_flow_pyr_lk_with_precomputed(&backward, &ahead.next_pts, None, &params)
            .map_err(lk_err(t + 1))?;
        drop(backward);
        recent.push_back((t, img));
        let mut k = 0;
        let next = &frames[t + 1];
        for s in active.iter_mut() {
            for i in 0..s.current.len() {
                if !s.alive[i] {
                    continue;
                }
                let (p, q, r) = (points[k], ahead.next_pts[k], back.next_pts[k]);
                let fb = ((r[0] - p[0]).powi(2) + (r[1] - p[1]).powi(2)).sqrt();
                s.alive[i] = ahead.status[k] == 1 && back.status[k] == 1 && fb <= config.max_forward_backward_px;
                s.current[i] = q;
                s.error[i] += fb;
                k += 1;
            }
            if t > s.start {
                let origin = recent.iter().find(|(f, _)| *f == s.start).map(|(_, im)| im);
                if let Some(origin) = origin {
                    refine_direct(s, origin, &next_img, config).map_err(lk_err(t + 1))?;
                }
            }
            for i in 0..s.current.len() {
                let q = s.current[i];
                s.alive[i] = s.alive[i]
                    && [(0.0, 0.0), (2.0, 0.0), (-2.0, 0.0), (0.0, 2.0), (0.0, -2.0)]
                        .iter()
                        .all(|(dx, dy)| next.in_mask(q[0] + dx, q[1] + dy));
            }
            let matches: Vec<Match> = (0..s.current.len())
                .filter(|&i| s.alive[i])
                .map(|i| Match { a: s.origin[i], b: s.current[i], confidence: (-s.error[i]).exp() })
                .collect();
            if !matches.is_empty() {
                out.insert((s.start, t + 1), matches);
            }
        }
    }
    Ok(out)
}

/// Re-solves the live tracks of `s` by LK from their origin in the frame they started in straight
/// to `next`, seeded with their chained positions (a short pyramid suffices from that close).
fn refine_direct(
    s: &mut Seeded,
    origin: &Image<f32, 1>,
    next: &Image<f32, 1>,
    config: &TrackConfig,
) -> Result<(), PyrLKError> {
    let live: Vec<usize> = (0..s.current.len()).filter(|&i| s.alive[i]).collect();
    if live.is_empty() {
        return Ok(());
    }
    let params = PyrLKParams { max_level: 1, use_initial_flow: true, ..PyrLKParams::default() };
    let from: Vec<[f32; 2]> = live.iter().map(|&i| s.origin[i]).collect();
    let guess: Vec<[f32; 2]> = live.iter().map(|&i| s.current[i]).collect();
    let direct = build_lk_precomputed(origin, next, params.max_level)?;
    let solved = calc_optical_flow_pyr_lk_with_precomputed(&direct, &from, Some(&guess), &params)?;
    for (j, &i) in live.iter().enumerate() {
        let (q, g) = (solved.next_pts[j], guess[j]);
        let shift = ((q[0] - g[0]).powi(2) + (q[1] - g[1]).powi(2)).sqrt();
        s.alive[i] = solved.status[j] == 1 && shift <= config.max_direct_shift_px;
        s.current[i] = q;
    }
    Ok(())
}
