//! Triangle meshes: the in-memory form, surface sampling, and reading/writing OBJ, PLY and glTF/GLB.

pub mod atlas;
pub mod bake;
pub mod extract;
mod glb;
mod gltf_io;
mod obj_io;
mod ply_io;

use nalgebra::{Point3, Vector3};
use rand::Rng;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;

pub use glb::write_glb;
pub use obj_io::write_obj;
pub use ply_io::write_ply;

/// Why a mesh file could not be read or written.
#[derive(Debug, Error)]
pub enum MeshError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: cannot parse mesh: {reason}", path.display())]
    Parse { path: PathBuf, reason: String },
    #[error("{}: the mesh has no triangles", path.display())]
    Empty { path: PathBuf },
    #[error("{}: triangle {triangle} uses vertex {index}, but there are only {count} vertices", path.display())]
    IndexOutOfRange { path: PathBuf, triangle: usize, index: u64, count: usize },
    #[error("{}: vertex {vertex} has a non-finite coordinate", path.display())]
    NonFinite { path: PathBuf, vertex: usize },
    #[error("{}: unsupported mesh format (use .obj, .ply, .gltf or .glb)", path.display())]
    UnsupportedFormat { path: PathBuf },
    #[error("{}: cannot read texture {}: {reason}", path.display(), texture.display())]
    Texture { path: PathBuf, texture: PathBuf, reason: String },
}

/// The length unit of a result's coordinates, stated in its files' metadata. A monocular reconstruction
/// without a known object size has an arbitrary scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LengthUnit {
    Metre,
    Arbitrary,
}

impl LengthUnit {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Metre => "metre",
            Self::Arbitrary => "arbitrary",
        }
    }
}

/// An RGB texture shared between meshes (cheap to clone).
pub type Texture = Arc<image::RgbImage>;

/// An indexed triangle mesh with optional per-vertex texture coordinates, colours and a texture.
///
/// Texture coordinates follow glTF: (0, 0) is the top-left corner of the image, v grows downwards.
#[derive(Debug, Clone, Default)]
pub struct TriMesh {
    pub positions: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
    pub uvs: Option<Vec<[f32; 2]>>,
    pub colors: Option<Vec<[u8; 3]>>,
    pub texture: Option<Texture>,
    /// Written into the files' metadata when set (GLB asset extras, PLY/OBJ comments).
    pub unit: Option<LengthUnit>,
}

impl TriMesh {
    /// Reads a mesh by extension: `.obj` (+ `.mtl` + texture), `.ply`, `.gltf`/`.glb`.
    pub fn load(path: &Path) -> Result<Self, MeshError> {
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        let mesh = match ext.as_deref() {
            Some("obj") => obj_io::read_obj(path)?,
            Some("ply") => ply_io::read_ply(path)?,
            Some("gltf" | "glb") => gltf_io::read_gltf(path)?,
            _ => return Err(MeshError::UnsupportedFormat { path: path.to_path_buf() }),
        };
        mesh.validate(path)?;
        Ok(mesh)
    }

