//! Rotations made consistent with the matches before the global refinement. Progressive training
//! drifts (its rotation from frame 0 is 10-30 degrees off by the end of a 100-frame scan), and the
//! refinement's per-frame poses cannot take a loop closure's correction: a pair 80 frames apart
//! moves only its two frames, and the frames between them resist. Here each matched pair's relative
//! rotation is measured on the trained surface (the matches of one frame marched to it, RANSAC EPnP
//! in the other: `register`), and all rotations are solved together so that the chain of current
//! relative rotations and those measurements agree in the least-squares sense (robustly: a Huber
//! loss), which spreads a loop's correction over the frames between its ends.

use super::register::{Fit, UncertainDepth, register_frame};
use crate::train::trainer::PairRays;
use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, UnitQuaternion, Vector3};

/// One measured relative rotation: `rotation` ~ R_to R_from^T (object -> camera rotations).
#[derive(Debug, Clone, Copy)]
pub struct RelativeRotation {
    pub from: usize,
    pub to: usize,
    pub rotation: UnitQuaternion<f64>,
    /// Measured across a loop closure (the pair's own flag).
    pub loop_closure: bool,
}

/// Settings of [`average_rotations`].
#[derive(Debug, Clone, Copy)]
pub struct GraphConfig {
    /// Weight of each consecutive pair's current relative rotation (the trained trajectory).
    pub chain_weight: f64,
    /// Weight of each measured relative rotation.
    pub measured_weight: f64,
    /// Huber scale of a residual, radians: beyond it a residual counts linearly (an outlier cannot
    /// pull a frame far).
    pub huber: f64,
    /// A measurement this far (radians) from the current trajectory is ignored outright.
    pub gate: f64,
    pub iterations: usize,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            chain_weight: 1.0,
            measured_weight: 1.0,
            huber: 2f64.to_radians(),
            gate: 45f64.to_radians(),
            iterations: 30,
        }
    }
}

/// Both directions' relative rotation of each pair in `pairs` whose frames have a pose (object ->
/// raw camera, normalised object units), measured on the surface of `fields`; `threshold` is EPnP's
/// inlier threshold on the normalised image plane, `uncertain_depth` how far the marched surface
/// points' depths are trusted (see `register::Fit`).
pub fn measure_relative_rotations(
    fields: &crate::field::fields::Fields,
    pairs: &[PairRays],
    poses: &[Option<Isometry3<f64>>],
    threshold: f64,
    uncertain_depth: Option<UncertainDepth>,
    seed: u64,
) -> Vec<RelativeRotation> {
    use rayon::prelude::*;
    let pose = |f: usize| poses.get(f).copied().flatten();
    pairs
        .par_iter()
        .enumerate()
        .flat_map_iter(|(k, pair)| {
            let (Some(pa), Some(pb)) = (pose(pair.a), pose(pair.b)) else { return Vec::new() };
            let one = std::slice::from_ref(pair);
            let mut out = Vec::new();
            for (from, to, from_pose) in [(pair.a, pair.b, pa), (pair.b, pair.a, pb)] {
                let known = |f: usize| (f == from).then_some((from_pose, Matrix3::identity()));
                let s = seed ^ (k as u64) << 1 ^ (to as u64) << 20;
                let fit = Fit { threshold, seed: s, uncertain_depth };
                if let Some(r) = register_frame(fields, one, to, &Matrix3::identity(), &known, &fit) {
                    let rotation = r.pose.rotation * from_pose.rotation.inverse();
                    out.push(RelativeRotation { from, to, rotation, loop_closure: pair.loop_closure });
                }
            }
            out
        })
        .collect()
}

/// What [`average_rotations`] did.
#[derive(Debug, Clone, Copy, Default)]
pub struct GraphReport {
    /// Measurements used (within the gate), and how many of them across loop closures.
    pub used: usize,
    pub loops_used: usize,
    pub ignored: usize,
    /// The largest and the median change of a frame's rotation, degrees.
    pub max_change_deg: f64,
    pub median_change_deg: f64,
}

