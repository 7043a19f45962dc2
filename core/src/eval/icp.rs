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
    iterate(init, max_iterations, |transform| {
        let moved: Vec<Point3<f64>> = source.iter().map(|p| transform.transform_point(p)).collect();
        let closest = target.closest_points(&moved);
        let rms = rms_distance(&moved, &closest);
        (source.to_vec(), closest, rms)
    })
}

/// ICP with correspondences both ways: predicted points to the true surface and true points to the
/// predicted surface (`source_index`, in the source frame). One-way scale-aware ICP can shrink a
/// blurred or partly wrong prediction towards a point (every source point then lies near the target);
/// the reverse pairs forbid that, as the whole true surface must be covered.
pub fn symmetric_scale_aware_icp(
    source: &[Point3<f64>],
    source_index: &SurfaceIndex,
    target_points: &[Point3<f64>],
    target: &SurfaceIndex,
    init: Similarity3<f64>,
    max_iterations: usize,
) -> IcpResult {
    iterate(init, max_iterations, |transform| {
        let moved: Vec<Point3<f64>> = source.iter().map(|p| transform.transform_point(p)).collect();
        let closest = target.closest_points(&moved);
        let pulled: Vec<Point3<f64>> = target_points.iter().map(|p| transform.inverse_transform_point(p)).collect();
        let back = source_index.closest_points(&pulled);
        let moved_back: Vec<Point3<f64>> = back.iter().map(|p| transform.transform_point(p)).collect();
        let rms = (rms_distance(&moved, &closest).powi(2) + rms_distance(&moved_back, target_points).powi(2)).sqrt();
        let mut src = source.to_vec();
        src.extend(back);
        let mut dst = closest;
        dst.extend(target_points.iter().copied());
        (src, dst, rms)
    })
}

/// The ICP loop: `pairs` gives, for the current transform, source points, the target points they are
/// paired with and the current RMS; a similarity is re-fitted to the pairs until the RMS settles.
fn iterate(
    init: Similarity3<f64>,
    max_iterations: usize,
    pairs: impl Fn(&Similarity3<f64>) -> (Vec<Point3<f64>>, Vec<Point3<f64>>, f64),
) -> IcpResult {
    let mut transform = init;
    let mut rms = f64::INFINITY;
    let mut iterations = 0;
    while iterations < max_iterations {
        let (src, dst, new_rms) = pairs(&transform);
        iterations += 1;
        let Some(next) = umeyama(&src, &dst, true).filter(|s| s.scaling().is_finite() && s.scaling() > 0.0) else {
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
