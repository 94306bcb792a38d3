//! The image and 3D views on the GPU: each [`Viewport`] renders its [`SceneDraw`] with the
//! crate's offscreen renderer into its own colour + depth target (egui's pass has no depth
//! attachment) on egui's wgpu device, and an egui paint callback copies the colour texture into
//! the window, one target pixel per screen pixel ([`Viewport::paint`]).
//!
//! Nothing is redone that did not change (the keys are [`super::view_cache`]'s): meshes are
//! uploaded once per [`MeshKey`] (the stage state's content, stage, mesh layers), lines and points
//! rebuilt once per [`SceneKey`] (all layers, highlighted pair, the previewed edit), the photo
//! uploaded once per [`PhotoKey`] (bundle, mask tints), and a frame is rendered only when a key,
//! the camera, the object's placement or the size changed. Orbiting the 3D view re-renders with
//! the uploaded meshes; dragging the object moves its uploaded mesh (a transform) and rebuilds
//! only the overlays.
//!
//! The window itself costs per pixel what egui's fragment shader costs, which on a CPU
//! rasterizer (lavapipe) is most of a frame: it carries every filtering mode and runs all of
//! them. So the large plain areas are drawn by [`CompositeRenderer`]'s cheap shader from paint
//! callbacks instead, as the same meshes at the same place in the paint order, so with the same
//! pixels: the views' images ([`Viewport::paint`]) and the panels' fills ([`GpuViews::paint_shape`],
//! the panels' own frames left unfilled).
//!
//! (The copy writes the `Rgba8Unorm` texture's bytes to the window's non-sRGB format unchanged,
//! so colours reach the screen byte for byte, as in the offscreen renders and snapshots.)

use std::sync::Arc;

use glam::{Affine3A, Vec2, Vec3};

use super::view_cache::{MeshKey, PhotoKey, SceneKey};
use crate::render::{
    BackgroundDraw, Camera, CompositeRenderer, CompositeVertex, GpuImage, GpuMesh, LineDraw, MeshDraw,
    OffscreenTarget, Orbit, PointDraw, PreparedMesh, RenderContext, RenderError, SceneDraw, SceneFrame,
};

/// The GPU side shared by the views: the crate's renderer on egui's device.
pub struct GpuViews {
    ctx: RenderContext,
    /// The cheap mesh pipeline for egui's target format.
    composite: Arc<CompositeRenderer>,
    /// The meshes [`Self::paint_shape`] uploaded, kept while they are painted every frame.
    shapes: Vec<CachedMesh>,
    /// The views' meshes last uploaded, newest last (one per distinct [`MeshKey`] of the views).
    meshes: Vec<Arc<UploadedMeshes>>,
    /// The photo (with any mask tints), uploaded once per key.
    photo: Option<(PhotoKey, GpuImage)>,
}

impl std::fmt::Debug for GpuViews {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuViews").field("adapter", &self.ctx.adapter_summary()).finish_non_exhaustive()
    }
}

impl GpuViews {
    pub fn new(render_state: &egui_wgpu::RenderState) -> Self {
        let ctx = RenderContext::from_device(
            render_state.device.clone(),
            render_state.queue.clone(),
            render_state.adapter.get_info(),
        );
        let composite = Arc::new(CompositeRenderer::new(
            &render_state.device,
            &render_state.queue,
            render_state.target_format,
        ));
        Self { ctx, composite, shapes: Vec::new(), meshes: Vec::new(), photo: None }
    }

    pub fn context(&self) -> &RenderContext {
        &self.ctx
    }

    /// Paints `shape` (without a texture) at `slot` of `painter` with the cheap pipeline: egui's
    /// tessellation of it, so the pixels egui would paint. Meshes painted in the previous frame
    /// are reused; call [`Self::end_frame`] once the frame's shapes are painted.
    pub fn paint_shape(&mut self, painter: &egui::Painter, slot: egui::layers::ShapeIdx, shape: egui::Shape) {
        let ctx = painter.ctx();
        let options = ctx.tessellation_options(|o| *o);
        let font_image_size = ctx.fonts(|f| f.font_image_size());
        // As `egui::Context::tessellate` sets it up (the prepared discs only serve small circles).
        let mut tessellator =
            egui::epaint::Tessellator::new(ctx.pixels_per_point(), options, font_image_size, Vec::new());
        tessellator.set_clip_rect(painter.clip_rect());
        let mut mesh = egui::epaint::Mesh::default();
        tessellator.tessellate_shape(shape, &mut mesh);
        if mesh.is_empty() {
            painter.set(slot, egui::Shape::Noop);
            return;
        }
        let vertices = composite_vertices(&mesh);
        let prepared =
            match self.shapes.iter_mut().find(|c| c.vertices == vertices && c.indices == mesh.indices) {
                Some(cached) => {
                    cached.used = true;
                    cached.mesh.clone()
                }
                None => {
                    let prepared =
                        self.composite.prepare_mesh(self.ctx.device(), &vertices, &mesh.indices, None);
                    self.shapes.push(CachedMesh {
                        vertices,
                        indices: mesh.indices.clone(),
                        mesh: prepared.clone(),
                        used: true,
                    });
                    prepared
                }
            };
        let callback = MeshCallback { renderer: self.composite.clone(), mesh: prepared };
        painter.set(slot, egui_wgpu::Callback::new_paint_callback(mesh.calc_bounds(), callback));
    }

