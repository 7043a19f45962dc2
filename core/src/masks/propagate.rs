//! Masks for a whole scan from clicks: the clicked frame becomes a keyframe (its clicks are kept in
//! `SCAN/keyframes.json`), is segmented, and its mask is propagated forwards and backwards towards the
//! neighbouring keyframes, whose masks (the user's corrections) are never overwritten: over the
//! frames nearer to it than to them, and in a correction only until its masks agree with those
//! already there ([`propagation_ranges`]). Earlier masks and keyframes are copied to
//! `SCAN/masks.backup-<unix time>/` first (which [`super::history::undo_last_run`] puts back); each
//! mask is written as soon as it is made, so a killed run keeps what it did.

use super::segment::Segmenter;
use super::track::{MaskTracker, Reference};
use super::{Click, Mask, MaskError};
use crate::scan::Scan;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use thiserror::Error;

pub const KEYFRAMES_FILE: &str = "keyframes.json";

/// A correction's propagation stops once its masks agree (IoU) with those already there on this
/// many frames running. 0.8 rather than 0.95: a corrected keyframe is rarely exact, and tracking on
/// from it until the masks agreed closely re-made frames that were right (one-click corrections on
/// 24 scans made 255 frames worse by more than 0.05 at 0.8, 377 at 0.95; README, "Masks").
const AGREE_IOU: f64 = 0.8;
const AGREE_FRAMES: usize = 3;

#[derive(Debug, Error)]
pub enum PropagateError {
    #[error("frame {frame} does not exist: the scan has {frames} frames (0 .. {})", frames.saturating_sub(1))]
    NoSuchFrame { frame: usize, frames: usize },
    #[error("frame {frame} ({stem}): {source}")]
    Mask { frame: usize, stem: String, source: MaskError },
    #[error("{}: {reason}", path.display())]
    Keyframes { path: PathBuf, reason: String },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("cancelled; the masks already written are kept (the earlier ones are in {}; `fmov masks SCAN --undo` puts them back)", backup.display())]
    Cancelled { backup: PathBuf },
    #[error("{}: nothing to undo (no masks.backup-* folder and no keyframes.json: no clicks made these masks)", root.display())]
    NothingToUndo { root: PathBuf },
    #[error("{}: nothing to redo (no masks.undone-* folder: nothing was undone since the last run)", root.display())]
    NothingToRedo { root: PathBuf },
    #[error(transparent)]
    Scan(#[from] crate::scan::ScanError),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Keyframe {
    pub frame: usize,
    pub clicks: Vec<Click>,
    /// The segmenter that cut the frame from the clicks ([`Segmenter::name`]); absent in files
    /// written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmenter: Option<String>,
}

/// The user's corrections: frames whose masks came from clicks.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Keyframes {
    pub keyframes: Vec<Keyframe>,
}

impl Keyframes {
    pub fn read(scan: &Scan) -> Result<Self, PropagateError> {
        let path = scan.root.join(KEYFRAMES_FILE);
        if !path.exists() {
            return Ok(Self::default());
        }
        let text =
            std::fs::read_to_string(&path).map_err(|source| PropagateError::Io { path: path.clone(), source })?;
        let k: Keyframes = serde_json::from_str(&text).map_err(|e| PropagateError::Keyframes {
            path: path.clone(),
            reason: format!("{e}; delete it to start over"),
        })?;
        if let Some(bad) = k.keyframes.iter().find(|k| k.frame >= scan.len()) {
            return Err(PropagateError::Keyframes {
                path,
                reason: format!(
                    "keyframe {} is beyond the scan's {} frames; delete it to start over",
                    bad.frame,
                    scan.len()
                ),
            });
        }
        Ok(k)
    }

    pub fn write(&self, root: &Path) -> Result<(), PropagateError> {
        let path = root.join(KEYFRAMES_FILE);
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| PropagateError::Keyframes { path: path.clone(), reason: e.to_string() })?;
        std::fs::write(&path, text).map_err(|source| PropagateError::Io { path, source })
    }

    pub fn contains(&self, frame: usize) -> bool {
        self.keyframes.iter().any(|k| k.frame == frame)
    }
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct MasksSummary {
    /// Frames whose masks were written, in the order they were made.
    pub written: Vec<usize>,
    pub backup: Option<PathBuf>,
    pub seconds_per_frame: f64,
    /// The clicks were the keyframe's already (a run started again): its mask was kept, not cut again.
    pub kept_keyframe: bool,
}

