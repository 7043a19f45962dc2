//! Outlier rejection by local consistency: a rigid surface moves smoothly in the image, so each match
//! should land where an affine map fitted to its nearest neighbours' matches puts it.
//!
//! The epipolar check cannot see a match that slid along its epipolar line (a repeated texture, a
//! track drifting along an edge, a point near the silhouette where the texture is foreshortened); its
//! neighbours can. On the Blender scan (a small bottle, JPEG frames) most of the wrong matches RANSAC
//! left were 3-8 px off in that way (91.2 % within 3 px of the truth before this check, 96.3 % after).

use super::Match;
use nalgebra::{Matrix3, Vector3};

#[derive(Debug, Clone, Copy)]
pub struct LocalConfig {
    /// Neighbours (nearest in the first frame) an affine map is fitted to.
    pub neighbours: usize,
    /// The fit is redone on this fraction of the neighbours that fitted best, so that one wrong
    /// neighbour does not pull the map.
    pub keep_fraction: f64,
    /// A match farther than this from where its neighbours' map puts it is rejected, in pixels.
    pub max_residual_px: f64,
}

impl Default for LocalConfig {
    fn default() -> Self {
        Self { neighbours: 10, keep_fraction: 0.7, max_residual_px: 3.0 }
    }
}

/// Indices of the matches consistent with their neighbours. Below `neighbours + 1` matches there is
/// too little to judge by, and all are kept; so is a match whose neighbours are collinear.
pub fn consistent(matches: &[Match], config: &LocalConfig) -> Vec<usize> {
    let k = config.neighbours;
    if k < 3 || matches.len() <= k {
        return (0..matches.len()).collect();
    }
    let refit = ((k as f64 * config.keep_fraction).ceil() as usize).clamp(3, k);
    let mut order: Vec<(f32, usize)> = Vec::with_capacity(matches.len());
    (0..matches.len())
        .filter(|&i| {
            let p = matches[i].a;
            order.clear();
            order.extend(
                matches
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != i)
                    .map(|(j, m)| ((m.a[0] - p[0]).powi(2) + (m.a[1] - p[1]).powi(2), j)),
            );
            order.select_nth_unstable_by(k - 1, |x, y| x.0.total_cmp(&y.0));
            let near: Vec<usize> = order[..k].iter().map(|&(_, j)| j).collect();
            let Some(map) = robust_affine(matches, &near, p, refit) else { return true };
            map.residual(&matches[i], p) <= config.max_residual_px
        })
        .collect()
}

/// The affine map of the `near` matches around `centre`, fitted once, then again on the `refit` of
/// them that fitted best (so that one wrong neighbour does not pull it). None where they are collinear.
pub(super) fn robust_affine(matches: &[Match], near: &[usize], centre: [f32; 2], refit: usize) -> Option<Affine> {
    let first = fit_affine(matches, near, centre)?;
    let mut scored: Vec<(f64, usize)> = near.iter().map(|&j| (first.residual(&matches[j], centre), j)).collect();
    scored.sort_by(|x, y| x.0.total_cmp(&y.0));
    let best: Vec<usize> = scored[..refit.max(3).min(near.len())].iter().map(|&(_, j)| j).collect();
    fit_affine(matches, &best, centre)
}

/// x_b = A (x_a - centre) + t, one row of (A | t) per output coordinate.
pub(super) struct Affine {
    pub(super) rows: [Vector3<f64>; 2],
}

impl Affine {
    pub(super) fn apply(&self, a: [f32; 2], centre: [f32; 2]) -> [f64; 2] {
        let x = Vector3::new(f64::from(a[0] - centre[0]), f64::from(a[1] - centre[1]), 1.0);
        [self.rows[0].dot(&x), self.rows[1].dot(&x)]
    }

    pub(super) fn residual(&self, m: &Match, centre: [f32; 2]) -> f64 {
        let q = self.apply(m.a, centre);
        (q[0] - f64::from(m.b[0])).hypot(q[1] - f64::from(m.b[1]))
    }
}

/// Least-squares affine map of the chosen matches, in coordinates centred on `centre` (so that the
/// translation is the prediction there). None when the points are (nearly) collinear.
fn fit_affine(matches: &[Match], chosen: &[usize], centre: [f32; 2]) -> Option<Affine> {
    let mut normal = Matrix3::<f64>::zeros();
    let mut rhs = [Vector3::<f64>::zeros(); 2];
    for &j in chosen {
        let m = &matches[j];
        let x = Vector3::new(f64::from(m.a[0] - centre[0]), f64::from(m.a[1] - centre[1]), 1.0);
        normal += x * x.transpose();
        rhs[0] += x * f64::from(m.b[0]);
        rhs[1] += x * f64::from(m.b[1]);
    }
    // Neighbours (nearly) on a line leave the map across it undetermined: the points' spread about
    // their mean must be at least a pixel in every direction.
    let n = chosen.len() as f64;
    let (mx, my) = (normal[(0, 2)] / n, normal[(1, 2)] / n);
    let (cxx, cyy, cxy) = (normal[(0, 0)] / n - mx * mx, normal[(1, 1)] / n - my * my, normal[(0, 1)] / n - mx * my);
    let half_trace = 0.5 * (cxx + cyy);
    let least = half_trace - (half_trace * half_trace - (cxx * cyy - cxy * cxy)).max(0.0).sqrt();
    if least < 1.0 {
        return None;
    }
    let lu = normal.lu();
    Some(Affine { rows: [lu.solve(&rhs[0])?, lu.solve(&rhs[1])?] })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid of matches under a smooth (rotating, scaling, bending) flow, with some moved off it.
    #[test]
    fn matches_off_their_neighbours_flow_are_rejected_and_the_rest_kept() {
        let flow = |x: f32, y: f32| {
            let (c, s) = (0.2f32.cos(), 0.2f32.sin());
            [1.05 * (c * x - s * y) + 12.0 + 0.002 * y * y, 1.05 * (s * x + c * y) - 7.0 + 0.001 * x * x]
        };
        let mut matches = Vec::new();
        for i in 0..20 {
            for j in 0..15 {
                let (x, y) = (100.0 + 7.3 * i as f32, 80.0 + 6.1 * j as f32 + 0.7 * (i % 3) as f32);
                matches.push(Match { a: [x, y], b: flow(x, y), confidence: 1.0 });
            }
        }
        // Slid 4-9 px, as along an epipolar line.
        let wrong: Vec<usize> = (0..matches.len()).step_by(23).collect();
        for (n, &i) in wrong.iter().enumerate() {
            let d = 4.0 + n as f32 * 0.4;
            matches[i].b[0] += d * 0.8;
            matches[i].b[1] -= d * 0.6;
        }
        let kept = consistent(&matches, &LocalConfig::default());
        for &i in &wrong {
            assert!(!kept.contains(&i), "match {i}, moved off the flow, was kept");
        }
        assert_eq!(kept.len(), matches.len() - wrong.len(), "a match on the flow was rejected");
    }

    #[test]
    fn too_few_or_collinear_matches_are_all_kept() {
        let line: Vec<Match> = (0..30)
            .map(|i| Match { a: [i as f32, 5.0], b: [i as f32 + (i % 7) as f32, 9.0], confidence: 1.0 })
            .collect();
        assert_eq!(consistent(&line, &LocalConfig::default()).len(), 30);
        assert_eq!(consistent(&line[..8], &LocalConfig::default()).len(), 8);
    }
}
