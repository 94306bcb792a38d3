//! The editor: eframe + egui, with the crate's wgpu renderer drawing the image and 3D views.
//!
//! Artists fix keyframe grasps here (drag the object, change the seating depth N, watch the
//! fingers re-close); researchers step through the stages. `grasphoi` with no arguments opens it
//! on the built-in demo scene, `grasphoi view BUNDLE` on any bundle.
//!
//! Modules and how data moves through them:
//! - [`EditorApp`] (here) owns the loaded scene ([`worker::Scene`]: bundle, body model, config),
//!   the run it shows (`Arc<PipelineRun>`), the [`edits::History`] of the user's
//!   [`edits::Edit`], the selected stage and the view settings. UI code never runs a stage: every
//!   command ("run all", an edit) goes to [`jobs::Jobs`] as a job for the background
//!   [`worker::Worker`], and what to show of its answers comes back from [`jobs::Jobs::poll`]
//!   each frame (the newest edit wins while dragging; a result older than the shown one is
//!   dropped).
//! - A frame ([`eframe::App::ui`]): poll the worker, apply the keyboard shortcuts, make the
//!   selected stage's state current, lay out the [`panels`] (which only read the app and push
//!   [`actions::Action`]s), paint the views into the places the layout left them, then apply the
//!   actions in order and repaint if there were any.
//! - [`edits`]: the edit state, undo/redo (one step per gesture), the drag maths and the
//!   `edits.json` side file.
//! - [`view_cache`]: what the views show and which of it is up to date (the stage state, its heat
//!   and previewed edit, the tinted photo, the keys of the uploaded meshes and overlays);
//!   [`viewport`]: the two views on the GPU (offscreen target per view, copied into the window by
//!   a paint callback; meshes uploaded once per key and shared by the views, a previewed drag only
//!   moves the object's), the panels' fills drawn by the same cheap pipeline, and the orbit
//!   camera controls.
//! - [`gizmo`]: the 3D view's joint picking and rotate gizmo as maths on the painted camera;
//!   `gizmo_ui` puts it on the app (a click selects a finger joint for the finger tools, a drag
//!   on one of its rings bends it as one undo step, the rings painted over the view).
//! - [`run_queries`]: what the editor reads off a run by hand (the placed object's centre, the
//!   searched N, the previewed move of an edit).
//! - [`export`]: glTF, OBJ and PNG exports.
//! - [`profile`]: `--profile`, per-frame timings while a script orbits the 3D view and drags
//!   the object, printed when the window closes.
//! - [`anim_editor`] and its [`timeline`]: `grasphoi view SCENE.glb`, a separate app on an
//!   animated scene (keyframe fixes, prop moves, save) sharing the [`viewport`] code.
//! - `crate::scene_view` turns a run and a stage into what the views draw (`stage_state`,
//!   `scene_draw`, `view_camera`, `penetration_heat`).
//!
//! Failures: a bundle that does not load, a failing stage or a GPU error is shown in the status
//! bar and the stage list; the editor keeps running on what it has.

pub mod actions;
pub mod anim_editor;
pub mod browser;
pub mod edits;
pub mod export;
pub mod fingers;
pub mod gizmo;
mod gizmo_ui;
pub mod image_zoom;
pub mod jobs;
pub mod panels;
pub mod profile;
pub mod run_queries;
pub mod timeline;
pub mod view_cache;
pub mod viewport;
pub mod worker;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context as _;
use glam::{Affine3A, Vec2, Vec3};

pub use self::edits::DragMode;
use self::edits::{Edit, Gesture, History, Pinhole};
pub use self::jobs::StageStatus;
use self::jobs::{JobKind, JobUpdate, Jobs, Request};
use self::profile::{ProfileOptions, Profiler};
use self::view_cache::{View, ViewCache, ViewSource};
use self::viewport::{GpuViews, OrbitControl};
use self::worker::Scene;
use crate::body::{BodyModel, Finger, Side};
use crate::io::SceneBundle;
use crate::pipeline::{PipelineConfig, PipelineRun, StageError, StageId};

use crate::scene_view as sv;

/// The margin around what H and O frame in the image view, a fraction of its size per side.
const FRAME_MARGIN: f32 = 0.15;

/// What the editor opens with.
#[derive(Debug)]
pub enum Startup {
    /// Nothing yet (open one with the menu or by dropping a folder).
    Empty,
    /// A bundle folder (or its `scene.json`): loaded, then the whole pipeline runs.
    Bundle(PathBuf),
    /// An already loaded scene, with a run to show (tests and callers with their own run).
    Loaded { scene: Arc<Scene>, run: Option<Arc<PipelineRun>> },
    /// The failure browser on results folders (a batch's output): [`browser`].
    Results(Vec<PathBuf>),
}

