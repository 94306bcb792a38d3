//! Writing a generated scene as a scene bundle (`docs/scene-bundle.md`) with ground truth.
//!
//! Besides the bundle's own files (`scene.json`, `image.png`, `mask.png`, `depth.npy`,
//! `object.obj`), `gt/` holds what an independent tool needs to score a result: `object.obj`
//! and `hand_{right,left}.obj` (hand regions) in camera space, metres; `object_model.obj` (the
//! true mesh in its own frame, which `ground_truth.object` poses); the true `depth.npy`; the
//! amodal object mask and per-hand masks; and `synth.json` with the seed, the preset, the
//! errors drawn and the true grasp's metrics.

use std::path::{Path, PathBuf};

use glam::{Mat3, Quat, Vec3};

use super::scene::{SynthError, SynthScene, hand_side};
use crate::body::{BodyModel, BodyPose, Joint};
use crate::geometry::save::write_obj;
use crate::io::manifest::{
    BUILTIN_MAKEHUMAN, BodyEntry, FORMAT_V1, GroundTruth, GroundTruthHand, GroundTruthObject, HandEntry,
    ManoEntry, ObjectEntry, RigidPose, SceneManifest,
};
use crate::raster::Mask;

fn rigid(rotation: Quat, translation: Vec3) -> RigidPose {
    let m = Mat3::from_quat(rotation);
    let rows = [m.row(0), m.row(1), m.row(2)].map(|r| r.to_array().map(f64::from));
    RigidPose { rotation: rows, translation: translation.to_array().map(f64::from), scale: 1.0 }
}

fn body_entry(model: &BodyModel, pose: &BodyPose) -> BodyEntry {
    let r = pose.smplh_rotations(model);
    BodyEntry {
        model: BUILTIN_MAKEHUMAN.into(),
        global_orient: pose.get(model, Joint::Pelvis).to_array().map(f64::from),
        body_pose: r[1..22].iter().map(|v| v.to_array().map(f64::from)).collect(),
        betas: Vec::new(),
        transl: pose.translation.to_array().map(f64::from),
    }
}

fn mano(global_orient: Vec3, hand_pose: &[Vec3; 15]) -> ManoEntry {
    ManoEntry {
        global_orient: global_orient.to_array().map(f64::from),
        hand_pose: hand_pose.iter().map(|v| v.to_array().map(f64::from)).collect(),
    }
}

/// The manifest of a generated scene.
pub fn manifest(scene: &SynthScene, model: &BodyModel) -> SceneManifest {
    SceneManifest {
        format: FORMAT_V1.into(),
        image: "image.png".into(),
        camera: scene.camera,
        depth: "depth.npy".into(),
        object: ObjectEntry {
            name: scene.object_name.clone(),
            mesh: "object.obj".into(),
            mask: "mask.png".into(),
            amodal_image: None,
            amodal_mask: scene.object_amodal_estimate.as_ref().map(|_| "amodal_mask.png".into()),
            pose_init: scene.pose_init.map(|(r, t)| rigid(r, t)),
        },
        body: body_entry(model, &scene.body_estimate),
        hands: scene
            .hands
            .iter()
            .map(|h| HandEntry {
                side: hand_side(h.side),
                bbox: h.bbox,
                contact: true,
                object_box: Some(scene.object_box),
                mano: mano(h.est_global_orient, &h.est_hand_pose),
                keypoints_2d: h.est_keypoints.iter().map(|k| [f64::from(k.x), f64::from(k.y), 1.0]).collect(),
            })
            .collect(),
        ground_truth: Some(GroundTruth {
            body: Some(body_entry(model, &scene.body_pose)),
            hands: scene
                .hands
                .iter()
                .map(|h| GroundTruthHand {
                    side: hand_side(h.side),
                    mano: mano(h.true_global_orient, &h.true_hand_pose),
                })
                .collect(),
            object: Some(GroundTruthObject {
                mesh: "gt/object_model.obj".into(),
                pose: rigid(scene.object_rotation, scene.object_translation),
            }),
            contact_hands: scene.hands.iter().map(|h| hand_side(h.side)).collect(),
        }),
        config: None,
    }
}

fn save_mask(mask: &Mask, path: &Path) -> Result<(), String> {
    image::GrayImage::from_raw(
        mask.width,
        mask.height,
        mask.data.iter().map(|&b| if b { 255 } else { 0 }).collect(),
    )
    .ok_or_else(|| "mask size".to_owned())?
    .save(path)
    .map_err(|e| format!("{}: {e}", path.display()))
}

fn save_depth(values: &[f32], w: u32, h: u32, path: &Path) -> Result<(), String> {
    let a = ndarray::Array2::from_shape_vec((h as usize, w as usize), values.to_vec())
        .map_err(|e| e.to_string())?;
    ndarray_npy::write_npy(path, &a).map_err(|e| format!("{}: {e}", path.display()))
}

