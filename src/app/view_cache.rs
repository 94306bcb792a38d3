//! What the two views show and which of it is up to date, from the stage state down to the
//! offscreen targets on the GPU.
//!
//! Every cache is keyed by a plain struct of what its content depends on (`#[derive(Hash,
//! PartialEq, Eq)]`, compared whole), so a new dependency is a new field:
//! - the stage state ([`sv::StageState`] after the selected stage of the shown run) is made once
//!   per (run generation, stage), with its penetration heat (made when a heatmap layer is on) and
//!   the state moved by the previewed edit (made once per edit serial). Its mesh generation names
//!   its content for the uploaded meshes: a new run whose state at the stage draws the same keeps
//!   it (a drag's final result only adds metrics to its partial one, and re-uploads nothing);
//! - the photo with the enabled mask tints blended in is made once per [`PhotoKey`] (the bundle
//!   and, when a tint is on, which tints over which run);
//! - per view on the GPU ([`super::viewport`]): meshes are uploaded once per [`MeshKey`], lines and
//!   points rebuilt once per [`SceneKey`], the photo uploaded once per [`PhotoKey`], and a frame
//!   is rendered only when a key, the camera, the object's placement or the size changed.
//!
//! Keys name content by generations, never by the data: the bundle generation is bumped when a
//! bundle is shown, the run generation when a bundle or a run is.
//!
//! Layout never renders: the panels leave each view a [`ViewSlot`] in the paint order, and
//! [`ViewCache::paint`] fills it once they are laid out, keeping the camera it used ([`Drawn`])
//! for the clicks and drags the panels reported.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Context as _;
use glam::Affine3A;

use super::image_zoom::ImageZoom;
use super::viewport::{GpuViews, OrbitControl, ViewMeshes, Viewport};
use super::worker::Scene;
use crate::pipeline::{PipelineRun, StageId};
use crate::render::{Camera, RenderError};
use crate::scene_view as sv;

/// One of the two views.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum View {
    /// The bundle's camera, over the photo.
    Image,
    /// The 3D view's orbit camera.
    Orbit,
}

impl View {
    pub const ALL: [Self; 2] = [Self::Image, Self::Orbit];

    pub fn index(self) -> usize {
        match self {
            Self::Image => 0,
            Self::Orbit => 1,
        }
    }
}

/// The layer toggles of [`sv::Layers`], as a key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LayerKey {
    pub background: bool,
    pub body: bool,
    pub hands: bool,
    pub object: bool,
    pub heatmap: bool,
    pub pairs: bool,
    pub keypoints: bool,
    pub skeleton: bool,
    pub s_vis: bool,
    pub s_occ: bool,
    pub s_a: bool,
    pub ghost: bool,
    pub truth: bool,
}

impl From<&sv::Layers> for LayerKey {
    fn from(layers: &sv::Layers) -> Self {
        // Spelled out: a new layer is a compile error here, not a stale cache.
        let sv::Layers {
            background,
            body,
            hands,
            object,
            heatmap,
            pairs,
            keypoints,
            skeleton,
            s_vis,
            s_occ,
            s_a,
            ghost,
            truth,
        } = *layers;
        Self {
            background,
            body,
            hands,
            object,
            heatmap,
            pairs,
            keypoints,
            skeleton,
            s_vis,
            s_occ,
            s_a,
            ghost,
            truth,
        }
    }
}

/// What a view's meshes depend on (not the kind of view: both views draw the same meshes): when
/// it is unchanged, the uploaded meshes are reused, also by the other view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MeshKey {
    /// Names the content of the stage state drawn (bumped when a run or the bundle changes it).
    pub state_generation: u64,
    pub stage: StageId,
    /// The layers of the meshes but the object's, and of the object's mesh.
    pub fixed: LayerKey,
    pub object: LayerKey,
}