/// Timings for the status bar and the profile.
#[derive(Debug, Default)]
pub struct Timings {
    /// CPU time of the last frames' `ui`, seconds (newest last, at most 120).
    pub frame_seconds: VecDeque<f64>,
    /// Edit → shown final result (with its metrics), seconds, of the last edit jobs (newest
    /// last, at most 50).
    pub edit_latency_seconds: VecDeque<f64>,
    /// Edit → shown refined grasp (the run through `refine`, before its metrics), seconds.
    pub edit_grasp_latency_seconds: VecDeque<f64>,
}

impl Timings {
    fn push(queue: &mut VecDeque<f64>, value: f64, cap: usize) {
        if queue.len() == cap {
            queue.pop_front();
        }
        queue.push_back(value);
    }

    pub fn mean_frame_ms(&self) -> f64 {
        if self.frame_seconds.is_empty() {
            return 0.0;
        }
        1e3 * self.frame_seconds.iter().sum::<f64>() / self.frame_seconds.len() as f64
    }
}

/// The editor application.
pub struct EditorApp {
    scene: Option<Arc<Scene>>,
    run: Arc<PipelineRun>,
    /// The edit `run` was made with.
    run_edit: Edit,
    failure: Option<StageError>,
    history: History,
    /// Centre of the placed object before any edit, camera frame.
    base_centre: Option<Vec3>,
    /// The seating search's own N for the shown run.
    searched_n: Option<f64>,
    jobs: Jobs,
    views: ViewCache,
    pub selected_stage: StageId,
    /// The other stage of the A/B swap (key B): the one selected before.
    pub ab_stage: StageId,
    pub image_layers: sv::Layers,
    pub orbit_layers: sv::Layers,
    pub orbit: OrbitControl,
    pub selected_pair: Option<usize>,
    pub show_help: bool,
    /// Show "done" instead of stage times and hide the latency (reproducible screenshots).
    pub hide_timings: bool,
    drag_mode: DragMode,
    expanded_warnings: Option<StageId>,
    status: String,
    pub timings: Timings,
    /// Where the image and 3D views were laid out in the last frame (points).
    view_rects: [Option<egui::Rect>; 2],
    /// `--profile`: records frames and drives the script.
    profiler: Option<Profiler>,
    /// The results list of `grasphoi view RESULTS_DIR`.
    browser: Option<browser::Browser>,
    /// What the finger tools act on.
    pub finger_selection: Option<fingers::FingerSelection>,
    /// The finger sliders go past the joint limits.
    pub past_limits: bool,
    /// The finger joint picked in the 3D view (of the selected finger; see
    /// [`Self::selected_joint`]).
    picked_joint: Option<gizmo::JointId>,
    /// A joint was picked in the 3D view: the next layout opens the finger tools.
    reveal_finger_tools: bool,
    /// The gizmo ring being dragged.
    gizmo_drag: Option<gizmo_ui::GizmoDrag>,
    /// The joint limits of the loaded body's hands (left, right).
    hand_limits: Option<Arc<[crate::body::HandLimits; 2]>>,
    /// The image view's zoom and pan (the whole photo when a bundle is shown).
    image_zoom: image_zoom::ImageZoom,
    /// The per-finger contact columns of the selected stage's state, made once per shown run
    /// and stage, off the UI thread, while the per-finger table is open.
    finger_contacts: Option<FingerContactCache>,
    /// Wakes the UI (a background measurement is done).
    repaint: egui::Context,
}

/// [`fingers::finger_contacts`] of one run's state after one stage (the run is kept so that the
/// key cannot name a newer run at the same address).
struct FingerContactCache {
    run: Arc<PipelineRun>,
    stage: StageId,
    /// Filled by the measuring thread.
    rows: Arc<std::sync::OnceLock<Result<Vec<fingers::FingerContact>, String>>>,
}

impl std::fmt::Debug for EditorApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EditorApp")
            .field("shown_job", &self.jobs.shown_job())
            .field("selected_stage", &self.selected_stage)
            .field("edit", &self.history.current())
            .finish_non_exhaustive()
    }
}

/// Loads a bundle with its body model and configuration.
pub fn load_scene(path: &Path) -> anyhow::Result<Scene> {
    let bundle = SceneBundle::load(path)?;
    let config = PipelineConfig::from_overrides(bundle.manifest.config.as_ref())
        .with_context(|| format!("in {}", bundle.root.join("scene.json").display()))?;
    let model = crate::pipeline::run::load_body_model(&bundle)?;
    let truth = crate::pipeline::bundle_truth(&bundle, &model).ok().flatten();
    Ok(Scene { bundle, model, config, truth })
}

/// Writes the built-in demo scene (the default synthetic scene) into `dir` (which must not exist
/// or be empty) and returns it.
pub fn write_demo_bundle_to(dir: &Path) -> anyhow::Result<PathBuf> {
    let model = BodyModel::builtin_makehuman()?;
    let scene = crate::synth::scene::generate(&model, &crate::synth::scene::SynthOptions::default())?;
    crate::synth::write::write_bundle(&scene, &model, dir)?;
    Ok(dir.to_owned())
}

