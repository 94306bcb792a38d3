//! Lines and points sized in pixels: [`LineDraw`], [`PointDraw`] and the [`OverlayRenderer`]
//! (`shaders/overlay.wgsl`) that draws them after the meshes.
//!
//! Each segment or point is one instance that the vertex shader expands into a screen-aligned
//! quad, so widths and radii are in pixels of the camera's image whatever the depth. Depth is
//! tested against the meshes by default ([`Occlusion::Hidden`]); [`Occlusion::OnTop`] draws over
//! everything. Colours are blended by their alpha over what is below.

use std::ops::Range;

use glam::{Mat4, Vec3};
use wgpu::util::DeviceExt as _;

use super::camera::Camera;
use super::error::RenderError;
use super::formats::Rgba8;
use super::pipeline_builder::{DepthTest, PipelineDesc, pipeline_layout, uniform_entry, wgsl_module};

const SHADER_SOURCE: &str = include_str!("../../shaders/overlay.wgsl");

/// Whether meshes (and other depth-tested overlays) in front of a line or point hide it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Occlusion {
    /// Depth-tested: hidden where something is nearer. For the test a line counts as a tube and a
    /// point as a ball of its on-screen radius (their fronts are what is compared), so a marker
    /// lying on a surface is not cut by it. Writes depth.
    #[default]
    Hidden,
    /// Drawn over everything, after all depth-tested overlays; does not write depth.
    OnTop,
}

/// A straight segment between two world points, `width_px` pixels wide, ends cut square at the
/// endpoints' projections. The part in front of the camera's near plane is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineDraw {
    /// World coordinates, metres.
    pub start: Vec3,
    /// World coordinates, metres.
    pub end: Vec3,
    /// Blended by its alpha.
    pub colour: Rgba8,
    /// Full width across the segment, pixels of the camera's image.
    pub width_px: f32,
    pub occlusion: Occlusion,
}

impl LineDraw {
    /// A depth-tested segment.
    pub fn new(start: Vec3, end: Vec3, colour: Rgba8, width_px: f32) -> Self {
        Self { start, end, colour, width_px, occlusion: Occlusion::Hidden }
    }

    /// The same segment drawn over everything.
    pub fn on_top(self) -> Self {
        Self { occlusion: Occlusion::OnTop, ..self }
    }

    /// Finite endpoints and a positive, finite width; others are not drawn.
    fn is_drawable(&self) -> bool {
        self.start.is_finite() && self.end.is_finite() && self.width_px.is_finite() && self.width_px > 0.0
    }
}

/// A disc of `radius_px` pixels centred on the projection of a world point; not drawn when the
/// point is behind the camera's near plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointDraw {
    /// World coordinates, metres.
    pub position: Vec3,
    /// Blended by its alpha.
    pub colour: Rgba8,
    /// Pixels of the camera's image: pixel centres within this distance of the projection are
    /// covered.
    pub radius_px: f32,
    pub occlusion: Occlusion,
}

impl PointDraw {
    /// A depth-tested point.
    pub fn new(position: Vec3, colour: Rgba8, radius_px: f32) -> Self {
        Self { position, colour, radius_px, occlusion: Occlusion::Hidden }
    }

    /// The same point drawn over everything.
    pub fn on_top(self) -> Self {
        Self { occlusion: Occlusion::OnTop, ..self }
    }

    /// A finite position and a positive, finite radius; others are not drawn.
    fn is_drawable(&self) -> bool {
        self.position.is_finite() && self.radius_px.is_finite() && self.radius_px > 0.0
    }
}

/// `View` in `shaders/overlay.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ViewUniform {
    clip_from_camera: [[f32; 4]; 4],
    camera_from_world: [[f32; 4]; 4],
    image: [f32; 4],
}

/// `LineIn` in `shaders/overlay.wgsl`: one per segment.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct LineInstance {
    start: [f32; 3],
    width_px: f32,
    end: [f32; 3],
    colour: [u8; 4],
}

/// `PointIn` in `shaders/overlay.wgsl`: one per point.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PointInstance {
    position: [f32; 3],
    radius_px: f32,
    colour: [u8; 4],
}

const LINE_ATTRIBUTES: [wgpu::VertexAttribute; 4] =
    wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32, 2 => Float32x3, 3 => Unorm8x4];
const POINT_ATTRIBUTES: [wgpu::VertexAttribute; 3] =
    wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32, 2 => Unorm8x4];

/// Vertices per instance: a quad as two triangles.
const QUAD_VERTICES: Range<u32> = 0..6;

/// Straight alpha blending; the target's alpha becomes `a + (1 − a)·a_below` (stays opaque over
/// an opaque background).
const OVERLAY_BLEND: wgpu::BlendState = wgpu::BlendState {
    color: wgpu::BlendComponent {
        src_factor: wgpu::BlendFactor::SrcAlpha,
        dst_factor: wgpu::BlendFactor::OneMinusSrcAlpha,
        operation: wgpu::BlendOperation::Add,
    },
    alpha: wgpu::BlendComponent {
        src_factor: wgpu::BlendFactor::One,
        dst_factor: wgpu::BlendFactor::OneMinusSrcAlpha,
        operation: wgpu::BlendOperation::Add,
    },
};

