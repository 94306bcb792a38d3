//! Running the stages in order on a loaded bundle, stopping after any stage, with each stage's
//! decision, warnings and wall time recorded for `result.json`.
//!
//! [`run_pipeline`] runs from the start; [`run_stages`] resumes an earlier run from any stage,
//! keeping the outputs before it, with [`Overrides`] replacing what an editor changed (the
//! placed object's pose, the seating depth N). The object's SDF grid is built once per placement
//! and shared by `seat`, `refine` and every re-run that only changes N.

use std::sync::Arc;
use std::time::Instant;

use glam::{Affine3A, Vec3};

use super::amodal::{AmodalOutput, amodal_conditioning};
use super::config::{PipelineConfig, SdfConfig};
use super::contact::{ContactOutput, associate_contacts};
use super::contact_gate::{ClosingEvidence, contact_hands};
use super::depth::{DepthGauge, apply_gauge, depth_gauge};
use super::evaluate::{MetricsCache, MetricsOutput, SceneState, bundle_truth, score_result_cached};
use super::hand_edit::HandEdits;
use super::hands::{HandsOutput, assemble_hands};
use super::pairs::{PairsOutput, palmar_pairs};
use super::pose::{PoseOutput, initial_pose};
use super::refine::{RefineInputs, RefineOutput, refine_grasp_with_progress};
use super::scale::{ScaleOutput, metric_scale};
use super::seat::{SeatInputs, SeatOutput, scaled_about_camera, seat_object};
use super::silhouette::{SilhouetteOutput, refine_silhouette_with_progress};
use super::summary::StageSummary;
use super::{StageError, StageErrorKind, StageId, Warning};
use crate::body::{BodyModel, BodyPose, Joint, Side};
use crate::geometry::{SdfGrid, TriMesh};
use crate::io::SceneBundle;
use crate::io::manifest::BUILTIN_MAKEHUMAN;
use crate::phase::time;
use crate::raster::{DepthMap, Mask};

/// What an editor changed, applied when the stages after placement run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Overrides {
    /// Applied to the placed object (after `silhouette`) before contact association:
    /// `object ← edit · object`, camera frame.
    pub object_edit: Option<Affine3A>,
    /// The seating depth N, replacing the grid search's choice.
    pub seat_n: Option<f64>,
    /// Finger rotations replacing hand assembly's (from `pairs` on) and the joints the
    /// refinement must leave as they start (`refine`).
    pub hands: HandEdits,
}

/// What one stage did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StageRecord {
    pub stage: StageId,
    pub seconds: f64,
    pub warnings: Vec<String>,
    /// The stage's decisions (γ, s_sph, pose, IoU, …) as JSON.
    pub output: serde_json::Value,
    /// Where the stage's time went ([`crate::phase`]), in the order the phases began; what no
    /// phase covers is the rest of `seconds`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub phases: Vec<crate::phase::PhaseTime>,
    /// One line saying what the stage decided ([`StageSummary`]), for the command line.
    #[serde(skip)]
    pub summary: String,
}

