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
//!
//! The same boundary decides what the refinement closes (not in the paper, issue 15): the
//! fingers open by error (`closing_fingers`: keypoints on S_a, near, palmar side facing the
//! surface, a flexion probe bringing them nearer) and, when no pair of a hand touches after
//! seating, its palm (its vertex nearest the surface is drawn onto it, instead of the paper's
//! nearest-surface fallback over every palm vertex, which drags a correctly placed wrist 1–3 cm).
//! Measured on the held-out scenes of `tests/it/accuracy.rs` (`paper` preset): with the seat's
//! size anchor and without closing, no pair touches after seating and the paper's fallback
//! moved the median wrist error from 8.6 to 24.9 mm (tuning set); with the palm and fingers
//! closed it stays at 8.6–9.4 mm, hand PA-MPJPE falls from 12.3 to 11.9 mm and CPP is 99 %.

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
#[expect(clippy::too_many_arguments, reason = "one input per earlier output the boundary reads")]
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
        for h in &mut hands {
            h.closing_fingers = closing_fingers(h, model, pose, &evidence, config);
        }
    }
    hands
}

/// A finger is open when its nearest vertex is farther than this off the surface (2 mm; the
/// synthetic grasps touch within 1 mm, the penetration margin is 2 mm).
const CLOSING_MIN_GAP_M: f32 = 2e-3;
/// The closing rule's probe: each joint of the finger flexed this much further (15°)…
const CLOSING_PROBE_RAD: f64 = 15.0 * std::f64::consts::PI / 180.0;
/// …must bring its nearest vertex this much nearer the surface (0.5 mm).
const CLOSING_GAIN_M: f32 = 5e-4;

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
///    surface is outside it by more than 2 mm and at most `closing_max_mm` (a finger farther off
///    truly hovers; one already touching needs nothing).
/// 4. **Its palmar side faces the surface**: the direction from that vertex to the surface
///    (`−∇S`) has a positive component along the palm normal, so flexing the finger brings it
///    to the surface rather than away from it.
/// 5. **Flexing it does bring it closer**: with each of its three joints flexed 15° further
///    (about its anatomical flexion axis, no further than its range, `body::limits`), its
///    nearest vertex is at least 0.5 mm nearer the surface (or touches). A finger curled to its
///    limit beside a small object, or one that would curl past the object, truly hovers: on the
///    noise-free scenes the synthetic grasp leaves such fingers at the 100° flexion cap.
fn closing_fingers(
    hand: &RefineHand,
    model: &BodyModel,
    pose: &BodyPose,
    evidence: &ClosingEvidence<'_>,
    config: &PipelineConfig,
) -> Vec<Finger> {
    let skel = &model.forward(pose);
    let limits = crate::body::HandLimits::new(model, hand.side);
    let c = &config.refine;
    // S_a dilated by `closing_mask_px`, asked at the keypoints only.
    let on_mask = |p: Vec2| {
        let (x, y) = (p.x as u32, p.y as u32);
        if c.closing_mask_px > 0 {
            evidence.amodal.within(x, y, c.closing_mask_px as f32)
        } else {
            x < evidence.amodal.width && y < evidence.amodal.height && evidence.amodal.get(x, y)
        }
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
            if p.x >= 0.0 && p.y >= 0.0 && on_mask(p) {
                on += w;
            }
        }
        if total <= 0.0 || f64::from(on / total) < c.closing_mask_fraction {
            continue;
        }
        let segs = [model.hand_joint(side, finger, 2), model.hand_joint(side, finger, 3)];
        let candidates: Vec<u32> = region
            .iter()
            .copied()
            .filter(|&v| {
                let inf = &model.weights[v as usize];
                inf.iter().max_by(|a, b| a.1.total_cmp(&b.1)).is_some_and(|(j, _)| segs.contains(&j))
            })
            .collect();
        let nearest = |skel: &PosedSkeleton| {
            candidates
                .iter()
                .map(|&v| evidence.sdf.scaled_value_and_gradient(model.posed_vertex(skel, v as usize), s))
                .min_by(|a, b| a.value.total_cmp(&b.value))
        };
        let Some(sd) = nearest(skel) else { continue };
        let near_and_open = sd.value > CLOSING_MIN_GAP_M && f64::from(sd.value) <= 1e-3 * c.closing_max_mm;
        if !(near_and_open && (-sd.grad_p).dot(normal) > 0.0) {
            continue;
        }
        let mut flexed = pose.clone();
        for l in limits.joints.iter().filter(|l| l.joint.finger == finger) {
            let Some(r) = flexed.rotations.get_mut(l.model_joint) else { continue };
            let theta = r.as_dvec3();
            let flex = l.angles(theta).x;
            let to = (flex + CLOSING_PROBE_RAD).min(l.range.flexion.1).max(flex);
            *r = (theta + (to - flex) * l.axes[0]).as_vec3();
        }
        let Some(after) = nearest(&model.forward(&flexed)) else { continue };
        if after.value <= 0.0 || after.value < sd.value - CLOSING_GAIN_M {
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
        if h.pairs.len() < config.pairs.min_pairs as usize {
            // Too few pairs touch: the palm is closed onto the surface (with finger closing on)
            // or takes the paper's nearest-surface contact.
            let instead = if config.refine.close_fingers {
                "the palm is closed onto the surface instead"
            } else {
                "nearest-surface contact on the palm instead"
            };
            warnings.push(Warning {
                stage: StageId::Refine,
                message: format!(
                    "{} hand: {} of {before} pairs lie within {} mm after seating: {instead}",
                    h.side.name(),
                    h.pairs.len(),
                    config.seat.contact_gate_mm
                ),
            });
            h.pairs.clear();
            if config.refine.close_fingers {
                h.closing_palm = true;
            } else {
                h.nearest_surface = true;
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SdfGridOptions;
    use crate::pipeline::pairs::tests::{fixture, pairs_of};

    /// On the true grasp no finger is open by error; a finger opened on it is closed when its
    /// keypoints lie on the object, and left alone when they do not (it truly hovers) or when it
    /// is too far off.
    #[test]
    fn an_opened_finger_over_the_object_is_closed_and_a_hovering_one_is_not() {
        let fx = fixture();
        let s = &fx.scene;
        let sdf = SdfGrid::build(&s.object_camera, SdfGridOptions::default()).unwrap();
        let pairs = pairs_of(fx, &s.object_camera, &s.object_mask, &mut Vec::new());
        let mut config = PipelineConfig::default();
        config.refine.close_fingers = true;
        let evidence = ClosingEvidence { amodal: &s.object_amodal_mask, sdf: &sdf, scale: 1.0 };
        let mut hand = refine_hand(&fx.hands[0], &pairs.hands[0]);
        hand.keypoints = s.hands[0].true_keypoints;
        hand.confidences = [1.0; 21];
        let closed = |pose: &BodyPose, hand: &RefineHand, config: &PipelineConfig| {
            closing_fingers(hand, &fx.model, pose, &evidence, config)
        };
        let truth = closed(&s.body_pose, &hand, &config);
        // Which fingers touch in the true grasp: those are never closed.
        let skel = fx.model.forward(&s.body_pose);
        let region = fx.model.hand_region(Side::Right);
        let touches = |finger: Finger| {
            let segs =
                [fx.model.hand_joint(Side::Right, finger, 2), fx.model.hand_joint(Side::Right, finger, 3)];
            region.iter().any(|&v| {
                let inf = &fx.model.weights[v as usize];
                inf.iter().max_by(|a, b| a.1.total_cmp(&b.1)).is_some_and(|(j, _)| segs.contains(&j))
                    && sdf.value(fx.model.posed_vertex(&skel, v as usize)) <= 1.5e-3
            })
        };
        assert!(truth.iter().all(|&f| !touches(f)), "a touching finger closed: {truth:?}");
        // A finger that touches in the true grasp (and whose keypoints lie on the can), opened by 10°
        // at each joint.
        let touching: Vec<Finger> = Finger::MANO_ORDER.into_iter().filter(|&f| touches(f)).collect();
        let finger = *touching.iter().find(|&&f| f != Finger::Thumb).expect("a long finger touches the can");
        let limits = crate::body::HandLimits::new(&fx.model, Side::Right);
        let mut open = s.body_pose.clone();
        for l in limits.joints.iter().filter(|l| l.joint.finger == finger) {
            let theta = open.rotations[l.model_joint].as_dvec3() - 10f64.to_radians() * l.axes[0];
            open.rotations[l.model_joint] = theta.as_vec3();
        }
        let got = closed(&open, &hand, &config);
        assert!(got.contains(&finger), "{finger:?}: {got:?}");
        // Its keypoints moved off the object (the image says it points away): left alone.
        let mut away = hand.clone();
        for k in finger_keypoints(finger) {
            away.keypoints[k] = Vec2::new(-50.0, -50.0);
        }
        assert!(!closed(&open, &away, &config).contains(&finger));
        // Farther off than closing_max_mm: left alone.
        let near = PipelineConfig {
            refine: super::super::config::RefineConfig { closing_max_mm: 0.1, ..config.refine.clone() },
            ..config.clone()
        };
        assert!(!closed(&open, &hand, &near).contains(&finger));
        // Curled to its flexion limit already: flexing cannot close it, left alone.
        let mut curled = open.clone();
        for l in limits.joints.iter().filter(|l| l.joint.finger == finger) {
            let theta = curled.rotations[l.model_joint].as_dvec3();
            let flex = l.angles(theta).x;
            curled.rotations[l.model_joint] = (theta + (l.range.flexion.1 - flex) * l.axes[0]).as_vec3();
        }
        assert!(!closed(&curled, &hand, &config).contains(&finger));
        // Off: nothing is closed, through contact_hands too.
        let mut off = config.clone();
        off.refine.close_fingers = false;
        let hands = contact_hands(
            &fx.hands,
            &pairs,
            &fx.model,
            &open,
            &s.object_camera,
            Some(evidence),
            &off,
            &mut Vec::new(),
        );
        assert!(hands.iter().all(|h| h.closing_fingers.is_empty()));
    }
}
