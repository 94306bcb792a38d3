//! The scene bundle: the documented example loads verbatim, every validation rule reports its
//! file and field, saving makes a new folder and never overwrites.

use std::path::{Path, PathBuf};

use grasphoi::io::{BundleError, SceneBundle};

use crate::geometry::asset;

/// The JSON block of `docs/scene-bundle.md`'s example, verbatim.
fn documented_example() -> String {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/scene-bundle.md")).unwrap();
    let start = doc.find("```json\n").expect("the doc has a json block") + "```json\n".len();
    let end = start + doc[start..].find("```").unwrap();
    doc[start..end].to_owned()
}

/// A fresh folder holding the documented example and generated files of the right sizes.
pub(crate) struct Fixture {
    pub(crate) dir: PathBuf,
}

impl Fixture {
    pub(crate) fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("grasphoi-bundle-{tag}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("scene.json"), documented_example()).unwrap();
        let (w, h) = (640, 480);
        image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x % 256) as u8, (y % 256) as u8, 90]))
            .save(dir.join("image.png"))
            .unwrap();
        image::GrayImage::from_fn(w, h, |x, y| {
            image::Luma([u8::from((400..450).contains(&x) && (300..350).contains(&y)) * 255])
        })
        .save(dir.join("mask.png"))
        .unwrap();
        Self::write_depth(&dir.join("depth.npy"), w as usize, h as usize, 1.5);
        std::fs::copy(asset("robosuite_objects/lemon.obj"), dir.join("object.obj")).unwrap();
        Self { dir }
    }

    pub(crate) fn write_depth(path: &Path, w: usize, h: usize, value: f32) {
        ndarray_npy::write_npy(path, &ndarray::Array2::<f32>::from_elem((h, w), value)).unwrap();
    }

    pub(crate) fn edit_manifest(&self, edit: impl FnOnce(&mut serde_json::Value)) {
        let path = self.dir.join("scene.json");
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        edit(&mut v);
        std::fs::write(path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }

    /// Loads and expects failure; returns (file, field, problem) of every issue.
    pub(crate) fn issues(&self) -> Vec<(String, String, String)> {
        match SceneBundle::load(&self.dir) {
            Ok(_) => panic!("the bundle should be invalid"),
            Err(e) => {
                let text = e.to_string();
                assert!(text.starts_with("invalid scene bundle"), "{text}");
                e.issues()
                    .iter()
                    .map(|i| {
                        (
                            i.file.file_name().unwrap().to_string_lossy().into_owned(),
                            i.field.clone(),
                            i.problem.clone(),
                        )
                    })
                    .collect()
            }
        }
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

#[test]
fn the_documented_example_loads_verbatim() {
    let f = Fixture::new("doc");
    let b = SceneBundle::load(&f.dir).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(b.manifest.camera.width, 640);
    assert_eq!(b.image.dimensions(), (640, 480));
    assert_eq!(b.object_mask.count(), 50 * 50);
    assert_eq!(b.depth.valid_count(), 640 * 480);
    assert_eq!(b.object_mesh.num_triangles(), 528);
    assert_eq!(b.manifest.hands.len(), 1);
    assert_eq!(b.manifest.hands[0].mano.hand_pose.len(), 15);
    assert!(b.manifest.object.pose_init.is_some());
    // Loading the manifest path itself works too.
    assert!(SceneBundle::load(f.dir.join("scene.json")).is_ok());
}

#[test]
fn every_validation_rule_names_the_file_and_the_field() {
    // Missing file.
    let f = Fixture::new("missing");
    std::fs::remove_file(f.dir.join("mask.png")).unwrap();
    let issues = f.issues();
    assert!(
        issues.iter().any(|(file, field, p)| file == "mask.png"
            && field == "object.mask"
            && p.contains("cannot read")),
        "{issues:?}"
    );

    // Wrong image size.
    let f = Fixture::new("imgsize");
    image::RgbImage::new(320, 240).save(f.dir.join("image.png")).unwrap();
    let issues = f.issues();
    assert!(
        issues
            .iter()
            .any(|(file, field, p)| file == "image.png" && field == "image" && p.contains("320×240")),
        "{issues:?}"
    );

    // Mask not matching the image.
    let f = Fixture::new("masksize");
    image::GrayImage::new(640, 479).save(f.dir.join("mask.png")).unwrap();
    let issues = f.issues();
    assert!(
        issues
            .iter()
            .any(|(file, field, p)| file == "mask.png" && field == "object.mask" && p.contains("640×479")),
        "{issues:?}"
    );

    // Depth of the wrong shape, and depth with no valid pixel.
    let f = Fixture::new("depthshape");
    Fixture::write_depth(&f.dir.join("depth.npy"), 480, 640, 1.0);
    let issues = f.issues();
    assert!(
        issues
            .iter()
            .any(|(file, field, p)| file == "depth.npy" && field == "depth" && p.contains("480×640")),
        "{issues:?}"
    );
    let f = Fixture::new("depthzero");
    Fixture::write_depth(&f.dir.join("depth.npy"), 640, 480, 0.0);
    assert!(f.issues().iter().any(|(_, field, p)| field == "depth" && p.contains("no valid depth")));

    // NaN in a pose, as Python's json writes it.
    let f = Fixture::new("nan");
    let text = std::fs::read_to_string(f.dir.join("scene.json")).unwrap();
    std::fs::write(
        f.dir.join("scene.json"),
        text.replacen("\"global_orient\": [3.14159, 0.0, 0.0]", "\"global_orient\": [NaN, 0.0, 0.0]", 1),
    )
    .unwrap();
    let issues = f.issues();
    assert!(
        issues.iter().any(|(file, field, p)| file == "scene.json"
            && field == "body.global_orient[0]"
            && p.contains("finite")),
        "{issues:?}"
    );

    // Unknown body model, non-finite camera, wrong pose lengths, a bad box, a bad rotation: all at once.
    let f = Fixture::new("many");
    f.edit_manifest(|v| {
        v["body"]["model"] = "smplx:neutral".into();
        v["camera"]["fx"] = (-600.0).into();
        v["hands"][0]["mano"]["hand_pose"].as_array_mut().unwrap().pop();
        v["hands"][0]["box"] = serde_json::json!([460, 280, 380, 360]);
        v["object"]["pose_init"]["rotation"] = serde_json::json!([[2, 0, 0], [0, 1, 0], [0, 0, 1]]);
    });
    let issues = f.issues();
    let has = |field: &str, text: &str| issues.iter().any(|(_, f, p)| f == field && p.contains(text));
    assert!(has("body.model", "unknown body model"), "{issues:?}");
    assert!(has("camera.fx", "focal length"), "{issues:?}");
    assert!(has("hands[0].mano.hand_pose", "needs 15"), "{issues:?}");
    assert!(has("hands[0].box", "x0 < x1"), "{issues:?}");
    assert!(has("object.pose_init.rotation", "rotation matrix"), "{issues:?}");

    // A body model file that is named but missing; a broken object mesh.
    let f = Fixture::new("files");
    f.edit_manifest(|v| v["body"]["model"] = "smplh_male.npz".into());
    std::fs::write(f.dir.join("object.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    let issues = f.issues();
    assert!(
        issues.iter().any(|(file, field, _)| file == "smplh_male.npz" && field == "body.model"),
        "{issues:?}"
    );
    assert!(
        issues.iter().any(|(file, field, _)| file == "object.obj" && field == "object.mesh"),
        "{issues:?}"
    );

    // Malformed JSON and a missing field.
    let f = Fixture::new("json");
    f.edit_manifest(|v| {
        v.as_object_mut().unwrap().remove("camera");
    });
    let issues = f.issues();
    assert!(issues.iter().any(|(file, _, p)| file == "scene.json" && p.contains("camera")), "{issues:?}");
    std::fs::write(f.dir.join("scene.json"), "{ \"format\": ").unwrap();
    assert!(f.issues().iter().any(|(file, _, p)| file == "scene.json" && p.contains("invalid manifest")));
    let missing = SceneBundle::load(f.dir.join("nope"));
    assert!(matches!(missing, Err(BundleError::Invalid(_))));
}

#[test]
fn saving_makes_a_new_folder_and_never_overwrites() {
    let f = Fixture::new("save");
    let b = SceneBundle::load(&f.dir).unwrap();
    let out = f.dir.join("copy");
    b.save_as(&out).unwrap();
    let again = SceneBundle::load(&out).unwrap();
    assert_eq!(again.manifest, b.manifest);
    assert_eq!(again.depth, b.depth);
    // Saving onto an existing folder (the input itself included) is refused, and leaves it as it was.
    let before = std::fs::read(f.dir.join("scene.json")).unwrap();
    let err = b.save_as(&f.dir).unwrap_err();
    assert!(err.to_string().contains("already exists"), "{err}");
    assert!(b.save_as(&out).is_err());
    assert_eq!(std::fs::read(f.dir.join("scene.json")).unwrap(), before);
    // No temporary folder is left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&f.dir)
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty());
}
