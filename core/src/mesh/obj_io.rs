//! Wavefront OBJ (+ MTL + diffuse texture) through `tobj`; a plain writer with optional vertex colours.

use super::{MeshError, TriMesh, io_error};
use nalgebra::Point3;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::Arc;

pub(super) fn read_obj(path: &Path) -> Result<TriMesh, MeshError> {
    let options = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
    let parse = |reason: String| MeshError::Parse { path: path.to_path_buf(), reason };
    let (models, materials) = tobj::load_obj(path, &options).map_err(|e| match e {
        tobj::LoadError::OpenFileFailed => MeshError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "cannot open the file"),
        },
        other => parse(other.to_string()),
    })?;
    // A missing or broken .mtl only costs the texture, the geometry is still usable.
    let materials = materials.unwrap_or_default();

    let mut mesh = TriMesh::default();
    let mut uvs = Vec::new();
    let mut colors: Vec<[u8; 3]> = Vec::new();
    let mut all_have_uvs = true;
    let mut all_have_colors = true;
    let mut texture_name = None;
    for model in &models {
        let m = &model.mesh;
        let base = mesh.positions.len() as u32;
        let count = m.positions.len() / 3;
        mesh.positions.extend(
            m.positions.chunks_exact(3).map(|p| Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))),
        );
        super::append_triangles(path, &mut mesh.triangles, &m.indices, base, count)?;
        if m.texcoords.len() == count * 2 {
            // OBJ's v axis points up; ours (glTF's) points down.
            uvs.extend(m.texcoords.chunks_exact(2).map(|t| [t[0], 1.0 - t[1]]));
        } else {
            all_have_uvs = false;
        }
        if m.vertex_color.len() == count * 3 {
            let channel = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
            colors.extend(m.vertex_color.chunks_exact(3).map(|c| [channel(c[0]), channel(c[1]), channel(c[2])]));
        } else {
            all_have_colors = false;
        }
        if texture_name.is_none() {
            texture_name = m.material_id.and_then(|id| materials.get(id)).and_then(|mat| mat.diffuse_texture.clone());
        }
    }
    if all_have_uvs && !uvs.is_empty() {
        mesh.uvs = Some(uvs);
    }
    if all_have_colors && !colors.is_empty() {
        mesh.colors = Some(colors);
    }
    if let (Some(name), true) = (texture_name, mesh.uvs.is_some()) {
        let texture_path = path.parent().unwrap_or(Path::new(".")).join(name.trim());
        let texture = image::open(&texture_path).map_err(|e| MeshError::Texture {
            path: path.to_path_buf(),
            texture: texture_path.clone(),
            reason: e.to_string(),
        })?;
        mesh.texture = Some(Arc::new(texture.to_rgb8()));
    }
    Ok(mesh)
}

/// Writes positions (and vertex colours, as the common `v x y z r g b` extension) and faces.
pub fn write_obj(mesh: &TriMesh, path: &Path) -> Result<(), MeshError> {
    let file = std::fs::File::create(path).map_err(io_error(path))?;
    let mut w = BufWriter::new(file);
    let write = |w: &mut BufWriter<std::fs::File>| -> std::io::Result<()> {
        writeln!(w, "# written by fmov")?;
        for (i, p) in mesh.positions.iter().enumerate() {
            match &mesh.colors {
                Some(colors) => {
                    let c = colors[i];
                    writeln!(
                        w,
                        "v {} {} {} {:.6} {:.6} {:.6}",
                        p.x,
                        p.y,
                        p.z,
                        f32::from(c[0]) / 255.0,
                        f32::from(c[1]) / 255.0,
                        f32::from(c[2]) / 255.0
                    )?
                }
                None => writeln!(w, "v {} {} {}", p.x, p.y, p.z)?,
            }
        }
        for t in &mesh.triangles {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
        }
        w.flush()
    };
    write(&mut w).map_err(io_error(path))
}
