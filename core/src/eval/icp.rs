//! Scale-aware point-to-point ICP: points of the predicted surface are pulled onto the closest points of
//! the true surface, and a similarity (Umeyama with scale) is re-fitted to those pairs until it settles.

use super::surface::SurfaceIndex;
use crate::geometry::umeyama;
use nalgebra::{Point3, Similarity3};

#[derive(Debug, Clone)]
pub struct IcpResult {
    pub transform: Similarity3<f64>,
    pub iterations: usize,
    /// RMS of the final point-to-surface distances (units of the target).
    pub rms: f64,
}

/// Refines `init` (source -> target) by ICP. Stops when the RMS improves by less than `1e-7` relative,
/// or after `max_iterations`.
pub fn scale_aware_icp(
    source: &[Point3<f64>],
    target: &SurfaceIndex,
    init: Similarity3<f64>,
    max_iterations: usize,
) -> IcpResult {
    let mut transform = init;
    let mut rms = f64::INFINITY;
    let mut iterations = 0;
    while iterations < max_iterations {
        let moved: Vec<Point3<f64>> = source.iter().map(|p| transform.transform_point(p)).collect();
        let closest = target.closest_points(&moved);
        let new_rms = rms_distance(&moved, &closest);
        iterations += 1;
        let Some(next) = umeyama(source, &closest, true).filter(|s| s.scaling().is_finite() && s.scaling() > 0.0)
        else {
            break;
        };
        let converged = (rms - new_rms).abs() <= 1e-7 * new_rms.max(1e-12);
        rms = new_rms;
        if converged {
            break;
        }
        transform = next;
    }
    IcpResult { transform, iterations, rms }
}

fn rms_distance(a: &[Point3<f64>], b: &[Point3<f64>]) -> f64 {
    (a.iter().zip(b).map(|(p, q)| (p - q).norm_squared()).sum::<f64>() / a.len().max(1) as f64).sqrt()
}
