//! Per-frame poses from the Pose MLP during progressive training, in the ray camera of each frame
//! (virtual or real) and the normalised object frame.
//!
//! A frame's pose is R = exp(r) A, t = d (x + x_a, y + y_a, 1) with d = base exp(l_a) * distance,
//! where (r, distance, x, y) are the network's outputs and (A, l_a, x_a, y_a) an anchor fixed when the
//! frame joins training. The anchor makes a new frame start where its predecessors say (constant
//! velocity, capped at a multiple of their median step), whatever the network extrapolates, and
//! keeps the network's rotation outputs small (a hand-held object turns through more than 360
//! degrees; an absolute axis-angle would wrap).
//! With four DoF the offset (x, y) is zero: the object centre sits on the optical axis.

use super::adam::Adam;
use crate::pose_mlp::{PoseMlp, PoseMlpConfig, PoseScratch, VirtualPose};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Anchor {
    rotation: UnitQuaternion<f64>,
    log_distance: f64,
    offset: [f64; 2],
}

impl Default for Anchor {
    fn default() -> Self {
        Self { rotation: UnitQuaternion::identity(), log_distance: 0.0, offset: [0.0; 2] }
    }
}

/// Serialisable: a pose-free checkpoint carries it between groups.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct MlpPoses {
    pub net: PoseMlp,
    adam: Adam,
    pub lr: f32,
    anchors: Vec<Anchor>,
    /// Per frame, the distance at which the object (radius ~0.75) fills its crop as its mask does.
    base: Vec<f64>,
    pub added: Vec<bool>,
    /// No updates (while the shape is re-learned after a reset).
    pub frozen: bool,
    /// Per frame (empty: none), the pose it keeps while the network learns the others (the
    /// network is shared, so a step for the other frames would move it too). Kept here rather than
    /// re-anchored after every step: that cost two network passes per pinned frame and step.
    #[serde(default)]
    pins: Vec<Option<Isometry3<f64>>>,
}

/// The left Jacobian of SO(3): exp(r + dr) = exp(J_l(r) dr) exp(r) to first order.
pub fn left_jacobian(r: &Vector3<f64>) -> Matrix3<f64> {
    let theta = r.norm();
    let k = r.cross_matrix();
    if theta < 1e-6 {
        return Matrix3::identity() + 0.5 * k;
    }
    let (s, c) = theta.sin_cos();
    Matrix3::identity() + (1.0 - c) / (theta * theta) * k + (theta - s) / (theta * theta * theta) * k * k
}

/// How much faster than its recent median step a new frame may be extrapolated to turn.
const MAX_SPEEDUP: f64 = 1.5;

fn vec3(a: [f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]))
}

impl MlpPoses {
    pub fn new(config: PoseMlpConfig, base: Vec<f64>, lr: f32, seed: u64) -> Self {
        let frames = base.len();
        let net = PoseMlp::new(config, frames, 1.0, seed);
        Self {
            adam: Adam::new(net.params.len()),
            net,
            lr,
            anchors: vec![Anchor::default(); frames],
            base,
            added: vec![false; frames],
            frozen: false,
            pins: Vec::new(),
        }
    }

    pub fn frames(&self) -> usize {
        self.base.len()
    }

    fn compose(&self, f: usize, o: &VirtualPose) -> Isometry3<f64> {
        let a = &self.anchors[f];
        let rotation = UnitQuaternion::from_scaled_axis(vec3(o.rotation)) * a.rotation;
        let d = self.base[f] * a.log_distance.exp() * f64::from(o.distance);
        let (x, y) = (f64::from(o.offset[0]) + a.offset[0], f64::from(o.offset[1]) + a.offset[1]);
        Isometry3::from_parts(Translation3::new(d * x, d * y, d), rotation)
    }

    /// Frame f's pose: object (normalised) -> ray camera.
    pub fn pose(&self, f: usize) -> Isometry3<f64> {
        if let Some(Some(pinned)) = self.pins.get(f) {
            return *pinned;
        }
        let o = self.net.forward(f, &mut PoseScratch::default());
        self.compose(f, &o)
    }