/// Refuses an output folder that exists and is not empty: nothing is overwritten. Cheap, so a
/// caller checks it before generating a scene.
pub fn check_new_folder(out: &Path) -> Result<(), SynthError> {
    if out.exists() {
        let empty = std::fs::read_dir(out).map(|mut d| d.next().is_none()).unwrap_or(false);
        if !empty {
            return Err(SynthError::Write {
                path: out.to_owned(),
                message: "it exists and is not an empty folder; nothing is overwritten".into(),
            });
        }
    }
    Ok(())
}

/// Writes `scene` as a bundle folder `out`. `out` must not exist or be an empty folder: nothing is
/// overwritten. The bundle is written under a temporary name beside `out` and renamed into place.
pub fn write_bundle(scene: &SynthScene, model: &BodyModel, out: &Path) -> Result<(), SynthError> {
    write_bundle_checked(scene, model, out, |_| Ok(()))
}

/// [`write_bundle`], with `check` run on the finished bundle under its temporary name before it
/// is moved into place. When `check` refuses it, nothing is left behind and the error is
/// [`SynthError::Rejected`] with its reason.
pub fn write_bundle_checked(
    scene: &SynthScene,
    model: &BodyModel,
    out: &Path,
    check: impl FnOnce(&Path) -> Result<(), String>,
) -> Result<(), SynthError> {
    let err = |message: String| SynthError::Write { path: out.to_owned(), message };
    check_new_folder(out)?;
    let name = out.file_name().ok_or_else(|| err("not a folder name".into()))?.to_string_lossy().into_owned();
    let tmp: PathBuf = out.with_file_name(format!(".{name}.partial-{}", std::process::id()));
    let mut rejected = None;
    let write = || -> Result<(), String> {
        let gt = tmp.join("gt");
        std::fs::create_dir_all(&gt).map_err(|e| format!("{}: {e}", gt.display()))?;
        let (w, h) = (scene.camera.width, scene.camera.height);
        scene.image.save(tmp.join("image.png")).map_err(|e| e.to_string())?;
        save_mask(&scene.object_mask, &tmp.join("mask.png"))?;
        save_depth(&scene.depth_estimate.values_m, w, h, &tmp.join("depth.npy"))?;
        let io = |e: std::io::Error| e.to_string();
        write_obj(
            &scene.object_estimate,
            &tmp.join("object.obj"),
            "grasphoi synthetic object estimate: own frame, wrong scale",
        )
        .map_err(io)?;
        write_obj(&scene.object_model, &gt.join("object_model.obj"), "true object mesh, own frame, metres")
            .map_err(io)?;
        write_obj(&scene.object_camera, &gt.join("object.obj"), "true object, camera space, metres")
            .map_err(io)?;
        save_depth(&scene.depth_true.values_m, w, h, &gt.join("depth.npy"))?;
        save_mask(&scene.object_amodal_mask, &gt.join("amodal_mask.png"))?;
        if let Some(estimate) = &scene.object_amodal_estimate {
            save_mask(estimate, &tmp.join("amodal_mask.png"))?;
        }
        for hand in &scene.hands {
            let s = match hand.side {
                crate::body::Side::Right => "right",
                crate::body::Side::Left => "left",
            };
            write_obj(
                &hand.region_mesh,
                &gt.join(format!("hand_{s}.obj")),
                "true hand region, camera space, metres",
            )
            .map_err(io)?;
            save_mask(&hand.mask, &gt.join(format!("hand_{s}_mask.png")))?;
        }
        let info = serde_json::json!({
            "seed": scene.options.seed,
            "object": scene.object_name,
            "noise": scene.options.noise,
            "object_scale_factor": scene.object_scale_factor,
            "depth_bias": scene.depth_bias,
            "noise_levels": scene.options.noise.levels(),
            "true_grasp": scene.hands.iter().map(|h| serde_json::json!({
                "side": hand_side(h.side),
                "cpp_percent": h.contact.cpp_percent,
                "pd_max_mm": h.contact.pd_max_mm,
                "pd_mean_mm": h.contact.pd_mean_mm,
                "iv_cm3": h.iv_cm3,
                "true_keypoints_2d": h.true_keypoints.iter().map(|k| [k.x, k.y]).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
        });
        std::fs::write(
            gt.join("synth.json"),
            serde_json::to_string_pretty(&info).map_err(|e| e.to_string())? + "\n",
        )
        .map_err(io)?;
        let json = serde_json::to_string_pretty(&manifest(scene, model)).map_err(|e| e.to_string())?;
        std::fs::write(tmp.join("scene.json"), json + "\n").map_err(io)?;
        if let Err(reason) = check(&tmp) {
            rejected = Some(reason);
            return Err(String::new());
        }
        if out.exists() {
            std::fs::remove_dir(out).map_err(io)?;
        }
        std::fs::rename(&tmp, out).map_err(|e| format!("cannot move the finished bundle into place: {e}"))
    };
    let written = write();
    if written.is_err() {
        std::fs::remove_dir_all(&tmp).ok();
    }
    match (written, rejected) {
        (_, Some(reason)) => Err(SynthError::Rejected { path: out.to_owned(), reason }),
        (Err(message), None) => Err(err(message)),
        (Ok(()), None) => Ok(()),
    }
}
