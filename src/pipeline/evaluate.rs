//! Stage 11, metrics of the result (paper "Evaluation Protocol", supplement "Hand and Contact
//! Metrics"; SPEC §6).
//!
//! The hand–object metrics are taken over the contacting hands: those the bundle's ground truth
//! marks as contacting when it has one (the paper scores the annotated contacting hands), else
//! the hands the `contact` stage kept. For each: IV (cm³, wrist-capped hand region against the
//! object on the 5 mm grid) and its obman variant, PD (mm, mean and max depth of penetrating
//! hand-region vertices), CPP (%) and the sample contact flag. They are scored twice, on the
//! seated input of the refinement and on its result, so the effect of `refine` is visible.
//!
//! The visible-object 2D IoU compares the object's visible projection (body and hands in front
//! occlude it, rasterized exactly) with S_vis. With ground truth: projected-hand coverage
//! `|P_h ∩ S_h| / |S_h|` against the true hand region's silhouette (object occlusion not
//! subtracted), body MPJPE (22 body joints, pelvis-relative), hand PA-MPJPE (wrist and 15 finger
//! joints after similarity alignment, before and after refinement), and the object's shape
//! scores: raw sCD / sF-score at 5 cm after centring both scenes on their own pelvis, and the
//! diameter-normalised variant at 0.05 D (10k seeded surface samples each).

use glam::Vec3;

use super::StageError;
use crate::body::layout::{NUM_BODY_JOINTS, NUM_HAND_JOINTS};
use crate::body::{BodyModel, BodyPose, Joint, Side};
use crate::camera::CameraIntrinsics;
use crate::geometry::TriMesh;
use crate::geometry::sample::sample_surface_points;
use crate::io::SceneBundle;
use crate::metrics::contact::{SignedDistanceToMesh, contact_metrics};
use crate::metrics::shape::{SAMPLES, SEED_PREDICTED, SEED_TRUTH, TrueShape};
use crate::metrics::volume::{
    CappedWinding, VOXEL_PITCH_M, intersection_volume_cm3_with, intersection_volume_obman_cm3_with,
};
use crate::metrics::{MetricsError, mask_iou, mpjpe, pa_mpjpe};
use crate::raster::Mask;
use crate::synth::raster::{RasterMesh, RasterScene, full_mask, visible_mask};

/// Threshold of the raw object F-score (paper: 5 cm).
pub const RAW_FSCORE_THRESHOLD_M: f64 = 0.05;

/// The ground truth a bundle carries, posed in the camera frame.
#[derive(Clone, Debug)]
pub struct Truth {
    /// The true body with the true MANO hands applied.
    pub pose: BodyPose,
    /// The true object in camera space, when the bundle has it.
    pub object: Option<TriMesh>,
    /// The hands annotated as contacting.
    pub contact_hands: Vec<Side>,
}

/// The bundle's ground truth, when it has a body (the object is optional). An unreadable true
/// object mesh is an error naming the file.
pub fn bundle_truth(bundle: &SceneBundle, model: &BodyModel) -> Result<Option<Truth>, StageError> {
    let Some(gt) = &bundle.manifest.ground_truth else { return Ok(None) };
    let Some(body) = &gt.body else { return Ok(None) };
    let err = |message: String| StageError::input(super::StageId::Metrics, message);
    let v = |a: [f64; 3]| Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32);
    let body_pose: Vec<Vec3> = body.body_pose.iter().map(|r| v(*r)).collect();
    let betas: Vec<f32> = body.betas.iter().map(|&x| x as f32).collect();
    let mut pose =
        BodyPose::from_smplh(model, v(body.global_orient), &body_pose, &[], &[], v(body.transl), &betas);
    for h in &gt.hands {
        if h.mano.hand_pose.len() != NUM_HAND_JOINTS {
            return Err(err(format!(
                "ground_truth.hands: {} MANO finger rotations, expected {}",
                h.mano.hand_pose.len(),
                NUM_HAND_JOINTS
            )));
        }
        let fingers: [Vec3; NUM_HAND_JOINTS] = std::array::from_fn(|i| v(h.mano.hand_pose[i]));
        model.apply_mano(&mut pose, Side::from(h.side), v(h.mano.global_orient), &fingers);
    }
    let object = match &gt.object {
        None => None,
        Some(o) => {
            let path = bundle.root.join(&o.mesh);
            let mesh = crate::geometry::load_mesh(&path, crate::geometry::LoadOptions::default())
                .map_err(|e| StageError::new(super::StageId::Metrics, e))?;
            Some(o.pose.place(&mesh))
        }
    };
    Ok(Some(Truth { pose, object, contact_hands: gt.contact_hands.iter().map(|&s| Side::from(s)).collect() }))
}

