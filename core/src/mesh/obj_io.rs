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

/// Writes positions (and vertex colours, as the common `v x y z r g b` extension) and faces; a mesh
/// with uvs and a texture also gets `vt` lines and, beside the file, `STEM.mtl` and `STEM.png`.
pub fn write_obj(mesh: &TriMesh, path: &Path) -> Result<(), MeshError> {
    let textured = match (&mesh.uvs, &mesh.texture) {
        (Some(uvs), Some(texture)) => Some((uvs, texture)),
        _ => None,
    };
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("mesh").to_string();
    if let Some((_, texture)) = textured {
        let png = path.with_file_name(format!("{stem}.png"));
        texture.save(&png).map_err(|e| MeshError::Texture {
            path: path.to_path_buf(),
            texture: png.clone(),
            reason: e.to_string(),
        })?;
        let mtl = path.with_file_name(format!("{stem}.mtl"));
        let text =
            format!("# written by fmov\nnewmtl fmov\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {stem}.png\n");
        std::fs::write(&mtl, text).map_err(io_error(&mtl))?;
    }
    let file = std::fs::File::create(path).map_err(io_error(path))?;
    let mut w = BufWriter::new(file);
    let write = |w: &mut BufWriter<std::fs::File>| -> std::io::Result<()> {
        writeln!(w, "# written by fmov")?;
        if let Some(unit) = mesh.unit {
            writeln!(w, "# unit: {}", unit.as_str())?;
        }
        if textured.is_some() {
            writeln!(w, "mtllib {stem}.mtl")?;
        }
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
        if let Some((uvs, _)) = textured {
            // OBJ's v grows upwards, ours (glTF's) downwards.
            for uv in uvs {
                writeln!(w, "vt {} {}", uv[0], 1.0 - uv[1])?;
            }
            writeln!(w, "usemtl fmov")?;
        }
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| i + 1);
            if textured.is_some() {
                writeln!(w, "f {a}/{a} {b}/{b} {c}/{c}")?;
            } else {
                writeln!(w, "f {a} {b} {c}")?;
            }
        }
        w.flush()
    };
    write(&mut w).map_err(io_error(path))
}
