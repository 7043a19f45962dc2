//! The 3D view on the GPU (wgpu through an egui paint callback): the mesh as shaded triangles with a
//! depth buffer, and the cameras and trajectories as lines. The scene is drawn into an offscreen
//! colour + depth target (egui's own render pass has no depth buffer), which `paint` then copies
//! into egui's pass. Buffers are uploaded only when the scene or the selected frame changes.

use eframe::egui;
use eframe::egui_wgpu::{self, CallbackResources, CallbackTrait, RenderState, ScreenDescriptor};
use eframe::wgpu;
use eframe::wgpu::util::DeviceExt;
use nalgebra::{Matrix4, Point3, Rotation3, Vector3};
use std::sync::Arc;

const DEPTH: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Offscreen colour holds sRGB-encoded values (as egui's colours are); the copy decodes them when the
/// final target is an sRGB format.
const COLOUR: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const BACKGROUND: f64 = 25.0 / 255.0;

const SHADER: &str = r"
struct Uniforms { mvp: mat4x4<f32>, light: vec4<f32> };
@group(0) @binding(0) var<uniform> u: Uniforms;

struct Shaded { @builtin(position) position: vec4<f32>, @location(0) colour: vec3<f32> };

@vertex
fn vs_mesh(@location(0) p: vec3<f32>, @location(1) n: vec3<f32>, @location(2) c: vec3<f32>) -> Shaded {
    var out: Shaded;
    out.position = u.mvp * vec4<f32>(p, 1.0);
    // Headlight, two-sided: the inside of an open mesh is lit too.
    out.colour = c * (0.3 + 0.7 * abs(dot(normalize(n), u.light.xyz)));
    return out;
}

@vertex
fn vs_line(@location(0) p: vec3<f32>, @location(1) c: vec3<f32>) -> Shaded {
    var out: Shaded;
    out.position = u.mvp * vec4<f32>(p, 1.0);
    out.colour = c;
    return out;
}

@fragment
fn fs_colour(v: Shaded) -> @location(0) vec4<f32> {
    return vec4<f32>(v.colour, 1.0);
}

struct Blit { @builtin(position) position: vec4<f32>, @location(0) uv: vec2<f32> };
@group(0) @binding(0) var image: texture_2d<f32>;
@group(0) @binding(1) var image_sampler: sampler;
override decode_srgb: bool = false;

@vertex
fn vs_blit(@builtin(vertex_index) i: u32) -> Blit {
    // One triangle covering the viewport.
    let xy = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u));
    var out: Blit;
    out.position = vec4<f32>(xy * 2.0 - 1.0, 0.0, 1.0);
    out.uv = vec2<f32>(xy.x, 1.0 - xy.y);
    return out;
}

@fragment
fn fs_blit(v: Blit) -> @location(0) vec4<f32> {
    let c = textureSample(image, image_sampler, v.uv);
    if decode_srgb {
        let lo = c.rgb / 12.92;
        let hi = pow((c.rgb + 0.055) / 1.055, vec3<f32>(2.4));
        return vec4<f32>(select(hi, lo, c.rgb <= vec3<f32>(0.04045)), 1.0);
    }
    return vec4<f32>(c.rgb, 1.0);
}
";

/// The mesh as the GPU draws it: position, normal and colour (0..1) per vertex, and triangle indices.
#[derive(Debug, Default)]
pub struct GpuMesh {
    /// Identifies the mesh so that it is uploaded once.
    pub id: u64,
    pub vertices: Vec<f32>,
    pub indices: Vec<u32>,
}

impl GpuMesh {
    pub fn new(
        positions: &[Point3<f64>],
        normals: &[Vector3<f64>],
        colours: &[[u8; 3]],
        triangles: &[[u32; 3]],
    ) -> Self {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        let mut vertices = Vec::with_capacity(positions.len() * 9);
        for (i, p) in positions.iter().enumerate() {
            let n = normals.get(i).copied().unwrap_or_else(Vector3::z);
            let c = colours.get(i).copied().unwrap_or([200, 200, 200]);
            vertices.extend([p.x as f32, p.y as f32, p.z as f32, n.x as f32, n.y as f32, n.z as f32]);
            vertices.extend(c.map(|v| f32::from(v) / 255.0));
        }
        Self {
            id: NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            vertices,
            indices: triangles.iter().flatten().copied().collect(),
        }
    }
}

