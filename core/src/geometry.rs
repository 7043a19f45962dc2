//! Rigid and similarity transforms on nalgebra, and Umeyama alignment.

use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Similarity3, Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

/// Why a 4x4 matrix is not a rigid motion.
#[derive(Debug, Error, PartialEq)]
pub enum RigidError {
    #[error("contains a non-finite value (NaN or infinity)")]
    NonFinite,
    #[error("last row is {found:?}, expected [0, 0, 0, 1]")]
    BadLastRow { found: [f64; 4] },
    #[error("rotation part is not orthonormal (|R^T R - I| = {deviation:.2e}, tolerance {tolerance:.0e})")]
    NotOrthonormal { deviation: f64, tolerance: f64 },
    #[error("rotation part is a reflection (det = {det:.4})")]
    Reflection { det: f64 },
}

/// Tolerance on |R^T R - I| (Frobenius) for poses read from files written with ~6-7 significant digits.
pub const RIGID_TOLERANCE: f64 = 1e-4;

/// Converts a 4x4 matrix into a rigid motion, checking that it is one. The rotation is re-orthonormalised
/// so that small rounding in files does not accumulate.
pub fn isometry_from_matrix(m: &Matrix4<f64>) -> Result<Isometry3<f64>, RigidError> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(RigidError::NonFinite);
    }
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last[0].abs() > 1e-9 || last[1].abs() > 1e-9 || last[2].abs() > 1e-9 || (last[3] - 1.0).abs() > 1e-9 {
        return Err(RigidError::BadLastRow { found: last });
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let deviation = (r.transpose() * r - Matrix3::identity()).norm();
    if deviation > RIGID_TOLERANCE {
        return Err(RigidError::NotOrthonormal { deviation, tolerance: RIGID_TOLERANCE });
    }
    let det = r.determinant();
    if det < 0.0 {
        return Err(RigidError::Reflection { det });
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let translation = Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Isometry3::from_parts(translation, rotation))
}

/// The 4x4 row-major rows of a rigid motion, as the scan format stores them.
pub fn isometry_to_rows(iso: &Isometry3<f64>) -> [[f64; 4]; 4] {
    matrix_to_rows(&iso.to_homogeneous())
}

pub fn matrix_to_rows(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    let mut rows = [[0.0; 4]; 4];
    for (i, row) in rows.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = m[(i, j)];
        }
    }
    rows
}

pub fn matrix_from_rows(rows: &[[f64; 4]; 4]) -> Matrix4<f64> {
    Matrix4::from_fn(|i, j| rows[i][j])
}

/// The camera centre expressed in the object frame, for an object-to-camera pose.
pub fn camera_centre_in_object(object_to_camera: &Isometry3<f64>) -> Point3<f64> {
    object_to_camera.inverse_transform_point(&Point3::origin())
}

/// Angle of a rotation in degrees, in [0, 180].
pub fn rotation_angle_deg(r: &UnitQuaternion<f64>) -> f64 {
    r.angle().to_degrees()
}

/// Applies a similarity to a camera-to-world pose: the rotation turns, the position is mapped by the
/// similarity (scale applies to positions only, a camera stays a rigid frame).
pub fn similarity_on_pose(s: &Similarity3<f64>, camera_to_world: &Isometry3<f64>) -> Isometry3<f64> {
    let rotation = s.isometry.rotation * camera_to_world.rotation;
    let position = s.transform_point(&Point3::from(camera_to_world.translation.vector));
    Isometry3::from_parts(Translation3::from(position.coords), rotation)
}

