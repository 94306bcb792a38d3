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
    pub sdf: SdfConfig,
}

/// Stage 2 (paper S2.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandsConfig {
    /// Adam iterations of the elbow fit that brings the projected wrist onto the WiLoR wrist.
    /// Default 60 (supplement S2.3, "Human-hand assembly").
    pub elbow_iterations: u32,
    /// Learning rate of the elbow fit. Default 1e-2 (S2.3).
    pub elbow_lr: f64,
    /// Adam iterations of the wrist refit on the 15 finger joints' reprojection. Default 100
    /// (S2.3).
    pub wrist_iterations: u32,
    /// Learning rate of the wrist refit. Default 3e-2 (S2.3).
    pub wrist_lr: f64,
}

/// Stage 3 (paper S2.2, Eq. S2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AmodalConfig {
    /// The visible box grows by this fraction δ of its diagonal (Eq. S2's `B_δ`). Default 0.25
    /// (S2.2).
    pub grow_fraction: f64,
    /// …clamped to this range, pixels. Defaults 8 and 60 (S2.2).
    pub grow_min_px: f64,
    /// Upper end of δ's range, pixels. Default 60 (S2.2).
    pub grow_max_px: f64,
    /// z_far is this percentile of the valid depths inside S_vis. Default 90 (S2.2).
    pub far_percentile: f64,
    /// Width of the narrow dilation band of the inpainting mask next to the object, pixels.
    /// Default 3: the supplement asks for "a narrow dilation" without a number; 3 px covers the
    /// anti-aliased edge of a 512–1024 px photo without reaching distant background.
    pub dilation_px: u32,
    /// Object-side rim repainted where the object meets the occluder, pixels. Default 2 (S2.2,
    /// "a 2-pixel object-side rim").
    pub rim_px: u32,
}

/// Stage 4 (paper Eq. S3–S4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScaleConfig {
    /// Robust depth filter before Eq. S3: keep depths within this many scaled MADs of the
    /// median. Default 3, the usual robust 3σ cut (the supplement names the filter, not its
    /// width).
    pub depth_mad_k: f64,
    /// Statistical outlier removal: neighbours per point. Default 8 (Open3D's
    /// `remove_statistical_outlier` convention; the supplement names the filter only).
    pub outlier_neighbours: u32,
    /// Statistical outlier removal: points whose mean neighbour distance exceeds the cloud's mean
    /// by this many standard deviations go. Default 2.
    pub outlier_std_ratio: f64,
    /// Fewer valid points than this take the mask-extent fallback (S2.4, "if too few valid
    /// points remain"). Default 30, enough for a stable median and enclosing radius (Eq. S4).
    pub min_points: u32,
}

