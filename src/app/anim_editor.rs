//! `grasphoi view SCENE.glb`: the editor on an artist's animated scene (a skinned character and
//! a prop), for fixing the grasp at keyframes and saving the keys back.
//!
//! It is its own eframe app ([`AnimEditorApp`]), sharing the bundle editor's GPU views
//! ([`super::viewport`]: the offscreen target, the uploaded meshes, the orbit controls) and the
//! scene view's drawing (`scene_view::meshes_and_pairs_draw`, `penetration_heat`), and running
//! the command line's fix ([`crate::pipeline::keyframe_fix::fix_scene`]).
//!
//! What the user changes is one [`AnimEdit`]: the frames to fix and the prop's moves (a world
//! offset per frame). The file shown is a pure function of the loaded scene and that edit
//! ([`apply_edit`]: the prop's translation keys written, then the fix at the chosen frames), made
//! on a worker thread (newest edit wins); undo and redo step through the edits and re-run it.
//! The posed frame (body, hands, prop, heat map, per-hand metrics by `metrics::report`) is made
//! on a second worker, so scrubbing never waits for a fix and the UI never waits for either.
//! Save writes the shown file with the same writer as `grasphoi fix` (atomically, never over
//! the input unless Save As names it, and then the input is copied to a backup first).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};

use anyhow::{Context as _, bail};
use glam::{Affine3A, Mat4, Vec3};

use super::timeline::Timeline;
use super::view_cache::{LayerKey, MeshKey, SceneKey, View};
use super::viewport::{GpuViews, OrbitControl, ViewMeshes, Viewport};
use crate::body::{MapChoice, Side};
use crate::geometry::TriMesh;
use crate::io::gltf_anim::{AnimatedScene, RigBinding, TIME_EPSILON, TrsPath};
use crate::metrics::report::{HandObjectReport, hand_object_report};
use crate::pipeline::StageId;
use crate::pipeline::keyframe_fix::{
    FixOptions, FixReport, FrameChoice, SEAT_RANGE_M, fix_scene, frame_of, prop_node,
};
use crate::scene_view as sv;

/// Frames per second the frames are counted in (as `grasphoi fix`'s default `--fps`).
pub const FPS: f32 = 24.0;

/// The 3D view frames the prop with the hands whose box comes this close to its box (metres).
pub const FRAMING_REACH_M: f32 = 0.05;

/// One press of a nudge button moves the prop this far (metres).
pub const NUDGE_M: f32 = 0.001;

/// The loaded scene: the file, its rig, its prop and its frames.
#[derive(Debug)]
pub struct AnimDoc {
    pub path: PathBuf,
    pub scene: Arc<AnimatedScene>,
    pub rig: Arc<RigBinding>,
    /// The prop node, its name and its mesh in its own frame.
    pub prop: usize,
    pub prop_name: String,
    pub prop_local: TriMesh,
    pub fps: f32,
    pub first: i64,
    pub last: i64,
    /// The frames holding a key on the complete hands' joints or on the prop.
    pub key_frames: Vec<i64>,
    /// The hands with every joint mapped.
    pub sides: Vec<Side>,
}

impl AnimDoc {
    /// Reads `path` with the rig's names mapped under `map`; a rig with no complete hand, no
    /// prop or a prop without triangles is an error naming the file.
    pub fn load(path: &Path, map: &MapChoice) -> anyhow::Result<Self> {
        let scene = AnimatedScene::load(path, None)?;
        let rig = RigBinding::new(&scene, map)?;
        let sides: Vec<Side> =
            [Side::Left, Side::Right].into_iter().filter(|s| rig.check.hands_complete[s.index()]).collect();
        if sides.is_empty() {
            bail!(
                "{}: the rig has no complete hand (wrist and 15 finger joints); see grasphoi rig-check",
                path.display()
            );
        }
        let prop = prop_node(&scene, None)?;
        let prop_local = scene.node_mesh(prop)?;
        let fps = FPS;
        let (t0, t1) = scene.time_range();
        let (first, last) = (frame_of(t0, fps), frame_of(t1, fps));
        let mut nodes = vec![prop];
        for &side in &sides {
            nodes.extend(rig.model.hand_joints(side).iter().map(|&j| rig.joint_nodes[j]));
        }
        let mut key_frames: Vec<i64> =
            scene.key_times(&nodes).into_iter().map(|t| frame_of(t, fps)).collect();
        key_frames.dedup();
        Ok(Self {
            path: path.to_owned(),
            prop_name: scene.names[prop].clone(),
            scene: Arc::new(scene),
            rig: Arc::new(rig),
            prop,
            prop_local,
            fps,
            first,
            last,
            key_frames,
            sides,
        })
    }

    fn time(&self, frame: i64) -> f32 {
        frame as f32 / self.fps
    }
}

/// What the user changed: an undo step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AnimEdit {
    /// Frames the fix runs on, sorted.
    pub fixed: Vec<i64>,
    /// The prop's move at a frame, world metres, sorted by frame (no zero moves).
    pub prop_moves: Vec<(i64, Vec3)>,
    /// "Seat the prop": the fix seats the prop against the hands first (`grasphoi fix --seat`).
    pub seat: bool,
    /// With `seat`: the seating offset (mm toward the palm) given at a frame instead of the
    /// search's, sorted by frame.
    pub seat_offsets_mm: Vec<(i64, f64)>,
}

impl AnimEdit {
    pub fn is_fixed(&self, frame: i64) -> bool {
        self.fixed.binary_search(&frame).is_ok()
    }

    /// The edit with `frame` fixed or not.
    pub fn with_fixed(&self, frame: i64, fixed: bool) -> Self {
        let mut e = self.clone();
        match (e.fixed.binary_search(&frame), fixed) {
            (Err(i), true) => e.fixed.insert(i, frame),
            (Ok(i), false) => {
                e.fixed.remove(i);
            }
            _ => {}
        }
        e
    }

    /// The edit with seating on or off (the given offsets are kept for when it is on again).
    pub fn with_seat(&self, seat: bool) -> Self {
        Self { seat, ..self.clone() }
    }

