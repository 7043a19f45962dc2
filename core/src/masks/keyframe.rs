//! A fresh keyframe's cut, helped by the frame next to it. From one click the colours alone often
//! take only the face or label the click is on: the disk's colours become the object's model and
//! the object's other faces the background's. Those faces move with the clicked one and not with
//! the scene. So the first cut gives the object's 2D motion to the next frame and the scene's; a
//! grid of points around the object is tracked there, each says which of the two motions it
//! follows, and the frame is cut again with that evidence beside the colours.
//!
//! A hand holding the object moves with it as well, and may come in with the missed faces; negative
//! clicks take out only part of it. That, and tracked scans that came out no better (the tracker
//! takes its colours from the keyframe's mask), is why this is off by default (README, "Masks").

use super::motion::{Similarity, motions, track_points};
use super::segment::{Evidence, Segmenter};
use super::{Click, Mask, MaskError};
use image::RgbImage;

/// Grid step (pixels) of the tracked points.
const STEP: usize = 5;
/// How far apart (pixels) the two motions must put a point before it tells them apart at all, and
/// before it does fully.
const APART: (f64, f64) = (2.0, 5.0);
/// The cut's tracked points needed, and the share of them the object's motion must fit (to 1.5 px),
/// for the evidence to count.
const MIN_POINTS: usize = 12;
const FOLLOWING: f64 = 0.25;
/// The second cut may grow the first this many times over: a cut that takes in far more has taken
/// the scene, or an arm, rather than the faces the first missed.
const MAX_GROWTH: f64 = 2.0;
/// The share of the first cut the second must keep.
const MIN_KEPT: f64 = 0.8;

/// Per grid point around the object, which of the two motions its track follows: 1 the object's,
/// -1 the scene's, 0 where it did not track or the motions agree there.
#[derive(Debug, Clone)]
pub struct FlowEvidence {
    width: usize,
    /// The grid's first point and its size in points.
    origin: (usize, usize),
    cols: usize,
    rows: usize,
    values: Vec<f32>,
}

impl Evidence for FlowEvidence {
    fn at(&self, pixel: usize) -> f32 {
        let (x, y) = (pixel % self.width, pixel / self.width);
        // The nearest grid point, if the pixel is within half a step of the grid.
        let cell = |v: usize, o: usize, n: usize| {
            let k = (v + STEP / 2).checked_sub(o)? / STEP;
            (k < n).then_some(k)
        };
        match (cell(x, self.origin.0, self.cols), cell(y, self.origin.1, self.rows)) {
            (Some(c), Some(r)) => self.values[r * self.cols + c],
            _ => 0.0,
        }
    }
}

/// Which motion a point tracked from `p` to `q` follows: the object's (`object`), the scene's
/// (`scene`), from 1 to -1, by how much nearer it lands to one's prediction than to the other's.
fn follows(object: &Similarity, scene: &Similarity, p: [f32; 2], q: [f32; 2]) -> f32 {
    let (x, y) = (f64::from(p[0]), f64::from(p[1]));
    let (po, ps) = (object.apply(x, y), scene.apply(x, y));
    let apart = (po.0 - ps.0).hypot(po.1 - ps.1);
    let weight = ((apart - APART.0) / (APART.1 - APART.0)).clamp(0.0, 1.0);
    if weight == 0.0 {
        return 0.0;
    }
    let (qx, qy) = (f64::from(q[0]), f64::from(q[1]));
    let (to_object, to_scene) = ((qx - po.0).hypot(qy - po.1), (qx - ps.0).hypot(qy - ps.1));
    (((to_scene - to_object) / apart).clamp(-1.0, 1.0) * weight) as f32
}

/// The evidence for `image` from its `cut` and the `neighbour` frame. None where it would say
/// nothing: the scene's motion cannot be told (too few of its points track), the object's does not
/// fit the cut's own points, or the neighbour is of another size.
pub fn flow_evidence(image: &RgbImage, cut: &Mask, neighbour: &RgbImage) -> Result<Option<FlowEvidence>, MaskError> {
    let (w, h) = (cut.width, cut.height);
    if (image.width() as usize, image.height() as usize) != (w, h) {
        return Err(MaskError::SizeMismatch {
            expected: (image.width() as usize, image.height() as usize),
            found: (w, h),
        });
    }
    // A neighbour of another size says nothing here; tracking reports the frame when it gets there.
    if neighbour.dimensions() != image.dimensions() {
        return Ok(None);
    }
    let Some((x0, y0, x1, y1)) = cut.bounding_box() else { return Ok(None) };
    let m = motions(image, cut, neighbour)?;
    let Some(scene) = m.background else { return Ok(None) };
    // The faces the cut missed lie beside it: the window is its box grown by half its size.
    let grow = (x1 - x0).max(y1 - y0) / 2 + 10;
    let (gx0, gy0) = (x0.saturating_sub(grow), y0.saturating_sub(grow));
    let (gx1, gy1) = ((x1 + grow).min(w - 1), (y1 + grow).min(h - 1));
    let (cols, rows) = ((gx1 - gx0) / STEP + 1, (gy1 - gy0) / STEP + 1);
    let points: Vec<[f32; 2]> =
        (0..rows * cols).map(|k| [(gx0 + (k % cols) * STEP) as f32, (gy0 + (k / cols) * STEP) as f32]).collect();
    let tracked = track_points(image, neighbour, &points)?;
    // The object's motion comes from the cut's points: where most of them do not follow it (a thin
    // object with few points inside, a cut of the wrong thing), it says nothing about the others.
    let depth = m.depth_inside();
    let inside: Vec<([f32; 2], [f32; 2])> = points
        .iter()
        .zip(&tracked)
        .filter(|(p, _)| depth[p[1] as usize * w + p[0] as usize] > 3.0)
        .filter_map(|(&p, q)| q.map(|q| (p, q)))
        .collect();
    let follow = inside.iter().filter(|pair| m.object.residual(pair) < 1.5).count();
    if inside.len() < MIN_POINTS || (follow as f64) < FOLLOWING * inside.len() as f64 {
        return Ok(None);
    }
    let values =
        points.iter().zip(&tracked).map(|(&p, q)| q.map_or(0.0, |q| follows(&m.object, &scene, p, q))).collect();
    Ok(Some(FlowEvidence { width: w, origin: (gx0, gy0), cols, rows, values }))
}

