//! The ground floor of the renderer: the texture formats its pipelines and targets agree on, the
//! 8-bit colour every colour is given in, and the default clear colour.
//!
//! Nothing here uses anything else of `render`, so every other file may use it (see the import
//! order in [`super`]'s module doc).
//!
//! All colour formats are 8-bit RGBA without sRGB encoding: an [`Rgba8`] written by a shader, a
//! photo's bytes sampled from an [`IMAGE_FORMAT`] texture and the clear colour are stored in an
//! [`OFFSCREEN_COLOUR_FORMAT`] target unchanged, and read back byte for byte.

/// An 8-bit RGBA colour, written to an `Rgba8Unorm` target as is (no sRGB conversion).
pub type Rgba8 = [u8; 4];

/// Colour format of offscreen targets: plain 8-bit RGBA, no sRGB encoding, so that shader
/// outputs are stored as they are and read back byte for byte.
pub const OFFSCREEN_COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

/// The depth format of every target the mesh, background and overlay pipelines draw into.
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// The texture format of an uploaded photo ([`super::background::GpuImage`]): 8-bit RGBA
/// without sRGB decoding, so that the photo's bytes reach a non-sRGB target unchanged (as mesh
/// colours do).
pub const IMAGE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

/// A mid-grey background, distinct from black and white meshes.
pub const DEFAULT_CLEAR_COLOUR: Rgba8 = [64, 64, 72, 255];
