//! Mask propagation from one frame to the next: the object's 2D motion from Lucas-Kanade tracks of
//! points inside the mask (a robust similarity fit), the mask warped by it, then re-segmented by the
//! graph cut around the warped boundary, which follows the object as it turns and lets the
//! background model claim fingers that now cover it.

use super::gmm::Gmm;
use super::motion::{motions, warp};
use super::segment::{Evidence, GraphCutConfig, GraphCutSegmenter, Segmenter};
use super::{Click, Mask, MaskError};
use image::RgbImage;
use std::sync::{Arc, Mutex};

/// A frame whose mask the user made or checked (the keyframe propagation starts from): the
/// appearance memory that keeps a tracker from drifting.
#[derive(Debug, Clone, Copy)]
pub struct Reference<'a> {
    pub image: &'a RgbImage,
    pub mask: &'a Mask,
    /// The clicks the user gave on it (none for a frame the tracker made).
    pub clicks: &'a [Click],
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
    /// The last keyframe's colours (a run propagates from one keyframe through many frames).
    memory: Mutex<Option<Remembered>>,
}

/// What the tracker takes from a keyframe, once per keyframe: the object's colours (its mask), the
/// colours around it, and those of the patches its negative clicks marked (a finger, say).
#[derive(Debug, Clone, PartialEq)]
struct KeyframeColours {
    object: Vec<[u8; 3]>,
    around: Vec<[u8; 3]>,
    marked: Vec<[u8; 3]>,
}

impl KeyframeColours {
    fn of(reference: Reference, config: &GraphCutConfig) -> Self {
        Self {
            object: interior(reference.image, reference.mask, 1.5),
            around: surroundings(reference.image, reference.mask).unwrap_or_default(),
            marked: super::segment::negative_patches(reference.image, reference.clicks, config),
        }
    }
}

/// A keyframe the tracker has seen, and its colours.
#[derive(Debug)]
struct Remembered {
    image: RgbImage,
    mask: Mask,
    clicks: Vec<Click>,
    colours: Arc<KeyframeColours>,
}

/// The colours of a mask's pixels more than `depth` inside it.
fn interior(image: &RgbImage, mask: &Mask, depth: f32) -> Vec<[u8; 3]> {
    deeper_than(image, &super::distance::distance_to(&mask.data, mask.width, mask.height, true), depth)
}

/// The colours of the pixels more than `depth` inside a mask, given each pixel's distance to its outside.
fn deeper_than(image: &RgbImage, inside: &[f32], depth: f32) -> Vec<[u8; 3]> {
    image.pixels().zip(inside).filter(|(_, d)| **d > depth).map(|(p, _)| p.0).collect()
}

/// Colour models for the cut in `to`: the object's mostly from the reference keyframe (the user's
/// mask, so errors made along the way feed back only weakly), the background's from `to` itself,
/// around and away from the predicted mask (the background changes as the object and camera move),
/// and from the keyframe's surroundings and negative clicks.
fn appearance(
    keyframe: &KeyframeColours,
    previous: (&RgbImage, &[f32]),
    to: &RgbImage,
    predicted: &Mask,
    components: usize,
) -> Option<(Gmm, Gmm)> {
    // The background: around the predicted mask in `to`, plus around the keyframe's mask, where the
    // user's negative clicks put what is not the object (fingers that later move over it and that
    // `to`'s own surroundings may not show).
    let (bg, recent) = rayon::join(|| surroundings(to, predicted), || deeper_than(previous.0, previous.1, 3.0));
    let mut bg = bg?;
    let n = bg.len().max(1);
    bg.extend(keyframe.around.iter().step_by((keyframe.around.len() / n).max(1)));
    // What the negative clicks marked makes a fifth of the background model, however little of it
    // `to` shows beside the object.
    if !keyframe.marked.is_empty() {
        let copies = (bg.len() / 4 / keyframe.marked.len()).max(1);
        for _ in 0..copies {
            bg.extend_from_slice(&keyframe.marked);
        }
    }
    // The object: the keyframe's mask, plus the previous frame's well inside its mask (sides of the
    // object the keyframe did not see), the two in equal measure.
    let mut fg = keyframe.object.clone();
    let n = fg.len().max(1);
    fg.extend(recent.iter().step_by((recent.len() / n).max(1)));
    let (fg, bg) = rayon::join(|| Gmm::fit(&fg, components, 0), || Gmm::fit(&bg, components, 7));
    Some((fg?, bg?))
}

/// The colours around a mask: its bounding box grown by half its size and 8 px, less the mask and a
/// 4 px margin. None for an empty mask.
fn surroundings(image: &RgbImage, mask: &Mask) -> Option<Vec<[u8; 3]>> {
    let (w, h) = (mask.width, mask.height);
    let (x0, y0, x1, y1) = mask.bounding_box()?;
    let (mx, my) = ((x1 - x0) / 2 + 8, (y1 - y0) / 2 + 8);
    let (bx0, by0, bx1, by1) =
        (x0.saturating_sub(mx), y0.saturating_sub(my), (x1 + mx).min(w - 1), (y1 + my).min(h - 1));
    let outside = super::distance::distance_to(&mask.data, w, h, false);
    let margin = 4.0;
    let mut bg = Vec::new();
    for y in by0..=by1 {
        for x in bx0..=bx1 {
            if outside[y * w + x] > margin {
                bg.push(image.get_pixel(x as u32, y as u32).0);
            }
        }
    }
    Some(bg)
}

