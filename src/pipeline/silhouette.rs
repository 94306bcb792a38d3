//! Stage 6, silhouette and contour refinement of the object placement (paper §3.2, Eq. 2–5,
//! S2.4): `V_o = s R(q) Ṽ + t` fitted to S_a on a mask-centred 384² crop by
//! [`crate::optim::object_fit::fit_object`] (at most 300 Adam iterations, lr 3e-3, contour
//! weight 0.3 → 1, best iterate kept), by default coarse to fine (`coarse_levels: 2,
//! converge_window: 20`): 120 iterations each on 96² and 192² crops of the same region, then at
//! 384², at a tenth of the learning rate (`fine_lr_scale`), until the best loss has converged (the output records the levels and why the fit
//! stopped); `coarse_levels: 0, converge_window: 0` fits at 384² alone, as the paper does. A
//! final IoU below 0.7 flags the placement as unreliable.
//!
//! What the stage cannot see: the silhouette of a thin box a few dozen pixels across barely
//! changes when the box tilts a few degrees and shrinks a few per cent together, so a rotation
//! error in the initial pose comes out partly as a size error. The held-out gelatin box at seed
//! 23 (1.85 m away, 25 px across, its initial pose 10° off) ends −5.4 % small after the paper's
//! 300 iterations at 384², still descending (best iterate 298); from the true pose the same fit
//! holds its size to −0.2 %, and its depth is right (centroid distance +0.8 %), so the loss is
//! not biased: the fit is slow along that valley. Coarse to fine goes further along it, and with
//! the mesh's 2,000-face proxy (below) it ends within 2 % (README, "Accuracy").
//!
//! The soft silhouette only needs the outline, and its cost grows with the faces. A sphere-scaled
//! mesh above `proxy_max_faces` ([`PROXY_MAX_FACES`] by default) faces is fitted through a proxy
//! of at most that many faces
//! ([`TriMesh::decimated`], vertex clustering: the outline within one grid cell), in the same
//! local frame. The fitted `(s, R, t)` are rigid-plus-scale parameters of that frame, so
//! [`SilhouetteOutput::place`] puts the full mesh exactly where the proxy was fitted. The output
//! records the proxy's face count (its summary line shows it). Meshes within the bound are
//! fitted as they are; of the shipped objects the gelatin box (16k faces) and the ball (5k) are
//! fitted on proxies by default.

use glam::{DQuat, DVec3, Quat};

use super::config::SilhouetteConfig;
use super::pose::PoseOutput;
use super::{StageError, StageId, Warning};
use crate::camera::CameraIntrinsics;
use crate::geometry::TriMesh;
use crate::optim::object_fit::{FitOptions, LossParams, ObjectPose, StopReason, fit_object_with_progress};
use crate::raster::Mask;

/// The most faces the silhouette fit renders by default: a larger object mesh is fitted through
/// a decimated proxy of at most this many faces (see the module docs). The gelatin box (16k
/// faces) and the ball (5k) are; the other shipped objects have fewer.
pub const PROXY_MAX_FACES: usize = 2_000;

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SilhouetteOutput {
    /// Axis-angle rotation, translation (m) and scale of `V_o = s R Ṽ + t`.
    pub rotation: [f64; 3],
    pub translation: [f64; 3],
    pub scale: f64,
    /// IoU of the refined hard silhouette with S_a (in the crop).
    pub iou: f64,
    /// False when the IoU is below the configured threshold.
    pub reliable: bool,
    pub loss_start: f64,
    pub loss_end: f64,
    pub best_iteration: usize,
    /// Total loss per iteration, level after level (each in its own crop's pixels).
    pub loss_history: Vec<f64>,
    /// The coarse-to-fine levels (crop side, Adam steps, best iterate as an index into
    /// `loss_history`), when there was more than one.
    #[serde(skip_serializing_if = "levels_absent")]
    pub levels: Vec<SilhouetteLevel>,
    /// Why the fit ended, when not after every iteration: `converged after N full-resolution
    /// steps` or `stopped early: …`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_reason: Option<String>,
    /// Faces of the decimated proxy fitted instead of the mesh, when it had more than
    /// `proxy_max_faces`; absent otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub proxy_faces: Option<usize>,
}

fn levels_absent(levels: &[SilhouetteLevel]) -> bool {
    levels.len() <= 1
}

/// One level of the coarse-to-fine silhouette fit.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SilhouetteLevel {
    pub crop_px: u32,
    pub steps: usize,
    pub best_iteration: usize,
}

