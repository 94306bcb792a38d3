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
//!   command ("run all", an edit) becomes a [`worker::Job`] for the background
//!   [`worker::Worker`], and finished runs come back as [`worker::WorkerEvent`]s, polled each
//!   frame. Generations order them: the newest edit wins while dragging, and a result older than
//!   the shown one is dropped.
//! - [`edits`]: the edit state, undo/redo (one step per gesture), the drag maths and the
//!   `edits.json` side file.
//! - [`viewport`]: the two views on the GPU (offscreen target per view, copied into the window by
//!   a paint callback; meshes uploaded once per stage/layers/run and shared by the views, a
//!   previewed drag only moves the object's), the panels' fills drawn by the same cheap pipeline,
//!   and the orbit camera controls.
//! - [`panels`]: the stage list, layer toggles, edit and metrics panels, the loss plot, the
//!   pairs list, the help window and the status bar.
//! - [`profile`]: `--profile`, per-frame timings while a script orbits the 3D view and drags
//!   the object, printed when the window closes.
//! - `crate::scene_view` turns a run and a stage into what the views draw (`stage_state`,
//!   `scene_draw`, `view_camera`, `penetration_heat`).
//!
//! Failures: a bundle that does not load, a failing stage or a GPU error is shown in the status
//! bar and the stage list; the editor keeps running on what it has.

pub mod edits;
pub mod panels;
pub mod profile;
pub mod viewport;
pub mod worker;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context as _;
use glam::{Affine3A, Vec2, Vec3};

use self::edits::{Edit, Gesture, History, Pinhole};
use self::profile::{ProfileOptions, Profiler};
use self::viewport::{GpuViews, MeshKey, OrbitControl, SceneKey, ViewMeshes, Viewport};
use self::worker::{Job, Scene, Worker, WorkerEvent};
use crate::body::BodyModel;
use crate::io::SceneBundle;
use crate::pipeline::{PipelineConfig, PipelineRun, StageError, StageId};

use crate::scene_view as sv;

/// What the editor opens with.
#[derive(Debug)]
pub enum Startup {
    /// Nothing yet (open one with the menu or by dropping a folder).
    Empty,
    /// A bundle folder (or its `scene.json`): loaded, then the whole pipeline runs.
    Bundle(PathBuf),
    /// An already loaded scene, with a run to show (tests and callers with their own run).
    Loaded { scene: Arc<Scene>, run: Option<Arc<PipelineRun>> },
}

/// Where a stage stands, for the stage list.
#[derive(Clone, Debug, PartialEq)]
pub enum StageStatus {
    NotRun,
    /// In the running job, not started yet.
    Queued,
    Running,
    Done {
        seconds: f64,
        warnings: Vec<String>,
    },
    Failed(String),
}

/// The job the UI waits for, and when it was asked for.
#[derive(Clone, Copy, Debug)]
struct Pending {
    generation: u64,
    to: StageId,
    reason: &'static str,
}

/// A drag of the object in the image view: how it moves the object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DragMode {
    /// Plain drag: in the image plane.
    Plane,
    /// Shift-drag: along the viewing ray (up: away from the camera).
    Depth,
    /// Ctrl-drag: turn about the object's centre (horizontal motion: about image y; vertical:
    /// about image x).
    Rotate,
    /// Alt-drag: turn about the viewing ray.
    Roll,
}

impl DragMode {
    pub fn from_modifiers(m: egui::Modifiers) -> Self {
        if m.shift {
            Self::Depth
        } else if m.command || m.ctrl {
            Self::Rotate
        } else if m.alt {
            Self::Roll
        } else {
            Self::Plane
        }
    }
}