/// The part of the frame the tracker works in: the previous mask's bounding box grown by half its
/// size and 40 px, which holds the object's motion between two frames, the band the cut decides and
/// the surroundings the background model is learned from. The object is a fraction of the frame,
/// and every step (pyramids, distance transforms, the cut) costs per pixel. A mask that reaches the
/// window's edge inside the frame (a fast motion) is made again on the whole frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Window {
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
}

impl Window {
    fn around(mask: &Mask) -> Option<Self> {
        let (x0, y0, x1, y1) = mask.bounding_box()?;
        let (mx, my) = ((x1 - x0) / 2 + 40, (y1 - y0) / 2 + 40);
        let (bx0, by0) = (x0.saturating_sub(mx), y0.saturating_sub(my));
        let (bx1, by1) = ((x1 + mx).min(mask.width - 1), (y1 + my).min(mask.height - 1));
        Some(Self { x0: bx0 as u32, y0: by0 as u32, w: (bx1 - bx0 + 1) as u32, h: (by1 - by0 + 1) as u32 })
    }

    fn image(&self, image: &RgbImage) -> RgbImage {
        image::imageops::crop_imm(image, self.x0, self.y0, self.w, self.h).to_image()
    }

    fn mask(&self, mask: &Mask) -> Mask {
        let (w, h) = (self.w as usize, self.h as usize);
        let mut out = Mask::empty(w, h);
        for y in 0..h {
            let row = (y + self.y0 as usize) * mask.width + self.x0 as usize;
            out.data[y * w..(y + 1) * w].copy_from_slice(&mask.data[row..row + w]);
        }
        out
    }

    /// Whether a window-sized mask touches an edge of the window that is not the frame's.
    fn cut_off(&self, part: &Mask, width: usize, height: usize) -> bool {
        let (w, h) = (self.w as usize, self.h as usize);
        let row = |y: usize| part.data[y * w..(y + 1) * w].iter().any(|m| *m);
        let col = |x: usize| (0..h).any(|y| part.data[y * w + x]);
        (self.x0 > 0 && col(0))
            || (self.y0 > 0 && row(0))
            || (self.x0 as usize + w < width && col(w - 1))
            || (self.y0 as usize + h < height && row(h - 1))
    }

    /// A window-sized mask back in a frame of `width` x `height`.
    fn paste(&self, part: &Mask, width: usize, height: usize) -> Mask {
        let mut out = Mask::empty(width, height);
        let w = self.w as usize;
        for y in 0..self.h as usize {
            let row = (y + self.y0 as usize) * width + self.x0 as usize;
            out.data[row..row + w].copy_from_slice(&part.data[y * w..(y + 1) * w]);
        }
        out
    }
}

/// Below this IoU between the cut and the predicted mask, the cut is redone over a wider band.
const WIDEN_BELOW_IOU: f64 = 0.8;

impl BuiltinTracker {
    /// The keyframe's colours, from memory when it is the keyframe of the last call.
    fn keyframe_colours(&self, reference: Reference) -> Arc<KeyframeColours> {
        let mut memory = self.memory.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(m) = memory.as_ref()
            && m.image == *reference.image
            && m.mask == *reference.mask
            && m.clicks == reference.clicks
        {
            return m.colours.clone();
        }
        let colours = Arc::new(KeyframeColours::of(reference, &self.segmenter.config));
        *memory = Some(Remembered {
            image: reference.image.clone(),
            mask: reference.mask.clone(),
            clicks: reference.clicks.to_vec(),
            colours: colours.clone(),
        });
        colours
    }