/// Hand–object metrics of one hand region.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct HandScore {
    pub side: Side,
    pub iv_cm3: f64,
    pub iv_obman_cm3: f64,
    pub pd_mean_mm: f64,
    pub pd_max_mm: f64,
    pub cpp_percent: f64,
    /// Any hand vertex inside or within 5 mm.
    pub contact: bool,
    /// Hand PA-MPJPE (wrist + 15 finger joints), mm, with ground truth.
    pub pa_mpjpe_mm: Option<f64>,
    /// Projected-hand coverage against the true hand silhouette, with ground truth.
    pub coverage: Option<f64>,
}

/// The metrics of one state of the scene (before or after refinement).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StateScore {
    pub hands: Vec<HandScore>,
    /// Means over the scored hands (0 when there are none).
    pub iv_cm3: f64,
    pub pd_mean_mm: f64,
    pub cpp_percent: f64,
}

/// Object shape scores against ground truth.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ObjectScore {
    /// Pelvis-centred raw scores: Chamfer (cm) and F-score at 5 cm.
    pub scd_raw_cm: f64,
    pub sf_raw: f64,
    /// Diameter-normalised scores: Chamfer (in diameters) and F-score at 0.05 D.
    pub scd_norm: f64,
    pub sf_norm: f64,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct MetricsOutput {
    /// Which hands were scored and why.
    pub scored_hands: Vec<Side>,
    pub hands_from_ground_truth: bool,
    /// The seated input of the refinement.
    pub before: StateScore,
    /// The result.
    pub after: StateScore,
    /// Visible-object 2D IoU of the result with S_vis.
    pub visible_iou: f64,
    /// Body MPJPE (mm, 22 body joints, pelvis-relative), with ground truth.
    pub body_mpjpe_mm: Option<f64>,
    pub object: Option<ObjectScore>,
}

/// One scored state: the body pose and the object in camera space.
#[derive(Clone, Copy, Debug)]
pub struct SceneState<'a> {
    pub pose: &'a BodyPose,
    pub object: &'a TriMesh,
}

/// What the metrics stage derives from the ground truth alone, kept between its runs: the true
/// hand regions' silhouettes and the true object's shape-score trees ([`TrueShape`]). The editor
/// re-runs the stage on every edit and the truth does not change, so a re-run skips them.
///
/// Entries are keyed by everything they are computed from, compared to the bit (the camera, the
/// true hand region's mesh; the true object's mesh and the true pelvis), so a cache shared by any
/// runs gives the numbers a fresh computation gives; it keeps the last few entries.
#[derive(Default)]
pub struct MetricsCache {
    inner: std::sync::Mutex<CacheEntries>,
}

#[derive(Default)]
struct CacheEntries {
    silhouettes: Vec<(CameraIntrinsics, TriMesh, std::sync::Arc<Mask>)>,
    shapes: Vec<(TriMesh, Vec3, std::sync::Arc<TrueShape>)>,
}

/// Entries of each kind kept (both hands, and an older truth).
const CACHE_ENTRIES: usize = 4;

impl std::fmt::Debug for MetricsCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (s, o) = self.inner.lock().map_or((0, 0), |e| (e.silhouettes.len(), e.shapes.len()));
        f.debug_struct("MetricsCache").field("silhouettes", &s).field("shapes", &o).finish()
    }
}

fn same_points(a: &[Vec3], b: &[Vec3]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| p.to_array().map(f32::to_bits) == q.to_array().map(f32::to_bits))
}

