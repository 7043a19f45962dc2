//! 2D matches between frames up to `interval` apart, inside the object's masks (METHOD.md, step 2),
//! and loop closures between frames farther apart that see the same side again ([`loops`]).
//!
//! A [`Matcher`] proposes matches for a frame pair (the built-in [`sift::SiftMatcher`], or an ONNX
//! plugin); [`match_scan`] runs it over every pair, keeps the matches inside both masks and rejects
//! outliers on the pair's epipolar geometry. The result is stored as `matches.json` in the scan folder
//! (format in the README), where training reads it.

pub mod builtin;
pub mod epipolar;
pub mod guided;
pub mod local;
pub mod loops;
pub mod sift;
pub mod tracks;

use crate::scan::{Scan, ScanError};
use epipolar::{RansacConfig, fundamental_8point, ransac_fundamental};
use guided::GuidedConfig;
use local::LocalConfig;
use nalgebra::Point2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use thiserror::Error;

/// File name of the matches inside a scan folder.
pub const MATCHES_FILE: &str = "matches.json";

#[derive(Debug, Error)]
pub enum MatchError {
    #[error("{}: the scan has no masks; make them with `fmov masks` first (matches are kept inside the masks)", path.display())]
    NoMasks { path: PathBuf },
    #[error("frame {frame}: the matcher failed: {reason}")]
    Matcher { frame: usize, reason: String },
    #[error("cancelled; nothing was written")]
    Cancelled,
    #[error("{}: {reason}", path.display())]
    Invalid { path: PathBuf, reason: String },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    Scan(#[from] ScanError),
}

/// Grey level (Rec. 601 luma, 0..255) of an RGB pixel.
pub fn luma(c: [u8; 3]) -> f32 {
    0.299 * f32::from(c[0]) + 0.587 * f32::from(c[1]) + 0.114 * f32::from(c[2])
}

/// One frame as a matcher sees it: grey levels in 0..255 (row-major) and the object mask.
#[derive(Debug, Clone)]
pub struct MatchFrame {
    pub index: usize,
    pub width: usize,
    pub height: usize,
    pub grey: Vec<f32>,
    pub mask: Vec<bool>,
}

impl MatchFrame {
    pub fn from_rgb(index: usize, rgb: &image::RgbImage, mask: &image::GrayImage) -> Self {
        let grey = rgb.pixels().map(|p| luma(p.0)).collect();
        let mask = mask.pixels().map(|p| p.0[0] > 127).collect();
        Self { index, width: rgb.width() as usize, height: rgb.height() as usize, grey, mask }
    }

    /// Whether the pixel nearest to (x, y) is in the mask.
    pub fn in_mask(&self, x: f32, y: f32) -> bool {
        let (xi, yi) = (x.round(), y.round());
        xi >= 0.0
            && yi >= 0.0
            && (xi as usize) < self.width
            && (yi as usize) < self.height
            && self.mask[yi as usize * self.width + xi as usize]
    }

    /// Whether (x, y) and the points 2 px to each side of it are all in the mask: a match that close to
    /// the silhouette or to a finger is likely to be on the wrong side of it.
    pub fn well_inside(&self, x: f32, y: f32) -> bool {
        [(0.0, 0.0), (2.0, 0.0), (-2.0, 0.0), (0.0, 2.0), (0.0, -2.0)]
            .iter()
            .all(|(dx, dy)| self.in_mask(x + dx, y + dy))
    }

    /// The mask's bounding box (x0, y0, x1, y1), inclusive; None for an empty mask.
    pub fn mask_box(&self) -> Option<(usize, usize, usize, usize)> {
        crate::masks::distance::bounding_box(&self.mask, self.width)
    }
}

/// A correspondence: pixel `a` in the first frame of the pair, `b` in the second (pixel centres at
/// integer coordinates, as in camera.json), with the matcher's confidence in 0..1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "[f32; 5]", into = "[f32; 5]")]
pub struct Match {
    pub a: [f32; 2],
    pub b: [f32; 2],
    pub confidence: f32,
}

impl From<[f32; 5]> for Match {
    fn from(v: [f32; 5]) -> Self {
        Self { a: [v[0], v[1]], b: [v[2], v[3]], confidence: v[4] }
    }
}

impl From<Match> for [f32; 5] {
    fn from(m: Match) -> Self {
        [m.a[0], m.a[1], m.b[0], m.b[1], m.confidence]
    }
}

/// Proposes matches for frame pairs. Implementations need not respect the masks or reject outliers:
/// [`match_scan`] does both for every matcher.
pub trait Matcher: Send + Sync {
    /// Recorded in matches.json.
    fn name(&self) -> String;
    /// Called once with every frame before any pair is matched (a detector computes features here).
    fn prepare(&mut self, _frames: &[MatchFrame]) -> Result<(), MatchError> {
        Ok(())
    }
    fn match_pair(&self, a: &MatchFrame, b: &MatchFrame) -> Result<Vec<Match>, MatchError>;
    /// A cheap guess at whether two distant frames show the same surface: matches found for a sample
    /// of `sample` of b's features (loop-closure candidates, [`loops`]). None: this matcher cannot
    /// tell cheaply, and no loop closures are searched.
    fn probe(&self, _a: &MatchFrame, _b: &MatchFrame, _sample: usize) -> Option<usize> {
        None
    }
}

/// The matches of one frame pair (a < b, frame indices in the scan's frame order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairMatches {
    pub a: usize,
    pub b: usize,
    pub matches: Vec<Match>,
    /// A loop closure: a pair more than twice the interval apart, found by [`loops`].
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub loop_closure: bool,
}