/// Everything a view's picture depends on besides the meshes' key, the camera and the object's
/// placement: when it is unchanged, the lines and points are reused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SceneKey {
    /// Bumped whenever the shown run or the bundle changes.
    pub run_generation: u64,
    pub stage: StageId,
    pub layers: LayerKey,
    pub view: View,
    pub selected_pair: Option<usize>,
    /// Non-zero while the views preview an edit whose re-run has not come back.
    pub preview: u64,
}

/// What the image view's photo is: the bundle's, with the enabled mask tints of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PhotoKey {
    pub bundle_generation: u64,
    /// `None`: the plain photo.
    pub tints: Option<TintKey>,
}

impl PhotoKey {
    /// The photo of the bundle of `bundle_generation` with the tints `layers` enable, of the run
    /// of `run_generation`.
    pub fn of(bundle_generation: u64, run_generation: u64, layers: &sv::Layers) -> Self {
        let tints = (layers.s_vis || layers.s_occ || layers.s_a).then_some(TintKey {
            s_vis: layers.s_vis,
            s_occ: layers.s_occ,
            s_a: layers.s_a,
            run_generation,
        });
        Self { bundle_generation, tints }
    }
}

/// The mask tints blended into the photo (at least one on), and the run whose masks they are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TintKey {
    pub s_vis: bool,
    pub s_occ: bool,
    pub s_a: bool,
    pub run_generation: u64,
}

/// Where the panels left a view to be painted: its rectangle (points) and a placeholder at its
/// place in the paint order.
#[derive(Clone)]
pub struct ViewSlot {
    pub painter: egui::Painter,
    pub slot: egui::layers::ShapeIdx,
    pub rect: egui::Rect,
    pub pixels_per_point: f32,
}

/// A view as painted in this frame: its camera (target pixels) and where it is.
#[derive(Clone, Copy, Debug)]
pub struct Drawn {
    pub camera: Camera,
    pub rect: egui::Rect,
    pub pixels_per_point: f32,
}

/// What the app's state says a view shows.
#[derive(Clone, Copy, Debug)]
pub struct ViewSource<'a> {
    pub scene: &'a Scene,
    pub run: &'a PipelineRun,
    pub stage: StageId,
    pub layers: sv::Layers,
    pub orbit: &'a OrbitControl,
    pub selected_pair: Option<usize>,
    /// How the current edit moves the object until its re-run comes back.
    pub preview: Option<Affine3A>,
    /// The image view's zoom and pan.
    pub image_zoom: ImageZoom,
}

/// The stage state, and what was made from it, for one run and stage.
struct StageCache {
    key: (u64, StageId),
    state: Arc<sv::StageState>,
    heat: Option<Arc<sv::Heat>>,
    /// The state with the object moved by the previewed edit of this serial.
    preview: Option<(u64, Arc<sv::StageState>)>,
    /// Names the state's content for the views' uploaded meshes: kept by a new run whose state
    /// at this stage is the same (a drag's metrics after its refined grasp, for one).
    mesh_generation: u64,
}

/// The views' caches, on the CPU and on the GPU.
pub struct ViewCache {
    gpu: Option<GpuViews>,
    /// Image view, 3D view.
    viewports: [Viewport; 2],
    run_generation: u64,
    bundle_generation: u64,
    stage: Option<StageCache>,
    /// The cache of the run before the shown one, until the new state is made.
    replaced: Option<StageCache>,
    next_mesh_generation: u64,
    /// Bumped on each edit change, for the views' preview of an edit not computed yet.
    preview_serial: u64,
    tinted_photo: Option<(PhotoKey, image::RgbImage)>,
    /// The views painted in this frame.
    drawn: [Option<Drawn>; 2],
    /// CPU time spent rendering the views in this frame, seconds.
    seconds: f64,
}

impl std::fmt::Debug for ViewCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewCache")
            .field("gpu", &self.gpu)
            .field("viewports", &self.viewports)
            .field("run_generation", &self.run_generation)
            .finish_non_exhaustive()
    }
}

