//! Running the stages in order on a loaded bundle, stopping after any stage, with each stage's
//! decision, warnings and wall time recorded for `result.json`.
//!
//! [`run_pipeline`] runs from the start; [`run_stages`] resumes an earlier run from any stage,
//! keeping the outputs before it, with [`Overrides`] replacing what an editor changed (the
//! placed object's pose, the seating depth N). The object's SDF grid is built once per placement
//! and shared by `seat`, `refine` and every re-run that only changes N.

use std::sync::Arc;
use std::time::Instant;

use glam::{Affine3A, Vec2, Vec3};

use super::amodal::{AmodalOutput, amodal_conditioning};
use super::config::PipelineConfig;
use super::contact::{ContactOutput, associate_contacts};
use super::depth::{DepthGauge, apply_gauge, depth_gauge};
use super::evaluate::{MetricsOutput, SceneState, bundle_truth, score_result};
use super::hands::{HandsOutput, assemble_hands};
use super::pairs::{PairsOutput, palmar_pairs};
use super::pose::{PoseOutput, initial_pose};
use super::refine::{RefineHand, RefineInputs, RefineOutput, refine_grasp};
use super::scale::{ScaleOutput, metric_scale};
use super::seat::{SeatOutput, seat_object};
use super::silhouette::{SilhouetteOutput, refine_silhouette};
use super::{StageError, StageId, Warning};
use crate::body::{BodyModel, BodyPose, Joint, Side};
use crate::geometry::{SdfGrid, SdfGridOptions, TriMesh};
use crate::io::SceneBundle;
use crate::io::manifest::{BUILTIN_MAKEHUMAN, HandSide};
use crate::raster::{DepthMap, Mask};

/// What an editor changed, applied when the stages after placement run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Overrides {
    /// Applied to the placed object (after `silhouette`) before contact association:
    /// `object ← edit · object`, camera frame.
    pub object_edit: Option<Affine3A>,
    /// The seating depth N, replacing the grid search's choice.
    pub seat_n: Option<f64>,
}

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
    /// The object in the camera frame as the last stage left it (placed, seated, refined).
    pub object_camera: Option<TriMesh>,
    /// The object as placement left it, with the editor's edit applied: what `contact` … `seat`
    /// see.
    pub placed_object: Option<TriMesh>,
    /// The SDF grid of `placed_object` as built, and the edit it was built for (other rigid
    /// edits reuse it through [`SdfGrid::moved_by`]).
    pub object_sdf: Option<(Arc<SdfGrid>, Option<Affine3A>)>,
    pub contact: Option<ContactOutput>,
    pub pairs: Option<PairsOutput>,
    pub seat: Option<SeatOutput>,
    pub refine: Option<RefineOutput>,
    pub metrics: Option<MetricsOutput>,
    /// The body pose after the last stage that changed it (hands, refine).
    pub body_pose: Option<BodyPose>,
}

impl PipelineRun {
    /// The last stage run, if any.
    pub fn last_stage(&self) -> Option<StageId> {
        self.records.last().map(|r| r.stage)
    }

    /// The record of `stage`, when it ran.
    pub fn record(&self, stage: StageId) -> Option<&StageRecord> {
        self.records.iter().find(|r| r.stage == stage)
    }

