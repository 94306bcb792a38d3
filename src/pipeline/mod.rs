//! The pipeline: eleven stages from a scene bundle to a seated, refined grasp.
//!
//! Each stage is a pure function of the bundle, the [`PipelineConfig`] and earlier stages'
//! outputs, returning a typed output (with its one-line [`StageSummary`]) plus structured
//! warnings, or a [`StageError`]. This module holds the stage list ([`StageId`]), the
//! configuration (every number of the paper as a named default), one file per stage, the
//! seat/refine boundary ([`contact_gate`]) and the runner ([`run`]), whose [`PipelineRun`] owns
//! every stage's output and answers "the object / body after stage S" for every view.

pub mod amodal;
pub mod config;
pub mod contact;
pub mod contact_gate;
pub mod depth;
pub mod evaluate;
pub mod hand_edit;
pub mod hands;
pub mod keyframe_fix;
pub mod pairs;
pub mod pose;
pub mod refine;
pub mod run;
pub mod scale;
pub mod seat;
pub mod silhouette;
pub mod states;
pub mod summary;

pub use amodal::{AmodalOutput, amodal_conditioning};

use crate::body::BodyError;
use crate::geometry::{LoadError, MeshError};
use crate::optim::grasp_fit::GraspFitError;
use crate::optim::object_fit::FitError;
use crate::raster::MaskError;
pub use config::{ConfigError, PipelineConfig};
pub use contact::{ContactOutput, HandContact, associate_contacts};
pub use depth::{DepthGauge, apply_gauge, depth_gauge};
pub use evaluate::{
    MetricsCache, MetricsOutput, SceneState, Truth, bundle_truth, score_result, score_result_cached,
};
pub use hand_edit::{FingerEdit, HandEdit, HandEdits};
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

/// Why a stage could not produce an output: which stage, and what went wrong there.
///
/// Its `Display` is one line for people (`stage `seat`: object mesh: …`); its
/// [`source`](std::error::Error::source) is the underlying typed error, when there is one (a
/// [`MeshError`], [`FitError`], [`GraspFitError`], [`BodyError`]), for programs.
#[derive(Clone, Debug)]
pub struct StageError {
    pub stage: StageId,
    pub kind: StageErrorKind,
}

impl std::fmt::Display for StageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "stage `{}`: {}", self.stage, self.kind)
    }
}

impl std::error::Error for StageError {
    /// The kind's own cause: the kind is already part of this error's message.
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        std::error::Error::source(&self.kind)
    }
}

impl StageError {
    pub fn new(stage: StageId, kind: impl Into<StageErrorKind>) -> Self {
        Self { stage, kind: kind.into() }
    }

    /// The stage's inputs do not allow an answer; `message` says which and why.
    pub fn input(stage: StageId, message: impl Into<String>) -> Self {
        Self::new(stage, StageErrorKind::Input(message.into()))
    }

    /// A mesh the stage works on is unusable; `what` names it (`object mesh`, `right hand region`).
    pub fn mesh(stage: StageId, what: impl Into<String>, source: MeshError) -> Self {
        Self::new(stage, StageErrorKind::Mesh { what: what.into(), source })
    }

    /// The stage needs the output of `earlier`, which is missing.
    pub fn needs(stage: StageId, earlier: StageId) -> Self {
        Self::new(stage, StageErrorKind::Needs(earlier))
    }
}

/// What went wrong in a stage.
#[derive(Clone, Debug, thiserror::Error)]
pub enum StageErrorKind {
    /// The output of an earlier stage is missing.
    #[error("needs the `{0}` stage's output")]
    Needs(StageId),
    /// A run cannot resume at `from`: `missing`, before it, has not run.
    #[error("cannot start at `{from}`: stage `{missing}` has not run")]
    NotRun { from: StageId, missing: StageId },
    /// A mesh the stage works on is unusable.
    #[error("{what}: {source}")]
    Mesh {
        what: String,
        #[source]
        source: MeshError,
    },
    /// A mask the stage combines does not fit another (sizes).
    #[error(transparent)]
    Mask(#[from] MaskError),
    /// The object silhouette fit (stage 6) failed.
    #[error(transparent)]
    ObjectFit(#[from] FitError),
    /// The grasp fit (stage 10) failed.
    #[error(transparent)]
    GraspFit(#[from] GraspFitError),
    /// A metric (stage 11) has no answer: coordinates out of range, a lattice too large.
    #[error(transparent)]
    Metrics(#[from] crate::metrics::MetricsError),
    /// A mesh file the stage reads (ground truth) could not be loaded; the error names the file.
    #[error(transparent)]
    MeshFile(std::sync::Arc<LoadError>),
    /// The bundle's body model could not be loaded.
    #[error("body model: {0}")]
    Body(#[source] std::sync::Arc<BodyError>),
    /// The inputs do not allow an answer (too few valid pixels, an empty range, …).
    #[error("{0}")]
    Input(String),
}

impl From<LoadError> for StageErrorKind {
    fn from(e: LoadError) -> Self {
        Self::MeshFile(std::sync::Arc::new(e))
    }
}

impl From<BodyError> for StageErrorKind {
    fn from(e: BodyError) -> Self {
        Self::Body(std::sync::Arc::new(e))
    }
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

    #[test]
    fn stage_errors_keep_their_typed_source_and_say_it_once() {
        use std::error::Error as _;
        let mesh = crate::geometry::TriMesh::default().sanity_check().unwrap_err();
        let e = StageError::mesh(StageId::Seat, "object mesh", mesh.clone());
        assert_eq!(e.to_string(), format!("stage `seat`: object mesh: {mesh}"));
        // The typed cause is reachable, and the kind itself is not repeated as a cause.
        let source = e.source().expect("a source");
        assert_eq!(source.downcast_ref::<MeshError>(), Some(&mesh));
        assert!(source.source().is_none());
        let needs = StageError::needs(StageId::Refine, StageId::Seat);
        assert_eq!(needs.to_string(), "stage `refine`: needs the `seat` stage's output");
        assert!(needs.source().is_none());
        assert!(matches!(needs.kind, StageErrorKind::Needs(StageId::Seat)));
        // A wrapped fit error is transparent: its message once, its own source beneath.
        let fit = GraspFitError::PoseNotFinite;
        let e = StageError::new(StageId::Refine, fit.clone());
        assert_eq!(e.to_string(), format!("stage `refine`: {fit}"));
        assert!(matches!(e.kind, StageErrorKind::GraspFit(_)));
    }
}
