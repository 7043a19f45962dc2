//! The poses of the frames added so far adjusted to their matches during progressive training
//! (the bundle adjustment of step 7, run in the ray cameras every few groups).
//!
//! Why: a new frame's pose is fitted against the shape trained so far, and an early shape with the
//! wrong relief explains the image motion with the wrong turn (a flatter surface, a larger one); the
//! error is carried on frame after frame, and where the turn is fast one step runs away and the run
//! loses track. Two views cannot tell a turn from relief either (an object a fraction of the frame
//! wide is nearly affine), but the matches of many frames together can, with free points in place
//! of the shape. The trainer's shape then follows the adjusted poses.

use super::MAX_BUNDLE_MEDIAN_PX;
use super::bundle::{BundleConfig, BundleReport, bundle_adjust};
use crate::train::trainer::{MatchEnds, PairRays, Trainer};
use nalgebra::{Matrix3, Vector3};

/// The matches between frames both in `added`, their ends on the normalised image planes of the
/// two frames' ray cameras (`views`: raw direction -> ray direction), where the Pose MLP's poses
/// live.
pub fn in_ray_cameras(pairs: &[PairRays], views: &[Matrix3<f64>], added: &[bool]) -> Vec<PairRays> {
    let on_plane = |view: &Matrix3<f64>, d: &Vector3<f32>| {
        let r = view * d.cast::<f64>();
        [r.x / r.z, r.y / r.z]
    };
    pairs
        .iter()
        .filter(|p| added[p.a] && added[p.b])
        .map(|p| PairRays {
            a: p.a,
            b: p.b,
            loop_closure: p.loop_closure,
            points: p
                .points
                .iter()
                .map(|m| MatchEnds {
                    norm_a: on_plane(&views[p.a], &m.dir_a),
                    norm_b: on_plane(&views[p.b], &m.dir_b),
                    ..*m
                })
                .collect(),
        })
        .collect()
}

/// Why [`adjust_added`] moved nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotAdjusted {
    /// No Pose MLP, or no points seen in enough frames to adjust on.
    Nothing,
    /// The adjusted poses leave the matches more than [`MAX_BUNDLE_MEDIAN_PX`] off.
    TooFarOff,
    /// The adjustment threw a step (the caller's guard, as after a group's training): undone.
    ThrewStep,
}

/// What [`adjust_added`] did.
#[derive(Debug, Clone, Copy)]
pub struct Adjusted {
    pub report: BundleReport,
    /// Only the newest connected stretch was adjusted (see [`newest_stretch`]).
    pub partial: bool,
}

/// The frames of `added` (in its order) on the newest stretch the matches join: the connected
/// component of the match graph holding the latest-added frame that has matches, plus the frames
/// without any match that lie within its span (the solve's acceleration prior carries those
/// between their neighbours). Across a stretch with no matches nothing ties the frames on either
/// side but the solve's priors, which turned whole stretches of the Blender scan by up to 104
/// degrees; the stretches before it were adjusted while they were the newest and stay as they are.
pub fn newest_stretch(pairs: &[PairRays], added: &[usize]) -> Vec<usize> {
    let frames = pairs.iter().map(|p| p.a.max(p.b) + 1).chain(added.iter().map(|f| f + 1)).max().unwrap_or(0);
    let mut root: Vec<usize> = (0..frames).collect();
    fn find(root: &mut [usize], mut f: usize) -> usize {
        while root[f] != f {
            root[f] = root[root[f]];
            f = root[f];
        }
        f
    }
    let mut matched = vec![false; frames];
    for p in pairs.iter().filter(|p| !p.points.is_empty()) {
        matched[p.a] = true;
        matched[p.b] = true;
        let (a, b) = (find(&mut root, p.a), find(&mut root, p.b));
        root[a] = b;
    }
    let Some(&newest) = added.iter().rev().find(|&&f| matched[f]) else { return Vec::new() };
    let component = find(&mut root, newest);
    let members: Vec<usize> =
        added.iter().copied().filter(|&f| matched[f] && find(&mut root, f) == component).collect();
    let (lo, hi) = members.iter().fold((usize::MAX, 0), |(lo, hi), &f| (lo.min(f), hi.max(f)));
    added
        .iter()
        .copied()
        .filter(|&f| if matched[f] { find(&mut root, f) == component } else { (lo..=hi).contains(&f) })
        .collect()
}