impl SilhouetteOutput {
    pub fn place(&self, sphere_scaled: &TriMesh) -> TriMesh {
        let r = DQuat::from_scaled_axis(DVec3::from_array(self.rotation)).as_quat();
        sphere_scaled.transformed(&glam::Affine3A::from_scale_rotation_translation(
            glam::Vec3::splat(self.scale as f32),
            r,
            DVec3::from_array(self.translation).as_vec3(),
        ))
    }
}

pub fn refine_silhouette(
    sphere_scaled: &TriMesh,
    camera: &CameraIntrinsics,
    amodal: &Mask,
    init: &PoseOutput,
    config: &SilhouetteConfig,
    warnings: &mut Vec<Warning>,
) -> Result<SilhouetteOutput, StageError> {
    refine_silhouette_with_progress(sphere_scaled, camera, amodal, init, config, warnings, &mut |_| {})
}

/// [`refine_silhouette`], calling `progress` with the fraction of the fit's iterations done.
pub fn refine_silhouette_with_progress(
    sphere_scaled: &TriMesh,
    camera: &CameraIntrinsics,
    amodal: &Mask,
    init: &PoseOutput,
    config: &SilhouetteConfig,
    warnings: &mut Vec<Warning>,
    progress: &mut dyn FnMut(f64),
) -> Result<SilhouetteOutput, StageError> {
    let err = |message: String| StageError::input(StageId::Silhouette, message);
    let q: Quat = init.rotation;
    let start = ObjectPose {
        q: q.as_dquat().to_scaled_axis(),
        t: glam::Vec3::from_array(init.translation).as_dvec3(),
        s: f64::from(init.scale),
    };
    let options = FitOptions {
        iterations: config.iterations as usize,
        learning_rate: config.lr,
        crop_size: config.crop_px,
        contour_weight: (config.contour_weight_start, config.contour_weight_end),
        loss: LossParams {
            eta: config.contour_eta,
            scale_tolerance: config.scale_tolerance,
            position_tolerance: config.position_tolerance,
        },
        coarse_levels: config.coarse_levels,
        coarse_iterations: config.coarse_iterations as usize,
        converge_window: config.converge_window as usize,
        converge_tolerance: config.converge_tolerance,
        fine_learning_rate_scale: config.fine_lr_scale,
        ..FitOptions::default()
    };
    let max_faces = (config.proxy_max_faces as usize).max(1);
    let proxy = (sphere_scaled.num_triangles() > max_faces).then(|| {
        let (proxy, _cell) = crate::phase::time("decimate proxy", || sphere_scaled.decimated(max_faces));
        proxy
    });
    let fitted = proxy.as_ref().unwrap_or(sphere_scaled);
    let fit = fit_object_with_progress(fitted, camera, amodal, &start, &options, progress)
        .map_err(|e| StageError::new(StageId::Silhouette, e))?;
    if let Some(stop) = &fit.stopped {
        warnings.push(Warning {
            stage: StageId::Silhouette,
            message: format!("the fit stopped early and kept its best iterate: {stop}"),
        });
    }
    let reliable = fit.iou >= config.reliable_iou;
    if !reliable {
        warnings.push(Warning {
            stage: StageId::Silhouette,
            message: format!(
                "final IoU {:.3} is below {}: the placement is unreliable",
                fit.iou, config.reliable_iou
            ),
        });
    }
    let finite = |v: DVec3| v.is_finite();
    if !(finite(fit.pose.q) && finite(fit.pose.t) && fit.pose.s.is_finite()) {
        return Err(err("the fit produced a non-finite pose".into()));
    }
    Ok(SilhouetteOutput {
        rotation: fit.pose.q.to_array(),
        translation: fit.pose.t.to_array(),
        scale: fit.pose.s,
        iou: fit.iou,
        reliable,
        loss_start: fit.initial_loss.total,
        loss_end: fit.final_loss.total,
        best_iteration: fit.best_iteration,
        loss_history: fit.history.iter().map(|l| l.total).collect(),
        levels: fit
            .levels
            .iter()
            .map(|l| SilhouetteLevel {
                crop_px: l.crop_size,
                steps: l.steps,
                best_iteration: l.best_iteration,
            })
            .collect(),
        stop_reason: (fit.stop != StopReason::IterationLimit).then(|| fit.stop.to_string()),
        proxy_faces: proxy.map(|p| p.num_triangles()),
    })
}
