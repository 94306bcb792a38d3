//! What a result gives other tools: `result.glb` re-read with the `gltf` crate and skinned here,
//! keyframe by keyframe, against the pipeline's own meshes; the Khronos glTF-Validator on every
//! exported file; `result_params.npz` read back into the same body and object.
//!
//! Scenes: the demo (the can, right hand), a left-handed grasp and a two-handed one.
//!
//! The validator test runs `node scripts/validate_gltf.mjs` (after `npm ci`, which
//! `scripts/check.sh` runs). It FAILS when node or the validator is missing; set
//! `GRASPHOI_SKIP_GLTF_VALIDATOR=1` to skip it knowingly (it then says so on stderr).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use glam::{Mat4, Quat};
use grasphoi::body::BodyModel;
use grasphoi::io::SceneBundle;
use grasphoi::io::gltf_scene::{Keyframes, SceneExport, gltf_from_camera, scene_glb};
use grasphoi::io::params::{StateParameters, params_from_npz_bytes, params_npz_bytes};
use grasphoi::math::Vec3;
use grasphoi::pipeline::run::load_body_model;
use grasphoi::pipeline::{PipelineConfig, PipelineRun, StageId, run_pipeline};
use grasphoi::synth::noise::NoisePreset;
use grasphoi::synth::scene::{HandsChoice, SynthOptions, generate};

/// A synthetic scene run through every stage.
struct Ran {
    name: &'static str,
    dir: PathBuf,
    bundle: SceneBundle,
    model: BodyModel,
    run: PipelineRun,
}

fn ran(name: &'static str, options: SynthOptions) -> Ran {
    let model = BodyModel::builtin_makehuman().unwrap();
    let dir = std::env::temp_dir().join(format!("grasphoi-export-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let scene = generate(&model, &options).unwrap();
    grasphoi::synth::write::write_bundle(&scene, &model, &dir.join("bundle")).unwrap();
    let bundle = SceneBundle::load(dir.join("bundle")).unwrap();
    let model = load_body_model(&bundle).unwrap();
    let run = run_pipeline(&bundle, &model, &PipelineConfig::default(), StageId::Metrics, |_| {}).unwrap();
    Ran { name, dir, bundle, model, run }
}

fn demo() -> &'static Ran {
    static R: OnceLock<Ran> = OnceLock::new();
    R.get_or_init(|| ran("demo", SynthOptions::default()))
}

fn left() -> &'static Ran {
    static R: OnceLock<Ran> = OnceLock::new();
    R.get_or_init(|| {
        ran(
            "left",
            SynthOptions { object: "lemon".into(), seed: 2, hands: HandsChoice::Left, ..Default::default() },
        )
    })
}

fn both() -> &'static Ran {
    static R: OnceLock<Ran> = OnceLock::new();
    R.get_or_init(|| {
        ran(
            "both",
            SynthOptions {
                object: "bread".into(),
                seed: 2,
                hands: HandsChoice::Both,
                noise: NoisePreset::Paper,
                ..Default::default()
            },
        )
    })
}

fn glb(r: &Ran, keyframes: Keyframes, photo: bool) -> Vec<u8> {
    let states = r.run.result_states(&r.bundle, &r.model);
    scene_glb(&SceneExport {
        model: &r.model,
        camera: r.bundle.manifest.camera,
        states: &states,
        object_mesh: Some(&r.bundle.object_mesh),
        keyframes,
        photo: photo.then_some(&r.bundle.image),
    })
    .unwrap()
}

/// A re-read GLB, posed at one keyframe by our own reading of the glTF rules.
struct Posed {
    /// World matrix of every node.
    world: Vec<Mat4>,
    /// The skinned body's vertices (world, glTF frame).
    body: Vec<Vec3>,
}

