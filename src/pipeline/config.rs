//! Every number of the paper as a named default, overridable from the `config` section of
//! `scene.json` (same names, nested by stage). Unknown keys are errors, so a typo cannot silently
//! keep a default.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    pub hands: HandsConfig,
    pub amodal: AmodalConfig,
    pub scale: ScaleConfig,
    pub silhouette: SilhouetteConfig,
    pub contact: ContactConfig,
    pub pairs: PairsConfig,
    pub seat: SeatConfig,
    pub refine: RefineConfig,
}

/// Stage 2 (paper S2.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandsConfig {
    pub elbow_iterations: u32,
    pub elbow_lr: f64,
    pub wrist_iterations: u32,
    pub wrist_lr: f64,
}

/// Stage 3 (paper S2.2, Eq. S2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AmodalConfig {
    /// The visible box grows by this fraction of its diagonal…
    pub grow_fraction: f64,
    /// …clamped to this range, pixels.
    pub grow_min_px: f64,
    pub grow_max_px: f64,
    /// z_far is this percentile of the visible depths.
    pub far_percentile: f64,
    /// Width of the narrow dilation band next to the object, pixels.
    pub dilation_px: u32,
    /// Object-side rim included at the object–occluder boundary, pixels.
    pub rim_px: u32,
}

/// Stage 4 (paper Eq. S3–S4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScaleConfig {
    /// Robust depth filter: keep depths within this many scaled MADs of the median.
    pub depth_mad_k: f64,
    /// Statistical outlier removal: neighbours per point, and the std-dev multiplier.
    pub outlier_neighbours: u32,
    pub outlier_std_ratio: f64,
    /// Fewer valid points than this take the mask-extent fallback.
    pub min_points: u32,
}

/// Stage 6 (paper Eq. 2–5, S2.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SilhouetteConfig {
    pub crop_px: u32,
    pub iterations: u32,
    pub lr: f64,
    /// Barrier tolerances as fractions of the target box diagonal.
    pub scale_tolerance: f64,
    pub position_tolerance: f64,
    pub barrier_weight: f64,
    pub contour_eta: f64,
    pub contour_weight_start: f64,
    pub contour_weight_end: f64,
    /// A final IoU below this flags the placement as unreliable.
    pub reliable_iou: f64,
}

/// Stage 7 (paper §3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactConfig {
    /// A linked hand needs its box to overlap at least this many pixels of S_a.
    pub min_overlap_px: u32,
}

/// Stage 8 (paper S2.5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PairsConfig {
    /// Object vertices within this many pixels of a ray are candidates.
    pub ray_radius_px: f64,
    /// Fewer pairs than this fall back to palm vertices and nearest-surface distance.
    pub min_pairs: u32,
    /// Our addition: before contact association the placed object's long edges are split until
    /// none spans more than this many pixels at the object's nearest depth (0 turns it off), so
    /// that a coarse mesh still has a vertex near every ray. The surface is unchanged.
    pub object_edge_px: f64,
}

/// Stage 9 (paper Eq. 6, S2.5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeatConfig {
    /// The search range of N as multiples of the current depth c.
    pub range_lo: f64,
    pub range_hi: f64,
    pub grid_levels: u32,
    /// A first pass penetrating deeper than this (mm) runs the second pass.
    pub penetration_mm: f64,
    /// Second-pass range as multiples of N₁, and its penetration weight.
    pub second_lo: f64,
    pub second_hi: f64,
    pub penetration_weight: f64,
    /// Our addition, the trimmed pass: after the paper's passes, the pairs whose two points lie
    /// within this distance (mm) of each other are kept and `N` is searched again over
    /// `[1 − trim_range, 1 + trim_range] N` on their depth residual plus the penetration term
    /// (0 turns it off).
    pub trim_mm: f64,
    pub trim_range: f64,
    /// The trimmed pass runs only with at least this many pairs kept.
    pub trim_min_pairs: u32,
}

