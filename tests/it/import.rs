//! `grasphoi import` on files laid out as the upstream tools write them.
//!
//! `tests/fixtures/native/scene` is `grasphoi synth --object can --seed 1 --noise paper`
//! rewritten by `make.py` with the tools' own Python writers (OpenCV's EXR, `np.savez`,
//! `np.savetxt`, trimesh's GLB and PLY, JSON); `original_scene.json` is the manifest it came from.
//! The import must give that manifest back field by field, and `grasphoi run` on it the original
//! run's result. A Rust-side converter (the same layouts, written with the `exr` and
//! `ndarray-npy` writers) repeats the comparison on two more synthetic scenes, one with two hands.

use std::path::{Path, PathBuf};

use grasphoi::body::BodyModel;
use grasphoi::import::{ImportError, ImportSpec, import_bundle};
use grasphoi::io::{SceneBundle, SceneManifest};
use grasphoi::pipeline::run::load_body_model;
use grasphoi::pipeline::{PipelineConfig, PipelineRun, StageId, run_pipeline};
use grasphoi::synth::noise::NoisePreset;
use grasphoi::synth::scene::{HandsChoice, SynthOptions, generate};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/native")
}

fn temp(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("grasphoi-import-{tag}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The import of a native-layout folder `n` (as `make.py` lays it out) into `out`.
fn native_spec(n: &Path, out: &Path) -> ImportSpec {
    ImportSpec {
        out: out.to_owned(),
        image: n.join("image.png"),
        moge: Some(n.join("moge")),
        body: n.join("body_smplx.npz"),
        hands: n.join("wilor.json"),
        object_mesh: n.join("object/mesh.glb"),
        object_mask: n.join("object/mask.png"),
        amodal_mask: Some(n.join("object/amodal_mask.png")),
        object_pose: Some(n.join("foundationpose/ob_in_cam/0000.txt")),
        object_name: Some("can".into()),
        ..ImportSpec::default()
    }
}

fn original_manifest() -> SceneManifest {
    serde_json::from_str(&std::fs::read_to_string(fixture().join("original_scene.json")).unwrap()).unwrap()
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

/// Every estimate of `got` against `want` (the manifest the native files were made from).
fn assert_same_estimates(got: &SceneManifest, want: &SceneManifest) {
    let (c, o) = (&got.camera, &want.camera);
    assert_eq!((c.width, c.height), (o.width, o.height));
    // MoGe-2 rounds its angles to 0.01°: fx within 0.5 % (the acceptance), and in fact far closer.
    for (a, b) in [(c.fx, o.fx), (c.fy, o.fy)] {
        assert!((a / b - 1.0).abs() < 0.005, "focal {a} vs {b}");
    }
    assert!((c.cx - o.cx).abs() < 1e-9 && (c.cy - o.cy).abs() < 1e-9, "{c:?} vs {o:?}");
    let (b, ob) = (&got.body, &want.body);
    assert!(close(&b.global_orient, &ob.global_orient, 1e-6));
    assert!(close(&b.transl, &ob.transl, 1e-6));
    assert_eq!(b.body_pose.len(), 21);
    for (j, (x, y)) in b.body_pose.iter().zip(&ob.body_pose).enumerate() {
        assert!(close(x, y, 1e-6), "body_pose[{j}]: {x:?} vs {y:?}");
    }
    assert_eq!(b.model, ob.model);
    assert_eq!(got.hands.len(), want.hands.len());
    for (h, oh) in got.hands.iter().zip(&want.hands) {
        assert_eq!(h.side, oh.side);
        assert!(close(&h.bbox, &oh.bbox, 1e-4), "{:?} vs {:?}", h.bbox, oh.bbox);
        assert_eq!(h.contact, oh.contact, "{:?} hand", h.side);
        assert_eq!(h.object_box, oh.object_box, "{:?} hand", h.side);
        assert!(close(&h.mano.global_orient, &oh.mano.global_orient, 1e-6));
        for (x, y) in h.mano.hand_pose.iter().zip(&oh.mano.hand_pose) {
            assert!(close(x, y, 1e-6), "{x:?} vs {y:?}");
        }
        for (k, ok) in h.keypoints_2d.iter().zip(&oh.keypoints_2d) {
            assert!(close(&k[..2], &ok[..2], 1e-4), "{k:?} vs {ok:?}");
            assert_eq!(k[2], 1.0, "WiLoR-mini has no confidence: 1 is written");
        }
    }
    let (p, op) = (got.object.pose_init.as_ref().unwrap(), want.object.pose_init.as_ref().unwrap());
    assert!(close(&p.translation, &op.translation, 1e-6));
    let flat = |r: &[[f64; 3]; 3]| r.iter().flatten().copied().collect::<Vec<_>>();
    assert!(close(&flat(&p.rotation), &flat(&op.rotation), 1e-6));
    assert_eq!(got.object.name, want.object.name);
    assert_eq!(got.object.amodal_mask.is_some(), want.object.amodal_mask.is_some());
}

#[test]
fn the_native_fixture_imports_field_by_field() {
    let out = temp("fixture").join("bundle");
    let report = import_bundle(&native_spec(&fixture().join("scene"), &out)).unwrap();
    let bundle = SceneBundle::load(&out).unwrap();
    // What import writes is a manifest the published schema accepts.
    crate::schema::assert_valid_manifest(&out.join("scene.json"));
    // What the report says is what the bundle holds (up to JSON's float printing).
    assert_same_estimates(&bundle.manifest, &report.manifest);
    assert_same_estimates(&bundle.manifest, &original_manifest());
    // The masks are the fixture's, pixel for pixel; depth came through the EXR with its invalid
    // pixels (inf) as 0.
    let mask = grasphoi::io::bundle::read_mask(&fixture().join("scene/object/mask.png"), (640, 480)).unwrap();
    assert_eq!(bundle.object_mask, mask);
    assert!(bundle.depth.valid_count() > 1000 && bundle.depth.values_m.iter().all(|d| d.is_finite()));
    for subject in ["camera", "depth", "body", "hands[0]", "object.pose_init"] {
        assert!(report.decisions.iter().any(|d| d.subject == subject), "no decision about {subject}");
    }
    // The same mesh as PLY (trimesh's binary PLY): the same surface.
    let ply_out = out.with_file_name("ply");
    let spec = ImportSpec {
        object_mesh: fixture().join("scene/object/mesh.ply"),
        ..native_spec(&fixture().join("scene"), &ply_out)
    };
    import_bundle(&spec).unwrap();
    let ply = SceneBundle::load(&ply_out).unwrap();
    assert_eq!(ply.manifest.object.mesh, "object.ply");
    assert_eq!(ply.object_mesh.triangles.len(), bundle.object_mesh.triangles.len());
    // WiLoR-mini's output pickled (numpy arrays inside) gives the same hands as its JSON.
    let pkl_out = out.with_file_name("pkl");
    let spec = ImportSpec {
        hands: fixture().join("scene/wilor.pkl"),
        ..native_spec(&fixture().join("scene"), &pkl_out)
    };
    import_bundle(&spec).unwrap();
    assert_same_estimates(&SceneBundle::load(&pkl_out).unwrap().manifest, &bundle.manifest);
    let (a, b) = (ply.object_mesh.aabb().unwrap(), bundle.object_mesh.aabb().unwrap());
    assert!((a.min - b.min).abs().max_element() < 1e-6 && (a.max - b.max).abs().max_element() < 1e-6);
    std::fs::remove_dir_all(out.parent().unwrap()).ok();
}

/// The final object's bounding-box diagonal and each scored hand's CPP of a run.
fn outcome(run: &PipelineRun) -> (f64, Vec<(grasphoi::body::Side, f64)>) {
    let object = run.final_object().unwrap();
    let b = object.aabb().unwrap();
    let size = f64::from((b.max - b.min).length());
    let hands = run.metrics.as_ref().unwrap().after.hands.iter().map(|h| (h.side, h.cpp_percent)).collect();
    (size, hands)
}

fn run_bundle(dir: &Path) -> PipelineRun {
    let bundle = SceneBundle::load(dir).unwrap();
    let model = load_body_model(&bundle).unwrap();
    let config = PipelineConfig::from_overrides(bundle.manifest.config.as_ref()).unwrap();
    run_pipeline(&bundle, &model, &config, StageId::Metrics, |_| {}).unwrap()
}

/// `import` then `run` against `run` on the original: final object size within 1 %, CPP within
/// 1 point. CPP is compared hand by hand: the original's metrics score the hands its ground truth
/// says touch, the import's (no ground truth) the hands the contact stage kept, so the means can
/// be over different hands while each hand's grasp is the same.
fn assert_same_result(original: &Path, imported: &Path) {
    let (a, b) = (outcome(&run_bundle(original)), outcome(&run_bundle(imported)));
    assert!((b.0 / a.0 - 1.0).abs() < 0.01, "object size {} (imported) vs {} (original)", b.0, a.0);
    let mut common = 0;
    for (side, cpp) in &b.1 {
        if let Some((_, original_cpp)) = a.1.iter().find(|(s, _)| s == side) {
            assert!(
                (cpp - original_cpp).abs() < 1.0,
                "{side:?} hand: CPP {cpp} % (imported) vs {original_cpp} % (original)"
            );
            common += 1;
        }
    }
    assert!(common > 0, "no hand scored in both runs: {:?} (imported) vs {:?} (original)", b.1, a.1);
}

fn synth(dir: &Path, options: &SynthOptions) {
    let model = BodyModel::builtin_makehuman().unwrap();
    let scene = generate(&model, options).unwrap();
    grasphoi::synth::write::write_bundle(&scene, &model, dir).unwrap();
}

#[test]
fn import_then_run_gives_the_original_run_on_the_native_fixture() {
    let dir = temp("accept");
    let original = dir.join("original");
    // `synth --object can --seed 1 --noise paper`: the defaults.
    synth(&original, &SynthOptions::default());
    // The fixture was made from this very scene.
    let synthed = SceneBundle::load(&original).unwrap().manifest;
    assert_same_estimates(&synthed, &original_manifest());
    let imported = dir.join("imported");
    import_bundle(&native_spec(&fixture().join("scene"), &imported)).unwrap();
    assert_same_result(&original, &imported);
    std::fs::remove_dir_all(&dir).ok();
}

/// `make.py` in Rust: the native layouts of bundle `b`, written with the `exr` and `ndarray-npy`
/// writers and `np.savetxt`'s text format, into `n`.
fn to_native(b: &SceneBundle, n: &Path) {
    use exr::prelude::*;
    let m = &b.manifest;
    for d in ["moge", "object", "foundationpose/ob_in_cam"] {
        std::fs::create_dir_all(n.join(d)).unwrap();
    }
    std::fs::copy(b.root.join(&m.image), n.join("image.png")).unwrap();
    let depth: Vec<f32> =
        b.depth.values_m.iter().map(|&d| if d.is_finite() && d > 0.0 { d } else { f32::INFINITY }).collect();
    let channel = AnyChannel::new("Y", FlatSamples::F32(depth));
    let size = (b.depth.width as usize, b.depth.height as usize);
    let layer = Layer::new(
        size,
        LayerAttributes::default(),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(vec![channel])),
    );
    Image::from_layer(layer).write().to_file(n.join("moge/depth.exr")).unwrap();
    let c = &m.camera;
    let fov = |side: u32, f: f64| (2.0 * (f64::from(side) / (2.0 * f)).atan()).to_degrees();
    // At full precision, as make.py writes it (MoGe-2 itself rounds to 0.01°, which moves fx by
    // about 1e-4: this comparison of runs is about the import, not about that rounding).
    std::fs::write(
        n.join("moge/fov.json"),
        serde_json::json!({ "fov_x": fov(c.width, c.fx), "fov_y": fov(c.height, c.fy) }).to_string(),
    )
    .unwrap();
    let body = &m.body;
    let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(n.join("body_smplx.npz")).unwrap());
    let row = |v: Vec<f64>| {
        ndarray::Array2::from_shape_vec((1, v.len()), v.iter().map(|&x| x as f32).collect()).unwrap()
    };
    w.add_array("global_orient", &row(body.global_orient.to_vec())).unwrap();
    w.add_array("body_pose", &row(body.body_pose.iter().flatten().copied().collect())).unwrap();
    w.add_array("transl", &row(body.transl.to_vec())).unwrap();
    w.add_array("betas", &ndarray::Array2::<f32>::zeros((1, 10))).unwrap();
    w.finish().unwrap();
    let hands: Vec<_> = m
        .hands
        .iter()
        .map(|h| {
            let kp: Vec<Vec<f64>> = h.keypoints_2d.iter().map(|k| vec![k[0], k[1]]).collect();
            serde_json::json!({
                "hand_bbox": h.bbox,
                "is_right": if h.side == grasphoi::io::manifest::HandSide::Right { 1.0 } else { 0.0 },
                "wilor_preds": {
                    "global_orient": [[h.mano.global_orient]],
                    "hand_pose": [h.mano.hand_pose],
                    "betas": [vec![0.0; 10]],
                    "pred_keypoints_2d": [kp],
                }
            })
        })
        .collect();
    std::fs::write(n.join("wilor.json"), serde_json::to_string(&hands).unwrap()).unwrap();
    std::fs::copy(b.root.join(&m.object.mesh), n.join("object/mesh.obj")).unwrap();
    std::fs::copy(b.root.join(&m.object.mask), n.join("object/mask.png")).unwrap();
    std::fs::copy(b.root.join(m.object.amodal_mask.as_ref().unwrap()), n.join("object/amodal_mask.png"))
        .unwrap();
    let p = m.object.pose_init.as_ref().unwrap();
    let mut text = String::new();
    for (r, t) in p.rotation.iter().zip(p.translation) {
        text += &format!("{:.18e} {:.18e} {:.18e} {:.18e}\n", r[0], r[1], r[2], t);
    }
    text += "0.000000000000000000e+00 0.000000000000000000e+00 0.000000000000000000e+00 1.000000000000000000e+00\n";
    std::fs::write(n.join("foundationpose/ob_in_cam/0000.txt"), text).unwrap();
}

#[test]
fn import_then_run_gives_the_original_run_on_converted_scenes() {
    for (object, seed, hands) in [("mug", 3, HandsChoice::Left), ("bread", 2, HandsChoice::Both)] {
        let dir = temp(&format!("convert-{object}"));
        let original = dir.join("original");
        let options = SynthOptions {
            object: object.into(),
            seed,
            hands,
            noise: NoisePreset::Paper,
            pose_init: true,
            amodal: true,
        };
        synth(&original, &options);
        let bundle = SceneBundle::load(&original).unwrap();
        let native = dir.join("native");
        to_native(&bundle, &native);
        let imported = dir.join("imported");
        // The camera as the original has it: fx from fov.json is the same to 1e-16, and that is
        // enough to move this scene's refined CPP by several points (the pipeline amplifies a
        // one-ulp camera change; the fixture test covers fov.json → fx). This compares the rest
        // of the import.
        let c = &bundle.manifest.camera;
        let spec = ImportSpec {
            camera: Some(grasphoi::import::CameraArg::Intrinsics([c.fx, c.fy, c.cx, c.cy])),
            object_mesh: native.join("object/mesh.obj"),
            object_name: Some(bundle.manifest.object.name.clone()),
            ..native_spec(&native, &imported)
        };
        import_bundle(&spec).unwrap();
        crate::schema::assert_valid_manifest(&imported.join("scene.json"));
        let got = SceneBundle::load(&imported).unwrap().manifest;
        assert_same_estimates(&got, &bundle.manifest);
        assert_same_result(&original, &imported);
        std::fs::remove_dir_all(&dir).ok();
    }
}

/// Nothing at `out` and no temporary folder beside it.
fn assert_nothing_written(out: &Path) {
    assert!(!out.exists(), "{} was written", out.display());
    let parent = out.parent().unwrap();
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    for entry in std::fs::read_dir(parent).unwrap() {
        let entry = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!entry.contains(&format!(".{name}.")), "left behind: {entry}");
    }
}