/// Everything `matches.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchSet {
    pub format: String,
    pub version: u32,
    pub matcher: String,
    /// Pairs up to this many frames apart were matched (loop closures, flagged, may be farther apart).
    pub interval: usize,
    /// Frame stems in order, so that a file made for another frame list is detected.
    pub frames: Vec<String>,
    pub pairs: Vec<PairMatches>,
}

impl MatchSet {
    pub fn pair(&self, a: usize, b: usize) -> Option<&PairMatches> {
        self.pairs.iter().find(|p| p.a == a && p.b == b)
    }

    pub fn write(&self, path: &Path) -> Result<(), MatchError> {
        let text = serde_json::to_string(self)
            .map_err(|e| MatchError::Invalid { path: path.to_path_buf(), reason: e.to_string() })?;
        crate::atomic_file::write(path, text.as_bytes())
            .map_err(|source| MatchError::Io { path: path.to_path_buf(), source })
    }

    /// Reads `matches.json` of `scan`; None when there is none. A file made for other frames is an error.
    pub fn read(scan: &Scan) -> Result<Option<Self>, MatchError> {
        let path = scan.root.join(MATCHES_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let invalid = |reason: String| MatchError::Invalid { path: path.clone(), reason };
        let text = std::fs::read_to_string(&path).map_err(|source| MatchError::Io { path: path.clone(), source })?;
        let set: MatchSet = serde_json::from_str(&text)
            .map_err(|e| invalid(format!("not a matches file ({e}); run `fmov matches` again")))?;
        let stems: Vec<String> = scan.frames.iter().map(|f| f.stem.clone()).collect();
        if set.frames != stems {
            return Err(invalid(format!(
                "made for {} other frames than the scan's {}; run `fmov matches` again",
                set.frames.len(),
                stems.len()
            )));
        }
        if let Some(p) = set.pairs.iter().find(|p| p.a >= p.b || p.b >= stems.len()) {
            return Err(invalid(format!("pair ({}, {}) is not two frames of the scan in order", p.a, p.b)));
        }
        Ok(Some(set))
    }
}

#[derive(Debug, Clone, Copy)]
pub struct MatchConfig {
    /// Match each frame with the next `interval` frames.
    pub interval: usize,
    pub ransac: RansacConfig,
    /// After the epipolar check, matches that disagree with their neighbours are dropped (None: kept).
    pub local: Option<LocalConfig>,
    /// A pair with fewer epipolar inliers is dropped: eight points always fit some fundamental
    /// matrix, so a handful of "inliers" proves nothing.
    pub min_inliers: usize,
    /// Loop closures between frames more than twice the interval apart (None: neighbouring pairs only).
    pub loops: Option<loops::LoopConfig>,
    /// A pair that passed is given more matches by [`guided`] matching from the corners of its first
    /// frame, and pairs more than a frame apart matches carried through the frames between (None: the
    /// matcher's alone). Off by default: pose-free training and the solve of the rotations were tuned
    /// on the sparser matches, and measured worse with these (README, "Matches").
    pub guided: Option<GuidedConfig>,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self {
            interval: 10,
            ransac: RansacConfig::default(),
            local: Some(LocalConfig::default()),
            min_inliers: 20,
            loops: Some(loops::LoopConfig::default()),
            guided: None,
        }
    }
}

/// Loads the scan's frames and masks as matchers see them.
pub fn load_match_frames(scan: &Scan) -> Result<Vec<MatchFrame>, MatchError> {
    if scan.mask_count() == 0 {
        return Err(MatchError::NoMasks { path: scan.root.join("masks") });
    }
    (0..scan.len())
        .into_par_iter()
        .map(|i| {
            let rgb = scan.load_frame(i)?;
            let mask = scan.load_mask(i)?.unwrap_or_else(|| image::GrayImage::new(rgb.width(), rgb.height()));
            Ok(MatchFrame::from_rgb(i, &rgb, &mask))
        })
        .collect()
}