/// Writes the built-in demo scene into a new folder `demo` under the system's temporary
/// directory and returns it.
pub fn write_demo_bundle() -> anyhow::Result<PathBuf> {
    let stamp =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis());
    let parent = std::env::temp_dir().join(format!("grasphoi-demo-{}-{stamp}", std::process::id()));
    write_demo_bundle_to(&parent.join("demo"))
}

/// Opens the editor window and returns when it is closed. With `profile`, a script drives the
/// editor and a summary of the frame timings is printed to stdout when the window closes.
pub fn run_editor(startup: Startup, profile: Option<ProfileOptions>) -> anyhow::Result<()> {
    let options = eframe::NativeOptions {
        renderer: eframe::Renderer::Wgpu,
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1280.0, 800.0])
            .with_min_inner_size([640.0, 400.0])
            .with_title("grasphoi editor")
            .with_drag_and_drop(true),
        ..Default::default()
    };
    let surface = format!("window surface {:?}", options.wgpu_options.surface);
    eframe::run_native(
        "grasphoi",
        options,
        Box::new(move |cc| {
            let mut app = EditorApp::new(cc, startup);
            if let Some(profile) = profile {
                app.enable_profile(profile, surface);
            }
            Ok(Box::new(app))
        }),
    )
    .map_err(|e| anyhow::anyhow!("the editor window failed: {e}"))
}

impl EditorApp {
    /// The app for an eframe creation context (a window, or a kittest harness).
    pub fn new(cc: &eframe::CreationContext<'_>, startup: Startup) -> Self {
        let ctx = cc.egui_ctx.clone();
        let repaint = ctx.clone();
        let mut app = Self {
            scene: None,
            run: Arc::new(PipelineRun::default()),
            run_edit: Edit::default(),
            failure: None,
            history: History::default(),
            base_centre: None,
            searched_n: None,
            jobs: Jobs::spawn(move || ctx.request_repaint()),
            views: ViewCache::new(cc.wgpu_render_state.as_ref().map(GpuViews::new)),
            selected_stage: StageId::Metrics,
            ab_stage: StageId::Seat,
            image_layers: sv::Layers::default(),
            orbit_layers: sv::Layers::default(),
            orbit: OrbitControl::default(),
            selected_pair: None,
            show_help: false,
            hide_timings: false,
            drag_mode: DragMode::Plane,
            expanded_warnings: None,
            status: "ready".into(),
            timings: Timings::default(),
            view_rects: [None; 2],
            profiler: None,
            browser: None,
            finger_selection: None,
            past_limits: false,
            picked_joint: None,
            reveal_finger_tools: false,
            gizmo_drag: None,
            hand_limits: None,
            image_zoom: image_zoom::ImageZoom::whole(Vec2::ONE),
            finger_contacts: None,
            repaint,
        };
        app.image_layers.heatmap = false;
        app.orbit_layers.background = false;
        app.orbit_layers.s_vis = false;
        app.orbit_layers.s_occ = false;
        app.orbit_layers.s_a = false;
        if !app.views.has_gpu() {
            app.status = "no wgpu renderer: the views are off (run with the wgpu backend)".into();
        }
        match startup {
            Startup::Empty => {}
            Startup::Bundle(path) => app.open_bundle(&path),
            Startup::Loaded { scene, run } => app.set_scene(scene, run),
            Startup::Results(dirs) => match browser::Browser::load(&dirs) {
                Ok(b) => {
                    app.status = format!("{} results", b.rows().len());
                    app.browser = Some(b);
                }
                Err(e) => app.status = format!("cannot list the results: {e}"),
            },
        }
        app
    }

    /// The results list (`grasphoi view RESULTS_DIR`).
    pub fn browser(&self) -> Option<&browser::Browser> {
        self.browser.as_ref()
    }

    pub fn browser_mut(&mut self) -> Option<&mut browser::Browser> {
        self.browser.as_mut()
    }

    /// Opens row `row` of the results list in the editor (its bundle, all stages run), or goes
    /// back to the list (`None`).
    pub fn open_browser_row(&mut self, row: Option<usize>) {
        let Some(b) = &mut self.browser else { return };
        let Some(i) = row else {
            b.set_open(None);
            self.status = "results list".into();
            return;
        };
        let Some(bundle) = b.rows().get(i).map(|r| PathBuf::from(r.text("bundle"))) else { return };
        b.set_open(Some(i));
        self.open_bundle(&bundle);
    }

    fn apply_browser(&mut self, actions: Vec<browser::BrowserAction>) {
        for action in actions {
            match action {
                browser::BrowserAction::Open(i) => self.open_browser_row(Some(i)),
                browser::BrowserAction::Back => self.open_browser_row(None),
            }
        }
    }

    // ---- state the tests and panels read ----