/// What [`StageState`](sv::StageState) and heat were computed for.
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
    /// Bumped when the bundle or the shown run changes: the views' cache key.
    run_generation: u64,
    bundle_generation: u64,
    /// The photo with the image view's mask tints (S_vis, S_occ, S_a) blended in, and its key.
    tinted_photo: Option<(u64, image::RgbImage)>,
    run: Arc<PipelineRun>,
    /// The edit `run` was made with.
    run_edit: Edit,
    /// The job generation that produced `run`.
    shown_job: u64,
    /// `run` is a partial result: its metrics are the previous run's until the job is done.
    metrics_updating: bool,
    /// Results of jobs before this generation are dropped (a new bundle or pipeline command).
    min_accepted_job: u64,
    next_job: u64,
    pending: Option<Pending>,
    /// When each edit job still in flight was sent.
    edit_jobs: VecDeque<(u64, Instant)>,
    live_status: Vec<(StageId, StageStatus)>,
    failure: Option<StageError>,
    history: History,
    /// Centre of the placed object before any edit, camera frame.
    base_centre: Option<Vec3>,
    /// The seating search's own N for the shown run.
    searched_n: Option<f64>,
    pub selected_stage: StageId,
    pub image_layers: sv::Layers,
    pub orbit_layers: sv::Layers,
    pub orbit: OrbitControl,
    pub selected_pair: Option<usize>,
    pub show_help: bool,
    /// Show "done" instead of stage times and hide the latency (reproducible screenshots).
    pub hide_timings: bool,
    /// Wall time of the last accepted job.
    last_job_seconds: Option<f64>,
    drag_mode: DragMode,
    expanded_warnings: Option<StageId>,
    stage_cache: Option<StageCache>,
    /// The cache of the run before the shown one, until the new state is made.
    replaced_stage_cache: Option<StageCache>,
    next_mesh_generation: u64,
    /// Bumped on each edit change, for the views' preview of an edit not computed yet.
    preview_serial: u64,
    gpu: Option<GpuViews>,
    image_view: Viewport,
    orbit_view: Viewport,
    worker: Worker,
    status: String,
    pub timings: Timings,
    /// Where the image and 3D views were laid out in the last frame (points).
    view_rects: [Option<egui::Rect>; 2],
    /// CPU time spent rendering the views in this frame, seconds.
    views_seconds: f64,
    /// `--profile`: records frames and drives the script.
    profiler: Option<Profiler>,
}

