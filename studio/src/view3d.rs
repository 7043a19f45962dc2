//! The 3D view: the mesh, every frame's camera as a frustum, the ground-truth trajectory when the scan
//! has one, the selected frame highlighted. Orbit by dragging, pan by right / middle / Shift dragging,
//! zoom by scrolling, double-click to reset. With wgpu (the
//! studio's renderer) the mesh is drawn as shaded triangles by `view3d_gpu`; without it (another
//! renderer, or a test harness without one) egui's painter draws the mesh as coloured points.

use crate::view3d_gpu::{self, GpuLines, GpuMesh, ViewCamera};
use eframe::egui;
use fmov_core::eval::align_trajectory;
use fmov_core::mesh::TriMesh;
use nalgebra::{Isometry3, Point3, Rotation3, Similarity3, Vector3};
use std::sync::Arc;

/// At most this many mesh vertices are drawn.
const MAX_POINTS: usize = 6000;

/// What the view shows, already in one frame (the ground truth's when there is one).
#[derive(Debug, Clone, Default)]
pub struct Scene {
    points: Vec<(Point3<f64>, egui::Color32)>,
    /// Camera centre and camera-to-scene rotation per frame (None: no estimate).
    cameras: Vec<Option<(Point3<f64>, Rotation3<f64>)>>,
    truth: Vec<Point3<f64>>,
    centre: Point3<f64>,
    radius: f64,
    /// Virtual-camera poses during training (drawn blue), rather than real-camera ones (green).
    live: bool,
    /// The whole mesh for the GPU view.
    gpu_mesh: Arc<GpuMesh>,
}

impl Scene {
    /// The result's mesh and poses, aligned onto the ground truth (Sim(3) on the camera centres)
    /// when it is given.
    pub fn new(mesh: &TriMesh, poses: &[Option<Isometry3<f64>>], truth: Option<&[Isometry3<f64>]>) -> Self {
        let align = truth.and_then(|t| align_trajectory(poses, t)).unwrap_or_else(Similarity3::identity);
        let stride = mesh.positions.len().div_ceil(MAX_POINTS).max(1);
        let points = mesh
            .positions
            .iter()
            .enumerate()
            .step_by(stride)
            .map(|(i, p)| {
                let c = mesh.colors.as_ref().map_or([200, 200, 200], |c| c[i]);
                (align.transform_point(p), egui::Color32::from_rgb(c[0], c[1], c[2]))
            })
            .collect();
        let cameras = poses
            .iter()
            .map(|p| {
                p.map(|p| {
                    let inv = p.inverse();
                    let centre = align.transform_point(&Point3::from(inv.translation.vector));
                    (centre, align.isometry.rotation.to_rotation_matrix() * inv.rotation.to_rotation_matrix())
                })
            })
            .collect();
        let truth: Vec<Point3<f64>> =
            truth.map(|t| t.iter().map(|g| Point3::from(g.inverse().translation.vector)).collect()).unwrap_or_default();
        let positions: Vec<Point3<f64>> = mesh.positions.iter().map(|p| align.transform_point(p)).collect();
        let normals: Vec<Vector3<f64>> = mesh.vertex_normals().iter().map(|n| align.isometry.rotation * n).collect();
        let colours = mesh.colors.clone().unwrap_or_default();
        let gpu_mesh = Arc::new(GpuMesh::new(&positions, &normals, &colours, &mesh.triangles));
        let mut scene = Self { points, cameras, truth, centre: Point3::origin(), radius: 1.0, live: false, gpu_mesh };
        scene.frame_everything();
        scene
    }

    /// What progressive training has so far: its shape and each added frame's virtual-camera pose.
    pub fn live(mesh: &TriMesh, virtual_poses: &[Option<Isometry3<f64>>]) -> Self {
        Self { live: true, ..Self::new(mesh, virtual_poses, None) }
    }

    fn frame_everything(&mut self) {
        let all: Vec<Point3<f64>> = self
            .points
            .iter()
            .map(|(p, _)| *p)
            .chain(self.cameras.iter().flatten().map(|(c, _)| *c))
            .chain(self.truth.iter().copied())
            .collect();
        if all.is_empty() {
            return;
        }
        let n = all.len() as f64;
        self.centre = Point3::from(all.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n);
        self.radius = all.iter().map(|p| (p - self.centre).norm()).fold(1e-6, f64::max);
    }

    pub fn cameras(&self) -> usize {
        self.cameras.iter().flatten().count()
    }
}

/// The orbit camera of the view.
#[derive(Debug, Clone, Copy)]
pub struct Orbit {
    yaw: f64,
    pitch: f64,
    zoom: f64,
    /// Where the view looks, from the scene's centre (scene units).
    pan: Vector3<f64>,
}

impl Default for Orbit {
    fn default() -> Self {
        Self { yaw: 0.6, pitch: -0.4, zoom: 1.8, pan: Vector3::zeros() }
    }
}