/// Stage 6 (paper Eq. 2–5, S2.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SilhouetteConfig {
    /// Side of the mask-centred square crop the silhouette is rendered in, pixels. Default 384
    /// (S2.4).
    pub crop_px: u32,
    /// Adam iterations. Default 300 (S2.4).
    pub iterations: u32,
    /// Learning rate. Default 3e-3 (S2.4).
    pub lr: f64,
    /// ε_s of the scale barrier (Eq. 2) as a fraction of the target box diagonal. Default 0.05
    /// (§3.2).
    pub scale_tolerance: f64,
    /// ε_p of the position barrier (Eq. 2) as a fraction of the target box diagonal. Default
    /// 0.03 (§3.2).
    pub position_tolerance: f64,
    /// Weight of the two barriers in the object objective (Eq. 5). Default 10 (§3.2).
    pub barrier_weight: f64,
    /// η of the contour's reverse coverage term (Eq. 4). Default 400 (§3.2).
    pub contour_eta: f64,
    /// The contour weight w_c at the first iteration (Eq. 5), rising linearly… Default 0.3
    /// (§3.2, S2.4).
    pub contour_weight_start: f64,
    /// …to this at the last. Default 1 (§3.2, S2.4).
    pub contour_weight_end: f64,
    /// A final IoU below this flags the placement as unreliable. Default 0.7 (S2.4).
    pub reliable_iou: f64,
    /// Coarse levels before the `crop_px` crop, each half the side of the next (the fit runs
    /// coarse to fine; see `optim::object_fit::FitOptions`). Default 2: 120 iterations at 96²
    /// and at 192², then 384² until converged (`converge_window`); 0 fits at `crop_px` alone, as
    /// the paper does. Coarse to fine lands on better-converged poses in about half the time: a
    /// thin box a few dozen pixels across whose initial pose is off tilts and shrinks together at
    /// one level (the held-out gelatin box ended −6 % small), and the coarse levels carry it
    /// along that valley (README, "Accuracy" and "Benchmarks").
    pub coarse_levels: u32,
    /// Adam iterations at each coarse level, out of `iterations`. Default 120.
    pub coarse_iterations: u32,
    /// The full-resolution level stops once its best loss has dropped by no more than
    /// `converge_tolerance` of itself over this many iterations (the output's `stop_reason` says
    /// so). Default 20; 0 runs every iteration.
    pub converge_window: u32,
    /// See `converge_window`. Default 1e-3.
    pub converge_tolerance: f64,
    /// After coarse levels, the 384² level's learning rate as a fraction of `lr`: it starts near
    /// the optimum, where the full rate overshoots (a fresh Adam at 3e-3 found no better iterate
    /// in 20 steps on most shipped objects). Default 0.1: with it the fit ends at a higher IoU
    /// than the paper's single level on all eight shipped objects (README, "Benchmarks").
    pub fine_lr_scale: f64,
    /// A mesh with more faces than this is fitted through a decimated proxy of at most this many
    /// (`pipeline::silhouette`; the full mesh is placed with the proxy's pose). At least 200.
    /// Default 2,000 (`PROXY_MAX_FACES`): the gelatin box and the ball are fitted on proxies.
    pub proxy_max_faces: u32,
}

/// Stage 7 (paper §3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactConfig {
    /// A linked hand needs its box to overlap at least this many pixels of S_a. Default 25
    /// (S2.5, "Contact association").
    pub min_overlap_px: u32,
}

/// Stage 8 (paper S2.5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PairsConfig {
    /// Object vertices within this many pixels of a ray are candidates. Default 6 (S2.5).
    pub ray_radius_px: f64,
    /// Fewer pairs than this fall back to palm vertices and nearest-surface distance. Default 3
    /// (S2.5, "fewer than three reliable ray pairs").
    pub min_pairs: u32,
    /// Our addition: before contact association the placed object's long edges are split until
    /// none spans more than this many pixels at the object's nearest depth (0 turns it off), so
    /// that a coarse mesh still has a vertex near every ray. The surface is unchanged. Default 2,
    /// a third of `ray_radius_px`: measured on the can (12 cm faces), a touching hand vertex's
    /// partner then lies within 6 mm of where its ray meets the surface (it was centimetres).
    pub object_edge_px: f64,
}