    /// The edit with the seating offset at `frame` given as `mm`.
    pub fn with_seat_offset(&self, frame: i64, mm: f64) -> Self {
        let mut e = self.clone();
        e.seat_offsets_mm.retain(|(f, _)| *f != frame);
        let i = e.seat_offsets_mm.partition_point(|(f, _)| *f < frame);
        e.seat_offsets_mm.insert(i, (frame, mm));
        e
    }

    /// The prop's move at `frame`.
    pub fn prop_move(&self, frame: i64) -> Vec3 {
        self.prop_moves.iter().find(|(f, _)| *f == frame).map_or(Vec3::ZERO, |m| m.1)
    }

    /// The edit with the prop moved by `by` at `frame`.
    pub fn with_prop_move(&self, frame: i64, by: Vec3) -> Self {
        let mut e = self.clone();
        let total = e.prop_move(frame) + by;
        e.prop_moves.retain(|(f, _)| *f != frame);
        if total != Vec3::ZERO {
            let i = e.prop_moves.partition_point(|(f, _)| *f < frame);
            e.prop_moves.insert(i, (frame, total));
        }
        e
    }
}

/// The file an edit makes.
#[derive(Debug)]
pub struct AnimOutput {
    pub edit: AnimEdit,
    /// The GLB, as Save writes it.
    pub glb: Arc<Vec<u8>>,
    pub scene: Arc<AnimatedScene>,
    /// The fix's report (per fixed frame, each hand's metrics before → after).
    pub report: Option<FixReport>,
}

impl AnimOutput {
    /// The loaded file, unedited.
    pub fn unedited(doc: &AnimDoc) -> Self {
        Self {
            edit: AnimEdit::default(),
            glb: Arc::new(doc.scene.bytes.clone()),
            scene: doc.scene.clone(),
            report: None,
        }
    }
}

/// The scene of `doc` with `edit` made: the prop's translation keys at the moved frames (keys
/// one frame either side hold the neighbours where they were when a key is added between keys),
/// then `grasphoi fix`'s refinement at the fixed frames.
pub fn apply_edit(doc: &AnimDoc, edit: &AnimEdit) -> anyhow::Result<AnimOutput> {
    if *edit == AnimEdit::default() {
        return Ok(AnimOutput::unedited(doc));
    }
    let mut scene = doc.scene.clone();
    let mut glb = doc.scene.bytes.clone();
    if !edit.prop_moves.is_empty() {
        let channel = scene.channel_of(doc.prop, TrsPath::Translation);
        let keyed = |t: f32| channel.is_some_and(|c| c.key_at(t).is_some());
        let moved: Vec<i64> = edit.prop_moves.iter().map(|m| m.0).collect();
        let mut keys: Vec<(f32, Vec3)> = Vec::new();
        for &(frame, by) in &edit.prop_moves {
            let t = doc.time(frame);
            let trs = scene.trs_at(t);
            let parent = scene.parents[doc.prop].map_or(Mat4::IDENTITY, |p| scene.world(&trs)[p]);
            keys.push((t, trs[doc.prop].translation + parent.inverse().transform_vector3(by)));
            if channel.is_some() && !keyed(t) {
                for f in [frame - 1, frame + 1] {
                    let tf = doc.time(f);
                    if f >= doc.first && f <= doc.last && !moved.contains(&f) && !keyed(tf) {
                        keys.push((tf, scene.trs_at(tf)[doc.prop].translation));
                    }
                }
            }
        }
        keys.sort_by(|a, b| a.0.total_cmp(&b.0));
        keys.dedup_by(|a, b| (a.0 - b.0).abs() < TIME_EPSILON);
        glb = scene.write_translation_keys(&[(doc.prop, keys)], 1.0 / doc.fps)?;
        scene = Arc::new(AnimatedScene::from_bytes(glb.clone(), &doc.path, None)?);
    }
    let mut report = None;
    if !edit.fixed.is_empty() {
        let options = FixOptions {
            frames: FrameChoice::Frames(edit.fixed.clone()),
            fps: doc.fps,
            seat: edit.seat,
            seat_offsets_mm: edit.seat_offsets_mm.clone(),
            ..Default::default()
        };
        let (fixed, r) = fix_scene(&scene, &doc.rig, &options)?;
        scene = Arc::new(AnimatedScene::from_bytes(fixed.clone(), &doc.path, None)?);
        glb = fixed;
        report = Some(r);
    }
    Ok(AnimOutput { edit: edit.clone(), glb: Arc::new(glb), scene, report })
}

/// One posed frame of a file: what the 3D view draws and the metrics panel lists.
#[derive(Debug)]
pub struct FrameView {
    pub frame: i64,
    /// The generation of the output it was posed from.
    pub output: u64,
    pub state: sv::StageState,
    pub heat: sv::Heat,
    /// Per complete hand: its region against the prop (`metrics::report`).
    pub metrics: Vec<(Side, Result<HandObjectReport, String>)>,
}

/// The scene at `frame` posed and measured.
pub fn frame_view(doc: &AnimDoc, scene: &AnimatedScene, frame: i64, output: u64) -> FrameView {
    let trs = scene.trs_at(doc.time(frame));
    let pose = doc.rig.pose(scene, &trs);
    let model = &doc.rig.model;
    let body = model.pose_mesh(&pose);
    let placed = Affine3A::from_mat4(scene.world(&trs)[doc.prop]);
    let object = TriMesh::new(
        doc.prop_local.positions.iter().map(|p| placed.transform_point3(*p)).collect(),
        doc.prop_local.triangles.clone(),
    );
    let hand_regions: Vec<(Side, TriMesh, Vec<u32>)> = doc
        .sides
        .iter()
        .map(|&side| {
            let region = model.hand_region(side);
            (side, body.submesh(&region), region)
        })
        .collect();
    let metrics = hand_regions
        .iter()
        .map(|(side, hand, _)| (*side, hand_object_report(hand, &object).map_err(|e| e.to_string())))
        .collect();
    let state = sv::StageState {
        stage: StageId::Refine,
        body: Some(body),
        hand_regions,
        object: Some(object),
        pairs: Vec::new(),
        keypoints: Vec::new(),
        projected_keypoints: Vec::new(),
        model_keypoints: Vec::new(),
        ghosts: Vec::new(),
    };
    let heat = sv::penetration_heat(&state);
    FrameView { frame, output, state, heat, metrics }
}

