//! The seat/refine boundary: which of stage 8's pairs are contacts once the object is seated.
//!
//! Stage 8 pairs every palmar hand vertex whose projection falls on the object; seating (stage 9)
//! puts the object at its depth; only then can a pair be judged a contact, by the distance between
//! its two points. One distance, [`SeatConfig::contact_gate_mm`](super::config::SeatConfig), makes
//! that call on both sides of the boundary: the seat stage's trimmed pass searches N again on the
//! pairs within it (at the paper's N), and the refinement's contact term keeps only the pairs
//! within it at the seated N ([`contact_hands`]). Both ask the same question — does this pair
//! touch after seating? — so they share the threshold (until this module they were two settings,
//! `seat.trim_mm` and `refine.pair_gate_mm`, both 5 mm; `seat.trim_mm` is still accepted as a
//! name in `scene.json`).

use glam::Vec2;

use super::config::PipelineConfig;
use super::pairs::{HandPairs, PairsOutput};
use super::refine::RefineHand;
use super::{StageId, Warning};
use crate::body::{BodyModel, BodyPose};
use crate::geometry::TriMesh;
use crate::io::manifest::HandEntry;

/// The refinement's hands: each paired hand of stage 8 with its bundle keypoints and the pairs
/// that touch after seating ([`gate_pairs`]). `entries` are the bundle's hand entries that the
/// pairs' `entry` indices name.
pub fn contact_hands(
    entries: &[HandEntry],
    pairs: &PairsOutput,
    model: &BodyModel,
    pose: &BodyPose,
    seated: &TriMesh,
    config: &PipelineConfig,
    warnings: &mut Vec<Warning>,
) -> Vec<RefineHand> {
    let mut hands: Vec<RefineHand> =
        pairs.hands.iter().filter_map(|h| Some(refine_hand(entries.get(h.entry)?, h))).collect();
    gate_pairs(&mut hands, model, pose, seated, config, warnings);
    hands
}

/// Leaves out of the contact term the pairs whose hand vertex and object point are farther
/// apart than `seat.contact_gate_mm` (5 mm) after seating; a hand left with fewer than
/// `pairs.min_pairs` takes nearest-surface contact on its palm vertices.
///
/// Not in the paper. Stage 8 pairs every palmar hand vertex whose projection falls on the
/// object, touching or not; on a true grasp (noise `none`) 75–90 % of them hover 5–40 mm off
/// the surface (the palm of a hand around a can, the sides of the fingers). The contact term
/// (weight 3·10⁴) would pull all of them in and drag a correct grasp by 5–25 mm. A pair that far
/// apart after seating is not a contact. Measured on six noise-free synthetic scenes (can,
/// lemon, ball, milk, gelatin box, mug): with the gate at 15 mm the hand joints moved 4–8 mm,
/// at 5 mm 0.9–2.8 mm (the mug, seated 2.4 % short by its handle, 4.6 mm); on the `paper`
/// preset CPP still rises to 90–99 %.
fn gate_pairs(
    hands: &mut [RefineHand],
    model: &BodyModel,
    pose: &BodyPose,
    seated: &TriMesh,
    config: &PipelineConfig,
    warnings: &mut Vec<Warning>,
) {
    let gate = (config.seat.contact_gate_mm * 1e-3) as f32;
    if gate <= 0.0 {
        return;
    }
    let skel = model.forward(pose);
    for h in hands.iter_mut().filter(|h| !h.nearest_surface) {
        let before = h.pairs.len();
        h.pairs.retain(|&(v, o)| {
            (v as usize) < model.num_vertices()
                && o.at(&seated.positions)
                    .is_some_and(|o| (model.posed_vertex(&skel, v as usize) - o).length() <= gate)
        });
        if h.pairs.len() < config.pairs.min_pairs as usize {
            warnings.push(Warning {
                stage: StageId::Refine,
                message: format!(
                    "{} hand: {} of {before} pairs lie within {} mm after seating: nearest-surface contact on the palm instead",
                    h.side.name(),
                    h.pairs.len(),
                    config.seat.contact_gate_mm
                ),
            });
            h.pairs.clear();
            h.nearest_surface = true;
        } else if h.pairs.len() < before {
            warnings.push(Warning {
                stage: StageId::Refine,
                message: format!(
                    "{} hand: {} of {before} pairs are farther apart than {} mm after seating and are left out",
                    h.side.name(),
                    before - h.pairs.len(),
                    config.seat.contact_gate_mm
                ),
            });
        }
    }
}

/// The refinement's view of one paired hand: its bundle keypoints and its fixed pairs.
fn refine_hand(entry: &HandEntry, pairs: &HandPairs) -> RefineHand {
    let mut keypoints = [Vec2::ZERO; 21];
    let mut confidences = [0.0f32; 21];
    for (k, kp) in entry.keypoints_2d.iter().take(21).enumerate() {
        keypoints[k] = Vec2::new(kp[0] as f32, kp[1] as f32);
        confidences[k] = kp[2] as f32;
    }
    RefineHand {
        side: pairs.side,
        keypoints,
        confidences,
        pairs: pairs.pairs.clone(),
        nearest_surface: pairs.nearest_surface,
        palm_vertices: pairs.palm_vertices.clone(),
    }
}