impl ViewCache {
    pub fn new(gpu: Option<GpuViews>) -> Self {
        Self {
            gpu,
            viewports: Default::default(),
            run_generation: 0,
            bundle_generation: 0,
            stage: None,
            replaced: None,
            next_mesh_generation: 0,
            preview_serial: 0,
            tinted_photo: None,
            drawn: [None; 2],
            seconds: 0.0,
        }
    }

    pub fn has_gpu(&self) -> bool {
        self.gpu.is_some()
    }

    /// The GPU adapter, for the profile's summary.
    pub fn adapter_summary(&self) -> Option<String> {
        self.gpu.as_ref().map(|g| g.context().adapter_summary())
    }

    /// Renders and uploads of (image view, 3D view).
    pub fn counters(&self) -> [(u64, u64); 2] {
        self.viewports.each_ref().map(|v| (v.renders, v.uploads))
    }

    /// CPU time spent rendering the views in this frame, seconds.
    pub fn seconds(&self) -> f64 {
        self.seconds
    }

    /// A bundle is shown (its run follows).
    pub fn new_bundle(&mut self) {
        self.bundle_generation += 1;
        self.run_generation += 1;
    }

    /// A new run is shown: its state is made when first asked for, reusing the old one's meshes
    /// when it draws the same.
    pub fn new_run(&mut self) {
        self.run_generation += 1;
        self.replaced = self.stage.take();
    }

    /// The edit changed: the preview of it is made again.
    pub fn edit_changed(&mut self) {
        self.preview_serial += 1;
    }

    /// A new frame: nothing painted yet.
    pub fn begin_frame(&mut self) {
        self.seconds = 0.0;
        self.drawn = [None; 2];
    }

    /// Makes the state after `stage` current (and its heat, with `heat`), for the panels to read.
    pub fn prepare(&mut self, scene: &Scene, run: &PipelineRun, stage: StageId, heat: bool) {
        if heat {
            self.stage_heat(scene, run, stage);
        } else {
            self.stage_cache(scene, run, stage);
        }
    }

    /// The state after `stage` of the shown run (cached per run and stage).
    pub fn stage_state(&mut self, scene: &Scene, run: &PipelineRun, stage: StageId) -> Arc<sv::StageState> {
        self.stage_cache(scene, run, stage).state.clone()
    }

    /// The penetration heat of the state after `stage` (cached with the state).
    pub fn stage_heat(&mut self, scene: &Scene, run: &PipelineRun, stage: StageId) -> Arc<sv::Heat> {
        let cache = self.stage_cache(scene, run, stage);
        cache.heat.get_or_insert_with(|| Arc::new(sv::penetration_heat(&cache.state))).clone()
    }

    fn stage_cache(&mut self, scene: &Scene, run: &PipelineRun, stage: StageId) -> &mut StageCache {
        let key = (self.run_generation, stage);
        let cache = match self.stage.take() {
            Some(c) if c.key == key => c,
            old => {
                let state =
                    sv::stage_state_with_truth(&scene.bundle, &scene.model, scene.truth.as_ref(), run, stage);
                let old = old.or_else(|| self.replaced.take());
                self.replaced = None;
                match old {
                    // The same picture: its heat and uploaded meshes stay good.
                    Some(old) if old.key.1 == stage && same_drawing(&old.state, &state) => StageCache {
                        key,
                        state: Arc::new(state),
                        heat: old.heat,
                        preview: None,
                        mesh_generation: old.mesh_generation,
                    },
                    _ => {
                        self.next_mesh_generation += 1;
                        StageCache {
                            key,
                            state: Arc::new(state),
                            heat: None,
                            preview: None,
                            mesh_generation: self.next_mesh_generation,
                        }
                    }
                }
            }
        };
        self.stage.insert(cache)
    }

    /// The state after `stage` if it is made already (see [`Self::prepare`]).
    pub fn state(&self, stage: StageId) -> Option<&Arc<sv::StageState>> {
        self.stage.as_ref().filter(|c| c.key == (self.run_generation, stage)).map(|c| &c.state)
    }