    /// Drops the cached meshes this frame did not paint.
    pub fn end_frame(&mut self) {
        self.shapes.retain(|c| c.used);
        for c in &mut self.shapes {
            c.used = false;
        }
    }

    /// The meshes of `key`: uploaded already (by either view), or made by `draw` and uploaded
    /// (then the second value is true).
    fn meshes(
        &mut self,
        key: MeshKey,
        draw: impl FnOnce() -> ViewMeshes,
    ) -> Result<(Arc<UploadedMeshes>, bool), RenderError> {
        if let Some(m) = self.meshes.iter().find(|m| m.key == key) {
            return Ok((m.clone(), false));
        }
        let ViewMeshes { fixed, object } = draw();
        let device = self.ctx.device();
        let uploaded = Arc::new(UploadedMeshes {
            key,
            fixed: upload_meshes(device, &fixed)?,
            object: upload_meshes(device, &object)?,
            lighting: fixed.lighting,
            clear_colour: fixed.clear_colour,
        });
        // Two views, at most two sets in use.
        if self.meshes.len() == 2 {
            self.meshes.remove(0);
        }
        self.meshes.push(uploaded.clone());
        Ok((uploaded, true))
    }

    /// The photo cached under `key`, uploading it when the key is new.
    fn photo(&mut self, key: PhotoKey, image: &image::RgbImage) -> Result<GpuImage, RenderError> {
        if let Some((k, photo)) = &self.photo
            && *k == key
        {
            return Ok(photo.clone());
        }
        let photo = GpuImage::from_rgb(self.ctx.device(), self.ctx.queue(), image)?;
        self.photo = Some((key, photo.clone()));
        Ok(photo)
    }
}

/// A view's meshes as [`SceneDraw`]s: the object's alone (the previewed edit moves it), the rest.
#[derive(Debug)]
pub struct ViewMeshes {
    pub fixed: SceneDraw,
    pub object: SceneDraw,
}

/// A view's meshes on the GPU.
struct UploadedMeshes {
    key: MeshKey,
    fixed: Vec<(GpuMesh, Affine3A)>,
    object: Vec<(GpuMesh, Affine3A)>,
    lighting: crate::render::Lighting,
    clear_colour: crate::render::Rgba8,
}

/// A view's lines and points.
struct Overlays {
    key: SceneKey,
    lines: Vec<LineDraw>,
    points: Vec<PointDraw>,
}

/// Uploads `scene`'s meshes.
fn upload_meshes(device: &wgpu::Device, scene: &SceneDraw) -> Result<Vec<(GpuMesh, Affine3A)>, RenderError> {
    scene
        .meshes
        .iter()
        .filter(|m| !m.mesh.triangles.is_empty())
        .map(|m| Ok((GpuMesh::new(device, &m.mesh)?, m.world_from_object)))
        .collect()
}

/// A mesh [`GpuViews::paint_shape`] uploaded.
struct CachedMesh {
    vertices: Vec<CompositeVertex>,
    indices: Vec<u32>,
    mesh: PreparedMesh,
    /// Painted in this frame.
    used: bool,
}

/// `mesh`'s vertices as plain data (egui's layout).
fn composite_vertices(mesh: &egui::epaint::Mesh) -> Vec<CompositeVertex> {
    mesh.vertices
        .iter()
        .map(|v| CompositeVertex {
            pos: [v.pos.x, v.pos.y],
            uv: [v.uv.x, v.uv.y],
            colour: u32::from_le_bytes(v.color.to_array()),
        })
        .collect()
}

