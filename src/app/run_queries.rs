//! What the editor reads off a [`PipelineRun`] by hand: the placed object's centre, the seating
//! search's own N, and how an edit not re-run yet moves the object at a stage.
//!
//! Each reads the run's fields (and the seat record's JSON) directly, the way the stages left
//! them; they are kept apart, each in one function, to be replaced by the run's own queries.

use glam::{Affine3A, Vec3};

use super::edits::Edit;
use crate::pipeline::{PipelineRun, StageId};

/// The centre of the placed object before `edit` (the edit `run` was made with), camera frame:
/// from the placed object when the run has it, else from the scaled sphere placed by
/// `silhouette` or `pose`.
pub fn placed_object_centre(run: &PipelineRun, edit: &Edit) -> Option<Vec3> {
    run.placed_object
        .as_ref()
        .and_then(crate::geometry::TriMesh::aabb)
        .map(|b| edit.object_edit.inverse().transform_point3(b.center()))
        .or_else(|| {
            let mesh = run.sphere_scaled.as_ref()?;
            let placed = match (&run.silhouette, &run.pose) {
                (Some(s), _) => s.place(mesh),
                (None, Some(p)) => p.place(mesh),
                _ => return None,
            };
            placed.aabb().map(|b| b.center())
        })
}

/// The seating search's own N for `run` (the seat record's `n_searched`; the seated N when the
/// record lacks it), `None` before `seat`.
pub fn searched_n(run: &PipelineRun) -> Option<f64> {
    run.seat.as_ref().map(|s| {
        run.record(StageId::Seat)
            .and_then(|r| r.output.get("n_searched"))
            .and_then(serde_json::Value::as_f64)
            .unwrap_or(s.n)
    })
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