/// Adjusts the Pose MLP's poses of `added` on the newest stretch the matches join
/// ([`newest_stretch`]) to the matches in `pairs` (ray-camera planes, from [`in_ray_cameras`]),
/// frame `gauge` held (the stretch's first frame when `gauge` is not on it), and moves the frames
/// there (pinned frames stay pinned, at their new pose). Nothing is moved when there is nothing to
/// adjust on or the adjustment leaves the matches more than [`MAX_BUNDLE_MEDIAN_PX`] (the final
/// adjustment's bound) off.
pub fn adjust_added(
    trainer: &mut Trainer,
    pairs: &[PairRays],
    focal: f64,
    gauge: usize,
    added: &[usize],
    config: &BundleConfig,
) -> Result<Adjusted, NotAdjusted> {
    let stretch = newest_stretch(pairs, added);
    let partial = stretch.len() < added.len();
    let added = stretch.as_slice();
    let mlp = trainer.pose_mlp().ok_or(NotAdjusted::Nothing)?;
    let mut poses = vec![None; mlp.frames()];
    for &f in added {
        poses[f] = Some(mlp.pose(f));
    }
    let gauge = if poses.get(gauge).is_some_and(Option::is_some) {
        gauge
    } else {
        *added.first().ok_or(NotAdjusted::Nothing)?
    };
    let (adjusted, report) = bundle_adjust(&poses, pairs, focal, gauge, config).ok_or(NotAdjusted::Nothing)?;
    if report.median_px_after > MAX_BUNDLE_MEDIAN_PX {
        return Err(NotAdjusted::TooFarOff);
    }
    let mlp = trainer.pose_mlp_mut().ok_or(NotAdjusted::Nothing)?;
    for &f in added {
        if let Some(pose) = adjusted[f] {
            let pinned = mlp.is_pinned(f);
            mlp.move_frame_to(f, &pose);
            if pinned {
                mlp.pin(f);
            }
        }
    }
    Ok(Adjusted { report, partial })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_are_put_on_the_ray_cameras_planes_and_only_between_added_frames() {
        let dir = |x: f32, y: f32| Vector3::new(x, y, 1.0).normalize();
        let m = MatchEnds { dir_a: dir(0.1, -0.2), dir_b: dir(0.05, 0.0), norm_a: [0.0; 2], norm_b: [0.0; 2] };
        let pair = |a, b| PairRays { a, b, points: vec![m], loop_closure: false };
        // Frame 1's ray camera: the raw direction scaled by 2 across and shifted (a crop's shear).
        let shear = Matrix3::new(2.0, 0.0, -0.1, 0.0, 2.0, 0.3, 0.0, 0.0, 1.0);
        let views = [Matrix3::identity(), shear, Matrix3::identity()];
        let out = in_ray_cameras(&[pair(0, 1), pair(1, 2)], &views, &[true, true, false]);
        assert_eq!(out.len(), 1, "frame 2 is not added");
        let p = &out[0].points[0];
        assert!((p.norm_a[0] - 0.1).abs() < 1e-6 && (p.norm_a[1] + 0.2).abs() < 1e-6);
        assert!((p.norm_b[0] - 0.0).abs() < 1e-6 && (p.norm_b[1] - 0.3).abs() < 1e-6, "{:?}", p.norm_b);
    }

    #[test]
    fn the_newest_stretch_is_the_newest_frames_component_with_the_unmatched_frames_inside_it() {
        let m = MatchEnds { dir_a: Vector3::z(), dir_b: Vector3::z(), norm_a: [0.0; 2], norm_b: [0.0; 2] };
        let pair = |a, b, n| PairRays { a, b, points: vec![m; n], loop_closure: false };
        let added: Vec<usize> = (0..8).collect();
        // 0 unmatched; 1-2-3 chained; 4 unmatched; 5-7 joined; 6 unmatched inside 5-7.
        let pairs = [pair(1, 2, 3), pair(3, 2, 1), pair(5, 7, 2), pair(4, 5, 0)];
        assert_eq!(newest_stretch(&pairs, &added), vec![5, 6, 7]);
        // Frames 5-7 not added yet: the newest matched frame is 3.
        assert_eq!(newest_stretch(&pairs, &added[..5]), vec![1, 2, 3]);
        // A loop closure across the gap joins them: all but frame 0, outside the span.
        let closed = [pair(1, 2, 3), pair(3, 2, 1), pair(5, 7, 2), pair(7, 1, 4)];
        assert_eq!(newest_stretch(&closed, &added), vec![1, 2, 3, 4, 5, 6, 7]);
        // Training order is kept (frames added backwards at the end).
        let order = [3, 4, 5, 6, 7, 2, 1];
        assert_eq!(newest_stretch(&closed, &order), vec![3, 4, 5, 6, 7, 2, 1]);
        assert!(newest_stretch(&[], &added).is_empty());
    }
}
