//! Scanning motions: how a person turns an object in front of a camera, and how their head moves.
//!
//! The object turns (by default) through at least 360 degrees, a few degrees per frame, steadily or at
//! a smoothly changing speed ([`SpeedSpec`]), about an axis that drifts slowly, while its centre
//! wanders across the view. World = the first camera's frame (OpenCV axes).

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use std::f64::consts::TAU;

/// A smooth random curve in [-1, 1]: a sum of a few sines with random frequencies and phases.
#[derive(Debug, Clone)]
pub struct SmoothCurve {
    terms: Vec<(f64, f64, f64)>, // (amplitude, cycles over the sequence, phase)
}

impl SmoothCurve {
    /// `min_cycles..max_cycles` oscillations over t in [0, 1].
    pub fn new(rng: &mut impl Rng, min_cycles: f64, max_cycles: f64) -> Self {
        let terms = (0..3)
            .map(|k| {
                let amplitude = 1.0 / f64::from(k + 1);
                let cycles = rng.random_range(min_cycles..max_cycles) * f64::from(k + 1);
                (amplitude, cycles, rng.random_range(0.0..TAU))
            })
            .collect::<Vec<_>>();
        Self { terms }
    }

    pub fn at(&self, t: f64) -> f64 {
        let total: f64 = self.terms.iter().map(|(a, _, _)| a).sum();
        self.terms.iter().map(|(a, f, p)| a * (TAU * f * t + p).sin()).sum::<f64>() / total
    }
}

/// Parameters of the object's motion, in the object's own size units.
#[derive(Debug, Clone, Copy)]
pub struct MotionSpec {
    pub frames: usize,
    /// Centre of the object's bounding box, in the mesh frame.
    pub centre: Point3<f64>,
    /// Radius of the object's bounding sphere (metres).
    pub radius: f64,
    /// Mean distance of the object's centre from the camera.
    pub distance: f64,
    /// Largest |x/z| and |y/z| the object's centre may reach (tangent of the half field of view left
    /// after the object's own extent and a margin).
    pub reach_x: f64,
    pub reach_y: f64,
    pub speed: SpeedSpec,
    /// The object's total turn over the sequence, in degrees.
    pub turn_degrees: f64,
}

/// How the turn's speed changes over the sequence.
#[derive(Debug, Clone, Copy, Default)]
pub struct SpeedSpec {
    /// The speed is the mean times 1 + variation * (a smooth curve in [-1, 1]); 0 is a steady turn.
    pub variation: f64,
    /// Seed of the curve (a stream of its own, so that the other draws do not change with it).
    pub seed: u64,
}

impl SpeedSpec {
    /// The angle of each step between frames (step k takes frame k to k + 1), summing to `total`.
    fn steps(&self, total: f64, frames: usize) -> Vec<f64> {
        let steps = frames.saturating_sub(1).max(1);
        if self.variation <= 0.0 {
            return vec![total / steps as f64; steps];
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        let curve = SmoothCurve::new(&mut rng, 0.7, 1.5);
        let raw: Vec<f64> =
            (0..steps).map(|k| 1.0 + self.variation * curve.at((k as f64 + 0.5) / steps as f64)).collect();
        let sum: f64 = raw.iter().sum();
        raw.into_iter().map(|r| total * r / sum).collect()
    }
}

/// The default total rotation over the sequence: at least 360 degrees and at least 3.5 degrees per frame.
pub fn total_rotation_deg(frames: usize) -> f64 {
    (400.0_f64).max(3.5 * frames.saturating_sub(1) as f64)
}

/// Object-to-world poses (mesh frame -> world), one per frame, and the object-frame rotation axis
/// (where the hand holds the object).
pub fn object_motion(spec: &MotionSpec, rng: &mut impl Rng) -> (Vec<Isometry3<f64>>, Vector3<f64>) {
    let n = spec.frames.max(1);
    let steps = spec.speed.steps(spec.turn_degrees.to_radians(), n);
    // Main axis mostly across the view direction so that every side of the object faces the camera.
    let azimuth = rng.random_range(0.0..TAU);
    let elevation = rng.random_range(-0.45..0.45_f64);
    let main_axis = Vector3::new(azimuth.cos() * elevation.cos(), azimuth.sin() * elevation.cos(), elevation.sin());
    let (e1, e2) = orthonormal_pair(&main_axis);
    let drift = (SmoothCurve::new(rng, 0.3, 0.8), SmoothCurve::new(rng, 0.3, 0.8));
    let wander = (SmoothCurve::new(rng, 0.4, 1.0), SmoothCurve::new(rng, 0.4, 1.0), SmoothCurve::new(rng, 0.3, 0.7));
    let mut rotation = random_rotation(rng);
    let hold_axis = rotation.inverse() * main_axis;
    let mut poses = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 / (n.max(2) - 1) as f64;
        if k > 0 {
            let axis = main_axis + 0.35 * (drift.0.at(t) * e1 + drift.1.at(t) * e2);
            rotation = UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), steps[k - 1]) * rotation;
        }
        let z = spec.distance * (1.0 + 0.08 * wander.2.at(t));
        let position = Vector3::new(spec.reach_x * z * wander.0.at(t), spec.reach_y * z * wander.1.at(t), z);
        // x_world = R (x_mesh - centre) + position
        let translation = position - rotation * spec.centre.coords;
        poses.push(Isometry3::from_parts(Translation3::from(translation), rotation));
    }
    (poses, hold_axis)
}

