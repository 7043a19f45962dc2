//! Finger-like occluders: a hand made of capsules (phalanges, palm, forearm) that holds the object,
//! moves with it, and re-grasps from the other end halfway through the sequence.

use super::motion::orthonormal_pair;
use crate::mesh::TriMesh;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::Rng;
use std::f64::consts::TAU;

/// A capsule: all points within `radius` of the segment a-b.
#[derive(Debug, Clone, Copy)]
pub struct Capsule {
    pub a: Point3<f64>,
    pub b: Point3<f64>,
    pub radius: f64,
}

impl Capsule {
    pub fn transformed(&self, iso: &Isometry3<f64>) -> Self {
        Self { a: iso.transform_point(&self.a), b: iso.transform_point(&self.b), radius: self.radius }
    }

    /// Nearest hit of a ray from the origin along unit `d`: (distance along the ray, outward normal).
    pub fn intersect(&self, d: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
        let ba = self.b - self.a;
        let oa = -self.a.coords; // ray origin (0) minus a
        let baba = ba.dot(&ba);
        let bard = ba.dot(d);
        let baoa = ba.dot(&oa);
        let rdoa = d.dot(&oa);
        let oaoa = oa.dot(&oa);
        let r2 = self.radius * self.radius;
        // Cylinder body (Inigo Quilez's capsule intersection).
        let a = baba - bard * bard;
        let b = baba * rdoa - baoa * bard;
        let c = baba * oaoa - baoa * baoa - r2 * baba;
        let h = b * b - a * c;
        if h < 0.0 {
            return None;
        }
        if a.abs() > 1e-12 {
            let t = (-b - h.sqrt()) / a;
            let y = baoa + t * bard;
            if y > 0.0 && y < baba && t > 0.0 {
                let p = d * t;
                let along = ((p - self.a.coords).dot(&ba) / baba).clamp(0.0, 1.0);
                let axis_point = self.a.coords + ba * along;
                return Some((t, (p - axis_point).normalize()));
            }
        }
        // End caps.
        let cap = if baoa + (-b - h.max(0.0).sqrt()) / a.max(1e-12) * bard <= 0.0 { self.a } else { self.b };
        let oc = -cap.coords;
        let bb = d.dot(&oc);
        let cc = oc.dot(&oc) - r2;
        let hh = bb * bb - cc;
        if hh < 0.0 {
            return None;
        }
        let t = -bb - hh.sqrt();
        (t > 0.0).then(|| {
            let p = d * t;
            (t, (p - cap.coords).normalize())
        })
    }

    /// Axis-aligned bounds (min, max).
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let r = Vector3::repeat(self.radius);
        (self.a.inf(&self.b) - r, self.a.sup(&self.b) + r)
    }
}

/// A grasp: capsules in the object (mesh) frame.
#[derive(Debug, Clone)]
pub struct Hand {
    pub capsules: Vec<Capsule>,
    pub skin: [f32; 3],
}

impl Hand {
    /// A hand holding the object near the end of `axis` (object frame) with four fingers and a thumb
    /// wrapped around it, the palm beyond the end and the forearm leaving along the axis.
    pub fn grasp(mesh: &TriMesh, centre: &Point3<f64>, radius: f64, axis: &Vector3<f64>, rng: &mut impl Rng) -> Self {
        let axis = axis.normalize();
        let samples = mesh.sample_surface(4000, rng);
        // Extent of the object along the axis: the grasp sits on the last 30 % towards +axis.
        let heights: Vec<f64> = samples.iter().map(|p| (p - centre).dot(&axis)).collect();
        let top = heights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let finger_r = (0.085 * radius).clamp(0.006, 0.011);
        let palm = centre + axis * (top + 2.5 * finger_r);
        let (e1, e2) = orthonormal_pair(&axis);
        let offset = rng.random_range(0.0..TAU);
        let mut capsules = Vec::new();
        for (k, azimuth) in [0.0, 0.55, 1.1, 1.65, 3.6_f64].iter().enumerate() {
            let angle = offset + azimuth;
            let dir = e1 * angle.cos() + e2 * angle.sin();
            // Contact: the surface sample furthest out in that direction within the gripped band.
            let band = top - (0.15 + 0.12 * (k % 2) as f64) * 2.0 * radius;
            let contact = samples
                .iter()
                .zip(&heights)
                .filter(|&(_, &h)| h > band && h < top)
                .max_by(|a, b| (a.0 - centre).dot(&dir).total_cmp(&(b.0 - centre).dot(&dir)))
                .map(|(p, _)| *p)
                .unwrap_or(palm);
            let tip = contact + dir * finger_r;
            let knuckle = palm + dir * (0.9 * radius.min(0.05));
            let middle = Point3::from((tip.coords + knuckle.coords) * 0.5 + dir * (1.5 * finger_r) + axis * finger_r);
            capsules.push(Capsule { a: tip, b: middle, radius: finger_r });
            capsules.push(Capsule { a: middle, b: knuckle, radius: finger_r * 1.05 });
        }
        capsules.push(Capsule { a: palm, b: palm + axis * 0.04, radius: 0.035 });
        capsules.push(Capsule { a: palm + axis * 0.04, b: palm + axis * 0.16, radius: 0.028 });
        let skin = [rng.random_range(0.75..0.92), rng.random_range(0.55..0.68), rng.random_range(0.45..0.55)];
        Self { capsules, skin }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsule_hits_body_and_caps() {
        let c = Capsule { a: Point3::new(-0.1, 0.0, 1.0), b: Point3::new(0.1, 0.0, 1.0), radius: 0.05 };
        let (t, n) = c.intersect(&Vector3::z()).expect("hits the body");
        assert!((t - 0.95).abs() < 1e-12 && (n + Vector3::z()).norm() < 1e-9);
        let d = Vector3::new(0.12, 0.0, 1.0).normalize();
        let (t, n) = c.intersect(&d).expect("hits the cap");
        let p = d * t;
        assert!(((p - c.b.coords).norm() - 0.05).abs() < 1e-9 && n.norm() > 0.99);
        assert!(c.intersect(&Vector3::new(0.3, 0.0, 1.0).normalize()).is_none());
    }
}
