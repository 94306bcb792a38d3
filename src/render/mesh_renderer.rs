//! [`MeshRenderer`]: the pipeline that draws [`MeshDraw`]s, built once per colour format.

use glam::{Mat3, Mat4};
use wgpu::util::DeviceExt as _;

use super::camera::Camera;
use super::draw::{Lighting, MeshDraw};
use super::error::RenderError;
use super::gpu_mesh::MeshVertex;
use super::pipeline_builder::{DepthTest, PipelineDesc, pipeline_layout, uniform_entry, wgsl_module};

const SHADER_SOURCE: &str = include_str!("../../shaders/mesh.wgsl");

/// `Frame` in `shaders/mesh.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct FrameUniform {
    clip_from_camera: [[f32; 4]; 4],
    to_key_light_in_camera: [f32; 4],
    light_strengths: [f32; 4],
}

/// `Draw` in `shaders/mesh.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DrawUniform {
    camera_from_object: [[f32; 4]; 4],
    normal_camera_from_object: [[f32; 4]; 4],
}

/// The mesh pipeline for one colour format (with
/// [`DEPTH_FORMAT`](super::formats::DEPTH_FORMAT) depth), and its layouts.
///
/// Long-lived: build it once per target format and reuse it every frame.
#[derive(Debug)]
pub struct MeshRenderer {
    pipeline: wgpu::RenderPipeline,
    frame_layout: wgpu::BindGroupLayout,
    draw_layout: wgpu::BindGroupLayout,
    colour_format: wgpu::TextureFormat,
    /// Distance between consecutive [`DrawUniform`]s in the per-draw buffer.
    draw_stride: u64,
}

/// What one frame of mesh drawing needs on the GPU, made by [`MeshRenderer::prepare`] before the
/// render pass and used by [`MeshRenderer::paint`] inside it.
#[derive(Debug)]
pub struct PreparedMeshes {
    frame_bind_group: wgpu::BindGroup,
    draw_bind_group: wgpu::BindGroup,
    draws: Vec<PreparedDraw>,
}

#[derive(Debug)]
struct PreparedDraw {
    vertex_buffer: wgpu::Buffer,
    index_buffer: wgpu::Buffer,
    index_count: u32,
    uniform_offset: u32,
}

impl MeshRenderer {
    pub fn new(device: &wgpu::Device, colour_format: wgpu::TextureFormat) -> Self {
        let shader = wgsl_module(device, "mesh.wgsl", SHADER_SOURCE);
        let uniform = |size: usize, has_dynamic_offset: bool| {
            uniform_entry(0, wgpu::ShaderStages::VERTEX_FRAGMENT, Some(size as u64), has_dynamic_offset)
        };
        let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("mesh frame"),
            entries: &[uniform(size_of::<FrameUniform>(), false)],
        });
        let draw_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("mesh draw"),
            entries: &[uniform(size_of::<DrawUniform>(), true)],
        });
        let layout = pipeline_layout(device, "mesh", &[&frame_layout, &draw_layout]);
        // Not culled (the default): meshes may be open or inconsistently wound, both sides are drawn.
        let pipeline = PipelineDesc {
            vertex_buffers: &[Some(MeshVertex::layout())],
            depth: Some(DepthTest { write: true, compare: wgpu::CompareFunction::Less }),
            ..PipelineDesc::new("mesh", &layout, &shader, colour_format)
        }
        .build(device);
        let alignment = u64::from(device.limits().min_uniform_buffer_offset_alignment);
        let draw_stride = (size_of::<DrawUniform>() as u64).next_multiple_of(alignment);
        Self { pipeline, frame_layout, draw_layout, colour_format, draw_stride }
    }

    /// The colour format of targets this pipeline can draw into.
    pub fn colour_format(&self) -> wgpu::TextureFormat {
        self.colour_format
    }

    /// Uploads the camera, lights and per-draw transforms for `draws` seen by `camera`.
    pub fn prepare(
        &self,
        device: &wgpu::Device,
        camera: &Camera,
        lighting: &Lighting,
        draws: &[MeshDraw<'_>],
    ) -> Result<PreparedMeshes, RenderError> {
        camera.validate()?;
        let Lighting { ambient, key, to_key_light_in_camera, headlight } = *lighting;
        let frame = FrameUniform {
            clip_from_camera: camera.clip_from_camera().to_cols_array_2d(),
            to_key_light_in_camera: to_key_light_in_camera.normalize_or_zero().extend(0.0).to_array(),
            light_strengths: [ambient, key, headlight, 0.0],
        };
        let frame_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("mesh frame"),
            contents: bytemuck::bytes_of(&frame),
            usage: wgpu::BufferUsages::UNIFORM,
        });

        // One stride-aligned slot per draw (at least one, so the buffer is never empty).
        let stride = self.draw_stride as usize;
        let mut draw_bytes = vec![0u8; stride * draws.len().max(1)];
        for (i, draw) in draws.iter().enumerate() {
            let camera_from_object = Mat4::from(camera.camera_from_world * draw.world_from_object);
            let mut normal_camera_from_object =
                Mat4::from_mat3(Mat3::from_mat4(camera_from_object).inverse().transpose());
            if !normal_camera_from_object.is_finite() {
                // A degenerate (flattening) transform: keep shading defined.
                normal_camera_from_object = Mat4::IDENTITY;
            }
            let uniform = DrawUniform {
                camera_from_object: camera_from_object.to_cols_array_2d(),
                normal_camera_from_object: normal_camera_from_object.to_cols_array_2d(),
            };
            draw_bytes[i * stride..][..size_of::<DrawUniform>()]
                .copy_from_slice(bytemuck::bytes_of(&uniform));
        }
        let draw_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("mesh draws"),
            contents: &draw_bytes,
            usage: wgpu::BufferUsages::UNIFORM,
        });

        let frame_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("mesh frame"),
            layout: &self.frame_layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: frame_buffer.as_entire_binding() }],
        });
        let draw_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("mesh draws"),
            layout: &self.draw_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &draw_buffer,
                    offset: 0,
                    size: wgpu::BufferSize::new(size_of::<DrawUniform>() as u64),
                }),
            }],
        });
        let draws = draws
            .iter()
            .enumerate()
            .map(|(i, draw)| PreparedDraw {
                vertex_buffer: draw.mesh.vertex_buffer.clone(),
                index_buffer: draw.mesh.index_buffer.clone(),
                index_count: draw.mesh.index_count,
                uniform_offset: (i * stride) as u32,
            })
            .collect();
        Ok(PreparedMeshes { frame_bind_group, draw_bind_group, draws })
    }

    /// Records the draws of `prepared` into `pass`, whose colour target must have
    /// [`Self::colour_format`] and whose depth target
    /// [`DEPTH_FORMAT`](super::formats::DEPTH_FORMAT).
    pub fn paint(&self, pass: &mut wgpu::RenderPass<'_>, prepared: &PreparedMeshes) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &prepared.frame_bind_group, &[]);
        for draw in &prepared.draws {
            pass.set_bind_group(1, &prepared.draw_bind_group, &[draw.uniform_offset]);
            pass.set_vertex_buffer(0, draw.vertex_buffer.slice(..));
            pass.set_index_buffer(draw.index_buffer.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..draw.index_count, 0, 0..1);
        }
    }
}