fn write_mask(scan: &Scan, i: usize, mask: &Mask) -> Result<(), PropagateError> {
    let dir = scan.root.join("masks");
    std::fs::create_dir_all(&dir).map_err(|source| PropagateError::Io { path: dir.clone(), source })?;
    let path = dir.join(format!("{}.png", scan.frames[i].stem));
    let mut png = std::io::Cursor::new(Vec::new());
    mask.to_grey()
        .write_to(&mut png, image::ImageFormat::Png)
        .map_err(|e| PropagateError::Io { path: path.clone(), source: std::io::Error::other(e) })?;
    crate::atomic_file::write(&path, png.get_ref())
        .map_err(|source| PropagateError::Io { path: path.clone(), source })?;
    // A mask written as .jpg earlier would shadow the new one: remove it.
    if let Some(old) = &scan.frames[i].mask
        && old != &path
    {
        let _ = std::fs::remove_file(old);
    }
    Ok(())
}

/// The frames a keyframe's mask is propagated to, ahead of it and behind it (in the order they are
/// made): up to the neighbouring keyframes, or the scan's ends where there is none, but only the
/// frames nearer to it than to the other keyframe (or as near). A frame nearer to the other keyframe
/// keeps the mask tracked from there, over fewer steps: a correction of the last frame used to make
/// every mask again back to the first keyframe, and when the click had not repaired its own frame,
/// that spoilt the frames that were right.
pub fn propagation_ranges(
    frame: usize,
    frames: usize,
    prev_key: Option<usize>,
    next_key: Option<usize>,
) -> (Vec<usize>, Vec<usize>) {
    let ahead = match next_key {
        Some(k) => (frame + 1..k).filter(|&i| i - frame <= k - i).collect(),
        None => (frame + 1..frames).collect(),
    };
    let behind = match prev_key {
        Some(k) => (k + 1..frame).rev().filter(|&i| frame - i <= i - k).collect(),
        None => (0..frame).rev().collect(),
    };
    (ahead, behind)
}

