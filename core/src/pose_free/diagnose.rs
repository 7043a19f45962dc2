//! Did every frame keep track? The reconstruction's silhouette under a frame's estimated pose against
//! that frame's mask: surface points are projected and splatted into coarse cells, and the cells
//! compared with the mask's. A lost frame shows as a silhouette off its mask.

use crate::camera::Camera;
use nalgebra::{Isometry3, Point3};
use rayon::prelude::*;

/// Cell side in pixels: coarse enough that surface samples fill the silhouette without holes.
const CELL: usize = 4;

/// How the splatted silhouette of a reconstruction under a pose agrees with a frame's mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agreement {
    /// Intersection over union of the cells.
    pub iou: f64,
    /// The fraction of the mask's cells the silhouette covers. An occluder (a hand) hides parts of
    /// the object from the mask but never adds any, so under a right pose this stays near 1 where
    /// the IoU falls with the occlusion: the ground-truth mesh under the true poses of the Blender
    /// scan covers at least 0.998 of every mask, at IoUs down to 0.57 where the fingers cover it.
    pub coverage: f64,
}

/// The [`Agreement`] of `points` (object frame) under `pose` with `mask`.
pub fn agreement(points: &[Point3<f64>], pose: &Isometry3<f64>, camera: &Camera, mask: &[bool]) -> Agreement {
    let (w, h) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
    let (cw, ch) = (w.div_ceil(CELL), h.div_ceil(CELL));
    let mut splat = vec![false; cw * ch];
    for p in points {
        let Some(u) = camera.project(&(pose * p)) else { continue };
        if u.x < -0.5 || u.y < -0.5 || u.x >= w as f64 - 0.5 || u.y >= h as f64 - 0.5 {
            continue;
        }
        let (x, y) = ((u.x + 0.5) as usize / CELL, (u.y + 0.5) as usize / CELL);
        splat[y * cw + x] = true;
    }
    // Close small gaps between samples: a cell with splatted neighbours on opposite sides is filled.
    let filled: Vec<bool> = (0..cw * ch)
        .map(|i| {
            let (x, y) = (i % cw, i / cw);
            splat[i]
                || (x > 0 && x + 1 < cw && splat[i - 1] && splat[i + 1])
                || (y > 0 && y + 1 < ch && splat[i - cw] && splat[i + cw])
        })
        .collect();
    let mut cells = vec![0u16; cw * ch];
    for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
        cells[(i / w) / CELL * cw + (i % w) / CELL] += 1;
    }
    // A mask cell counts when at least half of it is object.
    let half = (CELL * CELL / 2) as u16;
    let (mut inter, mut union, mut masked) = (0usize, 0usize, 0usize);
    for i in 0..cw * ch {
        let m = cells[i] >= half;
        inter += usize::from(m && filled[i]);
        union += usize::from(m || filled[i]);
        masked += usize::from(m);
    }
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    Agreement { iou: ratio(inter, union), coverage: ratio(inter, masked) }
}

/// IoU of the splatted silhouette of `points` (object frame) under `pose` and `mask`.
pub fn silhouette_iou(points: &[Point3<f64>], pose: &Isometry3<f64>, camera: &Camera, mask: &[bool]) -> f64 {
    agreement(points, pose, camera, mask).iou
}

