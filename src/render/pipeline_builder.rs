//! [`PipelineDesc`]: the one description every render pipeline of the renderer is built from, so
//! that each renderer states only what sets its pipelines apart (after re_renderer's
//! `RenderPipelineDesc`); and the few helpers for what goes around a pipeline (its shader module,
//! its layout, bind-group layout entries).
//!
//! What all of the pipelines share, and [`PipelineDesc::new`] therefore starts from:
//! - triangle lists drawn without culling: meshes may be open or inconsistently wound, and the
//!   winding of an overlay quad depends on its segment's direction, so both sides are drawn;
//! - one sample per pixel (offscreen targets and egui's window pass are single-sampled);
//! - one colour target, all channels written, not blended;
//! - no depth attachment; with one ([`DepthTest`]) it is [`DEPTH_FORMAT`] without stencil or bias;
//! - entry points `vs_main` and `fs_main` of one module, default compilation options, no
//!   pipeline cache, no multiview.
//!
//! What each pipeline sets on top of that:
//!
//! | pipeline | vertex buffers | blend | depth: write, compare |
//! | --- | --- | --- | --- |
//! | mesh | `MeshVertex`, per vertex | — | yes, `Less` |
//! | background | none (a triangle covering the viewport, from the vertex index) | — | no, `Always` |
//! | overlay, depth-tested | one instance per segment or point | straight alpha | yes, `LessEqual` |
//! | overlay, on top | one instance per segment or point | straight alpha | no, `Always` |
//! | composite | `CompositeVertex`, per vertex | egui's, premultiplied | no depth attachment |
//!
//! (The overlay's four pipelines also name their own entry points, `vs_line`/`fs_line` and
//! `vs_point`/`fs_point`.)

use super::formats::DEPTH_FORMAT;

/// How a pipeline uses the [`DEPTH_FORMAT`] depth attachment of the pass it draws in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct DepthTest {
    /// Whether fragments that pass store their depth.
    pub write: bool,
    /// Passes when `compare(fragment depth, stored depth)` holds.
    pub compare: wgpu::CompareFunction,
}

impl DepthTest {
    fn state(self) -> wgpu::DepthStencilState {
        wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(self.write),
            depth_compare: Some(self.compare),
            stencil: Default::default(),
            bias: Default::default(),
        }
    }
}

/// Everything that tells the renderer's pipelines apart; [`Self::new`] gives the shared
/// defaults (see the module doc) and struct update syntax states the rest:
///
/// ```ignore
/// let pipeline = PipelineDesc {
///     vertex_buffers: &[Some(MeshVertex::layout())],
///     depth: Some(DepthTest { write: true, compare: wgpu::CompareFunction::Less }),
///     ..PipelineDesc::new("mesh", &layout, &shader, colour_format)
/// }
/// .build(device);
/// ```
#[derive(Clone, Copy, Debug)]
pub(crate) struct PipelineDesc<'a> {
    /// Debug label of the pipeline.
    pub label: &'a str,
    pub layout: &'a wgpu::PipelineLayout,
    /// The module holding both entry points.
    pub shader: &'a wgpu::ShaderModule,
    pub vertex_entry: &'a str,
    pub fragment_entry: &'a str,
    /// One layout per vertex buffer slot.
    pub vertex_buffers: &'a [Option<wgpu::VertexBufferLayout<'a>>],
    /// Format of the one colour target.
    pub colour_format: wgpu::TextureFormat,
    /// `None`: the fragment's colour replaces the target's.
    pub blend: Option<wgpu::BlendState>,
    /// `None`: the pass has no depth attachment.
    pub depth: Option<DepthTest>,
    pub topology: wgpu::PrimitiveTopology,
    pub cull_mode: Option<wgpu::Face>,
    /// Samples per pixel of the targets.
    pub sample_count: u32,
}

impl<'a> PipelineDesc<'a> {
    /// A pipeline drawing into `colour_format` with the shared defaults: `vs_main` and `fs_main`
    /// of `shader`, no vertex buffers, no blending, no depth attachment, triangle lists, no
    /// culling, one sample per pixel.
    pub fn new(
        label: &'a str,
        layout: &'a wgpu::PipelineLayout,
        shader: &'a wgpu::ShaderModule,
        colour_format: wgpu::TextureFormat,
    ) -> Self {
        Self {
            label,
            layout,
            shader,
            vertex_entry: "vs_main",
            fragment_entry: "fs_main",
            vertex_buffers: &[],
            colour_format,
            blend: None,
            depth: None,
            topology: wgpu::PrimitiveTopology::TriangleList,
            cull_mode: None,
            sample_count: 1,
        }
    }

    /// Creates the pipeline on `device`.
    pub fn build(&self, device: &wgpu::Device) -> wgpu::RenderPipeline {
        let Self {
            label,
            layout,
            shader,
            vertex_entry,
            fragment_entry,
            vertex_buffers,
            colour_format,
            blend,
            depth,
            topology,
            cull_mode,
            sample_count,
        } = *self;
        device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(label),
            layout: Some(layout),
            vertex: wgpu::VertexState {
                module: shader,
                entry_point: Some(vertex_entry),
                compilation_options: Default::default(),
                buffers: vertex_buffers,
            },
            primitive: wgpu::PrimitiveState { topology, cull_mode, ..Default::default() },
            depth_stencil: depth.map(DepthTest::state),
            multisample: wgpu::MultisampleState { count: sample_count, ..Default::default() },
            fragment: Some(wgpu::FragmentState {
                module: shader,
                entry_point: Some(fragment_entry),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: colour_format,
                    blend,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        })
    }
}

/// The shader module compiled from WGSL `source`, labelled with its file name.
pub(crate) fn wgsl_module(device: &wgpu::Device, label: &str, source: &'static str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    })
}

/// A pipeline layout with `bind_group_layouts` as groups 0, 1, … and no immediates.
pub(crate) fn pipeline_layout(
    device: &wgpu::Device,
    label: &str,
    bind_group_layouts: &[&wgpu::BindGroupLayout],
) -> wgpu::PipelineLayout {
    let groups: Vec<Option<&wgpu::BindGroupLayout>> = bind_group_layouts.iter().copied().map(Some).collect();
    device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &groups,
        immediate_size: 0,
    })
}

/// A bind-group layout entry for a uniform buffer at `binding`, seen by `visibility`;
/// `min_size` in bytes (`None`: unchecked until draw time).
pub(crate) fn uniform_entry(
    binding: u32,
    visibility: wgpu::ShaderStages,
    min_size: Option<u64>,
    has_dynamic_offset: bool,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset,
            min_binding_size: min_size.and_then(wgpu::BufferSize::new),
        },
        count: None,
    }
}

/// A bind-group layout entry for a 2-D float texture at `binding`, read by the fragment stage.
pub(crate) fn texture_entry(binding: u32, filterable: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float { filterable },
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_tests_use_the_depth_format_without_stencil_or_bias() {
        let state = DepthTest { write: true, compare: wgpu::CompareFunction::Less }.state();
        assert_eq!(
            state,
            wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: wgpu::StencilState::default(),
                bias: wgpu::DepthBiasState::default(),
            }
        );
        assert!(!state.stencil.is_enabled());
    }
}
