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

use glam::{Vec2, Vec3};

use super::config::PipelineConfig;
use super::pairs::{HandPairs, PairsOutput};
use super::refine::RefineHand;
use super::{StageId, Warning};
use crate::body::{BodyModel, BodyPose, Finger, PosedSkeleton, Side};
use crate::geometry::{SdfGrid, TriMesh};
use crate::io::manifest::HandEntry;
use crate::raster::Mask;

/// What the closing rule looks at besides the hands: the object's amodal mask S_a and the
/// seated object's signed distance (`sdf` of the placed object looked up at `scale` = N).
#[derive(Clone, Copy, Debug)]
pub struct ClosingEvidence<'a> {
    pub amodal: &'a Mask,
    pub sdf: &'a SdfGrid,
    pub scale: f64,
}

/// The refinement's hands: each paired hand of stage 8 with its bundle keypoints and the pairs
/// that touch after seating ([`gate_pairs`]). `entries` are the bundle's hand entries that the
/// pairs' `entry` indices name.
pub fn contact_hands(
    entries: &[HandEntry],
    pairs: &PairsOutput,
    model: &BodyModel,
    pose: &BodyPose,
    seated: &TriMesh,
    closing: Option<ClosingEvidence<'_>>,
    config: &PipelineConfig,
    warnings: &mut Vec<Warning>,
) -> Vec<RefineHand> {
    let mut hands: Vec<RefineHand> =
        pairs.hands.iter().filter_map(|h| Some(refine_hand(entries.get(h.entry)?, h))).collect();
    gate_pairs(&mut hands, model, pose, seated, config, warnings);
    if let Some(evidence) = closing
        && config.refine.close_fingers
    {
        let skel = model.forward(pose);
        for h in &mut hands {
            h.closing_fingers = closing_fingers(h, model, &skel, &evidence, config);
        }
    }
    hands
}

/// OpenPose keypoints of a finger, from its base to its tip.
fn finger_keypoints(finger: Finger) -> [usize; 4] {
    let k = 1 + 4 * Finger::OPENPOSE_ORDER.iter().position(|&f| f == finger).unwrap_or(0);
    [k, k + 1, k + 2, k + 3]
}

/// Unit palm normal (out of the palm) of a posed hand, from its keypoints (as `synth::grasp`
/// and `body::limits` define it).
fn palm_normal(model: &BodyModel, skel: &PosedSkeleton, side: Side) -> Vec3 {
    let kp = model.hand_keypoints(skel, side);
    let fingers = (kp[9] - kp[0]).normalize_or_zero();
    let across = kp[5] - kp[17];
    let thumb_side = (across - across.dot(fingers) * fingers).normalize_or_zero();
    let back = fingers.cross(thumb_side);
    match side {
        Side::Right => -back,
        Side::Left => back,
    }
}

/// The fingers of `hand` that are open by error: they should touch the object and do not.
///
/// Not in the paper (issue 15). A finger is closed when all of these hold:
/// 1. **Its keypoints lie on the object**: at least `closing_mask_fraction` of the confidence
///    of its four 2D keypoints (base, two joints, tip) falls on S_a dilated by
///    `closing_mask_px`: the image says the finger is over the object, wrapping it.
/// 2. **The contact detector said so**: only hands stage 7 kept reach the refinement.
/// 3. **It is near and open**: its middle and distal segments' vertex nearest the seated
///    surface is outside it by at most `closing_max_mm` (a finger farther off truly hovers; one
///    already touching needs nothing).
/// 4. **Its palmar side faces the surface**: the direction from that vertex to the surface
///    (`−∇S`) has a positive component along the palm normal, so flexing the finger brings it
///    to the surface rather than away from it.
fn closing_fingers(
    hand: &RefineHand,
    model: &BodyModel,
    skel: &PosedSkeleton,
    evidence: &ClosingEvidence<'_>,
    config: &PipelineConfig,
) -> Vec<Finger> {
    let c = &config.refine;
    let mask = if c.closing_mask_px > 0 {
        evidence.amodal.dilated(c.closing_mask_px as f32)
    } else {
        evidence.amodal.clone()
    };
    let side = hand.side;
    let normal = palm_normal(model, skel, side);
    let region = model.hand_region(side);
    let s = evidence.scale as f32;
    let mut out = Vec::new();
    for finger in Finger::MANO_ORDER {
        let (mut on, mut total) = (0.0f32, 0.0f32);
        for k in finger_keypoints(finger) {
            let (p, w) = (hand.keypoints[k], hand.confidences[k]);
            if !(w.is_finite() && w > 0.0 && p.is_finite()) {
                continue;
            }
            total += w;
            if p.x >= 0.0 && p.y >= 0.0 && mask.get(p.x as u32, p.y as u32) {
                on += w;
            }
        }
        if total <= 0.0 || f64::from(on / total) < c.closing_mask_fraction {
            continue;
        }
        let segs = [model.hand_joint(side, finger, 2), model.hand_joint(side, finger, 3)];
        let nearest = region
            .iter()
            .filter(|&&v| {
                let inf = &model.weights[v as usize];
                inf.iter().max_by(|a, b| a.1.total_cmp(&b.1)).is_some_and(|(j, _)| segs.contains(&j))
            })
            .map(|&v| evidence.sdf.scaled_value_and_gradient(model.posed_vertex(skel, v as usize), s))
            .min_by(|a, b| a.value.total_cmp(&b.value));
        let Some(sd) = nearest else { continue };
        let near_and_open = sd.value > 0.0 && f64::from(sd.value) <= 1e-3 * c.closing_max_mm;
        if near_and_open && (-sd.grad_p).dot(normal) > 0.0 {
            out.push(finger);
        }
    }
    out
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
        if h.pairs.len() < config.pairs.min_pairs as usize && config.refine.close_fingers {
            warnings.push(Warning {
                stage: StageId::Refine,
                message: format!(
                    "{} hand: {} of {before} pairs lie within {} mm after seating: the palm is closed onto the surface instead",
                    h.side.name(),
                    h.pairs.len(),
                    config.seat.contact_gate_mm
                ),
            });
            h.pairs.clear();
            h.closing_palm = true;
        } else if h.pairs.len() < config.pairs.min_pairs as usize {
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
        closing_fingers: Vec::new(),
        closing_palm: false,
    }
}