/// The fixture copied into a writable folder, for bad variants of its files.
fn fixture_copy(tag: &str) -> PathBuf {
    let dir = temp(tag).join("native");
    copy_dir(&fixture().join("scene"), &dir);
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
            let mut perms = std::fs::metadata(&target).unwrap().permissions();
            #[expect(clippy::permissions_set_readonly_false, reason = "the fixture's copy is ours to edit")]
            perms.set_readonly(false);
            std::fs::set_permissions(&target, perms).unwrap();
        }
    }
}

/// The error of importing `spec`, after checking nothing was written.
fn refused(spec: &ImportSpec) -> String {
    let e = import_bundle(spec).unwrap_err();
    assert_nothing_written(&spec.out);
    e.to_string()
}

#[test]
fn bad_inputs_are_one_clear_error_naming_file_and_field_and_nothing_is_written() {
    use ndarray::{Array1, Array2};
    let n = fixture_copy("bad");
    let out = n.parent().unwrap().join("out");
    let spec = native_spec(&n, &out);

    // Body: a missing key, a wrong dtype, a wrong shape.
    let body = n.join("bad_body.npz");
    let npz = |write: &dyn Fn(&mut ndarray_npy::NpzWriter<std::fs::File>)| {
        let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(&body).unwrap());
        write(&mut w);
        w.finish().unwrap();
    };
    npz(&|w| {
        w.add_array("global_orient", &Array2::<f32>::zeros((1, 3))).unwrap();
        w.add_array("body_pose", &Array2::<f32>::zeros((1, 63))).unwrap();
    });
    let bad_body = ImportSpec { body: body.clone(), ..spec.clone() };
    let e = refused(&bad_body);
    assert!(e.contains("bad_body.npz") && e.contains("`transl`") && e.contains("missing"), "{e}");
    npz(&|w| {
        w.add_array("global_orient", &Array2::<i64>::zeros((1, 3))).unwrap();
        w.add_array("body_pose", &Array2::<f32>::zeros((1, 63))).unwrap();
        w.add_array("transl", &Array2::<f32>::zeros((1, 3))).unwrap();
    });
    let e = refused(&bad_body);
    assert!(e.contains("`global_orient`") && e.contains("float32 or float64"), "{e}");
    npz(&|w| {
        w.add_array("global_orient", &Array2::<f32>::zeros((1, 3))).unwrap();
        w.add_array("body_pose", &Array1::<f32>::zeros(60)).unwrap();
        w.add_array("transl", &Array2::<f32>::zeros((1, 3))).unwrap();
    });
    let e = refused(&bad_body);
    assert!(e.contains("`body_pose`") && e.contains("(1,63)") && e.contains("[60]"), "{e}");

    // Hands: a wrong shape and a NaN pose (Python's json writes a bare NaN).
    let wilor = std::fs::read_to_string(n.join("wilor.json")).unwrap();
    let hands = n.join("bad_wilor.json");
    let bad_hands = ImportSpec { hands: hands.clone(), ..spec.clone() };
    let v: serde_json::Value = serde_json::from_str(&wilor).unwrap();
    let mut short = v.clone();
    short[0]["wilor_preds"]["hand_pose"][0].as_array_mut().unwrap().pop();
    std::fs::write(&hands, short.to_string()).unwrap();
    let e = refused(&bad_hands);
    assert!(
        e.contains("bad_wilor.json") && e.contains("[0].wilor_preds.hand_pose") && e.contains("[1, 14, 3]"),
        "{e}"
    );
    let first = v[0]["wilor_preds"]["hand_pose"][0][0][0].to_string();
    std::fs::write(&hands, wilor.replacen(&first, "NaN", 1)).unwrap();
    let e = refused(&bad_hands);
    assert!(e.contains("[0].wilor_preds.hand_pose") && e.contains("finite"), "{e}");
    let mut unnamed = v.clone();
    unnamed[0].as_object_mut().unwrap().remove("is_right");
    std::fs::write(&hands, unnamed.to_string()).unwrap();
    assert!(refused(&bad_hands).contains("[0].is_right"));
    // A pickle that is not plain data is refused, and the message says how to save JSON.
    let evil = n.join("evil.pkl");
    std::fs::write(&evil, b"\x80\x04\x8c\x02os\x94\x8c\x06system\x94\x93\x94.").unwrap();
    let e = refused(&ImportSpec { hands: evil, ..spec.clone() });
    assert!(e.contains("evil.pkl") && e.contains("os.system") && e.contains("json.dump"), "{e}");

    // A PLY with no faces (a point cloud).
    let cloud = n.join("cloud.ply");
    std::fs::write(
        &cloud,
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
         end_header\n0 0 0\n1 0 0\n0 1 0\n",
    )
    .unwrap();
    let e = refused(&ImportSpec { object_mesh: cloud, ..spec.clone() });
    assert!(e.contains("cloud.ply") && e.contains("face"), "{e}");

    // An EXR without a depth channel (RGB, as MoGe-2's points.exr).
    {
        use exr::prelude::*;
        let rgb = n.join("points.exr");
        write_rgb_file(&rgb, 640, 480, |x, y| (x as f32, y as f32, 1.0)).unwrap();
        let e = refused(&ImportSpec { depth: Some(rgb), ..spec.clone() });
        assert!(e.contains("points.exr") && e.contains("no depth channel"), "{e}");
    }

    // A mask of another size than the photo: both sizes named.
    let small = n.join("small_mask.png");
    image::GrayImage::from_pixel(320, 240, image::Luma([255])).save(&small).unwrap();
    let e = refused(&ImportSpec { object_mask: small, ..spec.clone() });
    assert!(e.contains("small_mask.png") && e.contains("320×240") && e.contains("640×480"), "{e}");

    // A FoundationPose matrix that is not rigid.
    let pose = n.join("scaled.txt");
    std::fs::write(&pose, "2 0 0 0\n0 2 0 0\n0 0 2 1\n0 0 0 1\n").unwrap();
    let e = refused(&ImportSpec { object_pose: Some(pose), ..spec.clone() });
    assert!(e.contains("scaled.txt") && e.contains("rotation"), "{e}");

    // The whole import still works from the same folder.
    import_bundle(&spec).unwrap();
    SceneBundle::load(&out).unwrap();
    std::fs::remove_dir_all(n.parent().unwrap()).ok();
}

