//! The animated-scene editor (`grasphoi view SCENE.glb`) driven through egui_kittest on lavapipe:
//! an animated GLB built here (the built-in body holding a prop, three STEP keys, the prop pushed
//! into the right hand at the last), the timeline's keys, scrubbing to the penetrating key, "Fix
//! this frame" on the worker, the frame's metrics measured again, undo and redo, Save and Save
//! As; a snapshot of the window; files it cannot edit shown as one clear error.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable as _;
use glam::{DAffine3, Vec3};
use grasphoi::app::anim_editor::{AnimDoc, AnimEditorApp};
use grasphoi::body::{BodyModel, MapChoice, Side};
use grasphoi::io::gltf_anim::AnimatedScene;
use grasphoi::io::params::ResultState;
use grasphoi::synth::scene::{SynthOptions, generate};

use crate::snapshot::{Tolerance, assert_image_matches};

const SIZE: egui::Vec2 = egui::vec2(1100.0, 640.0);
const WORKER_TIMEOUT: Duration = Duration::from_secs(300);
/// The penetrating key, and how far the prop is pushed into the hand there.
const FRAME: i64 = 2;
const PUSH_M: f64 = 0.006;

fn t(frame: i64) -> f32 {
    frame as f32 / 24.0
}

/// The synthetic scene's true grasp as three STEP keys of an exported scene, the prop pushed
/// `PUSH_M` toward the right palm at key `FRAME`; written to `dir/scene.glb`.
fn animated_scene(dir: &Path) -> PathBuf {
    let model = BodyModel::builtin_makehuman().unwrap();
    let synth = generate(&model, &SynthOptions::default()).unwrap();
    let placed = DAffine3::from_rotation_translation(
        synth.object_rotation.as_dquat(),
        synth.object_translation.as_dvec3(),
    );
    let state = |name: &'static str, placement: DAffine3| ResultState {
        name,
        pose: synth.body_pose.clone(),
        camera_from_object: Some(placement),
        seat_n: 1.0,
        object_scale_refine: 1.0,
    };
    let body = model.pose_mesh(&synth.body_pose);
    let region = model.hand_region(Side::Right);
    let palm: Vec3 = region.iter().map(|&v| body.positions[v as usize]).sum::<Vec3>() / region.len() as f32;
    let toward = (palm.as_dvec3() - placed.translation).normalize();
    let pushed = DAffine3 { translation: placed.translation + PUSH_M * toward, ..placed };
    let states = [state("input", placed), state("seated", placed), state("refined", pushed)];
    std::fs::create_dir_all(dir).unwrap();
    crate::artist::write_three_key_glb(
        &model,
        synth.camera,
        &states,
        &synth.object_model,
        &dir.join("scene.glb"),
    )
}

fn harness(path: &Path) -> Harness<'static, AnimEditorApp> {
    let path = path.to_owned();
    let mut h = Harness::builder()
        .with_size(SIZE)
        .with_render_cursor(false)
        .wgpu()
        .build_eframe(move |cc| AnimEditorApp::new(cc, &path, &MapChoice::Auto));
    // The workers may be busy (a spinner keeps repainting): steps, not `run`.
    h.run_steps(3);
    h
}

