//! Baking a colour function of the surface into an atlas texture, with padding dilated around charts.

use super::TriMesh;
use super::atlas::{Atlas, for_texels};
use nalgebra::Point3;
use rayon::prelude::*;
use std::sync::Arc;

/// Where a texel samples the surface: the triangle and barycentric weights, or nothing (padding).
#[derive(Debug, Clone, Copy)]
struct Sample {
    triangle: u32,
    weights: [f32; 3],
}

/// Bakes `colour` (RGB in [0, 1] as a function of a surface point and its triangle's unit normal, with
/// per-thread state `S` made by `init`) into the atlas texture; texels within `padding` of a chart get the nearest chart colour so
/// bilinear filtering and mip-maps do not bleed the background in. Returns the atlas mesh with its
/// texture set.
pub fn bake<S>(
    atlas: &Atlas,
    padding: u32,
    init: impl Fn() -> S + Sync,
    colour: impl Fn(&mut S, &Point3<f64>, &nalgebra::Vector3<f64>) -> [f32; 3] + Sync,
) -> TriMesh {
    let size = atlas.size as usize;
    let uvs = atlas.mesh.uvs.as_deref().unwrap_or(&[]);
    let mut samples: Vec<Option<Sample>> = vec![None; size * size];
    for chart in &atlas.charts {
        for &t in &chart.triangles {
            let tri = atlas.mesh.triangles[t];
            let corners = tri.map(|v| {
                let [u, w] = uvs[v as usize];
                (f64::from(u) * size as f64, f64::from(w) * size as f64)
            });
            // A slightly widened test so texel centres on shared edges are never left out.
            for_texels(&corners, size, size, -1e-6, |x, y, b| {
                samples[y * size + x] =
                    Some(Sample { triangle: t as u32, weights: [b[0] as f32, b[1] as f32, b[2] as f32] });
            });
        }
    }
    let face_normals: Vec<nalgebra::Vector3<f64>> = atlas
        .mesh
        .triangles
        .iter()
        .map(|tri| {
            let [a, b, c] = tri.map(|v| atlas.mesh.positions[v as usize]);
            (b - a).cross(&(c - a)).try_normalize(1e-300).unwrap_or_else(nalgebra::Vector3::z)
        })
        .collect();
    let mut rgb = vec![[0.0f32; 3]; size * size];
    rgb.par_chunks_mut(size).zip(samples.par_chunks(size)).for_each_init(&init, |state, (row, row_samples)| {
        for (out, sample) in row.iter_mut().zip(row_samples) {
            if let Some(s) = sample {
                let tri = atlas.mesh.triangles[s.triangle as usize];
                let mut p = nalgebra::Vector3::zeros();
                for (v, w) in tri.iter().zip(s.weights) {
                    p += atlas.mesh.positions[*v as usize].coords * f64::from(w);
                }
                *out = colour(state, &Point3::from(p), &face_normals[s.triangle as usize]);
            }
        }
    });
    let mut filled: Vec<bool> = samples.iter().map(Option::is_some).collect();
    dilate(&mut rgb, &mut filled, size, padding as usize);
    let texture = image::RgbImage::from_fn(atlas.size, atlas.size, |x, y| {
        image::Rgb(rgb[y as usize * size + x as usize].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8))
    });
    let mut mesh = atlas.mesh.clone();
    mesh.texture = Some(Arc::new(texture));
    mesh
}

/// `passes` rounds of filling each empty texel with the mean of its filled 8-neighbours.
fn dilate(rgb: &mut [[f32; 3]], filled: &mut [bool], size: usize, passes: usize) {
    for _ in 0..passes {
        let mut updates = Vec::new();
        for y in 0..size {
            for x in 0..size {
                if filled[y * size + x] {
                    continue;
                }
                let (mut sum, mut n) = ([0.0f32; 3], 0.0f32);
                for (dx, dy) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= size as i64 || ny >= size as i64 {
                        continue;
                    }
                    let j = ny as usize * size + nx as usize;
                    if filled[j] {
                        for k in 0..3 {
                            sum[k] += rgb[j][k];
                        }
                        n += 1.0;
                    }
                }
                if n > 0.0 {
                    updates.push((y * size + x, sum.map(|s| s / n)));
                }
            }
        }
        if updates.is_empty() {
            return;
        }
        for (i, c) in updates {
            rgb[i] = c;
            filled[i] = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::atlas::unwrap;
    use crate::mesh::tests::cube;

    /// Colour = position mapped to [0, 1]: a baked texel must reproduce the colour of the surface point
    /// its uv maps to, wherever a bilinear lookup lands (chart interiors and edges alike).
    #[test]
    fn baked_texture_reproduces_the_colour_function() {
        let colour = |_: &mut (), p: &Point3<f64>, _: &nalgebra::Vector3<f64>| {
            [(p.x + 0.5) as f32, (p.y + 0.5) as f32, (p.z + 0.5) as f32]
        };
        let atlas = unwrap(&cube(), 128, 3).expect("atlas");
        let mesh = bake(&atlas, 3, || (), colour);
        let texture = mesh.texture.as_ref().expect("texture");
        let uvs = mesh.uvs.as_ref().expect("uvs");
        let mut worst = 0.0f32;
        for tri in &mesh.triangles {
            for (a, b, c) in [(0.2, 0.3, 0.5), (0.98, 0.01, 0.01), (0.5, 0.5, 0.0), (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0)] {
                let w = [a, b, c];
                let mut p = nalgebra::Vector3::zeros();
                let (mut u, mut v) = (0.0f32, 0.0f32);
                for (i, wi) in tri.iter().zip(w) {
                    p += mesh.positions[*i as usize].coords * wi;
                    u += uvs[*i as usize][0] * wi as f32;
                    v += uvs[*i as usize][1] * wi as f32;
                }
                let expected = colour(&mut (), &Point3::from(p), &nalgebra::Vector3::z());
                let got = crate::synth::texture::sample_bilinear(texture, u, v);
                for k in 0..3 {
                    worst = worst.max((expected[k] - got[k]).abs());
                }
            }
        }
        // A texel spans 1/density of the surface: colour varies by that much across one.
        let texel = 1.0 / atlas.texel_density as f32;
        assert!(worst < 1.5 * texel + 2.0 / 255.0, "worst {worst}, texel {texel}");
    }

    #[test]
    fn padding_is_filled_and_the_rest_stays_black() {
        let atlas = unwrap(&cube(), 128, 3).expect("atlas");
        let white = bake(&atlas, 3, || (), |_, _, _| [1.0, 1.0, 1.0]);
        let texture = white.texture.as_ref().expect("texture");
        let lit = texture.pixels().filter(|p| p.0 == [255, 255, 255]).count();
        let chart_texels = 6.0 * atlas.texel_density * atlas.texel_density;
        assert!(lit as f64 > chart_texels * 1.05, "padding adds texels: {lit} vs {chart_texels}");
        assert!(texture.pixels().any(|p| p.0 == [0, 0, 0]), "unused texture space stays empty");
    }
}