    /// Drops every output of `from` and later stages, so they can run again; the object and the
    /// body are put back as the kept stages left them.
    pub fn truncate(&mut self, from: StageId, model: &BodyModel) {
        self.records.retain(|r| r.stage < from);
        let keep = |s: StageId| s < from;
        if !keep(StageId::Metrics) {
            self.metrics = None;
        }
        if !keep(StageId::Refine) {
            self.refine = None;
        }
        if !keep(StageId::Seat) {
            self.seat = None;
        }
        if !keep(StageId::Pairs) {
            self.pairs = None;
        }
        if !keep(StageId::Contact) {
            self.contact = None;
            self.placed_object = None;
        }
        if !keep(StageId::Silhouette) {
            self.silhouette = None;
            self.object_sdf = None;
        }
        if !keep(StageId::Pose) {
            self.pose = None;
            self.object_camera = None;
        }
        if !keep(StageId::Scale) {
            self.scale = None;
            self.sphere_scaled = None;
        }
        if !keep(StageId::Amodal) {
            self.amodal = None;
        }
        if !keep(StageId::Hands) {
            self.hands = None;
        }
        if !keep(StageId::Depth) {
            self.depth = None;
            self.gauged_depth = None;
            self.body_mesh = None;
            self.body_pose = None;
        }
        // The object and body as the kept stages left them.
        self.object_camera = match from {
            s if s <= StageId::Pose => None,
            s if s <= StageId::Contact => self.silhouette_or_pose_object(),
            s if s <= StageId::Seat => self.placed_object.clone(),
            StageId::Refine => self.seat.as_ref().map(|o| o.seated.clone()),
            _ => self.object_camera.take(),
        };
        if from <= StageId::Refine
            && from > StageId::Hands
            && let Some(h) = &self.hands
        {
            if self.body_pose.as_ref() != Some(&h.pose) {
                self.body_mesh = Some(model.pose_mesh(&h.pose));
            }
            self.body_pose = Some(h.pose.clone());
        }
    }