fn same_mesh(a: &TriMesh, b: &TriMesh) -> bool {
    a.triangles == b.triangles && same_points(&a.positions, &b.positions)
}

fn same_camera(a: &CameraIntrinsics, b: &CameraIntrinsics) -> bool {
    [a.fx, a.fy, a.cx, a.cy].map(f64::to_bits) == [b.fx, b.fy, b.cx, b.cy].map(f64::to_bits)
        && (a.width, a.height) == (b.width, b.height)
}

/// Keeps the newest `CACHE_ENTRIES` entries.
fn remember<T>(entries: &mut Vec<T>, entry: T) {
    if entries.len() >= CACHE_ENTRIES {
        entries.remove(0);
    }
    entries.push(entry);
}

impl MetricsCache {
    /// The silhouette of `region` (a true hand region) seen by `camera`.
    fn silhouette(&self, region: &TriMesh, camera: &CameraIntrinsics) -> std::sync::Arc<Mask> {
        let found = self.inner.lock().ok().and_then(|e| {
            e.silhouettes
                .iter()
                .find(|(c, r, _)| same_camera(c, camera) && same_mesh(r, region))
                .map(|(_, _, m)| m.clone())
        });
        found.unwrap_or_else(|| {
            let mask = std::sync::Arc::new(mesh_silhouette(region.clone(), camera));
            if let Ok(mut e) = self.inner.lock() {
                remember(&mut e.silhouettes, (*camera, region.clone(), mask.clone()));
            }
            mask
        })
    }

    /// The shape-score trees of `object` (the true object) about `origin` (the true pelvis).
    fn true_shape(&self, object: &TriMesh, origin: Vec3) -> std::sync::Arc<TrueShape> {
        let found = self.inner.lock().ok().and_then(|e| {
            e.shapes
                .iter()
                .find(|(m, o, _)| same_points(&[*o], &[origin]) && same_mesh(m, object))
                .map(|(_, _, s)| s.clone())
        });
        found.unwrap_or_else(|| {
            let samples = sample_surface_points(object, SAMPLES, SEED_TRUTH);
            let shape = std::sync::Arc::new(TrueShape::new(&samples, origin));
            if let Ok(mut e) = self.inner.lock() {
                remember(&mut e.shapes, (object.clone(), origin, shape.clone()));
            }
            shape
        })
    }
}

/// Stage 11 on the seated input (`before`) and the refined result (`after`).
pub fn score_result(
    model: &BodyModel,
    camera: &CameraIntrinsics,
    s_vis: &Mask,
    contacting: &[Side],
    before: SceneState<'_>,
    after: SceneState<'_>,
    truth: Option<&Truth>,
) -> Result<MetricsOutput, StageError> {
    score_result_cached(model, camera, s_vis, contacting, before, after, truth, &MetricsCache::default())
}