/// The frame whose motion helps cut keyframe `frame` of a scan of `frames`: the next one, or on the
/// last frame the one before; None in a scan of one frame.
pub fn neighbour_of(frame: usize, frames: usize) -> Option<usize> {
    if frame + 1 < frames { Some(frame + 1) } else { frame.checked_sub(1) }
}

/// Segments keyframe `image` from `clicks`. On a fresh frame (no `previous` mask) with a
/// `neighbour` frame, and a segmenter that weighs evidence, the cut is made again with what the
/// motion to the neighbour says ([`flow_evidence`]), starting from the first cut. A correction of
/// an existing mask is left to the clicks alone.
pub fn segment_keyframe(
    segmenter: &dyn Segmenter,
    image: &RgbImage,
    clicks: &[Click],
    previous: Option<&Mask>,
    neighbour: Option<&RgbImage>,
) -> Result<Mask, MaskError> {
    let first = segmenter.segment(image, clicks, previous)?;
    let (None, Some(neighbour), true) = (previous, neighbour, segmenter.weighs_evidence()) else { return Ok(first) };
    if first.area() == 0 {
        return Ok(first);
    }
    let Some(evidence) = flow_evidence(image, &first, neighbour)? else { return Ok(first) };
    let second = segmenter.segment_with_evidence(image, clicks, Some(&first), &evidence)?;
    // The evidence is there to add what the first cut missed; a second cut that drops much of the
    // first went by a motion the object does not have.
    let kept = first.data.iter().zip(&second.data).filter(|(a, b)| **a && **b).count();
    let grown = second.area() as f64 > MAX_GROWTH * first.area() as f64;
    Ok(if grown || (kept as f64) < MIN_KEPT * first.area() as f64 { first } else { second })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_follows_the_motion_it_lands_nearer_to() {
        let object = Similarity { tx: 8.0, ..Similarity::IDENTITY };
        let scene = Similarity::IDENTITY;
        assert!((follows(&object, &scene, [10.0, 10.0], [18.0, 10.0]) - 1.0).abs() < 1e-6);
        assert!((follows(&object, &scene, [10.0, 10.0], [10.0, 10.0]) + 1.0).abs() < 1e-6);
        // Half way: no telling.
        assert!(follows(&object, &scene, [10.0, 10.0], [14.0, 10.0]).abs() < 1e-6);
        // A side turning with the object lands near, not on, its prediction.
        assert!(follows(&object, &scene, [10.0, 10.0], [16.5, 11.0]) > 0.5);
        // Motions a pixel apart say nothing.
        let close = Similarity { tx: 1.0, ..Similarity::IDENTITY };
        assert_eq!(follows(&close, &scene, [10.0, 10.0], [11.0, 10.0]), 0.0);
    }

    #[test]
    fn the_neighbour_is_the_next_frame_or_on_the_last_the_one_before() {
        assert_eq!(neighbour_of(0, 10), Some(1));
        assert_eq!(neighbour_of(9, 10), Some(8));
        assert_eq!(neighbour_of(0, 1), None);
    }

    /// A wall of brown and beige patches that moves by (1, 0), and on it a textured box of two faces
    /// that moves by (7, 2): the left face red, the right one the brown of the wall's patches.
    fn frame(shift: (i32, i32), wall: i32) -> RgbImage {
        // Two incommensurate waves: texture LK tracks, with no period a shift of a few pixels aliases.
        let tex = |u: f64, v: f64| (50.0 + 25.0 * (0.61 * u + 0.5).sin() + 25.0 * (0.47 * v + 0.29 * u).cos()) as u8;
        // Sensor noise, fixed per pixel and frame, so that colour models have a camera's spread.
        let noise = |x: i32, y: i32, c: i32| {
            let mut h = (x as u64) << 32 ^ (y as u64) << 8 ^ (c as u64) << 4 ^ shift.0 as u64;
            h = (h ^ (h >> 31)).wrapping_mul(0x9e37_79b9_7f4a_7c15);
            h = (h ^ (h >> 29)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            // -12 ..= 12 as a wrapping offset.
            (((h >> 40) % 25) as i32 - 12) as i8 as u8
        };
        RgbImage::from_fn(240, 160, |x, y| {
            let (x, y) = (x as i32, y as i32);
            let n = |c: i32| noise(x, y, c);
            let (ox, oy) = (x - 80 - shift.0, y - 50 - shift.1);
            if (0..80).contains(&ox) && (0..60).contains(&oy) {
                let t = tex(f64::from(ox), f64::from(oy));
                let [r, g, b] = if ox < 50 { [210, 30 + t, 40] } else { [185, 40 + t, 55] };
                return image::Rgb([r.wrapping_add(n(0)), g.wrapping_add(n(1)), b.wrapping_add(n(2))]);
            }
            let (wx, wy) = (f64::from(x - wall), f64::from(y));
            let t = tex(1.3 * wx + 7.0, 0.9 * wy - 3.0);
            let [r, g, b] =
                if (0.09 * wx).sin() * (0.11 * wy).sin() > 0.0 { [185, 40 + t, 55] } else { [200, 190, 170 - t / 2] };
            image::Rgb([r.wrapping_add(n(0)), g.wrapping_add(n(1)), b.wrapping_add(n(2))])
        })
    }

    /// A mask of [`frame`]'s size holding the rectangle `xs` x `ys`.
    fn rectangle(xs: std::ops::Range<usize>, ys: std::ops::Range<usize>) -> Mask {
        let (w, h) = (240, 160);
        Mask { width: w, height: h, data: (0..w * h).map(|i| xs.contains(&(i % w)) && ys.contains(&(i / w))).collect() }
    }

    #[test]
    fn the_motion_to_the_next_frame_tells_the_objects_faces_from_the_wall() {
        let (first, next) = (frame((0, 0), 0), frame((7, 2), 1));
        let w = 240;
        // The first cut took the red face only.
        let cut = rectangle(80..130, 50..110);
        let evidence = flow_evidence(&first, &cut, &next).expect("evidence").expect("a scene motion");
        let mean = |xs: std::ops::Range<usize>, ys: std::ops::Range<usize>| {
            let v: Vec<f32> =
                ys.flat_map(|y| xs.clone().map(move |x| (x, y))).map(|(x, y)| evidence.at(y * w + x)).collect();
            v.iter().sum::<f32>() / v.len() as f32
        };
        assert!(mean(90..120, 60..100) > 0.5, "red face {}", mean(90..120, 60..100));
        assert!(mean(138..152, 60..100) > 0.5, "brown face {}", mean(138..152, 60..100));
        assert!(mean(30..60, 60..100) < -0.5, "wall {}", mean(30..60, 60..100));
    }

    /// Evidence given outright: 1 on the box, -1 around it.
    struct OnBox;
    impl Evidence for OnBox {
        fn at(&self, i: usize) -> f32 {
            let (x, y) = (i % 240, i / 240);
            if (80..160).contains(&x) && (50..110).contains(&y) { 1.0 } else { -1.0 }
        }
    }

    #[test]
    fn a_keyframe_cut_takes_in_the_face_the_colours_gave_to_the_wall() {
        use super::super::segment::{GraphCutConfig, GraphCutSegmenter};
        let (first, next) = (frame((0, 0), 0), frame((7, 2), 1));
        let box_mask = rectangle(80..160, 50..110);
        let click = [Click { x: 105.0, y: 80.0, positive: true }];
        // Flat synthetic colours make the colour models far surer than a camera's: the evidence is
        // weighed to match, so that this tests what it brings to the cut.
        let config =
            GraphCutConfig { keyframe_motion: true, keyframe_evidence_weight: 40.0, ..GraphCutConfig::default() };
        let seg = GraphCutSegmenter::new(config);
        let alone = seg.segment(&first, &click, None).expect("segment");
        assert!(alone.iou(&box_mask) < 0.8, "the colours alone take the brown face in: this tests nothing");
        let with = seg.segment_with_evidence(&first, &click, Some(&alone), &OnBox).expect("segment");
        assert!(with.iou(&box_mask) > 0.9, "IoU {:.3} with the evidence", with.iou(&box_mask));
        // The motion's evidence, through `segment_keyframe`: a cut at least as good as the colours'.
        let keyframe = segment_keyframe(&seg, &first, &click, None, Some(&next)).expect("segment");
        assert!(keyframe.iou(&box_mask) >= alone.iou(&box_mask));
        // A correction (a mask already there) is left to the clicks.
        let corrected = segment_keyframe(&seg, &first, &click, Some(&box_mask), Some(&next)).expect("segment");
        assert_eq!(corrected, seg.segment(&first, &click, Some(&box_mask)).expect("segment"));
        // Off (the default), the colours alone.
        let off = segment_keyframe(&GraphCutSegmenter::default(), &first, &click, None, Some(&next)).expect("segment");
        assert_eq!(off, GraphCutSegmenter::default().segment(&first, &click, None).expect("segment"));
    }
}
