//! Textures for a reconstructed mesh: the colour field baked into a UV atlas, sharpened by the frames.
//!
//! The colour field is a voxel grid about as coarse as the mesh, so on its own a baked texture holds
//! no more detail than the vertex colours. The frames do: each texel's surface point is projected
//! into the frames that see it (in front of the camera, inside the mask away from its edge, not hidden
//! behind another part of the mesh) and their colours are blended, weighted towards head-on views.
//! The field's colour stays as a weak prior, so texels no frame sees (the underside) keep it.

use crate::camera::Camera;
use crate::field::fields::{EvalScratch, Fields};
use crate::mesh::atlas::{self, AtlasError};
use crate::mesh::{TriMesh, bake};
use crate::scan::{Scan, ScanError};
use crate::synth::raster::{rasterise, unoccluded};
use crate::synth::texture::sample_bilinear;
use crate::train::data::Normalisation;
use nalgebra::{Isometry3, Point2, Point3, Vector3};
use rayon::prelude::*;
use thiserror::Error;

/// At most this many frames are projected (evenly spread): more adds time, not detail.
const MAX_FRAMES: usize = 48;
/// Views more oblique than this (cosine between normal and view) are not used.
const MIN_COSINE: f64 = 0.25;
/// Weight = cosine ^ this: head-on views dominate, where a pixel covers the least surface.
const COSINE_POWER: i32 = 4;
/// Weight of the colour field's own colour in the blend.
const FIELD_WEIGHT: f64 = 0.02;
/// A pixel this close (pixels) to the mask's edge is not trusted: the silhouette may be off by that.
const MASK_MARGIN: i64 = 2;
/// A point further behind the z-buffer than this fraction of its depth is hidden.
const DEPTH_TOLERANCE: f64 = 0.01;

#[derive(Debug, Error)]
pub enum TextureError {
    #[error(transparent)]
    Atlas(#[from] AtlasError),
    #[error(transparent)]
    Scan(#[from] ScanError),
}

/// The frames to project: images, masks and the poses (object -> camera, in the mesh's units).
#[derive(Debug)]
pub struct PhotoFrames<'a> {
    pub scan: &'a Scan,
    pub poses: &'a [Option<Isometry3<f64>>],
}

/// One loaded frame with its z-buffer.
struct View {
    image: image::RgbImage,
    mask: Option<image::GrayImage>,
    pose: Isometry3<f64>,
    centre: Point3<f64>,
    depth: Vec<f32>,
}

/// A UV-unwrapped copy of `mesh` (in the units `norm` maps from the fields' unit sphere) with a
/// `size` x `size` texture: the colour field, refined by `frames` when given. Vertex colours are kept.
pub fn texture_mesh(
    fields: &Fields,
    mesh: &TriMesh,
    norm: &Normalisation,
    size: u32,
    frames: Option<&PhotoFrames>,
) -> Result<TriMesh, TextureError> {
    let padding = (size / 256).clamp(2, 8);
    let atlas = atlas::unwrap(mesh, size, padding)?;
    let views = match frames {
        Some(f) => load_views(mesh, f)?,
        None => Vec::new(),
    };
    let camera = frames.map(|f| f.scan.camera);
    let mut textured = bake::bake(
        &atlas,
        padding,
        || EvalScratch::new(fields),
        |scratch, p, n| {
            let field = crate::reconstruct::surface_colour(fields, &norm.to_unit(p), scratch);
            match &camera {
                Some(camera) => blend_views(&views, camera, p, n, field),
                None => field,
            }
        },
    );
    textured.colors = mesh.colors.as_ref().map(|c| atlas.source_vertex.iter().map(|&v| c[v as usize]).collect());
    textured.unit = mesh.unit;
    Ok(textured)
}

fn load_views(mesh: &TriMesh, frames: &PhotoFrames) -> Result<Vec<View>, ScanError> {
    let posed: Vec<(usize, Isometry3<f64>)> =
        frames.poses.iter().enumerate().filter_map(|(f, p)| p.map(|p| (f, p))).collect();
    let stride = posed.len().div_ceil(MAX_FRAMES).max(1);
    let k = frames.scan.camera.intrinsics;
    // Decoding a frame and rasterising the mesh into it are independent per frame.
    let chosen: Vec<(usize, Isometry3<f64>)> = posed.into_iter().step_by(stride).collect();
    chosen
        .par_iter()
        .map(|&(f, pose)| {
            Ok(View {
                image: frames.scan.load_frame(f)?,
                mask: frames.scan.load_mask(f)?,
                pose,
                centre: pose.inverse().transform_point(&Point3::origin()),
                depth: rasterise(mesh, &pose, &k).depth,
            })
        })
        .collect()
}

/// The field colour blended with the frames that see `p` (normal `n`, both in the mesh's frame).
fn blend_views(views: &[View], camera: &Camera, p: &Point3<f64>, n: &Vector3<f64>, field: [f32; 3]) -> [f32; 3] {
    let k = camera.intrinsics;
    let mut sum = field.map(|c| f64::from(c) * FIELD_WEIGHT);
    let mut total = FIELD_WEIGHT;
    for v in views {
        let cos = n.dot(&(v.centre - p).normalize());
        if cos < MIN_COSINE {
            continue;
        }
        let x = v.pose.transform_point(p);
        let Some(pixel) = camera.project(&x) else { continue };
        if !camera.contains(pixel) || !inside_mask(v.mask.as_ref(), pixel) {
            continue;
        }
        if !unoccluded(&v.depth, &k, &x, DEPTH_TOLERANCE) {
            continue;
        }
        let w = cos.powi(COSINE_POWER);
        let (u, t) = ((pixel.x + 0.5) / f64::from(k.width), (pixel.y + 0.5) / f64::from(k.height));
        let c = sample_bilinear(&v.image, u as f32, t as f32);
        for i in 0..3 {
            sum[i] += w * f64::from(c[i]);
        }
        total += w;
    }
    sum.map(|s| (s / total) as f32)
}

/// The pixel and its neighbours `MASK_MARGIN` away are all object (no mask: everything is).
fn inside_mask(mask: Option<&image::GrayImage>, pixel: Point2<f64>) -> bool {
    let Some(mask) = mask else { return true };
    let (x, y) = (pixel.x.round() as i64, pixel.y.round() as i64);
    let (w, h) = (i64::from(mask.width()), i64::from(mask.height()));
    [(0, 0), (-MASK_MARGIN, 0), (MASK_MARGIN, 0), (0, -MASK_MARGIN), (0, MASK_MARGIN)].iter().all(|(dx, dy)| {
        let (px, py) = (x + dx, y + dy);
        px >= 0 && py >= 0 && px < w && py < h && mask.get_pixel(px as u32, py as u32).0[0] > 127
    })
}
