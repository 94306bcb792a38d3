//! The editor driven through egui_kittest with the wgpu renderer (headless lavapipe): the demo
//! scene's stages, overlays, object drags and N edits re-running on the worker, undo/redo, and
//! snapshots of the window.
//!
//! A missing wgpu adapter fails these tests (kittest panics creating its render state).

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable as _;
use grasphoi::app::edits::{Edit, Gesture};
use grasphoi::app::worker::Scene;
use grasphoi::app::{EditorApp, StageStatus, Startup};
use grasphoi::pipeline::{PipelineRun, StageId, run_pipeline};

use crate::snapshot::{Tolerance, assert_image_matches};

/// Window size of the snapshots and screenshots.
const SIZE: egui::Vec2 = egui::vec2(960.0, 600.0);

/// Longest wait for the worker's result of one edit (debug build, two cores).
const WORKER_TIMEOUT: Duration = Duration::from_secs(240);

struct Fixture {
    scene: Arc<Scene>,
    run: Arc<PipelineRun>,
    _dir: PathBuf,
}

/// The demo scene, written to a temporary folder and run through metrics once for all tests.
fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = grasphoi::app::write_demo_bundle().expect("write the demo bundle");
        let scene = grasphoi::app::load_scene(&dir).expect("load the demo bundle");
        let run = run_pipeline(&scene.bundle, &scene.model, &scene.config, StageId::Metrics, |_| {})
            .expect("the demo scene runs through metrics");
        Fixture { scene: Arc::new(scene), run: Arc::new(run), _dir: dir }
    })
}

fn harness() -> Harness<'static, EditorApp> {
    let f = fixture();
    harness_on(f.scene.clone(), f.run.clone())
}

/// The editor on `scene` with `run` shown, laid out once (no cursor, no timings: snapshots).
fn harness_on(
    scene: Arc<grasphoi::app::worker::Scene>,
    run: Arc<grasphoi::pipeline::PipelineRun>,
) -> Harness<'static, EditorApp> {
    let mut h = Harness::builder()
        .with_size(SIZE)
        .with_render_cursor(false)
        .wgpu()
        .build_eframe(move |cc| EditorApp::new(cc, Startup::Loaded { scene, run: Some(run) }));
    h.state_mut().hide_timings = true;
    h.run();
    h
}