/// A thread answering requests one at a time, the newest first: requests queued behind a newer
/// one are dropped unanswered. Each answer carries its request's generation.
struct Latest<Q, A> {
    jobs: Sender<(u64, Q)>,
    answers: Receiver<(u64, A)>,
    next: u64,
    /// The newest request not answered yet.
    pending: Option<u64>,
}

impl<Q: Send + 'static, A: Send + 'static> Latest<Q, A> {
    fn spawn(
        name: &str,
        work: impl Fn(Q) -> A + Send + 'static,
        wake: impl Fn() + Send + 'static,
    ) -> std::io::Result<Self> {
        let (jobs, inbox) = channel::<(u64, Q)>();
        let (outbox, answers) = channel();
        std::thread::Builder::new().name(name.to_owned()).spawn(move || {
            while let Ok(mut job) = inbox.recv() {
                loop {
                    match inbox.try_recv() {
                        Ok(newer) => job = newer,
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => return,
                    }
                }
                let (generation, request) = job;
                if outbox.send((generation, work(request))).is_err() {
                    return;
                }
                wake();
            }
        })?;
        Ok(Self { jobs, answers, next: 0, pending: None })
    }

    fn submit(&mut self, request: Q) -> u64 {
        self.next += 1;
        // A closed channel (the thread is gone) leaves the request pending: the status says so.
        let _ = self.jobs.send((self.next, request));
        self.pending = Some(self.next);
        self.next
    }

    /// The newest answer that came back, if any.
    fn poll(&mut self) -> Option<(u64, A)> {
        let mut newest: Option<(u64, A)> = None;
        while let Ok(answer) = self.answers.try_recv() {
            if newest.as_ref().is_none_or(|n| answer.0 > n.0) {
                newest = Some(answer);
            }
        }
        if let (Some((g, _)), Some(p)) = (&newest, self.pending)
            && *g >= p
        {
            self.pending = None;
        }
        newest
    }

    /// Drops the wait for answers (they are ignored when they come).
    fn forget(&mut self) {
        self.pending = None;
    }
}

type FixAnswer = Result<AnimOutput, String>;

/// The open scene with its history, outputs and views.
struct Session {
    doc: Arc<AnimDoc>,
    /// Undo steps; `history[cursor]` is the current edit.
    history: Vec<AnimEdit>,
    cursor: usize,
    /// A drag is under way: its changes replace the current step.
    gesture: bool,
    output: Arc<AnimOutput>,
    output_generation: u64,
    frame_view: Option<Arc<FrameView>>,
    /// The (output, frame) last asked of the frame worker.
    frame_asked: Option<(u64, i64)>,
    frame: i64,
    /// Where Save writes (set by the first Save or by Save As).
    save_path: Option<PathBuf>,
}

/// The animated-scene editor.
pub struct AnimEditorApp {
    session: Option<Session>,
    /// Why the scene did not open.
    error: Option<String>,
    fixer: Latest<(Arc<AnimDoc>, AnimEdit), FixAnswer>,
    framer: Latest<(Arc<AnimDoc>, Arc<AnimatedScene>, i64, u64), FrameView>,
    gpu: Option<GpuViews>,
    viewport: Viewport,
    pub orbit: OrbitControl,
    pub playing: bool,
    play_clock: f32,
    status: String,
    /// Bumped for every new frame view (the view's mesh key).
    mesh_generation: u64,
}

impl std::fmt::Debug for AnimEditorApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AnimEditorApp")
            .field("frame", &self.frame())
            .field("edit", &self.edit())
            .field("status", &self.status)
            .finish_non_exhaustive()
    }
}

/// The 3D view's orbit for a Y-up scene: from the front (+z), a little to the side, from above.
fn default_orbit() -> OrbitControl {
    OrbitControl { orbit: crate::render::Orbit::default(), pan: glam::Vec2::ZERO, focus_hands: true }
}

/// Whether `path` names an animated scene for this editor: a `.glb` or `.gltf` file.
pub fn is_animated_scene_path(path: &Path) -> bool {
    path.is_file()
        && path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("glb") || e.eq_ignore_ascii_case("gltf"))
}

/// Opens the editor window on `path` and returns when it is closed.
pub fn run_anim_editor(path: PathBuf, map: MapChoice) -> anyhow::Result<()> {
    let options = eframe::NativeOptions {
        renderer: eframe::Renderer::Wgpu,
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1280.0, 800.0])
            .with_min_inner_size([640.0, 400.0])
            .with_title("grasphoi: animated scene"),
        ..Default::default()
    };
    eframe::run_native(
        "grasphoi-anim",
        options,
        Box::new(move |cc| Ok(Box::new(AnimEditorApp::new(cc, &path, &map)))),
    )
    .map_err(|e| anyhow::anyhow!("the editor window failed: {e}"))
}

impl AnimEditorApp {
    /// The editor on `path` (a load failure is shown in the window).
    pub fn new(cc: &eframe::CreationContext<'_>, path: &Path, map: &MapChoice) -> Self {
        let wake = |ctx: egui::Context| move || ctx.request_repaint();
        let fixer = Latest::spawn(
            "grasphoi-anim-fix",
            |(doc, edit): (Arc<AnimDoc>, AnimEdit)| apply_edit(&doc, &edit).map_err(|e| format!("{e:#}")),
            wake(cc.egui_ctx.clone()),
        );
        let framer = Latest::spawn(
            "grasphoi-anim-frame",
            |(doc, scene, frame, output): (Arc<AnimDoc>, Arc<AnimatedScene>, i64, u64)| {
                frame_view(&doc, &scene, frame, output)
            },
            wake(cc.egui_ctx.clone()),
        );
        let (fixer, framer) = match (fixer, framer) {
            (Ok(a), Ok(b)) => (a, b),
            (Err(e), _) | (_, Err(e)) => panic!("cannot start the editor's worker threads: {e}"),
        };
        let mut app = Self {
            session: None,
            error: None,
            fixer,
            framer,
            gpu: cc.wgpu_render_state.as_ref().map(GpuViews::new),
            viewport: Viewport::default(),
            orbit: default_orbit(),
            playing: false,
            play_clock: 0.0,
            status: "ready".into(),
            mesh_generation: 0,
        };
        app.open(path, map);
        app
    }

