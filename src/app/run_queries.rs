//! What the editor asks of a [`PipelineRun`] beyond its own queries: the placed object's centre
//! before an edit, the seating search's own N, and how an edit not re-run yet moves the object at
//! a stage (the preview shown until the worker's answer arrives).
//!
//! The object and its seating come from the run itself ([`PipelineRun::object_after`],
//! [`SeatOutput::searched_n`]), the one implementation the runner, `scene_view` and the command
//! line use.

use glam::{Affine3A, Vec3};

use super::edits::Edit;
use crate::pipeline::{PipelineRun, SeatOutput, StageId};

/// The centre of the placed object before `edit` (the edit `run` was made with), camera frame:
/// from the edited placement when contact has run, else from the placement `silhouette` or `pose`
/// left.
pub fn placed_object_centre(run: &PipelineRun, edit: &Edit) -> Option<Vec3> {
    match run.placed_object.as_ref().and_then(crate::geometry::TriMesh::aabb) {
        Some(b) => Some(edit.object_edit.inverse().transform_point3(b.center())),
        None => {
            let placement = run.last_stage()?.min(StageId::Silhouette);
            run.object_after(placement)?.aabb().map(|b| b.center())
        }
    }
}

/// The seating search's own N for `run` (the one used unless an edit fixed another), `None`
/// before `seat`.
pub fn searched_n(run: &PipelineRun) -> Option<f64> {
    run.seat.as_ref().map(SeatOutput::searched_n)
}

/// How `edit` moves the object relative to `run` (made with `run_edit`, its seating search's N
/// `searched_n`) in the state after `selected_stage`, for stages that show the edit (`contact`
/// on), until the re-run comes back; `None` when it does not move it.
pub fn preview_transform(
    selected_stage: StageId,
    edit: Edit,
    run_edit: Edit,
    run: &PipelineRun,
    searched_n: Option<f64>,
) -> Option<Affine3A> {
    if selected_stage < StageId::Contact || edit == run_edit {
        return None;
    }
    let mut delta = edit.object_edit * run_edit.object_edit.inverse();
    if selected_stage >= StageId::Seat
        && let (Some(run_n), Some(n_ref)) = (run.seat.as_ref().map(|s| s.n), searched_n)
    {
        // Seating scales about the camera origin.
        let n = edit.seat_n.unwrap_or(n_ref);
        let s = Affine3A::from_scale(Vec3::splat((n / run_n) as f32));
        let seat_then = Affine3A::from_scale(Vec3::splat(run_n as f32));
        delta = s * seat_then * delta * seat_then.inverse();
    }
    (!delta.abs_diff_eq(Affine3A::IDENTITY, 1e-7)).then_some(delta)
}
