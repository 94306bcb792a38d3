//! Copying an RGBA8 texture back to the CPU as an [`image::RgbaImage`].

use super::context::RenderContext;
use super::error::RenderError;

/// Reads the first mip level of a 2D `Rgba8Unorm` or `Rgba8UnormSrgb` texture (which needs
/// `COPY_SRC` usage), blocking until the GPU is done.
///
/// Buffer rows are padded to [`wgpu::COPY_BYTES_PER_ROW_ALIGNMENT`] bytes for the copy; the
/// padding is dropped here, so the image is tightly packed, top row first.
pub fn read_rgba8_texture(
    ctx: &RenderContext,
    texture: &wgpu::Texture,
) -> Result<image::RgbaImage, RenderError> {
    let format = texture.format();
    if !matches!(format, wgpu::TextureFormat::Rgba8Unorm | wgpu::TextureFormat::Rgba8UnormSrgb) {
        return Err(RenderError::UnsupportedReadbackFormat { format });
    }
    let (width, height) = (texture.width(), texture.height());
    let unpadded_bytes_per_row = 4 * width;
    let padded_bytes_per_row = unpadded_bytes_per_row.next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
    let device = ctx.device();
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("readback"),
        size: u64::from(padded_bytes_per_row) * u64::from(height),
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
        mapped_at_creation: false,
    });
    let mut encoder =
        device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
    encoder.copy_texture_to_buffer(
        texture.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(padded_bytes_per_row),
                rows_per_image: Some(height),
            },
        },
        wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
    );
    ctx.queue().submit([encoder.finish()]);

    let slice = buffer.slice(..);
    let (sender, receiver) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |result| {
        // The receiver outlives the poll below; a failed send can only mean it gave up.
        let _ = sender.send(result);
    });
    device.poll(wgpu::PollType::wait_indefinitely())?;
    receiver.recv().map_err(|_| RenderError::BufferMap(wgpu::BufferAsyncError))??;

    let mut pixels = Vec::with_capacity((unpadded_bytes_per_row * height) as usize);
    {
        let mapped = slice.get_mapped_range()?;
        for row in mapped.chunks_exact(padded_bytes_per_row as usize) {
            pixels.extend_from_slice(&row[..unpadded_bytes_per_row as usize]);
        }
    }
    buffer.unmap();
    Ok(image::RgbaImage::from_raw(width, height, pixels)
        .expect("the buffer holds width × height RGBA8 pixels"))
}