    pub fn poses(&self) -> Vec<Isometry3<f64>> {
        (0..self.frames()).map(|f| self.pose(f)).collect()
    }

    /// Adds frame f to training, starting it where `previous` (the last frames trained, oldest first)
    /// extrapolate to at constant velocity; `offset` (x / z, y / z of the object centre), when known,
    /// places it off the axis (six DoF). With four DoF it starts on the axis, unless the last of
    /// `previous` was moved off it ([`Self::move_frame_to`]): then at that frame's offset.
    pub fn add_frame(&mut self, f: usize, previous: &[usize], offset: Option<[f64; 2]>) {
        let target = self.extrapolate(f, previous);
        // A predecessor moved off the axis (`move_frame_to`) passes its offset on.
        let inherited = previous.last().is_some_and(|&p| self.anchors[p].offset != [0.0; 2]);
        let keep = self.net.config.six_dof || inherited;
        self.place(f, &target, offset, keep);
    }

    /// Where frame f would be at constant velocity from `previous` (oldest first): the last step's
    /// turn, but no faster than `MAX_SPEEDUP` times the median step over `previous`, so that one bad
    /// step (a frame that slipped where it had no matches) is not carried on.
    fn extrapolate(&self, f: usize, previous: &[usize]) -> Isometry3<f64> {
        match previous {
            [] => Isometry3::from_parts(Translation3::new(0.0, 0.0, self.base[f]), UnitQuaternion::identity()),
            [last] => {
                let p = self.pose(*last);
                let d = p.translation.z * self.base[f] / self.base[*last];
                Isometry3::from_parts(Translation3::new(p.translation.x, p.translation.y, d), p.rotation)
            }
            [.., before, last] => {
                let (p1, p0) = (self.pose(*last), self.pose(*before));
                // Signed: frames may also join backwards in time (before the frame training started on).
                let gap = *last as f64 - *before as f64;
                let gap = if gap == 0.0 { 1.0 } else { gap };
                let steps = (f as f64 - *last as f64) / gap;
                let velocity = (p1.rotation * p0.rotation.inverse()).scaled_axis();
                let cap = MAX_SPEEDUP * self.median_step(previous) * gap.abs();
                let velocity = if velocity.norm() > cap { velocity * (cap / velocity.norm()) } else { velocity };
                let turn = UnitQuaternion::from_scaled_axis(velocity * steps.clamp(0.0, 4.0));
                let d = p1.translation.z * self.base[f] / self.base[*last];
                Isometry3::from_parts(Translation3::new(p1.translation.x, p1.translation.y, d), turn * p1.rotation)
            }
        }
    }

    /// Median rotation (radians) per frame index between consecutive frames of `frames`.
    pub fn median_step(&self, frames: &[usize]) -> f64 {
        let rotations: Vec<UnitQuaternion<f64>> = frames.iter().map(|&f| self.pose(f).rotation).collect();
        let mut steps: Vec<f64> = frames
            .windows(2)
            .zip(rotations.windows(2))
            .map(|(f, r)| r[0].angle_to(&r[1]) / (f[1] as f64 - f[0] as f64).abs().max(1.0))
            .collect();
        steps.sort_by(f64::total_cmp);
        steps.get(steps.len() / 2).copied().unwrap_or(0.0)
    }

    /// Adds frame f (or moves it, when already added) so that its pose starts at `target`: the
    /// anchor takes up the difference from what the network predicts. With four DoF only the
    /// target's rotation and depth count (the centre stays on the axis).
    pub fn add_frame_at(&mut self, f: usize, target: &Isometry3<f64>, offset: Option<[f64; 2]>) {
        self.place(f, target, offset, self.net.config.six_dof);
    }

    /// Moves frame f to `target` exactly, its centre's offset from the axis included even with four
    /// DoF, where the offset then stays fixed (the network does not learn it): for poses measured
    /// elsewhere (`pose_free::progressive_bundle`) that put the object centre beside the mask centre
    /// the virtual camera looks at.
    pub fn move_frame_to(&mut self, f: usize, target: &Isometry3<f64>) {
        self.place(f, target, None, true);
    }

