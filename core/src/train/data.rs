//! Training data: frames and masks in memory, per-pixel ray directions, the normalisation that puts the
//! object inside the unit sphere, and the ray sampler's pixel pools.

use crate::camera::Camera;
use crate::masks::distance::bounding_box as mask_box;
use crate::scan::{Scan, ScanError};
use nalgebra::{Isometry3, Point2, Point3, UnitQuaternion, Vector3};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum DataError {
    #[error("{}: the scan has no masks; make them with `fmov masks` (or the studio) first", path.display())]
    NoMasks { path: std::path::PathBuf },
    #[error(
        "frame {frame} ({stem}) has no mask; every frame needs one (an empty mask marks an invisible object); a `fmov masks` run cut short finishes when run again with the same clicks"
    )]
    MissingMask { frame: usize, stem: String },
    #[error("every mask is empty: the object is not visible in any frame")]
    NothingVisible,
    #[error(
        "the object is not inside the view: in {bad} of {total} frames its mask touches the image border on two opposite sides or covers most of the image"
    )]
    ObjectNotInView { bad: usize, total: usize },
    #[error("cannot place the object: the mask centres' viewing rays do not meet (are the poses right?)")]
    NoCentre,
    #[error(transparent)]
    Scan(#[from] ScanError),
}

/// One frame as training reads it.
#[derive(Debug, Clone)]
pub struct Frame {
    pub rgb: Vec<[u8; 3]>,
    pub mask: Vec<bool>,
    /// Pixels near the object (mask bounding box plus a margin): most rays come from here.
    pub near_pixels: Vec<u32>,
    pub mask_area: usize,
    /// Outside the mask but inside its morphological closing: notches and holes where an occluder
    /// (a finger) may hide the object. The mask says nothing reliable there, so no mask loss.
    pub uncertain: Vec<bool>,
}

/// Maps metric object coordinates into the unit sphere: x_n = (x - centre) / scale.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct Normalisation {
    pub centre: [f64; 3],
    pub scale: f64,
}

impl Normalisation {
    /// Coordinates already in the fields' unit sphere (the pose-free results).
    pub const IDENTITY: Self = Self { centre: [0.0; 3], scale: 1.0 };

    pub fn to_unit(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from((p.coords - Vector3::from(self.centre)) / self.scale)
    }

    pub fn from_unit(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(p.coords * self.scale + Vector3::from(self.centre))
    }
}

#[derive(Debug, Clone)]
pub struct TrainData {
    pub camera: Camera,
    pub frames: Vec<Frame>,
    /// Unit ray direction in the camera frame for every pixel (distortion included).
    pub directions: Vec<Vector3<f32>>,
    /// Frames training uses (non-empty masks).
    pub usable: Vec<usize>,
    /// Frames skipped because their mask is empty.
    pub skipped: Vec<usize>,
}

impl TrainData {
    pub fn load(scan: &Scan) -> Result<Self, DataError> {
        if scan.mask_count() == 0 {
            return Err(DataError::NoMasks { path: scan.root.join("masks") });
        }
        let k = scan.camera.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let mut frames = Vec::with_capacity(scan.len());
        for i in 0..scan.len() {
            let rgb = scan.load_frame(i)?;
            let mask = scan
                .load_mask(i)?
                .ok_or_else(|| DataError::MissingMask { frame: i, stem: scan.frames[i].stem.clone() })?;
            let mask: Vec<bool> = mask.pixels().map(|p| p.0[0] > 127).collect();
            let near_pixels = near_pixels(&mask, w, h);
            let mask_area = mask.iter().filter(|m| **m).count();
            let uncertain = occluder_gaps(&mask, w, h);
            frames.push(Frame { rgb: rgb.pixels().map(|p| p.0).collect(), mask, near_pixels, mask_area, uncertain });
        }
        let usable: Vec<usize> = (0..frames.len()).filter(|&i| frames[i].mask_area > 0).collect();
        let skipped: Vec<usize> = (0..frames.len()).filter(|&i| frames[i].mask_area == 0).collect();
        if usable.is_empty() {
            return Err(DataError::NothingVisible);
        }
        let out_of_view = usable.iter().filter(|&&i| not_in_view(&frames[i], w, h)).count();
        if out_of_view * 2 > usable.len() {
            return Err(DataError::ObjectNotInView { bad: out_of_view, total: usable.len() });
        }
        let mut directions = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                directions.push(scan.camera.unproject(Point2::new(x as f64, y as f64)).cast::<f32>());
            }
        }
        Ok(Self { camera: scan.camera, frames, directions, usable, skipped })
    }

    /// Object centre and radius from the masks and object-to-camera poses: the point nearest to the
    /// viewing rays of the mask centres, and the largest radius the mask extents imply at its depth.
    pub fn normalisation(&self, poses: &[Isometry3<f64>]) -> Result<Normalisation, DataError> {
        let k = self.camera.intrinsics;
        let w = k.width as usize;
        let mut a = nalgebra::Matrix3::<f64>::zeros();
        let mut b = Vector3::<f64>::zeros();
        let mut boxes = Vec::new();
        for &i in &self.usable {
            let Some((x0, y0, x1, y1)) = mask_box(&self.frames[i].mask, w) else { continue };
            let centre = Point2::new((x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0);
            let dir = poses[i].rotation.inverse() * self.camera.unproject(centre);
            let origin = poses[i].inverse_transform_point(&Point3::origin());
            // Least squares: sum (I - d d^T) (p - o) = 0.
            let m = nalgebra::Matrix3::identity() - dir * dir.transpose();
            a += m;
            b += m * origin.coords;
            boxes.push((i, (x1 - x0) as f64, (y1 - y0) as f64));
        }
        let centre = a.try_inverse().map(|inv| inv * b).ok_or(DataError::NoCentre)?;
        let mut radius: f64 = 0.0;
        for (i, bw, bh) in boxes {
            let depth = (poses[i] * Point3::from(centre)).z;
            if depth <= 0.0 {
                return Err(DataError::NoCentre);
            }
            let half_diag = 0.5 * (bw * bw + bh * bh).sqrt();
            radius = radius.max(half_diag * depth / k.fx.min(k.fy));
        }
        // Margin so the whole object sits well inside the unit sphere.
        Ok(Normalisation { centre: centre.into(), scale: radius * 1.2 })
    }
}