/// [`score_result`] with what it derives from the truth kept in `cache` (see [`MetricsCache`]):
/// the same output to the bit, cache full or empty.
///
/// Parallel: the two states are scored on two threads, then the visible-object IoU with the raw
/// shape scores on one and the normalised shape scores on the other.
#[allow(clippy::too_many_arguments)]
pub fn score_result_cached(
    model: &BodyModel,
    camera: &CameraIntrinsics,
    s_vis: &Mask,
    contacting: &[Side],
    before: SceneState<'_>,
    after: SceneState<'_>,
    truth: Option<&Truth>,
    cache: &MetricsCache,
) -> Result<MetricsOutput, StageError> {
    let err = |message: String| StageError::input(super::StageId::Metrics, message);
    let metric_err = |e: MetricsError| StageError::new(super::StageId::Metrics, e);
    let (scored, from_truth) = match truth {
        Some(t) if !t.contact_hands.is_empty() => (t.contact_hands.clone(), true),
        _ => (contacting.to_vec(), false),
    };
    let truth_skel = truth.map(|t| model.forward(&t.pose));
    let truth_silhouettes: Vec<Option<std::sync::Arc<Mask>>> = match truth {
        Some(t) => {
            let true_body = model.pose_mesh(&t.pose);
            scored
                .iter()
                .map(|&side| Some(cache.silhouette(&true_body.submesh(&model.hand_region(side)), camera)))
                .collect()
        }
        None => vec![None; scored.len()],
    };
    // One state: its body skinned once serves its hand regions and its silhouettes (and, after,
    // the visible-object IoU).
    let score_state = |state: SceneState<'_>| -> Result<(StateScore, TriMesh), StageError> {
        let body = model.pose_mesh(state.pose);
        let sdf = SignedDistanceToMesh::new(state.object)
            .map_err(|e| StageError::mesh(super::StageId::Metrics, "object mesh", e))?;
        let skel = model.forward(state.pose);
        let mut hands = Vec::new();
        for (k, &side) in scored.iter().enumerate() {
            let region = body.submesh(&model.hand_region(side));
            // The hand's and the object's inside tests, built once for both IVs (and the SDF's
            // sign).
            let region_wn = CappedWinding::new(&region);
            let c = contact_metrics(&region.positions, &sdf);
            let pa_mpjpe_mm = truth_skel.as_ref().and_then(|ts| {
                let joints = hand_joints(model, side);
                let p: Vec<Vec3> = joints.iter().map(|&j| skel.joint_position(j)).collect();
                let t: Vec<Vec3> = joints.iter().map(|&j| ts.joint_position(j)).collect();
                pa_mpjpe(&p, &t).map(|m| 1e3 * m)
            });
            let iv_cm3 = intersection_volume_cm3_with(
                &region,
                state.object,
                &region_wn,
                sdf.capped_winding(),
                VOXEL_PITCH_M,
            )
            .map_err(metric_err)?;
            let iv_obman_cm3 =
                intersection_volume_obman_cm3_with(&region, state.object, &region_wn, VOXEL_PITCH_M)
                    .map_err(metric_err)?;
            let coverage = truth_silhouettes[k].as_ref().and_then(|reference| {
                let projected = mesh_silhouette(region, camera);
                crate::metrics::projected_coverage(&projected, reference).ok().flatten()
            });
            hands.push(HandScore {
                side,
                iv_cm3,
                iv_obman_cm3,
                pd_mean_mm: c.pd_mean_mm,
                pd_max_mm: c.pd_max_mm,
                cpp_percent: c.cpp_percent,
                contact: c.contact,
                pa_mpjpe_mm,
                coverage,
            });
        }
        let mean = |f: fn(&HandScore) -> f64| {
            if hands.is_empty() { 0.0 } else { hands.iter().map(f).sum::<f64>() / hands.len() as f64 }
        };
        let score = StateScore {
            iv_cm3: mean(|h| h.iv_cm3),
            pd_mean_mm: mean(|h| h.pd_mean_mm),
            cpp_percent: mean(|h| h.cpp_percent),
            hands,
        };
        Ok((score, body))
    };
    // The two states on two threads.
    let (before_score, after_score) = std::thread::scope(|scope| {
        let before_thread = scope.spawn(|| score_state(before));
        let after_score = score_state(after);
        let before_score =
            before_thread.join().unwrap_or_else(|_| Err(err("scoring the seated input failed".into())));
        (before_score, after_score)
    });
    let ((before_score, _), (after_score, after_body)) = (before_score?, after_score?);

    // Visible-object IoU: the object where nothing of the body is in front of it.
    let visible_iou = move || -> Result<f64, StageError> {
        const BODY: u16 = 1;
        const OBJECT: u16 = 2;
        let visible = visible_mask(
            &RasterScene::new(*camera)
                .with_mesh(RasterMesh::uniform(after_body, Vec3::ONE, BODY))
                .with_mesh(RasterMesh::uniform(after.object.clone(), Vec3::ONE, OBJECT)),
            OBJECT,
        );
        mask_iou(&visible, s_vis).map_err(|e| StageError::new(super::StageId::Metrics, e))
    };
    let skel = model.forward(after.pose);
    let pelvis = model.joint(Joint::Pelvis);
    let body_mpjpe_mm = truth_skel.as_ref().and_then(|ts| {
        let body_joints: Vec<usize> = Joint::all().take(NUM_BODY_JOINTS).map(|j| model.joint(j)).collect();
        let p: Vec<Vec3> = body_joints.iter().map(|&j| skel.joint_position(j)).collect();
        let t: Vec<Vec3> = body_joints.iter().map(|&j| ts.joint_position(j)).collect();
        mpjpe(&p, &t, Some(0)).map(|m| 1e3 * m)
    });
    let (visible_iou, object) = match (truth, &truth_skel) {
        (Some(Truth { object: Some(true_object), .. }), Some(ts)) => {
            let true_shape = cache.true_shape(true_object, ts.joint_position(pelvis));
            let predicted = sample_surface_points(after.object, SAMPLES, SEED_PREDICTED);
            // The IoU on a thread of its own beside the raw shape scores; the normalised ones on
            // a second (`TrueShape::scores`).
            let (visible_iou, (raw, norm)) = std::thread::scope(|scope| {
                let iou_thread = scope.spawn(visible_iou);
                let scores =
                    true_shape.scores(&predicted, skel.joint_position(pelvis), RAW_FSCORE_THRESHOLD_M);
                (
                    iou_thread.join().unwrap_or_else(|_| Err(err("the visible-object raster failed".into()))),
                    scores,
                )
            });
            let object = match (raw, norm) {
                (Ok(r), Ok(n)) => Ok(Some(ObjectScore {
                    scd_raw_cm: 100.0 * r.chamfer,
                    sf_raw: r.fscore,
                    scd_norm: n.chamfer,
                    sf_norm: n.fscore,
                })),
                // A mesh without area or extent to compare has no shape scores; coordinates
                // out of range are an error, never a number.
                (Err(e @ MetricsError::OutOfRange { .. }), _)
                | (_, Err(e @ MetricsError::OutOfRange { .. })) => Err(metric_err(e)),
                _ => Ok(None),
            };
            (visible_iou, object)
        }
        _ => (visible_iou(), Ok(None)),
    };
    let (visible_iou, object) = (visible_iou?, object?);
    Ok(MetricsOutput {
        scored_hands: scored,
        hands_from_ground_truth: from_truth,
        before: before_score,
        after: after_score,
        visible_iou,
        body_mpjpe_mm,
        object,
    })
}