/// One view's target and caches.
#[derive(Default)]
pub struct Viewport {
    target: Option<OffscreenTarget>,
    /// The target's texture on the quad it was last shown on (made again when either changes).
    quad: Option<(Vec<CompositeVertex>, PreparedMesh)>,
    meshes: Option<Arc<UploadedMeshes>>,
    overlays: Option<Overlays>,
    /// What the target holds now: keys, the object's placement, the camera.
    rendered: Option<(MeshKey, SceneKey, Affine3A, Camera)>,
    /// Frames rendered, mesh sets uploaded by this view (for tests and the profile).
    pub renders: u64,
    pub uploads: u64,
    /// Seconds the last render took on the CPU side (prepare, encode, submit).
    pub last_render_seconds: f64,
}

impl std::fmt::Debug for Viewport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Viewport").field("renders", &self.renders).field("uploads", &self.uploads).finish()
    }
}

impl Viewport {
    /// The size in pixels a view of `rect` (points) gets at `pixels_per_point`.
    pub fn pixel_size(rect: egui::Rect, pixels_per_point: f32) -> (u32, u32) {
        let px = |v: f32| ((v * pixels_per_point).round() as u32).max(1);
        (px(rect.width()), px(rect.height()))
    }

    /// Makes the view's picture current (false when there is nothing to show): the meshes of
    /// `keys.0` (asked of `draw_meshes` only when neither view has them uploaded), the object's
    /// moved by `object_transform`, the lines and points of `keys.1` (asked of `draw_overlays`
    /// only when the key is new), over `photo` (an image, the key it is cached under and the part
    /// of it in view, [`BackgroundDraw::window`]) when given,
    /// seen by `camera` (whose image size is the target's size).
    #[expect(clippy::too_many_arguments)]
    pub fn render(
        &mut self,
        gpu: &mut GpuViews,
        keys: (MeshKey, SceneKey),
        object_transform: Affine3A,
        camera: &Camera,
        photo: Option<(PhotoKey, &image::RgbImage, [f32; 4])>,
        draw_meshes: impl FnOnce() -> ViewMeshes,
        draw_overlays: impl FnOnce() -> SceneDraw,
    ) -> Result<bool, RenderError> {
        let (mesh_key, overlay_key) = keys;
        if self.rendered.as_ref() == Some(&(mesh_key, overlay_key, object_transform, *camera)) {
            return Ok(self.target.is_some());
        }
        camera.validate()?;
        let start = std::time::Instant::now();
        if self.meshes.as_ref().map(|m| m.key) != Some(mesh_key) {
            let (meshes, uploaded) = gpu.meshes(mesh_key, draw_meshes)?;
            self.meshes = Some(meshes);
            self.uploads += u64::from(uploaded);
        }
        if self.overlays.as_ref().map(|o| o.key) != Some(overlay_key) {
            let scene = draw_overlays();
            self.overlays = Some(Overlays { key: overlay_key, lines: scene.lines, points: scene.points });
        }
        let (Some(up), Some(overlays)) = (&self.meshes, &self.overlays) else { return Ok(false) };
        let window = photo.map_or(BackgroundDraw::WHOLE, |p| p.2);
        let photo = photo.map(|(key, image, _)| gpu.photo(key, image)).transpose()?;
        let (width, height) = (camera.width, camera.height);
        let resized = self.target.as_ref().is_none_or(|t| (t.width(), t.height()) != (width, height));
        if resized {
            self.target = Some(OffscreenTarget::new(&gpu.ctx, width, height, up.clear_colour)?);
            self.quad = None;
        }
        let Some(target) = &mut self.target else { return Ok(false) };
        target.clear_colour = up.clear_colour;
        let device = gpu.ctx.device();
        let renderer = gpu.ctx.offscreen_scene_renderer();
        let fixed = up
            .fixed
            .iter()
            .map(|(mesh, world_from_object)| MeshDraw { mesh, world_from_object: *world_from_object });
        let object = up.object.iter().map(|(mesh, world_from_object)| MeshDraw {
            mesh,
            world_from_object: object_transform * *world_from_object,
        });
        let draws: Vec<MeshDraw<'_>> = fixed.chain(object).collect();
        let frame = SceneFrame {
            background: photo.as_ref().map(|p| BackgroundDraw::window(p, window)),
            meshes: &draws,
            lighting: up.lighting,
            lines: &overlays.lines,
            points: &overlays.points,
        };
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let prepared = renderer.prepare(device, camera, &frame)?;
        let mut encoder =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("editor view") });
        target.encode_scene(&mut encoder, renderer, &prepared)?;
        gpu.ctx.queue().submit([encoder.finish()]);
        if let Some(error) = pollster::block_on(scope.pop()) {
            return Err(error.into());
        }
        self.rendered = Some((mesh_key, overlay_key, object_transform, *camera));
        self.renders += 1;
        self.last_render_seconds = start.elapsed().as_secs_f64();
        Ok(true)
    }

    /// Shows the rendered picture on `rect` (points) with a paint callback at `slot` of `painter`:
    /// the pixels egui would draw for the target's texture as an image on `rect` with nearest
    /// filtering (its mesh, drawn with the cheap pipeline).
    pub fn paint(
        &mut self,
        gpu: &GpuViews,
        painter: &egui::Painter,
        slot: egui::layers::ShapeIdx,
        rect: egui::Rect,
    ) {
        let Some(target) = &self.target else { return };
        let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
        // `Shape::image`'s mesh (the texture id is not used).
        let mut mesh = egui::epaint::Mesh::default();
        mesh.add_rect_with_uv(rect, uv, egui::Color32::WHITE);
        let vertices = composite_vertices(&mesh);
        let prepared = match &self.quad {
            Some((v, prepared)) if *v == vertices => prepared.clone(),
            _ => {
                let view = target.colour_texture().create_view(&Default::default());
                let prepared =
                    gpu.composite.prepare_mesh(gpu.ctx.device(), &vertices, &mesh.indices, Some(&view));
                self.quad = Some((vertices, prepared.clone()));
                prepared
            }
        };
        let callback = MeshCallback { renderer: gpu.composite.clone(), mesh: prepared };
        painter.set(slot, egui_wgpu::Callback::new_paint_callback(rect, callback));
    }

    /// Forgets the uploaded scene (the next frame uploads again).
    pub fn invalidate(&mut self) {
        self.meshes = None;
        self.overlays = None;
        self.rendered = None;
    }

    /// Reads back what the view shows now (blocking), for "Export PNG".
    pub fn read_image(&self, gpu: &GpuViews) -> Option<Result<image::RgbaImage, RenderError>> {
        self.target.as_ref().map(|t| t.read_rgba(&gpu.ctx))
    }
}