/// Line segments (pairs of vertices: position and colour), keyed so that they are uploaded only when
/// they change.
#[derive(Debug, Default)]
pub struct GpuLines {
    pub key: u64,
    pub vertices: Vec<f32>,
}

impl GpuLines {
    pub fn segment(&mut self, a: Point3<f64>, b: Point3<f64>, colour: egui::Color32) {
        let c = [colour.r(), colour.g(), colour.b()].map(|v| f32::from(v) / 255.0);
        for p in [a, b] {
            self.vertices.extend([p.x as f32, p.y as f32, p.z as f32]);
            self.vertices.extend(c);
        }
    }
}

/// The view's camera for one frame: world -> clip, and the headlight direction in world space.
#[derive(Debug, Clone, Copy)]
pub struct ViewCamera {
    pub mvp: Matrix4<f32>,
    pub light: Vector3<f32>,
}

impl ViewCamera {
    /// The same projection as the painter view: `view` rotates the scene about `centre`, the eye sits
    /// `distance` back, `focal` is in pixels, `size` the viewport in pixels.
    pub fn new(view: &Rotation3<f64>, centre: &Point3<f64>, distance: f64, focal: f64, size: [f64; 2]) -> Self {
        let translate = view * (-centre.coords) + Vector3::new(0.0, 0.0, distance);
        let mut world_to_eye = view.to_homogeneous();
        world_to_eye.fixed_view_mut::<3, 1>(0, 3).copy_from(&translate);
        let (near, far) = (0.02 * distance, 10.0 * distance);
        let (a, b) = (far / (far - near), -far * near / (far - near));
        #[rustfmt::skip]
        let projection = Matrix4::new(
            focal / (size[0] / 2.0), 0.0, 0.0, 0.0,
            0.0, -focal / (size[1] / 2.0), 0.0, 0.0,
            0.0, 0.0, a, b,
            0.0, 0.0, 1.0, 0.0,
        );
        let light = view.inverse() * Vector3::z();
        Self { mvp: (projection * world_to_eye).cast(), light: light.cast() }
    }
}

/// Installs the view's pipelines into the renderer (once, at app creation).
pub fn install(render_state: &RenderState) {
    let resources = Resources::new(&render_state.device, render_state.target_format);
    render_state.renderer.write().callback_resources.insert(resources);
}

/// A paint callback that draws one frame of the view.
pub fn callback(
    rect: egui::Rect,
    mesh: Arc<GpuMesh>,
    lines: Arc<GpuLines>,
    camera: ViewCamera,
    pixels_per_point: f32,
) -> egui::PaintCallback {
    let size = [
        ((rect.width() * pixels_per_point).round() as u32).max(1),
        ((rect.height() * pixels_per_point).round() as u32).max(1),
    ];
    egui_wgpu::Callback::new_paint_callback(rect, ViewCallback { mesh, lines, camera, size })
}

struct ViewCallback {
    mesh: Arc<GpuMesh>,
    lines: Arc<GpuLines>,
    camera: ViewCamera,
    size: [u32; 2],
}

struct Target {
    size: [u32; 2],
    colour: wgpu::TextureView,
    depth: wgpu::TextureView,
    blit: wgpu::BindGroup,
}

struct Uploaded {
    key: u64,
    vertices: wgpu::Buffer,
    indices: Option<wgpu::Buffer>,
    count: u32,
}

struct Resources {
    mesh_pipeline: wgpu::RenderPipeline,
    line_pipeline: wgpu::RenderPipeline,
    blit_pipeline: wgpu::RenderPipeline,
    blit_layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    uniforms: wgpu::Buffer,
    uniform_group: wgpu::BindGroup,
    target: Option<Target>,
    mesh: Option<Uploaded>,
    lines: Option<Uploaded>,
}

fn bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

