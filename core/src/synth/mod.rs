//! Synthetic scans: a textured mesh turned in front of a camera by a person, rendered on the CPU into
//! a scan folder with ground truth (`fmov synth`).
//!
//! Per frame: object rasterised (z-buffer, perspective-correct texture), optional hand of capsules
//! ray-cast on top, a textured wall behind; the mask is the object's *visible* pixels.

mod background;
pub mod motion;
pub mod occluder;
pub mod raster;
pub mod texture;

use crate::camera::{Camera, Intrinsics};
use crate::mesh::TriMesh;
use crate::scan::{ScanError, ScanWriter};
use background::Background;
use image::{GrayImage, Luma, Rgb, RgbImage};
use motion::{MotionSpec, SpeedSpec, head_motion, object_motion};
use nalgebra::{Isometry3, Point3, Vector3};
use occluder::{Capsule, Hand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use thiserror::Error;

/// Largest image side `synth` renders (keeps buffers addressable and memory bounded).
pub const MAX_SIDE: u32 = 8192;

/// Settings of a synthetic scan.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SynthOptions {
    pub frames: usize,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    /// fx = fy, pixels.
    pub focal: f64,
    /// Finger-like occluders that hold the object and re-grasp halfway.
    pub occluder: bool,
    /// Head-like motion of the camera.
    pub moving_camera: bool,
    /// Standard deviation of sensor noise, in 8-bit grey levels.
    pub noise: f32,
    /// Write frames as JPEG of this quality (1-100) instead of PNG (masks stay PNG).
    #[serde(default)]
    pub jpeg_quality: Option<u8>,
    /// How much the turn's speed varies, as a fraction of its mean (0: steady; below 1).
    #[serde(default)]
    pub speed_variation: f64,
    /// The object's total turn in degrees (None: [`motion::total_rotation_deg`]).
    #[serde(default)]
    pub turn_degrees: Option<f64>,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            frames: 100,
            seed: 0,
            width: 640,
            height: 480,
            focal: 614.0,
            occluder: false,
            moving_camera: false,
            noise: 1.5,
            jpeg_quality: None,
            speed_variation: 0.0,
            turn_degrees: None,
        }
    }
}

#[derive(Debug, Error)]
pub enum SynthError {
    #[error("invalid options: {reason}")]
    InvalidOptions { reason: String },
    #[error("the mesh is degenerate (bounding sphere radius {radius} m); is it in metres?")]
    DegenerateMesh { radius: f64 },
    #[error(
        "frame {frame}: the object does not fit in a {width} x {height} view at focal {focal}; use a larger image or a smaller focal length"
    )]
    DoesNotFit { frame: usize, width: u32, height: u32, focal: f64 },
    #[error(transparent)]
    Scan(#[from] ScanError),
}

/// What a finished synthetic scan holds.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    pub frames: usize,
    pub object_to_camera: Vec<Isometry3<f64>>,
    /// Visible object pixels per frame.
    pub mask_areas: Vec<u64>,
}

/// Renders a scan of `mesh` into `out` (which must not hold a scan unless `overwrite`).
/// `progress` is called with the number of frames written so far.
pub fn synthesize(
    mesh: &TriMesh,
    options: &SynthOptions,
    out: &Path,
    overwrite: bool,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SynthSummary, SynthError> {
    let scene = Scene::new(mesh, options)?;
    let camera = Camera::pinhole(scene.intrinsics);
    let writer = ScanWriter::create(out, &camera, overwrite)?;
    let done = AtomicUsize::new(0);
    let areas = (0..options.frames)
        .into_par_iter()
        .map(|i| {
            let (frame, mask) = scene.render(i);
            match options.jpeg_quality {
                Some(q) => writer.write_frame_jpeg(i, &frame, q)?,
                None => writer.write_frame(i, &frame)?,
            }
            writer.write_mask(i, &mask)?;
            progress(done.fetch_add(1, Ordering::Relaxed) + 1);
            Ok(mask.pixels().filter(|p| p.0[0] > 127).count() as u64)
        })
        .collect::<Result<Vec<u64>, ScanError>>()?;
    writer.write_gt(&scene.object_to_camera, mesh)?;
    let settings = serde_json::to_string_pretty(options).unwrap_or_default();
    std::fs::write(out.join("synth.json"), settings).map_err(ScanError::io(out.join("synth.json")))?;
    Ok(SynthSummary { frames: options.frames, object_to_camera: scene.object_to_camera, mask_areas: areas })
}

/// Frames `indices` of the scan [`synthesize`] would write with `options` (image and mask of the
/// visible object each), rendered in memory: a few frames of a long scan without the rest.
pub fn render_frames(
    mesh: &TriMesh,
    options: &SynthOptions,
    indices: &[usize],
) -> Result<Vec<(RgbImage, GrayImage)>, SynthError> {
    let scene = Scene::new(mesh, options)?;
    Ok(indices.par_iter().filter(|&&i| i < options.frames).map(|&i| scene.render(i)).collect())
}

/// Everything fixed over a sequence: geometry, motion, hands and background.
struct Scene<'a> {
    mesh: &'a TriMesh,
    normals: Vec<Vector3<f64>>,
    intrinsics: Intrinsics,
    object_to_camera: Vec<Isometry3<f64>>,
    camera_to_world: Vec<Isometry3<f64>>,
    /// Hands in the object frame: the first grasp, then the re-grasp from halfway on.
    hands: Vec<Hand>,
    background: Background,
    seed: u64,
    noise: f32,
    frames: usize,
}