/// What [`run_pipeline`] reports while it runs.
#[derive(Clone, Copy, Debug)]
pub enum Progress<'a> {
    /// The stage is about to run.
    Started(StageId),
    /// The stage finished with this record.
    Finished(&'a StageRecord),
    /// A long stage (`silhouette`, `refine`) has done this fraction (0–1] of its iterations.
    Step { stage: StageId, fraction: f64 },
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
    /// The object as placement left it, with the editor's edit applied: what `contact` … `seat`
    /// see.
    pub placed_object: Option<TriMesh>,
    /// The editor's edit applied to `placed_object` (`Overrides::object_edit` of the run that
    /// made it), so the placement can be told as a transform (`pipeline::states`).
    pub placed_edit: Option<Affine3A>,
    /// The SDF grid of `placed_object` as built, and the edit it was built for (other rigid
    /// edits reuse it through [`SdfGrid::moved_by`]).
    pub object_sdf: Option<(Arc<SdfGrid>, Option<Affine3A>)>,
    pub contact: Option<ContactOutput>,
    pub pairs: Option<PairsOutput>,
    pub seat: Option<SeatOutput>,
    pub refine: Option<RefineOutput>,
    pub metrics: Option<MetricsOutput>,
    /// Hand assembly's pose with the editor's finger edits (`Overrides::hands`), set by `pairs`
    /// when there are any: what `pairs`, `seat` and `refine` start from.
    pub edited_pose: Option<BodyPose>,
    /// The body pose after the last stage that changed it (hands, pairs with finger edits, refine).
    pub body_pose: Option<BodyPose>,
    /// What the `metrics` stage derives from the ground truth alone, kept for its re-runs (keyed
    /// by content, so shared by clones of this run and never stale).
    pub metrics_cache: Arc<MetricsCache>,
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
            self.edited_pose = None;
        }
        if !keep(StageId::Contact) {
            self.contact = None;
            self.placed_object = None;
            self.placed_edit = None;
        }
        if !keep(StageId::Silhouette) {
            self.silhouette = None;
            self.object_sdf = None;
        }
        if !keep(StageId::Pose) {
            self.pose = None;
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
        // The body as the kept stages left it.
        if from <= StageId::Refine
            && from > StageId::Hands
            && let Some(h) = &self.hands
        {
            let start = self.edited_pose.as_ref().unwrap_or(&h.pose);
            if self.body_pose.as_ref() != Some(start) {
                self.body_mesh = Some(model.pose_mesh(start));
            }
            self.body_pose = Some(start.clone());
        }
    }

    /// The object in the camera frame after `stage` (which has run): placed (`pose`,
    /// `silhouette`), edited (`contact`, `pairs`), seated (`seat`), refined (`refine` and later);
    /// `None` before `pose`. The one implementation every view of a run uses.
    pub fn object_after(&self, stage: StageId) -> Option<TriMesh> {
        let sphere_scaled = || self.sphere_scaled.as_ref();
        match stage {
            s if s < StageId::Pose => None,
            StageId::Pose => Some(self.pose.as_ref()?.place(sphere_scaled()?)),
            StageId::Silhouette => Some(self.silhouette.as_ref()?.place(sphere_scaled()?)),
            StageId::Contact | StageId::Pairs => self.placed_object.clone(),
            StageId::Seat => self.seat.as_ref().map(|s| s.seated.clone()),
            _ => {
                let seated = &self.seat.as_ref()?.seated;
                let s_o = self.refine.as_ref().map_or(1.0, |r| r.object_scale);
                Some(scaled_about_camera(seated, s_o))
            }
        }
    }

    /// The object as the last stage run left it ([`Self::object_after`] of [`Self::last_stage`]).
    pub fn final_object(&self) -> Option<TriMesh> {
        self.object_after(self.last_stage()?)
    }

    /// The body pose after `stage`: the bundle's estimate, then hand assembly's, then the
    /// refinement's. The one implementation every view of a run uses.
    pub fn body_pose_after(&self, stage: StageId, bundle: &SceneBundle, model: &BodyModel) -> BodyPose {
        if stage >= StageId::Refine
            && let Some(r) = &self.refine
        {
            return r.pose.clone();
        }
        if stage >= StageId::Pairs
            && let Some(e) = &self.edited_pose
        {
            return e.clone();
        }
        if stage >= StageId::Hands
            && let Some(h) = &self.hands
        {
            return h.pose.clone();
        }
        bundle_body_pose(bundle, model)
    }
}