/// Stage 9 (paper Eq. 6, S2.5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeatConfig {
    /// The first pass searches N over `[range_lo c, range_hi c]`, c the median hand/object
    /// depth ratio. Default 0.2 (S2.5).
    pub range_lo: f64,
    /// Default 5 (S2.5).
    pub range_hi: f64,
    /// Levels of each pass's coarse-to-fine grid (21 samples each). Default 4 (S2.5).
    pub grid_levels: u32,
    /// A first pass penetrating deeper than this (mm) runs the second pass. Default 2 (S2.5).
    pub penetration_mm: f64,
    /// The second pass searches over `[second_lo N₁, second_hi N₁]`. Default 0.5 (S2.5).
    pub second_lo: f64,
    /// Default 1.6 (S2.5).
    pub second_hi: f64,
    /// λ of Eq. 6's penetration term in the second pass. Default 20 (S2.5).
    pub penetration_weight: f64,
    /// Our addition: a stage-8 pair whose two points lie within this distance (mm) of each other
    /// after seating is a contact. The trimmed pass keeps the pairs within it at the paper's N and
    /// searches `N` again over `[1 − trim_range, 1 + trim_range] N` on their depth residual; the
    /// refinement's contact term keeps only the pairs within it at the seated N
    /// (`pipeline::contact_gate`, which says why these are one distance). 0 turns both off.
    /// Default 5 mm (measured on six noise-free scenes, see `pipeline::seat` and
    /// `pipeline::contact_gate`). `trim_mm` is accepted as its old name.
    #[serde(alias = "trim_mm")]
    pub contact_gate_mm: f64,
    /// The trimmed pass's range as a fraction of N. Default 0.03: the paper's passes seat the
    /// noise-free scenes within 0.3 % of the truth, so ±3 % holds the answer with a wide margin.
    pub trim_range: f64,
    /// The trimmed pass runs only with at least this many pairs kept. Default 3, as `min_pairs`.
    pub trim_min_pairs: u32,
    /// Our addition: weight `λ_s` of the size anchor `λ_s z̄² (ln N)²` added to every pass
    /// (`z̄` the pairs' mean object depth), which holds the object near the silhouette stage's
    /// size (`N = 1`); see `pipeline::seat`. Default 4 (the seat then moves N a fifth of the way
    /// the pairs alone would). 0 turns it off (the paper's seating).
    pub size_anchor: f64,
}