/// Head-like camera motion: slow sway and nodding of a few degrees and centimetres, plus a small
/// faster bob. Returns camera-to-world poses.
pub fn head_motion(frames: usize, rng: &mut impl Rng) -> Vec<Isometry3<f64>> {
    let curves: Vec<SmoothCurve> = (0..6).map(|_| SmoothCurve::new(rng, 0.3, 1.2)).collect();
    let bob = SmoothCurve::new(rng, 6.0, 9.0);
    (0..frames)
        .map(|k| {
            let t = k as f64 / (frames.max(2) - 1) as f64;
            let yaw = 3.0_f64.to_radians() * curves[0].at(t);
            let pitch = 2.5_f64.to_radians() * curves[1].at(t) + 0.3_f64.to_radians() * bob.at(t);
            let roll = 2.0_f64.to_radians() * curves[2].at(t);
            let rotation = UnitQuaternion::from_euler_angles(pitch, yaw, roll);
            let translation = Vector3::new(
                0.03 * curves[3].at(t),
                0.02 * curves[4].at(t) + 0.004 * bob.at(t),
                0.03 * curves[5].at(t),
            );
            Isometry3::from_parts(Translation3::from(translation), rotation)
        })
        .collect()
}

pub fn random_rotation(rng: &mut impl Rng) -> UnitQuaternion<f64> {
    // Uniform over SO(3) (Shoemake's method).
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        b * (TAU * u3).cos(),
        a * (TAU * u2).sin(),
        a * (TAU * u2).cos(),
        b * (TAU * u3).sin(),
    ))
}

pub fn orthonormal_pair(v: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let v = v.normalize();
    let helper = if v.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = v.cross(&helper).normalize();
    (e1, v.cross(&e1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn object_turns_a_full_turn_a_few_degrees_per_frame() {
        let spec = MotionSpec {
            frames: 100,
            centre: Point3::new(0.01, 0.02, 0.03),
            radius: 0.1,
            distance: 0.6,
            reach_x: 0.3,
            reach_y: 0.2,
            speed: SpeedSpec::default(),
            turn_degrees: total_rotation_deg(100),
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (poses, _) = object_motion(&spec, &mut rng);
        let mut total = 0.0;
        for pair in poses.windows(2) {
            let step = pair[0].rotation.angle_to(&pair[1].rotation).to_degrees();
            assert!((1.0..8.0).contains(&step), "{step} degrees per frame");
            total += step;
        }
        assert!(total >= 360.0, "{total}");
        for p in &poses {
            let c = p.transform_point(&spec.centre);
            assert!((c.x / c.z).abs() <= 0.3 + 1e-9 && (c.y / c.z).abs() <= 0.2 + 1e-9);
        }
    }

    #[test]
    fn a_varying_speed_turns_as_far_in_smoothly_changing_steps() {
        let steady = SpeedSpec::default().steps(7.0, 101);
        assert!(steady.iter().all(|&s| s == 7.0 / 100.0));
        for seed in 0..20 {
            let steps = SpeedSpec { variation: 0.6, seed }.steps(7.0, 101);
            let mean = 7.0 / 100.0;
            assert!((steps.iter().sum::<f64>() - 7.0).abs() < 1e-9);
            let (lo, hi) = steps.iter().fold((f64::MAX, 0.0f64), |(l, h), &s| (l.min(s), h.max(s)));
            // Within the curve's range (1 -/+ 0.6 before the steps are scaled to the total), and it
            // does vary.
            assert!(lo > 0.0 && hi / lo <= 1.6 / 0.4 + 1e-9 && hi - lo > 0.2 * mean, "seed {seed}: {lo} to {hi}");
            // Smooth: no step differs from the one before it by more than a tenth of the mean.
            assert!(steps.windows(2).all(|w| (w[1] - w[0]).abs() < 0.1 * mean), "seed {seed}");
        }
    }
}
