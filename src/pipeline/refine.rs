//! Stage 10, contact-aware joint refinement (paper §3.4, Eq. 7–11; supplement S2.6, Eq. S5): for
//! every contacting hand the shoulder, elbow, wrist and 15 finger rotations, with one bounded
//! object scalar `s_o` (`V_o' = s_o V_o`), fitted by [`crate::optim::grasp_fit::fit_grasp`] to
//! the WiLoR keypoints, the fixed palmar pairs (or the palm's nearest surface), the object's SDF
//! and the starting pose (for two hands a coarse two-arm stage first, then the fine stage; see
//! there for the objective, the schedule and the gradients).
//!
//! Warnings: a hand still deeper than [`PENETRATION_WARN_MARGINS`] margins after refinement, `s_o`
//! within 2 % of the range from a bound, a hand without any contact term (or one that fell back to
//! nearest-surface contact), a non-finite loss, and no hand at all (nothing refined).

use super::config::RefineConfig;
use super::{StageError, StageId, Warning};
use crate::body::{BodyPose, Finger, Side};
use crate::optim::grasp_fit::{
    ContactTerm, EvidenceOptions, FixedJoints, GraspFit, GraspFitError, GraspFitInputs, GraspFitOptions,
    HandFit, LossWeights, StageOptions, fit_grasp_with_progress,
};
pub use crate::optim::grasp_fit::{LossCurves, LossTerms, RefineHand};

/// A refined hand whose deepest vertex is more than this many compliance margins (at least 1 mm
/// each) inside the object gets a warning.
pub const PENETRATION_WARN_MARGINS: f64 = 2.5;

/// What stage 10 refines: the seated object (`N V_o`) with the SDF grid of `V_o` and
/// `sdf_scale = N` (so moving N in the editor never rebuilds the grid), the pose after seating,
/// and the contacting hands with their gated pairs. The grasp fit's own inputs.
pub type RefineInputs<'a> = GraspFitInputs<'a>;

/// What refinement did to one hand, measured with the optimiser's own SDF grid.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RefinedHand {
    pub side: Side,
    pub pairs: usize,
    pub nearest_surface: bool,
    /// Before and after: mean pair distance `‖h_i − s_o o_j‖` (nearest-surface hands: mean
    /// `[S]₊` over the palm), mm.
    pub contact_mean_mm: [f64; 2],
    /// Before and after: deepest and mean depth of the penetrating hand-region vertices, mm, and
    /// their number.
    pub pd_max_mm: [f64; 2],
    pub pd_mean_mm: [f64; 2],
    pub penetrating_vertices: [usize; 2],
    /// Before and after: confidence-weighted RMS reprojection error of the 15 finger joints, px.
    pub finger_rms_px: [f64; 2],
    /// Largest rotation of a finger joint and of an arm joint away from the input pose, degrees.
    pub max_finger_rotation_deg: f64,
    pub max_arm_rotation_deg: f64,
    /// The fingers closed onto the surface as open by error (`pipeline::contact_gate`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub closing_fingers: Vec<Finger>,
    /// True when the palm was closed onto the surface (no pair touched after seating).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub closing_palm: bool,
    /// The fingers whose barrier the evidence rule loosened (their keypoints disagree).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub evidence_fingers: Vec<Finger>,
}

/// Result of [`refine_grasp`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RefineOutput {
    /// The input pose with the refined arm and finger rotations.
    #[serde(skip)]
    pub pose: BodyPose,
    /// `s_o`: the refined object is `s_o` times the camera-space input object.
    pub object_scale: f64,
    /// The coarse two-arm stage, run when two hands are refined.
    pub coarse: Option<LossCurves>,
    pub fine: LossCurves,
    /// Adam steps over both stages.
    pub iterations: u32,
    pub hands: Vec<RefinedHand>,
}

/// The one place a fit error becomes the stage's error.
fn stage_error(e: GraspFitError) -> StageError {
    StageError::new(StageId::Refine, e)
}

fn warn(warnings: &mut Vec<Warning>, message: impl Into<String>) {
    warnings.push(Warning { stage: StageId::Refine, message: message.into() });
}

/// The fit's options from the stage's configuration.
fn fit_options(c: &RefineConfig) -> GraspFitOptions {
    GraspFitOptions {
        fine: StageOptions {
            iterations: c.iterations,
            lr: c.lr,
            weights: LossWeights {
                kp: c.w_keypoints,
                cont: c.w_contact,
                pen: c.w_penetration,
                reg: c.w_regularisation,
            },
            late_penetration: c.w_penetration_late,
            penetration_switch: c.penetration_switch,
        },
        coarse: StageOptions {
            iterations: c.coarse_iterations,
            lr: c.coarse_lr,
            weights: LossWeights {
                kp: c.coarse_w_keypoints,
                cont: c.coarse_w_contact,
                pen: c.coarse_w_penetration,
                reg: c.coarse_w_regularisation,
            },
            late_penetration: c.coarse_w_penetration_late,
            penetration_switch: c.penetration_switch,
        },
        object_scale: (c.object_scale_lo, c.object_scale_hi),
        penetration_epsilon_mm: c.penetration_epsilon_mm,
        reg_arms: c.reg_arms,
        reg_fingers: c.reg_fingers,
        finger_barrier_deg: c.finger_barrier_deg,
        finger_barrier_power: c.finger_barrier_power,
        finger_barrier_scale: c.finger_barrier_scale,
        joint_limits: c.joint_limits,
        hinge_prior: c.hinge_prior,
        align_keypoints: c.align_keypoints,
        object_scale_anchor: c.object_scale_anchor,
        evidence: EvidenceOptions {
            barrier_deg: c.evidence_barrier_deg,
            keypoint_gain: c.evidence_keypoint_gain,
            noise_factor: c.evidence_noise_factor,
            floor_px: c.evidence_floor_px,
        },
        contact_guard: c.contact_guard,
        closing_barrier_deg: c.closing_barrier_deg,
        fixed: FixedJoints::NONE,
    }
}