/// The GLB's scene at keyframe `k` (time `k / 24` s): each node's TRS from the animation's STEP
/// samples (its own TRS where no channel targets it), world matrices down the node tree, and the
/// body skinned as glTF defines it: `Σ w_i · world(joint_i) · inverseBind_i · (v + morph)`.
fn pose_keyframe(bytes: &[u8], k: usize) -> Posed {
    let (doc, buffers, _) = gltf::import_slice(bytes).unwrap();
    let get = |b: gltf::Buffer<'_>| Some(&*buffers[b.index()].0);
    let n = doc.nodes().count();
    let mut trs: Vec<(Vec3, Quat, Vec3)> = doc
        .nodes()
        .map(|node| {
            let (t, r, s) = node.transform().decomposed();
            (Vec3::from_array(t), Quat::from_array(r), Vec3::from_array(s))
        })
        .collect();
    let mut morph: Option<Vec<f32>> = None;
    let time = k as f32 / 24.0;
    for anim in doc.animations() {
        for ch in anim.channels() {
            assert_eq!(ch.sampler().interpolation(), gltf::animation::Interpolation::Step);
            let reader = ch.reader(get);
            let inputs: Vec<f32> = reader.read_inputs().unwrap().collect();
            // STEP: the last sample at or before the time.
            let i = inputs.iter().rposition(|t| *t <= time + 1e-6).unwrap_or(0);
            let node = ch.target().node().index();
            use gltf::animation::util::ReadOutputs;
            match reader.read_outputs().unwrap() {
                ReadOutputs::Translations(mut t) => trs[node].0 = Vec3::from_array(t.nth(i).unwrap()),
                ReadOutputs::Rotations(r) => trs[node].1 = Quat::from_array(r.into_f32().nth(i).unwrap()),
                ReadOutputs::Scales(mut s) => trs[node].2 = Vec3::from_array(s.nth(i).unwrap()),
                ReadOutputs::MorphTargetWeights(w) => {
                    let w: Vec<f32> = w.into_f32().collect();
                    let per = w.len() / inputs.len();
                    morph = Some(w[i * per..(i + 1) * per].to_vec());
                }
            }
        }
    }
    let mut world = vec![Mat4::IDENTITY; n];
    let scene = doc.default_scene().unwrap();
    let mut stack: Vec<(gltf::Node<'_>, Mat4)> = scene.nodes().map(|node| (node, Mat4::IDENTITY)).collect();
    while let Some((node, parent)) = stack.pop() {
        let (t, r, s) = trs[node.index()];
        let m = parent * Mat4::from_scale_rotation_translation(s, r, t);
        world[node.index()] = m;
        stack.extend(node.children().map(|c| (c, m)));
    }
    let body_node = doc.nodes().find(|node| node.skin().is_some()).unwrap();
    let skin = body_node.skin().unwrap();
    let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
    let ibm: Vec<Mat4> = skin
        .reader(get)
        .read_inverse_bind_matrices()
        .unwrap()
        .map(|m| Mat4::from_cols_array_2d(&m))
        .collect();
    let skinning: Vec<Mat4> = joints.iter().zip(&ibm).map(|(j, b)| world[*j] * *b).collect();
    let prim = body_node.mesh().unwrap().primitives().next().unwrap();
    let reader = prim.reader(get);
    let mut positions: Vec<Vec3> = reader.read_positions().unwrap().map(Vec3::from_array).collect();
    if let Some(weights) = morph.or_else(|| body_node.mesh().unwrap().weights().map(<[f32]>::to_vec)) {
        for (target, w) in reader.read_morph_targets().zip(weights) {
            for (p, d) in positions.iter_mut().zip(target.0.unwrap()) {
                *p += w * Vec3::from_array(d);
            }
        }
    }
    let js: Vec<[u16; 4]> = reader.read_joints(0).unwrap().into_u16().collect();
    let ws: Vec<[f32; 4]> = reader.read_weights(0).unwrap().into_f32().collect();
    let body = positions
        .iter()
        .zip(js.iter().zip(&ws))
        .map(|(p, (j, w))| (0..4).map(|i| w[i] * skinning[j[i] as usize].transform_point3(*p)).sum::<Vec3>())
        .collect();
    Posed { world, body }
}

fn worst(a: &[Vec3], b: &[Vec3]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(p, q)| (*p - *q).length()).fold(0.0, f32::max)
}