    pub fn scene(&self) -> Option<&Arc<Scene>> {
        self.scene.as_ref()
    }

    /// The run the views show.
    pub fn run(&self) -> &Arc<PipelineRun> {
        &self.run
    }

    /// The edit the shown run was made with.
    pub fn run_edit(&self) -> Edit {
        self.run_edit
    }

    /// The current edit (what the next results will show).
    pub fn edit(&self) -> Edit {
        self.history.current()
    }

    pub fn history(&self) -> &History {
        &self.history
    }

    /// Whether the shown metrics are the previous run's, waiting for the running job's.
    pub fn metrics_updating(&self) -> bool {
        self.jobs.metrics_updating()
    }

    /// Generation of the job whose result is shown (0: the run given at start).
    pub fn shown_job(&self) -> u64 {
        self.jobs.shown_job()
    }

    /// Generation of the newest job asked for, if it has not come back yet.
    pub fn pending_job(&self) -> Option<u64> {
        self.jobs.pending_job()
    }

    pub fn is_busy(&self) -> bool {
        self.jobs.is_busy()
    }

    pub fn status(&self) -> &str {
        &self.status
    }

    pub fn failure(&self) -> Option<&StageError> {
        self.failure.as_ref()
    }

    /// Renders and uploads of (image view, 3D view).
    pub fn view_counters(&self) -> [(u64, u64); 2] {
        self.views.counters()
    }

    /// The placed object's centre with the current edit, camera frame.
    pub fn object_centre(&self) -> Option<Vec3> {
        self.base_centre.map(|c| self.history.current().object_edit.transform_point3(c))
    }

    /// The seating search's own N for the shown run.
    pub fn searched_n(&self) -> Option<f64> {
        self.searched_n
    }

    /// The status of `stage` as the stage list shows it.
    pub fn stage_status(&self, stage: StageId) -> StageStatus {
        if let Some(s) = self.jobs.live_status(stage) {
            return s.clone();
        }
        if let Some(f) = &self.failure
            && f.stage == stage
        {
            return StageStatus::Failed(f.kind.to_string());
        }
        match self.run.record(stage) {
            Some(r) => StageStatus::Done { seconds: r.seconds, warnings: r.warnings.clone() },
            None => StageStatus::NotRun,
        }
    }

    /// The state after the selected stage (cached per run and stage).
    pub fn stage_state(&mut self) -> Option<Arc<sv::StageState>> {
        let scene = self.scene.as_ref()?;
        Some(self.views.stage_state(scene, &self.run, self.selected_stage))
    }

    /// Number of contact pairs at the selected stage.
    pub fn pair_count(&self) -> usize {
        self.views.pair_count()
    }

    // ---- commands ----

    /// Loads the bundle at `path` and runs the whole pipeline on it; a failure is reported in
    /// the status bar and the current scene stays.
    pub fn open_bundle(&mut self, path: &Path) {
        match load_scene(path) {
            Ok(scene) => {
                self.set_scene(Arc::new(scene), None);
            }
            Err(e) => self.status = format!("cannot open {}: {e:#}", path.display()),
        }
    }

    /// "Open bundle…": a folder dialog (never used by tests).
    pub fn open_dialog(&mut self) {
        if let Some(dir) = rfd::FileDialog::new().set_title("Open a scene bundle folder").pick_folder() {
            self.open_bundle(&dir);
        }
    }

    /// Shows `scene`: with `run` when given, else runs the pipeline. Edits saved in the bundle's
    /// `edits.json` are applied.
    pub fn set_scene(&mut self, scene: Arc<Scene>, run: Option<Arc<PipelineRun>>) {
        let saved = edits::load_edits(&scene.bundle.root);
        let name = scene
            .bundle
            .root
            .file_name()
            .map_or_else(|| scene.bundle.root.display().to_string(), |n| n.to_string_lossy().into_owned());
        self.status = format!("opened {name}");
        let model = &scene.model;
        self.hand_limits = Some(Arc::new(Side::BOTH.map(|side| crate::body::HandLimits::new(model, side))));
        self.finger_selection = None;
        self.picked_joint = None;
        self.gizmo_drag = None;
        self.scene = Some(scene);
        self.views.new_bundle();
        self.run = Arc::new(PipelineRun::default());
        self.run_edit = Edit::default();
        self.history = History::default();
        self.failure = None;
        self.selected_pair = None;
        self.orbit = OrbitControl::default();
        self.image_zoom = image_zoom::ImageZoom::whole(self.photo_size());
        self.jobs.forget_in_flight();
        match run {
            Some(run) => {
                self.jobs.show_given_run();
                self.accept_run(run, Edit::default());
            }
            None => self.run_pipeline(StageId::Depth, StageId::Metrics, "open"),
        }
        match saved {
            Ok(Some(edit)) => {
                self.history = History::new(Edit::default());
                self.set_edit(edit, Gesture::Single);
                self.status = format!("opened with the saved {}", edits::EDITS_FILE);
            }
            Ok(None) => {}
            Err(e) => self.status = format!("ignored the saved edits: {e}"),
        }
    }

