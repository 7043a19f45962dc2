//! Pinhole camera with OpenCV radial-tangential distortion (k1, k2, p1, p2, k3), OpenCV axes:
//! x right, y down, z forward; pixel centres at integer coordinates.

use nalgebra::{Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels and the image size they belong to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// HO3D-like default: 640 x 480, fx = fy = 614, principal point at the image centre.
    pub fn ho3d_like(width: u32, height: u32) -> Self {
        Self::centred(width, height, 614.0)
    }

    /// Square pixels of focal length `focal` (pixels), principal point at the image centre.
    pub fn centred(width: u32, height: u32, focal: f64) -> Self {
        Self {
            width,
            height,
            fx: focal,
            fy: focal,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
        }
    }

    /// A centred camera whose horizontal field of view is `fov_deg` degrees (an uncalibrated guess).
    pub fn from_horizontal_fov(width: u32, height: u32, fov_deg: f64) -> Self {
        Self::centred(width, height, 0.5 * f64::from(width) / (0.5 * fov_deg.to_radians()).tan())
    }
}

/// OpenCV radial-tangential distortion coefficients; all zero means none.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

impl Distortion {
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Distorts a point on the normalised image plane (z = 1).
    pub fn distort(&self, p: Point2<f64>) -> Point2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        Point2::new(xd, yd)
    }

    /// Inverts [`Distortion::distort`] by Gauss-Newton on the 2x2 Jacobian (converges in a few
    /// iterations for the distortions real lenses have; OpenCV uses a plain fixed-point iteration).
    pub fn undistort(&self, pd: Point2<f64>) -> Point2<f64> {
        if self.is_none() {
            return pd;
        }
        let mut p = pd;
        for _ in 0..20 {
            let (x, y) = (p.x, p.y);
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            let dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3); // d radial / d r2
            let d = self.distort(p);
            let (ex, ey) = (d.x - pd.x, d.y - pd.y);
            if ex * ex + ey * ey < 1e-24 {
                break;
            }
            let j00 = radial + 2.0 * x * x * dradial + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
            let j01 = 2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j10 = 2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j11 = radial + 2.0 * y * y * dradial + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
            let det = j00 * j11 - j01 * j10;
            if det.abs() < 1e-12 {
                break;
            }
            p.x -= (j11 * ex - j01 * ey) / det;
            p.y -= (-j10 * ex + j00 * ey) / det;
        }
        p
    }
}

/// A calibrated camera: intrinsics plus distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
}

impl Camera {
    pub fn pinhole(intrinsics: Intrinsics) -> Self {
        Self { intrinsics, distortion: Distortion::default() }
    }

    /// Projects a point in the camera frame to pixels; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 1e-12 {
            return None;
        }
        let d = self.distortion.distort(Point2::new(p.x / p.z, p.y / p.z));
        Some(self.normalised_to_pixel(d))
    }

    /// Unit ray direction in the camera frame through a (distorted) pixel.
    pub fn unproject(&self, pixel: Point2<f64>) -> Vector3<f64> {
        let n = self.undistort_to_normalised(pixel);
        Vector3::new(n.x, n.y, 1.0).normalize()
    }

    /// Undistorts a pixel to the normalised image plane (z = 1).
    pub fn undistort_to_normalised(&self, pixel: Point2<f64>) -> Point2<f64> {
        let k = &self.intrinsics;
        let pd = Point2::new((pixel.x - k.cx) / k.fx, (pixel.y - k.cy) / k.fy);
        self.distortion.undistort(pd)
    }

    /// Undistorts pixels into the pixels an ideal pinhole with the same K would have seen.
    pub fn undistort_points(&self, pixels: &[Point2<f64>]) -> Vec<Point2<f64>> {
        pixels.iter().map(|&p| self.normalised_to_pixel(self.undistort_to_normalised(p))).collect()
    }

    fn normalised_to_pixel(&self, n: Point2<f64>) -> Point2<f64> {
        let k = &self.intrinsics;
        Point2::new(k.fx * n.x + k.cx, k.fy * n.y + k.cy)
    }

    /// True when the pixel lies inside the image (pixel centres at integers, edges at -0.5 and size - 0.5).
    pub fn contains(&self, pixel: Point2<f64>) -> bool {
        let k = &self.intrinsics;
        pixel.x >= -0.5 && pixel.y >= -0.5 && pixel.x < f64::from(k.width) - 0.5 && pixel.y < f64::from(k.height) - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distorted_camera() -> Camera {
        Camera {
            intrinsics: Intrinsics::ho3d_like(640, 480),
            distortion: Distortion { k1: -0.28, k2: 0.09, p1: 0.0012, p2: -0.0007, k3: -0.01 },
        }
    }

    #[test]
    fn project_unproject_round_trip_with_distortion() {
        let cam = distorted_camera();
        for &(x, y, z) in &[(0.0, 0.0, 1.0), (0.2, -0.15, 0.8), (-0.25, 0.18, 0.7), (0.1, 0.1, 2.0)] {
            let p = Point3::new(x, y, z);
            let px = cam.project(&p).expect("in front");
            let ray = cam.unproject(px);
            let expected = p.coords.normalize();
            assert!((ray - expected).norm() < 1e-10, "{ray} vs {expected}");
        }
    }

    #[test]
    fn pinhole_projection_matches_formula() {
        let cam = Camera::pinhole(Intrinsics::ho3d_like(640, 480));
        let px = cam.project(&Point3::new(0.1, -0.05, 0.5)).expect("in front");
        assert!((px.x - (614.0 * 0.2 + 319.5)).abs() < 1e-12);
        assert!((px.y - (614.0 * -0.1 + 239.5)).abs() < 1e-12);
        assert!(cam.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    /// OpenCV's model written out term by term (docs of `cv::projectPoints`), checked independently of
    /// the factored form the implementation uses.
    #[test]
    fn distortion_matches_opencv_model() {
        let d = Distortion { k1: 0.1, k2: -0.05, p1: 0.001, p2: 0.002, k3: 0.01 };
        let (x, y) = (0.3_f64, -0.2_f64);
        let r2 = x * x + y * y;
        let radial = 1.0 + 0.1 * r2 - 0.05 * r2 * r2 + 0.01 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * 0.001 * x * y + 0.002 * (r2 + 2.0 * x * x);
        let yd = y * radial + 0.001 * (r2 + 2.0 * y * y) + 2.0 * 0.002 * x * y;
        let got = d.distort(Point2::new(x, y));
        assert!((got.x - xd).abs() < 1e-15 && (got.y - yd).abs() < 1e-15);
    }

    #[test]
    fn undistort_points_inverts_distortion() {
        let cam = distorted_camera();
        let ideal = Camera::pinhole(cam.intrinsics);
        let p = Point3::new(-0.2, 0.12, 0.6);
        let distorted = cam.project(&p).expect("in front");
        let undistorted = cam.undistort_points(&[distorted])[0];
        let expected = ideal.project(&p).expect("in front");
        assert!((undistorted - expected).norm() < 1e-8);
    }
}
