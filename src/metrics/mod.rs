//! The paper's metrics, and the peers' conventions beside them, as pure functions over meshes,
//! points and masks. Every metric is documented with its exact definition and units and is
//! tested on a case whose answer is known analytically.
//!
//! - [`contact`]: penetration depth PD (mm), contact–penetration plausibility CPP (%), and the
//!   sample-level contact flag, all from winding-number signed distances of hand vertices.
//! - [`volume`]: intersection volume IV (cm³) on a deterministic 5 mm grid, and the obman
//!   convention (object surface-shell voxels inside the hand).
//! - [`shape`]: Chamfer distance and F-score from seeded surface samples, in the raw
//!   (shared-translation), diameter-normalised and centroid-aligned variants.
//! - [`pose`]: MPJPE and PA-MPJPE (similarity Procrustes).
//! - [`mask`]: 2D mask IoU and projected-hand coverage.
//! - [`extent`]: the coordinates the metrics accept (finite, within 10 km), [`MetricsError`],
//!   and the wrong-unit warning (a hand or object beyond 5 m or under 5 mm).
//! - [`report`]: all hand–object metrics of one pair in one struct, as `grasphoi metrics` prints.
//!
//! Inside/outside is always decided by the generalized winding number (> 0.5) of the mesh with
//! its boundary loops capped (the paper caps the wrist and any object hole for inside/outside
//! and volume queries only); distances are always to the original surface.

pub mod contact;
pub mod extent;
pub mod mask;
pub mod pose;
pub mod report;
pub mod shape;
pub mod volume;

pub use contact::{ContactMetrics, SignedDistanceToMesh, contact_metrics};
pub use extent::{MetricsError, unit_warning};
pub use mask::{Mask, MaskError, mask_iou, projected_coverage};
pub use pose::{mpjpe, pa_mpjpe, similarity_procrustes};
pub use report::{HandObjectReport, hand_object_report};
pub use shape::{ShapeScores, chamfer_fscore};
pub use volume::{intersection_volume_cm3, intersection_volume_obman_cm3};
