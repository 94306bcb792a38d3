//! Running the stages in order on a loaded bundle, stopping after any stage, with each stage's
//! decision, warnings and wall time recorded for `result.json`.

use std::time::Instant;

use glam::Vec3;

use super::amodal::{AmodalOutput, amodal_conditioning};
use super::config::PipelineConfig;
use super::depth::{DepthGauge, apply_gauge, depth_gauge};
use super::hands::{HandsOutput, assemble_hands};
use super::pose::{PoseOutput, initial_pose};
use super::scale::{ScaleOutput, metric_scale};
use super::silhouette::{SilhouetteOutput, refine_silhouette};
use super::{StageError, StageId, Warning};
use crate::body::{BodyModel, BodyPose, Joint, Side};
use crate::geometry::TriMesh;
use crate::io::SceneBundle;
use crate::io::manifest::{BUILTIN_MAKEHUMAN, HandSide};
use crate::raster::{DepthMap, Mask};

/// The stages this build runs; later ones arrive with the contact and refinement work.
pub const IMPLEMENTED: [StageId; 6] =
    [StageId::Depth, StageId::Hands, StageId::Amodal, StageId::Scale, StageId::Pose, StageId::Silhouette];

/// What one stage did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StageRecord {
    pub stage: StageId,
    pub seconds: f64,
    pub warnings: Vec<String>,
    /// The stage's decisions (γ, s_sph, pose, IoU, …) as JSON.
    pub output: serde_json::Value,
}

/// What [`run_pipeline`] reports while it runs.
#[derive(Clone, Copy, Debug)]
pub enum Progress<'a> {
    /// The stage is about to run.
    Started(StageId),
    /// The stage finished with this record.
    Finished(&'a StageRecord),
}

/// Every output so far; later stages read earlier ones.
#[derive(Clone, Debug, Default)]
pub struct PipelineRun {
    pub records: Vec<StageRecord>,
    pub depth: Option<DepthGauge>,
    /// γ D.
    pub gauged_depth: Option<DepthMap>,
    pub body_mesh: Option<TriMesh>,
    pub hands: Option<HandsOutput>,
    pub amodal: Option<AmodalOutput>,
    pub scale: Option<ScaleOutput>,
    /// `s_sph V`, the mesh the pose stages place.
    pub sphere_scaled: Option<TriMesh>,
    pub pose: Option<PoseOutput>,
    pub silhouette: Option<SilhouetteOutput>,
    /// The object placed in the camera frame by the last placement stage.
    pub object_camera: Option<TriMesh>,
}

/// Loads the body model a bundle names.
pub fn load_body_model(bundle: &SceneBundle) -> Result<BodyModel, StageError> {
    let err = |message: String| StageError { stage: StageId::Depth, message };
    let name = &bundle.manifest.body.model;
    if name == BUILTIN_MAKEHUMAN {
        return BodyModel::builtin_makehuman().map_err(|e| err(e.to_string()));
    }
    let path = bundle.root.join(name);
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("npz") => BodyModel::load_smplh_npz(&path).map_err(|e| err(e.to_string())),
        Some("glb" | "gltf") => crate::body::load_gltf_skin(&path, &crate::body::makehuman_name_map())
            .map(|(m, _)| m)
            .map_err(|e| err(e.to_string())),
        _ => Err(err(format!("unknown body model {name:?}"))),
    }
}

/// The body estimate of the bundle as a pose of `model`.
pub fn bundle_body_pose(bundle: &SceneBundle, model: &BodyModel) -> BodyPose {
    let b = &bundle.manifest.body;
    let v = |a: [f64; 3]| Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32);
    let body_pose: Vec<Vec3> = b.body_pose.iter().map(|r| v(*r)).collect();
    let betas: Vec<f32> = b.betas.iter().map(|&x| x as f32).collect();
    BodyPose::from_smplh(model, v(b.global_orient), &body_pose, &[], &[], v(b.transl), &betas)
}