/// The mean [`silhouette_iou`] of `points` over the frames with a pose (`masks` by frame).
pub fn mean_silhouette_iou(
    points: &[Point3<f64>],
    poses: &[Option<Isometry3<f64>>],
    camera: &Camera,
    masks: &[&[bool]],
) -> f64 {
    let ious: Vec<f64> = poses
        .par_iter()
        .zip(masks)
        .filter_map(|(pose, mask)| Some(silhouette_iou(points, pose.as_ref()?, camera, mask)))
        .collect();
    ious.iter().sum::<f64>() / ious.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn a_right_pose_agrees_and_a_wrong_one_does_not() {
        let camera = Camera::pinhole(Intrinsics { width: 160, height: 120, fx: 150.0, fy: 150.0, cx: 79.5, cy: 59.5 });
        // A sphere of radius 0.1 at 0.5 m: a disc of radius ~30 px.
        let points: Vec<Point3<f64>> = (0..6000)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / 6000.0;
                let phi = i as f64 * 2.399_963;
                let r = (1.0 - z * z).sqrt();
                Point3::from(Vector3::new(r * phi.cos(), r * phi.sin(), z) * 0.1)
            })
            .collect();
        let mask: Vec<bool> = (0..160 * 120)
            .map(|i| {
                let (x, y) = ((i % 160) as f64 - 79.5, (i / 160) as f64 - 59.5);
                x * x + y * y < 30.0 * 30.0
            })
            .collect();
        let at = |x: f64| Isometry3::from_parts(Translation3::new(x, 0.0, 0.5), UnitQuaternion::identity());
        let right = silhouette_iou(&points, &at(0.0), &camera, &mask);
        let wrong = silhouette_iou(&points, &at(0.15), &camera, &mask);
        // 4 px cells quantise a 30 px disc: 0.84 for an exact pose.
        assert!(right > 0.8, "{right}");
        assert!(wrong < 0.2, "{wrong}");
        // A hand over the left half of the disc: the mask loses it, the silhouette does not. The IoU
        // halves, and the silhouette still covers all of what the mask shows.
        let occluded: Vec<bool> = mask.iter().enumerate().map(|(i, &m)| m && i % 160 >= 80).collect();
        let hidden = agreement(&points, &at(0.0), &camera, &occluded);
        assert!(hidden.iou < 0.6 && hidden.coverage > 0.98, "{hidden:?}");
        // Moved off its mask by a quarter of its width: an IoU like the right pose's under that hand,
        // but a coverage that tells them apart.
        let off = agreement(&points, &at(0.05), &camera, &mask);
        assert!(off.iou > 0.45 && off.coverage < 0.75, "{off:?}");
    }

    #[test]
    fn poses_the_masks_contradict_agree_worse_on_the_mean() {
        let camera = Camera::pinhole(Intrinsics { width: 160, height: 120, fx: 150.0, fy: 150.0, cx: 79.5, cy: 59.5 });
        // A flat bar 0.2 x 0.04 (x, y) at 0.5 m: 60 x 12 px, its long side along the image's x.
        let points: Vec<Point3<f64>> = (0..4000)
            .map(|i| Point3::new(((i % 100) as f64 / 99.0 - 0.5) * 0.2, ((i / 100) as f64 / 39.0 - 0.5) * 0.04, 0.0))
            .collect();
        let at = |deg: f64| {
            Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.5),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians()),
            )
        };
        let truth = [0.0, 30.0, 60.0];
        let masks: Vec<Vec<bool>> = truth
            .iter()
            .map(|&deg| {
                let pose = at(deg);
                (0..160 * 120)
                    .map(|i| {
                        let (x, y) = ((i % 160) as f64 - 79.5, (i / 160) as f64 - 59.5);
                        let p = pose.inverse() * Point3::new(x * 0.5 / 150.0, y * 0.5 / 150.0, 0.5);
                        p.x.abs() < 0.1 && p.y.abs() < 0.02
                    })
                    .collect()
            })
            .collect();
        let masks: Vec<&[bool]> = masks.iter().map(|m| m.as_slice()).collect();
        let mean = |degs: [f64; 3]| mean_silhouette_iou(&points, &degs.map(|d| Some(at(d))), &camera, &masks);
        let right = mean(truth);
        let drifted = mean([0.0, 25.0, 50.0]);
        let pulled_off = mean([0.0, 60.0, 100.0]);
        assert!(right > drifted && drifted > pulled_off + 0.1, "{right} {drifted} {pulled_off}");
        // A frame without a pose does not count.
        let partial = mean_silhouette_iou(&points, &[Some(at(0.0)), None, None], &camera, &masks);
        assert!((partial - mean_silhouette_iou(&points, &[Some(at(0.0))], &camera, &masks[..1])).abs() < 1e-12);
    }
}