/// The built-in matcher over pairs up to `interval` apart with the default checks: what `fmov matches`
/// does, and what pose-free runs fall back to when a scan has no matches.json.
pub fn match_scan_builtin(
    scan: &Scan,
    interval: usize,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<MatchSet, MatchError> {
    let mut matcher = builtin::BuiltinMatcher::new(interval);
    let config = MatchConfig { interval, ..MatchConfig::default() };
    match_scan(scan, &mut matcher, &config, progress, cancel)
}

/// Matches every pair of frames up to `config.interval` apart. `progress(done, total)` counts the pairs
/// matched, called once before the frames load and then every few pairs; `cancel` is checked as
/// often.
pub fn match_scan(
    scan: &Scan,
    matcher: &mut dyn Matcher,
    config: &MatchConfig,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<MatchSet, MatchError> {
    let n = scan.len();
    let total: usize = (1..=config.interval).map(|g| n.saturating_sub(g)).sum();
    // Said before the frames load and the matcher prepares, which may take a while (the built-in
    // one tracks features through the whole scan).
    progress(0, total);
    let frames = load_match_frames(scan)?;
    matcher.prepare(&frames)?;
    let corners: Vec<Vec<[f32; 2]>> = match config.guided {
        Some(_) => {
            let corner_config = tracks::TrackConfig::default();
            frames.par_iter().map(|f| tracks::frame_corners(f, &corner_config)).collect::<Result<_, _>>()?
        }
        None => Vec::new(),
    };
    let densify = |a: usize, b: usize, matches: Vec<Match>| match &config.guided {
        Some(guided) => densified(&frames[a], &frames[b], &corners[a], matches, guided, config),
        None => matches,
    };
    let matcher: &dyn Matcher = matcher;
    let mut pairs = Vec::new();
    let mut done = 0;
    let mut by_pair: HashMap<(usize, usize), Vec<Match>> = HashMap::new();
    // A few pairs per worker at a time, so that progress is reported often (and a cancel is seen
    // soon) without leaving a worker idle.
    let chunk = 4 * rayon::current_num_threads().max(1);
    let carried = config.guided.as_ref().is_some_and(|g| g.through);
    // Gap by gap, so that a pair can be reached through the pairs one frame shorter (guided matching).
    for gap in 1..=config.interval.min(n.saturating_sub(1)) {
        let starts: Vec<usize> = (0..n - gap).collect();
        let mut found: Vec<PairMatches> = Vec::with_capacity(starts.len());
        for part in starts.chunks(chunk) {
            if cancel.load(Ordering::Relaxed) {
                return Err(MatchError::Cancelled);
            }
            let matched: Result<Vec<PairMatches>, MatchError> = part
                .par_iter()
                .map(|&a| one_pair(&frames, matcher, (a, a + gap), &by_pair, config, &densify))
                .collect();
            found.extend(matched?);
            done += part.len();
            progress(done, total);
        }
        for p in found {
            if !p.matches.is_empty() {
                if carried {
                    by_pair.insert((p.a, p.b), p.matches.clone());
                }
                pairs.push(p);
            }
        }
    }
    pairs.sort_by_key(|p| (p.a, p.b));
    if let Some(loop_config) = &config.loops {
        let candidates = loops::candidates(&frames, matcher, config.interval, loop_config, cancel);
        if cancel.load(Ordering::Relaxed) {
            return Err(MatchError::Cancelled);
        }
        let found: Result<Vec<PairMatches>, MatchError> = candidates
            .into_par_iter()
            .map(|(a, b)| {
                let raw = matcher.match_pair(&frames[a], &frames[b])?;
                let matches = verify(&frames[a], &frames[b], raw, config);
                let matches = if matches.len() >= loop_config.min_matches { densify(a, b, matches) } else { matches };
                Ok(PairMatches { a, b, matches, loop_closure: true })
            })
            .collect();
        pairs.extend(found?.into_iter().filter(|p| p.matches.len() >= loop_config.min_matches));
    }
    Ok(MatchSet {
        format: "fmov-matches".into(),
        version: 1,
        matcher: matcher.name(),
        interval: config.interval,
        frames: scan.frames.iter().map(|f| f.stem.clone()).collect(),
        pairs,
    })
}

/// The checked matches of the pair (a, b): the matcher's, with guided matching those carried through
/// the frames between from `by_pair` (the pairs one frame shorter), verified, then densified (empty
/// when too few pass).
fn one_pair(
    frames: &[MatchFrame],
    matcher: &dyn Matcher,
    (a, b): (usize, usize),
    by_pair: &HashMap<(usize, usize), Vec<Match>>,
    config: &MatchConfig,
    densify: &(dyn Fn(usize, usize, Vec<Match>) -> Vec<Match> + Sync),
) -> Result<PairMatches, MatchError> {
    let gap = b - a;
    let mut raw = matcher.match_pair(&frames[a], &frames[b])?;
    if let Some(guided) = config.guided.as_ref().filter(|g| g.through && gap > 1) {
        // Through the frame before b, and through the one after a (either may be missing where a
        // stretch has too little texture).
        let mut through = vec![b - 1];
        through.extend((gap > 2).then_some(a + 1));
        for c in through {
            if let (Some(ac), Some(cb)) = (by_pair.get(&(a, c)), by_pair.get(&(c, b))) {
                raw.extend(guided::chain(&frames[a], &frames[b], ac, cb, guided));
            }
        }
    }
    // Carried matches may repeat the matcher's (one point reached by several routes).
    let raw = if config.guided.is_some() { distinct(raw) } else { raw };
    let mut matches = verify(&frames[a], &frames[b], raw, config);
    if matches.len() < config.min_inliers {
        matches.clear();
    } else {
        matches = densify(a, b, matches);
    }
    Ok(PairMatches { a, b, matches, loop_closure: false })
}

/// Keeps the matches inside both masks that agree with the pair's epipolar geometry (and with their
/// neighbours, where `config.local` says so).
fn verify(a: &MatchFrame, b: &MatchFrame, raw: Vec<Match>, config: &MatchConfig) -> Vec<Match> {
    let ransac = &config.ransac;
    let inside: Vec<Match> =
        raw.into_iter().filter(|m| a.in_mask(m.a[0], m.a[1]) && b.in_mask(m.b[0], m.b[1])).collect();
    let pa: Vec<Point2<f64>> = inside.iter().map(|m| Point2::new(f64::from(m.a[0]), f64::from(m.a[1]))).collect();
    let pb: Vec<Point2<f64>> = inside.iter().map(|m| Point2::new(f64::from(m.b[0]), f64::from(m.b[1]))).collect();
    let seed = ransac.seed ^ ((a.index as u64) << 32 | b.index as u64);
    let epipolar: Vec<Match> =
        ransac_fundamental(&pa, &pb, &RansacConfig { seed, ..*ransac }).into_iter().map(|i| inside[i]).collect();
    match &config.local {
        Some(local) => local::consistent(&epipolar, local).into_iter().map(|i| epipolar[i]).collect(),
        None => epipolar,
    }
}

/// `verified` and the matches [`guided`] matching adds to them that agree with their neighbours
/// (the verified ones are kept as they are).
fn densified(
    a: &MatchFrame,
    b: &MatchFrame,
    corners: &[[f32; 2]],
    verified: Vec<Match>,
    guided: &GuidedConfig,
    config: &MatchConfig,
) -> Vec<Match> {
    let pa: Vec<Point2<f64>> = verified.iter().map(|m| Point2::new(f64::from(m.a[0]), f64::from(m.a[1]))).collect();
    let pb: Vec<Point2<f64>> = verified.iter().map(|m| Point2::new(f64::from(m.b[0]), f64::from(m.b[1]))).collect();
    let Some(f) = fundamental_8point(&pa, &pb) else { return verified };
    let added = guided::densify(a, b, corners, &verified, &f, guided);
    if added.is_empty() {
        return verified;
    }
    let n = verified.len();
    let mut all = verified;
    all.extend(added);
    let keep: Vec<usize> = match &config.local {
        Some(local) => local::consistent(&all, local),
        None => (0..all.len()).collect(),
    };
    let extra: Vec<Match> = keep.into_iter().filter(|&i| i >= n).map(|i| all[i]).collect();
    all.truncate(n);
    all.extend(extra);
    all
}

/// The matches with no earlier one starting within a pixel of theirs: one point of the first frame
/// is one match, however many routes found it.
fn distinct(matches: Vec<Match>) -> Vec<Match> {
    let mut seen: HashMap<(i64, i64), Vec<[f32; 2]>> = HashMap::new();
    let cell = |p: [f32; 2]| (p[0].floor() as i64, p[1].floor() as i64);
    matches
        .into_iter()
        .filter(|m| {
            let (cx, cy) = cell(m.a);
            let near = (cx - 1..=cx + 1).any(|x| {
                (cy - 1..=cy + 1).any(|y| {
                    seen.get(&(x, y))
                        .is_some_and(|ps| ps.iter().any(|p| (p[0] - m.a[0]).abs() < 1.0 && (p[1] - m.a[1]).abs() < 1.0))
                })
            });
            if !near {
                seen.entry((cx, cy)).or_default().push(m.a);
            }
            !near
        })
        .collect()
}
