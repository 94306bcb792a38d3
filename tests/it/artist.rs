//! The artist's workflow: an animated scene from our own export (the skinned body, the prop node,
//! one STEP key per state), a frame made to penetrate by moving the prop into the hand at one key,
//! `grasphoi fix` on it, and the fixed file re-read and measured with the metrics module; every
//! other key unchanged; the Khronos validator on the output (skipped only with
//! `GRASPHOI_SKIP_GLTF_VALIDATOR=1`, as in `export.rs`).

use std::path::{Path, PathBuf};
use std::process::Command;

use glam::{Vec3, Vec4};
use grasphoi::body::{BodyModel, MapChoice, Side};
use grasphoi::camera::CameraIntrinsics;
use grasphoi::geometry::TriMesh;
use grasphoi::io::SceneBundle;
use grasphoi::io::gltf_anim::{AnimatedScene, RigBinding, TIME_EPSILON};
use grasphoi::io::gltf_scene::{Keyframes, SceneExport, scene_glb};
use grasphoi::io::params::ResultState;
use grasphoi::metrics::report::hand_object_report;
use grasphoi::pipeline::run::load_body_model;
use grasphoi::pipeline::{PipelineConfig, StageId, run_pipeline};
use grasphoi::synth::scene::{SynthOptions, generate};

/// The fixed frame.
const FRAME: i64 = 2;
/// How far the prop is pushed into the hand at that key.
const PUSH_M: f64 = 0.006;

/// How far the prop is pulled off the hand at `FRAME` for seating.
const PULL_M: f64 = 0.004;

/// The demo scene run through the pipeline and exported, with the prop moved `PUSH_M` toward
/// the right palm at key `FRAME`.
fn penetrating_scene(dir: &Path) -> PathBuf {
    pushed_scene(dir, PUSH_M)
}

/// The demo scene run through the pipeline and exported, with the prop moved `push_m` toward
/// the right palm at key `FRAME`.
fn pushed_scene(dir: &Path, push_m: f64) -> PathBuf {
    let model = BodyModel::builtin_makehuman().unwrap();
    std::fs::remove_dir_all(dir).ok();
    let scene = generate(&model, &SynthOptions::default()).unwrap();
    grasphoi::synth::write::write_bundle(&scene, &model, &dir.join("bundle")).unwrap();
    let bundle = SceneBundle::load(dir.join("bundle")).unwrap();
    let model = load_body_model(&bundle).unwrap();
    let run = run_pipeline(&bundle, &model, &PipelineConfig::default(), StageId::Metrics, |_| {}).unwrap();
    let mut states = run.result_states(&bundle, &model);
    assert_eq!(states.len(), 3);
    let s = &mut states[FRAME as usize];
    let body = model.pose_mesh(&s.pose);
    let region = model.hand_region(Side::Right);
    let hand_centre: Vec3 =
        region.iter().map(|&v| body.positions[v as usize]).sum::<Vec3>() / region.len() as f32;
    let a = s.camera_from_object.as_mut().unwrap();
    let object_centre = a.translation;
    let toward = (hand_centre.as_dvec3() - object_centre).normalize();
    a.translation += push_m * toward;
    write_three_key_glb(&model, bundle.manifest.camera, &states, &bundle.object_mesh, &dir.join("pushed.glb"))
}

/// Writes the animated scene of three states (frames 0, 1, 2: every state a keyframe) to `path`,
/// as `grasphoi run` exports one, and returns the path.
pub(crate) fn write_three_key_glb(
    model: &BodyModel,
    camera: CameraIntrinsics,
    states: &[ResultState],
    object: &TriMesh,
    path: &Path,
) -> PathBuf {
    let glb = scene_glb(&SceneExport {
        model,
        camera,
        states,
        object_mesh: Some(object),
        keyframes: Keyframes::All,
        photo: None,
    })
    .unwrap();
    std::fs::write(path, glb).unwrap();
    path.to_owned()
}

/// The right hand region and the prop, posed from a file at `frame`, as the metrics see them.
fn measured(path: &Path, frame: i64) -> grasphoi::metrics::report::HandObjectReport {
    let scene = AnimatedScene::load(path, None).unwrap();
    let rig = RigBinding::new(&scene, &MapChoice::Auto).unwrap();
    let trs = scene.trs_at(frame as f32 / 24.0);
    let pose = rig.pose(&scene, &trs);
    let body = rig.model.pose_mesh(&pose);
    let hand = body.submesh(&rig.model.hand_region(Side::Right));
    let prop = scene.names.iter().position(|n| n == "object").unwrap();
    let world = scene.world(&trs);
    let local = scene.node_mesh(prop).unwrap();
    let a = glam::Affine3A::from_mat4(world[prop]);
    let object =
        TriMesh::new(local.positions.iter().map(|p| a.transform_point3(*p)).collect(), local.triangles);
    hand_object_report(&hand, &object).unwrap()
}

