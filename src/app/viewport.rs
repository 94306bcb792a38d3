//! The image and 3D views on the GPU: each [`Viewport`] renders its [`SceneDraw`] with the
//! crate's offscreen renderer into its own colour + depth target (egui's pass has no depth
//! attachment) on egui's wgpu device, registers the colour texture with egui's renderer as a
//! native texture, and shows it as an image, one target pixel per screen pixel.
//!
//! Nothing is redone that did not change: meshes and lines are uploaded once per
//! [`SceneKey`] (run generation, stage, layers, highlighted pair), the photo once per bundle, and
//! a frame is rendered only when the key, the camera or the size changed. Orbiting the 3D view
//! re-renders with the uploaded meshes.
//!
//! (egui-wgpu samples a native `Rgba8Unorm` texture as is and writes it to the window's
//! non-sRGB format unchanged, so colours reach the screen byte for byte, as in the offscreen
//! renders and snapshots.)

use glam::{Affine3A, Vec2, Vec3};

use crate::render::{
    BackgroundDraw, Camera, GpuImage, GpuMesh, LineDraw, MeshDraw, OffscreenTarget, Orbit, PointDraw,
    RenderContext, RenderError, SceneDraw, SceneFrame,
};

/// Everything a view's picture depends on besides the camera: when it is unchanged, the uploaded
/// meshes are reused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SceneKey {
    /// Bumped whenever the shown run or the bundle changes.
    pub run_generation: u64,
    pub stage: crate::pipeline::StageId,
    /// The layer toggles as bits.
    pub layers: u32,
    pub image_view: bool,
    pub selected_pair: Option<usize>,
    /// Non-zero while the views preview an edit whose re-run has not come back.
    pub preview: u64,
}

/// The GPU side shared by the views: the crate's renderer on egui's device.
pub struct GpuViews {
    ctx: RenderContext,
    render_state: egui_wgpu::RenderState,
    /// The bundle photo, uploaded once per bundle generation.
    photo: Option<(u64, GpuImage)>,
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
        Self { ctx, render_state: render_state.clone(), photo: None }
    }

    pub fn context(&self) -> &RenderContext {
        &self.ctx
    }

    /// The photo of bundle `generation`, uploading it when it is new.
    fn photo(&mut self, generation: u64, image: &image::RgbImage) -> Result<GpuImage, RenderError> {
        if let Some((g, photo)) = &self.photo
            && *g == generation
        {
            return Ok(photo.clone());
        }
        let photo = GpuImage::from_rgb(self.ctx.device(), self.ctx.queue(), image)?;
        self.photo = Some((generation, photo.clone()));
        Ok(photo)
    }
}

/// A [`SceneDraw`] on the GPU, minus the photo.
struct Uploaded {
    key: SceneKey,
    meshes: Vec<(GpuMesh, Affine3A)>,
    has_photo: bool,
    lines: Vec<LineDraw>,
    points: Vec<PointDraw>,
    lighting: crate::render::Lighting,
    clear_colour: crate::render::Rgba8,
}

/// One view's target, texture registration and caches.
#[derive(Default)]
pub struct Viewport {
    target: Option<OffscreenTarget>,
    texture: Option<egui::TextureId>,
    uploaded: Option<Uploaded>,
    /// What the target holds now.
    rendered: Option<(SceneKey, Camera)>,
    /// Frames rendered, meshes uploaded (for tests and the profile).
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

    /// Makes the view's picture current for `key` and `camera` (whose image size is the target's
    /// size) and returns the egui texture showing it. `draw` is asked for the scene only when
    /// `key` is new; `photo` is the bundle's photo with its generation, drawn when the scene has a
    /// background.
    pub fn render(
        &mut self,
        gpu: &mut GpuViews,
        key: SceneKey,
        camera: &Camera,
        photo: (u64, &image::RgbImage),
        draw: impl FnOnce() -> SceneDraw,
    ) -> Result<Option<egui::TextureId>, RenderError> {
        if self.rendered.as_ref() == Some(&(key, *camera)) {
            return Ok(self.texture);
        }
        camera.validate()?;
        let start = std::time::Instant::now();
        if self.uploaded.as_ref().map(|u| u.key) != Some(key) {
            let scene = draw();
            let device = gpu.ctx.device();
            let meshes = scene
                .meshes
                .iter()
                .filter(|m| !m.mesh.triangles.is_empty())
                .map(|m| Ok((GpuMesh::new(device, &m.mesh)?, m.world_from_object)))
                .collect::<Result<Vec<_>, RenderError>>()?;
            self.uploaded = Some(Uploaded {
                key,
                meshes,
                has_photo: scene.background.is_some(),
                lines: scene.lines,
                points: scene.points,
                lighting: scene.lighting,
                clear_colour: scene.clear_colour,
            });
            self.uploads += 1;
        }
        let Some(up) = &self.uploaded else { return Ok(None) };
        let photo = if up.has_photo { Some(gpu.photo(photo.0, photo.1)?) } else { None };
        let (width, height) = (camera.width, camera.height);
        let resized = self.target.as_ref().is_none_or(|t| (t.width(), t.height()) != (width, height));
        if resized {
            self.target = Some(OffscreenTarget::new(&gpu.ctx, width, height, up.clear_colour)?);
        }
        let Some(target) = &mut self.target else { return Ok(None) };
        target.clear_colour = up.clear_colour;
        let device = gpu.ctx.device();
        let renderer = gpu.ctx.offscreen_scene_renderer();
        let draws: Vec<MeshDraw<'_>> = up
            .meshes
            .iter()
            .map(|(mesh, world_from_object)| MeshDraw { mesh, world_from_object: *world_from_object })
            .collect();
        let frame = SceneFrame {
            background: photo.as_ref().map(BackgroundDraw::new),
            meshes: &draws,
            lighting: up.lighting,
            lines: &up.lines,
            points: &up.points,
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
        if resized || self.texture.is_none() {
            let view = target.colour_texture().create_view(&Default::default());
            let mut egui_renderer = gpu.render_state.renderer.write();
            match self.texture {
                None => {
                    self.texture =
                        Some(egui_renderer.register_native_texture(device, &view, wgpu::FilterMode::Nearest));
                }
                Some(id) => {
                    egui_renderer.update_egui_texture_from_wgpu_texture(
                        device,
                        &view,
                        wgpu::FilterMode::Nearest,
                        id,
                    );
                }
            }
        }
        self.rendered = Some((key, *camera));
        self.renders += 1;
        self.last_render_seconds = start.elapsed().as_secs_f64();
        Ok(self.texture)
    }

    /// Forgets the uploaded scene (the next frame uploads again).
    pub fn invalidate(&mut self) {
        self.uploaded = None;
        self.rendered = None;
    }

    /// Reads back what the view shows now (blocking), for "Export PNG".
    pub fn read_image(&self, gpu: &GpuViews) -> Option<Result<image::RgbaImage, RenderError>> {
        self.target.as_ref().map(|t| t.read_rgba(&gpu.ctx))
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
