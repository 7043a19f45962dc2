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
use nalgebra::{Isometry3, Matrix3, Vector3};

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
    /// The solve diverged: a pose not finite, or the object behind its camera.
    Diverged,
    /// The adjustment threw a step (the caller's guard, as after a group's training): undone.
    ThrewStep,
}

/// Adjusts the Pose MLP's poses of `added` to the matches in `pairs` (ray-camera planes, from
/// [`in_ray_cameras`]), frame `gauge` held, and moves the frames there (pinned frames stay pinned,
/// at their new pose). Nothing is moved when there is nothing to adjust on, the solve diverged, or
/// the adjustment leaves the matches more than [`MAX_BUNDLE_MEDIAN_PX`] (the final adjustment's
/// bound) off. Every added frame is adjusted, across stretches the matches do not join too:
/// adjusting only the newest stretch (the match graph's component holding the newest matched
/// frame) ended worse on the scans where the matches split the frames (the seed-3 mustard:
/// AUC_ATE 2.27 -> 0.19).
pub fn adjust_added(
    trainer: &mut Trainer,
    pairs: &[PairRays],
    focal: f64,
    gauge: usize,
    added: &[usize],
    config: &BundleConfig,
) -> Result<BundleReport, NotAdjusted> {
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
    if !report.median_px_after.is_finite() || added.iter().any(|&f| adjusted[f].as_ref().is_some_and(|p| !sound(p))) {
        return Err(NotAdjusted::Diverged);
    }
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
    Ok(report)
}

/// Whether a pose can go to the Pose MLP: finite, the object in front of its camera. A NaN would
/// reach the frame's anchor (its log-distance) and train on from there.
fn sound(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite()) && pose.translation.z > 0.0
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
    fn only_finite_poses_in_front_of_the_camera_are_sound() {
        let at = |x: f64, y: f64, z: f64| Isometry3::translation(x, y, z);
        assert!(sound(&at(0.1, -0.2, 2.0)));
        assert!(!sound(&at(0.0, 0.0, -2.0)), "behind the camera");
        assert!(!sound(&at(0.0, 0.0, 0.0)), "at the camera");
        assert!(!sound(&at(f64::NAN, 0.0, 2.0)));
        assert!(!sound(&at(0.0, 0.0, f64::INFINITY)));
        let mut turned = at(0.0, 0.0, 2.0);
        turned.rotation = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
        assert!(!sound(&turned));
    }
}