/// The line and point pipelines for one colour format (with
/// [`DEPTH_FORMAT`](super::formats::DEPTH_FORMAT) depth), in both [`Occlusion`] modes. Long-lived:
/// build it once per target format.
#[derive(Debug)]
pub struct OverlayRenderer {
    lines_hidden: wgpu::RenderPipeline,
    lines_on_top: wgpu::RenderPipeline,
    points_hidden: wgpu::RenderPipeline,
    points_on_top: wgpu::RenderPipeline,
    view_layout: wgpu::BindGroupLayout,
    colour_format: wgpu::TextureFormat,
}

/// What one frame of overlays needs on the GPU, made by [`OverlayRenderer::prepare`] before the
/// render pass and used by [`OverlayRenderer::paint`] inside it.
#[derive(Debug)]
pub struct PreparedOverlay {
    view_bind_group: wgpu::BindGroup,
    lines: Option<PreparedInstances>,
    points: Option<PreparedInstances>,
}

/// One instance buffer, depth-tested instances first.
#[derive(Debug)]
struct PreparedInstances {
    buffer: wgpu::Buffer,
    hidden: Range<u32>,
    on_top: Range<u32>,
}

impl PreparedOverlay {
    /// Segments that will be drawn (the drawable ones).
    pub fn num_lines(&self) -> u32 {
        self.lines.as_ref().map_or(0, |l| l.on_top.end)
    }

    /// Points that will be drawn (the drawable ones).
    pub fn num_points(&self) -> u32 {
        self.points.as_ref().map_or(0, |p| p.on_top.end)
    }
}

impl OverlayRenderer {
    pub fn new(device: &wgpu::Device, colour_format: wgpu::TextureFormat) -> Self {
        let shader = wgsl_module(device, "overlay.wgsl", SHADER_SOURCE);
        let view_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("overlay view"),
            entries: &[uniform_entry(
                0,
                wgpu::ShaderStages::VERTEX,
                Some(size_of::<ViewUniform>() as u64),
                false,
            )],
        });
        let layout = pipeline_layout(device, "overlay", &[&view_layout]);
        // Not culled (the default): the quads' winding depends on the segment's direction.
        let pipeline = |label: &str, kind: Kind, occlusion: Occlusion| {
            let (vs, fs, stride, attributes): (_, _, usize, &[wgpu::VertexAttribute]) = match kind {
                Kind::Line => ("vs_line", "fs_line", size_of::<LineInstance>(), &LINE_ATTRIBUTES),
                Kind::Point => ("vs_point", "fs_point", size_of::<PointInstance>(), &POINT_ATTRIBUTES),
            };
            let depth = match occlusion {
                Occlusion::Hidden => DepthTest { write: true, compare: wgpu::CompareFunction::LessEqual },
                Occlusion::OnTop => DepthTest { write: false, compare: wgpu::CompareFunction::Always },
            };
            PipelineDesc {
                vertex_entry: vs,
                fragment_entry: fs,
                vertex_buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: stride as wgpu::BufferAddress,
                    step_mode: wgpu::VertexStepMode::Instance,
                    attributes,
                })],
                blend: Some(OVERLAY_BLEND),
                depth: Some(depth),
                ..PipelineDesc::new(label, &layout, &shader, colour_format)
            }
            .build(device)
        };
        Self {
            lines_hidden: pipeline("overlay lines", Kind::Line, Occlusion::Hidden),
            lines_on_top: pipeline("overlay lines on top", Kind::Line, Occlusion::OnTop),
            points_hidden: pipeline("overlay points", Kind::Point, Occlusion::Hidden),
            points_on_top: pipeline("overlay points on top", Kind::Point, Occlusion::OnTop),
            view_layout,
            colour_format,
        }
    }

    /// The colour format of targets these pipelines can draw into.
    pub fn colour_format(&self) -> wgpu::TextureFormat {
        self.colour_format
    }

    /// Uploads the camera and the instances of `lines` and `points` seen by `camera`. Items with
    /// non-finite coordinates or a size that is not positive are skipped.
    ///
    /// Pixel sizes are in pixels of the camera's image: drawn into a viewport of another size
    /// they scale with it, as everything projected through the camera does.
    pub fn prepare(
        &self,
        device: &wgpu::Device,
        camera: &Camera,
        lines: &[LineDraw],
        points: &[PointDraw],
    ) -> Result<PreparedOverlay, RenderError> {
        camera.validate()?;
        let view = ViewUniform {
            clip_from_camera: camera.clip_from_camera().to_cols_array_2d(),
            camera_from_world: Mat4::from(camera.camera_from_world).to_cols_array_2d(),
            image: [camera.width as f32, camera.height as f32, camera.near, 2.0 / (camera.fx + camera.fy)],
        };
        let view_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("overlay view"),
            contents: bytemuck::bytes_of(&view),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let view_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("overlay view"),
            layout: &self.view_layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: view_buffer.as_entire_binding() }],
        });

        let line_instances = hidden_first(
            lines.iter().filter(|l| l.is_drawable()),
            |l| l.occlusion,
            |l| LineInstance {
                start: l.start.to_array(),
                width_px: l.width_px,
                end: l.end.to_array(),
                colour: l.colour,
            },
        );
        let point_instances = hidden_first(
            points.iter().filter(|p| p.is_drawable()),
            |p| p.occlusion,
            |p| PointInstance { position: p.position.to_array(), radius_px: p.radius_px, colour: p.colour },
        );
        Ok(PreparedOverlay {
            view_bind_group,
            lines: upload_instances(device, "overlay lines", line_instances),
            points: upload_instances(device, "overlay points", point_instances),
        })
    }

    /// Records the overlays of `prepared` into `pass` (colour target [`Self::colour_format`],
    /// depth target [`DEPTH_FORMAT`](super::formats::DEPTH_FORMAT)), after the meshes: depth-tested
    /// lines, depth-tested points, then lines and points on top.
    pub fn paint(&self, pass: &mut wgpu::RenderPass<'_>, prepared: &PreparedOverlay) {
        pass.set_bind_group(0, &prepared.view_bind_group, &[]);
        let batches = [
            (&self.lines_hidden, &prepared.lines, Occlusion::Hidden),
            (&self.points_hidden, &prepared.points, Occlusion::Hidden),
            (&self.lines_on_top, &prepared.lines, Occlusion::OnTop),
            (&self.points_on_top, &prepared.points, Occlusion::OnTop),
        ];
        for (pipeline, instances, occlusion) in batches {
            let Some(instances) = instances else { continue };
            let range = match occlusion {
                Occlusion::Hidden => instances.hidden.clone(),
                Occlusion::OnTop => instances.on_top.clone(),
            };
            if range.is_empty() {
                continue;
            }
            pass.set_pipeline(pipeline);
            pass.set_vertex_buffer(0, instances.buffer.slice(..));
            pass.draw(QUAD_VERTICES, range);
        }
    }
}