    /// Checks indices and coordinates so that later stages can index without bounds errors.
    pub fn validate(&self, path: &Path) -> Result<(), MeshError> {
        if self.triangles.is_empty() {
            return Err(MeshError::Empty { path: path.to_path_buf() });
        }
        append_triangles(path, &mut Vec::new(), self.triangles.as_flattened(), 0, self.positions.len())?;
        if let Some(vertex) = self.positions.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(MeshError::NonFinite { path: path.to_path_buf(), vertex });
        }
        Ok(())
    }

    /// Writes by extension: `.ply` (binary), `.obj` or `.glb`.
    pub fn save(&self, path: &Path) -> Result<(), MeshError> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("ply") => write_ply(self, path),
            Some("obj") => write_obj(self, path),
            Some("glb") => write_glb(self, path),
            _ => Err(MeshError::UnsupportedFormat { path: path.to_path_buf() }),
        }
    }

    /// The geometry alone (no colours, uvs or texture).
    pub fn geometry(&self) -> Self {
        Self { positions: self.positions.clone(), triangles: self.triangles.clone(), ..Self::default() }
    }

    pub fn triangle(&self, t: usize) -> [Point3<f64>; 3] {
        let [a, b, c] = self.triangles[t];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// Axis-aligned bounding box (min, max).
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        for p in &self.positions {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }

    pub fn area(&self) -> f64 {
        (0..self.triangles.len()).map(|t| triangle_area(&self.triangle(t))).sum()
    }

    /// Area-weighted vertex normals (zero for isolated vertices).
    pub fn vertex_normals(&self) -> Vec<Vector3<f64>> {
        let mut normals = vec![Vector3::zeros(); self.positions.len()];
        for tri in &self.triangles {
            let [a, b, c] = tri.map(|i| self.positions[i as usize]);
            let n = (b - a).cross(&(c - a)); // length = 2 * area: area weighting for free
            for &i in tri {
                normals[i as usize] += n;
            }
        }
        for n in &mut normals {
            let len = n.norm();
            if len > 0.0 {
                *n /= len;
            }
        }
        normals
    }

    /// Applies a point transform to every vertex.
    pub fn transformed(&self, f: impl Fn(&Point3<f64>) -> Point3<f64>) -> Self {
        Self { positions: self.positions.iter().map(f).collect(), ..self.clone() }
    }

    /// `n` points uniformly distributed over the surface (area-weighted triangle choice, uniform
    /// barycentric sampling), deterministic for a given RNG.
    pub fn sample_surface(&self, n: usize, rng: &mut impl Rng) -> Vec<Point3<f64>> {
        let mut cumulative = Vec::with_capacity(self.triangles.len());
        let mut total = 0.0;
        for t in 0..self.triangles.len() {
            total += triangle_area(&self.triangle(t));
            cumulative.push(total);
        }
        if total <= 0.0 {
            return Vec::new();
        }
        (0..n)
            .map(|_| {
                let target = rng.random::<f64>() * total;
                let t = cumulative.partition_point(|&c| c < target).min(cumulative.len() - 1);
                let [a, b, c] = self.triangle(t);
                let (mut u, mut v) = (rng.random::<f64>(), rng.random::<f64>());
                if u + v > 1.0 {
                    u = 1.0 - u;
                    v = 1.0 - v;
                }
                a + (b - a) * u + (c - a) * v
            })
            .collect()
    }
}

/// Appends the triangles of flat `indices` (local to a part with `count` vertices) shifted by `base`,
/// rejecting any index beyond the part.
fn append_triangles(
    path: &Path,
    out: &mut Vec<[u32; 3]>,
    indices: &[u32],
    base: u32,
    count: usize,
) -> Result<(), MeshError> {
    for (t, tri) in indices.chunks_exact(3).enumerate() {
        if let Some(&index) = tri.iter().find(|&&i| i as usize >= count) {
            return Err(MeshError::IndexOutOfRange {
                path: path.to_path_buf(),
                triangle: t,
                index: u64::from(index),
                count,
            });
        }
        out.push([base + tri[0], base + tri[1], base + tri[2]]);
    }
    Ok(())
}