    fn place(&mut self, f: usize, target: &Isometry3<f64>, offset: Option<[f64; 2]>, keep_offset: bool) {
        // Moving a pinned frame unpins it: the anchor holds its pose again.
        if let Some(pin) = self.pins.get_mut(f) {
            *pin = None;
        }
        let o = self.net.forward(f, &mut PoseScratch::default());
        let t = target.translation.vector;
        let offset = offset.unwrap_or([t.x / t.z, t.y / t.z]);
        self.anchors[f] = Anchor {
            rotation: UnitQuaternion::from_scaled_axis(vec3(o.rotation)).inverse() * target.rotation,
            log_distance: (t.z / (self.base[f] * f64::from(o.distance))).ln(),
            offset: if keep_offset {
                [offset[0] - f64::from(o.offset[0]), offset[1] - f64::from(o.offset[1])]
            } else {
                [0.0; 2]
            },
        };
        self.added[f] = true;
    }

    /// Applies one Adam step from per-frame gradients with respect to left pose corrections
    /// (omega, v), the layout of the trainer's reduced `pose_grad`.
    pub fn apply_gradients(&mut self, pose_grad: &[[f64; 6]], lr_factor: f32) {
        if self.frozen {
            return;
        }
        let mut grad = vec![0.0f32; self.net.params.len()];
        let mut s = PoseScratch::default();
        for (f, g) in pose_grad.iter().enumerate() {
            if !self.added[f] || self.is_pinned(f) || g.iter().all(|v| *v == 0.0) {
                continue;
            }
            let o = self.net.forward(f, &mut s);
            let (dr, dd, doff) = self.output_gradient(f, &o, g);
            self.net.backward(&s, dr, dd, doff, &mut grad);
        }
        self.adam.update(&mut self.net.params, &grad, self.lr * lr_factor);
    }

    /// Keeps frame f's pose where it is from now on (see `pins`).
    pub fn pin(&mut self, f: usize) {
        if !self.is_pinned(f) {
            let pose = self.pose(f);
            self.pins.resize(self.frames(), None);
            self.pins[f] = Some(pose);
        }
    }

    pub fn is_pinned(&self, f: usize) -> bool {
        self.pins.get(f).is_some_and(Option::is_some)
    }

    /// From d loss / d (omega, v) at frame f's pose to d loss / d the network's outputs.
    fn output_gradient(&self, f: usize, o: &VirtualPose, g: &[f64; 6]) -> ([f32; 3], f32, [f32; 2]) {
        let pose = self.compose(f, o);
        let t = pose.translation.vector;
        let (omega, v) = (Vector3::new(g[0], g[1], g[2]), Vector3::new(g[3], g[4], g[5]));
        // Turning R with t held: exp(w) T moves t too, so the translation part is taken back out.
        let d_turn = omega + v.cross(&t);
        let dr = left_jacobian(&vec3(o.rotation)).transpose() * d_turn;
        let d = t.z;
        let d_distance = v.dot(&(t / d)) * d / f64::from(o.distance);
        let d_offset = [d * v.x, d * v.y];
        (dr.map(|x| x as f32).into(), d_distance as f32, d_offset.map(|x| x as f32))
    }

    /// Angle (degrees) between the rotations of frames a and b.
    pub fn angle_between(&self, a: usize, b: usize) -> f64 {
        (self.pose(a).rotation.inverse() * self.pose(b).rotation).angle().to_degrees()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn left_jacobian_matches_finite_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for _ in 0..10 {
            let r = Vector3::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
            let j = left_jacobian(&r);
            for k in 0..3 {
                let h = 1e-6;
                let mut dr = Vector3::zeros();
                dr[k] = h;
                let left = UnitQuaternion::from_scaled_axis(r + dr) * UnitQuaternion::from_scaled_axis(r).inverse();
                let fd = left.scaled_axis() / h;
                assert!((fd - j.column(k)).norm() < 1e-4, "column {k}: {fd} vs {}", j.column(k));
            }
        }
    }