/// Model indices of the wrist and the 15 finger joints of `side`.
fn hand_joints(model: &BodyModel, side: Side) -> Vec<usize> {
    std::iter::once(Joint::Wrist(side)).chain(Joint::hand(side)).map(|j| model.joint(j)).collect()
}

/// The silhouette of `mesh` alone (nothing occludes it).
fn mesh_silhouette(mesh: TriMesh, camera: &CameraIntrinsics) -> Mask {
    full_mask(&RasterScene::new(*camera).with_mesh(RasterMesh::uniform(mesh, Vec3::ONE, 1)), 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::scene::{SynthOptions, generate};

    /// The cache of what is derived from the truth gives the fresh numbers to the bit: filled,
    /// reused, for a moved object, and for another truth (another object and hand pose) beside
    /// the first's entries.
    #[test]
    fn the_metrics_cache_gives_the_fresh_scores() {
        let model = BodyModel::builtin_makehuman().unwrap();
        let s = generate(&model, &SynthOptions::default()).unwrap();
        let truth = Truth {
            pose: s.body_pose.clone(),
            object: Some(s.object_camera.clone()),
            contact_hands: s.hands.iter().map(|h| h.side).collect(),
        };
        let state = SceneState { pose: &s.body_pose, object: &s.object_camera };
        let moved = s.object_camera.translated(Vec3::new(0.004, -0.002, 0.003));
        let after = SceneState { pose: &s.body_pose, object: &moved };
        let cache = MetricsCache::default();
        let score = |after: SceneState<'_>, truth: &Truth, cache: Option<&MetricsCache>| {
            let args = (&model, &s.camera, &s.object_mask, &[][..], state, after, Some(truth));
            match cache {
                Some(c) => score_result_cached(args.0, args.1, args.2, args.3, args.4, args.5, args.6, c),
                None => score_result(args.0, args.1, args.2, args.3, args.4, args.5, args.6),
            }
            .unwrap()
        };
        let fresh = score(after, &truth, None);
        assert_eq!(score(after, &truth, Some(&cache)), fresh, "filling the cache");
        assert_eq!(score(after, &truth, Some(&cache)), fresh, "reusing it");
        let fresh_state = score(state, &truth, None);
        assert_ne!(fresh_state, fresh);
        assert_eq!(score(state, &truth, Some(&cache)), fresh_state, "the object moved back");
        // Another truth: another object (the moved one, scaled) and a posed hand of the other
        // side; both are new entries beside the first truth's.
        let mut other_pose = s.body_pose.clone();
        for r in other_pose.rotations.iter_mut().skip(20) {
            *r += Vec3::new(0.05, -0.03, 0.02);
        }
        let other = Truth {
            pose: other_pose,
            object: Some(crate::pipeline::seat::scaled_about_camera(&moved, 1.05)),
            contact_hands: vec![Side::Left, Side::Right],
        };
        let fresh_other = score(after, &other, None);
        assert_ne!(fresh_other.object, fresh.object);
        assert_eq!(score(after, &other, Some(&cache)), fresh_other, "another truth");
        assert_eq!(score(after, &truth, Some(&cache)), fresh, "the first truth again");
    }

    /// The true grasp of a synthetic scene scores like the generator says, with zero pose errors
    /// against itself; a hand pushed into the object scores worse.
    #[test]
    fn the_true_grasp_scores_perfectly_against_itself() {
        let model = BodyModel::builtin_makehuman().unwrap();
        let s = generate(
            &model,
            &SynthOptions { noise: crate::synth::noise::NoisePreset::None, ..Default::default() },
        )
        .unwrap();
        let truth = Truth {
            pose: s.body_pose.clone(),
            object: Some(s.object_camera.clone()),
            contact_hands: s.hands.iter().map(|h| h.side).collect(),
        };
        let state = SceneState { pose: &s.body_pose, object: &s.object_camera };
        let out = score_result(&model, &s.camera, &s.object_mask, &[], state, state, Some(&truth)).unwrap();
        assert!(out.hands_from_ground_truth);
        assert_eq!(out.scored_hands, vec![Side::Right]);
        let h = &out.after.hands[0];
        let generated = &s.hands[0].contact;
        assert!(
            (h.cpp_percent - generated.cpp_percent).abs() < 1e-9,
            "{} vs {}",
            h.cpp_percent,
            generated.cpp_percent
        );
        assert!((h.iv_cm3 - s.hands[0].iv_cm3).abs() < 1e-9);
        assert!(h.pa_mpjpe_mm.unwrap() < 1e-2, "{:?}", h.pa_mpjpe_mm);
        assert!((h.coverage.unwrap() - 1.0).abs() < 1e-12);
        assert!(out.body_mpjpe_mm.unwrap() < 1e-3);
        let o = out.object.unwrap();
        assert!(o.sf_raw > 0.99 && o.sf_norm > 0.99, "{o:?}");
        // S_vis is exactly the object's visible projection in the generator.
        assert!(out.visible_iou > 0.99, "{}", out.visible_iou);

        // The object moved 1.5 cm towards the palm centre penetrates: IV and PD grow, CPP drops.
        let hand_centre = {
            let body = model.pose_mesh(&s.body_pose);
            let r = body.submesh(&model.hand_region(Side::Right));
            r.positions.iter().copied().sum::<Vec3>() / r.num_vertices() as f32
        };
        let towards = (hand_centre - s.object_camera.aabb().unwrap().center()).normalize() * 0.015;
        let pushed = s.object_camera.translated(towards);
        let after = SceneState { pose: &s.body_pose, object: &pushed };
        let worse = score_result(&model, &s.camera, &s.object_mask, &[], state, after, Some(&truth)).unwrap();
        assert!(
            worse.after.iv_cm3 > out.after.iv_cm3 + 0.5,
            "{} vs {}",
            worse.after.iv_cm3,
            out.after.iv_cm3
        );
        assert!(worse.after.pd_mean_mm > out.after.pd_mean_mm + 1.0);
        assert_eq!(worse.before, out.before, "the before state is scored on its own");
        assert!(worse.visible_iou < out.visible_iou);
    }
}