impl std::fmt::Debug for EditorApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EditorApp")
            .field("run_generation", &self.run_generation)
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
    Ok(Scene { bundle, model, config })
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
        let worker = Worker::spawn(move || ctx.request_repaint());
        let mut app = Self {
            scene: None,
            run_generation: 0,
            bundle_generation: 0,
            tinted_photo: None,
            run: Arc::new(PipelineRun::default()),
            run_edit: Edit::default(),
            shown_job: 0,
            metrics_updating: false,
            min_accepted_job: 0,
            next_job: 1,
            pending: None,
            edit_jobs: VecDeque::new(),
            live_status: Vec::new(),
            failure: None,
            history: History::default(),
            base_centre: None,
            searched_n: None,
            selected_stage: StageId::Metrics,
            image_layers: sv::Layers::default(),
            orbit_layers: sv::Layers::default(),
            orbit: OrbitControl::default(),
            selected_pair: None,
            show_help: false,
            hide_timings: false,
            last_job_seconds: None,
            drag_mode: DragMode::Plane,
            expanded_warnings: None,
            stage_cache: None,
            replaced_stage_cache: None,
            next_mesh_generation: 0,
            preview_serial: 0,
            gpu: cc.wgpu_render_state.as_ref().map(GpuViews::new),
            image_view: Viewport::default(),
            orbit_view: Viewport::default(),
            worker,
            status: "ready".into(),
            timings: Timings::default(),
            view_rects: [None; 2],
            views_seconds: 0.0,
            profiler: None,
        };
        app.image_layers.heatmap = false;
        app.orbit_layers.background = false;
        app.orbit_layers.s_vis = false;
        app.orbit_layers.s_occ = false;
        app.orbit_layers.s_a = false;
        if app.gpu.is_none() {
            app.status = "no wgpu renderer: the views are off (run with the wgpu backend)".into();
        }
        match startup {
            Startup::Empty => {}
            Startup::Bundle(path) => app.open_bundle(&path),
            Startup::Loaded { scene, run } => app.set_scene(scene, run),
        }
        app
    }

    /// Turns on `--profile` (see [`profile`]); `surface` describes the window surface for the
    /// summary.
    pub fn enable_profile(&mut self, options: ProfileOptions, surface: String) {
        let adapter = self.gpu.as_ref().map_or_else(|| "none".to_owned(), |g| g.context().adapter_summary());
        self.profiler = Some(Profiler::new(options, adapter, surface));
    }

    /// The `--profile` summary so far (`None` without `--profile`).
    pub fn profile_summary(&mut self) -> Option<String> {
        let latencies = self.timings.edit_latency_seconds.clone();
        let grasp = self.timings.edit_grasp_latency_seconds.clone();
        let profiler = self.profiler.as_mut()?;
        profiler.set_edit_latencies(latencies, grasp);
        Some(profiler.summary())
    }

    /// What `--profile` needs to know about the app at a frame boundary.
    fn profile_state(&self) -> profile::AppState {
        let busy = self.is_busy();
        let views = match self.view_rects {
            [Some(image), Some(orbit)] => Some(profile::Views { image, orbit }),
            _ => None,
        };
        profile::AppState {
            ready: self.scene.is_some() && !busy,
            busy,
            counters: self.view_counters(),
            views,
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

    /// Generation of the job whose result is shown (0: the run given at start).
    /// Whether the shown metrics are the previous run's, waiting for the running job's.
    pub fn metrics_updating(&self) -> bool {
        self.metrics_updating
    }

    pub fn shown_job(&self) -> u64 {
        self.shown_job
    }

    /// Generation of the newest job asked for, if it has not come back yet.
    pub fn pending_job(&self) -> Option<u64> {
        self.pending.map(|p| p.generation)
    }

    pub fn is_busy(&self) -> bool {
        self.pending.is_some()
    }

    pub fn status(&self) -> &str {
        &self.status
    }

    pub fn failure(&self) -> Option<&StageError> {
        self.failure.as_ref()
    }

    /// Renders and uploads of (image view, 3D view).
    pub fn view_counters(&self) -> [(u64, u64); 2] {
        [
            (self.image_view.renders, self.image_view.uploads),
            (self.orbit_view.renders, self.orbit_view.uploads),
        ]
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
        if self.pending.is_some()
            && let Some((_, s)) = self.live_status.iter().find(|(s, _)| *s == stage)
        {
            return s.clone();
        }
        if let Some(f) = &self.failure
            && f.stage == stage
        {
            return StageStatus::Failed(f.message.clone());
        }
        match self.run.record(stage) {
            Some(r) => StageStatus::Done { seconds: r.seconds, warnings: r.warnings.clone() },
            None => StageStatus::NotRun,
        }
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
        self.scene = Some(scene);
        self.bundle_generation += 1;
        self.run_generation += 1;
        self.run = Arc::new(PipelineRun::default());
        self.run_edit = Edit::default();
        self.history = History::default();
        self.failure = None;
        self.selected_pair = None;
        self.orbit = OrbitControl::default();
        self.min_accepted_job = self.next_job;
        self.pending = None;
        self.live_status.clear();
        self.edit_jobs.clear();
        match run {
            Some(run) => self.accept_run(run, Edit::default(), 0),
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
        let generation = self.next_job;
        if self.send_job(from, to, reason) {
            // Results of edits asked for before this command are dropped.
            self.min_accepted_job = generation;
            self.edit_jobs.clear();
        }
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

    fn send_job(&mut self, from: StageId, to: StageId, reason: &'static str) -> bool {
        let Some(scene) = &self.scene else { return false };
        let generation = self.next_job;
        self.next_job += 1;
        let job = Job {
            generation,
            scene: scene.clone(),
            base: self.run.clone(),
            from,
            to,
            edit: self.history.current(),
            reason,
        };
        if !self.worker.send(job) {
            self.status = "the pipeline thread has stopped; restart the editor".into();
            return false;
        }
        self.pending = Some(Pending { generation, to, reason });
        self.live_status = StageId::ALL
            .into_iter()
            .filter(|s| (from..=to).contains(s))
            .map(|s| (s, StageStatus::Queued))
            .collect();
        self.status = format!("{reason}: running {from} to {to}…");
        true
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

    fn edit_changed(&mut self) {
        self.preview_serial += 1;
        let edit = self.history.current();
        let Some(from) = self.run_edit.first_affected_stage(&edit) else {
            // Back to what is shown (an undo to it): drop every result still in flight.
            self.min_accepted_job = self.next_job;
            self.pending = None;
            self.edit_jobs.clear();
            self.status = "edit matches the shown result".into();
            return;
        };
        let from = self.first_missing_stage().map_or(from, |m| m.min(from));
        let generation = self.next_job;
        if self.send_job(from, StageId::Metrics, "edit") {
            if self.edit_jobs.len() == 64 {
                self.edit_jobs.pop_front();
            }
            self.edit_jobs.push_back((generation, Instant::now()));
        }
    }

    fn accept_run(&mut self, run: Arc<PipelineRun>, edit: Edit, generation: u64) {
        self.run = run;
        self.run_edit = edit;
        self.shown_job = generation;
        self.run_generation += 1;
        self.replaced_stage_cache = self.stage_cache.take();
        self.base_centre = self
            .run
            .placed_object
            .as_ref()
            .and_then(crate::geometry::TriMesh::aabb)
            .map(|b| edit.object_edit.inverse().transform_point3(b.center()))
            .or_else(|| {
                let mesh = self.run.sphere_scaled.as_ref()?;
                let placed = match (&self.run.silhouette, &self.run.pose) {
                    (Some(s), _) => s.place(mesh),
                    (None, Some(p)) => p.place(mesh),
                    _ => return None,
                };
                placed.aabb().map(|b| b.center())
            });
        self.searched_n = self.run.seat.as_ref().map(|s| {
            self.run
                .record(StageId::Seat)
                .and_then(|r| r.output.get("n_searched"))
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(s.n)
        });
        if let Some(p) = self.selected_pair
            && p >= self.pair_count()
        {
            self.selected_pair = None;
        }
    }

    /// Reads what the worker sent; returns whether anything changed.
    pub fn poll_worker(&mut self) -> bool {
        let mut changed = false;
        while let Some(event) = self.worker.try_recv() {
            changed = true;
            let current = self.pending.is_some_and(|p| p.generation == event.generation());
            match event {
                WorkerEvent::Started { stage, .. } if current => {
                    self.set_live(stage, StageStatus::Running);
                    if let Some(p) = self.pending {
                        self.status =
                            format!("{}: {stage} ({}/{})…", p.reason, stage.index() + 1, p.to.index() + 1);
                    }
                }
                WorkerEvent::Finished { record, .. } if current => {
                    let status =
                        StageStatus::Done { seconds: record.seconds, warnings: record.warnings.clone() };
                    self.set_live(record.stage, status);
                }
                WorkerEvent::Partial { generation, run, edit }
                    if generation >= self.min_accepted_job && generation > self.shown_job =>
                {
                    if let Some(&(_, sent)) = self.edit_jobs.iter().find(|(g, _)| *g == generation) {
                        Timings::push(
                            &mut self.timings.edit_grasp_latency_seconds,
                            sent.elapsed().as_secs_f64(),
                            50,
                        );
                    }
                    self.accept_run(run, edit, generation);
                    self.metrics_updating = true;
                }
                WorkerEvent::Done { generation, run, edit, error, seconds } => {
                    if let Some(i) = self.edit_jobs.iter().position(|(g, _)| *g == generation) {
                        let sent = self.edit_jobs[i].1;
                        self.edit_jobs.drain(..=i);
                        if generation >= self.min_accepted_job {
                            Timings::push(
                                &mut self.timings.edit_latency_seconds,
                                sent.elapsed().as_secs_f64(),
                                50,
                            );
                        }
                    }
                    // `>=`: the job's own partial result may already be shown.
                    if generation >= self.min_accepted_job && generation >= self.shown_job {
                        self.accept_run(run, edit, generation);
                        self.metrics_updating = false;
                        self.failure = error;
                        self.status = match &self.failure {
                            Some(e) => format!("failed: {e}"),
                            None => format!("{} done", self.pending.map_or("run", |p| p.reason)),
                        };
                        self.last_job_seconds = Some(seconds);
                    }
                    if current {
                        self.pending = None;
                        self.live_status.clear();
                    }
                }
                _ => {}
            }
        }
        changed
    }

    fn set_live(&mut self, stage: StageId, status: StageStatus) {
        if let Some(entry) = self.live_status.iter_mut().find(|(s, _)| *s == stage) {
            entry.1 = status;
        }
    }

    /// Saves the current edit into the bundle folder (`edits.json`).
    pub fn save_edits(&mut self) -> anyhow::Result<PathBuf> {
        let scene = self.scene.as_ref().context("no bundle is open")?;
        let path = edits::save_edits(&scene.bundle.root, &self.history.current())?;
        self.status = format!("saved {}", path.display());
        Ok(path)
    }

    /// The shown run's meshes at the selected stage: body, hand regions, object (camera frame).
    fn export_parts(&mut self) -> anyhow::Result<Vec<(String, crate::geometry::TriMesh, [f32; 4])>> {
        let state = self.stage_state().context("nothing to export yet")?;
        let mut parts = Vec::new();
        if let Some(body) = &state.body {
            parts.push(("body".to_owned(), body.clone(), [0.8, 0.62, 0.52, 1.0]));
        }
        for (side, region, _) in &state.hand_regions {
            let name = match side {
                crate::body::Side::Left => "hand_left",
                crate::body::Side::Right => "hand_right",
            };
            parts.push((name.to_owned(), region.clone(), [0.9, 0.55, 0.45, 1.0]));
        }
        if let Some(object) = &state.object {
            parts.push(("object".to_owned(), object.clone(), [0.3, 0.55, 0.8, 1.0]));
        }
        anyhow::ensure!(!parts.is_empty(), "the selected stage has no meshes");
        Ok(parts)
    }

    /// Writes the selected stage's body, hands and object as one binary glTF (camera frame,
    /// metres).
    pub fn export_glb(&mut self, path: &Path) -> anyhow::Result<()> {
        self.refuse_bundle_file(path)?;
        let parts = self.export_parts()?;
        let glb: Vec<_> = parts
            .iter()
            .map(|(name, mesh, colour)| crate::geometry::save::GlbPart { name, mesh, colour: *colour })
            .collect();
        crate::geometry::save::write_glb(&glb, path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        self.status = format!("exported {}", path.display());
        Ok(())
    }

    /// Writes `body.obj`, `hand_*.obj` and `object.obj` of the selected stage into `dir`,
    /// refusing to replace files that exist.
    pub fn export_obj(&mut self, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
        let parts = self.export_parts()?;
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let paths: Vec<PathBuf> = parts.iter().map(|(name, _, _)| dir.join(format!("{name}.obj"))).collect();
        if let Some(existing) = paths.iter().find(|p| p.exists()) {
            anyhow::bail!("{} exists; choose an empty folder", existing.display());
        }
        for ((name, mesh, _), path) in parts.iter().zip(&paths) {
            crate::geometry::save::write_obj(
                mesh,
                path,
                &format!("grasphoi editor: {name}, camera space, metres"),
            )
            .with_context(|| format!("cannot write {}", path.display()))?;
        }
        self.status = format!("exported {} OBJ files to {}", paths.len(), dir.display());
        Ok(paths)
    }

    /// Saves what the 3D view (`image_view == false`) or the image view shows as a PNG.
    pub fn export_png(&mut self, image_view: bool, path: &Path) -> anyhow::Result<()> {
        self.refuse_bundle_file(path)?;
        let gpu = self.gpu.as_ref().context("no GPU renderer")?;
        let view = if image_view { &self.image_view } else { &self.orbit_view };
        let image = view.read_image(gpu).context("the view has not been drawn yet")??;
        let mut png = Vec::new();
        image.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        crate::geometry::save::write_atomic(path, &png)
            .with_context(|| format!("cannot write {}", path.display()))?;
        self.status = format!("exported {}", path.display());
        Ok(())
    }

    /// Exports never replace a file the open bundle reads (the save dialog's "replace?" covers
    /// every other file).
    fn refuse_bundle_file(&self, path: &Path) -> anyhow::Result<()> {
        let Some(scene) = &self.scene else { return Ok(()) };
        let manifest = scene.bundle.root.join(crate::io::MANIFEST_FILE);
        let inputs = crate::io::results::bundle_inputs(&manifest, &scene.bundle, &[edits::EDITS_FILE]);
        match crate::io::results::same_file_as(path, &inputs) {
            Some(input) => {
                anyhow::bail!("{} is a file of the open bundle: export somewhere else", input.display())
            }
            None => Ok(()),
        }
    }

    // ---- what the views draw ----

    /// The state after the selected stage (cached per run and stage).
    pub fn stage_state(&mut self) -> Option<Arc<sv::StageState>> {
        let scene = self.scene.clone()?;
        let key = (self.run_generation, self.selected_stage);
        if let Some(c) = &self.stage_cache
            && c.key == key
        {
            return Some(c.state.clone());
        }
        let state = sv::stage_state(&scene.bundle, &scene.model, &self.run, self.selected_stage);
        let old = self.stage_cache.take().or_else(|| self.replaced_stage_cache.take());
        self.replaced_stage_cache = None;
        let cache = match old {
            // The same picture: its heat and uploaded meshes stay good.
            Some(old) if old.key.1 == self.selected_stage && same_drawing(&old.state, &state) => StageCache {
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
        };
        let state = cache.state.clone();
        self.stage_cache = Some(cache);
        Some(state)
    }

    /// The penetration heat of the selected stage (cached with the state).
    fn stage_heat(&mut self) -> Option<Arc<sv::Heat>> {
        let state = self.stage_state()?;
        let cache = self.stage_cache.as_mut()?;
        Some(cache.heat.get_or_insert_with(|| Arc::new(sv::penetration_heat(&state))).clone())
    }

    /// Number of contact pairs at the selected stage.
    pub fn pair_count(&self) -> usize {
        self.stage_cache.as_ref().map_or(0, |c| c.state.pairs.len())
    }

    /// How the current edit moves the object relative to the shown run, for stages that show
    /// the edit (`contact` on), until the re-run comes back.
    fn preview_transform(&self) -> Option<Affine3A> {
        let edit = self.history.current();
        if self.selected_stage < StageId::Contact || edit == self.run_edit {
            return None;
        }
        let mut delta = edit.object_edit * self.run_edit.object_edit.inverse();
        if self.selected_stage >= StageId::Seat
            && let (Some(run_n), Some(n_ref)) = (self.run.seat.as_ref().map(|s| s.n), self.searched_n)
        {
            // Seating scales about the camera origin.
            let n = edit.seat_n.unwrap_or(n_ref);
            let s = Affine3A::from_scale(Vec3::splat((n / run_n) as f32));
            let seat_then = Affine3A::from_scale(Vec3::splat(run_n as f32));
            delta = s * seat_then * delta * seat_then.inverse();
        }
        (!delta.abs_diff_eq(Affine3A::IDENTITY, 1e-7)).then_some(delta)
    }

    /// The stage state the views frame and overlay: the cached one, with the object moved by an
    /// edit not computed yet (made once per edit), that edit's move and serial (0: none).
    fn drawn_state(&mut self) -> Option<(Arc<sv::StageState>, Affine3A, u64)> {
        let state = self.stage_state()?;
        let Some(delta) = self.preview_transform() else { return Some((state, Affine3A::IDENTITY, 0)) };
        let serial = self.preview_serial;
        let cache = self.stage_cache.as_mut()?;
        if let Some((s, moved)) = &cache.preview
            && *s == serial
        {
            return Some((moved.clone(), delta, serial));
        }
        let mut moved = sv::StageState::clone(&state);
        if let Some(o) = &mut moved.object {
            *o = o.transformed(&delta);
        }
        for p in &mut moved.pairs {
            p.object = delta.transform_point3(p.object);
        }
        let moved = Arc::new(moved);
        cache.preview = Some((serial, moved.clone()));
        Some((moved, delta, serial))
    }

    fn layer_bits(layers: &sv::Layers) -> u32 {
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
        } = *layers;
        [background, body, hands, object, heatmap, pairs, keypoints, skeleton, s_vis, s_occ, s_a]
            .iter()
            .enumerate()
            .fold(0u32, |acc, (i, &on)| acc | (u32::from(on) << i))
    }

    fn scene_key(&self, layers: &sv::Layers, image_view: bool, preview: u64) -> SceneKey {
        SceneKey {
            run_generation: self.run_generation,
            stage: self.selected_stage,
            layers: Self::layer_bits(layers),
            image_view,
            selected_pair: self.selected_pair,
            preview,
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
            ..none
        };
        [fixed, object, overlays]
    }

    /// Draws one view into `rect`; returns the camera used, in target pixels.
    fn paint_view(
        &mut self,
        ui: &egui::Ui,
        rect: egui::Rect,
        image_view: bool,
    ) -> Option<crate::render::Camera> {
        let scene = self.scene.clone()?;
        let base = self.stage_state()?;
        let (state, object_transform, preview) = self.drawn_state()?;
        let layers = if image_view { self.image_layers } else { self.orbit_layers };
        let heat = if layers.heatmap { self.stage_heat() } else { None };
        let (width, height) = Viewport::pixel_size(rect, ui.ctx().pixels_per_point());
        let kind = if image_view { sv::ViewKind::Image } else { sv::ViewKind::Orbit(self.orbit.orbit) };
        let focus_hands = !image_view && self.orbit.focus_hands;
        let mut camera = sv::view_camera_focused(&scene.bundle, &state, &kind, focus_hands, width, height);
        if !image_view {
            camera = self.orbit.apply_pan(camera);
        }
        let [fixed_layers, object_layers, overlay_layers] = Self::split_layers(&layers);
        let mesh_key = MeshKey {
            state_generation: self.stage_cache.as_ref()?.mesh_generation,
            stage: self.selected_stage,
            layers: Self::layer_bits(&fixed_layers) | Self::layer_bits(&object_layers),
        };
        let overlay_key = self.scene_key(&layers, image_view, preview);
        // Behind the image view when its layer is on: the bundle's photo, with the enabled mask
        // tints blended in (made once per bundle, run and set of masks).
        let masks = u64::from(layers.s_vis) | u64::from(layers.s_occ) << 1 | u64::from(layers.s_a) << 2;
        let photo_key = match masks {
            0 => self.bundle_generation << 40,
            _ => self.bundle_generation << 40 | masks << 32 | (self.run_generation & 0xffff_ffff),
        };
        if image_view
            && layers.background
            && masks != 0
            && self.tinted_photo.as_ref().map(|t| t.0) != Some(photo_key)
        {
            self.tinted_photo = Some((photo_key, sv::tinted_photo(&scene.bundle, &self.run, &layers)));
        }
        let photo = (image_view && layers.background).then(|| match (&self.tinted_photo, masks) {
            (Some((key, tinted)), 1..) if *key == photo_key => (photo_key, tinted),
            _ => (photo_key, &scene.bundle.image),
        });
        let run = self.run.clone();
        let selected_pair = self.selected_pair;
        let gpu = self.gpu.as_mut()?;
        let view = if image_view { &mut self.image_view } else { &mut self.orbit_view };
        let render_start = Instant::now();
        let (bundle, heat) = (&scene.bundle, heat.as_deref());
        let result = view.render(
            gpu,
            (mesh_key, overlay_key),
            object_transform,
            &camera,
            photo,
            || ViewMeshes {
                // Unmoved: a previewed edit moves the object's mesh by `object_transform`.
                fixed: sv::scene_draw(bundle, &run, &base, &fixed_layers, &kind, heat, None),
                object: sv::scene_draw(bundle, &run, &base, &object_layers, &kind, heat, None),
            },
            || sv::scene_draw(bundle, &run, &state, &overlay_layers, &kind, heat, selected_pair),
        );
        self.views_seconds += render_start.elapsed().as_secs_f64();
        match result {
            Ok(true) => view.paint(gpu, ui.painter(), rect),
            Ok(false) => {}
            Err(e) => self.status = format!("cannot draw the view: {e}"),
        }
        Some(camera)
    }

    /// The contact pair nearest to `pos` (points) in a view drawn with `camera` into `rect`,
    /// within 8 points.
    fn pick_pair(
        &self,
        camera: &crate::render::Camera,
        rect: egui::Rect,
        ppp: f32,
        pos: egui::Pos2,
    ) -> Option<usize> {
        let state = &self.stage_cache.as_ref()?.state;
        let to_points =
            |p: Vec3| camera.pixel_from_world(p).map(|px| rect.min + egui::vec2(px.x, px.y) / ppp);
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

    fn handle_shortcuts(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        use egui::{Key, KeyboardShortcut, Modifiers};
        let redo_shift = KeyboardShortcut::new(Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
        let redo_y = KeyboardShortcut::new(Modifiers::COMMAND, Key::Y);
        let undo = KeyboardShortcut::new(Modifiers::COMMAND, Key::Z);
        let save = KeyboardShortcut::new(Modifiers::COMMAND, Key::S);
        let open = KeyboardShortcut::new(Modifiers::COMMAND, Key::O);
        let reset_edits = KeyboardShortcut::new(Modifiers::COMMAND, Key::Backspace);
        // Longest combination first: Ctrl+Shift+Z must not also count as Ctrl+Z.
        if ctx.input_mut(|i| i.consume_shortcut(&redo_shift) || i.consume_shortcut(&redo_y)) {
            self.redo();
        }
        if ctx.input_mut(|i| i.consume_shortcut(&undo)) {
            self.undo();
        }
        if ctx.input_mut(|i| i.consume_shortcut(&save))
            && let Err(e) = self.save_edits()
        {
            self.status = format!("cannot save: {e:#}");
        }
        if ctx.input_mut(|i| i.consume_shortcut(&open)) {
            self.open_dialog();
        }
        if ctx.input_mut(|i| i.consume_shortcut(&reset_edits)) {
            self.reset_edits();
        }
        let pressed = |key: Key| ctx.input(|i| i.modifiers.is_none() && i.key_pressed(key));
        if pressed(Key::R) {
            self.orbit = OrbitControl::default();
        }
        if pressed(Key::H) || pressed(Key::F1) {
            self.show_help = !self.show_help;
        }
        if pressed(Key::Space) {
            self.run_all();
        }
        let digits = [
            Key::Num1,
            Key::Num2,
            Key::Num3,
            Key::Num4,
            Key::Num5,
            Key::Num6,
            Key::Num7,
            Key::Num8,
            Key::Num9,
            Key::Num0,
            Key::Minus,
        ];
        for (key, stage) in digits.into_iter().zip(StageId::ALL) {
            if pressed(key) {
                self.selected_stage = stage;
            }
        }
        let i = self.selected_stage.index();
        if pressed(Key::ArrowDown) && i + 1 < StageId::ALL.len() {
            self.selected_stage = StageId::ALL[i + 1];
        }
        if pressed(Key::ArrowUp) && i > 0 {
            self.selected_stage = StageId::ALL[i - 1];
        }
    }

    /// "Open bundle…": a folder dialog (never used by tests).
    pub fn open_dialog(&mut self) {
        if let Some(dir) = rfd::FileDialog::new().set_title("Open a scene bundle folder").pick_folder() {
            self.open_bundle(&dir);
        }
    }

    fn handle_dropped_files(&mut self, ctx: &egui::Context) {
        let dropped: Vec<PathBuf> =
            ctx.input(|i| i.raw.dropped_files.iter().map(|f| f.path().to_owned()).collect());
        if let Some(path) = dropped.first() {
            self.open_bundle(path);
        }
    }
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
    } = a;
    *body == b.body
        && *hand_regions == b.hand_regions
        && *object == b.object
        && *pairs == b.pairs
        && *keypoints == b.keypoints
        && *projected_keypoints == b.projected_keypoints
        && *model_keypoints == b.model_keypoints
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
        self.views_seconds = 0.0;
        let ctx = ui.ctx().clone();
        self.poll_worker();
        self.handle_dropped_files(&ctx);
        self.handle_shortcuts(&ctx);
        panels::ui(self, ui);
        if self.pending.is_some() {
            // The worker wakes the UI on each event; this keeps the spinner turning.
            ctx.request_repaint_after(std::time::Duration::from_millis(100));
        }
        let ui_seconds = start.elapsed().as_secs_f64();
        Timings::push(&mut self.timings.frame_seconds, ui_seconds, 120);
        if let Some(profiler) = &mut self.profiler {
            profiler.add_ui(ui_seconds, self.views_seconds, frame.info().cpu_usage);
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