fn grasphoi(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_grasphoi")).args(args).output().unwrap()
}

#[test]
fn artist_fix_repairs_the_penetrating_key_and_keeps_every_other() {
    let dir = std::env::temp_dir().join(format!("grasphoi-artist-{}", std::process::id()));
    let input = penetrating_scene(&dir);
    let before = measured(&input, FRAME);
    assert!(before.pd_max_mm > 3.0, "the pushed prop penetrates: {before:?}");
    let out = dir.join("fixed.glb");
    let run = grasphoi(&[
        "fix".as_ref(),
        input.as_os_str(),
        "--frames".as_ref(),
        "2".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let report: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(report["prop"], "object");
    assert_eq!(report["map"], "makehuman");
    // The near hand was found without --hand.
    assert_eq!(report["frames"][0]["hands"][0]["side"], "right");

    let after = measured(&out, FRAME);
    eprintln!(
        "frame {FRAME}: CPP {:.1} → {:.1} %, PD max {:.2} → {:.2} mm, mean {:.2} → {:.2}, IV {:.2} → {:.2} cm³",
        before.cpp_percent,
        after.cpp_percent,
        before.pd_max_mm,
        after.pd_max_mm,
        before.pd_mean_mm,
        after.pd_mean_mm,
        before.iv_cm3,
        after.iv_cm3
    );
    assert!(after.cpp_percent >= 85.0, "{after:?}");
    assert!(after.pd_max_mm <= 2.0, "{after:?}");

    // Every other frame, and every key not at the fixed frame, is unchanged.
    let a = AnimatedScene::load(&input, None).unwrap();
    let b = AnimatedScene::load(&out, None).unwrap();
    assert_eq!(a.nodes, b.nodes);
    let t = FRAME as f32 / 24.0;
    for c in &a.channels {
        let d = b.channels.iter().find(|d| d.node == c.node && d.path == c.path).unwrap();
        for (k, &time) in c.times.iter().enumerate() {
            if (time - t).abs() < TIME_EPSILON {
                continue;
            }
            let v = c.key_value(k);
            let v = if c.path == grasphoi::io::gltf_anim::TrsPath::Rotation { v.normalize() } else { v };
            assert_eq!(d.sample(time), v, "node {} {:?} key {k}", a.names[c.node], c.path);
        }
    }
    for frame in [0, 1] {
        let (ta, tb) = (a.trs_at(frame as f32 / 24.0), b.trs_at(frame as f32 / 24.0));
        assert_eq!(ta, tb, "frame {frame}");
    }
    // The fixed frame changed only finger and arm rotations, never the prop.
    let (ta, tb) = (a.trs_at(t), b.trs_at(t));
    let prop = a.names.iter().position(|n| n == "object").unwrap();
    assert_eq!(ta[prop], tb[prop]);
    assert!(ta.iter().zip(&tb).any(|(x, y)| Vec4::from(x.rotation) != Vec4::from(y.rotation)));

    validate(&out);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn artist_fix_bad_input_is_one_clear_error_and_nothing_is_written() {
    let dir = std::env::temp_dir().join(format!("grasphoi-artist-bad-{}", std::process::id()));
    let input = penetrating_scene(&dir);
    let out = dir.join("never.glb");
    let cases: [(&[&str], &str); 5] = [
        (&["--frames", "7"], "frame 7 is outside the animation (frames 0 to 2 at 24 fps)"),
        (&["--frames", "1", "--prop", "camera_frame"], "no mesh node named \"camera_frame\""),
        (&["--frames", "1", "--map", "mixamo"], "does not map onto SMPL-H with the mixamo names"),
        (&["--frames", "1", "--map", "rigify"], "missing"),
        (&["--frames", "x"], "--frames \"x\""),
    ];
    for (args, message) in cases {
        let mut all: Vec<&std::ffi::OsStr> =
            vec!["fix".as_ref(), input.as_os_str(), "--out".as_ref(), out.as_os_str()];
        all.extend(args.iter().map(std::ffi::OsStr::new));
        let run = grasphoi(&all);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{args:?}");
        assert!(stderr.contains(message), "{args:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    // Never over the input.
    let run = grasphoi(&[
        "fix".as_ref(),
        input.as_os_str(),
        "--frames".as_ref(),
        "1".as_ref(),
        "--out".as_ref(),
        input.as_os_str(),
        "--force".as_ref(),
    ]);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("is the input"));
    // rig-check on the same file: the built-in body's names.
    let run = grasphoi(&["rig-check".as_ref(), input.as_os_str(), "--json".as_ref()]);
    assert!(run.status.success());
    let check: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(check["map"], "makehuman");
    assert_eq!(check["found"].as_array().unwrap().len(), 52);
    assert_eq!(check["hands_complete"], serde_json::json!([true, true]));
    std::fs::remove_dir_all(&dir).ok();
}

fn validate(path: &Path) {
    if std::env::var("GRASPHOI_SKIP_GLTF_VALIDATOR").is_ok_and(|v| v.trim() == "1") {
        eprintln!("GRASPHOI_SKIP_GLTF_VALIDATOR is set: the glTF-Validator check is skipped");
        return;
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    assert!(
        repo.join("node_modules/gltf-validator/package.json").is_file(),
        "the glTF-Validator is not installed: run `npm ci` (scripts/check.sh does), or set GRASPHOI_SKIP_GLTF_VALIDATOR=1"
    );
    let out = Command::new("node").arg(repo.join("scripts/validate_gltf.mjs")).arg(path).output().unwrap();
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "the glTF-Validator found errors or warnings:\n{report}");
    assert!(report.contains("0 errors, 0 warnings"), "{report}");
}

#[test]
fn artist_fix_blends_over_neighbours_and_can_write_a_new_animation() {
    let dir = std::env::temp_dir().join(format!("grasphoi-artist-blend-{}", std::process::id()));
    let input = penetrating_scene(&dir);
    let a = AnimatedScene::load(&input, None).unwrap();
    let t = |f: i64| f as f32 / 24.0;

    // --blend 1: frame 1 takes half the correction, frame 0 none.
    let out = dir.join("blended.glb");
    let fix = |extra: &[&str], out: &Path| {
        let mut all: Vec<&std::ffi::OsStr> =
            vec!["fix".as_ref(), input.as_os_str(), "--out".as_ref(), out.as_os_str()];
        all.extend(["--frames", "2", "--hand", "right"].iter().map(std::ffi::OsStr::new));
        all.extend(extra.iter().map(std::ffi::OsStr::new));
        let run = grasphoi(&all);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    };
    fix(&["--blend", "1"], &out);
    let b = AnimatedScene::load(&out, None).unwrap();
    assert_eq!(a.trs_at(t(0)), b.trs_at(t(0)));
    let (a1, a2, b1, b2) = (a.trs_at(t(1)), a.trs_at(t(2)), b.trs_at(t(1)), b.trs_at(t(2)));
    let mut blended = 0;
    for n in 0..a.nodes.len() {
        let full = (b2[n].rotation * a2[n].rotation.inverse()).normalize();
        let half = (b1[n].rotation * a1[n].rotation.inverse()).normalize();
        if full.angle_between(glam::Quat::IDENTITY) > 1e-3 {
            // Half the angle, about the same axis.
            let want = grasphoi::io::gltf_anim::slerp_shortest(glam::Quat::IDENTITY, full, 0.5);
            assert!(half.abs_diff_eq(want, 1e-4) || half.abs_diff_eq(-want, 1e-4), "{}", a.names[n]);
            blended += 1;
        }
    }
    assert!(blended > 0);

    // --as-new-animation: the file's animation untouched, the correction in a second one.
    let out = dir.join("layer.glb");
    fix(&["--as-new-animation"], &out);
    let kept = AnimatedScene::load(&out, None).unwrap();
    assert_eq!(kept.channels, a.channels);
    let layer = AnimatedScene::load(&out, Some(1)).unwrap();
    assert_eq!(layer.animation_name, "grasphoi fix");
    assert!(!layer.channels.is_empty());
    // The layer over the file's animation: its channels replace those nodes' rotations.
    let mut fixed = a.trs_at(t(2));
    for c in &layer.channels {
        fixed[c.node].rotation = glam::Quat::from_vec4(c.sample(t(2)));
    }
    let after = {
        let scene = AnimatedScene::load(&out, Some(1)).unwrap();
        let rig = RigBinding::new(&scene, &MapChoice::Auto).unwrap();
        let pose = rig.pose(&scene, &fixed);
        let body = rig.model.pose_mesh(&pose);
        let prop = a.names.iter().position(|n| n == "object").unwrap();
        // The layer holds no prop channel: place the prop as the main animation does.
        let world = a.world(&a.trs_at(t(2)));
        let local = a.node_mesh(prop).unwrap();
        let m = glam::Affine3A::from_mat4(world[prop]);
        let object =
            TriMesh::new(local.positions.iter().map(|p| m.transform_point3(*p)).collect(), local.triangles);
        hand_object_report(&body.submesh(&rig.model.hand_region(Side::Right)), &object).unwrap()
    };
    assert!(after.pd_max_mm <= 2.0, "{after:?}");
    validate(&out);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn artist_fix_of_a_prop_carried_by_the_hand_moves_only_the_fingers() {
    let dir = std::env::temp_dir().join(format!("grasphoi-artist-carried-{}", std::process::id()));
    let pushed = penetrating_scene(&dir);
    let a = AnimatedScene::load(&pushed, None).unwrap();
    let t = FRAME as f32 / 24.0;
    let node = |name: &str| a.names.iter().position(|n| n == name).unwrap();
    let (hand, prop) = (node("hand_r"), node("object"));
    // The prop re-parented below hand_r, keeping its pose at the fixed frame, its keys dropped.
    let world = a.world(&a.trs_at(t));
    let (s, r, tr) = (world[hand].inverse() * world[prop]).to_scale_rotation_translation();
    let mut json = a.json.clone();
    for n in json["nodes"].as_array_mut().unwrap() {
        if let Some(children) = n.get_mut("children").and_then(|c| c.as_array_mut()) {
            children.retain(|c| c.as_u64() != Some(prop as u64));
        }
    }
    let h = &mut json["nodes"][hand];
    match h.get_mut("children").and_then(|c| c.as_array_mut()) {
        Some(c) => c.push(prop.into()),
        None => h["children"] = serde_json::json!([prop]),
    }
    json["nodes"][prop]["translation"] = serde_json::json!(tr.to_array());
    json["nodes"][prop]["rotation"] = serde_json::json!(r.to_array());
    json["nodes"][prop]["scale"] = serde_json::json!(s.to_array());
    json["animations"][0]["channels"]
        .as_array_mut()
        .unwrap()
        .retain(|c| c["target"]["node"].as_u64() != Some(prop as u64));
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: serde_json::to_vec(&json).unwrap().into(),
        bin: Some(a.bin.clone().unwrap().into()),
    }
    .to_vec()
    .unwrap();
    let input = dir.join("carried.glb");
    std::fs::write(&input, glb).unwrap();
    let before = measured(&input, FRAME);
    let out = dir.join("carried_fixed.glb");
    let run = grasphoi(&[
        "fix".as_ref(),
        input.as_os_str(),
        "--frames".as_ref(),
        "2".as_ref(),
        "--hand".as_ref(),
        "right".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let report: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let changed: Vec<&str> = report["frames"][0]["changed_joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(!changed.is_empty());
    let fingers = ["thumb", "index", "middle", "ring", "pinky"];
    for name in &changed {
        assert!(name.ends_with("_r") && fingers.iter().any(|f| name.starts_with(f)), "{name} moved");
    }
    // The prop did not move with the hand: the carrier chain kept its rotations.
    let b = AnimatedScene::load(&out, None).unwrap();
    let wb = b.world(&b.trs_at(t));
    let w_in = {
        let s = AnimatedScene::load(&input, None).unwrap();
        s.world(&s.trs_at(t))[prop]
    };
    assert!(wb[prop].abs_diff_eq(w_in, 1e-6));
    let after = measured(&out, FRAME);
    eprintln!(
        "carried: PD max {:.2} → {:.2} mm, CPP {:.1} → {:.1} %",
        before.pd_max_mm, after.pd_max_mm, before.cpp_percent, after.cpp_percent
    );
    assert!(after.pd_max_mm < before.pd_max_mm && after.iv_cm3 < before.iv_cm3, "{before:?} → {after:?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The synthetic scene's true grasp (touching, at most 2 mm sunk) as three STEP keys, the prop
/// pulled `pull_m` off the right palm along its normal at key `FRAME`.
fn pulled_true_grasp(dir: &Path, pull_m: f64) -> PathBuf {
    use glam::DAffine3;
    let model = BodyModel::builtin_makehuman().unwrap();
    std::fs::remove_dir_all(dir).ok();
    std::fs::create_dir_all(dir).unwrap();
    let synth = generate(&model, &SynthOptions::default()).unwrap();
    let placed = DAffine3::from_rotation_translation(
        synth.object_rotation.as_dquat(),
        synth.object_translation.as_dvec3(),
    );
    let body = model.pose_mesh(&synth.body_pose);
    let region = model.hand_region(Side::Right);
    let skel = model.forward(&synth.body_pose);
    let normals = body.vertex_normals();
    let palm =
        grasphoi::pipeline::pairs::palm_of(&model, &skel, Side::Right, &region, &body.positions, &normals)
            .unwrap();
    let pulled = DAffine3 { translation: placed.translation + pull_m * palm.normal.as_dvec3(), ..placed };
    let state = |name: &'static str, placement: DAffine3| ResultState {
        name,
        pose: synth.body_pose.clone(),
        camera_from_object: Some(placement),
        seat_n: 1.0,
        object_scale_refine: 1.0,
    };
    let states = [state("input", placed), state("seated", placed), state("refined", pulled)];
    write_three_key_glb(&model, synth.camera, &states, &synth.object_model, &dir.join("pulled.glb"))
}

/// The prop's world position at `frame` of a file.
fn prop_position(scene: &AnimatedScene, frame: i64) -> Vec3 {
    let prop = scene.names.iter().position(|n| n == "object").unwrap();
    scene.world(&scene.trs_at(frame as f32 / 24.0))[prop].w_axis.truncate()
}

#[test]
fn artist_fix_seat_brings_a_prop_pulled_off_the_hand_back_and_only_with_seat() {
    let dir = std::env::temp_dir().join(format!("grasphoi-artist-seat-{}", std::process::id()));
    // The synthetic scene's true grasp, pulled off along the palm's normal.
    let input = pulled_true_grasp(&dir, PULL_M);
    let before = measured(&input, FRAME);
    let fix = |out: &Path, seat: bool| -> serde_json::Value {
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "fix".as_ref(),
            input.as_os_str(),
            "--frames".as_ref(),
            "2".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
            "--json".as_ref(),
        ];
        if seat {
            args.push("--seat".as_ref());
        }
        let run = grasphoi(&args);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        serde_json::from_slice(&run.stdout).unwrap()
    };
    let a = AnimatedScene::load(&input, None).unwrap();

    // Without --seat the prop's keys are unchanged.
    let plain = dir.join("plain.glb");
    let report = fix(&plain, false);
    assert!(report["frames"][0].get("seat").is_none(), "{report}");
    let b = AnimatedScene::load(&plain, None).unwrap();
    let prop = a.names.iter().position(|n| n == "object").unwrap();
    for c in a.channels.iter().filter(|c| c.node == prop) {
        let d = b.channels.iter().find(|d| d.node == prop && d.path == c.path).unwrap();
        assert_eq!((&c.times, &c.values), (&d.times, &d.values), "{:?}", c.path);
    }

    // With --seat: moved back about the 4 mm it was pulled, CPP held, PD within 2 mm.
    let seated = dir.join("seated.glb");
    let report = fix(&seated, true);
    let seat = &report["frames"][0]["seat"];
    let offset_mm = seat["offset_mm"].as_f64().unwrap();
    let after = measured(&seated, FRAME);
    eprintln!(
        "seat {seat}: CPP {:.1} → {:.1} %, PD max {:.2} → {:.2} mm, mean {:.2} → {:.2}",
        before.cpp_percent,
        after.cpp_percent,
        before.pd_max_mm,
        after.pd_max_mm,
        before.pd_mean_mm,
        after.pd_mean_mm
    );
    assert!((offset_mm - 1e3 * PULL_M).abs() < 1.0, "offset {offset_mm} mm");
    // (The metrics' CPP already reads 100 % with the prop 4 mm off: it cannot rise here.)
    assert!(after.cpp_percent >= before.cpp_percent.max(85.0), "{after:?}");
    assert!(after.pd_max_mm <= 2.0, "{after:?}");
    // The move is the prop's translation key at the frame, along the reported direction, and
    // every other frame is where it was.
    let c = AnimatedScene::load(&seated, None).unwrap();
    let direction: Vec<f32> =
        seat["direction"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
    let moved = prop_position(&c, FRAME) - prop_position(&a, FRAME);
    assert!((moved - Vec3::from_slice(&direction) * (1e-3 * offset_mm) as f32).length() < 1e-5, "{moved}");
    for frame in [0, 1] {
        assert_eq!(a.trs_at(frame as f32 / 24.0), c.trs_at(frame as f32 / 24.0), "frame {frame}");
    }
    assert!(report["translation_keys_written"].as_u64().unwrap() >= 1, "{report}");

    // Seating writes into the file's animation: not with a new one.
    let run = grasphoi(&[
        "fix".as_ref(),
        input.as_os_str(),
        "--frames".as_ref(),
        "2".as_ref(),
        "--out".as_ref(),
        dir.join("new.glb").as_os_str(),
        "--seat".as_ref(),
        "--as-new-animation".as_ref(),
    ]);
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("seating"));
    assert!(!dir.join("new.glb").exists());
    std::fs::remove_dir_all(&dir).ok();
}