    /// Runs `from..=to` with the current edit, replacing the shown run when it comes back.
    pub fn run_pipeline(&mut self, from: StageId, to: StageId, reason: &'static str) {
        self.send_job(Request { from, to, edit: self.history.current(), reason, kind: JobKind::Command });
    }

    /// "Run all": every stage, from the start.
    pub fn run_all(&mut self) {
        self.run_pipeline(StageId::Depth, StageId::Metrics, "run all");
    }

    /// "Run to here": the stages not run yet, through `stage`.
    pub fn run_to(&mut self, stage: StageId) {
        let from = self.first_missing_stage().unwrap_or(stage).min(stage);
        self.run_pipeline(from, stage, "run to stage");
    }

    /// "Re-run from here": `stage` and everything after it.
    pub fn rerun_from(&mut self, stage: StageId) {
        let from = self.first_missing_stage().map_or(stage, |m| m.min(stage));
        self.run_pipeline(from, StageId::Metrics, "re-run from stage");
    }

    fn first_missing_stage(&self) -> Option<StageId> {
        StageId::ALL.into_iter().find(|s| self.run.record(*s).is_none())
    }

    /// Sends `request` on the shown run (nothing without a scene) and says so in the status bar.
    fn send_job(&mut self, request: Request) {
        let Some(scene) = &self.scene else { return };
        self.status = match self.jobs.submit(scene, &self.run, request) {
            Ok(()) => format!("{}: running {} to {}…", request.reason, request.from, request.to),
            Err(e) => e.to_string(),
        };
    }

    /// Sets the edit as part of `gesture` and re-runs what it affects.
    pub fn set_edit(&mut self, edit: Edit, gesture: Gesture) {
        if self.history.apply(edit, gesture, Instant::now()) {
            self.edit_changed();
        }
    }

    /// Ends a drag or slider gesture: the next change is a new undo step.
    pub fn end_gesture(&mut self) {
        self.history.end_gesture();
    }

    pub fn undo(&mut self) {
        if self.history.undo().is_some() {
            self.edit_changed();
            self.status = "undo".into();
        }
    }

    pub fn redo(&mut self) {
        if self.history.redo().is_some() {
            self.edit_changed();
            self.status = "redo".into();
        }
    }

    /// Drops the edits (an undoable step): back to the stages' own output.
    pub fn reset_edits(&mut self) {
        self.set_edit(Edit::default(), Gesture::Single);
    }

    /// Moves the object by a mouse drag in the image view: `delta_px` in photo pixels.
    pub fn drag_object(&mut self, mode: DragMode, delta_px: Vec2) {
        let (Some(centre), Some(scene)) = (self.object_centre(), &self.scene) else { return };
        let c = scene.bundle.manifest.camera;
        let camera = Pinhole { fx: c.fx as f32, fy: c.fy as f32 };
        let current = self.history.current();
        let e = current.object_edit;
        let object_edit = match mode {
            DragMode::Plane => edits::drag_in_image_plane(e, centre, delta_px, camera),
            DragMode::Depth => edits::drag_in_depth(e, centre, -delta_px.y * centre.z / camera.fy),
            DragMode::Rotate => edits::rotate_about_centre(e, centre, delta_px.x * 0.01, delta_px.y * 0.01),
            DragMode::Roll => edits::roll_about_centre(e, centre, delta_px.x * 0.01),
        };
        self.set_edit(Edit { object_edit, ..current }, Gesture::ObjectDrag);
    }

    /// Sets N (`None`: the seating search decides).
    pub fn set_seat_n(&mut self, n: Option<f64>, gesture: Gesture) {
        let current = self.history.current();
        self.set_edit(Edit { seat_n: n, ..current }, gesture);
    }

    /// The ground truth's body pose, when the bundle has one.
    pub fn truth_pose(&self) -> Option<&crate::body::BodyPose> {
        self.scene.as_ref()?.truth.as_ref().map(|t| &t.pose)
    }

    /// The image view's zoom and pan.
    pub fn image_zoom(&self) -> image_zoom::ImageZoom {
        self.image_zoom
    }

    /// The shown photo's size, pixels (1 × 1 without a bundle).
    pub fn photo_size(&self) -> Vec2 {
        self.scene.as_ref().map_or(Vec2::ONE, |s| {
            let (w, h) = s.bundle.image.dimensions();
            Vec2::new(w as f32, h as f32)
        })
    }

    /// Where the image view was laid out in the last frame (points).
    pub fn image_view_rect(&self) -> Option<egui::Rect> {
        self.view_rects[View::Image.index()]
    }

