//! The wgpu renderer: offscreen today, inside the editor window later.
//!
//! It knows meshes, cameras and lights as plain data and nothing of the pipeline stages, the
//! app or egui; callers turn their results into draws.
//!
//! Types, in the order data flows through them:
//! - [`RenderContext`] ([`context`]): the device and queue ([`RenderContext::new_headless`]
//!   prefers a CPU adapter, Mesa's lavapipe, so images match across machines) and the
//!   long-lived renderers.
//! - [`CpuMesh`] → [`GpuMesh`] ([`gpu_mesh`]): positions, normals, RGBA colours and triangles,
//!   checked and uploaded once.
//! - [`Camera`] ([`camera`]): OpenCV intrinsics (fx, fy, cx, cy, image size, near/far) and
//!   `camera_from_world`. [`Camera::clip_from_camera`] is the only conversion to wgpu clip
//!   space; [`Camera::framing_aabb`] with an [`Orbit`] frames any mesh.
//! - [`MeshDraw`] and [`Lighting`] ([`draw`]): what to draw where, and the camera-fixed lights.
//! - [`MeshRenderer`] ([`mesh_renderer`]): the pipeline (`shaders/mesh.wgsl`) for one colour
//!   format, [`DEPTH_FORMAT`] depth. [`MeshRenderer::prepare`] uploads per-frame uniforms before a
//!   render pass, [`MeshRenderer::paint`] records the draws into one, so the same code serves an
//!   offscreen target and a window's pass.
//! - [`OffscreenTarget`] ([`target`]): colour + depth textures; `render` clears and draws,
//!   `read_rgba` returns an [`image::RgbaImage`] through [`readback`].
//!
//! [`render_mesh_to_image`] strings all of it together for one mesh.
//!
//! ```text
//! TriMesh ─► CpuMesh ─► GpuMesh ─► MeshDraw ─┐
//!                     Camera, Lighting ──────┴─► MeshRenderer::prepare ─► PreparedMeshes
//! OffscreenTarget::render: clear, MeshRenderer::paint(PreparedMeshes) ─► read_rgba ─► RgbaImage
//! ```

pub mod camera;
pub mod context;
pub mod draw;
pub mod error;
pub mod gpu_mesh;
pub mod mesh_renderer;
pub mod readback;
pub mod target;

pub use camera::{Camera, Orbit, camera_from_world_looking_at};
pub use context::RenderContext;
pub use draw::{Lighting, MeshDraw};
pub use error::RenderError;
pub use gpu_mesh::{CpuMesh, GpuMesh, Rgba8};
pub use mesh_renderer::{DEPTH_FORMAT, MeshRenderer, PreparedMeshes};
pub use readback::read_rgba8_texture;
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
