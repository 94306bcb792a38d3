//! The pipeline: eleven stages from a scene bundle to a seated, refined grasp.
//!
//! Each stage is a pure function of the bundle, the [`PipelineConfig`] and earlier stages'
//! outputs, returning a typed output plus structured warnings. This module holds the stage list
//! ([`StageId`]), the configuration (every number of the paper as a named default) and the
//! stages written so far.

pub mod amodal;
pub mod config;
pub mod contact;
pub mod contact_gate;
pub mod depth;
pub mod evaluate;
pub mod hands;
pub mod pairs;
pub mod pose;
pub mod refine;
pub mod run;
pub mod scale;
pub mod seat;
pub mod silhouette;
pub mod summary;

pub use amodal::{AmodalOutput, amodal_conditioning};
pub use config::{ConfigError, PipelineConfig};
pub use contact::{ContactOutput, HandContact, associate_contacts};
pub use depth::{DepthGauge, apply_gauge, depth_gauge};
pub use evaluate::{MetricsOutput, SceneState, Truth, bundle_truth, score_result};
pub use hands::{AssembledHand, HandsOutput, assemble_hands};
pub use pairs::{HandPairs, PairsOutput, palmar_pairs};
pub use pose::{PoseOutput, PoseSource, initial_pose};
pub use refine::{LossCurves, LossTerms, RefineHand, RefineInputs, RefineOutput, RefinedHand, refine_grasp};
pub use run::{Overrides, PipelineRun, Progress, StageRecord, run_pipeline, run_stages};
pub use scale::{ScaleOutput, metric_scale};
pub use seat::{SeatInputs, SeatOutput, scaled_about_camera, seat_object};
pub use silhouette::{SilhouetteOutput, refine_silhouette};
pub use summary::StageSummary;

/// The stages in order, named as on the command line and in `result.json`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageId {
    /// 1. Depth gauge: γ aligns the depth map to the body's metric scale.
    Depth,
    /// 2. Hand assembly: elbow and wrist fitted to the hand estimates.
    Hands,
    /// 3. Amodal conditioning: occluder region, inpainting crop, S_a.
    Amodal,
    /// 4. Metric scale of the object mesh from the back-projected cloud.
    Scale,
    /// 5. Initial object pose.
    Pose,
    /// 6. Silhouette and contour refinement of the object placement.
    Silhouette,
    /// 7. Contact association of hands.
    Contact,
    /// 8. Palmar correspondences between hand and object.
    Pairs,
    /// 9. Occlusion-aware seating of the object along the camera ray (N).
    Seat,
    /// 10. Contact-aware joint refinement of arms and fingers.
    Refine,
    /// 11. Metrics of the result.
    Metrics,
}

impl StageId {
    pub const ALL: [Self; 11] = [
        Self::Depth,
        Self::Hands,
        Self::Amodal,
        Self::Scale,
        Self::Pose,
        Self::Silhouette,
        Self::Contact,
        Self::Pairs,
        Self::Seat,
        Self::Refine,
        Self::Metrics,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Depth => "depth",
            Self::Hands => "hands",
            Self::Amodal => "amodal",
            Self::Scale => "scale",
            Self::Pose => "pose",
            Self::Silhouette => "silhouette",
            Self::Contact => "contact",
            Self::Pairs => "pairs",
            Self::Seat => "seat",
            Self::Refine => "refine",
            Self::Metrics => "metrics",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// 0-based position in [`Self::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A problem a stage met and worked around (a fallback taken, an input ignored).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Warning {
    pub stage: StageId,
    pub message: String,
}

/// Why a stage could not produce an output.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("stage `{stage}`: {message}")]
pub struct StageError {
    pub stage: StageId,
    pub message: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_are_ordered_and_named_round_trip() {
        for (i, s) in StageId::ALL.into_iter().enumerate() {
            assert_eq!(s.index(), i);
            assert_eq!(StageId::from_name(s.name()), Some(s));
            assert_eq!(serde_json::to_string(&s).unwrap(), format!("\"{}\"", s.name()));
        }
        assert!(StageId::Depth < StageId::Metrics);
        assert_eq!(StageId::from_name("nope"), None);
    }
}