    /// Zooms the image view by `factor` about `pos` (points), the photo point under it kept.
    pub fn zoom_image(&mut self, pos: egui::Pos2, factor: f32) {
        let Some(rect) = self.image_view_rect() else { return };
        self.image_zoom = self.image_zoom.zoomed_about(rect, self.photo_size(), pos, factor);
    }

    /// Pans the image view by a drag of `delta` points.
    pub fn pan_image(&mut self, delta: egui::Vec2) {
        let Some(rect) = self.image_view_rect() else { return };
        self.image_zoom = self.image_zoom.panned_by(rect, self.photo_size(), delta);
    }

    /// The image view shows the whole photo again.
    pub fn reset_image_zoom(&mut self) {
        self.image_zoom = image_zoom::ImageZoom::whole(self.photo_size());
    }

    /// The box (photo pixels) of the hands at the selected stage: the bundle's 2D keypoints and
    /// the hand regions of the stage's pose projected through the bundle camera.
    pub fn hand_box(&self) -> Option<(Vec2, Vec2)> {
        let scene = self.scene.as_ref()?;
        let state = self.views.state(self.selected_stage)?;
        let camera = &scene.bundle.manifest.camera;
        let keypoints = state.keypoints.iter().flat_map(|(_, kp)| kp.iter().copied());
        let regions = state.hand_regions.iter().flat_map(|(_, mesh, _)| mesh.positions.iter());
        image_zoom::bounding_box(keypoints.chain(regions.filter_map(|&p| camera.project(p))))
    }

    /// The box (photo pixels) of the object at the selected stage: its mesh projected through
    /// the bundle camera, moved by an edit still re-running; before the object is placed, the
    /// bundle's object mask.
    pub fn object_box(&self) -> Option<(Vec2, Vec2)> {
        let scene = self.scene.as_ref()?;
        let camera = &scene.bundle.manifest.camera;
        let state = self.views.state(self.selected_stage);
        if let Some(object) = state.and_then(|s| s.object.as_ref()) {
            let moved = self.preview_transform().unwrap_or(Affine3A::IDENTITY);
            let projected =
                object.positions.iter().filter_map(|&p| camera.project(moved.transform_point3(p)));
            if let Some(b) = image_zoom::bounding_box(projected) {
                return Some(b);
            }
        }
        let mask = &scene.bundle.object_mask;
        let w = mask.width.max(1) as usize;
        let pixels = mask.data.iter().enumerate().filter(|(_, on)| **on).map(|(i, _)| (i % w, i / w));
        // Pixel (i, j) covers [i, i + 1] × [j, j + 1].
        let corners = pixels
            .flat_map(|(i, j)| [Vec2::new(i as f32, j as f32), Vec2::new(i as f32 + 1.0, j as f32 + 1.0)]);
        image_zoom::bounding_box(corners)
    }

    /// Frames the hands ([`Self::hand_box`]) or the object ([`Self::object_box`]) in the image
    /// view with a margin; says so when there is nothing to frame.
    pub fn frame_in_image(&mut self, hands: bool) {
        let what = if hands { "the hands" } else { "the object" };
        let (Some(rect), Some((lo, hi))) =
            (self.image_view_rect(), if hands { self.hand_box() } else { self.object_box() })
        else {
            self.status = format!("nothing to frame: {what} are not in this stage's state");
            return;
        };
        self.image_zoom = image_zoom::ImageZoom::framing(rect, self.photo_size(), lo, hi, FRAME_MARGIN);
        self.status = format!("image view: {what}");
    }

    /// The per-finger contact columns of the selected stage's state, once measured (see
    /// [`Self::measure_finger_contacts`]); an error says why there are none.
    pub fn finger_contacts(&self) -> Option<&Result<Vec<fingers::FingerContact>, String>> {
        self.finger_contacts_cache()?.rows.get()
    }

    fn finger_contacts_cache(&self) -> Option<&FingerContactCache> {
        self.finger_contacts
            .as_ref()
            .filter(|c| Arc::ptr_eq(&c.run, &self.run) && c.stage == self.selected_stage)
    }

    /// Whether the shown run and stage's per-finger contact columns are neither measured nor
    /// being measured.
    pub fn finger_contacts_missing(&self) -> bool {
        self.finger_contacts_cache().is_none()
    }