#[derive(Clone, Copy)]
enum Kind {
    Line,
    Point,
}

/// Instances of the depth-tested items, then of those on top, and how many are depth-tested.
fn hidden_first<'a, T: 'a, I>(
    items: impl Iterator<Item = &'a T> + Clone,
    occlusion: impl Fn(&T) -> Occlusion,
    instance: impl Fn(&T) -> I,
) -> (Vec<I>, u32) {
    let hidden = items.clone().filter(|item| occlusion(item) == Occlusion::Hidden);
    let on_top = items.filter(|item| occlusion(item) == Occlusion::OnTop);
    let mut instances: Vec<I> = hidden.map(&instance).collect();
    let num_hidden = instances.len() as u32;
    instances.extend(on_top.map(&instance));
    (instances, num_hidden)
}

fn upload_instances<I: bytemuck::Pod>(
    device: &wgpu::Device,
    label: &str,
    (instances, num_hidden): (Vec<I>, u32),
) -> Option<PreparedInstances> {
    (!instances.is_empty()).then(|| PreparedInstances {
        buffer: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::cast_slice(&instances),
            usage: wgpu::BufferUsages::VERTEX,
        }),
        hidden: 0..num_hidden,
        on_top: num_hidden..instances.len() as u32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instances_match_the_shader_layout() {
        // Strides and offsets the attribute arrays assume (see `LineIn` and `PointIn`).
        assert_eq!(size_of::<LineInstance>(), 32);
        assert_eq!(LINE_ATTRIBUTES.map(|a| a.offset), [0, 12, 16, 28]);
        assert_eq!(size_of::<PointInstance>(), 20);
        assert_eq!(POINT_ATTRIBUTES.map(|a| a.offset), [0, 12, 16]);
    }

    #[test]
    fn depth_tested_items_come_first_and_undrawable_ones_are_dropped() {
        let red = [255, 0, 0, 255];
        let points = [
            PointDraw::new(Vec3::X, red, 2.0).on_top(),
            PointDraw::new(Vec3::Y, red, 2.0),
            PointDraw::new(Vec3::NAN, red, 2.0),
            PointDraw::new(Vec3::Z, red, 0.0),
            PointDraw::new(Vec3::Z, red, 3.0),
        ];
        let (instances, num_hidden) =
            hidden_first(points.iter().filter(|p| p.is_drawable()), |p| p.occlusion, |p| p.position);
        assert_eq!(instances, [Vec3::Y, Vec3::Z, Vec3::X]);
        assert_eq!(num_hidden, 2);
    }
}