/// The editor on a copy of the demo bundle in a fresh temporary folder `grasphoi-app-{tag}-PID`
/// (so the shared one stays unedited): the folder, the copy's path and the harness.
fn harness_on_copy(tag: &str) -> (std::path::PathBuf, std::path::PathBuf, Harness<'static, EditorApp>) {
    let f = fixture();
    let dir = std::env::temp_dir().join(format!("grasphoi-app-{tag}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    let bundle_dir = dir.join("bundle");
    f.scene.bundle.save_as(&bundle_dir).unwrap();
    let scene = Arc::new(grasphoi::app::load_scene(&bundle_dir).unwrap());
    (dir, bundle_dir, harness_on(scene, f.run.clone()))
}

/// Steps the harness until the worker's newest job has come back (bounded).
fn wait_for_worker(h: &mut Harness<'static, EditorApp>) {
    let deadline = Instant::now() + WORKER_TIMEOUT;
    while h.state().is_busy() {
        assert!(Instant::now() < deadline, "no result from the worker within {WORKER_TIMEOUT:?}");
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    h.run();
}

/// Presses at `from`, moves to `to` in `steps` moves holding `modifiers`, releases.
fn drag(h: &mut Harness<'static, EditorApp>, from: egui::Pos2, to: egui::Pos2, modifiers: egui::Modifiers) {
    let button = |pos, pressed| egui::Event::PointerButton {
        pos,
        button: egui::PointerButton::Primary,
        pressed,
        modifiers,
    };
    h.event(egui::Event::PointerMoved(from));
    h.event_modifiers(button(from, true), modifiers);
    let steps = 6;
    for k in 1..=steps {
        let pos = from + (to - from) * (k as f32 / steps as f32);
        h.event_modifiers(egui::Event::PointerMoved(pos), modifiers);
    }
    h.event_modifiers(button(to, false), modifiers);
    h.step();
    h.step();
}

fn snapshot(h: &mut Harness<'static, EditorApp>, name: &str) -> image::RgbaImage {
    // Away from every widget: no tooltip in the picture.
    h.hover_at(egui::pos2(SIZE.x - 4.0, SIZE.y - 4.0));
    h.run_ok();
    let image = h.render().expect("render the editor");
    assert_image_matches(name, &image, &Tolerance::EDITOR);
    image
}

/// Writes the README screenshot `screenshots/{name}.png` (only when snapshots are updated, so a
/// plain test run changes no tracked file).
fn screenshot(image: &image::RgbaImage, name: &str) {
    if std::env::var("UPDATE_SNAPSHOTS").is_ok_and(|v| matches!(v.trim(), "1" | "true" | "yes")) {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("screenshots").join(format!("{name}.png"));
        image.save(&path).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
    }
}

#[test]
fn every_stage_shows_its_state_and_overlays_toggle() {
    let mut h = harness();
    assert!(!h.state().is_busy(), "a loaded run starts nothing");
    for stage in StageId::ALL {
        assert!(
            matches!(h.state().stage_status(stage), StageStatus::Done { .. }),
            "{stage}: {:?}",
            h.state().stage_status(stage)
        );
    }
    let [(renders_before, _), _] = h.state().view_counters();
    assert!(renders_before >= 1, "the image view was drawn through wgpu");

    let mut uploads = h.state().view_counters()[0].1;
    for stage in StageId::ALL {
        h.get_by_label(stage.name()).click();
        h.run();
        assert_eq!(h.state().selected_stage, stage);
        let now = h.state().view_counters()[0].1;
        assert!(now > uploads, "{stage}: the image view uploaded the stage's meshes");
        uploads = now;
    }
    // Stages 1 … 9 by key, then back to the last one.
    h.key_press(egui::Key::Num5);
    h.run();
    assert_eq!(h.state().selected_stage, StageId::Pose);
    h.key_press(egui::Key::Minus);
    h.run();
    assert_eq!(h.state().selected_stage, StageId::Metrics);
    // A/B: B swaps back to the stage selected before, and again forth.
    h.key_press(egui::Key::B);
    h.run();
    assert_eq!(h.state().selected_stage, StageId::Pose);
    h.key_press(egui::Key::B);
    h.run();
    assert_eq!(h.state().selected_stage, StageId::Metrics);

    // A frame with nothing changed renders nothing again.
    let counters = h.state().view_counters();
    h.step();
    h.step();
    assert_eq!(h.state().view_counters(), counters, "no re-render without a change");

    for label in ["S_vis", "S_occ", "S_a", "Keypoints", "Skeleton"] {
        h.get_by_label(label).click();
    }
    h.run();
    let l = h.state().image_layers;
    assert!(l.s_vis && l.s_occ && l.s_a && !l.keypoints && l.skeleton, "{l:?}");
    h.get_by_label("Heatmap").click();
    h.get_by_label("Refinement loss").hover();
    h.run();
    assert!(h.state().orbit_layers.heatmap);
    let image = snapshot(&mut h, "app_overlays");
    screenshot(&image, "editor_overlays");

    // Selecting a pair in the list highlights it.
    h.get_by_label("Heatmap").click();
    h.run();
    assert!(h.state().pair_count() > 0, "the demo scene has contact pairs");
    h.get_by_label_contains("#0 ").click();
    h.run();
    assert_eq!(h.state().selected_pair, Some(0));
}

#[test]
fn overview_snapshot_and_help() {
    let mut h = harness();
    let image = snapshot(&mut h, "app_overview");
    screenshot(&image, "editor_overview");
    h.key_press(egui::Key::F1);
    h.run();
    assert!(h.state().show_help);
    // Every shortcut is listed, the last ones too (the window scrolls when they do not fit).
    // (the views' gestures under the view's heading, without its name).
    for (keys, what) in grasphoi::app::panels::SHORTCUTS {
        let keys = keys.rsplit(": ").next().unwrap();
        for label in [keys, what] {
            assert!(h.query_all_by_label(label).next().is_some(), "help lists {label:?}");
        }
    }
    let image = snapshot(&mut h, "app_help");
    screenshot(&image, "editor_help");
}

#[test]
fn dragging_the_object_reruns_refinement_and_undo_redo_restore_it() {
    let mut h = harness();
    let start_centre = h.state().object_centre().expect("a placed object");
    let start_object = h.state().run().final_object().expect("a refined object");
    let start_refine_pose = h.state().run().refine.as_ref().map(|r| r.pose.clone()).expect("refined");

    let view = h.get_by_label("Image view").rect();
    let from = view.center();
    let to = from + egui::vec2(12.0, -6.0);
    drag(&mut h, from, to, egui::Modifiers::NONE);
    assert!(h.state().is_busy() || h.state().shown_job() > 0, "the drag asked the worker for a re-run");
    assert_eq!(h.state().history().undo_len(), 1, "one drag, one undo step");
    let moved = h.state().edit();
    assert!(!moved.is_identity());
    wait_for_worker(&mut h);

    let app = h.state();
    assert_eq!(app.run_edit(), moved, "the shown run was made with the newest edit");
    assert!(app.failure().is_none(), "{:?}", app.failure());
    let centre = app.object_centre().unwrap();
    // Image-plane drag: the centre keeps its depth and moves right and up.
    assert!((centre.z - start_centre.z).abs() < 1e-5, "{centre} vs {start_centre}");
    assert!(
        centre.x > start_centre.x + 1e-3 && centre.y < start_centre.y - 1e-4,
        "{centre} vs {start_centre}"
    );
    let run = app.run();
    assert!(!app.metrics_updating(), "the job's metrics arrived after its partial result");
    for stage in [StageId::Contact, StageId::Pairs, StageId::Seat, StageId::Refine, StageId::Metrics] {
        assert!(run.record(stage).is_some(), "{stage} re-ran");
    }
    assert_eq!(
        run.record(StageId::Contact).unwrap().output,
        fixture().run.record(StageId::Contact).unwrap().output
    );
    let refined = run.refine.as_ref().unwrap();
    assert_ne!(refined.pose, start_refine_pose, "refinement re-ran on the moved object");
    let object = run.final_object().unwrap();
    assert_ne!(object.positions, start_object.positions);
    assert!(app.timings.edit_latency_seconds.back().is_some(), "the edit latency was measured");
    eprintln!("drag → result latency: {:.2} s", app.timings.edit_latency_seconds.back().unwrap());

    // Undo: back to the stages' output, re-run and shown.
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert!(h.state().edit().is_identity());
    wait_for_worker(&mut h);
    let app = h.state();
    assert!(app.run_edit().is_identity());
    let back = app.object_centre().unwrap();
    assert!(back.abs_diff_eq(start_centre, 1e-5), "{back} vs {start_centre}");
    let object = app.run().final_object().unwrap();
    let max_error = object
        .positions
        .iter()
        .zip(&start_object.positions)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0f32, f32::max);
    assert!(max_error < 1e-4, "undo restores the refined object ({max_error} m)");

    // Redo re-applies the drag.
    h.key_press_modifiers(egui::Modifiers::COMMAND | egui::Modifiers::SHIFT, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(h.state().edit(), moved);
    wait_for_worker(&mut h);
    assert_eq!(h.state().run_edit(), moved);
    assert!(h.state().object_centre().unwrap().abs_diff_eq(centre, 1e-6));
    let image = snapshot(&mut h, "app_dragged");
    screenshot(&image, "editor_dragged");
}

#[test]
fn n_edits_rerun_from_seat_and_the_newest_edit_wins() {
    let mut h = harness();
    let searched = h.state().searched_n().expect("a seated run");
    let seat_before = fixture().run.record(StageId::Seat).unwrap().output.clone();

    // Scroll over the slider: one N edit, re-run from seat.
    let slider = h.get_by_role_and_label(egui::Role::Slider, "N").rect();
    h.hover_at(slider.center());
    h.event(egui::Event::MouseWheel {
        unit: egui::MouseWheelUnit::Point,
        delta: egui::vec2(0.0, 50.0),
        phase: egui::TouchPhase::Move,
        source: egui::MouseWheelSource::Wheel,
        modifiers: egui::Modifiers::NONE,
    });
    h.run_steps(4);
    let n = h.state().edit().seat_n.expect("scrolling set N");
    assert!(n > searched, "scrolling up raises N: {n} vs {searched}");
    wait_for_worker(&mut h);
    let run = h.state().run().clone();
    assert_eq!(run.seat.as_ref().unwrap().n, n);
    assert_eq!(run.record(StageId::Seat).unwrap().output["n_from_edit"], true);
    assert_ne!(run.record(StageId::Seat).unwrap().output, seat_before);
    // Stages before seat were kept, not re-run.
    assert_eq!(
        run.record(StageId::Pairs).unwrap().seconds,
        fixture().run.record(StageId::Pairs).unwrap().seconds
    );

    // Many edits at once: only the newest is shown, older results never replace it.
    let edits: Vec<Edit> = (1..=5)
        .map(|k| Edit { seat_n: Some(searched * (1.0 - 0.01 * k as f64)), ..Edit::default() })
        .collect();
    for e in &edits {
        h.state_mut().set_edit(*e, grasphoi::app::edits::Gesture::SeatSlider);
    }
    h.state_mut().end_gesture();
    let newest = h.state().pending_job().expect("a job is pending");
    wait_for_worker(&mut h);
    let app = h.state();
    assert_eq!(app.shown_job(), newest);
    assert_eq!(app.run_edit(), *edits.last().unwrap());
    assert_eq!(app.run().seat.as_ref().unwrap().n, edits.last().unwrap().seat_n.unwrap());
    assert_eq!(app.history().undo_len(), 2, "the scroll and the slider gesture");

    // "Use search" goes back to the search's N.
    h.get_by_label("Use search").click();
    h.run_steps(2);
    assert_eq!(h.state().edit().seat_n, None);
    wait_for_worker(&mut h);
    assert!((h.state().run().seat.as_ref().unwrap().n - searched).abs() < 1e-12);
}

#[test]
fn edits_are_saved_beside_the_bundle_and_results_export() {
    let (dir, bundle_dir, mut h) = harness_on_copy("export");
    let files_before: Vec<_> =
        std::fs::read_dir(&bundle_dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    let edit = Edit { seat_n: Some(1.01 * h.state().searched_n().unwrap()), ..Edit::default() };
    h.state_mut().set_edit(edit, grasphoi::app::edits::Gesture::Single);
    let saved = h.state_mut().save_edits().unwrap();
    assert_eq!(saved, bundle_dir.join("edits.json"));
    let loaded = grasphoi::app::edits::load_edits(&bundle_dir).unwrap().unwrap();
    assert!((loaded.seat_n.unwrap() - edit.seat_n.unwrap()).abs() < 1e-12);
    let files_after: Vec<_> =
        std::fs::read_dir(&bundle_dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(files_after.len(), files_before.len() + 1, "only edits.json was added");

    h.state_mut().export_glb(&dir.join("result.glb")).unwrap();
    let glb = std::fs::read(dir.join("result.glb")).unwrap();
    assert_eq!(&glb[..4], b"glTF");
    let objs = h.state_mut().export_obj(&dir.join("obj")).unwrap();
    assert!(objs.iter().any(|p| p.ends_with("object.obj")));
    assert!(h.state_mut().export_obj(&dir.join("obj")).is_err(), "never overwrites");
    h.state_mut().export_png(false, &dir.join("view.png")).unwrap();
    let png = image::open(dir.join("view.png")).unwrap();
    assert!(png.width() > 100 && png.height() > 100);
    wait_for_worker(&mut h);

    // Reopening the bundle applies the saved edit.
    h.state_mut().open_bundle(&bundle_dir);
    let reopened = h.state().edit().seat_n.unwrap();
    assert!((reopened - edit.seat_n.unwrap()).abs() < 1e-12, "{reopened} vs {:?}", edit.seat_n);
    drop(h);
    std::fs::remove_dir_all(&dir).ok();
}

/// Frame time of the editor with live refinement running; prints, asserts nothing about speed.
/// `cargo test --release --test it app_profile -- --ignored --nocapture`
#[test]
#[ignore = "profile, run by hand"]
fn app_profile_frame_time_and_edit_latency() {
    let mut h = harness();
    let view = h.get_by_label("Image view").rect();
    let orbit = h.get_by_label("3D view").rect();
    // Idle frames: nothing to redraw.
    let t = Instant::now();
    for _ in 0..60 {
        h.step();
    }
    let idle = t.elapsed().as_secs_f64() / 60.0;
    // Orbiting: the 3D view re-renders every frame.
    let t = Instant::now();
    h.event(egui::Event::PointerMoved(orbit.center()));
    h.event(egui::Event::PointerButton {
        pos: orbit.center(),
        button: egui::PointerButton::Primary,
        pressed: true,
        modifiers: egui::Modifiers::NONE,
    });
    for k in 0..60 {
        h.event(egui::Event::PointerMoved(orbit.center() + egui::vec2(k as f32, 0.0)));
        h.step();
    }
    let orbiting = t.elapsed().as_secs_f64() / 60.0;
    // The same with the whole window rendered and read back each frame (what lavapipe costs).
    h.set_render_every_step(true);
    let t = Instant::now();
    for k in 0..30 {
        h.event(egui::Event::PointerMoved(orbit.center() + egui::vec2(60.0 - k as f32, 0.0)));
        h.step();
    }
    let orbiting_rendered = t.elapsed().as_secs_f64() / 30.0;
    h.set_render_every_step(false);
    h.event(egui::Event::PointerButton {
        pos: orbit.center() + egui::vec2(60.0, 0.0),
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: egui::Modifiers::NONE,
    });
    h.run();
    // Dragging the object while the worker re-runs.
    let t = Instant::now();
    let mut frames = 0;
    for k in 0..5 {
        let from = view.center() + egui::vec2(4.0 * k as f32, 0.0);
        drag(&mut h, from, from + egui::vec2(4.0, 0.0), egui::Modifiers::NONE);
        frames += 9;
    }
    let dragging = t.elapsed().as_secs_f64() / frames as f64;
    wait_for_worker(&mut h);
    let app = h.state();
    let latencies: Vec<String> =
        app.timings.edit_latency_seconds.iter().map(|s| format!("{:.0} ms", 1e3 * s)).collect();
    eprintln!(
        "frame (egui pass + views, CPU side): idle {:.1} ms, orbiting {:.1} ms (with the window rendered and read \
         back: {:.1} ms), dragging with the worker busy {:.1} ms; ui() mean {:.2} ms; edit → result latencies: {}",
        1e3 * idle,
        1e3 * orbiting,
        1e3 * orbiting_rendered,
        1e3 * dragging,
        app.timings.mean_frame_ms(),
        latencies.join(", ")
    );
}

/// The rotations of `finger` of `side` in `pose`, as bits.
fn finger_bits(
    model: &grasphoi::body::BodyModel,
    pose: &grasphoi::body::BodyPose,
    side: grasphoi::body::Side,
    finger: grasphoi::body::Finger,
) -> [[u32; 3]; 3] {
    [1, 2, 3].map(|l| pose.rotations[model.hand_joint(side, finger, l)].to_array().map(f32::to_bits))
}

#[test]
fn finger_tools_bend_lock_close_open_and_undo() {
    use grasphoi::app::fingers::{self, FingerSelection};
    use grasphoi::body::{Finger, HandLimits};
    let mut h = harness();
    let model = &fixture().scene.model;
    let side = h.state().run().hands.as_ref().unwrap().hands[0].side;
    h.get_by_label("Fingers").click();
    h.run();
    h.get_by_label(&format!("{} hand", side.name())).click();
    h.run();
    h.get_by_label("index").click();
    h.run();
    assert_eq!(h.state().finger_selection, Some(FingerSelection { side, finger: Some(Finger::Index) }));

    // Bend: a drag of the curl slider is one undo step, inside the joint limits.
    let slider = h.get_by_role_and_label(egui::Role::Slider, "curl").rect();
    let from = slider.left_center() + egui::vec2(0.6 * slider.width(), 0.0);
    drag(&mut h, from, from + egui::vec2(25.0, 0.0), egui::Modifiers::NONE);
    assert_eq!(h.state().history().undo_len(), 1, "one slider drag, one undo step");
    let bent = h.state().edit();
    let rotations = bent.hands.finger(side, Finger::Index).rotations.expect("the drag bent the index");
    let limits = HandLimits::new(model, side);
    let l = fingers::finger_limits(&limits, Finger::Index);
    for (k, a) in fingers::joint_angles(&l, &rotations).iter().enumerate() {
        let (lo, hi) = l[k].range.flexion;
        assert!(a.x >= lo - 1e-6 && a.x <= hi + 1e-6, "joint {k} flexion {} in [{lo}, {hi}]", a.x);
    }
    wait_for_worker(&mut h);
    let app = h.state();
    assert_eq!(app.run_edit(), bent);
    assert!(app.failure().is_none(), "{:?}", app.failure());
    let start = app.run().edited_pose.as_ref().expect("the bend starts the refinement");
    let want = rotations.map(|r| r.to_array().map(f32::to_bits));
    assert_eq!(finger_bits(model, start, side, Finger::Index), want);
    let refined = &app.run().refine.as_ref().unwrap().pose;
    assert_ne!(finger_bits(model, refined, side, Finger::Index), want, "free, the fit moves the finger");

    // Lock it: the re-run leaves it exactly as edited; a second re-run too.
    h.get_by_label("lock index").click();
    h.run_steps(2);
    assert!(h.state().edit().hands.finger(side, Finger::Index).locked);
    wait_for_worker(&mut h);
    let refined = h.state().run().refine.as_ref().unwrap().pose.clone();
    assert_eq!(finger_bits(model, &refined, side, Finger::Index), want, "a locked finger is bit-identical");
    let image = snapshot(&mut h, "app_fingers");
    screenshot(&image, "editor_fingers");
    h.state_mut().rerun_from(StageId::Refine);
    wait_for_worker(&mut h);
    let again = &h.state().run().refine.as_ref().unwrap().pose;
    assert_eq!(finger_bits(model, again, side, Finger::Index), want);

    // Close the middle finger (opened by 35° first, as an upstream error would leave it): one
    // step, the finger flexes back towards the object, the refinement re-runs from it.
    h.get_by_label("middle").click();
    h.run_steps(2);
    let input = fingers::current_rotations(
        &h.state().edit().hands,
        model,
        &fixture().run.hands.as_ref().unwrap().pose,
        side,
        Finger::Middle,
    );
    let lm = fingers::finger_limits(&limits, Finger::Middle);
    let opened = fingers::with_curl(&lm, &input, fingers::curl(&lm, &input) - 35f64.to_radians(), true);
    h.state_mut().set_finger_rotations(side, Finger::Middle, Some(opened), Gesture::Single);
    h.get_by_label("Close").click();
    h.run_steps(2);
    let closed = h.state().edit();
    let after = closed.hands.finger(side, Finger::Middle).rotations.expect("closing set the middle finger");
    let gained = fingers::curl(&lm, &after) - fingers::curl(&lm, &opened);
    assert!(gained > 5f64.to_radians(), "closing flexes the finger: {:.1}°", gained.to_degrees());
    assert_eq!(h.state().history().undo_len(), 4);
    wait_for_worker(&mut h);
    assert_eq!(h.state().run_edit(), closed);
    let start = h.state().run().edited_pose.clone().unwrap();
    assert_eq!(
        finger_bits(model, &start, side, Finger::Middle),
        after.map(|r| r.to_array().map(f32::to_bits))
    );

    // Open: back to the input pose; undo walks back through every step, redo forward.
    h.get_by_label("Open").click();
    h.run_steps(2);
    assert!(h.state().edit().hands.finger(side, Finger::Middle).rotations.is_none());
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(h.state().edit(), closed);
    for _ in 0..4 {
        h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
        h.run_steps(2);
    }
    assert!(h.state().edit().is_identity());
    h.key_press_modifiers(egui::Modifiers::COMMAND | egui::Modifiers::SHIFT, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(h.state().edit(), bent);
    wait_for_worker(&mut h);
    assert_eq!(h.state().run_edit(), bent);
}

#[test]
fn ghosts_and_truth_toggle_in_both_views() {
    let mut h = harness();
    let before = h.state().view_counters();
    h.get_by_label("Ghost").click();
    h.get_by_label("True").click();
    h.get_by_label("Ghosts").click();
    h.run();
    let (image, orbit) = (h.state().image_layers, h.state().orbit_layers);
    assert!(orbit.ghost && orbit.truth && image.ghost && !image.truth, "{image:?} {orbit:?}");
    let after = h.state().view_counters();
    assert!(after[0].0 > before[0].0 && after[1].0 > before[1].0, "both views re-rendered");
    let image = snapshot(&mut h, "app_ghosts");
    screenshot(&image, "editor_ghosts");
    h.get_by_label("Ghost").click();
    h.get_by_label("Ghosts").click();
    h.run();
    assert!(!h.state().orbit_layers.ghost && !h.state().image_layers.ghost && h.state().orbit_layers.truth);
}

/// The two-handed synthetic scene of the tests (the ball, seed 2) written to `dir/bundle`, loaded,
/// and run through every stage.
fn two_handed_ball(
    dir: &std::path::Path,
) -> (Arc<grasphoi::app::worker::Scene>, Arc<grasphoi::pipeline::PipelineRun>) {
    use grasphoi::synth::scene::{HandsChoice, SynthOptions};
    let model = grasphoi::body::BodyModel::builtin_makehuman().unwrap();
    let options =
        SynthOptions { object: "ball".into(), seed: 2, hands: HandsChoice::Both, ..SynthOptions::default() };
    let synth = grasphoi::synth::scene::generate(&model, &options).unwrap();
    grasphoi::synth::write::write_bundle(&synth, &model, &dir.join("bundle")).unwrap();
    let scene = Arc::new(grasphoi::app::load_scene(&dir.join("bundle")).unwrap());
    let run = Arc::new(
        run_pipeline(&scene.bundle, &scene.model, &scene.config, StageId::Metrics, |_| {})
            .expect("two hands run"),
    );
    (scene, run)
}

/// A two-handed synthetic scene: both hands are listed; locking the left hand from the panel
/// re-runs only the refinement, and the left hand's fingers and wrist come out bit-identical to
/// where it starts while the right hand is still refined.
#[test]
fn locking_one_hand_of_a_two_handed_scene_pins_it_through_the_rerun() {
    use grasphoi::body::{Finger, Joint, Side};
    let dir = std::env::temp_dir().join(format!("grasphoi-app-two-hands-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let (scene, run) = two_handed_ball(&dir);
    let start = run.body_pose_after(StageId::Seat, &scene.bundle, &scene.model);
    let free = run.refine.as_ref().unwrap().pose.clone();
    let m = scene.model.clone();
    let mut h = harness_on(scene, run);
    h.get_by_label("Fingers").click();
    h.run();
    h.get_by_label("left hand").click();
    h.run();
    h.get_by_label("right hand");
    // Picking a hand selects all of it.
    assert_eq!(
        h.state().finger_selection,
        Some(grasphoi::app::fingers::FingerSelection { side: Side::Left, finger: None })
    );
    h.get_by_label("lock left hand").click();
    h.run_steps(2);
    assert!(h.state().edit().hands.hand(Side::Left).fully_locked());
    wait_for_worker(&mut h);
    let run = h.state().run().clone();
    assert!(run.edited_pose.is_none(), "a lock alone bends nothing");
    let refined = &run.refine.as_ref().unwrap().pose;
    let bits = |p: &grasphoi::body::BodyPose, j: usize| p.rotations[j].to_array().map(f32::to_bits);
    let left: Vec<usize> = Finger::OPENPOSE_ORDER
        .into_iter()
        .flat_map(|f| (1..=3).map(move |l| (f, l)))
        .map(|(f, l)| m.hand_joint(Side::Left, f, l))
        .chain([m.joint(Joint::Wrist(Side::Left))])
        .collect();
    for &j in &left {
        assert_eq!(bits(refined, j), bits(&start, j), "left joint {j} pinned");
    }
    assert!(left.iter().any(|&j| free.rotations[j] != start.rotations[j]), "unlocked, the left hand moves");
    let right = m.hand_joint(Side::Right, Finger::Index, 1);
    assert_ne!(refined.rotations[right], start.rotations[right], "the right hand is still refined");
    drop(h);
    std::fs::remove_dir_all(&dir).ok();
}

/// A click at `pos`: moved there, pressed, released, one frame each.
fn click_at(h: &mut Harness<'static, EditorApp>, pos: egui::Pos2) {
    h.hover_at(pos);
    h.drag_at(pos);
    h.event(egui::Event::PointerButton {
        pos,
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: egui::Modifiers::NONE,
    });
    h.step();
    h.run();
}

/// Clicks every finger joint of `side` where the 3D view shows it; returns the joints a click
/// selected (each click selects its own joint or, hidden behind the hand or the object, another
/// one within the pick radius, or nothing).
fn click_each_joint(
    h: &mut Harness<'static, EditorApp>,
    side: grasphoi::body::Side,
) -> Vec<grasphoi::app::gizmo::JointId> {
    use grasphoi::app::gizmo::JointId;
    let mut picked = Vec::new();
    for finger in grasphoi::body::Finger::OPENPOSE_ORDER {
        for level in 1..=3 {
            let joint = JointId { side, finger, level };
            let Some(pos) = h.state().joint_in_orbit_view(joint) else { continue };
            let view = h.get_by_label("3D view").rect();
            if !view.shrink(4.0).contains(pos) {
                continue;
            }
            let before = h.state().selected_joint();
            click_at(h, pos);
            let after = h.state().selected_joint();
            if after == Some(joint) {
                picked.push(joint);
            } else if after != before {
                let other = after.expect("a click on a joint never clears the selection");
                let at = h.state().joint_in_orbit_view(other).unwrap();
                assert!(at.distance(pos) <= 12.5, "{other:?} picked {} pt from the click", at.distance(pos));
            }
            if let Some(sel) = after {
                let fingers = h.state().finger_selection.expect("a picked joint selects its finger");
                assert_eq!((fingers.side, fingers.finger), (sel.side, Some(sel.finger)));
            }
        }
    }
    picked
}

/// Drags the selected joint's `handle` ring along its tangent by the arc length of an angle θ
/// (up to 0.5 rad, towards the side of the angle's range with room) and checks the edit: that
/// angle turned by θ (within 1°), the finger's other angles kept, one undo step. Returns the
/// edited rotations.
fn drag_ring(h: &mut Harness<'static, EditorApp>, handle: grasphoi::app::gizmo::Handle) -> [glam::Vec3; 3] {
    use grasphoi::app::fingers;
    use grasphoi::app::gizmo::Handle;
    let joint = h.state().selected_joint().expect("a joint is selected");
    let k = usize::from(joint.level) - 1;
    let app = h.state();
    let scene = app.scene().unwrap().clone();
    let limits = app.hand_limits(joint.side).unwrap().clone();
    let l = fingers::finger_limits(&limits, joint.finger);
    let base = &app.run().hands.as_ref().unwrap().pose;
    let before = fingers::current_rotations(&app.edit().hands, &scene.model, base, joint.side, joint.finger);
    let angle = |r: &[glam::Vec3; 3]| {
        let a = fingers::joint_angles(&l, r);
        match handle {
            Handle::Flexion => a[k].x,
            Handle::Spread => a[0].y,
        }
    };
    let a0 = angle(&before);
    let (lo, hi) = match handle {
        Handle::Flexion => l[k].range.flexion,
        Handle::Spread => l[0].range.abduction,
    };
    assert!((lo..=hi).contains(&a0), "{joint:?} {handle:?} starts inside its limits");
    let theta = if hi - a0 > a0 - lo { (0.8 * (hi - a0)).min(0.5) } else { -(0.8 * (a0 - lo)).min(0.5) };
    let undo_before = app.history().undo_len();
    let (at, tangent) = app.gizmo_handle_in_orbit_view(handle).expect("the ring is drawn");
    let step = tangent.normalize() * (tangent.length() * theta as f32);
    drag(h, at, at + egui::vec2(step.x, step.y), egui::Modifiers::NONE);
    let app = h.state();
    assert!(!app.gizmo_dragging(), "the release ended the gizmo drag");
    assert_eq!(app.history().undo_len(), undo_before + 1, "one gizmo drag, one undo step");
    let after =
        app.edit().hands.finger(joint.side, joint.finger).rotations.expect("the drag bent the finger");
    let turned = angle(&after) - a0;
    assert!(
        (turned - theta).abs() < 1f64.to_radians(),
        "{joint:?} {handle:?}: turned {:.2}° for {:.2}°",
        turned.to_degrees(),
        theta.to_degrees()
    );
    // The finger tools' own maths from the finger as it was: the other angles kept (each joint
    // clamped into its limits, as the sliders clamp).
    let expected = match handle {
        Handle::Flexion => fingers::with_flexion(&l, &before, k, angle(&after), true),
        Handle::Spread => fingers::with_spread(&l, &before, angle(&after), true),
    };
    for m in 0..3 {
        assert!(after[m].abs_diff_eq(expected[m], 1e-6), "joint {m}: {} vs {}", after[m], expected[m]);
    }
    after
}

/// The demo: clicking a finger joint in the 3D view selects it (hand, finger, joint), its gizmo's
/// flexion ring dragged by the arc length of an angle bends it by that angle as one undo step,
/// re-run on the worker; undo restores the edit bit for bit, redo re-applies it, and the edit is
/// saved in edits.json.
#[test]
fn clicking_a_joint_selects_it_and_dragging_its_gizmo_bends_it() {
    use grasphoi::app::gizmo::Handle;
    let f = fixture();
    let (dir, bundle_dir, mut h) = harness_on_copy("gizmo");
    let side = h.state().run().hands.as_ref().unwrap().hands[0].side;
    assert!(h.state().selected_joint().is_none());
    assert!(h.query_by_label("whole hand").is_none(), "the finger tools start closed");
    let picked = click_each_joint(&mut h, side);
    assert!(picked.len() >= 5, "clicks on at least a third of the joints select them: {picked:?}");
    assert!(h.query_by_label("whole hand").is_some(), "picking a joint opened the finger tools");
    // An empty corner of the view selects no other joint.
    let view = h.get_by_label("3D view").rect();
    let selected = h.state().selected_joint();
    click_at(&mut h, view.right_bottom() - egui::vec2(6.0, 6.0));
    assert_eq!(h.state().selected_joint(), selected);

    eprintln!("picked by clicking on them: {picked:?}");
    // The gizmo on a finger's first joint (flexion and spread rings) when one was picked.
    let first =
        |j: &&grasphoi::app::gizmo::JointId| j.level == 1 && j.finger != grasphoi::body::Finger::Thumb;
    let joint = *picked.iter().find(first).unwrap_or(&picked[0]);
    let pos = h.state().joint_in_orbit_view(joint).unwrap();
    click_at(&mut h, pos);
    assert_eq!(h.state().selected_joint(), Some(joint));
    // A drag that starts off the gizmo still orbits the view (and edits nothing).
    let orbit = h.state().orbit;
    let corner = view.left_bottom() + egui::vec2(10.0, -10.0);
    drag(&mut h, corner, corner + egui::vec2(80.0, 0.0), egui::Modifiers::NONE);
    assert!(h.state().orbit.orbit.yaw < orbit.orbit.yaw - 0.3, "the drag orbited");
    assert_eq!(h.state().history().undo_len(), 0);
    assert_eq!(h.state().selected_joint(), Some(joint));
    let original = h.state().edit();
    let bent_rotations = drag_ring(&mut h, Handle::Flexion);
    let bent = h.state().edit();
    assert!(h.state().is_busy() || h.state().shown_job() > 0, "the drag asked the worker for a re-run");
    wait_for_worker(&mut h);
    let app = h.state();
    assert_eq!(app.run_edit(), bent, "the shown run was made with the newest edit");
    assert!(app.failure().is_none(), "{:?}", app.failure());
    let start = app.run().edited_pose.as_ref().expect("the bend starts the refinement");
    assert_eq!(
        finger_bits(&f.scene.model, start, side, joint.finger),
        bent_rotations.map(|r| r.to_array().map(f32::to_bits))
    );
    assert_eq!(app.selected_joint(), Some(joint), "the selection survives the re-run");
    let image = snapshot(&mut h, "app_gizmo");
    screenshot(&image, "editor_gizmo");

    // Undo: the edit before the drag, bit for bit; redo: the drag's.
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(h.state().edit(), original);
    assert!(h.state().edit().hands.finger(side, joint.finger).rotations.is_none());
    h.key_press_modifiers(egui::Modifiers::COMMAND | egui::Modifiers::SHIFT, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(h.state().edit(), bent);
    wait_for_worker(&mut h);
    assert_eq!(h.state().run_edit(), bent);

    // Saved in edits.json as the sliders' edits are.
    let saved = h.state_mut().save_edits().unwrap();
    assert_eq!(saved, bundle_dir.join("edits.json"));
    let loaded = grasphoi::app::edits::load_edits(&bundle_dir).unwrap().unwrap();
    let r = loaded.hands.finger(side, joint.finger).rotations.expect("the bend is saved");
    for (a, b) in r.iter().zip(&bent_rotations) {
        assert!(a.abs_diff_eq(*b, 1e-7), "{a} vs {b}");
    }

    // A first joint's spread ring turns its spread the same way.
    if joint.level == 1 {
        drag_ring(&mut h, Handle::Spread);
        wait_for_worker(&mut h);
        assert!(h.state().failure().is_none(), "{:?}", h.state().failure());
    }
    drop(h);
    std::fs::remove_dir_all(&dir).ok();
}

/// A two-handed synthetic scene: a click picks a joint of either hand (the finger tools select
/// that hand), and the gizmo bends the left hand's joint while the right hand keeps no edit.
#[test]
fn the_gizmo_picks_and_bends_either_hand_of_a_two_handed_scene() {
    use grasphoi::body::Side;
    let dir = std::env::temp_dir().join(format!("grasphoi-app-gizmo-two-hands-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let (scene, run) = two_handed_ball(&dir);
    let mut h = harness_on(scene, run);
    let right = click_each_joint(&mut h, Side::Right);
    assert!(!right.is_empty(), "some right-hand joint is pickable");
    assert_eq!(h.state().finger_selection.unwrap().side, Side::Right);
    let left = click_each_joint(&mut h, Side::Left);
    assert!(!left.is_empty(), "some left-hand joint is pickable");
    let joint = *left.last().unwrap();
    if h.state().selected_joint() != Some(joint) {
        let pos = h.state().joint_in_orbit_view(joint).unwrap();
        click_at(&mut h, pos);
    }
    assert_eq!(h.state().selected_joint(), Some(joint));
    assert_eq!(h.state().finger_selection.unwrap().side, Side::Left);
    drag_ring(&mut h, grasphoi::app::gizmo::Handle::Flexion);
    let edit = h.state().edit();
    for finger in grasphoi::body::Finger::OPENPOSE_ORDER {
        assert!(edit.hands.finger(Side::Right, finger).rotations.is_none(), "right {finger:?} unedited");
        let left_edited = edit.hands.finger(Side::Left, finger).rotations.is_some();
        assert_eq!(left_edited, finger == joint.finger, "left {finger:?}");
    }
    wait_for_worker(&mut h);
    assert_eq!(h.state().run_edit(), edit);
    assert!(h.state().failure().is_none(), "{:?}", h.state().failure());
    drop(h);
    std::fs::remove_dir_all(&dir).ok();
}

/// Presses `button` at `from` and moves 10 points right (past the drag threshold: from then on
/// every move counts), calls `started`, moves on to `to` in six steps and releases there.
fn drag_measured(
    h: &mut Harness<'static, EditorApp>,
    button: egui::PointerButton,
    from: egui::Pos2,
    to: egui::Pos2,
    started: &mut dyn FnMut(&EditorApp),
) {
    let event =
        |pos, pressed| egui::Event::PointerButton { pos, button, pressed, modifiers: egui::Modifiers::NONE };
    h.event(egui::Event::PointerMoved(from));
    h.event(event(from, true));
    h.step();
    let first = from + egui::vec2(10.0, 0.0);
    h.event(egui::Event::PointerMoved(first));
    h.step();
    h.step();
    started(h.state());
    for k in 1..=6 {
        h.event(egui::Event::PointerMoved(first + (to - first) * (k as f32 / 6.0)));
        h.step();
    }
    h.event(event(to, false));
    h.step();
    h.step();
}

/// Where the image view shows the photo box `b` now (points).
fn shown_box(app: &EditorApp, b: (glam::Vec2, glam::Vec2)) -> egui::Rect {
    let (rect, photo, zoom) = (app.image_view_rect().unwrap(), app.photo_size(), app.image_zoom());
    egui::Rect::from_min_max(
        zoom.screen_from_image(rect, photo, b.0),
        zoom.screen_from_image(rect, photo, b.1),
    )
}

#[test]
fn image_view_zooms_about_the_pointer_pans_and_frames_the_hands_and_the_object() {
    let mut h = harness();
    let rect = h.get_by_label("Image view").rect();
    let photo = h.state().photo_size();
    assert!(h.state().image_zoom().is_whole(photo));
    let renders = h.state().view_counters()[0].0;

    // Scroll over the view: zoomed in, the photo point under the pointer stays under it.
    let pointer = rect.min + egui::vec2(0.3 * rect.width(), 0.6 * rect.height());
    h.hover_at(pointer);
    h.run();
    let under = h.state().image_zoom().image_from_screen(rect, photo, pointer);
    h.event(egui::Event::MouseWheel {
        unit: egui::MouseWheelUnit::Point,
        delta: egui::vec2(0.0, 120.0),
        phase: egui::TouchPhase::Move,
        source: egui::MouseWheelSource::Wheel,
        modifiers: egui::Modifiers::NONE,
    });
    h.run_steps(8);
    h.run();
    let zoom = h.state().image_zoom();
    assert!(zoom.zoom > 1.5, "scrolling up zooms in: {zoom:?}");
    let now = zoom.image_from_screen(rect, photo, pointer);
    assert!(now.abs_diff_eq(under, 0.05), "the point under the pointer moved: {now} vs {under}");
    assert!(h.state().view_counters()[0].0 > renders, "the image view re-rendered zoomed");
    assert_eq!(h.state().history().undo_len(), 0, "zooming is no edit");

    // A right drag pans: the photo point grabbed follows the pointer; still no edit.
    let from = rect.center();
    let to = from + egui::vec2(40.0, -25.0);
    let mut grabbed = glam::Vec2::ZERO;
    let mut at_start = zoom;
    drag_measured(&mut h, egui::PointerButton::Secondary, from, to, &mut |app| {
        at_start = app.image_zoom();
        grabbed = at_start.image_from_screen(rect, photo, from + egui::vec2(10.0, 0.0));
    });
    assert_ne!(at_start, zoom, "the drag panned from its first move");
    let panned = h.state().image_zoom();
    assert_eq!(panned.zoom, zoom.zoom);
    let at = panned.screen_from_image(rect, photo, grabbed);
    assert!((at - to).length() < 0.5, "the grabbed point is at {at:?}, the pointer at {to:?}");
    assert_eq!(h.state().history().undo_len(), 0, "panning moves no object");

    // Double-click: the whole photo again. (Both clicks in one frame: the harness steps a
    // quarter second per event, slower than a double-click.)
    let at = rect.center();
    h.event(egui::Event::PointerMoved(at));
    h.step();
    for pressed in [true, false, true, false] {
        let button = egui::PointerButton::Primary;
        let event = egui::Event::PointerButton { pos: at, button, pressed, modifiers: egui::Modifiers::NONE };
        h.input_mut().events.push(event);
    }
    h.step();
    h.run();
    assert!(h.state().image_zoom().is_whole(photo), "{:?}", h.state().image_zoom());

    // H frames the hands: every bundle keypoint and the projected hand regions in view, zoomed.
    h.key_press(egui::Key::H);
    h.run();
    let hands = h.state().hand_box().expect("the demo's hands");
    let zoom = h.state().image_zoom();
    assert!(zoom.zoom > 2.0, "a hand of the demo photo is small: {zoom:?}");
    let framed = shown_box(h.state(), hands);
    assert!(rect.contains_rect(framed), "{framed:?} in {rect:?}");
    assert!((framed.center() - rect.center()).length() < 1.0);
    let image = snapshot(&mut h, "app_zoomed_hand");
    screenshot(&image, "editor_zoomed_hand");

    // O frames the object (the refined one at the metrics stage).
    h.key_press(egui::Key::O);
    h.run();
    let object = h.state().object_box().expect("the demo's object");
    let framed = shown_box(h.state(), object);
    assert!(rect.contains_rect(framed) && h.state().image_zoom().zoom > 1.5, "{framed:?} in {rect:?}");
    assert!((framed.center() - rect.center()).length() < 1.0);

    // A primary drag still moves the object, by the photo pixels under the pointer's path.
    let zoom = h.state().image_zoom();
    let fx = fixture().scene.bundle.manifest.camera.fx as f32;
    let mut centre = glam::Vec3::ZERO;
    let from = rect.center();
    drag_measured(&mut h, egui::PointerButton::Primary, from, from + egui::vec2(22.0, 0.0), &mut |app| {
        centre = app.object_centre().unwrap();
    });
    assert_eq!(h.state().history().undo_len(), 1);
    let moved = h.state().object_centre().unwrap() - centre;
    // 12 points after the measured start.
    let want = 12.0 / zoom.points_per_pixel(rect, photo) * centre.z / fx;
    assert!((moved.x - want).abs() < 0.02 * want && moved.y.abs() < 1e-6, "moved {moved}, want x {want}");
    assert_eq!(h.state().image_zoom(), zoom, "the object drag leaves the view");
    wait_for_worker(&mut h);
}

#[test]
fn the_loss_plot_has_a_legend_and_log_axis() {
    let mut h = harness();
    let refine = fixture().run.refine.as_ref().unwrap();
    assert!(refine.coarse.is_none(), "one hand: no coarse stage");
    for name in ["total", "kp", "cont", "pen", "reg"] {
        h.get_by_label(name);
    }
    assert!(h.query_by_label("coarse total").is_none());
    // Hiding a term from the legend.
    h.get_by_label("reg").click();
    h.run();
    snapshot(&mut h, "app_loss");
    // Hovering the total curve reads its step and value (egui_plot paints the label: a picture).
    let title = h.get_by_label("Refinement loss").rect();
    h.hover_at(title.left_bottom() + egui::vec2(130.0, 16.0));
    h.run_ok();
    let image = h.render().expect("render the editor");
    assert_image_matches("app_loss_hover", &image, &Tolerance::EDITOR);
    screenshot(&image, "editor_loss");
}

#[test]
fn the_per_finger_table_shows_contact_depth_and_distance() {
    let mut h = harness();
    // Measured only while the table is open, off the UI thread.
    assert!(h.state().finger_contacts().is_none() && h.state().finger_contacts_missing());
    h.get_by_label("Per finger").scroll_to_me();
    h.run();
    h.get_by_label("Per finger").click();
    let rows = match wait_for_finger_contacts(&mut h) {
        Ok(rows) => rows,
        Err(e) => panic!("the metrics stage's state has finger contacts: {e}"),
    };
    assert_eq!(rows.len(), 5, "one hand, five fingers");
    assert!(rows.iter().any(|r| r.contact), "the demo grasp touches: {rows:?}");
    for r in &rows {
        assert!(r.pd_max_mm >= 0.0 && r.surface_distance_mm.is_finite());
        assert_eq!(r.contact, r.surface_distance_mm <= 5.0, "{r:?}");
        if r.surface_distance_mm < 0.0 {
            assert!((r.pd_max_mm + r.surface_distance_mm).abs() < 1e-9, "{r:?}");
        }
    }
    h.get_by_label("surface mm").scroll_to_me();
    h.run();
    for title in ["turned °", "truth mm", "surface mm"] {
        h.get_by_label(title);
    }
    assert_eq!(h.query_all_by_label("PD mm").count(), 2, "the metrics' PD and the fingers'");
    for r in &rows {
        assert!(
            h.query_all_by_label(&format!("{:+.1}", r.surface_distance_mm)).next().is_some(),
            "{r:?} is shown"
        );
    }
    let image = snapshot(&mut h, "app_finger_table");
    screenshot(&image, "editor_finger_table");
    // Another stage, another state: the columns follow it.
    h.get_by_label(StageId::Pairs.name()).click();
    assert!(matches!(wait_for_finger_contacts(&mut h), Ok(r) if r.len() == 5));
}

/// Steps the harness until the shown stage's per-finger contact columns are measured (bounded).
fn wait_for_finger_contacts(
    h: &mut Harness<'static, EditorApp>,
) -> Result<Vec<grasphoi::app::fingers::FingerContact>, String> {
    let deadline = Instant::now() + WORKER_TIMEOUT;
    loop {
        // `step`: the spinner repaints while it waits.
        h.step();
        if let Some(rows) = h.state().finger_contacts() {
            let rows = rows.clone();
            h.run();
            return rows;
        }
        assert!(Instant::now() < deadline, "the finger contacts were not measured in time");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}