    /// The heat of the state after `stage` if it is made already.
    pub fn heat(&self, stage: StageId) -> Option<&Arc<sv::Heat>> {
        self.stage.as_ref().filter(|c| c.key == (self.run_generation, stage)).and_then(|c| c.heat.as_ref())
    }

    /// Number of contact pairs in the cached state.
    pub fn pair_count(&self) -> usize {
        self.stage.as_ref().map_or(0, |c| c.state.pairs.len())
    }

    /// The stage state the views frame and overlay: the cached one, with the object moved by
    /// `delta` (an edit not computed yet; made once per edit), that move and the edit's serial
    /// (0: none).
    fn drawn_state(
        &mut self,
        scene: &Scene,
        run: &PipelineRun,
        stage: StageId,
        delta: Option<Affine3A>,
    ) -> (Arc<sv::StageState>, Affine3A, u64) {
        let serial = self.preview_serial;
        let cache = self.stage_cache(scene, run, stage);
        let Some(delta) = delta else { return (cache.state.clone(), Affine3A::IDENTITY, 0) };
        if let Some((s, moved)) = &cache.preview
            && *s == serial
        {
            return (moved.clone(), delta, serial);
        }
        let mut moved = sv::StageState::clone(&cache.state);
        if let Some(o) = &mut moved.object {
            *o = o.transformed(&delta);
        }
        for p in &mut moved.pairs {
            p.object = delta.transform_point3(p.object);
        }
        let moved = Arc::new(moved);
        cache.preview = Some((serial, moved.clone()));
        (moved, delta, serial)
    }

    /// Draws `view` of `source` into its `slot` (nothing without a GPU); the camera it used is
    /// kept as [`Self::drawn`].
    pub fn paint(&mut self, view: View, source: &ViewSource<'_>, slot: &ViewSlot) -> Result<(), RenderError> {
        let ViewSource { scene, run, stage, layers, orbit, selected_pair, preview, image_zoom } = *source;
        let image_view = view == View::Image;
        let base = self.stage_state(scene, run, stage);
        let (state, object_transform, preview) = self.drawn_state(scene, run, stage, preview);
        let heat = layers.heatmap.then(|| self.stage_heat(scene, run, stage));
        let (width, height) = Viewport::pixel_size(slot.rect, slot.pixels_per_point);
        let kind = if image_view { sv::ViewKind::Image } else { sv::ViewKind::Orbit(orbit.orbit) };
        let focus_hands = !image_view && orbit.focus_hands;
        let mut camera = sv::view_camera_focused(&scene.bundle, &state, &kind, focus_hands, width, height);
        let (pw, ph) = scene.bundle.image.dimensions();
        let photo_size = glam::Vec2::new(pw as f32, ph as f32);
        if image_view {
            // Meshes and overlays follow the zoom through the camera, the photo through its window.
            camera = image_zoom.camera(camera, photo_size);
        } else {
            camera = orbit.apply_pan(camera);
        }
        let [fixed_layers, object_layers, overlay_layers] = split_layers(&layers);
        let mesh_key = MeshKey {
            state_generation: self.stage_cache(scene, run, stage).mesh_generation,
            stage,
            fixed: LayerKey::from(&fixed_layers),
            object: LayerKey::from(&object_layers),
        };
        let overlay_key = SceneKey {
            run_generation: self.run_generation,
            stage,
            layers: LayerKey::from(&layers),
            view,
            selected_pair,
            preview,
        };
        // Behind the image view when its layer is on: the bundle's photo, with the enabled mask
        // tints blended in (made once per bundle, run and set of masks).
        let photo_key = PhotoKey::of(self.bundle_generation, self.run_generation, &layers);
        if image_view
            && layers.background
            && photo_key.tints.is_some()
            && self.tinted_photo.as_ref().map(|t| t.0) != Some(photo_key)
        {
            self.tinted_photo = Some((photo_key, sv::tinted_photo(&scene.bundle, run, &layers)));
        }
        let window = image_zoom.photo_window(photo_size);
        let photo = (image_view && layers.background).then(|| match &self.tinted_photo {
            Some((key, tinted)) if *key == photo_key => (photo_key, tinted, window),
            _ => (photo_key, &scene.bundle.image, window),
        });
        let Some(gpu) = self.gpu.as_mut() else { return Ok(()) };
        let viewport = &mut self.viewports[view.index()];
        let render_start = Instant::now();
        let (bundle, heat) = (&scene.bundle, heat.as_deref());
        let result = viewport.render(
            gpu,
            (mesh_key, overlay_key),
            object_transform,
            &camera,
            photo,
            // Unmoved: a previewed edit moves the object's mesh by `object_transform`.
            || view_meshes(bundle, run, &base, &layers, &kind, heat),
            || sv::scene_draw(bundle, run, &state, &overlay_layers, &kind, heat, selected_pair),
        );
        self.seconds += render_start.elapsed().as_secs_f64();
        self.drawn[view.index()] =
            Some(Drawn { camera, rect: slot.rect, pixels_per_point: slot.pixels_per_point });
        if result? {
            viewport.paint(gpu, &slot.painter, slot.slot, slot.rect);
        }
        Ok(())
    }