    /// d loss / d network parameters through the anchored pose, for L(T) = a . (R p) + b . t, against
    /// finite differences (with the 4-DoF and the 6-DoF network).
    #[test]
    fn pose_gradients_reach_the_network() {
        for six_dof in [false, true] {
            let config = PoseMlpConfig { frequencies: 6, sigma: 1.5, hidden: [8, 8], six_dof };
            let mut poses = MlpPoses::new(config, vec![2.0, 2.2, 2.5, 2.4], 1e-3, 7);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            for p in poses.net.params.iter_mut() {
                *p += 0.2 * rng.random_range(-1.0f32..1.0);
            }
            poses.add_frame(0, &[], Some([0.1, -0.05]));
            poses.add_frame(1, &[0], None);
            poses.add_frame(2, &[0, 1], None);
            let (a, b, p) = (Vector3::new(0.3, -0.7, 0.2), Vector3::new(0.5, 0.1, -0.4), Vector3::new(0.2, 0.5, -0.3));
            let loss = |poses: &MlpPoses| {
                let t = poses.pose(2);
                a.dot(&(t.rotation * p)) + b.dot(&t.translation.vector)
            };
            let t = poses.pose(2);
            let rp = t.rotation * p;
            let omega = rp.cross(&a) + t.translation.vector.cross(&b);
            let g = [omega.x, omega.y, omega.z, b.x, b.y, b.z];
            let mut s = PoseScratch::default();
            let o = poses.net.forward(2, &mut s);
            let (dr, dd, doff) = poses.output_gradient(2, &o, &g);
            let mut grad = vec![0.0f32; poses.net.params.len()];
            poses.net.backward(&s, dr, dd, doff, &mut grad);
            let eps = 1e-3;
            for k in (0..poses.net.params.len()).step_by(5) {
                let orig = poses.net.params[k];
                poses.net.params[k] = orig + eps;
                let lp = loss(&poses);
                poses.net.params[k] = orig - eps;
                let lm = loss(&poses);
                poses.net.params[k] = orig;
                let fd = (lp - lm) / (2.0 * f64::from(eps));
                let an = f64::from(grad[k]);
                assert!((fd - an).abs() < 2e-3 * (1.0 + fd.abs()), "six_dof {six_dof}, param {k}: fd {fd} vs {an}");
            }
        }
    }

    #[test]
    fn a_pinned_frame_keeps_its_pose_while_the_others_learn() {
        let mut poses = MlpPoses::new(PoseMlpConfig::default(), vec![2.0; 4], 1e-2, 3);
        poses.add_frame(0, &[], None);
        poses.add_frame(1, &[0], None);
        poses.add_frame(2, &[0, 1], None);
        poses.pin(1);
        let before: Vec<Isometry3<f64>> = (0..3).map(|f| poses.pose(f)).collect();
        // Every frame asks to turn: the shared network moves, frame 1 must not.
        let grad = vec![[0.3, -0.2, 0.1, 0.05, 0.0, -0.02]; 4];
        for _ in 0..5 {
            poses.apply_gradients(&grad, 1.0);
        }
        let moved = |f: usize| before[f].rotation.angle_to(&poses.pose(f).rotation);
        assert!(moved(0) > 1e-3 && moved(2) > 1e-3, "{} {}", moved(0), moved(2));
        assert!(moved(1) < 1e-9, "{}", moved(1));
        let shift = (before[1].translation.vector - poses.pose(1).translation.vector).norm();
        assert!(shift < 1e-9, "{shift}");
        assert!(poses.is_pinned(1) && !poses.is_pinned(2) && !poses.is_pinned(7));
    }

