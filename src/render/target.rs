//! [`OffscreenTarget`]: colour and depth textures to render into without a window.

use super::camera::Camera;
use super::context::RenderContext;
use super::draw::{Lighting, MeshDraw};
use super::error::RenderError;
use super::formats::{DEPTH_FORMAT, OFFSCREEN_COLOUR_FORMAT, Rgba8};
use super::mesh_renderer::MeshRenderer;
use super::readback::read_rgba8_texture;
use super::scene::{PreparedScene, SceneFrame, SceneRenderer};

/// An [`OFFSCREEN_COLOUR_FORMAT`] colour texture with a [`DEPTH_FORMAT`] depth texture of the same
/// size, cleared to `clear_colour` at the start of every [`Self::render`].
#[derive(Debug)]
pub struct OffscreenTarget {
    colour: wgpu::Texture,
    colour_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    pub clear_colour: Rgba8,
}

impl OffscreenTarget {
    pub fn new(
        ctx: &RenderContext,
        width: u32,
        height: u32,
        clear_colour: Rgba8,
    ) -> Result<Self, RenderError> {
        let max_side = ctx.device().limits().max_texture_dimension_2d;
        if width == 0 || height == 0 || width > max_side || height > max_side {
            return Err(RenderError::InvalidTargetSize { width, height, max_side });
        }
        let size = wgpu::Extent3d { width, height, depth_or_array_layers: 1 };
        let texture = |label, format, usage| {
            ctx.device().create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let colour = texture(
            "offscreen colour",
            OFFSCREEN_COLOUR_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::TEXTURE_BINDING,
        );
        let depth = texture("offscreen depth", DEPTH_FORMAT, wgpu::TextureUsages::RENDER_ATTACHMENT);
        let colour_view = colour.create_view(&Default::default());
        let depth_view = depth.create_view(&Default::default());
        Ok(Self { colour, colour_view, depth_view, clear_colour })
    }

    pub fn width(&self) -> u32 {
        self.colour.width()
    }

    pub fn height(&self) -> u32 {
        self.colour.height()
    }

    /// The colour texture, for sampling or copying elsewhere.
    pub fn colour_texture(&self) -> &wgpu::Texture {
        &self.colour
    }

    /// Clears the target and draws `draws` as seen by `camera`, whose image size must be the
    /// target's. `renderer` must be built for [`OFFSCREEN_COLOUR_FORMAT`]
    /// (see [`RenderContext::offscreen_mesh_renderer`]). Returns once the work is submitted.
    pub fn render(
        &self,
        ctx: &RenderContext,
        renderer: &MeshRenderer,
        camera: &Camera,
        lighting: &Lighting,
        draws: &[MeshDraw<'_>],
    ) -> Result<(), RenderError> {
        self.check(camera, renderer.colour_format())?;
        self.submit(ctx, "offscreen meshes", |device| {
            let prepared = renderer.prepare(device, camera, lighting, draws)?;
            Ok(move |pass: &mut wgpu::RenderPass<'_>| renderer.paint(pass, &prepared))
        })
    }

    /// Clears the target and draws `frame` (background, meshes, lines and points) as seen by
    /// `camera`, whose image size must be the target's. `renderer` must be built for
    /// [`OFFSCREEN_COLOUR_FORMAT`] (see [`RenderContext::offscreen_scene_renderer`]). Returns once
    /// the work is submitted.
    pub fn render_scene(
        &self,
        ctx: &RenderContext,
        renderer: &SceneRenderer,
        camera: &Camera,
        frame: &SceneFrame<'_>,
    ) -> Result<(), RenderError> {
        self.check(camera, renderer.colour_format())?;
        self.submit(ctx, "offscreen scene", |device| {
            let prepared = renderer.prepare(device, camera, frame)?;
            Ok(move |pass: &mut wgpu::RenderPass<'_>| renderer.paint(pass, &prepared))
        })
    }

    /// Records into `encoder` one pass that clears the target and paints `prepared` (made by
    /// `renderer.prepare` for a camera of the target's size), without submitting: for callers
    /// that own the encoder, such as an egui paint callback's `prepare`, which can then show
    /// [`Self::colour_texture`].
    pub fn encode_scene(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        renderer: &SceneRenderer,
        prepared: &PreparedScene,
    ) -> Result<(), RenderError> {
        check_format(renderer.colour_format())?;
        self.encode_pass(encoder, "offscreen scene", |pass| renderer.paint(pass, prepared));
        Ok(())
    }

    /// That `camera` fits this target and a pipeline for `format` can draw into it.
    fn check(&self, camera: &Camera, format: wgpu::TextureFormat) -> Result<(), RenderError> {
        if (camera.width, camera.height) != (self.width(), self.height()) {
            return Err(RenderError::CameraTargetMismatch {
                camera_width: camera.width,
                camera_height: camera.height,
                target_width: self.width(),
                target_height: self.height(),
            });
        }
        check_format(format)
    }

    /// Prepares with `prepare` (inside a validation error scope), records one pass painting the
    /// result and submits it; validation errors of either come back as [`RenderError::Wgpu`].
    fn submit<P: FnOnce(&mut wgpu::RenderPass<'_>)>(
        &self,
        ctx: &RenderContext,
        label: &str,
        prepare: impl FnOnce(&wgpu::Device) -> Result<P, RenderError>,
    ) -> Result<(), RenderError> {
        let device = ctx.device();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let paint = prepare(device)?;
        let mut encoder =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
        self.encode_pass(&mut encoder, label, paint);
        ctx.queue().submit([encoder.finish()]);
        match pollster::block_on(scope.pop()) {
            Some(error) => Err(error.into()),
            None => Ok(()),
        }
    }

    /// Records one render pass into `encoder`: clear colour and depth (1.0), then `paint`.
    fn encode_pass(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        label: &str,
        paint: impl FnOnce(&mut wgpu::RenderPass<'_>),
    ) {
        let [r, g, b, a] = self.clear_colour.map(|c| f64::from(c) / 255.0);
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some(label),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &self.colour_view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r, g, b, a }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &self.depth_view,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        paint(&mut pass);
    }

    /// Copies the colour texture back (blocking).
    pub fn read_rgba(&self, ctx: &RenderContext) -> Result<image::RgbaImage, RenderError> {
        read_rgba8_texture(ctx, &self.colour)
    }
}

/// That a pipeline drawing `format` can draw into an offscreen target.
fn check_format(format: wgpu::TextureFormat) -> Result<(), RenderError> {
    if format != OFFSCREEN_COLOUR_FORMAT {
        return Err(RenderError::FormatMismatch { pipeline: format, target: OFFSCREEN_COLOUR_FORMAT });
    }
    Ok(())
}