/// The rotations of `poses` (object -> camera) re-solved from the chain of their consecutive
/// relative rotations and the `measured` ones; frame `gauge` keeps its rotation (the first frame
/// with a pose when it has none), every translation is kept (the object's centre stays where the
/// masks put it). The gauge matters beyond the relative rotations: the trained fields live in the
/// object's frame, and every other frame turns about the gauge's pose, so it must be one the
/// shape was fitted to (the frame progressive training started on), not one carried along.
pub fn average_rotations(
    poses: &[Option<Isometry3<f64>>],
    measured: &[RelativeRotation],
    gauge: usize,
    config: &GraphConfig,
) -> (Vec<Option<Isometry3<f64>>>, GraphReport) {
    let frames: Vec<usize> = (0..poses.len()).filter(|&f| poses[f].is_some()).collect();
    let mut report = GraphReport::default();
    if frames.len() < 2 {
        return (poses.to_vec(), report);
    }
    let mut index = vec![usize::MAX; poses.len()];
    frames.iter().enumerate().for_each(|(i, &f)| index[f] = i);
    // The unknowns: a left rotation increment per frame but the gauge's (in indices of `frames`).
    let held = index.get(gauge).copied().filter(|&i| i != usize::MAX).unwrap_or(0);
    let unknown = |i: usize| -> Option<usize> {
        match i.cmp(&held) {
            std::cmp::Ordering::Less => Some(i),
            std::cmp::Ordering::Equal => None,
            std::cmp::Ordering::Greater => Some(i - 1),
        }
    };
    let start: Vec<UnitQuaternion<f64>> = frames.iter().filter_map(|&f| poses[f].map(|p| p.rotation)).collect();
    let rel = |r: &[UnitQuaternion<f64>], to: usize, from: usize| r[to] * r[from].inverse();
    // Edges as (to, from, measurement, weight), in indices of `frames`.
    let mut edges: Vec<(usize, usize, UnitQuaternion<f64>, f64)> =
        (1..frames.len()).map(|i| (i, i - 1, rel(&start, i, i - 1), config.chain_weight)).collect();
    for m in measured {
        let (Some(&to), Some(&from)) = (index.get(m.to), index.get(m.from)) else { continue };
        if to == usize::MAX || from == usize::MAX {
            continue;
        }
        if (rel(&start, to, from) * m.rotation.inverse()).angle() > config.gate {
            report.ignored += 1;
            continue;
        }
        edges.push((to, from, m.rotation, config.measured_weight));
        report.used += 1;
        report.loops_used += usize::from(m.loop_closure);
    }
    let mut r = start.clone();
    let dim = 3 * (frames.len() - 1);
    for _ in 0..config.iterations {
        let mut h = DMatrix::<f64>::zeros(dim, dim);
        let mut g = DVector::<f64>::zeros(dim);
        for &(to, from, q, w) in &edges {
            let (res, j_to, j_from) = residual_and_jacobians(&r[to], &r[from], &q);
            let n = res.norm();
            let w = if n > config.huber { w * config.huber / n } else { w };
            for (a, ja) in [(to, &j_to), (from, &j_from)] {
                let Some(ia) = unknown(a) else { continue };
                let ga = ja.transpose() * res * w;
                for k in 0..3 {
                    g[3 * ia + k] += ga[k];
                }
                for (b, jb) in [(to, &j_to), (from, &j_from)] {
                    let Some(ib) = unknown(b) else { continue };
                    let block = ja.transpose() * jb * w;
                    for (x, y) in (0..3).flat_map(|x| (0..3).map(move |y| (x, y))) {
                        h[(3 * ia + x, 3 * ib + y)] += block[(x, y)];
                    }
                }
            }
        }
        // A touch of damping keeps frames that only the chain ties well-posed.
        for k in 0..dim {
            h[(k, k)] += 1e-9;
        }
        let Some(step) = h.cholesky().map(|c| c.solve(&-g)) else { break };
        for (i, k) in (0..frames.len()).filter_map(|i| Some((i, unknown(i)?))) {
            let d = Vector3::new(step[3 * k], step[3 * k + 1], step[3 * k + 2]);
            r[i] = UnitQuaternion::from_scaled_axis(d) * r[i];
        }
        if step.amax() < 1e-7 {
            break;
        }
    }
    let mut changes: Vec<f64> = r.iter().zip(&start).map(|(a, b)| (a * b.inverse()).angle().to_degrees()).collect();
    changes.sort_by(f64::total_cmp);
    report.max_change_deg = changes.last().copied().unwrap_or(0.0);
    report.median_change_deg = changes[changes.len() / 2];
    let mut out = poses.to_vec();
    for (i, &f) in frames.iter().enumerate() {
        if let Some(p) = out[f].as_mut() {
            p.rotation = r[i];
        }
    }
    (out, report)
}

/// The residual log(R_to R_from^T Q^T) and its Jacobians with respect to left increments of R_to
/// and R_from (R <- exp(w) R).
fn residual_and_jacobians(
    r_to: &UnitQuaternion<f64>,
    r_from: &UnitQuaternion<f64>,
    q: &UnitQuaternion<f64>,
) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let e = r_to * r_from.inverse() * q.inverse();
    let res = e.scaled_axis();
    // exp(w_to) R_to R_from^T exp(-w_from) Q^T = exp(w_to) exp(-A w_from) E with A = R_to R_from^T,
    // and log(exp(d) E) ~ log E + J_l^-1(log E) d.
    let jinv = left_jacobian_inverse(&res);
    let a = (r_to * r_from.inverse()).to_rotation_matrix().into_inner();
    (res, jinv, -jinv * a)
}

