//! Dense short-baseline matches from feature tracks: Shi-Tomasi corners inside the mask of each frame,
//! followed through the next frames with pyramidal Lucas-Kanade (kornia-imgproc), keeping a track only
//! while the forward-backward check holds and it stays inside the masks. Every frame a track reaches
//! gives a match with the frame it started in. Corners and masks live in the frame's pixels; LK runs
//! on the crop around each pair's masks, upsampled by [`TrackConfig::upsample`].

use super::{Match, MatchError, MatchFrame};
use kornia_image::{Image, ImageSize};
use kornia_imgproc::features::gftt_response;
use kornia_imgproc::interpolation::InterpolationMode;
use kornia_imgproc::optical_flow_pyr_lk::{
    PyrLKError, PyrLKParams, build_lk_precomputed, calc_optical_flow_pyr_lk_with_precomputed,
};
use kornia_imgproc::resize::resize;
use std::collections::HashMap;

#[derive(Debug, Clone, Copy)]
pub struct TrackConfig {
    /// Corners seeded per frame, at most.
    pub max_corners: usize,
    /// Minimum distance between seeded corners, in pixels. 3 rather than 5 (with up to 2000 corners,
    /// not 600) gives the sugar box 168 / 127 / 102 / 89 / 74 matches per pair at gaps 1-5 instead of
    /// 123 / 95 / 76 / 66 / 58, at the same accuracy; 2 would add a little more, of ever closer tracks.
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
    /// LK runs on the frames upsampled this many times (bilinear). kornia's LK window is fixed at
    /// 21 x 21 pixels, and on an object only a few windows across that window spans surface whose
    /// image motion differs (foreshortening as it turns) or has too little texture, and the track
    /// drifts: on the Blender mustard (an object 60-120 px wide moving 18 px a frame) the tracks were
    /// 85 / 50 / 21 % within 3 px of the truth at gaps 1 / 2 / 3 at 1x, 94 / 90 % at gaps 1 / 2 at 2x. On the
    /// synthetic scans 2x also helps (mustard 94.3 -> 96.9 % within 3 px over gaps 1-5). The eigenvalue
    /// threshold of LK stays kornia's, which at 2x (gradients halve) rejects the weakest corners: with
    /// it scaled down to match, the drift came back (88 % within 3 px on the Blender scan).
    pub upsample: usize,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            max_corners: 2000,
            min_distance: 3,
            quality: 0.01,
            max_forward_backward_px: 0.3,
            max_length: 6,
            max_direct_shift_px: 1.5,
            upsample: 2,
        }
    }
}

fn image(frame: &MatchFrame) -> Result<Image<f32, 1>, MatchError> {
    let data: Vec<f32> = frame.grey.iter().map(|g| g / 255.0).collect();
    Image::new(ImageSize { width: frame.width, height: frame.height }, data)
        .map_err(|e| MatchError::Matcher { frame: frame.index, reason: e.to_string() })
}

/// Pixels around the masks that LK sees: its 21-pixel window at the pyramid's coarsest level (8x) in
/// the upsampled image, and the object's motion between the two frames.
const CROP_MARGIN: usize = 48;

/// The part of two frames that LK runs on: the box around both their masks (plus [`CROP_MARGIN`]),
/// upsampled `scale` times. Positions map between the frames' pixels and the crop's on kornia's
/// half-pixel grid: frame pixel x is at s (x - x0) + (s - 1) / 2 in the crop.
struct Crop {
    x0: usize,
    y0: usize,
    width: usize,
    height: usize,
    scale: f32,
}

