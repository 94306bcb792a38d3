//! The wgpu renderer: offscreen today, inside the editor window later.
//!
//! It knows meshes, photos, lines, points, cameras and lights as plain data and nothing of the
//! pipeline stages, the app or egui; callers turn their results into draws.
//!
//! Types, in the order data flows through them:
//! - [`RenderContext`] ([`context`]): the device and queue ([`RenderContext::new_headless`]
//!   prefers a CPU adapter, Mesa's lavapipe, so images match across machines) and the
//!   long-lived renderers for offscreen targets ([`RenderContext::offscreen_scene_renderer`]).
//! - [`CpuMesh`] → [`GpuMesh`] ([`gpu_mesh`]): positions, normals, RGBA colours and triangles,
//!   checked and uploaded once.
//! - [`image::RgbImage`] → [`GpuImage`] ([`background`]): the input photo, uploaded once.
//! - [`Camera`] ([`camera`]): OpenCV intrinsics (fx, fy, cx, cy, image size, near/far) and
//!   `camera_from_world`. [`Camera::clip_from_camera`] is the only conversion to wgpu clip
//!   space; [`Camera::framing_aabb`] with an [`Orbit`] frames any mesh.
//! - What to draw, all plain data: [`MeshDraw`] and [`Lighting`] ([`draw`]); [`BackgroundDraw`]
//!   ([`background`]); [`LineDraw`] and [`PointDraw`] ([`overlay`]), world positions with
//!   pixel widths and radii, depth-tested or [`Occlusion::OnTop`]. [`SceneFrame`] ([`scene`])
//!   gathers one frame's worth.
//! - One renderer per kind, each built once per colour format with [`DEPTH_FORMAT`] depth, each
//!   split in two: `prepare` creates every buffer and bind group before a render pass, `paint`
//!   only records draws into one, so the same code serves an offscreen target and a pass inside
//!   an egui paint callback.
//!   - [`BackgroundRenderer`] (`shaders/background.wgsl`): the photo stretched over the viewport,
//!     first, without depth. With the camera's image size equal to the photo's, photo pixel
//!     (u, v) is target pixel (u, v), so everything projected through the camera lines up with
//!     it pixel for pixel.
//!   - [`MeshRenderer`] (`shaders/mesh.wgsl`): lit, depth-tested triangles.
//!   - [`OverlayRenderer`] (`shaders/overlay.wgsl`): each segment or point is one instance that
//!     the vertex shader expands into a screen-aligned quad, sized in pixels of the camera's
//!     image; drawn after the meshes.
//!   - [`SceneRenderer`] ([`scene`]) holds all three and paints a [`PreparedScene`] in that
//!     order.
//! - [`OffscreenTarget`] ([`target`]): colour + depth textures; `render` (meshes) and
//!   `render_scene` clear, draw and submit, `encode_scene` records into a caller's encoder,
//!   `read_rgba` returns an [`image::RgbaImage`] through [`readback`].
//!
//! - [`CompositeRenderer`] ([`composite`], `shaders/composite.wgsl`): meshes in egui's
//!   conventions ([`CompositeVertex`]) drawn into a window pass somebody else owns (the editor's
//!   egui pass, from paint callbacks) with a cheap fragment shader, giving egui's pixels.
//!
//! [`render_mesh_to_image`] strings all of it together for one mesh, [`render_scene_to_image`]
//! for a [`SceneDraw`] (the frame as CPU data: meshes, photo, lines, points).
//!
//! ```text
//! TriMesh ─► CpuMesh ─► GpuMesh ─► MeshDraw ──────┐
//! RgbImage (photo) ─► GpuImage ─► BackgroundDraw ─┤
//! LineDraw, PointDraw (world, px), Lighting ──────┴─► SceneFrame ─┐
//!                                              Camera ────────────┴─► SceneRenderer::prepare ─► PreparedScene
//! OffscreenTarget::render_scene: clear, then SceneRenderer::paint(PreparedScene):
//!     background (no depth) ─► meshes (depth-tested) ─► lines, points (depth-tested or on top)
//!     ─► read_rgba ─► RgbaImage
//! editor: OffscreenTarget::encode_scene (SceneRenderer::prepare + paint) when the view changed;
//!     egui paint callback ─► CompositeRenderer::paint_mesh: the target's texture on its image mesh
//! ```
//!
//! Colours: every colour, the photo's bytes included, is an 8-bit value that reaches a non-sRGB
//! target ([`OFFSCREEN_COLOUR_FORMAT`], and egui-wgpu's preferred window formats) unchanged; no
//! stage converts between sRGB and linear. A photo rendered alone reads back as itself.

pub mod background;
pub mod camera;
pub mod composite;
pub mod context;
pub mod draw;
pub mod error;
pub mod gpu_mesh;
pub mod mesh_renderer;
pub mod overlay;
pub mod readback;
pub mod scene;
pub mod target;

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

pub use background::{
    BackgroundDraw, BackgroundRenderer, GpuImage, IMAGE_FORMAT, ImageFilter, PreparedBackground,
};
pub use camera::{Camera, Orbit, camera_from_world_looking_at};
pub use composite::{CompositeRenderer, CompositeVertex, PreparedMesh};
pub use context::RenderContext;
pub use draw::{Lighting, MeshDraw};
pub use error::RenderError;
pub use gpu_mesh::{CpuMesh, GpuMesh, Rgba8};
pub use mesh_renderer::{DEPTH_FORMAT, MeshRenderer, PreparedMeshes};
pub use overlay::{LineDraw, Occlusion, OverlayRenderer, PointDraw, PreparedOverlay};
pub use readback::read_rgba8_texture;
pub use scene::{PreparedScene, SceneDraw, SceneFrame, SceneMesh, SceneRenderer, render_scene_to_image};
pub use target::{DEFAULT_CLEAR_COLOUR, OFFSCREEN_COLOUR_FORMAT, OffscreenTarget};

use crate::geometry::TriMesh;

/// Renders `mesh` in one `colour`, at the world origin, seen by `camera`, with default lights,
/// on [`DEFAULT_CLEAR_COLOUR`], and reads the image back.
pub fn render_mesh_to_image(
    ctx: &RenderContext,
    mesh: &TriMesh,
    colour: Rgba8,
    camera: &Camera,
) -> Result<image::RgbaImage, RenderError> {
    let gpu_mesh = GpuMesh::new(ctx.device(), &CpuMesh::from_tri_mesh(mesh, colour))?;
    let target = OffscreenTarget::new(ctx, camera.width, camera.height, DEFAULT_CLEAR_COLOUR)?;
    target.render(
        ctx,
        ctx.offscreen_mesh_renderer(),
        camera,
        &Lighting::default(),
        &[MeshDraw::new(&gpu_mesh)],
    )?;
    target.read_rgba(ctx)
}