/// The pipeline's body of `stage` in glTF's frame.
fn body_in_gltf(r: &Ran, stage: StageId) -> Vec<Vec3> {
    let mesh = r.model.pose_mesh(&r.run.body_pose_after(stage, &r.bundle, &r.model));
    let c = gltf_from_camera();
    mesh.positions.iter().map(|p| c.transform_point3(*p)).collect()
}

fn node_index(bytes: &[u8], name: &str) -> usize {
    let doc = gltf::Gltf::from_slice(bytes).unwrap();
    doc.nodes().find(|n| n.name() == Some(name)).unwrap().index()
}

/// Every keyframe skins to the pipeline's body of its state within 0.1 mm, the object node
/// places the bundle's mesh where the pipeline put it, and the camera is the photo's.
fn check_keyframes(r: &Ran) {
    let bytes = glb(r, Keyframes::All, false);
    let stages = r.run.result_state_stages();
    assert_eq!(stages, [StageId::Pairs, StageId::Seat, StageId::Refine], "{}", r.name);
    let object_node = node_index(&bytes, "object");
    let c = gltf_from_camera();
    let mut moved = 0.0f32;
    for (k, stage) in stages.iter().enumerate() {
        let posed = pose_keyframe(&bytes, k);
        let want = body_in_gltf(r, *stage);
        let err = worst(&posed.body, &want);
        eprintln!("{} frame {k} ({stage}): body within {:.4} mm", r.name, 1e3 * err);
        assert!(err < 1e-4, "{} frame {k}: {err} m", r.name);
        if k > 0 {
            moved = moved.max(worst(&body_in_gltf(r, stages[0]), &want));
        }
        // The object node's world transform is camera_frame · camera_from_object.
        let placed: Vec<Vec3> = r
            .bundle
            .object_mesh
            .positions
            .iter()
            .map(|p| posed.world[object_node].transform_point3(*p))
            .collect();
        let want: Vec<Vec3> =
            r.run.object_after(*stage).unwrap().positions.iter().map(|p| c.transform_point3(*p)).collect();
        let err = worst(&placed, &want);
        assert!(err < 1e-4, "{} frame {k}: object {err} m", r.name);
    }
    assert!(moved > 1e-4, "{}: the refinement moved the body ({moved} m), so the frames differ", r.name);
    // Head above feet in Y-up (Blender: Z-up), at every frame.
    let posed = pose_keyframe(&bytes, 2);
    let joint = |name: &str| posed.world[node_index(&bytes, name)].w_axis.y;
    assert!(joint("head") > joint("foot_l") + 0.8 && joint("head") > joint("foot_r") + 0.8);
    // The camera: yfov from the intrinsics, at the origin looking down −Z (the photo's optical
    // axis +z of the camera frame).
    let doc = gltf::Gltf::from_slice(&bytes).unwrap();
    let cam_node = doc.nodes().find(|n| n.camera().is_some()).unwrap();
    let cam = cam_node.camera().unwrap();
    let i = r.bundle.manifest.camera;
    let gltf::camera::Projection::Perspective(p) = cam.projection() else { panic!("perspective") };
    let yfov = 2.0 * (f64::from(i.height) / (2.0 * i.fy)).atan();
    assert!((f64::from(p.yfov()) - yfov).abs() < 1e-6, "{} vs {yfov}", p.yfov());
    assert!((p.aspect_ratio().unwrap() - i.width as f32 / i.height as f32).abs() < 1e-6);
    let extras: serde_json::Value = serde_json::from_str(cam.extras().as_ref().unwrap().get()).unwrap();
    assert_eq!(extras["fx"], serde_json::json!(i.fx));
    let w = posed.world[cam_node.index()];
    assert!(w.abs_diff_eq(Mat4::IDENTITY, 1e-6), "the camera sits at the glTF origin looking down −Z: {w}");
    // A body vertex projects through the glTF camera (focal length from yfov, principal point
    // from the extras; the synthetic cameras have fx = fy) where the bundle's camera puts it.
    assert_eq!(i.fx, i.fy);
    let v = r.run.body_mesh.as_ref().unwrap().positions[100];
    let in_cam = w.inverse().transform_point3(c.transform_point3(v));
    let f = 0.5 * i.height as f32 / (0.5 * p.yfov()).tan();
    let offset = &extras["principal_point_offset_px"];
    let (cx, cy) = (
        0.5 * i.width as f32 + offset[0].as_f64().unwrap() as f32,
        0.5 * i.height as f32 + offset[1].as_f64().unwrap() as f32,
    );
    let px = (f * in_cam.x / -in_cam.z + cx, -f * in_cam.y / -in_cam.z + cy);
    let want = i.project_f64(v.as_dvec3());
    assert!(
        (f64::from(px.0) - want.x).abs() < 0.01 && (f64::from(px.1) - want.y).abs() < 0.01,
        "{px:?} vs {want}"
    );
}