impl<'a> Scene<'a> {
    fn new(mesh: &'a TriMesh, o: &SynthOptions) -> Result<Self, SynthError> {
        let size_ok = (16..=MAX_SIDE).contains(&o.width) && (16..=MAX_SIDE).contains(&o.height);
        let focal_ok = o.focal.is_finite() && o.focal > 0.0;
        let noise_ok = o.noise.is_finite() && o.noise >= 0.0;
        let speed_ok = (0.0..1.0).contains(&o.speed_variation);
        let turn_ok = o.turn_degrees.is_none_or(|t| t.is_finite() && t > 0.0);
        let valid = o.frames > 0 && size_ok && focal_ok && noise_ok && speed_ok && turn_ok;
        if !valid {
            return Err(SynthError::InvalidOptions {
                reason: format!(
                    "frames {} (>= 1), size {} x {} (16 to {MAX_SIDE} px a side), focal {} (> 0), noise {} (>= 0), speed variation {} (0 to below 1), turn {:?} degrees (> 0)",
                    o.frames, o.width, o.height, o.focal, o.noise, o.speed_variation, o.turn_degrees
                ),
            });
        }
        let mut k = Intrinsics::ho3d_like(o.width, o.height);
        k.fx = o.focal;
        k.fy = o.focal;
        let (lo, hi) = mesh.bounds();
        let centre = Point3::from((lo.coords + hi.coords) * 0.5);
        let radius = mesh.positions.iter().map(|p| (p - centre).norm()).fold(0.0, f64::max);
        if radius.is_nan() || radius <= 1e-4 {
            return Err(SynthError::DegenerateMesh { radius });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
        // The object's bounding sphere spans about 45 % of the image's shorter side.
        let short = f64::from(o.width.min(o.height));
        let distance = o.focal * 2.0 * radius / (0.45 * short);
        let half_x = (f64::from(o.width) / 2.0) / o.focal;
        let half_y = (f64::from(o.height) / 2.0) / o.focal;
        let sphere = radius / distance;
        let camera_room = if o.moving_camera { 0.07 } else { 0.0 };
        let spec = MotionSpec {
            frames: o.frames,
            centre,
            radius,
            distance,
            reach_x: ((half_x - sphere) * 0.8 - camera_room).max(0.0),
            reach_y: ((half_y - sphere) * 0.8 - camera_room).max(0.0),
            // Its own random stream, so that a steady turn's scans stay what they were.
            speed: SpeedSpec { variation: o.speed_variation, seed: o.seed ^ 0x5eed_5eed_0bad_cafe },
            turn_degrees: o.turn_degrees.unwrap_or_else(|| motion::total_rotation_deg(o.frames)),
        };
        let (object_to_world, hold_axis) = object_motion(&spec, &mut rng);
        let camera_to_world =
            if o.moving_camera { head_motion(o.frames, &mut rng) } else { vec![Isometry3::identity(); o.frames] };
        let object_to_camera: Vec<_> =
            object_to_world.iter().zip(&camera_to_world).map(|(ow, cw)| cw.inverse() * ow).collect();
        for (frame, pose) in object_to_camera.iter().enumerate() {
            let c = pose.transform_point(&centre);
            let fits = c.z > radius * 1.5
                && (c.x / c.z).abs() + sphere * 1.1 < half_x
                && (c.y / c.z).abs() + sphere * 1.1 < half_y;
            if !fits {
                return Err(SynthError::DoesNotFit { frame, width: o.width, height: o.height, focal: o.focal });
            }
        }
        let hands = if o.occluder {
            let first = Hand::grasp(mesh, &centre, radius, &hold_axis, &mut rng);
            // The same person re-grasps: same skin.
            let second = Hand { skin: first.skin, ..Hand::grasp(mesh, &centre, radius, &-hold_axis, &mut rng) };
            vec![first, second]
        } else {
            Vec::new()
        };
        let background = Background::new(&mut rng, distance + 0.9);
        Ok(Self {
            mesh,
            normals: mesh.vertex_normals(),
            intrinsics: k,
            object_to_camera,
            camera_to_world,
            hands,
            background,
            seed: o.seed,
            noise: o.noise,
            frames: o.frames,
        })
    }

    /// The hand holding the object in frame `i`, in camera coordinates.
    fn hand_capsules(&self, i: usize) -> (Vec<Capsule>, [f32; 3]) {
        let Some(hand) = self.hands.get(if i * 2 < self.frames { 0 } else { 1 }) else { return (Vec::new(), [0.0; 3]) };
        (hand.capsules.iter().map(|c| c.transformed(&self.object_to_camera[i])).collect(), hand.skin)
    }

    /// Frame `i`: the RGB image and the mask of the visible object.
    fn render(&self, i: usize) -> (RgbImage, GrayImage) {
        let k = &self.intrinsics;
        let pose = &self.object_to_camera[i];
        let g = raster::rasterise(self.mesh, pose, k);
        let (capsules, skin) = self.hand_capsules(i);
        let boxes: Vec<_> = capsules.iter().map(|c| screen_box(c, k)).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ (0x9e37_79b9_7f4a_7c15_u64.wrapping_mul(i as u64 + 1)));
        let mut frame = RgbImage::new(k.width, k.height);
        let mut mask = GrayImage::new(k.width, k.height);
        for y in 0..k.height {
            for x in 0..k.width {
                let idx = (y * k.width + x) as usize;
                let dir = Vector3::new((f64::from(x) - k.cx) / k.fx, (f64::from(y) - k.cy) / k.fy, 1.0).normalize();
                let mut colour = None;
                let mut depth = f64::from(g.depth[idx]);
                // Hand: nearest capsule hit in front of the object.
                for (c, b) in capsules.iter().zip(&boxes) {
                    if x < b.0 || x > b.2 || y < b.1 || y > b.3 {
                        continue;
                    }
                    if let Some((t, n)) = c.intersect(&dir) {
                        let z = t * dir.z;
                        if z < depth {
                            depth = z;
                            colour = Some(raster::lit(skin, &n, &dir));
                        }
                    }
                }
                if colour.is_none() && g.triangle[idx] != u32::MAX {
                    mask.put_pixel(x, y, Luma([255]));
                    colour = Some(raster::shade(
                        self.mesh,
                        &self.normals,
                        &pose.rotation,
                        g.triangle[idx],
                        g.bary[idx],
                        &dir,
                    ));
                }
                let c = colour.unwrap_or_else(|| self.background.colour(&self.camera_to_world[i], &dir));
                let noisy = c.map(|v| {
                    let n: f32 = if self.noise > 0.0 { gaussian(&mut rng) * self.noise } else { 0.0 };
                    (v * 255.0 + n).round().clamp(0.0, 255.0) as u8
                });
                frame.put_pixel(x, y, Rgb(noisy));
            }
        }
        (frame, mask)
    }
}

/// Conservative pixel bounds (x0, y0, x1, y1) of a capsule's projection.
fn screen_box(c: &Capsule, k: &Intrinsics) -> (u32, u32, u32, u32) {
    let (lo, hi) = c.bounds();
    if lo.z <= 1e-3 {
        return (0, 0, k.width, k.height);
    }
    let mut b = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for corner in 0..8 {
        let p = Point3::new(
            if corner & 1 == 0 { lo.x } else { hi.x },
            if corner & 2 == 0 { lo.y } else { hi.y },
            if corner & 4 == 0 { lo.z } else { hi.z },
        );
        let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
        b = (b.0.min(u), b.1.min(v), b.2.max(u), b.3.max(v));
    }
    let clamp = |v: f64, max: u32| v.clamp(0.0, f64::from(max)) as u32;
    (clamp(b.0.floor(), k.width), clamp(b.1.floor(), k.height), clamp(b.2.ceil(), k.width), clamp(b.3.ceil(), k.height))
}

/// Standard normal sample (Box-Muller).
fn gaussian(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}