/// A line segment of the view in scene coordinates, with its colour and width (points; the GPU view
/// draws every line one pixel wide).
type Segment = (Point3<f64>, Point3<f64>, egui::Color32, f32);

/// The trajectories and camera frustums.
fn segments(scene: &Scene, selected: usize) -> Vec<Segment> {
    let mut out = Vec::new();
    let grey = egui::Color32::from_gray(150);
    out.extend(scene.truth.windows(2).map(|w| (w[0], w[1], grey, 1.0)));
    let size = 0.08 * scene.radius;
    for (i, camera) in scene.cameras.iter().enumerate() {
        let Some((centre, rotation)) = camera else { continue };
        let highlight = i == selected;
        let colour = match (highlight, scene.live) {
            (true, _) => egui::Color32::YELLOW,
            (false, true) => egui::Color32::from_rgb(80, 150, 255),
            (false, false) => egui::Color32::from_rgb(70, 190, 90),
        };
        let (width, s) = if highlight { (2.0, 2.0 * size) } else { (0.8, size) };
        let corners: Vec<Point3<f64>> = [(-1.0, -0.75), (1.0, -0.75), (1.0, 0.75), (-1.0, 0.75)]
            .iter()
            .map(|&(x, y)| centre + rotation * Vector3::new(x, y, 1.5) * s)
            .collect();
        for j in 0..4 {
            out.push((*centre, corners[j], colour, width));
            out.push((corners[j], corners[(j + 1) % 4], colour, width));
        }
    }
    out
}

/// Draws `scene` into the available space; `selected` is highlighted. `gpu`: the wgpu resources of
/// `view3d_gpu` are installed.
pub fn show(ui: &mut egui::Ui, scene: &Scene, orbit: &mut Orbit, selected: usize, gpu: bool) {
    let size = ui.available_size();
    let (rect, response) = ui.allocate_exact_size(size, egui::Sense::click_and_drag());
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Canvas, true, "3D view"));
    let view = Rotation3::from_euler_angles(orbit.pitch, 0.0, 0.0) * Rotation3::from_euler_angles(0.0, orbit.yaw, 0.0);
    // Focal length in points: the projection the painter and the GPU view share.
    let focal = f64::from(rect.width().min(rect.height())) * 0.45 * orbit.zoom;
    let distance = 3.0 * scene.radius;
    // Left drag orbits; right or middle drag (or Shift + drag) pans, moving what is under the pointer
    // with it (at the depth of the centre); scrolling zooms.
    let panning = response.dragged_by(egui::PointerButton::Secondary)
        || response.dragged_by(egui::PointerButton::Middle)
        || (response.dragged() && ui.input(|i| i.modifiers.shift));
    if panning {
        let d = response.drag_delta();
        let shift = Vector3::new(f64::from(d.x), f64::from(d.y), 0.0) * (distance / focal);
        orbit.pan -= view.inverse() * shift;
    } else if response.dragged() {
        let d = response.drag_delta();
        orbit.yaw += f64::from(d.x) * 0.01;
        orbit.pitch = (orbit.pitch + f64::from(d.y) * 0.01).clamp(-1.5, 1.5);
    }
    if response.hovered() {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        orbit.zoom = (orbit.zoom * (1.0 + f64::from(scroll) * 0.002)).clamp(0.2, 10.0);
    }
    if response.double_clicked() {
        *orbit = Orbit::default();
    }
    let centre = scene.centre + orbit.pan;
    let lines = segments(scene, selected);
    if gpu {
        let mut gpu_lines = GpuLines {
            key: scene.gpu_mesh.id.wrapping_mul(1_000_003).wrapping_add(selected as u64),
            vertices: Vec::new(),
        };
        for (a, b, colour, _) in &lines {
            gpu_lines.segment(*a, *b, *colour);
        }
        let camera =
            ViewCamera::new(&view, &centre, distance, focal, [f64::from(rect.width()), f64::from(rect.height())]);
        ui.painter().add(view3d_gpu::callback(
            rect,
            scene.gpu_mesh.clone(),
            Arc::new(gpu_lines),
            camera,
            ui.ctx().pixels_per_point(),
        ));
        return;
    }
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 0.0, egui::Color32::from_gray(25));
    let project = |p: &Point3<f64>| -> Option<egui::Pos2> {
        let q = view * (p - centre);
        let z = q.z + distance;
        (z > 1e-6).then(|| rect.center() + egui::vec2((focal * q.x / z) as f32, (focal * q.y / z) as f32))
    };
    for (p, colour) in &scene.points {
        if let Some(s) = project(p) {
            painter.circle_filled(s, 1.2, *colour);
        }
    }
    for (a, b, colour, width) in lines {
        if let (Some(a), Some(b)) = (project(&a), project(&b)) {
            painter.line_segment([a, b], egui::Stroke::new(width, colour));
        }
    }
}