/// The inverse of SO(3)'s left Jacobian at `phi`.
fn left_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let k = phi.cross_matrix();
    if theta < 1e-6 {
        return Matrix3::identity() - k * 0.5 + k * k / 12.0;
    }
    let c = 1.0 / (theta * theta) - (1.0 + theta.cos()) / (2.0 * theta * theta.sin());
    Matrix3::identity() - k * 0.5 + k * k * c
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn rot(x: f64, y: f64, z: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(x, y, z)
    }

    #[test]
    fn the_jacobians_match_finite_differences() {
        let (r_to, r_from, q) = (rot(0.3, -0.5, 1.1), rot(-0.2, 0.4, 0.1), rot(0.5, -0.7, 1.0));
        let (res, j_to, j_from) = residual_and_jacobians(&r_to, &r_from, &q);
        let h = 1e-6;
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            let bump = UnitQuaternion::from_scaled_axis(d);
            let (plus_to, _, _) = residual_and_jacobians(&(bump * r_to), &r_from, &q);
            let (plus_from, _, _) = residual_and_jacobians(&r_to, &(bump * r_from), &q);
            let (fd_to, fd_from) = ((plus_to - res) / h, (plus_from - res) / h);
            assert!((fd_to - j_to.column(k)).norm() < 1e-4, "to {k}: {fd_to} vs {}", j_to.column(k));
            assert!((fd_from - j_from.column(k)).norm() < 1e-4, "from {k}: {fd_from} vs {}", j_from.column(k));
        }
    }

    /// A trajectory whose every step is 0.3 degrees too slow about the same axis: the loop
    /// closures between its ends (measured from the truth) take the drift out, spread over the
    /// frames between, and a wrong measurement among them does not pull the result far.
    #[test]
    fn loop_closures_take_out_a_drift_and_outliers_do_not_pull_it() {
        let n = 60;
        let axis = Vector3::new(0.2, 1.0, 0.1).normalize();
        let truth: Vec<UnitQuaternion<f64>> =
            (0..n).map(|i| UnitQuaternion::from_scaled_axis(axis * (4.0 * i as f64).to_radians())).collect();
        let drifted: Vec<Option<Isometry3<f64>>> = (0..n)
            .map(|i| {
                let r = UnitQuaternion::from_scaled_axis(axis * (3.7 * i as f64).to_radians());
                Some(Isometry3::from_parts(Translation3::new(0.0, 0.0, 3.0 + i as f64 * 0.01), r))
            })
            .collect();
        let mut measured = Vec::new();
        for a in 0..n {
            for b in a + 1..(a + 6).min(n) {
                measured.push(RelativeRotation {
                    from: a,
                    to: b,
                    rotation: truth[b] * truth[a].inverse(),
                    loop_closure: false,
                });
            }
        }
        // Loop closures: the end against the start.
        for a in 0..5 {
            for b in n - 5..n {
                measured.push(RelativeRotation {
                    from: a,
                    to: b,
                    rotation: truth[b] * truth[a].inverse(),
                    loop_closure: true,
                });
            }
        }
        // An outlier, 20 degrees off.
        measured.push(RelativeRotation {
            from: 30,
            to: 31,
            rotation: rot(0.35, 0.0, 0.0) * truth[31] * truth[30].inverse(),
            loop_closure: false,
        });
        let (solved, report) = average_rotations(&drifted, &measured, 0, &GraphConfig::default());
        assert_eq!(report.used + report.ignored, measured.len());
        assert_eq!(report.loops_used, 25, "all 25 loop closures are within the gate");
        // The rotation from frame 0 against the truth's.
        let error = |p: &[Option<Isometry3<f64>>], i: usize| {
            let (pi, p0) = (p[i].expect("pose").rotation, p[0].expect("pose").rotation);
            (pi * p0.inverse() * (truth[i] * truth[0].inverse()).inverse()).angle().to_degrees()
        };
        let before = error(&drifted, n - 1);
        let after = error(&solved, n - 1);
        assert!(before > 15.0, "{before}");
        assert!(after < 1.5, "the end still {after} degrees off");
        for i in 0..n {
            assert!(error(&solved, i) < 1.5, "frame {i}: {} degrees", error(&solved, i));
            // Translations are kept.
            assert_eq!(solved[i].expect("pose").translation, drifted[i].expect("pose").translation);
        }
        // The first frame is the gauge; another frame may be.
        assert_eq!(solved[0].expect("pose").rotation, drifted[0].expect("pose").rotation);
        let (other, _) = average_rotations(&drifted, &measured, 30, &GraphConfig::default());
        assert_eq!(other[30].expect("pose").rotation, drifted[30].expect("pose").rotation);
        for i in 0..n {
            assert!(error(&other, i) < 1.5, "frame {i} with frame 30 held: {} degrees", error(&other, i));
        }
    }
}
