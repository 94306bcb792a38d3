//! All hand–object metrics of one pair, as `grasphoi metrics` reports them.

use glam::Vec3;

use super::contact::{ContactMetrics, SignedDistanceToMesh, contact_metrics};
use super::extent::{MetricsError, check_mesh, unit_warning};
use super::shape::{ShapeScores, raw_scores};
use super::volume::{
    CappedWinding, VOXEL_PITCH_M, intersection_volume_cm3_with, intersection_volume_obman_cm3_with,
};
use crate::geometry::TriMesh;

/// The F-score threshold of the pair report: 5 mm.
pub const PAIR_FSCORE_THRESHOLD_M: f64 = 0.005;

/// Metrics of one hand region against one object, both in the same frame (metres).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct HandObjectReport {
    /// The paper's IV: solid common volume on the 5 mm `(k + ½)h` grid (cm³).
    pub iv_cm3: f64,
    /// obman-convention IV: object surface-shell voxels inside the hand (cm³).
    pub iv_obman_cm3: f64,
    pub pd_mean_mm: f64,
    pub pd_max_mm: f64,
    pub cpp_percent: f64,
    /// Sample-level contact: any hand vertex inside or within 5 mm.
    pub contact: bool,
    /// Chamfer distance between the two surfaces as given (mm), 10k seeded samples each.
    pub chamfer_mm: f64,
    /// F-score at 5 mm between the two surfaces as given.
    pub fscore_5mm: f64,
    pub penetrating_vertices: usize,
    pub hand_vertices: usize,
    pub hand_faces: usize,
    pub object_vertices: usize,
    pub object_faces: usize,
    /// Bounding-box extents (m) of the hand and the object when they look like the wrong unit
    /// (longest side beyond 5 m or under 5 mm; see [`super::extent`]); absent when they look right.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hand_extent_warning_m: Option<[f32; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub object_extent_warning_m: Option<[f32; 3]>,
    #[serde(skip)]
    pub contact_detail: ContactMetrics,
    #[serde(skip)]
    pub shape_detail: Option<ShapeScores>,
}

/// Every hand–object metric of `hand` (its whole mesh is the hand region) against `object`.
///
/// Both meshes must pass [`TriMesh::sanity_check`] and lie within
/// [`MAX_COORDINATE_M`](super::extent::MAX_COORDINATE_M); the cost is bounded by the hand's size
/// (IV visits only the region near the hand), and a mesh that looks like the wrong unit is
/// measured and flagged in `*_extent_warning_m`. The Chamfer distance is `NaN` only when a mesh
/// has no area to sample.
pub fn hand_object_report(hand: &TriMesh, object: &TriMesh) -> Result<HandObjectReport, MetricsError> {
    check_mesh("hand", hand)?;
    check_mesh("object", object)?;
    let sdf =
        SignedDistanceToMesh::new(object).map_err(|source| MetricsError::Mesh { what: "object", source })?;
    let contact = contact_metrics(&hand.positions, &sdf);
    // The hand's inside test, built once for both IVs (the object's is the SDF's sign).
    let hand_wn = CappedWinding::new(hand);
    let shape = match raw_scores(hand, Vec3::ZERO, object, Vec3::ZERO, PAIR_FSCORE_THRESHOLD_M) {
        Ok(s) => Some(s),
        Err(MetricsError::NoPoints { .. }) => None,
        Err(e) => return Err(e),
    };
    Ok(HandObjectReport {
        iv_cm3: intersection_volume_cm3_with(hand, object, &hand_wn, sdf.capped_winding(), VOXEL_PITCH_M)?,
        iv_obman_cm3: intersection_volume_obman_cm3_with(hand, object, &hand_wn, VOXEL_PITCH_M)?,
        pd_mean_mm: contact.pd_mean_mm,
        pd_max_mm: contact.pd_max_mm,
        cpp_percent: contact.cpp_percent,
        contact: contact.contact,
        chamfer_mm: shape.map_or(f64::NAN, |s| 1000.0 * s.chamfer),
        fscore_5mm: shape.map_or(0.0, |s| s.fscore),
        penetrating_vertices: contact.penetrating_vertices,
        hand_vertices: hand.num_vertices(),
        hand_faces: hand.num_triangles(),
        object_vertices: object.num_vertices(),
        object_faces: object.num_triangles(),
        hand_extent_warning_m: unit_warning(hand).map(|e| e.to_array()),
        object_extent_warning_m: unit_warning(object).map(|e| e.to_array()),
        contact_detail: contact,
        shape_detail: shape,
    })
}
