//! One frame of everything: the photo behind, meshes, then lines and points, through one camera.
//!
//! - [`SceneRenderer`] owns the three renderers for one colour format; [`SceneFrame`] borrows what
//!   one frame draws (uploaded meshes and photo, plain overlay data);
//!   [`SceneRenderer::prepare`] makes a [`PreparedScene`] before the render pass and
//!   [`SceneRenderer::paint`] records it into one — an offscreen target's or, in the editor, a
//!   pass inside an egui paint callback.
//! - [`SceneDraw`] is the same frame as plain CPU data (CPU meshes, an [`image::RgbImage`]
//!   photo), for [`super::render_scene_to_image`], which uploads, renders and reads it back in one
//!   call, for the command line and tests.

use glam::Affine3A;

use super::background::{BackgroundDraw, BackgroundRenderer, PreparedBackground};
use super::camera::Camera;
use super::draw::{Lighting, MeshDraw};
use super::error::RenderError;
use super::formats::{DEFAULT_CLEAR_COLOUR, Rgba8};
use super::gpu_mesh::CpuMesh;
use super::mesh_renderer::{MeshRenderer, PreparedMeshes};
use super::overlay::{LineDraw, OverlayRenderer, PointDraw, PreparedOverlay};
use crate::geometry::TriMesh;

/// What one frame draws, in paint order: the background photo (covering the viewport, no
/// depth), the meshes (depth-tested, lit by `lighting`), then lines and points (depth-tested
/// against the meshes unless [`super::overlay::Occlusion::OnTop`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct SceneFrame<'a> {
    pub background: Option<BackgroundDraw<'a>>,
    pub meshes: &'a [MeshDraw<'a>],
    pub lighting: Lighting,
    pub lines: &'a [LineDraw],
    pub points: &'a [PointDraw],
}

/// The background, mesh and overlay renderers for one colour format (with
/// [`DEPTH_FORMAT`](super::formats::DEPTH_FORMAT) depth). Long-lived: build it once per target
/// format (for offscreen targets,
/// [`RenderContext::offscreen_scene_renderer`](super::context::RenderContext::offscreen_scene_renderer)).
#[derive(Debug)]
pub struct SceneRenderer {
    background: BackgroundRenderer,
    meshes: MeshRenderer,
    overlay: OverlayRenderer,
}

/// What one [`SceneFrame`] needs on the GPU, made by [`SceneRenderer::prepare`].
#[derive(Debug)]
pub struct PreparedScene {
    background: Option<PreparedBackground>,
    meshes: PreparedMeshes,
    overlay: PreparedOverlay,
}

impl PreparedScene {
    /// The prepared lines and points (how many will be drawn).
    pub fn overlay(&self) -> &PreparedOverlay {
        &self.overlay
    }
}

impl SceneRenderer {
    pub fn new(device: &wgpu::Device, colour_format: wgpu::TextureFormat) -> Self {
        Self {
            background: BackgroundRenderer::new(device, colour_format),
            meshes: MeshRenderer::new(device, colour_format),
            overlay: OverlayRenderer::new(device, colour_format),
        }
    }

    /// The colour format of targets this renderer can draw into.
    pub fn colour_format(&self) -> wgpu::TextureFormat {
        self.meshes.colour_format()
    }

    pub fn background_renderer(&self) -> &BackgroundRenderer {
        &self.background
    }

    pub fn mesh_renderer(&self) -> &MeshRenderer {
        &self.meshes
    }

    pub fn overlay_renderer(&self) -> &OverlayRenderer {
        &self.overlay
    }

    /// Creates every buffer and bind group `frame` needs, seen by `camera`; no GPU work is
    /// recorded. Fails on an invalid camera.
    pub fn prepare(
        &self,
        device: &wgpu::Device,
        camera: &Camera,
        frame: &SceneFrame<'_>,
    ) -> Result<PreparedScene, RenderError> {
        let SceneFrame { background, meshes, lighting, lines, points } = frame;
        Ok(PreparedScene {
            background: background.as_ref().map(|b| self.background.prepare(device, b)),
            meshes: self.meshes.prepare(device, camera, lighting, meshes)?,
            overlay: self.overlay.prepare(device, camera, lines, points)?,
        })
    }

    /// Records `prepared` into `pass`, whose colour target must have [`Self::colour_format`] and
    /// whose depth target [`DEPTH_FORMAT`](super::formats::DEPTH_FORMAT), cleared to 1:
    /// background, meshes, overlays. Only records draws, so it can run inside an egui paint
    /// callback.
    pub fn paint(&self, pass: &mut wgpu::RenderPass<'_>, prepared: &PreparedScene) {
        if let Some(background) = &prepared.background {
            self.background.paint(pass, background);
        }
        self.meshes.paint(pass, &prepared.meshes);
        self.overlay.paint(pass, &prepared.overlay);
    }
}

/// A mesh on the CPU placed in the world, for [`SceneDraw`].
#[derive(Clone, Debug, PartialEq)]
pub struct SceneMesh {
    pub mesh: CpuMesh,
    /// Where the mesh's own coordinates sit in the world.
    pub world_from_object: Affine3A,
}

impl SceneMesh {
    /// `mesh` at the world origin, unrotated.
    pub fn new(mesh: CpuMesh) -> Self {
        Self { mesh, world_from_object: Affine3A::IDENTITY }
    }

    /// `mesh` in one colour at the world origin.
    pub fn from_tri_mesh(mesh: &TriMesh, colour: Rgba8) -> Self {
        Self::new(CpuMesh::from_tri_mesh(mesh, colour))
    }
}

/// A whole frame as plain data, for [`super::render_scene_to_image`]: no GPU objects, nothing borrowed.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneDraw {
    /// The input photo, drawn behind everything and covering the image: with a camera of the
    /// photo's size, photo pixel (u, v) is image pixel (u, v).
    pub background: Option<image::RgbImage>,
    pub meshes: Vec<SceneMesh>,
    pub lighting: Lighting,
    pub lines: Vec<LineDraw>,
    pub points: Vec<PointDraw>,
    /// The colour of pixels nothing covers (all of them are covered when there is a background).
    pub clear_colour: Rgba8,
}

impl Default for SceneDraw {
    /// Nothing to draw, default lights, [`DEFAULT_CLEAR_COLOUR`].
    fn default() -> Self {
        Self {
            background: None,
            meshes: Vec::new(),
            lighting: Lighting::default(),
            lines: Vec::new(),
            points: Vec::new(),
            clear_colour: DEFAULT_CLEAR_COLOUR,
        }
    }
}
