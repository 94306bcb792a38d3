//! Stage 6, silhouette and contour refinement of the object placement (paper §3.2, Eq. 2–5,
//! S2.4): `V_o = s R(q) Ṽ + t` fitted to S_a on a mask-centred 384² crop by
//! [`crate::optim::object_fit::fit_object`] (300 Adam iterations, lr 3e-3, contour weight
//! 0.3 → 1, best iterate kept). A final IoU below 0.7 flags the placement as unreliable.

use glam::{DQuat, DVec3, Quat};

use super::config::SilhouetteConfig;
use super::pose::PoseOutput;
use super::{StageError, StageId, Warning};
use crate::camera::CameraIntrinsics;
use crate::geometry::TriMesh;
use crate::optim::object_fit::{FitOptions, LossParams, ObjectPose, fit_object};
use crate::raster::Mask;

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
    /// Total loss per iteration.
    pub loss_history: Vec<f64>,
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
        ..FitOptions::default()
    };
    let fit = fit_object(sphere_scaled, camera, amodal, &start, &options)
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
    })
}