pub fn triangle_area(tri: &[Point3<f64>; 3]) -> f64 {
    0.5 * (tri[1] - tri[0]).cross(&(tri[2] - tri[0])).norm()
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> MeshError + '_ {
    move |source| MeshError::Io { path: path.to_path_buf(), source }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A unit cube (side 1, centred at the origin) with outward-facing triangles.
    pub(crate) fn cube() -> TriMesh {
        let positions = (0..8)
            .map(|i| Point3::new(f64::from(i & 1) - 0.5, f64::from((i >> 1) & 1) - 0.5, f64::from((i >> 2) & 1) - 0.5))
            .collect();
        let triangles = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6], // z = -0.5, z = +0.5
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7], // y = -0.5, y = +0.5
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5], // x = -0.5, x = +0.5
        ];
        TriMesh { positions, triangles, ..TriMesh::default() }
    }

    #[test]
    fn cube_area_normals_and_samples() {
        let cube = cube();
        assert!((cube.area() - 6.0).abs() < 1e-12);
        for (p, n) in cube.positions.iter().zip(cube.vertex_normals()) {
            assert!(n.dot(&p.coords) > 0.0, "normals point outwards");
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let samples = cube.sample_surface(6000, &mut rng);
        // Every sample lies on a face; each face gets about a sixth of them.
        let on_top = samples.iter().filter(|p| (p.z - 0.5).abs() < 1e-12).count();
        assert!(samples.iter().all(|p| p.coords.amax() > 0.5 - 1e-12 && p.coords.amax() < 0.5 + 1e-12));
        assert!((800..1200).contains(&on_top), "{on_top}");
    }

    #[test]
    fn ply_and_obj_round_trip() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut mesh = cube();
        mesh.colors = Some((0..8).map(|i| [i * 30, 255 - i * 30, 7]).collect());
        for name in ["m.ply", "m.obj", "m.glb"] {
            let path = dir.path().join(name);
            mesh.save(&path).expect("write");
            let back = TriMesh::load(&path).expect("read");
            // Readers may renumber vertices (tobj does): compare triangle corners and their colours.
            assert_eq!(back.triangles.len(), mesh.triangles.len(), "{name}");
            let (back_colors, colors) =
                (back.colors.as_ref().expect("colours"), mesh.colors.as_ref().expect("colours"));
            for (tb, tm) in back.triangles.iter().zip(&mesh.triangles) {
                for (&ib, &im) in tb.iter().zip(tm) {
                    assert!((back.positions[ib as usize] - mesh.positions[im as usize]).norm() < 1e-6, "{name}");
                    assert_eq!(back_colors[ib as usize], colors[im as usize], "{name}");
                }
            }
        }
    }

    #[test]
    fn textured_obj_and_glb_round_trip() {
        let dir = tempfile::tempdir().expect("tempdir");
        let atlas = atlas::unwrap(&cube(), 64, 2).expect("atlas");
        let mesh = bake::bake(&atlas, 2, || (), |_, p, _| [(p.x + 0.5) as f32, (p.y + 0.5) as f32, 0.25]);
        for name in ["t.obj", "t.glb"] {
            let path = dir.path().join(name);
            mesh.save(&path).expect("write");
            let back = TriMesh::load(&path).expect("read");
            let (uvs, back_uvs) = (mesh.uvs.as_ref().expect("uvs"), back.uvs.as_ref().expect("uvs back"));
            assert_eq!(back.texture.as_deref(), mesh.texture.as_deref(), "{name}: texture");
            for (tb, tm) in back.triangles.iter().zip(&mesh.triangles) {
                for (&ib, &im) in tb.iter().zip(tm) {
                    assert!((back.positions[ib as usize] - mesh.positions[im as usize]).norm() < 1e-6, "{name}");
                    let (a, b) = (back_uvs[ib as usize], uvs[im as usize]);
                    assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6, "{name}: uv {a:?} {b:?}");
                }
            }
        }
        assert!(dir.path().join("t.mtl").is_file() && dir.path().join("t.png").is_file());
    }

    /// `assets/fixtures/gltf/box.glb` (made by trimesh, see the script beside it): an 8 x 6 x 4 cm box
    /// whose texture has a red corner at u = v = 0, mapped to the corner x = -4 cm, y = +3 cm.
    #[test]
    fn glb_with_texture_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/fixtures/gltf/box.glb");
        let mesh = TriMesh::load(&path).expect("glb");
        assert_eq!(mesh.triangles.len(), 192);
        let (lo, hi) = mesh.bounds();
        assert!((hi - lo - Vector3::new(0.08, 0.06, 0.04)).norm() < 1e-6);
        let texture = mesh.texture.as_ref().expect("texture");
        let uvs = mesh.uvs.as_ref().expect("uvs");
        assert_eq!(texture.dimensions(), (64, 64));
        let corner =
            mesh.positions.iter().position(|p| (p.x + 0.04).abs() < 1e-6 && (p.y - 0.03).abs() < 1e-6).expect("corner");
        let [u, v] = uvs[corner];
        assert!(u.abs() < 1e-6 && v.abs() < 1e-6, "uv {u} {v}");
        assert_eq!(texture.get_pixel(0, 0).0, [255, 0, 0]);
    }

    #[test]
    fn bad_meshes_are_rejected_with_the_reason() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bad.obj");
        std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").expect("write");
        let err = TriMesh::load(&path).expect_err("index out of range").to_string();
        assert!(err.contains("bad.obj"), "{err}");
        std::fs::write(&path, "v 0 0 0\n").expect("write");
        assert!(matches!(TriMesh::load(&path), Err(MeshError::Empty { .. })));
        let ply = dir.path().join("bad.ply");
        std::fs::write(&ply, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n")
            .expect("write");
        assert!(TriMesh::load(&ply).is_err());
        assert!(matches!(TriMesh::load(&dir.path().join("m.stl")), Err(MeshError::UnsupportedFormat { .. })));
    }
}