impl Resources {
    fn new(device: &wgpu::Device, target_format: wgpu::TextureFormat) -> Self {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("fmov 3D view"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let uniform_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("fmov 3D view uniforms"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("fmov 3D view uniforms"),
            size: 80,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let uniform_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("fmov 3D view uniforms"),
            layout: &uniform_layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: uniforms.as_entire_binding() }],
        });
        let scene_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("fmov 3D view scene"),
            bind_group_layouts: &[Some(&uniform_layout)],
            immediate_size: 0,
        });
        let depth = || wgpu::DepthStencilState {
            format: DEPTH,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::LessEqual),
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        };
        let colour_target =
            [Some(wgpu::ColorTargetState { format: COLOUR, blend: None, write_mask: wgpu::ColorWrites::ALL })];
        let scene_pipeline = |label, entry, attributes: &[wgpu::VertexAttribute], stride, topology| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&scene_layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    buffers: &[Some(wgpu::VertexBufferLayout {
                        array_stride: stride,
                        step_mode: wgpu::VertexStepMode::Vertex,
                        attributes,
                    })],
                },
                primitive: wgpu::PrimitiveState { topology, ..Default::default() },
                depth_stencil: Some(depth()),
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some("fs_colour"),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    targets: &colour_target,
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let mesh_pipeline = scene_pipeline(
            "fmov 3D view mesh",
            "vs_mesh",
            &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3],
            36,
            wgpu::PrimitiveTopology::TriangleList,
        );
        let line_pipeline = scene_pipeline(
            "fmov 3D view lines",
            "vs_line",
            &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
            24,
            wgpu::PrimitiveTopology::LineList,
        );

        let blit_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("fmov 3D view image"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let blit_pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("fmov 3D view copy"),
            bind_group_layouts: &[Some(&blit_layout)],
            immediate_size: 0,
        });
        let constants = [("decode_srgb", if target_format.is_srgb() { 1.0 } else { 0.0 })];
        let blit_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("fmov 3D view copy"),
            layout: Some(&blit_pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_blit"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_blit"),
                compilation_options: wgpu::PipelineCompilationOptions { constants: &constants, ..Default::default() },
                targets: &[Some(wgpu::ColorTargetState {
                    format: target_format,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("fmov 3D view image"),
            mag_filter: wgpu::FilterMode::Nearest,
            min_filter: wgpu::FilterMode::Nearest,
            ..Default::default()
        });
        Self {
            mesh_pipeline,
            line_pipeline,
            blit_pipeline,
            blit_layout,
            sampler,
            uniforms,
            uniform_group,
            target: None,
            mesh: None,
            lines: None,
        }
    }

    fn target(&mut self, device: &wgpu::Device, size: [u32; 2]) -> &Target {
        if self.target.as_ref().is_none_or(|t| t.size != size) {
            let texture = |label, format, usage| {
                device
                    .create_texture(&wgpu::TextureDescriptor {
                        label: Some(label),
                        size: wgpu::Extent3d { width: size[0], height: size[1], depth_or_array_layers: 1 },
                        mip_level_count: 1,
                        sample_count: 1,
                        dimension: wgpu::TextureDimension::D2,
                        format,
                        usage,
                        view_formats: &[],
                    })
                    .create_view(&wgpu::TextureViewDescriptor::default())
            };
            let colour = texture(
                "fmov 3D view colour",
                COLOUR,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            );
            let depth = texture("fmov 3D view depth", DEPTH, wgpu::TextureUsages::RENDER_ATTACHMENT);
            let blit = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("fmov 3D view image"),
                layout: &self.blit_layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&colour) },
                    wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::Sampler(&self.sampler) },
                ],
            });
            self.target = Some(Target { size, colour, depth, blit });
        }
        self.target.as_ref().expect("set above")
    }
}

fn upload(
    device: &wgpu::Device,
    slot: &mut Option<Uploaded>,
    key: u64,
    vertices: &[f32],
    floats_per_vertex: usize,
    indices: Option<&[u32]>,
) {
    if slot.as_ref().is_some_and(|u| u.key == key) {
        return;
    }
    // wgpu refuses empty buffers: an empty scene keeps one dummy vertex and draws nothing.
    let data = if vertices.is_empty() { vec![0u8; 4 * floats_per_vertex] } else { bytes(vertices) };
    let vertex_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("fmov 3D view vertices"),
        contents: &data,
        usage: wgpu::BufferUsages::VERTEX,
    });
    let (index_buffer, count) = match indices {
        Some(ix) if !ix.is_empty() && !vertices.is_empty() => {
            let data: Vec<u8> = ix.iter().flat_map(|i| i.to_le_bytes()).collect();
            let buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("fmov 3D view indices"),
                contents: &data,
                usage: wgpu::BufferUsages::INDEX,
            });
            (Some(buffer), ix.len() as u32)
        }
        Some(_) => (None, 0),
        None => (None, (vertices.len() / floats_per_vertex) as u32),
    };
    *slot = Some(Uploaded { key, vertices: vertex_buffer, indices: index_buffer, count });
}