    #[test]
    fn a_frame_moved_to_a_measured_pose_keeps_its_offset_with_four_dof() {
        let mut poses = MlpPoses::new(PoseMlpConfig::default(), vec![2.0; 3], 1e-3, 2);
        poses.add_frame(0, &[], None);
        poses.add_frame(1, &[0], None);
        let target = Isometry3::from_parts(
            Translation3::new(0.03, -0.02, 2.1),
            UnitQuaternion::from_euler_angles(0.1, 0.2, -0.05),
        );
        // Placed as a new frame, four DoF put its centre back on the axis...
        poses.add_frame_at(1, &target, None);
        assert!(poses.pose(1).translation.x.abs() < 1e-9);
        // ...moved to a measured pose, it is exactly there, and stays there as the network learns
        // (but for what the network's own rotation and distance then do).
        poses.move_frame_to(1, &target);
        let there = poses.pose(1);
        assert!((there.translation.vector - target.translation.vector).norm() < 1e-9);
        assert!(there.rotation.angle_to(&target.rotation) < 1e-9);
        let before = poses.pose(1);
        poses.apply_gradients(&[[0.0; 6], [0.1, 0.0, 0.0, 0.0, 0.0, 0.01], [0.0; 6]], 1.0);
        let after = poses.pose(1);
        let (x, y) = (after.translation.x / after.translation.z, after.translation.y / after.translation.z);
        let (x0, y0) = (before.translation.x / before.translation.z, before.translation.y / before.translation.z);
        assert!((x - x0).abs() < 1e-9 && (y - y0).abs() < 1e-9, "the offset is not learned with four DoF");
        // The next frame starts beside it, at its offset, not back on the axis.
        poses.add_frame(2, &[0, 1], None);
        let next = poses.pose(2);
        let (x2, y2) = (next.translation.x / next.translation.z, next.translation.y / next.translation.z);
        assert!((x2 - x).abs() < 1e-9 && (y2 - y).abs() < 1e-9, "({x2}, {y2}) against ({x}, {y})");
    }

    #[test]
    fn a_new_frame_continues_at_constant_velocity() {
        let mut poses = MlpPoses::new(PoseMlpConfig::default(), vec![2.0; 5], 1e-3, 1);
        poses.add_frame(0, &[], None);
        poses.add_frame(1, &[0], None);
        // Pretend frame 1 turned 5 degrees about y: re-anchor it there.
        let turn = UnitQuaternion::from_euler_angles(0.0, 5f64.to_radians(), 0.0);
        poses.anchors[1].rotation = turn * poses.anchors[1].rotation;
        poses.add_frame(2, &[0, 1], None);
        assert!((poses.angle_between(1, 2) - 5.0).abs() < 1e-6);
        assert!((poses.angle_between(0, 2) - 10.0).abs() < 1e-6);
        assert!((poses.pose(2).translation.z - 2.0).abs() < 1e-9);
    }

    #[test]
    fn a_frame_joining_backwards_continues_the_motion_backwards() {
        let mut poses = MlpPoses::new(PoseMlpConfig::default(), vec![2.0; 6], 1e-3, 1);
        // Frames 3, 4, 5 trained, turning 5 degrees a frame about y; frame 2 joins from them.
        poses.add_frame(3, &[], None);
        for f in [4, 5] {
            let turn = UnitQuaternion::from_euler_angles(0.0, 5f64.to_radians(), 0.0);
            let before = poses.pose(f - 1);
            poses.add_frame_at(f, &Isometry3::from_parts(before.translation, turn * before.rotation), None);
        }
        poses.add_frame(2, &[5, 4, 3], None);
        assert!((poses.angle_between(2, 3) - 5.0).abs() < 1e-6, "{}", poses.angle_between(2, 3));
        assert!((poses.angle_between(2, 4) - 10.0).abs() < 1e-6);
    }

    #[test]
    fn one_fast_step_is_not_carried_on() {
        let mut poses = MlpPoses::new(PoseMlpConfig::default(), vec![2.0; 6], 1e-3, 1);
        poses.add_frame(0, &[], None);
        // Steps of 4, 4, 4 degrees about y, then one of 30.
        for (f, step) in [(1, 4.0), (2, 4.0), (3, 4.0), (4, 30.0f64)] {
            let turn = UnitQuaternion::from_euler_angles(0.0, step.to_radians(), 0.0);
            let before = poses.pose(f - 1);
            poses.add_frame_at(f, &Isometry3::from_parts(before.translation, turn * before.rotation), None);
        }
        assert!((poses.angle_between(3, 4) - 30.0).abs() < 1e-6);
        poses.add_frame(5, &[0, 1, 2, 3, 4], None);
        // The median step is 4 degrees: at most 1.5 times that, in the last step's direction.
        assert!((poses.angle_between(4, 5) - 6.0).abs() < 1e-6, "{}", poses.angle_between(4, 5));
        assert!((poses.angle_between(3, 5) - 36.0).abs() < 1e-6);
    }
}