impl Crop {
    /// None when neither frame has a mask.
    fn around(boxes: &[Option<(usize, usize, usize, usize)>], frame: &MatchFrame, scale: usize) -> Option<Self> {
        let (x0, y0, x1, y1) = boxes.iter().flatten().fold(None, |acc: Option<(usize, usize, usize, usize)>, b| {
            Some(acc.map_or(*b, |a| (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3))))
        })?;
        let (x0, y0) = (x0.saturating_sub(CROP_MARGIN), y0.saturating_sub(CROP_MARGIN));
        let (x1, y1) = ((x1 + CROP_MARGIN).min(frame.width - 1), (y1 + CROP_MARGIN).min(frame.height - 1));
        Some(Self { x0, y0, width: x1 - x0 + 1, height: y1 - y0 + 1, scale: scale.max(1) as f32 })
    }

    fn up(&self, p: &[[f32; 2]]) -> Vec<[f32; 2]> {
        let (s, o) = (self.scale, 0.5 * (self.scale - 1.0));
        p.iter().map(|q| [s * (q[0] - self.x0 as f32) + o, s * (q[1] - self.y0 as f32) + o]).collect()
    }

    fn down(&self, p: &[[f32; 2]]) -> Vec<[f32; 2]> {
        let (s, o) = (self.scale, 0.5 * (self.scale - 1.0));
        p.iter().map(|q| [(q[0] - o) / s + self.x0 as f32, (q[1] - o) / s + self.y0 as f32]).collect()
    }

    /// The crop of `frame`, upsampled (bilinear, kornia-imgproc).
    fn image(&self, frame: &MatchFrame) -> Result<Image<f32, 1>, MatchError> {
        let err = |e: kornia_image::ImageError| MatchError::Matcher { frame: frame.index, reason: e.to_string() };
        let mut data = Vec::with_capacity(self.width * self.height);
        for y in self.y0..self.y0 + self.height {
            let row = &frame.grey[y * frame.width + self.x0..y * frame.width + self.x0 + self.width];
            data.extend(row.iter().map(|g| g / 255.0));
        }
        let native = Image::new(ImageSize { width: self.width, height: self.height }, data).map_err(err)?;
        if self.scale == 1.0 {
            return Ok(native);
        }
        let size = ImageSize {
            width: (self.width as f32 * self.scale) as usize,
            height: (self.height as f32 * self.scale) as usize,
        };
        let mut out = Image::from_size_val(size, 0.0f32).map_err(err)?;
        resize(&native, &mut out, InterpolationMode::Bilinear).map_err(err)?;
        Ok(out)
    }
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