/// Stage 10 (paper §3.4, Eq. 7–11, S2.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// Adam iterations of the fine stage. Default 500 (S2.6).
    pub iterations: u32,
    /// Learning rate of the fine stage. Default 3e-3 (S2.6).
    pub lr: f64,
    /// Weight of L_kp (Eq. 7) in the fine objective (Eq. 11). Default 0.1; the paper's is 0.01
    /// (S2.6). With the fingers free to close (`close_fingers`), the keypoints are what keeps
    /// their abduction and twist where the image has them (tuning set of `tests/it/accuracy.rs`,
    /// measured with a 10° finger barrier: median hand PA-MPJPE after refinement 11.8 mm at 0.01,
    /// 10.9 at 0.1).
    pub w_keypoints: f64,
    /// Weight of L_pen (Eq. 8) up to `penetration_switch`. Default 3e4; the paper's is 3e3
    /// (S2.6). With the evidence rule's keypoint gain (`evidence_keypoint_gain`, 100) the
    /// keypoint term (pixels²) outweighs the paper's penetration weights (metres²): a loosened
    /// finger follows its keypoints along the camera ray into the object, and the contact guard
    /// then keeps an early iterate (on 5 of the 16 tuning scenes of `tests/it/accuracy.rs` it
    /// refused every step or all but the first few dozen). With 3e4 → 1.5e6 and ε = 1.5 mm no
    /// tuning scene is refused and the median hand PA-MPJPE after refinement is 9.22 mm instead
    /// of 10.63 (see `optim::grasp_fit`).
    pub w_penetration: f64,
    /// Weight of L_pen after `penetration_switch`. Default 1.5e6; the paper's is 1.5e4 (S2.6;
    /// see `w_penetration`).
    pub w_penetration_late: f64,
    /// Iteration after which the late penetration weights apply (both stages). Default 200
    /// (S2.6, "iterations 1-200").
    pub penetration_switch: u32,
    /// Weight of L_reg (Eq. 9). Default 100 (S2.6).
    pub w_regularisation: f64,
    /// Weight of L_cont (Eq. 10). Default 3e4 (S2.6).
    pub w_contact: f64,
    /// The penetration term's compliance margin ε, mm. Default 1.5; the paper's is 2 (S2.6),
    /// the inner edge of the CPP band itself, so that with the stronger penetration weights
    /// (`w_penetration`) the vertices pressed against the surface settled just past the band's
    /// edge and the contact guard refused the iterates (tuning set: 9.24 mm median PA-MPJPE
    /// with ε = 2, 5 scenes with more than 200 iterates refused; 9.22 mm and none with 1.5).
    pub penetration_epsilon_mm: f64,
    /// Lower bound of the object scalar s_o. Default 0.95 (S2.6, `s_o ∈ [0.95, 1.05]`).
    pub object_scale_lo: f64,
    /// Upper bound of s_o. Default 1.05 (S2.6).
    pub object_scale_hi: f64,
    /// λ of the arms' geodesic regulariser group. Default 20; the paper's is 0.5 (S2.6). The
    /// hand-assembly stage places the wrist within about 1 cm; at 0.5 the closing terms drag it
    /// 1–3 cm (median wrist error 8.6 → 18.8 mm on the tuning set), at 20 hardly (held-out set:
    /// 13.0 → 13.4 mm).
    pub reg_arms: f64,
    /// λ of the fingers' geodesic regulariser group. Default 0.3 (S2.6).
    pub reg_fingers: f64,
    /// τ, where the fingers' angular barrier begins, degrees. Default 3 (S2.6). It holds every
    /// finger within a few degrees of the estimate, which keeps a true grasp in place (at 10° the
    /// fixed pairs pull the fingers of a noise-free lemon 11 mm); the fingers judged open by
    /// error get `closing_barrier_deg` instead.
    pub finger_barrier_deg: f64,
    /// p, the barrier's power. Default 4 (S2.6).
    pub finger_barrier_power: f64,
    /// α, the barrier's scale. Default 20 (S2.6).
    pub finger_barrier_scale: f64,
    /// Adam iterations of the coarse two-arm stage (two contacting hands only). Default 500
    /// (S2.6).
    pub coarse_iterations: u32,
    /// Learning rate of the coarse stage. Default 1e-2 (S2.6).
    pub coarse_lr: f64,
    /// Coarse-stage keypoint weight. Default 1 (S2.6, weights (1, 1e4, 1e4, 100)).
    pub coarse_w_keypoints: f64,
    /// Coarse-stage penetration weight up to `penetration_switch`. Default 1e4 (S2.6).
    pub coarse_w_penetration: f64,
    /// Coarse-stage penetration weight after it. Default 5e4 (S2.6).
    pub coarse_w_penetration_late: f64,
    /// Coarse-stage contact weight (mean pair distances, not squared). Default 1e4 (S2.6).
    pub coarse_w_contact: f64,
    /// Coarse-stage regulariser weight. Default 100 (S2.6).
    pub coarse_w_regularisation: f64,
    /// Our addition: `λ_lim` of the anatomical joint-limit prior of the finger joints
    /// (`body::limits`) inside L_reg. Default 10. 0 turns it off.
    pub joint_limits: f64,
    /// Our addition: `λ_h` of the hinge prior inside L_reg (`body::limits::JointLimit::hinge`):
    /// no abduction or twist at the interphalangeal hinges, no twist at the MCP joints. 0 turns
    /// it off.
    pub hinge_prior: f64,
    /// Our addition: the fine stage's finger keypoints aligned to the hand's placement by the 2D
    /// similarity of its palm keypoints (`optim::grasp_fit`). Default on.
    pub align_keypoints: bool,
    /// Our addition: `λ_s` of the size anchor `λ_s (ln s_o)²` inside L_reg, which makes the
    /// penetration term's push on `s_o` two-sided. Default 1000 (a 1 % change of size costs
    /// `w_reg · 0.1`). 0 turns it off.
    pub object_scale_anchor: f64,
    /// Our addition: close the fingers judged open by error onto the surface, and the palm of a
    /// hand with no pair touching after seating (`pipeline::contact_gate`). Default on.
    pub close_fingers: bool,
    /// A finger is closed only when its segment nearest the object is within this distance (mm)
    /// of the seated surface; farther fingers truly hover.
    pub closing_max_mm: f64,
    /// …and at least this confidence-weighted fraction of its four keypoints lies on the
    /// object's amodal mask S_a (dilated by `closing_mask_px`).
    pub closing_mask_fraction: f64,
    pub closing_mask_px: u32,
    /// τ of the barrier for the joints of a closing finger, degrees (the others keep
    /// `finger_barrier_deg`).
    pub closing_barrier_deg: f64,
    /// Our addition, the per-finger barrier from the evidence (`optim::grasp_fit`): τ of the
    /// barrier, degrees, for the joints of a finger whose palm-aligned keypoints disagree with
    /// its projection by more than the keypoints' noise. Default 30. 0 turns the rule off.
    pub evidence_barrier_deg: f64,
    /// The factor on such a finger's keypoint weights. Default 100 (`w_kp` 10 for those
    /// fingers, as measured; see `optim::grasp_fit`).
    pub evidence_keypoint_gain: f64,
    /// A finger disagrees when its RMS keypoint residual (px) exceeds this many times the
    /// keypoint noise estimated from the palm alignment's residual… Default 2.
    pub evidence_noise_factor: f64,
    /// …and this floor, px. Default 3.
    pub evidence_floor_px: f64,
    /// Our addition: the fine stage keeps its best iterate under which no hand's contact
    /// plausibility (CPP, measured with the fit's SDF grid) falls below the seated input's.
    /// Default on.
    pub contact_guard: bool,
}