    /// Measures the per-finger contact columns of the selected stage's state on a thread of
    /// their own (about 13 ms, mostly the object's distance structure: too long for the UI
    /// thread on every result), unless they are measured or being measured; the UI is woken
    /// when they are done. An earlier run's measurement still under way is left to finish and
    /// dropped.
    fn measure_finger_contacts(&mut self) {
        if !self.finger_contacts_missing() {
            return;
        }
        let (Some(scene), Some(state)) = (&self.scene, self.views.state(self.selected_stage)) else { return };
        let rows = Arc::new(std::sync::OnceLock::new());
        self.finger_contacts = Some(FingerContactCache {
            run: self.run.clone(),
            stage: self.selected_stage,
            rows: rows.clone(),
        });
        let (scene, state, repaint) = (scene.clone(), state.clone(), self.repaint.clone());
        let measure = move || {
            let result = match &state.object {
                Some(object) if !state.hand_regions.is_empty() => {
                    fingers::finger_contacts(&scene.model, &state.hand_regions, object)
                        .map_err(|e| e.to_string())
                }
                _ => Err("no object or hands at this stage".into()),
            };
            rows.set(result).ok();
            repaint.request_repaint();
        };
        if let Err(e) = std::thread::Builder::new().name("finger contacts".into()).spawn(measure) {
            let failed = Arc::new(std::sync::OnceLock::from(Err(format!("could not start a thread: {e}"))));
            self.finger_contacts.as_mut().unwrap().rows = failed;
        }
    }

    /// The joint limits of `side`'s hand of the loaded body.
    pub fn hand_limits(&self, side: Side) -> Option<&crate::body::HandLimits> {
        self.hand_limits.as_deref().map(|l| &l[side.index()])
    }

    /// Sets (`Some`) or drops (`None`: back to hand assembly's) `finger`'s rotations.
    pub fn set_finger_rotations(
        &mut self,
        side: Side,
        finger: Finger,
        rotations: Option<[Vec3; 3]>,
        gesture: Gesture,
    ) {
        let mut edit = self.history.current();
        edit.hands.finger_mut(side, finger).rotations = rotations;
        self.set_edit(edit, gesture);
    }

    /// Locks or unlocks one finger (one undo step).
    pub fn set_finger_locked(&mut self, side: Side, finger: Finger, locked: bool) {
        let mut edit = self.history.current();
        edit.hands.finger_mut(side, finger).locked = locked;
        self.set_edit(edit, Gesture::Single);
    }

    /// Locks or unlocks a whole hand: its five fingers and its wrist (one undo step).
    pub fn set_hand_locked(&mut self, side: Side, locked: bool) {
        let mut edit = self.history.current();
        edit.hands.hand_mut(side).set_all_locked(locked);
        self.set_edit(edit, Gesture::Single);
    }

    /// "Open": the selected fingers back to hand assembly's pose (one undo step).
    pub fn open_selected_fingers(&mut self) {
        let Some(sel) = self.finger_selection else { return };
        let mut edit = self.history.current();
        for finger in sel.fingers() {
            edit.hands.finger_mut(sel.side, finger).rotations = None;
        }
        self.set_edit(edit, Gesture::Single);
    }

    /// "Close": the selected fingers closed one by one onto the seated object, from their current
    /// pose ([`crate::synth::grasp::close_fingers_on`]); one undo step, and the refinement re-runs
    /// from the new start.
    pub fn close_selected_fingers(&mut self) {
        let Some(sel) = self.finger_selection else { return };
        let (Some(scene), Some(hands)) = (&self.scene, &self.run.hands) else { return };
        let Some(object) = self.run.object_after(StageId::Seat) else {
            self.status = "close fingers: run through seat first".into();
            return;
        };
        let sdf = match crate::geometry::MeshSdf::new(&object) {
            Ok(sdf) => sdf,
            Err(e) => {
                self.status = format!("close fingers: {e}");
                return;
            }
        };
        let model = &scene.model;
        let mut edit = self.history.current();
        let mut pose = edit.hands.applied(model, &hands.pose);
        let fingers = sel.fingers();
        crate::synth::grasp::close_fingers_on(model, &mut pose, sel.side, &fingers, &|p| {
            sdf.signed_distance(p)
        });
        for &finger in &fingers {
            let r = [1, 2, 3].map(|level| pose.rotations[model.hand_joint(sel.side, finger, level)]);
            edit.hands.finger_mut(sel.side, finger).rotations = Some(r);
        }
        self.set_edit(edit, Gesture::Single);
    }

    fn edit_changed(&mut self) {
        self.views.edit_changed();
        let edit = self.history.current();
        let Some(from) = self.run_edit.first_affected_stage(&edit) else {
            // Back to what is shown (an undo to it): drop every result still in flight.
            self.jobs.forget_in_flight();
            self.status = "edit matches the shown result".into();
            return;
        };
        let from = self.first_missing_stage().map_or(from, |m| m.min(from));
        self.send_job(Request { from, to: StageId::Metrics, edit, reason: "edit", kind: JobKind::Edit });
    }

    /// Shows `run`, made with `edit`.
    fn accept_run(&mut self, run: Arc<PipelineRun>, edit: Edit) {
        self.run = run;
        self.run_edit = edit;
        self.views.new_run();
        self.base_centre = run_queries::placed_object_centre(&self.run, &edit);
        self.searched_n = run_queries::searched_n(&self.run);
        if let Some(p) = self.selected_pair
            && p >= self.pair_count()
        {
            self.selected_pair = None;
        }
    }

