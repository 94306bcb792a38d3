//! The input photo behind the scene: [`GpuImage`] (the photo, uploaded once) and
//! [`BackgroundRenderer`] (`shaders/background.wgsl`), which draws it first, covering the
//! viewport, without testing or writing depth.
//!
//! The photo spans the camera's image rectangle: with the camera's image size equal to the
//! photo's (the camera's intrinsics are the photo's), pixel (u, v) of the photo lands on pixel
//! (u, v) of the target, so anything projected through [`super::Camera`] lines up with it pixel
//! for pixel. A camera with all intrinsics and the image size scaled by one factor stays
//! registered; the photo is then resampled with the chosen [`ImageFilter`]. A zoomed view shows
//! part of the photo: [`BackgroundDraw::window`] is the part (in texture coordinates) stretched
//! over the viewport, and what of the viewport falls off the photo keeps the clear colour.

use super::error::RenderError;
use super::formats::IMAGE_FORMAT;
use super::pipeline_builder::{
    DepthTest, PipelineDesc, pipeline_layout, texture_entry, uniform_entry, wgsl_module,
};
use wgpu::util::DeviceExt as _;

const SHADER_SOURCE: &str = include_str!("../../shaders/background.wgsl");

/// An image uploaded to a texture, for [`BackgroundRenderer`]. Immutable; upload again to change
/// it. Cheap to clone (the texture is shared).
#[derive(Clone, Debug)]
pub struct GpuImage {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    source_size: (u32, u32),
}

impl GpuImage {
    /// Uploads an RGB photo (alpha 255).
    ///
    /// An image larger than the device's `max_texture_dimension_2d` is downscaled (triangle
    /// filter, aspect ratio kept) to fit; it still covers the same viewport, only less sharply.
    /// Fails with [`RenderError::InvalidTargetSize`] for an empty image.
    pub fn from_rgb(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        image: &image::RgbImage,
    ) -> Result<Self, RenderError> {
        let rgba = image::RgbaImage::from_fn(image.width(), image.height(), |x, y| {
            let [r, g, b] = image.get_pixel(x, y).0;
            image::Rgba([r, g, b, 255])
        });
        Self::from_rgba(device, queue, &rgba)
    }

    /// Uploads an RGBA image; see [`Self::from_rgb`]. Alpha is written to the target as is (the
    /// background replaces whatever was there; it is not blended).
    pub fn from_rgba(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        image: &image::RgbaImage,
    ) -> Result<Self, RenderError> {
        let (width, height) = image.dimensions();
        let max_side = device.limits().max_texture_dimension_2d;
        if width == 0 || height == 0 {
            return Err(RenderError::InvalidTargetSize { width, height, max_side });
        }
        let downscaled;
        let pixels = match fit_within(width, height, max_side) {
            None => image,
            Some((w, h)) => {
                downscaled = image::imageops::resize(image, w, h, image::imageops::FilterType::Triangle);
                &downscaled
            }
        };
        let size =
            wgpu::Extent3d { width: pixels.width(), height: pixels.height(), depth_or_array_layers: 1 };
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("background image"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: IMAGE_FORMAT,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        // Unlike buffer copies, queue writes need no 256-byte row alignment.
        queue.write_texture(
            texture.as_image_copy(),
            pixels.as_raw(),
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(4 * size.width),
                rows_per_image: Some(size.height),
            },
            size,
        );
        let view = texture.create_view(&Default::default());
        Ok(Self { texture, view, source_size: (width, height) })
    }

    /// Width of the texture, pixels (smaller than the source's if it was downscaled).
    pub fn width(&self) -> u32 {
        self.texture.width()
    }

    /// Height of the texture, pixels.
    pub fn height(&self) -> u32 {
        self.texture.height()
    }

    /// Size of the image that was uploaded, before any downscaling.
    pub fn source_size(&self) -> (u32, u32) {
        self.source_size
    }

    /// The texture, for other uses (for example showing it in egui).
    pub fn texture(&self) -> &wgpu::Texture {
        &self.texture
    }
}

/// The largest size with the aspect ratio of `width × height` whose sides are at most
/// `max_side`, or `None` if it fits already.
fn fit_within(width: u32, height: u32, max_side: u32) -> Option<(u32, u32)> {
    let longest = width.max(height);
    (longest > max_side).then(|| {
        let scale = f64::from(max_side) / f64::from(longest);
        let side = |s: u32| ((f64::from(s) * scale).round() as u32).clamp(1, max_side);
        (side(width), side(height))
    })
}

/// How the background is sampled when its texture is not the viewport's size. At equal sizes
/// both give the photo's pixels exactly.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ImageFilter {
    /// Bilinear: smooth when zoomed in or out.
    #[default]
    Linear,
    /// Nearest texel: photo pixels stay visible as squares when zoomed in.
    Nearest,
}