/// The object's signed-distance grid, built once per placement and shared by `seat` and `refine`
/// (not a stage of the paper; `geometry::sdf` documents the grid).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SdfConfig {
    /// Cells along the longest axis of the padded box. Default 64: 2.3 mm cells over a 15 cm
    /// object, which keeps the trilinear error of the penetration terms well under the 2 mm
    /// compliance margin on the shipped objects.
    pub resolution: u32,
    /// Margin on every side as a fraction of the object's largest extent (at least two cells).
    /// Default 0.25: hand vertices up to a quarter of the object's size outside it still get a
    /// distance from the grid rather than its clamped border.
    pub padding: f64,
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
            coarse_levels: 2,
            coarse_iterations: 120,
            converge_window: 20,
            converge_tolerance: 1e-3,
            fine_lr_scale: 0.1,
            proxy_max_faces: super::silhouette::PROXY_MAX_FACES as u32,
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
            contact_gate_mm: 5.0,
            trim_range: 0.03,
            trim_min_pairs: 3,
            size_anchor: 4.0,
        }
    }
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            iterations: 500,
            lr: 3e-3,
            w_keypoints: 0.1,
            w_penetration: 3e4,
            w_penetration_late: 1.5e6,
            penetration_switch: 200,
            w_regularisation: 100.0,
            w_contact: 3e4,
            penetration_epsilon_mm: 1.5,
            object_scale_lo: 0.95,
            object_scale_hi: 1.05,
            reg_arms: 20.0,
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
            joint_limits: 10.0,
            hinge_prior: 0.0,
            align_keypoints: true,
            object_scale_anchor: 1000.0,
            close_fingers: true,
            closing_max_mm: 40.0,
            closing_mask_fraction: 0.5,
            closing_mask_px: 4,
            closing_barrier_deg: 45.0,
            evidence_barrier_deg: 30.0,
            evidence_keypoint_gain: 100.0,
            evidence_noise_factor: 2.0,
            evidence_floor_px: 3.0,
            contact_guard: true,
        }
    }
}

impl Default for SdfConfig {
    fn default() -> Self {
        let d = crate::geometry::SdfGridOptions::default();
        Self { resolution: d.resolution, padding: f64::from(d.padding) }
    }
}