    /// Opens `path` in place of the current scene.
    pub fn open(&mut self, path: &Path, map: &MapChoice) {
        match AnimDoc::load(path, map) {
            Ok(doc) => {
                let doc = Arc::new(doc);
                let output = Arc::new(AnimOutput::unedited(&doc));
                self.status = format!(
                    "opened {}: prop {:?}, {} keyframes, frames {} to {}",
                    path.display(),
                    doc.prop_name,
                    doc.key_frames.len(),
                    doc.first,
                    doc.last
                );
                let frame = doc.key_frames.first().copied().unwrap_or(doc.first);
                self.session = Some(Session {
                    doc,
                    history: vec![AnimEdit::default()],
                    cursor: 0,
                    gesture: false,
                    output,
                    output_generation: 0,
                    frame_view: None,
                    frame_asked: None,
                    frame,
                    save_path: None,
                });
                self.error = None;
                self.fixer.forget();
                self.viewport.invalidate();
            }
            Err(e) => {
                let message = format!("cannot open {}: {e:#}", path.display());
                self.status.clone_from(&message);
                self.error = Some(message);
            }
        }
    }

    // ---- what tests and the panels read ----

    /// Why the scene did not open.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    pub fn status(&self) -> &str {
        &self.status
    }

    pub fn doc(&self) -> Option<&Arc<AnimDoc>> {
        self.session.as_ref().map(|s| &s.doc)
    }

    pub fn frame(&self) -> Option<i64> {
        self.session.as_ref().map(|s| s.frame)
    }

    /// The current edit.
    pub fn edit(&self) -> Option<&AnimEdit> {
        self.session.as_ref().map(|s| &s.history[s.cursor])
    }

    /// The file shown (the newest edit's once the worker is done).
    pub fn output(&self) -> Option<&Arc<AnimOutput>> {
        self.session.as_ref().map(|s| &s.output)
    }

    /// The posed frame shown.
    pub fn frame_view(&self) -> Option<&Arc<FrameView>> {
        self.session.as_ref().and_then(|s| s.frame_view.as_ref())
    }

    /// Whether a fix or a posed frame is still being made.
    pub fn is_busy(&self) -> bool {
        self.fixer.pending.is_some() || self.framer.pending.is_some()
    }

    /// Whether the shown frame view is of the shown file at the current frame.
    pub fn frame_is_current(&self) -> bool {
        self.session.as_ref().is_some_and(|s| {
            s.frame_view.as_ref().is_some_and(|v| v.frame == s.frame && v.output == s.output_generation)
        })
    }

    pub fn can_undo(&self) -> bool {
        self.session.as_ref().is_some_and(|s| s.cursor > 0)
    }

    pub fn can_redo(&self) -> bool {
        self.session.as_ref().is_some_and(|s| s.cursor + 1 < s.history.len())
    }

    /// Renders and uploads of the 3D view.
    pub fn view_counters(&self) -> (u64, u64) {
        (self.viewport.renders, self.viewport.uploads)
    }

    // ---- commands ----

    /// Shows `frame` (clamped to the animation).
    pub fn set_frame(&mut self, frame: i64) {
        if let Some(s) = &mut self.session {
            s.frame = frame.clamp(s.doc.first, s.doc.last);
        }
    }

    /// The nearest key after (`forward`) or before the current frame.
    pub fn step_key(&mut self, forward: bool) {
        let Some(s) = &self.session else { return };
        let next = if forward {
            s.doc.key_frames.iter().copied().find(|&k| k > s.frame)
        } else {
            s.doc.key_frames.iter().rev().copied().find(|&k| k < s.frame)
        };
        if let Some(k) = next {
            self.set_frame(k);
        }
    }

    /// Sets the edit: a new undo step, or (during a drag after its first change) the current one.
    fn set_edit(&mut self, edit: AnimEdit, drag: bool) {
        let Some(s) = &mut self.session else { return };
        if edit == s.history[s.cursor] {
            return;
        }
        if drag && s.gesture {
            s.history[s.cursor] = edit;
        } else {
            s.history.truncate(s.cursor + 1);
            s.history.push(edit);
            s.cursor += 1;
            s.gesture = drag;
        }
        self.edit_changed();
    }

    /// Ends a drag: the next change is a new undo step.
    pub fn end_gesture(&mut self) {
        if let Some(s) = &mut self.session {
            s.gesture = false;
        }
    }

    fn edit_changed(&mut self) {
        let Some(s) = &self.session else { return };
        let edit = s.history[s.cursor].clone();
        if edit == s.output.edit {
            self.fixer.forget();
            self.status = "the edit matches the shown file".into();
            return;
        }
        let what = if edit.fixed.is_empty() {
            "moving the prop".to_owned()
        } else {
            let frames: Vec<String> = edit.fixed.iter().map(i64::to_string).collect();
            format!("fixing frame{} {}", if frames.len() == 1 { "" } else { "s" }, frames.join(", "))
        };
        self.status = format!("{what}…");
        let doc = s.doc.clone();
        self.fixer.submit((doc, edit));
    }

    /// "Fix this frame".
    pub fn fix_this_frame(&mut self) {
        let (Some(edit), Some(frame)) = (self.edit(), self.frame()) else { return };
        let edit = edit.with_fixed(frame, true);
        self.set_edit(edit, false);
    }

    /// "Unfix this frame": its keys back to the file's.
    pub fn unfix_this_frame(&mut self) {
        let (Some(edit), Some(frame)) = (self.edit(), self.frame()) else { return };
        let edit = edit.with_fixed(frame, false);
        self.set_edit(edit, false);
    }

    /// "Fix all keyframes".
    pub fn fix_all_keyframes(&mut self) {
        let Some(s) = &self.session else { return };
        let mut edit = s.history[s.cursor].clone();
        for &k in &s.doc.key_frames {
            edit = edit.with_fixed(k, true);
        }
        self.set_edit(edit, false);
    }

    /// "Seat the prop" on or off; used by the fixes.
    pub fn set_seat(&mut self, seat: bool) {
        let Some(edit) = self.edit() else { return };
        let edit = edit.with_seat(seat);
        self.set_edit(edit, false);
    }

    /// The seating of the current frame in the shown file (seating on and the frame fixed).
    pub fn seat_move(&self) -> Option<&crate::pipeline::keyframe_fix::SeatMove> {
        let s = self.session.as_ref()?;
        if !(s.output.edit.seat && s.output.edit.is_fixed(s.frame)) {
            return None;
        }
        s.output.report.as_ref()?.frames.iter().find(|f| f.frame == s.frame)?.seat.as_ref()
    }

    /// Gives the current frame's seating offset (mm toward the palm); `drag`: part of a drag.
    /// The fix re-runs on the worker.
    pub fn set_seat_offset(&mut self, mm: f64, drag: bool) {
        let (Some(edit), Some(frame)) = (self.edit(), self.frame()) else { return };
        if !mm.is_finite() {
            return;
        }
        let edit = edit.with_seat_offset(frame, mm);
        self.set_edit(edit, drag);
    }

    /// Moves the prop by `by` (world metres) at the current frame; `drag`: part of a drag.
    pub fn move_prop(&mut self, by: Vec3, drag: bool) {
        let (Some(edit), Some(frame)) = (self.edit(), self.frame()) else { return };
        let edit = edit.with_prop_move(frame, by);
        self.set_edit(edit, drag);
    }

    pub fn undo(&mut self) {
        let Some(s) = &mut self.session else { return };
        if s.cursor > 0 {
            s.cursor -= 1;
            s.gesture = false;
            self.edit_changed();
            self.status = format!("undo: {}", self.status);
        }
    }

    pub fn redo(&mut self) {
        let Some(s) = &mut self.session else { return };
        if s.cursor + 1 < s.history.len() {
            s.cursor += 1;
            s.gesture = false;
            self.edit_changed();
            self.status = format!("redo: {}", self.status);
        }
    }

    /// "Save": the shown file to the last saved path, or the first time to `NAME-fixed.glb`
    /// beside the input (`NAME-fixed-2.glb`, … when that exists: nothing is written over).
    pub fn save(&mut self) -> anyhow::Result<PathBuf> {
        let s = self.session.as_ref().context("no scene is open")?;
        let path = match &s.save_path {
            Some(p) => p.clone(),
            None => free_sibling(&s.doc.path, "fixed", "glb"),
        };
        self.write(&path, false)
    }

    /// "Save As": to `path`, which the user chose. An existing file there (the input included)
    /// is first copied to a backup beside it (`NAME-bak.glb`, `NAME-bak-2.glb`, …).
    pub fn save_as(&mut self, path: &Path) -> anyhow::Result<PathBuf> {
        self.write(path, true)
    }

    fn write(&mut self, path: &Path, chosen: bool) -> anyhow::Result<PathBuf> {
        let result = self.write_inner(path, chosen);
        match &result {
            Ok(p) => self.status = format!("saved {}", p.display()),
            Err(e) => self.status = format!("not saved: {e:#}"),
        }
        result
    }

    fn write_inner(&mut self, path: &Path, chosen: bool) -> anyhow::Result<PathBuf> {
        let busy = self.fixer.pending.is_some();
        let s = self.session.as_mut().context("no scene is open")?;
        if busy || s.output.edit != s.history[s.cursor] {
            bail!("the fix is still running: save when it is done");
        }
        let is_input = crate::io::results::same_file_as(path, std::slice::from_ref(&s.doc.path)).is_some();
        if is_input && !chosen {
            bail!("{} is the input: use Save As to write over it", path.display());
        }
        let ours = s.save_path.as_deref() == Some(path);
        if path.exists() && (chosen || is_input) && !ours {
            let backup = free_sibling(path, "bak", "glb");
            std::fs::copy(path, &backup).with_context(|| {
                format!("cannot back {} up to {}: nothing written", path.display(), backup.display())
            })?;
        }
        crate::geometry::save::write_atomic(path, &s.output.glb)
            .with_context(|| format!("cannot write {}", path.display()))?;
        s.save_path = Some(path.to_owned());
        Ok(path.to_owned())
    }

    /// "Save As…": a file dialog (never used by tests).
    fn save_as_dialog(&mut self) {
        let Some(s) = &self.session else { return };
        let dir = s.doc.path.parent().map(Path::to_owned).unwrap_or_default();
        let name = free_sibling(&s.doc.path, "fixed", "glb");
        let name = name.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if let Some(path) = rfd::FileDialog::new()
            .set_title("Save the fixed scene")
            .add_filter("glTF binary", &["glb"])
            .set_directory(dir)
            .set_file_name(name)
            .save_file()
        {
            let _ = self.save_as(&path);
        }
    }

    // ---- frames ----

    /// Reads the workers' answers and asks for the posed frame when it is not the shown one.
    pub fn poll_workers(&mut self) -> bool {
        let mut changed = false;
        if let Some((generation, answer)) = self.fixer.poll()
            && let Some(s) = &mut self.session
            && generation > s.output_generation
        {
            changed = true;
            match answer {
                Ok(output) => {
                    self.status = fix_status(&output);
                    s.output = Arc::new(output);
                    s.output_generation = generation;
                }
                Err(e) => self.status = format!("the fix failed: {e}"),
            }
        }
        if let Some((_, view)) = self.framer.poll()
            && let Some(s) = &mut self.session
            && s.frame_view.as_ref().is_none_or(|v| (v.output, v.frame) != (view.output, view.frame))
        {
            s.frame_view = Some(Arc::new(view));
            self.mesh_generation += 1;
            changed = true;
        }
        if let Some(s) = &mut self.session {
            let wanted = (s.output_generation, s.frame);
            let shown = s.frame_view.as_ref().map(|v| (v.output, v.frame));
            if s.frame_asked != Some(wanted) && shown != Some(wanted) {
                s.frame_asked = Some(wanted);
                self.framer.submit((s.doc.clone(), s.output.scene.clone(), s.frame, s.output_generation));
            }
        }
        changed
    }

    /// The metrics lines of the current frame: before → after where it was fixed.
    pub fn metrics_lines(&self) -> Vec<String> {
        let Some(s) = &self.session else { return Vec::new() };
        let mut lines = Vec::new();
        let fixed = s
            .output
            .report
            .as_ref()
            .and_then(|r| r.frames.iter().find(|f| f.frame == s.frame))
            .filter(|_| s.output.edit.is_fixed(s.frame));
        if let Some(f) = fixed {
            if f.hands.is_empty() {
                lines.push("fixed: no hand near the prop, unchanged".to_owned());
            }
            for h in &f.hands {
                lines.push(format!("{} hand (fixed): {}", h.side.name(), h.before_after(true)));
            }
            if let Some(seat) = &f.seat {
                lines.push(format!("seat: {}", seat.describe()));
            }
            return lines;
        }
        let Some(v) = s.frame_view.as_ref().filter(|v| v.frame == s.frame) else {
            return vec!["measuring…".to_owned()];
        };
        for (side, m) in &v.metrics {
            lines.push(match m {
                Ok(m) => format!(
                    "{} hand: CPP {:.1} %, PD {:.2} mm (max {:.2}), IV {:.2} cm3",
                    side.name(),
                    m.cpp_percent,
                    m.pd_mean_mm,
                    m.pd_max_mm,
                    m.iv_cm3
                ),
                Err(e) => format!("{} hand: cannot measure: {e}", side.name()),
            });
        }
        lines
    }

    /// The current frame's metrics of `side`, of the shown file (`None` while being measured).
    pub fn frame_metrics(&self, side: Side) -> Option<&HandObjectReport> {
        if !self.frame_is_current() {
            return None;
        }
        let v = self.frame_view()?;
        v.metrics.iter().find(|(s, _)| *s == side).and_then(|(_, m)| m.as_ref().ok())
    }

    /// Paints the 3D view of the shown frame on `rect` and handles its mouse input.
    fn view_ui(&mut self, ui: &mut egui::Ui) {
        let rect = ui.available_rect_before_wrap();
        if rect.width() < 8.0 || rect.height() < 8.0 {
            return;
        }
        let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
        response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Canvas, true, "3D view"));
        let slot = ui.painter().add(egui::Shape::Noop);
        let Some(s) = &self.session else { return };
        let Some(view) = s.frame_view.clone() else { return };
        let (width, height) = Viewport::pixel_size(rect, ui.ctx().pixels_per_point());
        // Framed: the prop and the hands within a hand's reach of it (else the whole body).
        let prop_box = view.state.object.as_ref().and_then(TriMesh::aabb);
        let near = |b: &crate::geometry::Aabb| {
            prop_box.is_some_and(|p| {
                let reach = Vec3::splat(FRAMING_REACH_M);
                b.min.cmple(p.max + reach).all() && b.max.cmpge(p.min - reach).all()
            })
        };
        let hands = view.state.hand_regions.iter().filter_map(|(_, m, _)| m.aabb()).filter(near);
        let boxes = if self.orbit.focus_hands && prop_box.is_some() {
            prop_box.into_iter().chain(hands).reduce(|a, b| a.union(&b))
        } else {
            view.state
                .body
                .iter()
                .chain(view.state.object.iter())
                .filter_map(TriMesh::aabb)
                .reduce(|a, b| a.union(&b))
        };
        let Some(aabb) = boxes else { return };
        let camera = self.orbit.apply_pan(crate::render::Camera::framing_aabb(
            &aabb,
            width,
            height,
            &self.orbit.orbit,
        ));
        // The prop's move the shown file does not have yet, previewed.
        let shown_move = s.output.edit.prop_move(view.frame);
        let wanted_move = s.history[s.cursor].prop_move(view.frame);
        let preview = Affine3A::from_translation(wanted_move - shown_move);

        let shift = ui.input(|i| i.modifiers.shift);
        let pixels_per_point = ui.ctx().pixels_per_point();
        if response.dragged_by(egui::PointerButton::Primary) && shift {
            let centre =
                view.state.object.as_ref().and_then(TriMesh::aabb).map_or(aabb.center(), |b| b.center());
            let depth = camera.camera_from_world.transform_point3(centre).z.max(1e-3);
            let metres_per_point = depth * pixels_per_point / camera.fx;
            let world_from_camera = camera.camera_from_world.inverse();
            let d = response.drag_delta();
            let by = world_from_camera.transform_vector3(Vec3::new(d.x, d.y, 0.0)) * metres_per_point;
            self.move_prop(by, true);
        } else if response.dragged_by(egui::PointerButton::Primary) {
            self.orbit.rotate(response.drag_delta());
        }
        if response.drag_stopped() {
            self.end_gesture();
        }
        if response.dragged_by(egui::PointerButton::Secondary)
            || response.dragged_by(egui::PointerButton::Middle)
        {
            let depth = camera.camera_from_world.transform_point3(aabb.center()).z.max(1e-3);
            self.orbit.pan_by(response.drag_delta(), depth * pixels_per_point / camera.fx);
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.orbit.zoom(scroll);
            }
        }
        if response.double_clicked() {
            self.orbit = default_orbit();
        }

        let Some(gpu) = self.gpu.as_mut() else { return };
        let layers = sv::Layers { heatmap: true, pairs: false, ..sv::Layers::default() };
        let fixed_layers = sv::Layers { object: false, ..layers };
        let object_layers = sv::Layers { body: false, hands: false, ..layers };
        let mesh_key = MeshKey {
            state_generation: self.mesh_generation,
            stage: StageId::Refine,
            fixed: LayerKey::from(&fixed_layers),
            object: LayerKey::from(&object_layers),
        };
        let overlay_key = SceneKey {
            run_generation: self.mesh_generation,
            stage: StageId::Refine,
            layers: LayerKey::from(&layers),
            view: View::Orbit,
            selected_pair: None,
            preview: 0,
        };
        let (state, heat) = (&view.state, &view.heat);
        let result = self.viewport.render(
            gpu,
            (mesh_key, overlay_key),
            preview,
            &camera,
            None,
            || ViewMeshes {
                fixed: sv::meshes_and_pairs_draw(state, &fixed_layers, Some(heat), None),
                object: sv::meshes_and_pairs_draw(state, &object_layers, Some(heat), None),
            },
            crate::render::SceneDraw::default,
        );
        match result {
            Ok(_) => self.viewport.paint(gpu, ui.painter(), slot, rect),
            Err(e) => self.status = format!("cannot draw the view: {e}"),
        }
    }

    fn top_bar(&mut self, ui: &mut egui::Ui) {
        ui.horizontal_wrapped(|ui| {
            let has = self.session.is_some();
            if ui.add_enabled(has, egui::Button::new("Save")).on_hover_text("Ctrl+S").clicked() {
                let _ = self.save();
            }
            if ui.add_enabled(has, egui::Button::new("Save As…")).clicked() {
                self.save_as_dialog();
            }
            ui.separator();
            if ui.add_enabled(self.can_undo(), egui::Button::new("Undo")).on_hover_text("Ctrl+Z").clicked() {
                self.undo();
            }
            if ui
                .add_enabled(self.can_redo(), egui::Button::new("Redo"))
                .on_hover_text("Ctrl+Shift+Z")
                .clicked()
            {
                self.redo();
            }
            ui.separator();
            let fixed = self.edit().zip(self.frame()).is_some_and(|(e, f)| e.is_fixed(f));
            if ui.add_enabled(has && !fixed, egui::Button::new("Fix this frame")).on_hover_text("F").clicked()
            {
                self.fix_this_frame();
            }
            if ui.add_enabled(has && fixed, egui::Button::new("Unfix this frame")).clicked() {
                self.unfix_this_frame();
            }
            if ui.add_enabled(has, egui::Button::new("Fix all keyframes")).clicked() {
                self.fix_all_keyframes();
            }
            if let Some(d) = self.doc() {
                ui.separator();
                ui.label(format!(
                    "{}  |  prop {:?}  |  map {}",
                    file_name(&d.path),
                    d.prop_name,
                    d.rig.check.map
                ));
            }
        });
    }

    fn side_panel(&mut self, ui: &mut egui::Ui) {
        let Some(s) = &self.session else { return };
        let frame = s.frame;
        let keyed = s.doc.key_frames.contains(&frame);
        ui.heading(format!("Frame {frame}{}", if keyed { " (key)" } else { "" }));
        ui.label(format!("Metrics vs {:?}", s.doc.prop_name));
        for line in self.metrics_lines() {
            ui.label(line);
        }
        ui.separator();
        ui.label("Prop (Shift+drag in the view, or nudge)");
        let by = self.edit().map_or(Vec3::ZERO, |e| e.prop_move(frame));
        ui.label(format!("moved here by {:.1}, {:.1}, {:.1} mm", 1e3 * by.x, 1e3 * by.y, 1e3 * by.z));
        let mut nudge = None;
        egui::Grid::new("nudges").show(ui, |ui| {
            for (axis, name) in [(Vec3::X, "X"), (Vec3::Y, "Y"), (Vec3::Z, "Z")] {
                if ui.button(format!("{name} -1 mm")).clicked() {
                    nudge = Some(-axis * NUDGE_M);
                }
                if ui.button(format!("{name} +1 mm")).clicked() {
                    nudge = Some(axis * NUDGE_M);
                }
                ui.end_row();
            }
        });
        if let Some(by) = nudge {
            self.move_prop(by, false);
        }
        let mut seat = self.edit().is_some_and(|e| e.seat);
        if ui
            .checkbox(&mut seat, "Seat the prop")
            .on_hover_text("Fix this frame / Fix all keyframes move the prop toward the palm first")
            .changed()
        {
            self.set_seat(seat);
        }
        if !seat {
            ui.label("Seating off: the prop stays where it is placed.");
        } else if let Some(m) = self.seat_move().cloned() {
            ui.label(format!("seat: {}", m.describe()));
            let mut mm = m.offset_mm;
            let r = ui.add(
                egui::DragValue::new(&mut mm)
                    .speed(0.05)
                    .range(-1e3 * SEAT_RANGE_M..=1e3 * SEAT_RANGE_M)
                    .suffix(" mm")
                    .fixed_decimals(2),
            );
            if r.changed() {
                self.set_seat_offset(mm, true);
            }
            if r.drag_stopped() || r.lost_focus() {
                self.end_gesture();
            }
            if let Some(found) = m.searched_mm {
                ui.label(format!("the search found {found:.2} mm"));
            }
        } else {
            ui.label("Seating on: fix this frame to seat the prop here.");
        }
        ui.separator();
        ui.label("Heat map: signed distance, red inside, white at the surface, blue up to 1 cm apart.");
    }

    fn bottom_panel(&mut self, ui: &mut egui::Ui) {
        let Some(s) = &self.session else { return };
        let (first, last, frame) = (s.doc.first, s.doc.last, s.frame);
        let keys = s.doc.key_frames.clone();
        let fixed = s.history[s.cursor].fixed.clone();
        let edited: Vec<i64> = s.history[s.cursor].prop_moves.iter().map(|m| m.0).collect();
        let timeline = Timeline { first, last, frame, keys: &keys, fixed: &fixed, edited: &edited };
        if let Some(f) = timeline.show(ui) {
            self.set_frame(f);
        }
        ui.horizontal(|ui| {
            if ui.button("Previous key").clicked() {
                self.step_key(false);
            }
            if ui.button("Previous frame").on_hover_text("Left arrow").clicked() {
                self.set_frame(frame - 1);
            }
            let play = if self.playing { "Stop" } else { "Play" };
            if ui.button(play).on_hover_text("Space").clicked() {
                self.playing = !self.playing;
            }
            if ui.button("Next frame").on_hover_text("Right arrow").clicked() {
                self.set_frame(frame + 1);
            }
            if ui.button("Next key").clicked() {
                self.step_key(true);
            }
            ui.separator();
            ui.label(format!("frame {frame} of {first}–{last}"));
            ui.separator();
            let list: Vec<String> = keys.iter().map(i64::to_string).collect();
            ui.label(format!("keys: {}", list.join(", ")));
        });
    }

    fn shortcuts(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        let (undo, redo, save, fix, play, left, right) = ctx.input_mut(|i| {
            let redo = i.consume_key(egui::Modifiers::COMMAND | egui::Modifiers::SHIFT, egui::Key::Z);
            (
                i.consume_key(egui::Modifiers::COMMAND, egui::Key::Z),
                redo,
                i.consume_key(egui::Modifiers::COMMAND, egui::Key::S),
                i.consume_key(egui::Modifiers::NONE, egui::Key::F),
                i.consume_key(egui::Modifiers::NONE, egui::Key::Space),
                i.consume_key(egui::Modifiers::NONE, egui::Key::ArrowLeft),
                i.consume_key(egui::Modifiers::NONE, egui::Key::ArrowRight),
            )
        });
        if undo {
            self.undo();
        }
        if redo {
            self.redo();
        }
        if save {
            let _ = self.save();
        }
        if fix {
            self.fix_this_frame();
        }
        if play {
            self.playing = !self.playing;
        }
        if let Some(f) = self.frame() {
            if left {
                self.set_frame(f - 1);
            }
            if right {
                self.set_frame(f + 1);
            }
        }
    }

    fn advance_playback(&mut self, ctx: &egui::Context) {
        let Some(s) = &self.session else { return };
        if !self.playing {
            self.play_clock = 0.0;
            return;
        }
        let (first, last, fps, frame) = (s.doc.first, s.doc.last, s.doc.fps, s.frame);
        self.play_clock += ctx.input(|i| i.stable_dt).min(0.25) * fps;
        if self.play_clock >= 1.0 {
            let steps = self.play_clock.floor();
            self.play_clock -= steps;
            let span = (last - first + 1).max(1);
            self.set_frame(first + (frame - first + steps as i64).rem_euclid(span));
        }
        ctx.request_repaint_after(std::time::Duration::from_secs_f32(1.0 / fps));
    }
}