/// Loads the body model a bundle names.
pub fn load_body_model(bundle: &SceneBundle) -> Result<BodyModel, StageError> {
    let err = |e: crate::body::BodyError| StageError::new(StageId::Depth, e);
    let name = &bundle.manifest.body.model;
    if name == BUILTIN_MAKEHUMAN {
        return BodyModel::builtin_makehuman().map_err(err);
    }
    let path = bundle.root.join(name);
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("npz") => BodyModel::load_smplh_npz(&path).map_err(err),
        Some("glb" | "gltf") => crate::body::load_gltf_skin(&path, &crate::body::makehuman_name_map())
            .map(|(m, _)| m)
            .map_err(err),
        _ => Err(StageError::input(StageId::Depth, format!("unknown body model {name:?}"))),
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
        return Err(StageError::new(from, StageErrorKind::NotRun { from, missing }));
    }
    run.truncate(from, model);
    let camera = bundle.manifest.camera;
    for stage in StageId::ALL.into_iter().filter(|s| (from..=to).contains(s)) {
        progress(Progress::Started(stage));
        let start = Instant::now();
        let recording = crate::phase::Recording::start();
        let mut warnings: Vec<Warning> = Vec::new();
        let (output, summary) = match stage {
            StageId::Depth => {
                let pose = bundle_body_pose(bundle, model);
                let body = time("body mesh", || model.pose_mesh(&pose));
                let g = time("depth gauge", || depth_gauge(&body, &camera, &bundle.depth))?;
                run.gauged_depth = Some(apply_gauge(&bundle.depth, g.gamma));
                run.body_mesh = Some(body);
                run.body_pose = Some(pose);
                let json = recorded(&g);
                run.depth = Some(g);
                json
            }
            StageId::Hands => {
                let pose = bundle_body_pose(bundle, model);
                let out = time("assemble hands", || {
                    assemble_hands(
                        model,
                        &pose,
                        &camera,
                        &bundle.manifest.hands,
                        &config.hands,
                        &mut warnings,
                    )
                })?;
                run.body_mesh = Some(time("body mesh", || model.pose_mesh(&out.pose)));
                run.body_pose = Some(out.pose.clone());
                let json = (serde_json::to_value(&out.hands).unwrap_or_default(), out.summary());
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
                let json = (json, out.summary());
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
                let json = recorded(&out);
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
                let json = recorded(&out);
                run.pose = Some(out);
                json
            }
            StageId::Silhouette => {
                let mesh = run.sphere_scaled.clone().unwrap_or_else(|| bundle.object_mesh.clone());
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let init = run.pose.clone().ok_or_else(|| StageError::needs(stage, StageId::Pose))?;
                let out = time("silhouette fit", || {
                    refine_silhouette_with_progress(
                        &mesh,
                        &camera,
                        amodal,
                        &init,
                        &config.silhouette,
                        &mut warnings,
                        &mut |fraction| progress(Progress::Step { stage, fraction }),
                    )
                })?;
                let json = recorded(&out);
                run.silhouette = Some(out);
                json
            }
            StageId::Contact => {
                let placed =
                    run.object_after(StageId::Silhouette).ok_or_else(|| needs(stage, StageId::Pose))?;
                let placed = match overrides.object_edit {
                    Some(edit) => placed.transformed(&edit),
                    None => placed,
                };
                let hands = run.hands.as_ref().ok_or_else(|| needs(stage, StageId::Hands))?;
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let out =
                    associate_contacts(&bundle.manifest.hands, hands, amodal, &config.contact, &mut warnings);
                run.placed_object = Some(placed);
                run.placed_edit = overrides.object_edit;
                let json = recorded(&out);
                run.contact = Some(out);
                json
            }
            StageId::Pairs => {
                if overrides.hands.bends_any() {
                    let hands = run.hands.as_ref().ok_or_else(|| needs(stage, StageId::Hands))?;
                    let edited = overrides.hands.applied(model, &hands.pose);
                    run.body_mesh = Some(time("body mesh", || model.pose_mesh(&edited)));
                    run.body_pose = Some(edited.clone());
                    run.edited_pose = Some(edited);
                }
                let placed = run.placed_object.as_ref().ok_or_else(|| needs(stage, StageId::Contact))?;
                let contacts = run.contact.as_ref().ok_or_else(|| needs(stage, StageId::Contact))?;
                let pose = run.body_pose.as_ref().ok_or_else(|| needs(stage, StageId::Hands))?;
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let out = time("palmar pairs", || {
                    palmar_pairs(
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
                    )
                })?;
                let json = recorded(&out);
                run.pairs = Some(out);
                json
            }
            StageId::Seat => {
                let sdf = time("object sdf", || object_sdf(run, overrides.object_edit, &config.sdf, stage))?;
                let placed = run.placed_object.as_ref().ok_or_else(|| needs(stage, StageId::Contact))?;
                let pairs = run.pairs.as_ref().ok_or_else(|| needs(stage, StageId::Pairs))?;
                let pose = run.body_pose.as_ref().ok_or_else(|| needs(stage, StageId::Hands))?;
                let inputs = SeatInputs { model, pose, object_camera: placed, sdf: &sdf, pairs };
                let out = time("seat search", || {
                    seat_object(&inputs, overrides.seat_n, &config.seat, &mut warnings)
                })?;
                let json = recorded(&out);
                run.seat = Some(out);
                json
            }
            StageId::Refine => {
                let sdf = time("object sdf", || object_sdf(run, overrides.object_edit, &config.sdf, stage))?;
                let seat = run.seat.as_ref().ok_or_else(|| needs(stage, StageId::Seat))?;
                let pairs = run.pairs.as_ref().ok_or_else(|| needs(stage, StageId::Pairs))?;
                let pose = match &run.edited_pose {
                    Some(edited) => edited.clone(),
                    None => run
                        .hands
                        .as_ref()
                        .map(|h| h.pose.clone())
                        .ok_or_else(|| needs(stage, StageId::Hands))?,
                };
                let amodal = run.amodal.as_ref().map_or(&bundle.object_mask, |a| &a.amodal);
                let evidence = ClosingEvidence { amodal, sdf: &sdf, scale: seat.n };
                let hands = time("contact gate", || {
                    contact_hands(
                        &bundle.manifest.hands,
                        pairs,
                        model,
                        &pose,
                        &seat.seated,
                        Some(evidence),
                        config,
                        &mut warnings,
                    )
                });
                let out = time("grasp fit", || {
                    refine_grasp_with_progress(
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
                        overrides.hands.fixed_joints(),
                        &mut warnings,
                        &mut |fraction| progress(Progress::Step { stage, fraction }),
                    )
                })?;
                run.body_mesh = Some(time("body mesh", || model.pose_mesh(&out.pose)));
                run.body_pose = Some(out.pose.clone());
                let json = recorded(&out);
                run.refine = Some(out);
                json
            }
            StageId::Metrics => {
                let truth = time("ground truth", || bundle_truth(bundle, model))?;
                let seat = run.seat.as_ref().ok_or_else(|| needs(stage, StageId::Seat))?;
                let hands_pose =
                    run.hands.as_ref().map(|h| &h.pose).ok_or_else(|| needs(stage, StageId::Hands))?;
                let final_pose = run.body_pose.as_ref().unwrap_or(hands_pose);
                let final_object = run.object_after(StageId::Refine).unwrap_or_else(|| seat.seated.clone());
                // A seated object beyond 5 m or under 5 mm (a fixed N far off, a mesh in the wrong
                // unit) is still scored, the cost bounded by the hand; say so.
                if let Some(extent) = crate::metrics::unit_warning(&final_object) {
                    let name = format!("the seated object (N = {})", seat.n);
                    let message = crate::metrics::extent::unit_warning_message(&name, extent);
                    warnings.push(Warning { stage, message });
                }
                let contacting: Vec<Side> = run
                    .contact
                    .as_ref()
                    .map(|c| c.contacting().map(|h| h.side).collect())
                    .unwrap_or_default();
                let out = time("score", || {
                    score_result_cached(
                        model,
                        &camera,
                        &bundle.object_mask,
                        &contacting,
                        SceneState { pose: hands_pose, object: &seat.seated },
                        SceneState { pose: final_pose, object: &final_object },
                        truth.as_ref(),
                        &run.metrics_cache,
                    )
                })?;
                let json = recorded(&out);
                run.metrics = Some(out);
                json
            }
        };
        let phases = recording.finish();
        run.records.push(StageRecord {
            stage,
            seconds: start.elapsed().as_secs_f64(),
            warnings: warnings.into_iter().map(|w| w.message).collect(),
            output,
            phases,
            summary,
        });
        if let Some(record) = run.records.last() {
            progress(Progress::Finished(record));
        }
    }
    Ok(())
}

/// A stage output as its record keeps it: the JSON of `result.json` and the one-line summary.
fn recorded<T: serde::Serialize + StageSummary>(out: &T) -> (serde_json::Value, String) {
    (serde_json::to_value(out).unwrap_or_default(), out.summary())
}

fn needs(stage: StageId, earlier: StageId) -> StageError {
    StageError::needs(stage, earlier)
}

/// The SDF grid of the placed object: built on first use, then reused for this and every other
/// rigid edit.
fn object_sdf(
    run: &mut PipelineRun,
    edit: Option<Affine3A>,
    options: &SdfConfig,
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
    let grid = SdfGrid::build(placed, options.grid_options())
        .map_err(|e| StageError::mesh(stage, "object SDF", e))?;
    let grid = Arc::new(grid);
    run.object_sdf = Some((grid.clone(), edit));
    Ok(grid)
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
    let side = Side::from(bundle.manifest.hands[entry].side);
    Some(skel.joint_position(model.joint(Joint::Wrist(side))).z)
}