#[test]
fn the_output_is_a_new_folder_never_an_input_and_replaced_only_with_force() {
    let n = fixture_copy("out");
    let out = n.parent().unwrap().join("bundle");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let spec = native_spec(&n, &out);
    let e = import_bundle(&spec).unwrap_err();
    assert!(matches!(e, ImportError::Output { .. }) && e.to_string().contains("--force"), "{e}");
    assert_eq!(std::fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
    import_bundle(&ImportSpec { force: true, ..spec.clone() }).unwrap();
    assert!(!out.join("notes.txt").exists(), "--force replaces the folder as a whole");
    SceneBundle::load(&out).unwrap();
    // An output that is, or holds, an input is refused even with --force, and the inputs stay.
    for bad in [n.clone(), n.join("moge"), n.join("image.png")] {
        let e = import_bundle(&ImportSpec { out: bad.clone(), force: true, ..spec.clone() }).unwrap_err();
        assert!(e.to_string().contains("input"), "{}: {e}", bad.display());
    }
    assert!(n.join("moge/depth.exr").is_file() && n.join("image.png").is_file());
    std::fs::remove_dir_all(n.parent().unwrap()).ok();
}

#[test]
fn contacts_from_100doh_decide_the_link_and_the_object_box() {
    let n = fixture_copy("contacts");
    let wilor: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(n.join("wilor.json")).unwrap()).unwrap();
    let b: Vec<f64> = wilor[0]["hand_bbox"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let object = [282.0, 221.0, 304.0, 258.0];
    // A portable-object contact (state 3) whose offset points at the first of two objects.
    let centre = [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0];
    let target = [(object[0] + object[2]) / 2.0, (object[1] + object[3]) / 2.0];
    let (dx, dy) = (target[0] - centre[0], target[1] - centre[1]);
    let mag = dx.hypot(dy) / 10000.0;
    let dets = serde_json::json!({
        "hand_dets": [[b[0], b[1], b[2], b[3], 0.99, 3, mag, dx / dx.hypot(dy), dy / dx.hypot(dy), 1]],
        "obj_dets": [[object[0], object[1], object[2], object[3], 0.9], [10, 10, 40, 40, 0.8]],
    });
    let file = n.join("doh.json");
    std::fs::write(&file, dets.to_string()).unwrap();
    let out = n.parent().unwrap().join("bundle");
    let spec = ImportSpec { contacts: Some(file.clone()), ..native_spec(&n, &out) };
    import_bundle(&spec).unwrap();
    let hand = &SceneBundle::load(&out).unwrap().manifest.hands[0];
    assert!(hand.contact);
    assert_eq!(hand.object_box, Some(object));
    // State 0 (no contact) unlinks the hand even though its box overlaps the mask.
    std::fs::write(&file, dets.to_string().replacen("0.99,3,", "0.99,0,", 1)).unwrap();
    let out2 = n.parent().unwrap().join("bundle2");
    import_bundle(&ImportSpec { out: out2.clone(), ..spec }).unwrap();
    let hand = &SceneBundle::load(&out2).unwrap().manifest.hands[0];
    assert!(!hand.contact && hand.object_box.is_none());
    std::fs::remove_dir_all(n.parent().unwrap()).ok();
}

#[test]
fn the_command_prints_its_decisions_as_json_and_fails_cleanly() {
    let f = fixture().join("scene");
    let out = temp("cli").join("bundle");
    let args = |out: &Path| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_grasphoi"));
        c.arg("import").arg("--out").arg(out);
        for (flag, rel) in [
            ("--image", "image.png"),
            ("--moge", "moge"),
            ("--body", "body_smplx.npz"),
            ("--hands", "wilor.json"),
            ("--object-mesh", "object/mesh.ply"),
            ("--object-mask", "object/mask.png"),
            ("--amodal-mask", "object/amodal_mask.png"),
            ("--object-pose", "foundationpose/ob_in_cam/0000.txt"),
        ] {
            c.arg(flag).arg(f.join(rel));
        }
        c
    };
    let o = args(&out).args(["--object-name", "can", "--json"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let decisions = v["decisions"].as_array().unwrap();
    let camera = decisions.iter().find(|d| d["subject"] == "camera").unwrap();
    assert!(camera["decision"].as_str().unwrap().contains("fov.json"), "{camera}");
    assert!(decisions.iter().any(|d| d["subject"] == "hands[0]"));
    SceneBundle::load(&out).unwrap();
    // The camera given explicitly wins over fov.json; an existing bundle is refused.
    let o = args(&out).args(["--cam-k"]).arg(f.join("foundationpose/cam_K.txt")).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("not empty") && err.contains("--force"), "{err}");
    let o =
        args(&out).args(["--cam-k"]).arg(f.join("foundationpose/cam_K.txt")).arg("--force").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("cam_K.txt"));
    std::fs::remove_dir_all(out.parent().unwrap()).ok();
}
