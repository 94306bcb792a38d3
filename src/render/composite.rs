//! [`CompositeRenderer`]: meshes in egui's conventions drawn into a window's render pass that
//! somebody else owns (the editor's egui pass, from paint callbacks), with a fragment shader
//! that costs little per pixel on a CPU rasterizer (`shaders/composite.wgsl`).
//!
//! A [`CompositeVertex`] is egui's vertex as plain data: a position in points, texture
//! coordinates and a premultiplied sRGBA colour. The vertex stage and the blending are egui's,
//! the texture is read texel by texel (nearest, as egui's predictable filtering), so a mesh drawn
//! here gives the pixels egui gives for it; what is left out is egui's general fragment shader.
//! Meshes without a texture read a white texel (as egui's fills read the font atlas's).
//!
//! Like the other renderers: build once per target format, prepare before the pass
//! ([`CompositeRenderer::prepare_mesh`], [`CompositeRenderer::set_screen`]), paint inside it
//! ([`CompositeRenderer::paint_mesh`]). The pass must have no depth attachment and one sample
//! per pixel.

use wgpu::util::DeviceExt as _;

use super::pipeline_builder::{PipelineDesc, pipeline_layout, texture_entry, uniform_entry, wgsl_module};

const SHADER_SOURCE: &str = include_str!("../../shaders/composite.wgsl");

/// One vertex in egui's layout (`pos`, `uv`, `color` of `epaint::Vertex`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CompositeVertex {
    /// Screen position, points from the top-left corner.
    pub pos: [f32; 2],
    /// Texture coordinates, 0..1 over the texture.
    pub uv: [f32; 2],
    /// Premultiplied sRGBA bytes, red in the lowest byte.
    pub colour: u32,
}

impl CompositeVertex {
    const ATTRIBUTES: [wgpu::VertexAttribute; 3] =
        wgpu::vertex_attr_array![0 => Float32x2, 1 => Float32x2, 2 => Uint32];
}

/// egui-wgpu's blending: premultiplied colour, alpha accumulated towards opaque.
const COMPOSITE_BLEND: wgpu::BlendState = wgpu::BlendState {
    color: wgpu::BlendComponent {
        src_factor: wgpu::BlendFactor::One,
        dst_factor: wgpu::BlendFactor::OneMinusSrcAlpha,
        operation: wgpu::BlendOperation::Add,
    },
    alpha: wgpu::BlendComponent {
        src_factor: wgpu::BlendFactor::OneMinusDstAlpha,
        dst_factor: wgpu::BlendFactor::One,
        operation: wgpu::BlendOperation::Add,
    },
};

/// The pipeline for one colour format, its layouts, the screen uniform and a white texture.
#[derive(Debug)]
pub struct CompositeRenderer {
    pipeline: wgpu::RenderPipeline,
    texture_layout: wgpu::BindGroupLayout,
    screen: wgpu::Buffer,
    screen_bind_group: wgpu::BindGroup,
    white: wgpu::BindGroup,
    colour_format: wgpu::TextureFormat,
}

/// A mesh and its texture on the GPU, ready to paint.
#[derive(Clone, Debug)]
pub struct PreparedMesh {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    texture: wgpu::BindGroup,
}

impl CompositeRenderer {
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, colour_format: wgpu::TextureFormat) -> Self {
        let shader = wgsl_module(device, "composite.wgsl", SHADER_SOURCE);
        let screen_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("composite screen"),
            entries: &[uniform_entry(0, wgpu::ShaderStages::VERTEX, None, false)],
        });
        let texture_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("composite texture"),
            entries: &[texture_entry(0, false)],
        });
        let layout = pipeline_layout(device, "composite", &[&screen_layout, &texture_layout]);
        // No depth attachment (the default), as in egui's pass.
        let pipeline = PipelineDesc {
            vertex_buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: size_of::<CompositeVertex>() as wgpu::BufferAddress,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &CompositeVertex::ATTRIBUTES,
            })],
            blend: Some(COMPOSITE_BLEND),
            ..PipelineDesc::new("composite", &layout, &shader, colour_format)
        }
        .build(device);
        let screen = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("composite screen"),
            size: 16,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let screen_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("composite screen"),
            layout: &screen_layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: screen.as_entire_binding() }],
        });
        let white = device.create_texture_with_data(
            queue,
            &wgpu::TextureDescriptor {
                label: Some("composite white"),
                size: wgpu::Extent3d { width: 1, height: 1, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Rgba8Unorm,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            },
            wgpu::util::TextureDataOrder::LayerMajor,
            &[255; 4],
        );
        let white =
            Self::texture_bind_group(device, &texture_layout, &white.create_view(&Default::default()));
        Self { pipeline, texture_layout, screen, screen_bind_group, white, colour_format }
    }

    fn texture_bind_group(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        view: &wgpu::TextureView,
    ) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("composite texture"),
            layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::TextureView(view),
            }],
        })
    }

    /// The colour format of targets this pipeline draws into.
    pub fn colour_format(&self) -> wgpu::TextureFormat {
        self.colour_format
    }

    /// Uploads a mesh (`indices` into `vertices`, three per triangle) with `texture` (a 2D float
    /// texture; `None`: white).
    pub fn prepare_mesh(
        &self,
        device: &wgpu::Device,
        vertices: &[CompositeVertex],
        indices: &[u32],
        texture: Option<&wgpu::TextureView>,
    ) -> PreparedMesh {
        let buffer = |label, contents: &[u8], usage| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage,
            })
        };
        PreparedMesh {
            vertices: buffer(
                "composite vertices",
                bytemuck::cast_slice(vertices),
                wgpu::BufferUsages::VERTEX,
            ),
            indices: buffer("composite indices", bytemuck::cast_slice(indices), wgpu::BufferUsages::INDEX),
            index_count: indices.len() as u32,
            texture: match texture {
                Some(view) => Self::texture_bind_group(device, &self.texture_layout, view),
                None => self.white.clone(),
            },
        }
    }

    /// Writes the screen size for this frame's meshes (before the pass): the target's size in
    /// pixels over the pixels per point, as egui-wgpu computes it.
    pub fn set_screen(&self, queue: &wgpu::Queue, size_in_pixels: [u32; 2], pixels_per_point: f32) {
        let points = size_in_pixels.map(|s| s as f32 / pixels_per_point);
        queue.write_buffer(&self.screen, 0, bytemuck::cast_slice(&[points[0], points[1], 0.0, 0.0]));
    }

    /// Draws `mesh` into `pass`, whose target is `size_in_pixels`: sets the viewport to the whole
    /// target (vertex positions are screen positions) and keeps the pass's scissor.
    pub fn paint_mesh(&self, pass: &mut wgpu::RenderPass<'_>, mesh: &PreparedMesh, size_in_pixels: [u32; 2]) {
        if mesh.index_count == 0 {
            return;
        }
        pass.set_viewport(0.0, 0.0, size_in_pixels[0] as f32, size_in_pixels[1] as f32, 0.0, 1.0);
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.screen_bind_group, &[]);
        pass.set_bind_group(1, &mesh.texture, &[]);
        pass.set_vertex_buffer(0, mesh.vertices.slice(..));
        pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
        pass.draw_indexed(0..mesh.index_count, 0, 0..1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertex_matches_egui_layout() {
        // Two f32 pairs and one u32: egui-wgpu's 20-byte vertex stride.
        assert_eq!(size_of::<CompositeVertex>(), 20);
        assert_eq!(CompositeVertex::ATTRIBUTES.map(|a| a.offset), [0, 8, 16]);
    }
}
