//! Metric scale for a monocular result: one known length (the object's longest side, or the distance
//! between two points picked on the mesh) fixes the global scale of the mesh and the poses.

use crate::mesh::{LengthUnit, TriMesh};
use nalgebra::{Isometry3, Point3};
use thiserror::Error;

/// The length the user knows, in millimetres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObjectSize {
    /// The longest side of the mesh's axis-aligned bounding box.
    LongestSide { mm: f64 },
    /// The distance between two points given in the mesh's own coordinates.
    Between { a: Point3<f64>, b: Point3<f64>, mm: f64 },
}

#[derive(Debug, Error, PartialEq)]
pub enum ScaleError {
    #[error("the object size must be a positive number of millimetres, got {0}")]
    NotPositive(f64),
    #[error("the mesh has no extent to scale")]
    EmptyMesh,
    #[error("the two points are {0:e} apart in the mesh: pick two distinct points")]
    CoincidentPoints(f64),
}

/// The factor that takes the mesh's coordinates to metres.
pub fn scale_to_metres(mesh: &TriMesh, size: &ObjectSize) -> Result<f64, ScaleError> {
    let (mm, current) = match size {
        ObjectSize::LongestSide { mm } => {
            if mesh.positions.is_empty() {
                return Err(ScaleError::EmptyMesh);
            }
            let (lo, hi) = mesh.bounds();
            (*mm, (hi - lo).amax())
        }
        ObjectSize::Between { a, b, mm } => {
            let d = (b - a).norm();
            if d <= 1e-12 || !d.is_finite() {
                return Err(ScaleError::CoincidentPoints(d));
            }
            (*mm, d)
        }
    };
    if !(mm > 0.0 && mm.is_finite()) {
        return Err(ScaleError::NotPositive(mm));
    }
    if !(current > 0.0 && current.is_finite()) {
        return Err(ScaleError::EmptyMesh);
    }
    Ok(mm / 1000.0 / current)
}

/// Scales object coordinates by `s`: the mesh's vertices and the poses' translations (x_cam = R x + t
/// scales as a whole, so t does too). The result is in metres.
pub fn apply_scale(s: f64, mesh: &mut TriMesh, poses: &mut [Option<Isometry3<f64>>]) {
    for p in &mut mesh.positions {
        p.coords *= s;
    }
    mesh.unit = Some(LengthUnit::Metre);
    for pose in poses.iter_mut().flatten() {
        pose.translation.vector *= s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::cube;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn the_longest_side_becomes_the_given_size_and_projections_are_unchanged() {
        let mut mesh = cube().transformed(|p| Point3::new(p.x * 3.0, p.y, p.z * 2.0)); // 3 x 1 x 2 units
        let s = scale_to_metres(&mesh, &ObjectSize::LongestSide { mm: 150.0 }).expect("scale");
        assert!((s - 0.05).abs() < 1e-12);
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 4.0),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.4),
        );
        let before: Vec<_> = mesh.positions.iter().map(|p| pose.transform_point(p)).collect();
        let mut poses = vec![Some(pose), None];
        apply_scale(s, &mut mesh, &mut poses);
        let (lo, hi) = mesh.bounds();
        assert!(((hi - lo).amax() - 0.15).abs() < 1e-12);
        assert_eq!(mesh.unit, Some(LengthUnit::Metre));
        let scaled = poses[0].expect("pose");
        for (p, b) in mesh.positions.iter().zip(before) {
            let q = scaled.transform_point(p);
            // Same image point: the camera-frame point only scales.
            assert!((q.x / q.z - b.x / b.z).abs() < 1e-12 && (q.y / q.z - b.y / b.z).abs() < 1e-12);
        }
        assert!(poses[1].is_none());
    }

    #[test]
    fn two_points_set_the_scale_and_bad_sizes_are_refused() {
        let mesh = cube();
        let between = ObjectSize::Between { a: Point3::new(0.0, 0.0, 0.0), b: Point3::new(0.0, 2.0, 0.0), mm: 10.0 };
        assert!((scale_to_metres(&mesh, &between).expect("scale") - 0.005).abs() < 1e-12);
        let same = ObjectSize::Between { a: Point3::origin(), b: Point3::origin(), mm: 10.0 };
        assert!(matches!(scale_to_metres(&mesh, &same), Err(ScaleError::CoincidentPoints(_))));
        assert_eq!(scale_to_metres(&mesh, &ObjectSize::LongestSide { mm: -3.0 }), Err(ScaleError::NotPositive(-3.0)));
        assert_eq!(
            scale_to_metres(&TriMesh::default(), &ObjectSize::LongestSide { mm: 3.0 }),
            Err(ScaleError::EmptyMesh)
        );
    }
}