impl SdfConfig {
    /// The grid layout these settings ask for.
    pub fn grid_options(&self) -> crate::geometry::SdfGridOptions {
        crate::geometry::SdfGridOptions { resolution: self.resolution, padding: self.padding as f32 }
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

/// The smallest `silhouette.proxy_max_faces` accepted.
pub const MIN_PROXY_FACES: u32 = 200;

/// The largest loss weight a configuration may set. The paper's largest is 5·10⁴; a million
/// times that still leaves the weighted losses (squared pixels and millimetres over a few
/// thousand vertices) far below `f64`'s range, while an absurd weight (1e300) turns them into ∞.
pub const MAX_WEIGHT: f64 = 1e9;

impl PipelineConfig {
    /// Every loss weight, by its `config` path: the terms' weights and λs of the silhouette fit
    /// (Eq. 2–5), the seating (Eq. 6) and the refinement (Eq. 7–11).
    pub fn weights(&self) -> [(&'static str, f64); 22] {
        let (s, r) = (&self.silhouette, &self.refine);
        [
            (".silhouette.barrier_weight", s.barrier_weight),
            (".silhouette.contour_eta", s.contour_eta),
            (".silhouette.contour_weight_start", s.contour_weight_start),
            (".silhouette.contour_weight_end", s.contour_weight_end),
            (".seat.penetration_weight", self.seat.penetration_weight),
            (".seat.size_anchor", self.seat.size_anchor),
            (".refine.w_keypoints", r.w_keypoints),
            (".refine.w_penetration", r.w_penetration),
            (".refine.w_penetration_late", r.w_penetration_late),
            (".refine.w_regularisation", r.w_regularisation),
            (".refine.w_contact", r.w_contact),
            (".refine.reg_arms", r.reg_arms),
            (".refine.reg_fingers", r.reg_fingers),
            (".refine.finger_barrier_scale", r.finger_barrier_scale),
            (".refine.coarse_w_keypoints", r.coarse_w_keypoints),
            (".refine.coarse_w_penetration", r.coarse_w_penetration),
            (".refine.coarse_w_penetration_late", r.coarse_w_penetration_late),
            (".refine.coarse_w_contact", r.coarse_w_contact),
            (".refine.coarse_w_regularisation", r.coarse_w_regularisation),
            (".refine.joint_limits", r.joint_limits),
            (".refine.hinge_prior", r.hinge_prior),
            (".refine.object_scale_anchor", r.object_scale_anchor),
        ]
    }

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
            (".silhouette.fine_lr_scale", self.silhouette.fine_lr_scale),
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
        // A weight is finite, ≥ 0 (0 switches its term off) and at most MAX_WEIGHT: larger ones
        // overflow the losses they scale into ∞ and NaN.
        for (path, w) in self.weights() {
            if !(w.is_finite() && (0.0..=MAX_WEIGHT).contains(&w)) {
                return Err(ConfigError {
                    path: path.into(),
                    message: format!("a loss weight must be finite and in [0, {MAX_WEIGHT:e}], got {w}"),
                });
            }
        }
        let r = &self.refine;
        for (path, v) in [
            (".refine.evidence_barrier_deg", r.evidence_barrier_deg),
            (".refine.evidence_keypoint_gain", r.evidence_keypoint_gain),
            (".refine.evidence_noise_factor", r.evidence_noise_factor),
            (".refine.evidence_floor_px", r.evidence_floor_px),
        ] {
            if !(v.is_finite() && (0.0..=MAX_WEIGHT).contains(&v)) {
                return Err(ConfigError {
                    path: path.into(),
                    message: format!("must be finite and in [0, {MAX_WEIGHT:e}], got {v}"),
                });
            }
        }
        if !(0.0..=100.0).contains(&self.amodal.far_percentile) {
            return Err(ConfigError {
                path: ".amodal.far_percentile".into(),
                message: format!("must be in [0, 100], got {}", self.amodal.far_percentile),
            });
        }
        if self.silhouette.proxy_max_faces < MIN_PROXY_FACES {
            return Err(ConfigError {
                path: ".silhouette.proxy_max_faces".into(),
                message: format!(
                    "must be at least {MIN_PROXY_FACES} (a smaller proxy loses the outline), got {}",
                    self.silhouette.proxy_max_faces
                ),
            });
        }
        if !(8..=512).contains(&self.sdf.resolution) {
            return Err(ConfigError {
                path: ".sdf.resolution".into(),
                message: format!("must be in [8, 512] cells, got {}", self.sdf.resolution),
            });
        }
        if !(self.sdf.padding.is_finite() && (0.0..=4.0).contains(&self.sdf.padding)) {
            return Err(ConfigError {
                path: ".sdf.padding".into(),
                message: format!(
                    "must be in [0, 4] (a fraction of the object's size), got {}",
                    self.sdf.padding
                ),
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
        assert_eq!((d.refine.iterations, d.refine.w_contact, d.refine.lr), (500, 3e4, 3e-3));
        // Departures from the paper's refinement, documented on their fields: penetration
        // 3e3 → 1.5e4 raised to 3e4 → 1.5e6 and ε 2 → 1.5 mm (so the evidence fingers' keypoint
        // gain does not sink them in).
        let r = &d.refine;
        assert_eq!((r.w_penetration, r.w_penetration_late, r.penetration_epsilon_mm), (3e4, 1.5e6, 1.5));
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
        // The seat/refine contact gate under its old name, and the SDF grid's layout.
        let old = serde_json::json!({ "seat": { "trim_mm": 3.0 }, "sdf": { "resolution": 96 } });
        let c = PipelineConfig::from_overrides(Some(&old)).unwrap();
        assert_eq!((c.seat.contact_gate_mm, c.sdf.grid_options().resolution), (3.0, 96));
        assert_eq!(d.sdf.grid_options(), crate::geometry::SdfGridOptions::default());
        let coarse = serde_json::json!({ "sdf": { "resolution": 2 } });
        assert_eq!(PipelineConfig::from_overrides(Some(&coarse)).unwrap_err().path, ".sdf.resolution");
        // The silhouette fit coarse to fine, meshes above 2,000 faces through a proxy.
        let s = &d.silhouette;
        assert_eq!((s.coarse_levels, s.converge_window, s.proxy_max_faces), (2, 20, 2_000));
        let tiny = serde_json::json!({ "silhouette": { "proxy_max_faces": 20 } });
        let e = PipelineConfig::from_overrides(Some(&tiny)).unwrap_err();
        assert_eq!(e.path, ".silhouette.proxy_max_faces");
        assert!(e.message.contains("at least 200"), "{}", e.message);
        let proxy = serde_json::json!({ "silhouette": { "proxy_max_faces": 20000, "coarse_levels": 0 } });
        let c = PipelineConfig::from_overrides(Some(&proxy)).unwrap().silhouette;
        assert_eq!((c.proxy_max_faces, c.coarse_levels), (20_000, 0));
        let stalled = serde_json::json!({ "silhouette": { "fine_lr_scale": 0.0 } });
        assert_eq!(
            PipelineConfig::from_overrides(Some(&stalled)).unwrap_err().path,
            ".silhouette.fine_lr_scale"
        );
    }

    #[test]
    fn loss_weights_are_finite_non_negative_and_bounded() {
        assert!(PipelineConfig::default().weights().iter().all(|(_, w)| (0.0..=MAX_WEIGHT).contains(w)));
        for (path, _) in PipelineConfig::default().weights() {
            let mut parts = path.trim_start_matches('.').split('.');
            let (section, key) = (parts.next().unwrap(), parts.next().unwrap());
            for bad in [1e300, -1.0, 1.000_001e9] {
                let v = serde_json::json!({ (section): { (key): bad } });
                let e = PipelineConfig::from_overrides(Some(&v)).unwrap_err();
                assert_eq!(e.path, path, "{bad}: {e}");
                assert!(e.to_string().contains("finite and in [0, 1e9]"), "{e}");
            }
            for fine in [0.0, 1e9] {
                let v = serde_json::json!({ (section): { (key): fine } });
                assert!(PipelineConfig::from_overrides(Some(&v)).is_ok(), "{path} = {fine}");
            }
        }
    }
}
