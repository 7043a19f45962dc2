//! glTF 2.0 / GLB reading through the `gltf` crate: every triangle primitive of the default scene, with
//! node transforms applied, texture coordinates, COLOR_0 and the base-colour texture of the first
//! textured material.

use super::{MeshError, TriMesh};
use nalgebra::{Matrix4, Point3};
use std::path::Path;
use std::sync::Arc;

pub(super) fn read_gltf(path: &Path) -> Result<TriMesh, MeshError> {
    let (document, buffers, images) =
        gltf::import(path).map_err(|e| MeshError::Parse { path: path.to_path_buf(), reason: e.to_string() })?;
    let mut out = Collector {
        mesh: TriMesh::default(),
        uvs: Vec::new(),
        colors: Vec::new(),
        all_uvs: true,
        all_colors: true,
        texture: None,
    };
    let scene = document.default_scene().or_else(|| document.scenes().next());
    match scene {
        Some(scene) => {
            for node in scene.nodes() {
                visit(&node, Matrix4::identity(), &buffers, &images, &mut out, path)?;
            }
        }
        None => {
            for mesh in document.meshes() {
                add_mesh(&mesh, &Matrix4::identity(), &buffers, &images, &mut out, path)?;
            }
        }
    }
    let mut mesh = out.mesh;
    if out.all_uvs && !out.uvs.is_empty() {
        mesh.uvs = Some(out.uvs);
        mesh.texture = out.texture;
    }
    if out.all_colors && !out.colors.is_empty() {
        mesh.colors = Some(out.colors);
    }
    Ok(mesh)
}

struct Collector {
    mesh: TriMesh,
    uvs: Vec<[f32; 2]>,
    colors: Vec<[u8; 3]>,
    all_uvs: bool,
    all_colors: bool,
    texture: Option<super::Texture>,
}

fn visit(
    node: &gltf::Node,
    parent: Matrix4<f64>,
    buffers: &[gltf::buffer::Data],
    images: &[gltf::image::Data],
    out: &mut Collector,
    path: &Path,
) -> Result<(), MeshError> {
    let local = Matrix4::from_fn(|i, j| f64::from(node.transform().matrix()[j][i]));
    let world = parent * local;
    if let Some(mesh) = node.mesh() {
        add_mesh(&mesh, &world, buffers, images, out, path)?;
    }
    for child in node.children() {
        visit(&child, world, buffers, images, out, path)?;
    }
    Ok(())
}

fn add_mesh(
    mesh: &gltf::Mesh,
    world: &Matrix4<f64>,
    buffers: &[gltf::buffer::Data],
    images: &[gltf::image::Data],
    out: &mut Collector,
    path: &Path,
) -> Result<(), MeshError> {
    let parse = |reason: String| MeshError::Parse { path: path.to_path_buf(), reason };
    for primitive in mesh.primitives() {
        if primitive.mode() != gltf::mesh::Mode::Triangles {
            continue;
        }
        let reader = primitive.reader(|b| buffers.get(b.index()).map(|d| d.0.as_slice()));
        let positions: Vec<[f32; 3]> =
            reader.read_positions().ok_or_else(|| parse("a primitive has no POSITION".into()))?.collect();
        let base = out.mesh.positions.len() as u32;
        let count = positions.len();
        out.mesh.positions.extend(
            positions
                .iter()
                .map(|p| world.transform_point(&Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))),
        );
        let indices: Vec<u32> = match reader.read_indices() {
            Some(ix) => ix.into_u32().collect(),
            None => (0..count as u32).collect(),
        };
        super::append_triangles(path, &mut out.mesh.triangles, &indices, base, count)?;
        match reader.read_tex_coords(0) {
            Some(tc) => out.uvs.extend(tc.into_f32()),
            None => out.all_uvs = false,
        }
        match reader.read_colors(0) {
            Some(c) => out.colors.extend(c.into_rgb_u8()),
            None => out.all_colors = false,
        }
        if out.texture.is_none()
            && let Some(info) = primitive.material().pbr_metallic_roughness().base_color_texture()
            && let Some(data) = images.get(info.texture().source().index())
        {
            out.texture = rgb_image(data).map(Arc::new);
        }
    }
    Ok(())
}

fn rgb_image(data: &gltf::image::Data) -> Option<image::RgbImage> {
    use gltf::image::Format;
    let (w, h) = (data.width, data.height);
    let channels = match data.format {
        Format::R8G8B8 => 3,
        Format::R8G8B8A8 => 4,
        Format::R8 => 1,
        Format::R8G8 => 2,
        _ => return None,
    };
    let rgb: Vec<u8> = data
        .pixels
        .chunks_exact(channels)
        .flat_map(|p| match channels {
            1 | 2 => [p[0], p[0], p[0]],
            _ => [p[0], p[1], p[2]],
        })
        .collect();
    image::RgbImage::from_raw(w, h, rgb)
}