fn wait(h: &mut Harness<'static, AnimEditorApp>) {
    let deadline = Instant::now() + WORKER_TIMEOUT;
    loop {
        h.step();
        if !h.state().is_busy() && h.state().frame_is_current() {
            break;
        }
        assert!(Instant::now() < deadline, "no answer from the workers within {WORKER_TIMEOUT:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
    h.run();
}

#[test]
fn anim_editor_fixes_the_penetrating_key_undoes_and_saves() {
    let dir = std::env::temp_dir().join(format!("grasphoi-anim-editor-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let input = animated_scene(&dir);
    let original = std::fs::read(&input).unwrap();
    let mut h = harness(&input);
    assert_eq!(h.state().error(), None);
    // The timeline lists the keys of the hands and the prop.
    h.get_by_label_contains("keys at 0, 1, 2");
    h.get_by_label("keys: 0, 1, 2");
    wait(&mut h);
    assert_eq!(h.state().frame(), Some(0));
    let touching = h.state().frame_metrics(Side::Right).unwrap().clone();

    // Scrub to the penetrating key with the key buttons.
    h.get_by_label("Next key").click();
    h.run_steps(3);
    h.get_by_label("Next key").click();
    h.run_steps(3);
    assert_eq!(h.state().frame(), Some(FRAME));
    wait(&mut h);
    let before = h.state().frame_metrics(Side::Right).unwrap().clone();
    assert!(before.pd_max_mm > 3.0, "the pushed prop penetrates: {before:?} (touching at 0: {touching:?})");

    h.get_by_label("Fix this frame").click();
    h.run_steps(3);
    assert!(h.state().is_busy() || h.state().output().unwrap().report.is_some());
    wait(&mut h);
    let output = h.state().output().unwrap().clone();
    assert_eq!(output.edit.fixed, vec![FRAME]);
    let report = output.report.as_ref().unwrap();
    let hand = report.frames[0].hands.iter().find(|f| f.side == Side::Right).unwrap();
    // The frame measured again from the fixed file, as the metrics panel shows it.
    let after = h.state().frame_metrics(Side::Right).unwrap().clone();
    eprintln!(
        "frame {FRAME}: PD max {:.2} → {:.2} mm, mean {:.2} → {:.2}, CPP {:.1} → {:.1} %",
        before.pd_max_mm,
        after.pd_max_mm,
        before.pd_mean_mm,
        after.pd_mean_mm,
        before.cpp_percent,
        after.cpp_percent
    );
    assert!(after.pd_max_mm < before.pd_max_mm && after.pd_mean_mm < before.pd_mean_mm, "{after:?}");
    assert!(after.cpp_percent >= before.cpp_percent, "{after:?}");
    assert!((hand.after.pd_max_mm - after.pd_max_mm).abs() < 1e-3, "{:?} vs {after:?}", hand.after);
    let lines = h.state().metrics_lines().join("\n");
    assert!(lines.contains("right hand (fixed): CPP"), "{lines}");
    // Every other frame is the file's.
    let doc_scene = h.state().doc().unwrap().scene.clone();
    for f in [0, 1] {
        assert_eq!(output.scene.trs_at(t(f)), doc_scene.trs_at(t(f)), "frame {f}");
    }
    assert_ne!(output.scene.trs_at(t(FRAME)), doc_scene.trs_at(t(FRAME)));

    let image = {
        h.hover_at(egui::pos2(SIZE.x - 4.0, SIZE.y - 4.0));
        h.run_ok();
        h.render().expect("render the editor")
    };
    assert_image_matches("anim_editor_fixed", &image, &Tolerance::EDITOR);

    // Undo: back to the file's keys; redo: the fix again.
    h.get_by_label("Undo").click();
    h.run_steps(3);
    wait(&mut h);
    let undone = h.state().output().unwrap().clone();
    assert!(undone.report.is_none() && undone.edit.fixed.is_empty());
    assert_eq!(undone.scene.trs_at(t(FRAME)), doc_scene.trs_at(t(FRAME)));
    let again = h.state().frame_metrics(Side::Right).unwrap().clone();
    assert_eq!(again, before);
    h.get_by_label("Redo").click();
    h.run_steps(3);
    wait(&mut h);
    assert_eq!(h.state().output().unwrap().edit.fixed, vec![FRAME]);

    // Save: beside the input, never over it; read back with the fixed key.
    let saved = h.state_mut().save().unwrap();
    assert_eq!(saved, dir.join("scene-fixed.glb"));
    assert_eq!(std::fs::read(&input).unwrap(), original);
    let back = AnimatedScene::load(&saved, None).unwrap();
    assert_eq!(back.trs_at(t(FRAME)), output.scene.trs_at(t(FRAME)));
    for f in [0, 1] {
        assert_eq!(back.trs_at(t(f)), doc_scene.trs_at(t(f)));
    }
    // Save As over the input: the input is backed up first.
    let over = h.state_mut().save_as(&input).unwrap();
    assert_eq!(over, input);
    assert_eq!(std::fs::read(dir.join("scene-bak.glb")).unwrap(), original);
    assert_eq!(std::fs::read(&input).unwrap(), std::fs::read(&saved).unwrap());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn anim_editor_moves_the_prop_undoably_and_refixes() {
    let dir = std::env::temp_dir().join(format!("grasphoi-anim-editor-move-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let input = animated_scene(&dir);
    let mut h = harness(&input);
    wait(&mut h);
    h.state_mut().set_frame(1);
    h.run_steps(3);
    wait(&mut h);
    let prop = h.state().doc().unwrap().prop;
    let doc_scene = h.state().doc().unwrap().scene.clone();
    let at = |s: &AnimatedScene, f: i64| s.world(&s.trs_at(t(f)))[prop].w_axis.truncate();
    // Two nudges along +X: 2 mm at frame 1 only.
    h.get_by_label("X +1 mm").click();
    h.run_steps(3);
    h.get_by_label("X +1 mm").click();
    h.run_steps(3);
    wait(&mut h);
    let moved = h.state().output().unwrap().scene.clone();
    let d = at(&moved, 1) - at(&doc_scene, 1);
    assert!((d - Vec3::new(0.002, 0.0, 0.0)).length() < 1e-6, "{d}");
    for f in [0, 2] {
        assert_eq!(moved.trs_at(t(f)), doc_scene.trs_at(t(f)), "frame {f}");
    }
    // One undo takes one nudge back.
    h.get_by_label("Undo").click();
    h.run_steps(3);
    wait(&mut h);
    let d = at(&h.state().output().unwrap().scene, 1) - at(&doc_scene, 1);
    assert!((d - Vec3::new(0.001, 0.0, 0.0)).length() < 1e-6, "{d}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn anim_editor_shows_one_clear_error_for_a_file_it_cannot_edit() {
    let dir = std::env::temp_dir().join(format!("grasphoi-anim-editor-bad-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let input = animated_scene(&dir);
    let scene = AnimatedScene::load(&input, None).unwrap();
    let rewrite = |name: &str, edit: &dyn Fn(&mut serde_json::Value)| {
        let mut json = scene.json.clone();
        edit(&mut json);
        let glb = gltf::binary::Glb {
            header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
            json: serde_json::to_vec(&json).unwrap().into(),
            bin: Some(scene.bin.clone().unwrap().into()),
        }
        .to_vec()
        .unwrap();
        let path = dir.join(name);
        std::fs::write(&path, glb).unwrap();
        path
    };
    // The prop without its mesh.
    let prop = scene.names.iter().position(|n| n == "object").unwrap();
    let no_prop = rewrite("no_prop.glb", &|j| {
        j["nodes"][prop].as_object_mut().unwrap().remove("mesh");
    });
    // No finger joint keeps a name the maps know.
    let fingers = ["thumb", "index", "middle", "ring", "pinky"];
    let no_hands = rewrite("no_hands.glb", &|j| {
        for (k, n) in j["nodes"].as_array_mut().unwrap().iter_mut().enumerate() {
            if n["name"].as_str().is_some_and(|s| fingers.iter().any(|f| s.starts_with(f))) {
                n["name"] = format!("bone{k}").into();
            }
        }
    });
    for (path, says) in [(&no_prop, "no prop"), (&no_hands, "hand")] {
        let mut h = harness(path);
        let error = h.state().error().expect("an error").to_owned();
        assert!(error.contains(&path.display().to_string()) && error.contains(says), "{error}");
        h.get_by_label("The scene did not open");
        assert!(AnimDoc::load(path, &MapChoice::Auto).is_err());
        h.run_steps(3);
        // `grasphoi view` says it on the command line, before any window.
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_grasphoi"))
            .arg("view")
            .arg(path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success() && stderr.contains(says), "{stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn anim_editor_seats_the_prop_when_asked_and_its_offset_is_an_undoable_edit() {
    let dir = std::env::temp_dir().join(format!("grasphoi-anim-editor-seat-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let input = animated_scene(&dir);
    let mut h = harness(&input);
    wait(&mut h);
    h.state_mut().set_frame(2);
    h.run_steps(3);
    wait(&mut h);
    assert!(!h.state().edit().unwrap().seat, "seating is off by default");
    h.get_by_label("Seat the prop").click();
    h.run_steps(3);
    wait(&mut h);
    assert!(h.state().edit().unwrap().seat);
    h.get_by_label("Fix this frame").click();
    h.run_steps(3);
    wait(&mut h);
    let prop = h.state().doc().unwrap().prop;
    let doc_scene = h.state().doc().unwrap().scene.clone();
    let at = |s: &AnimatedScene, f: i64| s.world(&s.trs_at(t(f)))[prop].w_axis.truncate();
    let m = h.state().seat_move().cloned().expect("the fixed frame was seated");
    // The prop was pushed into the palm: seating moves it out, by what it reports.
    assert!(m.offset_mm < 0.0, "{m:?}");
    let moved = at(&h.state().output().unwrap().scene, 2) - at(&doc_scene, 2);
    assert!((moved.length() - (-1e-3 * m.offset_mm) as f32).abs() < 1e-5, "{moved} vs {m:?}");
    // An edited offset re-runs the fix at that offset, and records the search's.
    h.state_mut().set_seat_offset(m.offset_mm + 1.0, false);
    h.run_steps(3);
    wait(&mut h);
    let edited = h.state().seat_move().cloned().unwrap();
    assert!((edited.offset_mm - (m.offset_mm + 1.0)).abs() < 1e-9, "{edited:?}");
    assert_eq!(edited.searched_mm, Some(m.offset_mm));
    // Undo: the searched offset again.
    h.get_by_label("Undo").click();
    h.run_steps(3);
    wait(&mut h);
    assert_eq!(h.state().seat_move().map(|m| m.offset_mm), Some(m.offset_mm));
    std::fs::remove_dir_all(&dir).ok();
}