    /// Reads what the worker sent; returns whether anything shown changed.
    pub fn poll_worker(&mut self) -> bool {
        let updates = self.jobs.poll(&mut self.timings);
        let changed = !updates.is_empty();
        for update in updates {
            match update {
                JobUpdate::Status(status) => self.status = status,
                JobUpdate::Show { run, edit } => self.accept_run(run, *edit),
                JobUpdate::Finished { error } => self.failure = error,
            }
        }
        changed
    }

    /// Saves the current edit into the bundle folder (`edits.json`).
    pub fn save_edits(&mut self) -> anyhow::Result<PathBuf> {
        let scene = self.scene.as_ref().context("no bundle is open")?;
        let path = edits::save_edits(&scene.bundle.root, &self.history.current())?;
        self.status = format!("saved {}", path.display());
        Ok(path)
    }

    // ---- what the views draw ----

    /// How the current edit moves the object relative to the shown run at the selected stage.
    fn preview_transform(&self) -> Option<Affine3A> {
        let edit = self.history.current();
        run_queries::preview_transform(self.selected_stage, edit, self.run_edit, &self.run, self.searched_n)
    }

    /// Paints the views into the places the layout left them, then the panels' fills.
    fn paint(&mut self, layout: panels::Layout) {
        let preview = self.preview_transform();
        for (view, slot) in View::ALL.into_iter().zip(&layout.views) {
            let Some(slot) = slot else { continue };
            self.view_rects[view.index()] = Some(slot.rect);
            let Some(scene) = &self.scene else { continue };
            let source = ViewSource {
                scene,
                run: &self.run,
                stage: self.selected_stage,
                layers: if view == View::Image { self.image_layers } else { self.orbit_layers },
                orbit: &self.orbit,
                selected_pair: self.selected_pair,
                preview,
                image_zoom: self.image_zoom,
            };
            if let Err(e) = self.views.paint(view, &source, slot) {
                self.status = format!("cannot draw the view: {e}");
            }
            if view == View::Orbit {
                self.paint_joint_tools(slot);
            }
        }
        for fill in layout.fills {
            self.views.paint_fill(&fill.painter, fill.slot, fill.shape);
        }
        self.views.end_frame();
    }

    fn handle_dropped_files(&mut self, ctx: &egui::Context) {
        let dropped: Vec<PathBuf> =
            ctx.input(|i| i.raw.dropped_files.iter().map(|f| f.path().to_owned()).collect());
        if let Some(path) = dropped.first() {
            self.open_bundle(path);
        }
    }
}

impl eframe::App for EditorApp {
    fn raw_input_hook(&mut self, ctx: &egui::Context, raw_input: &mut egui::RawInput) {
        let state = self.profiler.is_some().then(|| self.profile_state());
        if let (Some(profiler), Some(state)) = (&mut self.profiler, state)
            && profiler.begin_frame(Instant::now(), &state, raw_input)
        {
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
    }

    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        let start = Instant::now();
        self.views.begin_frame();
        let ctx = ui.ctx().clone();
        self.poll_worker();
        self.handle_dropped_files(&ctx);
        let mut browser_actions = Vec::new();
        if let Some(b) = &mut self.browser {
            if !b.is_open() {
                browser::list_ui(b, ui, &mut browser_actions);
                self.apply_browser(browser_actions);
                return;
            }
            browser::open_bar(b, ui, &mut browser_actions);
        }
        for action in actions::shortcuts(&ctx) {
            self.apply(action);
        }
        // The panels read the selected stage's state (its pairs, its heat's range).
        if let Some(scene) = &self.scene {
            let heat = self.orbit_layers.heatmap || self.image_layers.heatmap;
            self.views.prepare(scene, &self.run, self.selected_stage, heat);
        }
        let mut actions = Vec::new();
        let layout = panels::ui(self, ui, &mut actions);
        self.paint(layout);
        if !actions.is_empty() {
            // What they change shows in the next frame.
            ctx.request_repaint();
        }
        for action in actions {
            self.apply(action);
        }
        if !browser_actions.is_empty() {
            ctx.request_repaint();
            self.apply_browser(browser_actions);
        }
        if self.jobs.is_busy() {
            // The worker wakes the UI on each event; this keeps the spinner turning.
            ctx.request_repaint_after(std::time::Duration::from_millis(100));
        }
        let ui_seconds = start.elapsed().as_secs_f64();
        Timings::push(&mut self.timings.frame_seconds, ui_seconds, 120);
        if let Some(profiler) = &mut self.profiler {
            profiler.add_ui(ui_seconds, self.views.seconds(), frame.info().cpu_usage);
            if profiler.started() {
                // Like a user's mouse: input every frame.
                ctx.request_repaint();
            } else {
                ctx.request_repaint_after(std::time::Duration::from_millis(100));
            }
        }
    }

    fn on_exit(&mut self) {
        if let Some(summary) = self.profile_summary() {
            print!("{summary}");
        }
    }
}