    /// How `view` was painted in this frame.
    pub fn drawn(&self, view: View) -> Option<Drawn> {
        self.drawn[view.index()]
    }

    /// The contact pair of the cached state nearest to `pos` (points) in a view `drawn`, within
    /// 8 points.
    pub fn pick_pair(&self, drawn: &Drawn, pos: egui::Pos2) -> Option<usize> {
        let state = &self.stage.as_ref()?.state;
        let Drawn { camera, rect, pixels_per_point: ppp } = drawn;
        let to_points =
            |p: glam::Vec3| camera.pixel_from_world(p).map(|px| rect.min + egui::vec2(px.x, px.y) / *ppp);
        state
            .pairs
            .iter()
            .enumerate()
            .filter_map(|(i, pair)| {
                let (a, b) = (to_points(pair.hand)?, to_points(pair.object)?);
                let ab = b - a;
                let t = ((pos - a).dot(ab) / ab.length_sq().max(1e-6)).clamp(0.0, 1.0);
                Some((i, (a + t * ab).distance(pos)))
            })
            .filter(|(_, d)| *d < 8.0)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }

    /// Paints a panel's fill with the views' cheap pipeline (see [`GpuViews::paint_shape`]).
    pub fn paint_fill(&mut self, painter: &egui::Painter, slot: egui::layers::ShapeIdx, shape: egui::Shape) {
        if let Some(gpu) = &mut self.gpu {
            gpu.paint_shape(painter, slot, shape);
        }
    }

    /// The frame's panels are painted.
    pub fn end_frame(&mut self) {
        if let Some(gpu) = &mut self.gpu {
            gpu.end_frame();
        }
    }

    /// Reads back what `view` shows now (blocking).
    pub fn read_image(&self, view: View) -> anyhow::Result<image::RgbaImage> {
        let gpu = self.gpu.as_ref().context("no GPU renderer")?;
        let viewport = &self.viewports[view.index()];
        Ok(viewport.read_image(gpu).context("the view has not been drawn yet")??)
    }
}

/// The meshes of a view of `state` with `layers` (the object's apart, see [`ViewMeshes`]): what
/// the UI thread makes, once for both views, when a new result or stage is shown.
pub fn view_meshes(
    bundle: &crate::io::SceneBundle,
    run: &PipelineRun,
    state: &sv::StageState,
    layers: &sv::Layers,
    kind: &sv::ViewKind,
    heat: Option<&sv::Heat>,
) -> ViewMeshes {
    let [fixed_layers, object_layers, _] = split_layers(layers);
    ViewMeshes {
        fixed: sv::scene_draw(bundle, run, state, &fixed_layers, kind, heat, None),
        object: sv::scene_draw(bundle, run, state, &object_layers, kind, heat, None),
    }
}