/// Runs the stages from the start through `to`.
pub fn run_pipeline(
    bundle: &SceneBundle,
    model: &BodyModel,
    config: &PipelineConfig,
    to: StageId,
    mut progress: impl FnMut(Progress<'_>),
) -> Result<PipelineRun, StageError> {
    if !IMPLEMENTED.contains(&to) {
        return Err(StageError {
            stage: to,
            message: format!(
                "this build runs the stages {} so far; `{to}` arrives with the contact and refinement work",
                IMPLEMENTED.map(StageId::name).join(", ")
            ),
        });
    }
    let mut run = PipelineRun::default();
    let camera = bundle.manifest.camera;
    for stage in StageId::ALL.into_iter().take_while(|s| *s <= to) {
        progress(Progress::Started(stage));
        let start = Instant::now();
        let mut warnings: Vec<Warning> = Vec::new();
        let output = match stage {
            StageId::Depth => {
                let pose = bundle_body_pose(bundle, model);
                let body = model.pose_mesh(&pose);
                let g = depth_gauge(&body, &camera, &bundle.depth)?;
                run.gauged_depth = Some(apply_gauge(&bundle.depth, g.gamma));
                run.body_mesh = Some(body);
                let out = serde_json::to_value(&g).unwrap_or_default();
                run.depth = Some(g);
                out
            }
            StageId::Hands => {
                let pose = bundle_body_pose(bundle, model);
                let out = assemble_hands(
                    model,
                    &pose,
                    &camera,
                    &bundle.manifest.hands,
                    &config.hands,
                    &mut warnings,
                )?;
                run.body_mesh = Some(model.pose_mesh(&out.pose));
                let json = serde_json::to_value(&out.hands).unwrap_or_default();
                run.hands = Some(out);
                json
            }
            StageId::Amodal => {
                let cutout = amodal_cutout(bundle);
                let depth = run.gauged_depth.as_ref().unwrap_or(&bundle.depth);
                let out = amodal_conditioning(
                    &bundle.image,
                    &bundle.object_mask,
                    depth,
                    cutout.as_ref(),
                    &config.amodal,
                    &mut warnings,
                )?;
                let json = serde_json::json!({
                    "z_far_m": out.z_far_m,
                    "grow_px": out.grow_px,
                    "occluder_pixels": out.occluder.count(),
                    "inpaint_pixels": out.inpaint.count(),
                    "amodal_pixels": out.amodal.count(),
                    "from_cutout": out.from_cutout,
                    "crop_box": out.crop_box,
                });
                run.amodal = Some(out);
                json
            }
            StageId::Scale => {
                let depth = run.gauged_depth.as_ref().unwrap_or(&bundle.depth);
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let hand_depth = contacting_wrist_depth(bundle, model, run.hands.as_ref()).map(f64::from);
                let out = metric_scale(
                    &bundle.object_mesh,
                    &camera,
                    depth,
                    &bundle.object_mask,
                    amodal,
                    hand_depth,
                    &config.scale,
                    &mut warnings,
                )?;
                run.sphere_scaled = Some(
                    bundle
                        .object_mesh
                        .transformed(&glam::Affine3A::from_scale(Vec3::splat(out.s_sph as f32))),
                );
                let json = serde_json::to_value(&out).unwrap_or_default();
                run.scale = Some(out);
                json
            }
            StageId::Pose => {
                let mesh = run.sphere_scaled.clone().unwrap_or_else(|| bundle.object_mesh.clone());
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let cloud = run.scale.as_ref().map_or(&[][..], |s| &s.cloud[..]);
                let hand_depth = contacting_wrist_depth(bundle, model, run.hands.as_ref());
                let out = initial_pose(
                    &mesh,
                    &camera,
                    amodal,
                    cloud,
                    bundle.manifest.object.pose_init.as_ref(),
                    hand_depth,
                    config.scale.min_points as usize,
                    &mut warnings,
                )?;
                run.object_camera = Some(out.place(&mesh));
                let json = serde_json::to_value(&out).unwrap_or_default();
                run.pose = Some(out);
                json
            }
            StageId::Silhouette => {
                let mesh = run.sphere_scaled.clone().unwrap_or_else(|| bundle.object_mesh.clone());
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let init = run
                    .pose
                    .clone()
                    .ok_or_else(|| StageError { stage, message: "needs the pose stage".into() })?;
                let out =
                    refine_silhouette(&mesh, &camera, amodal, &init, &config.silhouette, &mut warnings)?;
                run.object_camera = Some(out.place(&mesh));
                let json = serde_json::to_value(&out).unwrap_or_default();
                run.silhouette = Some(out);
                json
            }
            _ => unreachable_stage(stage)?,
        };
        run.records.push(StageRecord {
            stage,
            seconds: start.elapsed().as_secs_f64(),
            warnings: warnings.into_iter().map(|w| w.message).collect(),
            output,
        });
        if let Some(record) = run.records.last() {
            progress(Progress::Finished(record));
        }
    }
    Ok(run)
}

fn unreachable_stage(stage: StageId) -> Result<serde_json::Value, StageError> {
    Err(StageError { stage, message: "not run by this build".into() })
}

fn amodal_cutout(bundle: &SceneBundle) -> Option<Mask> {
    if let Some(m) = &bundle.amodal_mask {
        return Some(m.clone());
    }
    bundle.amodal_image.as_ref().map(|img| Mask {
        width: img.width(),
        height: img.height(),
        data: img.pixels().map(|p| p.0[3] > 127).collect(),
    })
}

/// The camera depth of the first contacting hand's wrist, after hand assembly.
fn contacting_wrist_depth(
    bundle: &SceneBundle,
    model: &BodyModel,
    hands: Option<&HandsOutput>,
) -> Option<f32> {
    let hands = hands?;
    let skel = model.forward(&hands.pose);
    let entry = bundle.manifest.hands.iter().position(|h| h.contact)?;
    let side = match bundle.manifest.hands[entry].side {
        HandSide::Left => Side::Left,
        HandSide::Right => Side::Right,
    };
    Some(skel.joint_position(model.joint(Joint::Wrist(side))).z)
}