    fn silhouette_or_pose_object(&self) -> Option<TriMesh> {
        let mesh = self.sphere_scaled.as_ref()?;
        match (&self.silhouette, &self.pose) {
            (Some(s), _) => Some(s.place(mesh)),
            (None, Some(p)) => Some(p.place(mesh)),
            _ => None,
        }
    }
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
    progress: impl FnMut(Progress<'_>),
) -> Result<PipelineRun, StageError> {
    let mut run = PipelineRun::default();
    run_stages(bundle, model, config, &mut run, StageId::Depth, to, &Overrides::default(), progress)?;
    Ok(run)
}

/// Runs `from` through `to` on `run`, which must hold the outputs of every stage before `from`
/// (those are kept; `from` and later are replaced). On an error the stages before the failing one
/// keep their new outputs.
#[allow(clippy::too_many_arguments)]
pub fn run_stages(
    bundle: &SceneBundle,
    model: &BodyModel,
    config: &PipelineConfig,
    run: &mut PipelineRun,
    from: StageId,
    to: StageId,
    overrides: &Overrides,
    mut progress: impl FnMut(Progress<'_>),
) -> Result<(), StageError> {
    if let Some(missing) =
        StageId::ALL.into_iter().take_while(|s| *s < from).find(|s| run.record(*s).is_none())
    {
        return Err(StageError {
            stage: from,
            message: format!("cannot start at `{from}`: stage `{missing}` has not run"),
        });
    }
    run.truncate(from, model);
    let camera = bundle.manifest.camera;
    for stage in StageId::ALL.into_iter().filter(|s| (from..=to).contains(s)) {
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
                run.body_pose = Some(pose);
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
                run.body_pose = Some(out.pose.clone());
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
            StageId::Contact => {
                let placed = run.object_camera.clone().ok_or_else(|| StageError {
                    stage,
                    message: "needs a placed object (pose stage)".into(),
                })?;
                let placed = match overrides.object_edit {
                    Some(edit) => placed.transformed(&edit),
                    None => placed,
                };
                let hands = run.hands.as_ref().ok_or_else(|| needs(stage, StageId::Hands))?;
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let out =
                    associate_contacts(&bundle.manifest.hands, hands, amodal, &config.contact, &mut warnings);
                run.object_camera = Some(placed.clone());
                run.placed_object = Some(placed);
                let json = serde_json::to_value(&out).unwrap_or_default();
                run.contact = Some(out);
                json
            }
            StageId::Pairs => {
                let placed = run.placed_object.as_ref().ok_or_else(|| needs(stage, StageId::Contact))?;
                let contacts = run.contact.as_ref().ok_or_else(|| needs(stage, StageId::Contact))?;
                let pose = run.body_pose.as_ref().ok_or_else(|| needs(stage, StageId::Hands))?;
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let out = palmar_pairs(
                    model,
                    pose,
                    &camera,
                    &bundle.object_mask,
                    amodal,
                    placed,
                    contacts,
                    &bundle.manifest.hands,
                    &config.pairs,
                    &mut warnings,
                )?;
                let json = serde_json::to_value(&out).unwrap_or_default();
                run.pairs = Some(out);
                json
            }
            StageId::Seat => {
                let sdf = object_sdf(run, overrides.object_edit, stage)?;
                let placed = run.placed_object.as_ref().ok_or_else(|| needs(stage, StageId::Contact))?;
                let pairs = run.pairs.as_ref().ok_or_else(|| needs(stage, StageId::Pairs))?;
                let pose = run.body_pose.as_ref().ok_or_else(|| needs(stage, StageId::Hands))?;
                let mut out = seat_object(model, pose, placed, &sdf, pairs, &config.seat, &mut warnings)?;
                let searched = out.n;
                if let Some(n) = overrides.seat_n {
                    if !(n.is_finite() && n > 0.0) {
                        return Err(StageError {
                            stage,
                            message: format!("the seating depth N must be > 0, got {n}"),
                        });
                    }
                    out.n = n;
                    out.seated = placed.transformed(&Affine3A::from_scale(Vec3::splat(n as f32)));
                }
                let mut json = serde_json::to_value(&out).unwrap_or_default();
                if overrides.seat_n.is_some() {
                    json["n_searched"] = searched.into();
                    json["n_from_edit"] = true.into();
                }
                run.object_camera = Some(out.seated.clone());
                run.seat = Some(out);
                json
            }
            StageId::Refine => {
                let sdf = object_sdf(run, overrides.object_edit, stage)?;
                let seat = run.seat.as_ref().ok_or_else(|| needs(stage, StageId::Seat))?;
                let pairs = run.pairs.as_ref().ok_or_else(|| needs(stage, StageId::Pairs))?;
                let pose =
                    run.hands.as_ref().map(|h| h.pose.clone()).ok_or_else(|| needs(stage, StageId::Hands))?;
                let mut hands: Vec<RefineHand> =
                    pairs.hands.iter().map(|h| refine_hand(&bundle.manifest.hands[h.entry], h)).collect();
                gate_pairs(&mut hands, model, &pose, &seat.seated, config, &mut warnings);
                let out = refine_grasp(
                    &RefineInputs {
                        model,
                        pose: &pose,
                        camera: &camera,
                        object: &seat.seated,
                        sdf: &sdf,
                        sdf_scale: seat.n,
                        hands: &hands,
                    },
                    &config.refine,
                    &mut warnings,
                )?;
                let s_o = out.object_scale as f32;
                run.object_camera = Some(seat.seated.transformed(&Affine3A::from_scale(Vec3::splat(s_o))));
                run.body_mesh = Some(model.pose_mesh(&out.pose));
                run.body_pose = Some(out.pose.clone());
                let json = serde_json::to_value(&out).unwrap_or_default();
                run.refine = Some(out);
                json
            }
            StageId::Metrics => {
                let truth = bundle_truth(bundle, model)?;
                let seat = run.seat.as_ref().ok_or_else(|| needs(stage, StageId::Seat))?;
                let hands_pose =
                    run.hands.as_ref().map(|h| &h.pose).ok_or_else(|| needs(stage, StageId::Hands))?;
                let final_pose = run.body_pose.as_ref().unwrap_or(hands_pose);
                let final_object = run.object_camera.as_ref().unwrap_or(&seat.seated);
                let contacting: Vec<Side> = run
                    .contact
                    .as_ref()
                    .map(|c| c.contacting().map(|h| h.side).collect())
                    .unwrap_or_default();
                let out = score_result(
                    model,
                    &camera,
                    &bundle.object_mask,
                    &contacting,
                    SceneState { pose: hands_pose, object: &seat.seated },
                    SceneState { pose: final_pose, object: final_object },
                    truth.as_ref(),
                )?;
                let json = serde_json::to_value(&out).unwrap_or_default();
                run.metrics = Some(out);
                json
            }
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
    Ok(())
}

fn needs(stage: StageId, earlier: StageId) -> StageError {
    StageError { stage, message: format!("needs the `{earlier}` stage's output") }
}

/// The SDF grid of the placed object: built on first use, then reused for this and every other
/// rigid edit.
fn object_sdf(
    run: &mut PipelineRun,
    edit: Option<Affine3A>,
    stage: StageId,
) -> Result<Arc<SdfGrid>, StageError> {
    if let Some((grid, built_for)) = &run.object_sdf {
        if *built_for == edit {
            return Ok(grid.clone());
        }
        // An edit is a rigid motion of the placed object (drag, depth drag, rotate), and signed
        // distance does not change under one: the grid is reused through the motion from the
        // edit it was built for to this one (~0.2 ms instead of a ~50 ms rebuild).
        let identity = Affine3A::IDENTITY;
        let motion = edit.unwrap_or(identity) * built_for.unwrap_or(identity).inverse();
        if let Some(moved) = grid.moved_by(&motion) {
            return Ok(Arc::new(moved));
        }
    }
    let placed = run.placed_object.as_ref().ok_or_else(|| needs(stage, StageId::Contact))?;
    let grid = SdfGrid::build(placed, SdfGridOptions::default())
        .map_err(|e| StageError { stage, message: format!("object SDF: {e}") })?;
    let grid = Arc::new(grid);
    run.object_sdf = Some((grid.clone(), edit));
    Ok(grid)
}

/// Leaves out of the contact term the pairs whose hand vertex and object point are farther
/// apart than `refine.pair_gate_mm` (5 mm) after seating; a hand left with fewer than
/// `pairs.min_pairs` takes nearest-surface contact on its palm vertices.
///
/// Not in the paper. Stage 8 pairs every palmar hand vertex whose projection falls on the
/// object, touching or not; on a true grasp (noise `none`) 75–90 % of them hover 5–40 mm off
/// the surface (the palm of a hand around a can, the sides of the fingers). The contact term
/// (weight 3·10⁴) would pull all of them in and drag a correct grasp by 5–25 mm. A pair that far
/// apart after seating is not a contact. Measured on six noise-free synthetic scenes (can,
/// lemon, ball, milk, gelatin box, mug): with the gate at 15 mm the hand joints moved 4–8 mm,
/// at 5 mm 0.9–2.8 mm (the mug, seated 2.4 % short by its handle, 4.6 mm); on the `paper`
/// preset CPP still rises to 90–99 %.
fn gate_pairs(
    hands: &mut [RefineHand],
    model: &BodyModel,
    pose: &BodyPose,
    seated: &TriMesh,
    config: &PipelineConfig,
    warnings: &mut Vec<Warning>,
) {
    let gate = (config.refine.pair_gate_mm * 1e-3) as f32;
    if gate <= 0.0 {
        return;
    }
    let skel = model.forward(pose);
    for h in hands.iter_mut().filter(|h| !h.nearest_surface) {
        let before = h.pairs.len();
        h.pairs.retain(|&(v, o)| {
            (v as usize) < model.num_vertices()
                && o.at(&seated.positions)
                    .is_some_and(|o| (model.posed_vertex(&skel, v as usize) - o).length() <= gate)
        });
        if h.pairs.len() < config.pairs.min_pairs as usize {
            warnings.push(Warning {
                stage: StageId::Refine,
                message: format!(
                    "{} hand: {} of {before} pairs lie within {} mm after seating: nearest-surface contact on the palm instead",
                    h.side.name(),
                    h.pairs.len(),
                    config.refine.pair_gate_mm
                ),
            });
            h.pairs.clear();
            h.nearest_surface = true;
        } else if h.pairs.len() < before {
            warnings.push(Warning {
                stage: StageId::Refine,
                message: format!(
                    "{} hand: {} of {before} pairs are farther apart than {} mm after seating and are left out",
                    h.side.name(),
                    before - h.pairs.len(),
                    config.refine.pair_gate_mm
                ),
            });
        }
    }
}

/// The refinement's view of one paired hand: its bundle keypoints and its fixed pairs.
fn refine_hand(entry: &crate::io::manifest::HandEntry, pairs: &super::pairs::HandPairs) -> RefineHand {
    let mut keypoints = [Vec2::ZERO; 21];
    let mut confidences = [0.0f32; 21];
    for (k, kp) in entry.keypoints_2d.iter().take(21).enumerate() {
        keypoints[k] = Vec2::new(kp[0] as f32, kp[1] as f32);
        confidences[k] = kp[2] as f32;
    }
    RefineHand {
        side: pairs.side,
        keypoints,
        confidences,
        pairs: pairs.pairs.clone(),
        nearest_surface: pairs.nearest_surface,
        palm_vertices: pairs.palm_vertices.clone(),
    }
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