/// The layers of a view split by what they draw: the meshes but the object's, the object's
/// mesh, and the lines and points (in `scene_draw` each depends only on its own layers).
fn split_layers(layers: &sv::Layers) -> [sv::Layers; 3] {
    let none = sv::Layers::none();
    let fixed = sv::Layers { body: layers.body, hands: layers.hands, heatmap: layers.heatmap, ..none };
    let object = sv::Layers { object: layers.object, heatmap: layers.heatmap, ..none };
    let overlays = sv::Layers {
        pairs: layers.pairs,
        keypoints: layers.keypoints,
        skeleton: layers.skeleton,
        ghost: layers.ghost,
        truth: layers.truth,
        ..none
    };
    [fixed, object, overlays]
}

/// Whether two stage states draw the same (they may name different stages: a drag's partial
/// result stops at `refine`, its full result at `metrics`).
fn same_drawing(a: &sv::StageState, b: &sv::StageState) -> bool {
    let sv::StageState {
        stage: _,
        body,
        hand_regions,
        object,
        pairs,
        keypoints,
        projected_keypoints,
        model_keypoints,
        ghosts,
    } = a;
    *body == b.body
        && *hand_regions == b.hand_regions
        && *object == b.object
        && *pairs == b.pairs
        && *keypoints == b.keypoints
        && *projected_keypoints == b.projected_keypoints
        && *model_keypoints == b.model_keypoints
        && *ghosts == b.ghosts
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;

    /// Turns one layer on.
    type Toggle = fn(&mut sv::Layers);

    /// Every layer toggle, by name.
    const TOGGLES: [(&str, Toggle); 11] = [
        ("background", |l| l.background = true),
        ("body", |l| l.body = true),
        ("hands", |l| l.hands = true),
        ("object", |l| l.object = true),
        ("heatmap", |l| l.heatmap = true),
        ("pairs", |l| l.pairs = true),
        ("keypoints", |l| l.keypoints = true),
        ("skeleton", |l| l.skeleton = true),
        ("s_vis", |l| l.s_vis = true),
        ("s_occ", |l| l.s_occ = true),
        ("s_a", |l| l.s_a = true),
    ];

    fn with(toggle: Toggle) -> sv::Layers {
        let mut layers = sv::Layers::none();
        toggle(&mut layers);
        layers
    }

    #[test]
    fn every_layer_toggle_is_its_own_key() {
        let mut keys: HashSet<LayerKey> = TOGGLES.iter().map(|(_, t)| LayerKey::from(&with(*t))).collect();
        assert_eq!(keys.len(), TOGGLES.len());
        assert!(keys.insert(LayerKey::from(&sv::Layers::none())), "no layer on is a key of its own");
    }

    #[test]
    fn mesh_layers_are_the_mesh_toggles_only() {
        let mesh_keys = |layers: &sv::Layers| {
            let [fixed, object, _] = split_layers(layers);
            (LayerKey::from(&fixed), LayerKey::from(&object))
        };
        let none = mesh_keys(&sv::Layers::none());
        for (name, toggle) in TOGGLES {
            let draws_meshes = matches!(name, "body" | "hands" | "object" | "heatmap");
            assert_eq!(mesh_keys(&with(toggle)) != none, draws_meshes, "{name}");
        }
    }

    #[test]
    fn the_tinted_photo_is_keyed_by_its_run_and_tints_the_plain_one_by_its_bundle_only() {
        let plain = sv::Layers { background: true, ..sv::Layers::none() };
        assert_eq!(PhotoKey::of(3, 1, &plain), PhotoKey::of(3, 2, &plain));
        assert_ne!(PhotoKey::of(3, 1, &plain), PhotoKey::of(4, 1, &plain));
        let mut keys = HashSet::new();
        for (name, toggle) in TOGGLES {
            let key = PhotoKey::of(3, 1, &with(toggle));
            assert_eq!(key.tints.is_some(), name.starts_with("s_"), "{name}");
            if key.tints.is_some() {
                assert_ne!(key, PhotoKey::of(3, 2, &with(toggle)), "{name}: the masks are the run's");
                keys.insert(key);
            }
        }
        assert_eq!(keys.len(), 3, "each tint its own photo");
    }
}