/// Stage 10 (paper §3.4, Eq. 7–11, S2.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    pub iterations: u32,
    pub lr: f64,
    pub w_keypoints: f64,
    pub w_penetration: f64,
    pub w_penetration_late: f64,
    /// Iteration after which the late penetration weight applies.
    pub penetration_switch: u32,
    pub w_regularisation: f64,
    pub w_contact: f64,
    pub penetration_epsilon_mm: f64,
    pub object_scale_lo: f64,
    pub object_scale_hi: f64,
    pub reg_arms: f64,
    pub reg_fingers: f64,
    pub finger_barrier_deg: f64,
    pub finger_barrier_power: f64,
    pub finger_barrier_scale: f64,
    pub coarse_iterations: u32,
    pub coarse_lr: f64,
    pub coarse_w_keypoints: f64,
    pub coarse_w_penetration: f64,
    pub coarse_w_penetration_late: f64,
    pub coarse_w_contact: f64,
    pub coarse_w_regularisation: f64,
    /// Not in the paper: a fixed pair whose hand and seated object vertices are farther apart
    /// than this (mm) at the start of refinement is not a contact and is left out of the contact
    /// term (0 keeps every pair). See `pipeline::run` for why.
    pub pair_gate_mm: f64,
}

impl Default for HandsConfig {
    fn default() -> Self {
        Self { elbow_iterations: 60, elbow_lr: 1e-2, wrist_iterations: 100, wrist_lr: 3e-2 }
    }
}

impl Default for AmodalConfig {
    fn default() -> Self {
        Self {
            grow_fraction: 0.25,
            grow_min_px: 8.0,
            grow_max_px: 60.0,
            far_percentile: 90.0,
            dilation_px: 3,
            rim_px: 2,
        }
    }
}

impl Default for ScaleConfig {
    fn default() -> Self {
        Self { depth_mad_k: 3.0, outlier_neighbours: 8, outlier_std_ratio: 2.0, min_points: 30 }
    }
}

impl Default for SilhouetteConfig {
    fn default() -> Self {
        Self {
            crop_px: 384,
            iterations: 300,
            lr: 3e-3,
            scale_tolerance: 0.05,
            position_tolerance: 0.03,
            barrier_weight: 10.0,
            contour_eta: 400.0,
            contour_weight_start: 0.3,
            contour_weight_end: 1.0,
            reliable_iou: 0.7,
        }
    }
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self { min_overlap_px: 25 }
    }
}

impl Default for PairsConfig {
    fn default() -> Self {
        Self { ray_radius_px: 6.0, min_pairs: 3, object_edge_px: 2.0 }
    }
}

impl Default for SeatConfig {
    fn default() -> Self {
        Self {
            range_lo: 0.2,
            range_hi: 5.0,
            grid_levels: 4,
            penetration_mm: 2.0,
            second_lo: 0.5,
            second_hi: 1.6,
            penetration_weight: 20.0,
            trim_mm: 5.0,
            trim_range: 0.03,
            trim_min_pairs: 3,
        }
    }
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            iterations: 500,
            lr: 3e-3,
            w_keypoints: 0.01,
            w_penetration: 3e3,
            w_penetration_late: 1.5e4,
            penetration_switch: 200,
            w_regularisation: 100.0,
            w_contact: 3e4,
            penetration_epsilon_mm: 2.0,
            object_scale_lo: 0.95,
            object_scale_hi: 1.05,
            reg_arms: 0.5,
            reg_fingers: 0.3,
            finger_barrier_deg: 3.0,
            finger_barrier_power: 4.0,
            finger_barrier_scale: 20.0,
            coarse_iterations: 500,
            coarse_lr: 1e-2,
            coarse_w_keypoints: 1.0,
            coarse_w_penetration: 1e4,
            coarse_w_penetration_late: 5e4,
            coarse_w_contact: 1e4,
            coarse_w_regularisation: 100.0,
            pair_gate_mm: 5.0,
        }
    }
}