/// Refines the arms and fingers of the contacting hands and the object scale `s_o` (see the
/// module docs).
pub fn refine_grasp(
    inputs: &RefineInputs<'_>,
    config: &RefineConfig,
    warnings: &mut Vec<Warning>,
) -> Result<RefineOutput, StageError> {
    refine_grasp_with_progress(inputs, config, FixedJoints::NONE, warnings, &mut |_| {})
}

/// [`refine_grasp`] with the joints of `fixed` pinned at their start (the editor's locks),
/// calling `progress` with the fraction of the fit's planned steps taken.
pub fn refine_grasp_with_progress(
    inputs: &RefineInputs<'_>,
    config: &RefineConfig,
    fixed: FixedJoints,
    warnings: &mut Vec<Warning>,
    progress: &mut dyn FnMut(f64),
) -> Result<RefineOutput, StageError> {
    let hands = inputs.hands;
    let options = GraspFitOptions { fixed, ..fit_options(config) };
    let fit = fit_grasp_with_progress(inputs, &options, progress).map_err(stage_error)?;
    if fit.hands.is_empty() {
        warn(warnings, "no contacting hand: nothing refined");
    } else {
        fit_warnings(&fit, hands, config, warnings);
    }
    let iterations = fit.coarse.as_ref().map_or(0, |c| c.curves.steps) + fit.fine.curves.steps;
    Ok(RefineOutput {
        pose: fit.pose,
        object_scale: fit.object_scale,
        coarse: fit.coarse.map(|c| c.curves),
        fine: fit.fine.curves,
        iterations,
        hands: fit.hands.iter().zip(hands).map(|(h, input)| refined_hand(h, input)).collect(),
    })
}

/// The warnings of a fit of `hands` (at least one), in order: the contact term each hand got, why
/// a stage stopped early, deep penetration left per hand, `s_o` at a bound.
fn fit_warnings(fit: &GraspFit, hands: &[RefineHand], config: &RefineConfig, warnings: &mut Vec<Warning>) {
    for (hand, input) in fit.hands.iter().zip(hands) {
        if hand.contact == ContactTerm::None && !input.closing_palm && input.closing_fingers.is_empty() {
            warn(
                warnings,
                format!(
                    "{} hand: no contact pairs and no palm vertices, refined without a contact term",
                    input.side.name()
                ),
            );
        } else if hand.contact == ContactTerm::Surface && !input.nearest_surface {
            warn(
                warnings,
                format!("{} hand: no contact pairs, nearest-surface contact used", input.side.name()),
            );
        }
    }
    for stop in fit.coarse.iter().chain([&fit.fine]).filter_map(|s| s.stopped.as_ref()) {
        warn(warnings, format!("{stop}; kept the best finite iterate"));
    }
    let eps_mm = config.penetration_epsilon_mm;
    for hand in &fit.hands {
        let b = &hand.end;
        if b.pd_max_mm > PENETRATION_WARN_MARGINS * eps_mm.max(1.0) {
            warn(
                warnings,
                format!(
                    "{} hand still penetrates the object by up to {:.1} mm ({} vertices inside, mean \
                     depth {:.1} mm) after refinement",
                    hand.side.name(),
                    b.pd_max_mm,
                    b.penetrating,
                    b.pd_mean_mm
                ),
            );
        }
    }
    let object_scale = fit.object_scale;
    let span = config.object_scale_hi - config.object_scale_lo;
    if span > 0.0
        && ((object_scale - config.object_scale_lo) < 0.02 * span
            || (config.object_scale_hi - object_scale) < 0.02 * span)
    {
        warn(
            warnings,
            format!(
                "object scale s_o = {object_scale:.4} reached its bound [{}, {}]",
                config.object_scale_lo, config.object_scale_hi
            ),
        );
    }
}

fn refined_hand(hand: &HandFit, input: &RefineHand) -> RefinedHand {
    let (a, b) = (&hand.start, &hand.end);
    RefinedHand {
        side: hand.side,
        pairs: hand.pairs,
        nearest_surface: hand.contact == ContactTerm::Surface,
        contact_mean_mm: [a.contact_mean_mm, b.contact_mean_mm],
        pd_max_mm: [a.pd_max_mm, b.pd_max_mm],
        pd_mean_mm: [a.pd_mean_mm, b.pd_mean_mm],
        penetrating_vertices: [a.penetrating, b.penetrating],
        finger_rms_px: [a.finger_rms_px, b.finger_rms_px],
        max_finger_rotation_deg: hand.max_finger_rotation_deg,
        max_arm_rotation_deg: hand.max_arm_rotation_deg,
        closing_fingers: input.closing_fingers.clone(),
        closing_palm: input.closing_palm,
        evidence_fingers: hand.evidence_fingers.clone(),
    }
}

#[cfg(test)]
mod tests;
