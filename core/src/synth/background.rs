//! A textured background: a wall plane fixed in the world, behind the object, covered by a procedural
//! pattern of panels and noise (clutter for the segmenter and the matcher to cope with).

use image::{Rgb, RgbImage};
use nalgebra::{Isometry3, Vector3};
use rand::Rng;

use super::texture::sample_bilinear;

#[derive(Debug, Clone)]
pub struct Background {
    texture: RgbImage,
    /// Distance of the wall plane (z = const in the world frame), metres.
    depth: f64,
    /// Size of the textured area on the wall, metres; it repeats beyond.
    extent: (f64, f64),
}

impl Background {
    pub fn new(rng: &mut impl Rng, depth: f64) -> Self {
        Self { texture: procedural_texture(rng, 1024, 768), depth, extent: (2.4, 1.8) }
    }

    /// Colour seen along a camera ray (`dir` in the camera frame) for a camera-to-world pose.
    pub fn colour(&self, camera_to_world: &Isometry3<f64>, dir: &Vector3<f64>) -> [f32; 3] {
        let o = camera_to_world.translation.vector;
        let d = camera_to_world.rotation * dir;
        if d.z <= 1e-6 {
            return [0.2, 0.2, 0.2];
        }
        let s = (self.depth - o.z) / d.z;
        let (x, y) = (o.x + s * d.x, o.y + s * d.y);
        let u = (x / self.extent.0 + 0.5).rem_euclid(1.0);
        let v = (y / self.extent.1 + 0.5).rem_euclid(1.0);
        sample_bilinear(&self.texture, u as f32, v as f32)
    }
}

fn procedural_texture(rng: &mut impl Rng, w: u32, h: u32) -> RgbImage {
    let base = [rng.random_range(90.0..170.0), rng.random_range(90.0..160.0), rng.random_range(80.0..150.0_f32)];
    let lattice: Vec<f32> = (0..64 * 64).map(|_| rng.random_range(-1.0..1.0)).collect();
    let noise = |x: f32, y: f32| -> f32 {
        let mut sum = 0.0;
        let mut amp = 1.0;
        let mut freq = 4.0;
        for _ in 0..5 {
            sum += amp * value_noise(&lattice, x * freq, y * freq);
            amp *= 0.55;
            freq *= 2.0;
        }
        sum
    };
    let mut img = RgbImage::from_fn(w, h, |x, y| {
        let (fx, fy) = (x as f32 / w as f32, y as f32 / h as f32);
        let n = noise(fx, fy) * 28.0;
        Rgb([base[0] + n, base[1] + n * 0.9, base[2] + n * 0.8].map(|c| c.clamp(0.0, 255.0) as u8))
    });
    // Panels: posters, books, boxes on shelves.
    for _ in 0..60 {
        let (pw, ph) = (rng.random_range(20..160), rng.random_range(20..120));
        let (px, py) = (rng.random_range(0..w), rng.random_range(0..h));
        let colour = [rng.random_range(20..240_u8), rng.random_range(20..240), rng.random_range(20..240)];
        let stripes = rng.random_bool(0.4);
        for y in py..(py + ph).min(h) {
            for x in px..(px + pw).min(w) {
                let shade = if stripes && ((x - px) / 6) % 2 == 0 { 0.7 } else { 1.0 };
                let n = 1.0 + 0.15 * value_noise(&lattice, x as f32 * 0.09, y as f32 * 0.09);
                img.put_pixel(x, y, Rgb(colour.map(|c| (f32::from(c) * shade * n).clamp(0.0, 255.0) as u8)));
            }
        }
    }
    img
}

/// Smoothly interpolated lattice noise in [-1, 1], periodic over the 64 x 64 lattice.
fn value_noise(lattice: &[f32], x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (tx, ty) = (x - x0, y - y0);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let at = |i: f32, j: f32| lattice[(i.rem_euclid(64.0) as usize) + 64 * (j.rem_euclid(64.0) as usize)];
    let top = at(x0, y0) * (1.0 - sx) + at(x0 + 1.0, y0) * sx;
    let bottom = at(x0, y0 + 1.0) * (1.0 - sx) + at(x0 + 1.0, y0 + 1.0) * sx;
    top * (1.0 - sy) + bottom * sy
}