#[test]
fn export_keyframes_skin_to_the_pipeline_meshes_on_the_demo() {
    check_keyframes(demo());
}

#[test]
fn export_keyframes_skin_to_the_pipeline_meshes_with_a_left_hand() {
    check_keyframes(left());
}

#[test]
fn export_keyframes_skin_to_the_pipeline_meshes_with_two_hands() {
    check_keyframes(both());
}

/// `--keyframes refined`: no animation, and the nodes' own pose is the refined body.
#[test]
fn export_refined_keyframe_is_the_rest_pose() {
    let r = demo();
    let bytes = glb(r, Keyframes::Last, false);
    let doc = gltf::Gltf::from_slice(&bytes).unwrap();
    assert_eq!(doc.animations().count(), 0);
    let posed = pose_keyframe(&bytes, 0);
    let err = worst(&posed.body, &body_in_gltf(r, StageId::Refine));
    assert!(err < 1e-4, "{err} m");
}

/// The parameters of the refined state, through the npz, pose the refined body and place the
/// refined object.
#[test]
fn export_params_npz_poses_the_refined_body() {
    for r in [demo(), both()] {
        let states = r.run.result_states(&r.bundle, &r.model);
        let refined = states.iter().find(|s| s.name == "refined").unwrap();
        let p = StateParameters::of(&r.model, refined);
        let back = params_from_npz_bytes(&params_npz_bytes(&p).unwrap()).unwrap();
        let body = r.model.pose_mesh(&back.body_pose(&r.model));
        let err = worst(&body.positions, &r.run.body_mesh.as_ref().unwrap().positions);
        assert!(err < 1e-5, "{}: {err} m", r.name);
        let a = back.camera_from_object().unwrap();
        let placed: Vec<Vec3> = r
            .bundle
            .object_mesh
            .positions
            .iter()
            .map(|p| a.transform_point3(p.as_dvec3()).as_vec3())
            .collect();
        let err = worst(&placed, &r.run.final_object().unwrap().positions);
        assert!(err < 1e-5, "{}: object {err} m", r.name);
        assert_eq!(back.seat_n, r.run.seat.as_ref().unwrap().n);
        assert_eq!(back.object_scale_refine, r.run.refine.as_ref().unwrap().object_scale);
    }
}