/// The corners tracks are seeded at in `frame` (guided matching starts from them too).
pub fn frame_corners(frame: &MatchFrame, config: &TrackConfig) -> Result<Vec<[f32; 2]>, MatchError> {
    corners(frame, &image(frame)?, config)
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
    let boxes: Vec<_> = frames.iter().map(MatchFrame::mask_box).collect();
    let mut out = HashMap::new();
    let mut active: Vec<Seeded> = Vec::new();
    let lk_err = |frame: usize| move |e: PyrLKError| MatchError::Matcher { frame, reason: e.to_string() };
    for t in 0..frames.len().saturating_sub(1) {
        let seeds = corners(&frames[t], &image(&frames[t])?, config)?;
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
        // All live tracks advance together: one forward and one backward LK solve per step.
        let points: Vec<[f32; 2]> =
            active.iter().flat_map(|s| s.current.iter().zip(&s.alive).filter(|(_, a)| **a).map(|(p, _)| *p)).collect();
        let Some(crop) = Crop::around(&boxes[t..=t + 1], &frames[t], config.upsample) else { continue };
        if points.is_empty() {
            continue;
        }
        let (img, next_img) = (crop.image(&frames[t])?, crop.image(&frames[t + 1])?);
        let forward = build_lk_precomputed(&img, &next_img, params.max_level).map_err(lk_err(t))?;
        let ahead =
            calc_optical_flow_pyr_lk_with_precomputed(&forward, &crop.up(&points), None, &params).map_err(lk_err(t))?;
        drop(forward);
        let backward = build_lk_precomputed(&next_img, &img, params.max_level).map_err(lk_err(t + 1))?;
        let back = calc_optical_flow_pyr_lk_with_precomputed(&backward, &ahead.next_pts, None, &params)
            .map_err(lk_err(t + 1))?;
        drop(backward);
        let (ahead_pts, back_pts) = (crop.down(&ahead.next_pts), crop.down(&back.next_pts));
        let mut k = 0;
        let next = &frames[t + 1];
        for s in active.iter_mut() {
            for i in 0..s.current.len() {
                if !s.alive[i] {
                    continue;
                }
                let (p, q, r) = (points[k], ahead_pts[k], back_pts[k]);
                let fb = ((r[0] - p[0]).powi(2) + (r[1] - p[1]).powi(2)).sqrt();
                s.alive[i] = ahead.status[k] == 1 && back.status[k] == 1 && fb <= config.max_forward_backward_px;
                s.current[i] = q;
                s.error[i] += fb;
                k += 1;
            }
            if t > s.start {
                refine_direct(s, &frames[s.start], next, [boxes[s.start], boxes[t + 1]], config)?;
            }
            for i in 0..s.current.len() {
                let q = s.current[i];
                s.alive[i] = s.alive[i] && next.well_inside(q[0], q[1]);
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
    origin: &MatchFrame,
    next: &MatchFrame,
    boxes: [Option<(usize, usize, usize, usize)>; 2],
    config: &TrackConfig,
) -> Result<(), MatchError> {
    let live: Vec<usize> = (0..s.current.len()).filter(|&i| s.alive[i]).collect();
    let Some(crop) = Crop::around(&boxes, origin, config.upsample).filter(|_| !live.is_empty()) else {
        return Ok(());
    };
    let lk_err = |e: PyrLKError| MatchError::Matcher { frame: next.index, reason: e.to_string() };
    let params = PyrLKParams { max_level: 1, use_initial_flow: true, ..PyrLKParams::default() };
    let from: Vec<[f32; 2]> = live.iter().map(|&i| s.origin[i]).collect();
    let guess: Vec<[f32; 2]> = live.iter().map(|&i| s.current[i]).collect();
    let direct = build_lk_precomputed(&crop.image(origin)?, &crop.image(next)?, params.max_level).map_err(lk_err)?;
    let solved = calc_optical_flow_pyr_lk_with_precomputed(&direct, &crop.up(&from), Some(&crop.up(&guess)), &params)
        .map_err(lk_err)?;
    let solved_pts = crop.down(&solved.next_pts);
    for (j, &i) in live.iter().enumerate() {
        let (q, g) = (solved_pts[j], guess[j]);
        let shift = ((q[0] - g[0]).powi(2) + (q[1] - g[1]).powi(2)).sqrt();
        s.alive[i] = solved.status[j] == 1 && shift <= config.max_direct_shift_px;
        s.current[i] = q;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth texture (a sum of plane waves) seen shifted by `shift` pixels; the mask is a box away
    /// from the frame's borders, so that LK sees a crop that does not start at the frame's corner.
    fn frame(index: usize, shift: [f32; 2]) -> MatchFrame {
        let (width, height) = (320, 240);
        let waves = [(0.31, 0.17, 0.0), (-0.13, 0.41, 1.0), (0.23, -0.29, 2.0), (0.07, 0.11, 0.5)];
        let grey = (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f32 - shift[0], (i / width) as f32 - shift[1]);
                let v: f32 = waves.iter().map(|(a, b, c)| (a * x + b * y + c).sin()).sum();
                128.0 + 28.0 * v
            })
            .collect();
        let mask = (0..width * height).map(|i| (150..260).contains(&(i % width)) && (100..190).contains(&(i / width)));
        MatchFrame { index, width, height, grey, mask: mask.collect() }
    }

    #[test]
    fn tracks_on_the_upsampled_crop_report_positions_in_the_frame_pixels() {
        let shift = [2.3, -1.6];
        for upsample in [1, 2] {
            let config = TrackConfig { upsample, ..TrackConfig::default() };
            let frames: Vec<MatchFrame> = (0..3).map(|i| frame(i, shift.map(|s| s * i as f32))).collect();
            // Gap 2 goes through the direct re-solve from the first frame.
            let tracked = track_matches(&frames, 2, &config).expect("tracks");
            for (a, b) in [(0, 1), (1, 2), (0, 2)] {
                let matches = tracked.get(&(a, b)).expect("matches of the pair");
                assert!(matches.len() > 50, "{upsample}x, ({a}, {b}): only {} tracks", matches.len());
                let moved = shift.map(|s| s * (b - a) as f32);
                for m in matches {
                    let error = ((m.b[0] - m.a[0] - moved[0]).powi(2) + (m.b[1] - m.a[1] - moved[1]).powi(2)).sqrt();
                    assert!(error < 0.05, "{upsample}x, ({a}, {b}): a track from {:?} is {error} px off", m.a);
                }
            }
        }
    }
}