impl CallbackTrait for ViewCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let Some(r) = resources.get_mut::<Resources>() else { return Vec::new() };
        upload(device, &mut r.mesh, self.mesh.id, &self.mesh.vertices, 9, Some(&self.mesh.indices));
        upload(device, &mut r.lines, self.lines.key, &self.lines.vertices, 6, None);
        let mut u: Vec<f32> = self.camera.mvp.as_slice().to_vec();
        u.extend([self.camera.light.x, self.camera.light.y, self.camera.light.z, 0.0]);
        queue.write_buffer(&r.uniforms, 0, &bytes(&u));
        r.target(device, self.size);
        let (Some(target), Some(mesh), Some(lines)) = (&r.target, &r.mesh, &r.lines) else { return Vec::new() };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("fmov 3D view"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &target.colour,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r: BACKGROUND, g: BACKGROUND, b: BACKGROUND, a: 1.0 }),
                    store: wgpu::StoreOp::Store,
                },
                depth_slice: None,
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &target.depth,
                depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }),
                stencil_ops: None,
            }),
            ..Default::default()
        });
        pass.set_bind_group(0, &r.uniform_group, &[]);
        if let Some(indices) = &mesh.indices {
            pass.set_pipeline(&r.mesh_pipeline);
            pass.set_vertex_buffer(0, mesh.vertices.slice(..));
            pass.set_index_buffer(indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..mesh.count, 0, 0..1);
        }
        if lines.count > 0 {
            pass.set_pipeline(&r.line_pipeline);
            pass.set_vertex_buffer(0, lines.vertices.slice(..));
            pass.draw(0..lines.count, 0..1);
        }
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        render_pass: &mut wgpu::RenderPass<'static>,
        resources: &CallbackResources,
    ) {
        let Some(r) = resources.get::<Resources>() else { return };
        let Some(target) = &r.target else { return };
        render_pass.set_pipeline(&r.blit_pipeline);
        render_pass.set_bind_group(0, &target.blit, &[]);
        render_pass.draw(0..3, 0..1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The GPU camera puts every point where the painter view does (the two views must agree, e.g.
    /// for picking), with depth inside the clip range.
    #[test]
    fn the_gpu_projection_matches_the_painter_projection() {
        let view = Rotation3::from_euler_angles(-0.4, 0.0, 0.0) * Rotation3::from_euler_angles(0.0, 0.6, 0.0);
        let centre = Point3::new(0.1, -0.2, 0.5);
        let (distance, focal, size) = (0.9, 300.0, [800.0, 500.0]);
        let camera = ViewCamera::new(&view, &centre, distance, focal, size);
        for p in [Point3::new(0.1, -0.2, 0.5), Point3::new(0.3, 0.1, 0.4), Point3::new(-0.1, -0.4, 0.7)] {
            let q = view * (p - centre);
            let z = q.z + distance;
            let painter = [focal * q.x / z, focal * q.y / z];
            let clip = camera.mvp.cast::<f64>() * p.to_homogeneous();
            let ndc = clip.xyz() / clip.w;
            let gpu = [ndc.x * size[0] / 2.0, -ndc.y * size[1] / 2.0];
            assert!((gpu[0] - painter[0]).abs() < 1e-3 && (gpu[1] - painter[1]).abs() < 1e-3, "{gpu:?} {painter:?}");
            assert!(ndc.z > 0.0 && ndc.z < 1.0, "depth {}", ndc.z);
        }
        // The headlight looks along the view direction.
        let forward = view.inverse() * Vector3::z();
        assert!((camera.light.cast::<f64>() - forward).norm() < 1e-6);
    }
}