/// Every stage's placement transform maps the bundle's mesh onto the stage's object.
#[test]
fn export_placement_transforms_match_every_stage() {
    let r = demo();
    for stage in StageId::ALL {
        let (Some(a), Some(mesh)) = (r.run.camera_from_object_after(stage), r.run.object_after(stage)) else {
            assert!(stage < StageId::Pose, "{stage}");
            continue;
        };
        let placed: Vec<Vec3> = r
            .bundle
            .object_mesh
            .positions
            .iter()
            .map(|p| a.transform_point3(p.as_dvec3()).as_vec3())
            .collect();
        let err = worst(&placed, &mesh.positions);
        assert!(err < 1e-5, "{stage}: {err} m");
    }
}

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The Khronos glTF-Validator reports no error and no warning on every file we export.
#[test]
fn export_glbs_pass_the_khronos_validator() {
    if std::env::var("GRASPHOI_SKIP_GLTF_VALIDATOR").is_ok_and(|v| v.trim() == "1") {
        eprintln!("GRASPHOI_SKIP_GLTF_VALIDATOR is set: the glTF-Validator check is skipped");
        return;
    }
    let script = repo().join("scripts/validate_gltf.mjs");
    let module = repo().join("node_modules/gltf-validator/package.json");
    assert!(
        module.is_file(),
        "the glTF-Validator is not installed ({} is missing): run `npm ci` in {} (scripts/check.sh does), \
         or set GRASPHOI_SKIP_GLTF_VALIDATOR=1 to skip this check",
        module.display(),
        repo().display()
    );
    let dir = std::env::temp_dir().join(format!("grasphoi-export-validate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut files = Vec::new();
    for r in [demo(), left(), both()] {
        for (tag, keyframes, photo) in [
            ("all", Keyframes::All, false),
            ("refined", Keyframes::Last, false),
            ("photo", Keyframes::All, true),
        ] {
            let path = dir.join(format!("{}_{tag}.glb", r.name));
            std::fs::write(&path, glb(r, keyframes, photo)).unwrap();
            files.push(path);
        }
    }
    let path = dir.join("demo_correctives.glb");
    std::fs::write(&path, corrective_glb(demo(), &with_correctives(&demo().model))).unwrap();
    files.push(path);
    let out = Command::new("node").arg(&script).args(&files).output().unwrap_or_else(|e| {
        panic!(
            "cannot run node ({e}): install Node.js, or set GRASPHOI_SKIP_GLTF_VALIDATOR=1 to skip this check"
        )
    });
    let report = String::from_utf8_lossy(&out.stdout);
    eprintln!("{report}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "the glTF-Validator found errors or warnings:\n{report}");
    assert_eq!(report.matches("0 errors, 0 warnings").count(), files.len(), "{report}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `grasphoi run` writes result_params.npz and result.json's parameters, the same numbers.
#[test]
fn export_run_writes_the_parameters_it_lists() {
    let r = demo();
    let out = r.dir.join("results-cli");
    let run = Command::new(env!("CARGO_BIN_EXE_grasphoi"))
        .arg("run")
        .arg(r.dir.join("bundle"))
        .arg("--out")
        .arg(&out)
        .args(["--keyframes", "refined", "--json"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let result: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(result["files"]["result_params.npz"]["sha256"].is_string());
    for state in ["input", "seated", "refined"] {
        assert_eq!(result["parameters"][state]["body_pose"].as_array().unwrap().len(), 21, "{state}");
        assert_eq!(result["parameters"][state]["hands"]["right"]["hand_pose"].as_array().unwrap().len(), 15);
    }
    let listed: StateParameters = serde_json::from_value(result["parameters"]["refined"].clone()).unwrap();
    let npz = params_from_npz_bytes(&std::fs::read(out.join("result_params.npz")).unwrap()).unwrap();
    assert_eq!(npz.body_pose, listed.body_pose);
    assert_eq!(npz.hands.left.hand_pose, listed.hands.left.hand_pose);
    // serde_json parses floats to within an ulp (no `float_roundtrip`), the npz holds them exactly.
    let (a, b) = (npz.object.as_ref().unwrap(), listed.object.as_ref().unwrap());
    let close = |x: &[[f64; 4]; 4], y: &[[f64; 4]; 4]| {
        x.iter().flatten().zip(y.iter().flatten()).all(|(p, q)| (p - q).abs() < 1e-12)
    };
    assert!(
        close(&a.camera_from_object, &b.camera_from_object)
            && close(&a.object_from_camera, &b.object_from_camera)
    );
    assert!((a.object_scale - b.object_scale).abs() < 1e-12);
    let body = r.model.pose_mesh(&npz.body_pose(&r.model));
    assert!(worst(&body.positions, &r.run.body_mesh.as_ref().unwrap().positions) < 1e-5);
    let glb = std::fs::read(out.join("result.glb")).unwrap();
    assert_eq!(gltf::Gltf::from_slice(&glb).unwrap().animations().count(), 0, "--keyframes refined");
    let bad = Command::new(env!("CARGO_BIN_EXE_grasphoi"))
        .arg("run")
        .arg(r.dir.join("bundle"))
        .arg("--out")
        .arg(r.dir.join("never"))
        .args(["--keyframes", "some"])
        .output()
        .unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("--keyframes"));
    assert!(!r.dir.join("never").exists());
}

/// The exported file re-rendered by our renderer from the exported camera (frame 2 skinned from
/// the file, the object at its node) over the photo: the same picture as the pipeline's own
/// refined meshes seen through the bundle camera. With `UPDATE_SNAPSHOTS=1` it is written as the
/// README's `screenshots/export_glb_refined.png`.
#[test]
fn export_glb_rerendered_from_its_camera_matches_the_pipeline() {
    use grasphoi::math::Affine3A;
    use grasphoi::render::scene::{SceneDraw, SceneMesh};
    use grasphoi::render::{Camera, RenderContext, render_scene_to_image};
    let r = demo();
    let bytes = glb(r, Keyframes::All, false);
    let posed = pose_keyframe(&bytes, 2);
    let doc = gltf::Gltf::from_slice(&bytes).unwrap();
    let cam_node = doc.nodes().find(|n| n.camera().is_some()).unwrap();
    let gltf_camera = cam_node.camera().unwrap();
    let gltf::camera::Projection::Perspective(p) = gltf_camera.projection() else { panic!("perspective") };
    let extras: serde_json::Value =
        serde_json::from_str(gltf_camera.extras().as_ref().unwrap().get()).unwrap();
    let (w, h) = (extras["width"].as_u64().unwrap() as u32, extras["height"].as_u64().unwrap() as u32);
    let offset = &extras["principal_point_offset_px"];
    // glTF's camera looks down −Z with +Y up; ours (OpenCV) down +z with +y down.
    let opencv_from_gltf_camera = Mat4::from_scale(Vec3::new(1.0, -1.0, -1.0));
    let camera_from_world =
        Affine3A::from_mat4(opencv_from_gltf_camera * posed.world[cam_node.index()].inverse());
    let mut camera = Camera::from_fov_y(w, h, p.yfov(), 0.05, 50.0, camera_from_world);
    camera.cx += offset[0].as_f64().unwrap() as f32;
    camera.cy += offset[1].as_f64().unwrap() as f32;
    let body = grasphoi::geometry::TriMesh::new(posed.body.clone(), r.model.triangles.clone());
    let object_node = node_index(&bytes, "object");
    let mut object = SceneMesh::from_tri_mesh(&r.bundle.object_mesh, OBJECT);
    object.world_from_object = Affine3A::from_mat4(posed.world[object_node]);
    let scene = SceneDraw {
        background: Some(r.bundle.image.clone()),
        meshes: vec![SceneMesh::from_tri_mesh(&body, SKIN), object],
        ..Default::default()
    };
    let ctx = RenderContext::new_headless().expect("a wgpu adapter (lavapipe): see tests/it/render.rs");
    let from_file = render_scene_to_image(&ctx, &camera, &scene).unwrap();
    // The pipeline's refined meshes through the bundle's camera.
    let i = r.bundle.manifest.camera;
    let reference_camera = Camera {
        fx: i.fx as f32,
        fy: i.fy as f32,
        cx: i.cx as f32,
        cy: i.cy as f32,
        width: i.width,
        height: i.height,
        near: 0.05,
        far: 50.0,
        camera_from_world: Affine3A::IDENTITY,
    };
    let reference = SceneDraw {
        background: Some(r.bundle.image.clone()),
        meshes: vec![
            SceneMesh::from_tri_mesh(r.run.body_mesh.as_ref().unwrap(), SKIN),
            SceneMesh::from_tri_mesh(&r.run.final_object().unwrap(), OBJECT),
        ],
        ..Default::default()
    };
    let want = render_scene_to_image(&ctx, &reference_camera, &reference).unwrap();
    let differing = from_file
        .pixels()
        .zip(want.pixels())
        .filter(|(a, b)| a.0.iter().zip(b.0).any(|(x, y)| x.abs_diff(y) > 12))
        .count();
    let share = differing as f64 / f64::from(w * h);
    eprintln!("re-rendered export: {:.3} % of pixels differ from the pipeline's render", 100.0 * share);
    assert!(share < 0.002, "{differing} pixels differ");
    if std::env::var("UPDATE_SNAPSHOTS").is_ok_and(|v| matches!(v.trim(), "1" | "true" | "yes")) {
        from_file.save(repo().join("screenshots/export_glb_refined.png")).unwrap();
    }
}

const SKIN: grasphoi::render::Rgba8 = [224, 172, 150, 255];
const OBJECT: grasphoi::render::Rgba8 = [77, 140, 204, 255];

/// A body model with pose-corrective blend shapes (as an SMPL-H `.npz` has): the exported
/// morph targets, keyed per frame, make the skinned keyframes equal the model's own meshes.
#[test]
fn export_pose_correctives_become_keyed_morph_targets() {
    let r = demo();
    let model = with_correctives(&r.model);
    let states = r.run.result_states(&r.bundle, &model);
    let bytes = corrective_glb(r, &model);
    let c = gltf_from_camera();
    for (k, state) in states.iter().enumerate() {
        let posed = pose_keyframe(&bytes, k);
        let want: Vec<Vec3> =
            model.pose_mesh(&state.pose).positions.iter().map(|p| c.transform_point3(*p)).collect();
        let without =
            worst(&r.model.pose_mesh(&state.pose).positions, &model.pose_mesh(&state.pose).positions);
        let err = worst(&posed.body, &want);
        assert!(without > 1e-3, "the correctives move the body ({without} m)");
        assert!(err < 1e-4, "frame {k}: {err} m");
    }
}

/// `model` with random pose-corrective blend shapes (up to 2 cm per unit of pose feature).
fn with_correctives(model: &BodyModel) -> BodyModel {
    let mut model = model.clone();
    let features = 9 * (model.num_joints() - 1);
    let mut rng = grasphoi::math::Rng::new(11);
    let dirs = (0..model.num_vertices() * 3 * features).map(|_| rng.uniform(-0.02, 0.02) as f32).collect();
    model.pose_blend = Some(grasphoi::body::PoseBlend { dirs });
    model
}

/// The demo's states exported with `model` (its own blend shapes).
fn corrective_glb(r: &Ran, model: &BodyModel) -> Vec<u8> {
    let states = r.run.result_states(&r.bundle, model);
    scene_glb(&SceneExport {
        model,
        camera: r.bundle.manifest.camera,
        states: &states,
        object_mesh: Some(&r.bundle.object_mesh),
        keyframes: Keyframes::All,
        photo: None,
    })
    .unwrap()
}