/// Least-squares similarity (or rigid motion when `with_scale` is false) mapping `src` onto `dst`
/// (Umeyama 1991). `None` with fewer than three points or a degenerate (collinear) configuration.
pub fn umeyama(src: &[Point3<f64>], dst: &[Point3<f64>], with_scale: bool) -> Option<Similarity3<f64>> {
    let n = src.len();
    if n < 3 || dst.len() != n {
        return None;
    }
    let inv_n = 1.0 / n as f64;
    let mu_s = src.iter().fold(Vector3::zeros(), |a, p| a + p.coords) * inv_n;
    let mu_d = dst.iter().fold(Vector3::zeros(), |a, p| a + p.coords) * inv_n;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, d) in src.iter().zip(dst) {
        let ds = s.coords - mu_s;
        let dd = d.coords - mu_d;
        cov += dd * ds.transpose();
        var_s += ds.norm_squared();
    }
    cov *= inv_n;
    var_s *= inv_n;
    if var_s < 1e-30 {
        return None;
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut signs = Vector3::new(1.0, 1.0, 1.0);
    if (u.determinant() * v_t.determinant()) < 0.0 {
        signs[2] = -1.0;
    }
    // Rank check: a collinear configuration leaves the rotation about the line undetermined.
    let sv = svd.singular_values;
    if sv[1] <= 1e-12 * sv[0].max(1e-300) {
        return None;
    }
    let r = u * Matrix3::from_diagonal(&signs) * v_t;
    let scale = if with_scale { sv.dot(&signs) / var_s } else { 1.0 };
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = mu_d - scale * (rotation * mu_s);
    Some(Similarity3::from_parts(Translation3::from(t), rotation, scale))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_points(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| Point3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)))
            .collect()
    }

    #[test]
    fn umeyama_recovers_a_similarity() {
        let src = random_points(50, 3);
        let truth = Similarity3::from_parts(
            Translation3::new(0.3, -1.2, 2.0),
            UnitQuaternion::from_euler_angles(0.4, -1.1, 2.5),
            3.7,
        );
        let dst: Vec<_> = src.iter().map(|p| truth.transform_point(p)).collect();
        let est = umeyama(&src, &dst, true).expect("well conditioned");
        assert!((est.scaling() - 3.7).abs() < 1e-10);
        assert!(est.isometry.rotation.angle_to(&truth.isometry.rotation) < 1e-10);
        assert!((est.isometry.translation.vector - truth.isometry.translation.vector).norm() < 1e-10);
        let rigid = umeyama(&src, &dst, false).expect("well conditioned");
        assert_eq!(rigid.scaling(), 1.0);
    }

    #[test]
    fn umeyama_rejects_degenerate_input() {
        let line: Vec<_> = (0..10).map(|i| Point3::new(f64::from(i), 0.0, 0.0)).collect();
        assert!(umeyama(&line, &line, true).is_none());
        assert!(umeyama(&line[..2], &line[..2], true).is_none());
    }

    #[test]
    fn rigid_check_names_the_problem() {
        let mut m = Matrix4::identity();
        assert!(isometry_from_matrix(&m).is_ok());
        m[(0, 0)] = 2.0;
        assert!(matches!(isometry_from_matrix(&m), Err(RigidError::NotOrthonormal { .. })));
        let mut m = Matrix4::identity();
        m[(2, 2)] = -1.0;
        assert!(matches!(isometry_from_matrix(&m), Err(RigidError::Reflection { .. })));
        let mut m = Matrix4::identity();
        m[(1, 3)] = f64::NAN;
        assert_eq!(isometry_from_matrix(&m), Err(RigidError::NonFinite));
        let mut m = Matrix4::identity();
        m[(3, 0)] = 0.5;
        assert!(matches!(isometry_from_matrix(&m), Err(RigidError::BadLastRow { .. })));
    }

    #[test]
    fn rows_round_trip_and_camera_centre() {
        let iso =
            Isometry3::from_parts(Translation3::new(0.1, 0.2, 0.6), UnitQuaternion::from_euler_angles(0.1, 0.7, -0.3));
        let back = isometry_from_matrix(&matrix_from_rows(&isometry_to_rows(&iso))).expect("rigid");
        assert!((back.to_homogeneous() - iso.to_homogeneous()).norm() < 1e-12);
        let c = camera_centre_in_object(&iso);
        assert!((iso.transform_point(&c).coords).norm() < 1e-12);
    }
}
