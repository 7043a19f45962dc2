//! A CPU rasteriser for textured triangle meshes: z-buffer, perspective-correct interpolation, and
//! deferred shading (each pixel is shaded once, for the triangle that won the depth test).

use crate::camera::Intrinsics;
use crate::mesh::TriMesh;
use nalgebra::{Isometry3, Point3, Vector3};

/// What the rasteriser leaves per pixel: the nearest triangle and its perspective-correct barycentrics.
#[derive(Debug, Clone)]
pub struct GBuffer {
    pub width: u32,
    pub height: u32,
    /// Camera-frame depth (z) of the nearest surface, `f32::INFINITY` where there is none.
    pub depth: Vec<f32>,
    /// Triangle index, `u32::MAX` where there is none.
    pub triangle: Vec<u32>,
    /// Perspective-correct barycentric weights of vertices 1 and 2 (vertex 0 gets 1 - b1 - b2).
    pub bary: Vec<[f32; 2]>,
}

const NEAR: f64 = 0.01;

/// Rasterises `mesh` seen through `object_to_camera` with pinhole intrinsics `k`.
pub fn rasterise(mesh: &TriMesh, object_to_camera: &Isometry3<f64>, k: &Intrinsics) -> GBuffer {
    let (w, h) = (k.width, k.height);
    let n = (w * h) as usize;
    let mut g = GBuffer {
        width: w,
        height: h,
        depth: vec![f32::INFINITY; n],
        triangle: vec![u32::MAX; n],
        bary: vec![[0.0; 2]; n],
    };
    let cam: Vec<Point3<f64>> = mesh.positions.iter().map(|p| object_to_camera.transform_point(p)).collect();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let v = tri.map(|i| cam[i as usize]);
        if v.iter().any(|p| p.z < NEAR) {
            continue; // scans keep the object well in front of the camera; no clipping needed
        }
        let s = v.map(|p| (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy));
        let area = edge(s[0], s[1], s[2]);
        if area.abs() < 1e-12 {
            continue;
        }
        let min_x = s.iter().map(|p| p.0).fold(f64::INFINITY, f64::min).floor().max(0.0) as u32;
        let max_x = s.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max).ceil().min(f64::from(w) - 1.0);
        let min_y = s.iter().map(|p| p.1).fold(f64::INFINITY, f64::min).floor().max(0.0) as u32;
        let max_y = s.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max).ceil().min(f64::from(h) - 1.0);
        if max_x < 0.0 || max_y < 0.0 {
            continue;
        }
        let inv_z = v.map(|p| 1.0 / p.z);
        for y in min_y..=max_y as u32 {
            for x in min_x..=max_x as u32 {
                let p = (f64::from(x), f64::from(y));
                // Screen-space barycentrics, sign-normalised so both windings rasterise.
                let w0 = edge(s[1], s[2], p) / area;
                let w1 = edge(s[2], s[0], p) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let iz = w0 * inv_z[0] + w1 * inv_z[1] + w2 * inv_z[2];
                let z = 1.0 / iz;
                let idx = (y * w + x) as usize;
                if (z as f32) < g.depth[idx] {
                    g.depth[idx] = z as f32;
                    g.triangle[idx] = t as u32;
                    g.bary[idx] = [(w1 * inv_z[1] * z) as f32, (w2 * inv_z[2] * z) as f32];
                }
            }
        }
    }
    g
}

/// Whether camera-frame point `x` is not hidden in the z-buffer `depth` (from `rasterise` with `k`):
/// no further behind the nearest surface at its pixel than `tolerance` times its depth. The z-buffer is
/// a pinhole one, so a distorted camera's point is looked up where the undistorted projection falls.
pub fn unoccluded(depth: &[f32], k: &Intrinsics, x: &Point3<f64>, tolerance: f64) -> bool {
    if x.z <= NEAR {
        return false;
    }
    let (ux, uy) = ((k.fx * x.x / x.z + k.cx).round(), (k.fy * x.y / x.z + k.cy).round());
    if ux < 0.0 || uy < 0.0 || ux >= f64::from(k.width) || uy >= f64::from(k.height) {
        return false;
    }
    let z = f64::from(depth[(uy as u32 * k.width + ux as u32) as usize]);
    x.z <= z * (1.0 + tolerance)
}

fn edge(a: (f64, f64), b: (f64, f64), p: (f64, f64)) -> f64 {
    (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0)
}

/// Shades a rasterised pixel: albedo from the texture (or vertex colours, or grey), Lambert + a weak
/// specular lobe from a light at the camera.
pub fn shade(
    mesh: &TriMesh,
    normals: &[Vector3<f64>],
    rotation: &nalgebra::UnitQuaternion<f64>,
    t: u32,
    b: [f32; 2],
    view: &Vector3<f64>,
) -> [f32; 3] {
    let tri = mesh.triangles[t as usize];
    let weights = [1.0 - b[0] - b[1], b[0], b[1]];
    let albedo = match (&mesh.texture, &mesh.uvs, &mesh.colors) {
        (Some(tex), Some(uvs), _) => {
            let (mut u, mut v) = (0.0, 0.0);
            for (i, wgt) in tri.iter().zip(weights) {
                u += uvs[*i as usize][0] * wgt;
                v += uvs[*i as usize][1] * wgt;
            }
            super::texture::sample_bilinear(tex, u.rem_euclid(1.0), v.rem_euclid(1.0))
        }
        (_, _, Some(colors)) => {
            let mut c = [0.0; 3];
            for (i, wgt) in tri.iter().zip(weights) {
                for k in 0..3 {
                    c[k] += f32::from(colors[*i as usize][k]) / 255.0 * wgt;
                }
            }
            c
        }
        _ => [0.7, 0.7, 0.7],
    };
    let mut n = Vector3::zeros();
    for (i, wgt) in tri.iter().zip(weights) {
        n += normals[*i as usize] * f64::from(wgt);
    }
    let n = rotation * n.normalize();
    lit(albedo, &n, view)
}

/// Headlight shading: `view` is the unit direction from the camera to the point.
pub fn lit(albedo: [f32; 3], normal: &Vector3<f64>, view: &Vector3<f64>) -> [f32; 3] {
    let cos = normal.dot(view).abs() as f32; // |.| tolerates inconsistent winding
    let diffuse = 0.3 + 0.7 * cos;
    let specular = 0.12 * cos.powi(40);
    albedo.map(|a| (a * diffuse + specular).min(1.0))
}