/// The status line after a fix came back.
fn fix_status(output: &AnimOutput) -> String {
    match &output.report {
        None if output.edit.prop_moves.is_empty() => "the file's own keys".to_owned(),
        None => "prop moved".to_owned(),
        Some(r) => {
            let changed: usize = r.frames.iter().map(|f| f.changed_joints.len()).sum();
            format!(
                "fixed {} frame{}: {} joint keys changed, {} rotation keys written",
                r.frames.len(),
                if r.frames.len() == 1 { "" } else { "s" },
                changed,
                r.keys_written
            )
        }
    }
}

fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// `DIR/STEM-tag.EXT` beside `path`, or `STEM-tag-2.EXT`, … : the first that does not exist.
pub fn free_sibling(path: &Path, tag: &str, ext: &str) -> PathBuf {
    let stem = path.file_stem().map_or_else(|| "scene".to_owned(), |s| s.to_string_lossy().into_owned());
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut candidate = dir.join(format!("{stem}-{tag}.{ext}"));
    let mut k = 2;
    while candidate.exists() {
        candidate = dir.join(format!("{stem}-{tag}-{k}.{ext}"));
        k += 1;
    }
    candidate
}

impl eframe::App for AnimEditorApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        self.poll_workers();
        self.shortcuts(&ctx);
        self.advance_playback(&ctx);
        egui::Panel::top("anim-menu").show(ui, |ui| self.top_bar(ui));
        egui::Panel::bottom("anim-status").show(ui, |ui| {
            ui.horizontal(|ui| {
                if self.is_busy() {
                    ui.spinner();
                }
                ui.label(&self.status);
            });
        });
        if let Some(error) = self.error.clone() {
            egui::CentralPanel::default().show(ui, |ui| {
                ui.heading("The scene did not open");
                ui.label(error);
            });
            return;
        }
        egui::Panel::bottom("anim-timeline").show(ui, |ui| self.bottom_panel(ui));
        egui::Panel::right("anim-frame")
            .resizable(false)
            .exact_size(300.0)
            .show(ui, |ui| egui::ScrollArea::vertical().show(ui, |ui| self.side_panel(ui)));
        egui::CentralPanel::default().show(ui, |ui| self.view_ui(ui));
        // A frame change asks for its pose right away.
        if self.poll_workers() {
            ctx.request_repaint();
        }
        if self.is_busy() {
            ctx.request_repaint_after(std::time::Duration::from_millis(100));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edits_keep_their_frames_sorted_and_drop_zero_moves() {
        let e = AnimEdit::default().with_fixed(5, true).with_fixed(2, true).with_fixed(5, true);
        assert_eq!(e.fixed, vec![2, 5]);
        assert!(e.is_fixed(2) && !e.is_fixed(3));
        assert_eq!(e.with_fixed(2, false).fixed, vec![5]);
        let m = e.with_prop_move(4, Vec3::X).with_prop_move(1, Vec3::Y).with_prop_move(4, Vec3::X);
        assert_eq!(m.prop_moves, vec![(1, Vec3::Y), (4, 2.0 * Vec3::X)]);
        assert_eq!(m.prop_move(4), 2.0 * Vec3::X);
        assert_eq!(m.prop_move(3), Vec3::ZERO);
        // Moved back: no move left at that frame.
        assert_eq!(m.with_prop_move(1, -Vec3::Y).prop_moves, vec![(4, 2.0 * Vec3::X)]);
    }

    #[test]
    fn the_newest_request_wins_and_stale_answers_are_dropped() {
        let (gate_tx, gate_rx) = std::sync::mpsc::channel::<()>();
        let gate = std::sync::Mutex::new(gate_rx);
        let mut w = Latest::spawn(
            "test-latest",
            move |q: u32| {
                // The first job waits until the others are queued.
                if q == 1 {
                    gate.lock().unwrap().recv().unwrap();
                }
                q * 10
            },
            || {},
        )
        .unwrap();
        w.submit(1);
        std::thread::sleep(std::time::Duration::from_millis(50));
        w.submit(2);
        let newest = w.submit(3);
        gate_tx.send(()).unwrap();
        let mut got = Vec::new();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while w.pending.is_some() {
            assert!(std::time::Instant::now() < deadline);
            if let Some(a) = w.poll() {
                got.push(a);
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        // Job 2 was queued behind 3 and dropped; the last answer is the newest request's.
        assert_eq!(got.last(), Some(&(newest, 30)));
        assert!(got.iter().all(|a| a.1 != 20), "{got:?}");
    }

    #[test]
    fn a_free_sibling_never_names_an_existing_file() {
        let dir = std::env::temp_dir().join(format!("grasphoi-sibling-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let input = dir.join("walk.glb");
        assert_eq!(free_sibling(&input, "fixed", "glb"), dir.join("walk-fixed.glb"));
        std::fs::write(dir.join("walk-fixed.glb"), b"x").unwrap();
        std::fs::write(dir.join("walk-fixed-2.glb"), b"x").unwrap();
        assert_eq!(free_sibling(&input, "fixed", "glb"), dir.join("walk-fixed-3.glb"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