/// Paints a [`PreparedMesh`] with the cheap pipeline.
struct MeshCallback {
    renderer: Arc<CompositeRenderer>,
    mesh: PreparedMesh,
}

impl egui_wgpu::CallbackTrait for MeshCallback {
    fn prepare(
        &self,
        _device: &wgpu::Device,
        queue: &wgpu::Queue,
        screen: &egui_wgpu::ScreenDescriptor,
        _encoder: &mut wgpu::CommandEncoder,
        _resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        self.renderer.set_screen(queue, screen.size_in_pixels, screen.pixels_per_point);
        Vec::new()
    }

    fn paint(
        &self,
        info: egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        _resources: &egui_wgpu::CallbackResources,
    ) {
        self.renderer.paint_mesh(pass, &self.mesh, info.screen_size_px);
    }
}

/// The 3D view's camera controls: orbit (yaw, pitch), zoom (distance factor) and pan (metres in
/// the camera's image plane).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitControl {
    pub orbit: Orbit,
    /// Camera-frame shift of the eye, metres (+x right, +y down).
    pub pan: Vec2,
    /// Frame the object and the hands instead of the whole body.
    pub focus_hands: bool,
}

impl Default for OrbitControl {
    fn default() -> Self {
        // The world is the camera frame: up is −y, the eye on the camera's side.
        Self { orbit: crate::scene_view::default_orbit(), pan: Vec2::ZERO, focus_hands: true }
    }
}

impl OrbitControl {
    /// Left drag: turn around the target; `delta` in points.
    pub fn rotate(&mut self, delta: egui::Vec2) {
        self.orbit.yaw -= delta.x * 0.008;
        self.orbit.pitch = (self.orbit.pitch + delta.y * 0.008).clamp(-1.5, 1.5);
    }

    /// Right or middle drag: slide the eye in the image plane; `metres_per_point` at the target.
    pub fn pan_by(&mut self, delta: egui::Vec2, metres_per_point: f32) {
        self.pan -= Vec2::new(delta.x, delta.y) * metres_per_point;
    }

    /// Scroll: move closer (positive `scroll`) or farther.
    pub fn zoom(&mut self, scroll: f32) {
        self.orbit.margin = (self.orbit.margin * (-scroll * 0.002).exp()).clamp(0.15, 8.0);
    }

    /// `camera` (framed by the orbit) with the pan applied.
    pub fn apply_pan(&self, mut camera: Camera) -> Camera {
        let shift = Affine3A::from_translation(-Vec3::new(self.pan.x, self.pan.y, 0.0));
        camera.camera_from_world = shift * camera.camera_from_world;
        camera
    }
}