/// The photo to draw behind a frame.
#[derive(Clone, Copy, Debug)]
pub struct BackgroundDraw<'a> {
    pub image: &'a GpuImage,
    pub filter: ImageFilter,
    /// The part of the photo that covers the viewport, in its texture coordinates (0 at the
    /// top-left corner, 1 at the bottom-right): `[u_min, v_min, u_max, v_max]`. The whole photo
    /// is [`Self::WHOLE`]; coordinates beyond 0…1 are off the photo.
    pub window: [f32; 4],
}

impl<'a> BackgroundDraw<'a> {
    /// The whole photo.
    pub const WHOLE: [f32; 4] = [0.0, 0.0, 1.0, 1.0];

    /// All of `image` with [`ImageFilter::Linear`].
    pub fn new(image: &'a GpuImage) -> Self {
        Self { image, filter: ImageFilter::Linear, window: Self::WHOLE }
    }

    /// The part `window` of `image` (see [`Self::window`]).
    pub fn window(image: &'a GpuImage, window: [f32; 4]) -> Self {
        Self { window, ..Self::new(image) }
    }
}

/// The background pipeline for one colour format (with
/// [`DEPTH_FORMAT`](super::formats::DEPTH_FORMAT) depth, neither tested nor written), its layout and
/// samplers. Long-lived: build it once per target format.
#[derive(Debug)]
pub struct BackgroundRenderer {
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    linear_sampler: wgpu::Sampler,
    nearest_sampler: wgpu::Sampler,
    colour_format: wgpu::TextureFormat,
}

/// What [`BackgroundRenderer::paint`] needs, made by [`BackgroundRenderer::prepare`].
#[derive(Debug)]
pub struct PreparedBackground {
    bind_group: wgpu::BindGroup,
}

impl BackgroundRenderer {
    pub fn new(device: &wgpu::Device, colour_format: wgpu::TextureFormat) -> Self {
        let shader = wgsl_module(device, "background.wgsl", SHADER_SOURCE);
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("background"),
            entries: &[
                texture_entry(0, true),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
                uniform_entry(2, wgpu::ShaderStages::VERTEX, Some(16), false),
            ],
        });
        let pipeline_layout = pipeline_layout(device, "background", &[&layout]);
        // No vertex buffers: the shader makes a triangle covering the viewport from the vertex index.
        let pipeline = PipelineDesc {
            // Behind everything: whatever is drawn later covers it.
            depth: Some(DepthTest { write: false, compare: wgpu::CompareFunction::Always }),
            ..PipelineDesc::new("background", &pipeline_layout, &shader, colour_format)
        }
        .build(device);
        let sampler = |label, filter| {
            device.create_sampler(&wgpu::SamplerDescriptor {
                label: Some(label),
                address_mode_u: wgpu::AddressMode::ClampToEdge,
                address_mode_v: wgpu::AddressMode::ClampToEdge,
                address_mode_w: wgpu::AddressMode::ClampToEdge,
                mag_filter: filter,
                min_filter: filter,
                ..Default::default()
            })
        };
        Self {
            pipeline,
            layout,
            linear_sampler: sampler("background linear", wgpu::FilterMode::Linear),
            nearest_sampler: sampler("background nearest", wgpu::FilterMode::Nearest),
            colour_format,
        }
    }

    /// The colour format of targets this pipeline can draw into.
    pub fn colour_format(&self) -> wgpu::TextureFormat {
        self.colour_format
    }

    /// Binds `draw`'s image, sampler and window (16 bytes uploaded; the image was uploaded by
    /// [`GpuImage`]).
    pub fn prepare(&self, device: &wgpu::Device, draw: &BackgroundDraw<'_>) -> PreparedBackground {
        let sampler = match draw.filter {
            ImageFilter::Linear => &self.linear_sampler,
            ImageFilter::Nearest => &self.nearest_sampler,
        };
        let window = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("background window"),
            contents: bytemuck::cast_slice(&draw.window),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("background"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&draw.image.view),
                },
                wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::Sampler(sampler) },
                wgpu::BindGroupEntry { binding: 2, resource: window.as_entire_binding() },
            ],
        });
        PreparedBackground { bind_group }
    }

    /// Records the background into `pass` (colour target [`Self::colour_format`], depth
    /// target [`DEPTH_FORMAT`](super::formats::DEPTH_FORMAT)). Call it first: it overwrites every pixel
    /// of the viewport.
    pub fn paint(&self, pass: &mut wgpu::RenderPass<'_>, prepared: &PreparedBackground) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &prepared.bind_group, &[]);
        pass.draw(0..3, 0..1);
    }
}

#[cfg(test)]
mod tests {
    use super::fit_within;

    #[test]
    fn oversized_images_shrink_to_the_limit_keeping_the_aspect_ratio() {
        assert_eq!(fit_within(640, 480, 2048), None);
        assert_eq!(fit_within(2048, 10, 2048), None);
        assert_eq!(fit_within(4096, 3072, 2048), Some((2048, 1536)));
        assert_eq!(fit_within(3000, 9000, 1000), Some((333, 1000)));
        // A sliver never collapses to zero pixels.
        assert_eq!(fit_within(100_000, 1, 1000), Some((1000, 1)));
    }
}
