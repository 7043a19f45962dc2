//! PLY: reading (ASCII and binary, through `ply-rs-bw`) and a binary little-endian writer.

use super::{MeshError, TriMesh, io_error};
use nalgebra::Point3;
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{DefaultElement, Property};
use std::io::{BufWriter, Write};
use std::path::Path;

pub(super) fn read_ply(path: &Path) -> Result<TriMesh, MeshError> {
    let file = std::fs::File::open(path).map_err(io_error(path))?;
    let mut reader = std::io::BufReader::new(file);
    let parse = |reason: String| MeshError::Parse { path: path.to_path_buf(), reason };
    let ply = Parser::<DefaultElement>::new().read_ply(&mut reader).map_err(|e| parse(e.to_string()))?;
    let vertices = ply.payload.get("vertex").ok_or_else(|| parse("no `vertex` element".into()))?;
    let faces = ply.payload.get("face").map(Vec::as_slice).unwrap_or_default();

    let mut mesh = TriMesh::default();
    let mut colors = Vec::new();
    for (i, v) in vertices.iter().enumerate() {
        let coord = |name: &str| {
            v.get(name).and_then(scalar).ok_or_else(|| parse(format!("vertex {i} has no numeric `{name}`")))
        };
        mesh.positions.push(Point3::new(coord("x")?, coord("y")?, coord("z")?));
        if let (Some(r), Some(g), Some(b)) = (v.get("red"), v.get("green"), v.get("blue")) {
            colors.push([r, g, b].map(|c| colour_channel(c).unwrap_or(0)));
        }
    }
    if colors.len() == mesh.positions.len() && !colors.is_empty() {
        mesh.colors = Some(colors);
    }
    for (f, face) in faces.iter().enumerate() {
        let indices = face
            .get("vertex_indices")
            .or_else(|| face.get("vertex_index"))
            .and_then(list)
            .ok_or_else(|| parse(format!("face {f} has no `vertex_indices` list")))?;
        if indices.len() < 3 {
            return Err(parse(format!("face {f} has {} vertices", indices.len())));
        }
        let count = mesh.positions.len();
        if let Some(&index) = indices.iter().find(|&&i| i >= count as u64) {
            return Err(MeshError::IndexOutOfRange { path: path.to_path_buf(), triangle: f, index, count });
        }
        // Fan-triangulate polygons.
        for k in 1..indices.len() - 1 {
            mesh.triangles.push([indices[0] as u32, indices[k] as u32, indices[k + 1] as u32]);
        }
    }
    Ok(mesh)
}

fn scalar(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => f64::from(v),
        Property::UChar(v) => f64::from(v),
        Property::Short(v) => f64::from(v),
        Property::UShort(v) => f64::from(v),
        Property::Int(v) => f64::from(v),
        Property::UInt(v) => f64::from(v),
        Property::Float(v) => f64::from(v),
        Property::Double(v) => v,
        _ => return None,
    })
}

fn colour_channel(p: &Property) -> Option<u8> {
    match *p {
        Property::UChar(v) => Some(v),
        Property::Float(v) => Some((v.clamp(0.0, 1.0) * 255.0).round() as u8),
        Property::Double(v) => Some((v.clamp(0.0, 1.0) * 255.0).round() as u8),
        _ => scalar(p).map(|v| v.clamp(0.0, 255.0) as u8),
    }
}

/// Face indices as u64; negative indices are mapped to u64::MAX so the range check rejects them.
fn list(p: &Property) -> Option<Vec<u64>> {
    let neg = |v: i64| u64::try_from(v).unwrap_or(u64::MAX);
    Some(match p {
        Property::ListChar(v) => v.iter().map(|&i| neg(i64::from(i))).collect(),
        Property::ListUChar(v) => v.iter().map(|&i| u64::from(i)).collect(),
        Property::ListShort(v) => v.iter().map(|&i| neg(i64::from(i))).collect(),
        Property::ListUShort(v) => v.iter().map(|&i| u64::from(i)).collect(),
        Property::ListInt(v) => v.iter().map(|&i| neg(i64::from(i))).collect(),
        Property::ListUInt(v) => v.iter().map(|&i| u64::from(i)).collect(),
        _ => return None,
    })
}

/// Binary little-endian PLY: float positions, optional uchar colours, int triangle lists.
pub fn write_ply(mesh: &TriMesh, path: &Path) -> Result<(), MeshError> {
    let file = std::fs::File::create(path).map_err(io_error(path))?;
    let mut w = BufWriter::new(file);
    let write = |w: &mut BufWriter<std::fs::File>| -> std::io::Result<()> {
        writeln!(w, "ply\nformat binary_little_endian 1.0\ncomment written by fmov")?;
        if let Some(unit) = mesh.unit {
            writeln!(w, "comment unit {}", unit.as_str())?;
        }
        writeln!(w, "element vertex {}", mesh.positions.len())?;
        writeln!(w, "property float x\nproperty float y\nproperty float z")?;
        if mesh.colors.is_some() {
            writeln!(w, "property uchar red\nproperty uchar green\nproperty uchar blue")?;
        }
        writeln!(w, "element face {}\nproperty list uchar int vertex_indices\nend_header", mesh.triangles.len())?;
        for (i, p) in mesh.positions.iter().enumerate() {
            for c in [p.x, p.y, p.z] {
                w.write_all(&(c as f32).to_le_bytes())?;
            }
            if let Some(colors) = &mesh.colors {
                w.write_all(&colors[i])?;
            }
        }
        for t in &mesh.triangles {
            w.write_all(&[3])?;
            for &i in t {
                w.write_all(&(i as i32).to_le_bytes())?;
            }
        }
        w.flush()
    };
    write(&mut w).map_err(io_error(path))
}
