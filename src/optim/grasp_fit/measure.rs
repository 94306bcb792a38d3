//! What the fit reports per hand: contact, penetration and reprojection at an iterate (with the
//! fit's own SDF grid and scale), and how far its joints turned.

use glam::{DQuat, Vec3};

use super::problem::{ARM_JOINTS, HandProblem, JOINTS_PER_HAND, Problem, Workspace};
use super::{ContactTerm, HandMeasure};
use crate::body::{BodyPose, so3};

impl Problem<'_> {
    /// Contact, penetration and keypoint measurements per hand at `params`.
    pub(super) fn measure(&self, params: &[f64], ws: &mut Workspace) -> Vec<HandMeasure> {
        self.set_skeleton(params, ws);
        let s = self.scale.value(params[self.scale_index()]) as f32 * self.sdf_base;
        let mut out = Vec::with_capacity(self.hands.len());
        for hand in &self.hands {
            self.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed);
            let mut m = HandMeasure::default();
            let mut depth_sum = 0.0;
            for &li in &hand.region {
                let d = -f64::from(self.sdf.scaled_value_and_gradient(ws.posed[li as usize], s).value);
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
                        .map(|&li| {
                            f64::from(
                                self.sdf.scaled_value_and_gradient(ws.posed[li as usize], s).value.max(0.0),
                            )
                        })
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
/// (`metrics::contact`, −2 ≤ d ≤ 10 mm), here with the fit's grid distance.
const PLAUSIBLE_INNER_M: f32 = -2e-3;
const PLAUSIBLE_OUTER_M: f32 = 10e-3;
/// How much deeper than the band's inner edge an iterate's vertex may be before the guard counts
/// it against that iterate (the start is counted at the edge itself). The penetration term's
/// compliance margin is the band's edge (2 mm), so vertices at about that depth drift across it
/// freely under every objective, and the grid's trilinear distance is off the mesh's by a
/// fraction of its 2.3 mm cells; without the slack the guard refuses every step on scenes where
/// the refinement only shifts such vertices.
pub(super) const GUARD_DEPTH_SLACK_M: f32 = 0.5e-3;

impl Problem<'_> {
    /// Per hand at `params`: the fraction of its region vertices within `PLAUSIBLE_OUTER_M` of
    /// the object that are no deeper than `−PLAUSIBLE_INNER_M` (1 when none is near), the
    /// evaluation's CPP measured with the fit's SDF grid and scale; a vertex up to `slack` m
    /// deeper still counts as in the band.
    pub(super) fn plausibility(&self, params: &[f64], ws: &mut Workspace, slack: f32) -> Vec<f64> {
        self.set_skeleton(params, ws);
        let s = self.scale.value(params[self.scale_index()]) as f32 * self.sdf_base;
        self.hands
            .iter()
            .map(|hand| {
                self.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed);
                let (mut near, mut band) = (0usize, 0usize);
                for &li in &hand.region {
                    let d = self.sdf.scaled_value_and_gradient(ws.posed[li as usize], s).value;
                    if d <= PLAUSIBLE_OUTER_M {
                        near += 1;
                        band += usize::from(d >= PLAUSIBLE_INNER_M - slack);
                    }
                }
                if near == 0 { 1.0 } else { band as f64 / near as f64 }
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
