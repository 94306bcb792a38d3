//! A run's states as a result writes them ([`crate::io::params`]): `input` (after hand assembly
//! and placement, with the editor's edit: the last stage run up to `pairs`), `seated` (after
//! `seat`) and `refined` (after `refine`), each with its body pose and the object's placement as
//! a transform of the bundle's object mesh.
//!
//! The placement is composed from the stages' own numbers, in the order the stages apply them
//! to the bundle's mesh `V`: the sphere scale (`s_sph V`, scale stage), the pose or silhouette
//! fit (`s R · + t`), the editor's edit `E`, the seating depth `N` and the refinement's `s_o`
//! (both scales about the camera origin): `camera_from_object = S(s_o N) · E · [s R | t] ·
//! S(s_sph)`. It maps `V` onto [`PipelineRun::object_after`] of the same stage (a test checks
//! it), which builds the mesh step by step instead.

use glam::{DAffine3, DQuat, DVec3};

use super::{PipelineRun, StageId};
use crate::body::BodyModel;
use crate::io::SceneBundle;
use crate::io::params::ResultState;

impl PipelineRun {
    /// The transform taking the bundle's object mesh onto [`Self::object_after`] of `stage`
    /// (module docs); `None` when that is `None`.
    pub fn camera_from_object_after(&self, stage: StageId) -> Option<DAffine3> {
        let s_sph = self.scale.as_ref().map_or(1.0, |s| f64::from(s.s_sph as f32));
        let sphere = DAffine3::from_scale(DVec3::splat(s_sph));
        let pose = || {
            let p = self.pose.as_ref()?;
            let fit = DAffine3::from_scale_rotation_translation(
                DVec3::splat(f64::from(p.scale)),
                p.rotation.as_dquat(),
                glam::Vec3::from_array(p.translation).as_dvec3(),
            );
            self.sphere_scaled.as_ref()?;
            Some(fit * sphere)
        };
        let silhouette = || {
            let s = self.silhouette.as_ref()?;
            let fit = DAffine3::from_scale_rotation_translation(
                DVec3::splat(s.scale),
                DQuat::from_scaled_axis(DVec3::from_array(s.rotation)),
                DVec3::from_array(s.translation),
            );
            self.sphere_scaled.as_ref()?;
            Some(fit * sphere)
        };
        let placed = || {
            self.placed_object.as_ref()?;
            let edit = self.placed_edit.map_or(DAffine3::IDENTITY, |e| DAffine3 {
                matrix3: e.matrix3.as_dmat3(),
                translation: e.translation.as_dvec3(),
            });
            Some(edit * silhouette()?)
        };
        let scaled = |n: f64| DAffine3::from_scale(DVec3::splat(n));
        match stage {
            s if s < StageId::Pose => None,
            StageId::Pose => pose(),
            StageId::Silhouette => silhouette(),
            StageId::Contact | StageId::Pairs => placed(),
            StageId::Seat => Some(scaled(self.seat.as_ref()?.n) * placed()?),
            _ => {
                let n = self.seat.as_ref()?.n;
                let s_o = self.refine.as_ref().map_or(1.0, |r| r.object_scale);
                Some(scaled(s_o * n) * placed()?)
            }
        }
    }

    /// The states a result writes (module docs), in order; empty before any stage ran.
    pub fn result_states(&self, bundle: &SceneBundle, model: &BodyModel) -> Vec<ResultState> {
        let seat_n = self.seat.as_ref().map_or(1.0, |s| s.n);
        let s_o = self.refine.as_ref().map_or(1.0, |r| r.object_scale);
        self.result_state_stages()
            .into_iter()
            .map(|stage| {
                let (name, seat_n, object_scale_refine) = match stage {
                    StageId::Seat => ("seated", seat_n, 1.0),
                    StageId::Refine => ("refined", seat_n, s_o),
                    _ => ("input", 1.0, 1.0),
                };
                ResultState {
                    name,
                    pose: self.body_pose_after(stage, bundle, model),
                    camera_from_object: self.camera_from_object_after(stage),
                    seat_n,
                    object_scale_refine,
                }
            })
            .collect()
    }

    /// The stage each of [`Self::result_states`] shows, in the same order: the last stage run up
    /// to `pairs`, then `seat` and `refine` when they ran.
    pub fn result_state_stages(&self) -> Vec<StageId> {
        let input = self.records.iter().map(|r| r.stage).filter(|s| *s <= StageId::Pairs).max();
        let mut out: Vec<StageId> = input.into_iter().collect();
        out.extend([StageId::Seat, StageId::Refine].into_iter().filter(|s| self.record(*s).is_some()));
        out
    }
}