/// Makes `frame` a keyframe with `clicks`, segments it (a correction of its mask when it has one) and
/// propagates its mask both ways towards the neighbouring keyframes ([`propagation_ranges`]).
/// `progress(done, total)` after each mask; `cancel` checked between frames.
pub fn masks_from_clicks(
    scan: &Scan,
    frame: usize,
    clicks: &[Click],
    segmenter: &dyn Segmenter,
    tracker: &dyn MaskTracker,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<MasksSummary, PropagateError> {
    let n = scan.len();
    if frame >= n {
        return Err(PropagateError::NoSuchFrame { frame, frames: n });
    }
    let mut keyframes = Keyframes::read(scan)?;
    let err = |i: usize| {
        let stem = scan.frames[i].stem.clone();
        move |source: MaskError| PropagateError::Mask { frame: i, stem, source }
    };
    let backup = super::history::back_up(scan, &keyframes)?;
    let t0 = std::time::Instant::now();
    // A correction starts from the frame's current mask; the first click from nothing.
    let image = scan.load_frame(frame)?;
    let previous = scan.load_mask(frame)?.map(|m| Mask::from_grey(&m)).filter(|m| m.area() > 0);
    // A fresh frame's cut may also weigh the motion to the next frame (on the last, the one before).
    let neighbour = match super::keyframe::neighbour_of(frame, n) {
        Some(k) if previous.is_none() && segmenter.weighs_evidence() => Some(scan.load_frame(k)?),
        _ => None,
    };
    // The same clicks again, with the same segmenter, on the mask they made: a run started again
    // (after a Ctrl-C or a corrupt frame). The keyframe keeps its mask; cut again as a correction
    // of itself it could only come out different (the seed-5 can's first frame: 0.805 -> 0.487).
    let segmenter_name = segmenter.name();
    let repeated = keyframes
        .keyframes
        .iter()
        .any(|k| k.frame == frame && k.clicks == clicks && k.segmenter.as_deref() == Some(segmenter_name.as_str()));
    let kept_keyframe = repeated && previous.is_some();
    let mask = match previous {
        Some(mask) if repeated => mask,
        previous => {
            let mask =
                super::keyframe::segment_keyframe(segmenter, &image, clicks, previous.as_ref(), neighbour.as_ref())
                    .map_err(err(frame))?;
            write_mask(scan, frame, &mask)?;
            mask
        }
    };
    keyframes.keyframes.retain(|k| k.frame != frame);
    keyframes.keyframes.push(Keyframe { frame, clicks: clicks.to_vec(), segmenter: Some(segmenter_name) });
    keyframes.keyframes.sort_by_key(|k| k.frame);
    keyframes.write(&scan.root)?;
    let next_key = keyframes.keyframes.iter().map(|k| k.frame).find(|&k| k > frame);
    let prev_key = keyframes.keyframes.iter().map(|k| k.frame).filter(|&k| k < frame).max();
    let (ahead, behind) = propagation_ranges(frame, n, prev_key, next_key);
    let total = 1 + ahead.len() + behind.len();
    let mut written = vec![frame];
    progress(written.len(), total);
    for range in [ahead, behind] {
        let (mut from_img, mut from_mask) = (image.clone(), mask.clone());
        let mut agreeing = 0;
        // Agreement stops the propagation only once no frame beyond lacks a mask: a run cut short (a
        // corrupt frame, a Ctrl-C) and started again goes on to the frames it did not reach.
        let last_missing = range.iter().rposition(|&i| scan.frames[i].mask.is_none());
        // The next frame is read on the other thread while this one is tracked.
        let mut next = range.first().map(|&i| scan.load_frame(i));
        for (k, &i) in range.iter().enumerate() {
            if cancel.load(Ordering::Relaxed) {
                return Err(PropagateError::Cancelled {
                    backup: backup.clone().unwrap_or_else(|| scan.root.join("masks")),
                });
            }
            let Some(to) = next.take() else { break };
            let to = to?;
            let reference = Reference { image: &image, mask: &mask, clicks };
            // The mask already there (read beside the next frame) is compared below.
            let (m, (read, before)) = rayon::join(
                || tracker.propagate(&from_img, &from_mask, &to, reference),
                || (range.get(k + 1).map(|&j| scan.load_frame(j)), scan.load_mask(i)),
            );
            next = read;
            let m = m.map_err(err(i))?;
            // Where the masks already there agree with the correction's for a few frames running,
            // the frames beyond keep theirs: the correction has nothing to change there, and
            // re-tracking them would only add steps of drift.
            let before = before?.map(|old| Mask::from_grey(&old));
            // An empty mask agrees with an empty one, but the tracker may find the object again.
            let agrees = m.area() > 0 && before.is_some_and(|old| old.iou(&m) >= AGREE_IOU);
            agreeing = if agrees { agreeing + 1 } else { 0 };
            write_mask(scan, i, &m)?;
            written.push(i);
            progress(written.len(), total);
            if agreeing >= AGREE_FRAMES && last_missing.is_none_or(|last| last < k) {
                break;
            }
            (from_img, from_mask) = (to, m);
        }
    }
    progress(total, total);
    let seconds_per_frame = t0.elapsed().as_secs_f64() / written.len() as f64;
    Ok(MasksSummary { written, backup, seconds_per_frame, kept_keyframe })
}

#[cfg(test)]
mod tests {
    use super::propagation_ranges;

    #[test]
    fn a_keyframe_takes_the_frames_nearer_to_it_than_to_its_neighbours() {
        // The first click: the whole scan, both ways.
        assert_eq!(propagation_ranges(2, 5, None, None), (vec![3, 4], vec![1, 0]));
        // A correction of the last frame, keyframe 0 before it: frames 5-9 of 0..10 (5 is as near).
        assert_eq!(propagation_ranges(10, 11, Some(0), None), (vec![], vec![9, 8, 7, 6, 5]));
        // Between keyframes 2 and 9: 6 and 7 ahead of 5 (8 is nearer to 9), 4 behind it (3 to 2).
        assert_eq!(propagation_ranges(5, 20, Some(2), Some(9)), (vec![6, 7], vec![4]));
        // Next to a keyframe: nothing that way.
        assert_eq!(propagation_ranges(5, 20, Some(4), Some(6)), (vec![], vec![]));
    }
}