    /// One step inside the window: the motion, the warped mask, the cut around it (and a wider one
    /// when the first disagrees with the prediction).
    fn propagate_in(
        &self,
        from: &RgbImage,
        from_mask: &Mask,
        to: &RgbImage,
        keyframe: &KeyframeColours,
    ) -> Result<Mask, MaskError> {
        let moved = motions(from, from_mask, to)?;
        let predicted = warp(from_mask, &moved.object);
        if predicted.area() == 0 {
            // The object left the view.
            return Ok(predicted);
        }
        // The previous mask's depth map is the one the motions were tracked with.
        let previous = (from, moved.depth_inside());
        let Some((fg, bg)) = appearance(keyframe, previous, to, &predicted, self.segmenter.config.components) else {
            return self.segmenter.segment(to, &[], Some(&predicted));
        };
        let evidence = moved.evidence(from, to);
        let evidence = evidence.as_ref().map(|e| e as &dyn Evidence);
        let first = self.segmenter.refine_with_models(to, &predicted, (&fg, &bg), evidence)?;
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
        wide.refine_with_models(to, around, (&fg, &bg), evidence)
    }
}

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
        let Some(window) = Window::around(from_mask) else {
            return Ok(Mask::empty(from_mask.width, from_mask.height));
        };
        let keyframe = self.keyframe_colours(reference);
        let (w, h) = (from_mask.width, from_mask.height);
        let part = self.propagate_in(&window.image(from), &window.mask(from_mask), &window.image(to), &keyframe)?;
        if window.cut_off(&part, w, h) {
            return self.propagate_in(from, from_mask, to, &keyframe);
        }
        Ok(window.paste(&part, w, h))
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
        let reference = Reference { image: &from, mask: &mask, clicks: &[] };
        let out = BuiltinTracker::default().propagate(&from, &mask, &to, reference).expect("tracked");
        assert!(out.iou(&truth) > 0.9, "IoU {}", out.iou(&truth));
    }

    #[test]
    fn an_object_that_vanishes_gives_an_empty_mask_not_an_error() {
        // Small enough that the whole mask lies in the band the cut decides again.
        let from = square_scene(120, 90, Some((30, 20)), 10);
        let to = square_scene(120, 90, None, 10);
        let mask = square_mask(120, 90, (30, 20), 10);
        let reference = Reference { image: &from, mask: &mask, clicks: &[] };
        let out = BuiltinTracker::default().propagate(&from, &mask, &to, reference).expect("no error");
        assert!(out.area() < 50, "area {}", out.area());
    }

    #[test]
    fn tracking_in_the_window_gives_the_whole_frame_answer() {
        let from = square_scene(320, 200, Some((60, 50)), 30);
        let to = square_scene(320, 200, Some((66, 54)), 30);
        let mask = square_mask(320, 200, (60, 50), 30);
        let window = Window::around(&mask).expect("window");
        assert!(window.w < 320 && window.h < 200, "{window:?}");
        let tracker = BuiltinTracker::default();
        let reference = Reference { image: &from, mask: &mask, clicks: &[] };
        let windowed = tracker.propagate(&from, &mask, &to, reference).expect("tracked");
        let keyframe = tracker.keyframe_colours(reference);
        let whole = tracker.propagate_in(&from, &mask, &to, &keyframe).expect("tracked");
        assert!(windowed.iou(&whole) > 0.99, "IoU {}", windowed.iou(&whole));
        assert!(windowed.iou(&square_mask(320, 200, (66, 54), 30)) > 0.9);
    }

    #[test]
    fn window_crop_and_paste_round_trip() {
        let mask = square_mask(100, 80, (30, 20), 10);
        let window = Window::around(&mask).expect("window");
        assert_eq!((window.x0, window.y0, window.w, window.h), (0, 0, 84, 74));
        let part = window.mask(&mask);
        assert_eq!(part.area(), 100);
        assert!(!window.cut_off(&part, 100, 80));
        assert_eq!(window.paste(&part, 100, 80), mask);
        // A mask at the window's right edge, which is not the frame's, is cut off.
        let edge = square_mask(84, 74, (79, 30), 5);
        assert!(window.cut_off(&edge, 100, 80));
        // At its left edge, which is the frame's, it is not.
        let left = square_mask(84, 74, (0, 30), 5);
        assert!(!window.cut_off(&left, 100, 80));
    }

    #[test]
    fn a_finger_marked_on_the_keyframe_stays_out_when_it_moves_over_the_object() {
        // A yellow object and a cream finger beside it on the keyframe; in the next frame the finger
        // covers the object's right quarter.
        let scene = |finger_x: u32| {
            RgbImage::from_fn(160, 120, |x, y| {
                if (finger_x..finger_x + 12).contains(&x) && (30..90).contains(&y) {
                    return image::Rgb([236, 226, 214 - ((x + y) % 9) as u8]);
                }
                if (50..100).contains(&x) && (35..85).contains(&y) {
                    return image::Rgb([225, 195, 40 + ((x * 7 + y * 3) % 20) as u8]);
                }
                image::Rgb([110 + ((x * 5 + y * 11) % 16) as u8, 128, 118])
            })
        };
        let (keyframe, next) = (scene(140), scene(88));
        let object = |x: usize, y: usize| (50..100).contains(&x) && (35..85).contains(&y);
        let mask = Mask { width: 160, height: 120, data: (0..160 * 120).map(|i| object(i % 160, i / 160)).collect() };
        let truth = Mask {
            width: 160,
            height: 120,
            data: (0..160 * 120).map(|i| object(i % 160, i / 160) && !(88..100).contains(&(i % 160))).collect(),
        };
        let clicks = [Click { x: 146.0, y: 60.0, positive: false }];
        let reference = Reference { image: &keyframe, mask: &mask, clicks: &clicks };
        let out = BuiltinTracker::default().propagate(&keyframe, &mask, &next, reference).expect("tracked");
        assert!(out.iou(&truth) > 0.9, "IoU {} (the finger covers {} px)", out.iou(&truth), 12 * 50);
    }
}