/// A bad `config` section.
#[derive(Debug, thiserror::Error)]
#[error("`config{path}`: {message}")]
pub struct ConfigError {
    /// Dotted path of the offending key (`.refine.lr`).
    pub path: String,
    pub message: String,
}

impl PipelineConfig {
    /// The defaults with the overrides of a bundle's `config` section (`None`: the defaults).
    pub fn from_overrides(overrides: Option<&serde_json::Value>) -> Result<Self, ConfigError> {
        let Some(v) = overrides else { return Ok(Self::default()) };
        let config: Self = serde_path_to_error::deserialize(v).map_err(|e| {
            let path = e.path().to_string();
            ConfigError {
                path: if path == "." { String::new() } else { format!(".{path}") },
                message: e.into_inner().to_string(),
            }
        })?;
        config.validate()?;
        Ok(config)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let positive = [
            (".hands.elbow_lr", self.hands.elbow_lr),
            (".hands.wrist_lr", self.hands.wrist_lr),
            (".silhouette.lr", self.silhouette.lr),
            (".refine.lr", self.refine.lr),
            (".refine.coarse_lr", self.refine.coarse_lr),
            (".seat.range_lo", self.seat.range_lo),
            (".pairs.ray_radius_px", self.pairs.ray_radius_px),
        ];
        for (path, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError {
                    path: path.into(),
                    message: format!("must be finite and > 0, got {v}"),
                });
            }
        }
        let ranges = [
            (".seat.range_hi", self.seat.range_lo, self.seat.range_hi),
            (".seat.second_hi", self.seat.second_lo, self.seat.second_hi),
            (".refine.object_scale_hi", self.refine.object_scale_lo, self.refine.object_scale_hi),
            (".amodal.grow_max_px", self.amodal.grow_min_px, self.amodal.grow_max_px),
        ];
        for (path, lo, hi) in ranges {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(ConfigError {
                    path: path.into(),
                    message: format!("range [{lo}, {hi}] is empty"),
                });
            }
        }
        if !(0.0..=100.0).contains(&self.amodal.far_percentile) {
            return Err(ConfigError {
                path: ".amodal.far_percentile".into(),
                message: format!("must be in [0, 100], got {}", self.amodal.far_percentile),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_and_overrides_name_bad_keys() {
        let d = PipelineConfig::default();
        assert_eq!(
            (d.silhouette.iterations, d.silhouette.crop_px, d.silhouette.contour_eta),
            (300, 384, 400.0)
        );
        assert_eq!((d.refine.iterations, d.refine.w_contact, d.refine.w_penetration_late), (500, 3e4, 1.5e4));
        assert_eq!((d.seat.range_lo, d.seat.range_hi, d.seat.grid_levels), (0.2, 5.0, 4));
        assert_eq!(PipelineConfig::from_overrides(None).unwrap(), d);
        let v = serde_json::json!({ "refine": { "lr": 0.01 }, "seat": { "grid_levels": 5 } });
        let c = PipelineConfig::from_overrides(Some(&v)).unwrap();
        assert_eq!((c.refine.lr, c.seat.grid_levels, c.refine.iterations), (0.01, 5, 500));
        let typo = serde_json::json!({ "refine": { "learning_rate": 0.01 } });
        let e = PipelineConfig::from_overrides(Some(&typo)).unwrap_err();
        assert!(e.to_string().contains("refine") && e.to_string().contains("learning_rate"), "{e}");
        let bad = serde_json::json!({ "refine": { "lr": -1.0 } });
        assert_eq!(PipelineConfig::from_overrides(Some(&bad)).unwrap_err().path, ".refine.lr");
        let empty = serde_json::json!({ "seat": { "range_lo": 2.0, "range_hi": 1.0 } });
        assert_eq!(PipelineConfig::from_overrides(Some(&empty)).unwrap_err().path, ".seat.range_hi");
    }
}