/// Pose of the camera seen from the normalised object frame: ray origin and the rotation taking
/// camera-frame directions into the normalised frame.
#[derive(Debug, Clone, Copy)]
pub struct RayFrame {
    pub origin: Vector3<f32>,
    pub camera_to_object: UnitQuaternion<f32>,
}

impl RayFrame {
    pub fn new(object_to_camera: &Isometry3<f64>, norm: &Normalisation) -> Self {
        let centre = object_to_camera.inverse_transform_point(&Point3::origin());
        Self {
            origin: norm.to_unit(&centre).coords.cast::<f32>(),
            camera_to_object: object_to_camera.rotation.inverse().cast::<f32>(),
        }
    }
}

/// The mask's bounding box grown by 15 % of its size plus 4 px, clipped to the image.
fn near_pixels(mask: &[bool], w: usize, h: usize) -> Vec<u32> {
    let Some((x0, y0, x1, y1)) = mask_box(mask, w) else { return Vec::new() };
    let (mx, my) = ((x1 - x0) * 15 / 100 + 4, (y1 - y0) * 15 / 100 + 4);
    let (x0, y0) = (x0.saturating_sub(mx), y0.saturating_sub(my));
    let (x1, y1) = ((x1 + mx).min(w - 1), (y1 + my).min(h - 1));
    (y0..=y1).flat_map(|y| (x0..=x1).map(move |x| (y * w + x) as u32)).collect()
}

/// The mask spans the image from border to border, or covers most of it: the object is not framed.
fn not_in_view(frame: &Frame, w: usize, h: usize) -> bool {
    let Some((x0, y0, x1, y1)) = mask_box(&frame.mask, w) else { return false };
    (x0 == 0 && x1 == w - 1) || (y0 == 0 && y1 == h - 1) || frame.mask_area * 10 > w * h * 8
}

/// Pixels added by closing the mask with a square of half-size r (r = 4 % of the mask's bounding-box
/// diagonal, at least 3 px): the gaps a finger across the object leaves in its mask.
fn occluder_gaps(mask: &[bool], w: usize, h: usize) -> Vec<bool> {
    let Some((x0, y0, x1, y1)) = mask_box(mask, w) else { return vec![false; mask.len()] };
    let diag = (((x1 - x0).pow(2) + (y1 - y0).pow(2)) as f64).sqrt();
    let r = ((0.04 * diag) as u32).max(3);
    let to_mask = chessboard_distance(mask, w, h);
    let dilated: Vec<bool> = to_mask.iter().map(|&d| d <= r).collect();
    let outside: Vec<bool> = dilated.iter().map(|d| !d).collect();
    let to_outside = chessboard_distance(&outside, w, h);
    (0..mask.len()).map(|i| !mask[i] && dilated[i] && to_outside[i] > r).collect()
}

/// Chessboard distance (in pixels) from every pixel to the nearest `true` pixel (two-pass chamfer).
fn chessboard_distance(set: &[bool], w: usize, h: usize) -> Vec<u32> {
    let far = (w + h) as u32;
    let mut d: Vec<u32> = set.iter().map(|&s| if s { 0 } else { far }).collect();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut v = d[i];
            if x > 0 {
                v = v.min(d[i - 1] + 1)
            }
            if y > 0 {
                v = v.min(d[i - w] + 1);
                if x > 0 {
                    v = v.min(d[i - w - 1] + 1)
                }
                if x + 1 < w {
                    v = v.min(d[i - w + 1] + 1)
                }
            }
            d[i] = v;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            let mut v = d[i];
            if x + 1 < w {
                v = v.min(d[i + 1] + 1)
            }
            if y + 1 < h {
                v = v.min(d[i + w] + 1);
                if x + 1 < w {
                    v = v.min(d[i + w + 1] + 1)
                }
                if x > 0 {
                    v = v.min(d[i + w - 1] + 1)
                }
            }
            d[i] = v;
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closing_finds_the_gap_a_finger_leaves() {
        let (w, h) = (60, 40);
        // A 40 x 20 rectangle with a 4-px-wide vertical cut through it (a finger across the object).
        let mask: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                (10..50).contains(&x) && (10..30).contains(&y) && !(28..32).contains(&x)
            })
            .collect();
        let gaps = occluder_gaps(&mask, w, h);
        assert!(gaps[20 * w + 30], "the cut is uncertain");
        assert!(!gaps[20 * w + 5] && !gaps[5 * w + 30], "background away from the object is not");
        assert!(gaps.iter().zip(&mask).all(|(g, m)| !(*g && *m)));
    }
}
