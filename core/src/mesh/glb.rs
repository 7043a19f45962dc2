//! GLB (binary glTF 2.0) writer through `gltf-json`: positions, unit normals, COLOR_0 (RGBA8,
//! normalised) or TEXCOORD_0 with an embedded PNG base-colour texture, and triangle indices in one
//! buffer, one mesh, one node, one matte material.

use super::{MeshError, TriMesh, io_error};
use gltf_json as json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;

pub fn write_glb(mesh: &TriMesh, path: &Path) -> Result<(), MeshError> {
    let parse = |reason: String| MeshError::Parse { path: path.to_path_buf(), reason };
    let n = mesh.positions.len();
    let normals = mesh.vertex_normals();
    let mut bin: Vec<u8> = Vec::new();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in &mesh.positions {
        for (k, c) in [p.x as f32, p.y as f32, p.z as f32].into_iter().enumerate() {
            lo[k] = lo[k].min(c);
            hi[k] = hi[k].max(c);
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    let normals_offset = bin.len();
    for nrm in &normals {
        // The validator wants unit normals: isolated vertices get an arbitrary unit vector.
        let v = if nrm.norm() > 0.5 { nrm.cast::<f32>() } else { nalgebra::Vector3::z() };
        for c in v.iter() {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    // glTF multiplies COLOR_0 into the base-colour texture: a textured mesh carries the texture alone.
    let textured = match (&mesh.uvs, &mesh.texture) {
        (Some(uvs), Some(texture)) => Some((uvs, texture)),
        _ => None,
    };
    let colors = mesh.colors.as_ref().filter(|_| textured.is_none());
    let colors_offset = bin.len();
    if let Some(colors) = colors {
        for c in colors {
            bin.extend_from_slice(&[c[0], c[1], c[2], 255]);
        }
    }
    let uvs_offset = bin.len();
    if let Some((uvs, _)) = textured {
        for uv in uvs {
            bin.extend_from_slice(&uv[0].to_le_bytes());
            bin.extend_from_slice(&uv[1].to_le_bytes());
        }
    }
    let indices_offset = bin.len();
    for t in &mesh.triangles {
        for &i in t {
            bin.extend_from_slice(&i.to_le_bytes());
        }
    }
    let png_offset = bin.len();
    if let Some((_, texture)) = textured {
        let mut png = std::io::Cursor::new(Vec::new());
        texture.write_to(&mut png, image::ImageFormat::Png).map_err(|e| parse(format!("encoding the texture: {e}")))?;
        bin.extend_from_slice(png.get_ref());
    }
    let png_length = bin.len() - png_offset;
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }

    let mut root = json::Root::default();
    let buffer = root.push(json::Buffer {
        byte_length: USize64::from(bin.len()),
        extensions: None,
        extras: Default::default(),
        name: None,
        uri: None,
    });
    let view =
        |root: &mut json::Root, offset: usize, length: usize, stride: Option<usize>, target: json::buffer::Target| {
            root.push(json::buffer::View {
                buffer,
                byte_length: USize64::from(length),
                byte_offset: Some(USize64::from(offset)),
                byte_stride: stride.map(json::buffer::Stride),
                extensions: None,
                extras: Default::default(),
                name: None,
                target: Some(Valid(target)),
            })
        };
    let vertex = json::buffer::Target::ArrayBuffer;
    let pos_view = view(&mut root, 0, n * 12, Some(12), vertex);
    let nrm_view = view(&mut root, normals_offset, n * 12, Some(12), vertex);
    let col_view = colors.map(|_| view(&mut root, colors_offset, n * 4, Some(4), vertex));
    let uv_view = textured.map(|_| view(&mut root, uvs_offset, n * 8, Some(8), vertex));
    let idx_view =
        view(&mut root, indices_offset, mesh.triangles.len() * 12, None, json::buffer::Target::ElementArrayBuffer);

    let accessor = |root: &mut json::Root,
                    view: json::Index<json::buffer::View>,
                    count: usize,
                    component: json::accessor::ComponentType,
                    type_: json::accessor::Type,
                    normalized: bool,
                    bounds: Option<([f32; 3], [f32; 3])>| {
        root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: Some(USize64(0)),
            count: USize64::from(count),
            component_type: Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(type_),
            min: bounds.map(|b| json::Value::from(b.0.to_vec())),
            max: bounds.map(|b| json::Value::from(b.1.to_vec())),
            name: None,
            normalized,
            sparse: None,
        })
    };
    use json::accessor::{ComponentType, Type};
    let positions = accessor(&mut root, pos_view, n, ComponentType::F32, Type::Vec3, false, Some((lo, hi)));
    let normal_acc = accessor(&mut root, nrm_view, n, ComponentType::F32, Type::Vec3, false, None);
    let color_acc = col_view.map(|v| accessor(&mut root, v, n, ComponentType::U8, Type::Vec4, true, None));
    let uv_acc = uv_view.map(|v| accessor(&mut root, v, n, ComponentType::F32, Type::Vec2, false, None));
    let base_color_texture = textured.map(|_| {
        let png_view = root.push(json::buffer::View {
            buffer,
            byte_length: USize64::from(png_length),
            byte_offset: Some(USize64::from(png_offset)),
            byte_stride: None,
            extensions: None,
            extras: Default::default(),
            name: None,
            target: None,
        });
        let source = root.push(json::Image {
            buffer_view: Some(png_view),
            mime_type: Some(json::image::MimeType("image/png".into())),
            name: Some("base_color".into()),
            uri: None,
            extensions: None,
            extras: Default::default(),
        });
        // Charts are padded for linear filtering and mip-maps; clamp so edge charts never wrap around.
        use json::texture::{MagFilter, MinFilter, WrappingMode};
        let sampler = root.push(json::texture::Sampler {
            mag_filter: Some(Valid(MagFilter::Linear)),
            min_filter: Some(Valid(MinFilter::LinearMipmapLinear)),
            wrap_s: Valid(WrappingMode::ClampToEdge),
            wrap_t: Valid(WrappingMode::ClampToEdge),
            ..Default::default()
        });
        let texture = root.push(json::Texture {
            sampler: Some(sampler),
            source,
            name: None,
            extensions: None,
            extras: Default::default(),
        });
        json::texture::Info { index: texture, tex_coord: 0, extensions: None, extras: Default::default() }
    });
    let indices =
        accessor(&mut root, idx_view, mesh.triangles.len() * 3, ComponentType::U32, Type::Scalar, false, None);

    let material = root.push(json::Material {
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(1.0),
            base_color_texture,
            ..Default::default()
        },
        ..Default::default()
    });
    let mut attributes = BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), positions);
    attributes.insert(Valid(json::mesh::Semantic::Normals), normal_acc);
    if let Some(c) = color_acc {
        attributes.insert(Valid(json::mesh::Semantic::Colors(0)), c);
    }
    if let Some(uv) = uv_acc {
        attributes.insert(Valid(json::mesh::Semantic::TexCoords(0)), uv);
    }
    let primitive = json::mesh::Primitive {
        attributes,
        extensions: None,
        extras: Default::default(),
        indices: Some(indices),
        material: Some(material),
        mode: Valid(json::mesh::Mode::Triangles),
        targets: None,
    };
    let gl_mesh = root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: Some("fmov".into()),
        primitives: vec![primitive],
        weights: None,
    });
    let node = root.push(json::Node { mesh: Some(gl_mesh), ..Default::default() });
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), name: None, nodes: vec![node] });
    root.scene = Some(scene);
    root.asset.generator = Some(format!("fmov {}", env!("CARGO_PKG_VERSION")));
    if let Some(unit) = mesh.unit {
        // glTF's unit is the metre; say so explicitly, or that this scale is arbitrary (monocular).
        let extras = serde_json::json!({ "unit": unit.as_str() });
        root.asset.extras = serde_json::value::to_raw_value(&extras).ok();
    }

    let json_text = json::serialize::to_string(&root).map_err(|e| parse(e.to_string()))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 }, // to_writer computes it
        json: Cow::Owned(json_text.into_bytes()),
        bin: Some(Cow::Owned(bin)),
    };
    let file = std::fs::File::create(path).map_err(io_error(path))?;
    glb.to_writer(std::io::BufWriter::new(file)).map_err(|e| parse(e.to_string()))
}
