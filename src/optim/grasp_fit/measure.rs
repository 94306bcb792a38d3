//! What the fit reports per hand: contact, penetration and reprojection at an iterate (with the
//! fit's own SDF grid and scale), and how far its joints turned.

use glam::{DQuat, Vec3};

use super::problem::{ARM_JOINTS, HandProblem, JOINTS_PER_HAND, Problem, Workspace};
use super::{ContactTerm, HandMeasure};
use crate::body::{BodyPose, so3};
use crate::geometry::{MeshBvh, TriMesh};

impl Problem<'_> {
    /// Contact, penetration and keypoint measurements per hand at `params`.
    pub(super) fn measure(&self, params: &[f64], ws: &mut Workspace) -> Vec<HandMeasure> {
        self.set_skeleton(params, ws);
        let s = self.scale.value(params[self.scale_index()]) as f32 * self.sdf_base;
        let mut out = Vec::with_capacity(self.hands.len());
        for hand in &self.hands {
            self.pose_vertices(hand, ws);
            let mut m = HandMeasure::default();
            let mut depth_sum = 0.0;
            for &li in &hand.region {
                let d = -f64::from(self.sdf.scaled_value(ws.posed[li as usize], s));
                if d > 0.0 {
                    m.penetrating += 1;
                    depth_sum += d;
                    m.pd_max_mm = m.pd_max_mm.max(1e3 * d);
                }
            }
            if m.penetrating > 0 {
                m.pd_mean_mm = 1e3 * depth_sum / m.penetrating as f64;
            }
            m.contact_mean_mm = match hand.contact {
                ContactTerm::Pairs => {
                    1e3 * hand
                        .pairs
                        .iter()
                        .map(|&(li, o)| f64::from((ws.posed[li as usize] - s * o).length()))
                        .sum::<f64>()
                        / hand.pairs.len() as f64
                }
                ContactTerm::Surface => {
                    1e3 * hand
                        .palm
                        .iter()
                        .map(|&li| f64::from(self.sdf.scaled_value(ws.posed[li as usize], s).max(0.0)))
                        .sum::<f64>()
                        / hand.palm.len() as f64
                }
                ContactTerm::None => 0.0,
            };
            let (mut se, mut wsum) = (0.0f64, 0.0f64);
            for k in 0..15 {
                let wk = f64::from(hand.point_weights[k]);
                if wk <= 0.0 {
                    continue;
                }
                let x = self.model.point_position(&ws.skel, hand.points[k]);
                if let Some(q) = self.camera.project(x) {
                    se += wk * f64::from((q - hand.targets[k]).length_squared());
                    wsum += wk;
                }
            }
            m.finger_rms_px = if wsum > 0.0 { (se / wsum).sqrt() } else { 0.0 };
            out.push(m);
        }
        out
    }
}

/// The band of the contact guard's plausibility, metres: the evaluation's CPP band
/// (`metrics::contact`, −2 ≤ d ≤ 10 mm).
const PLAUSIBLE_INNER_M: f32 = (crate::metrics::contact::CPP_INNER_MM * 1e-3) as f32;
const PLAUSIBLE_OUTER_M: f32 = (crate::metrics::contact::CPP_OUTER_MM * 1e-3) as f32;
/// Half-width, in grid cells, of the zones about the band's edges where the guard replaces the
/// grid's distance by the exact distance to the object mesh. The grid's node values lie within
/// half a cell above the true unsigned distance and its trilinear interpolation adds an error of
/// order `h²κ` (a good fraction of a cell near creases: `geometry::sdf`), so outside these zones
/// the grid and the mesh put a vertex on the same side of both edges.
const EXACT_ZONE_CELLS: f32 = 1.0;

/// The object mesh the contact guard measures against: the fit's camera-space object (at
/// `s_o = 1`) and its BVH, for exact distances near the CPP band's edges.
pub(super) struct ExactObject {
    bvh: MeshBvh,
}

impl ExactObject {
    /// `None` for a mesh the BVH rejects (the guard then uses the grid alone).
    pub(super) fn new(object: &TriMesh) -> Option<Self> {
        MeshBvh::new(object).ok().map(|bvh| Self { bvh })
    }
}

impl Problem<'_> {
    /// Per hand at `params`: the fraction of its region vertices within `PLAUSIBLE_OUTER_M` of
    /// the object that are no deeper than `−PLAUSIBLE_INNER_M` (0 when none is near, as the
    /// evaluation counts a hand that left the object): the evaluation's CPP. A vertex whose grid distance is within [`EXACT_ZONE_CELLS`] of either
    /// edge of the band gets, with `exact`, the exact distance to the scaled object mesh
    /// (`s_o · dist(v / s_o)`; the sign the grid's, and within 2 mm of the surface the vertex is
    /// in the band whatever its sign), so that the guard and the evaluation, which measures on
    /// the mesh, count the same vertices in the band.
    pub(super) fn plausibility(
        &self,
        params: &[f64],
        ws: &mut Workspace,
        exact: Option<&ExactObject>,
    ) -> Vec<f64> {
        self.set_skeleton(params, ws);
        let s_o = self.scale.value(params[self.scale_index()]) as f32;
        let s = s_o * self.sdf_base;
        let zone = EXACT_ZONE_CELLS * self.sdf.cell_size() * s;
        self.hands
            .iter()
            .map(|hand| {
                self.pose_vertices(hand, ws);
                let (mut near, mut band) = (0usize, 0usize);
                for &li in &hand.region {
                    let v = ws.posed[li as usize];
                    let mut d = self.sdf.scaled_value(v, s);
                    if let Some(exact) = exact {
                        let at_edge =
                            (d - PLAUSIBLE_INNER_M).abs() <= zone || (d - PLAUSIBLE_OUTER_M).abs() <= zone;
                        if at_edge {
                            let u = s_o * exact.bvh.closest_point(v / s_o).distance;
                            d = if u <= -PLAUSIBLE_INNER_M { u } else { u.copysign(d) };
                        }
                    }
                    if d <= PLAUSIBLE_OUTER_M {
                        near += 1;
                        band += usize::from(d >= PLAUSIBLE_INNER_M);
                    }
                }
                if near == 0 { 0.0 } else { band as f64 / near as f64 }
            })
            .collect()
    }
}

/// The largest rotation (degrees) of an arm joint and of a finger joint of `hand` from `input`
/// to `refined`.
pub(super) fn max_rotations_deg(hand: &HandProblem, input: &BodyPose, refined: &BodyPose) -> (f64, f64) {
    let rot = |k: usize| {
        let j = hand.joints[k];
        let r0 = DQuat::from_scaled_axis(input.rotations.get(j).copied().unwrap_or(Vec3::ZERO).as_dvec3());
        let r1 = DQuat::from_scaled_axis(refined.rotations[j].as_dvec3());
        so3::log_f64(r0.conjugate() * r1).length().to_degrees()
    };
    let arm = (0..ARM_JOINTS).map(rot).fold(0.0, f64::max);
    let finger = (ARM_JOINTS..JOINTS_PER_HAND).map(rot).fold(0.0, f64::max);
    (arm, finger)
}
