//! Contact-aware joint refinement of a grasp (the paper's Eq. 7–11; supplement S2.6, Eq. S5).
//!
//! Refines, for every contacting hand `g`, the shoulder, elbow and wrist rotations and the 15
//! finger rotations, together with one bounded object scalar `s_o` that multiplies the
//! camera-space object (`V_o' = s_o V_o`, which keeps every projected object point). The trunk and
//! the object orientation stay fixed.
//!
//! # The objective
//! `L = w_kp L_kp + w_pen L_pen + w_reg L_reg + w_cont L_cont` (Eq. 11) with
//!
//! - keypoints (Eq. 7) `L_kp = Σ_g [Σ_i c_i ‖Π(J_gi) − p̂_gi‖² / (2 Σ_i c_i) + Σ_a ‖Π(A_ga) −
//!   Π(A⁰_ga)‖² / 6]` (pixels²): the hand's 15 SMPL-H finger joints against the WiLoR keypoints
//!   (OpenPose indices [`FINGER_JOINT_KEYPOINTS`], weighted by the keypoint confidences `c_i`; a
//!   keypoint with a non-finite position or a non-positive confidence is left out), plus the
//!   projected shoulder, elbow and wrist held at their projections in the stage's starting pose.
//!   "MSE" is the mean over coordinates, hence the factor 2 (3 joints × 2 for the arm).
//! - contact (Eq. 8) `L_cont = (1/|H|) Σ_g ℓ_g`, `ℓ_g = (1/|C_g|) Σ_{(i,j)} ‖h_i − s_o o_j‖²` over
//!   the fixed pairs (the coarse stage averages `‖·‖`, not squared). A hand flagged
//!   `nearest_surface` (too few pairs) uses its palm vertices instead: `ℓ_g = mean_v [S_{s_o}(v)]₊²`
//!   (coarse: `[S]₊`). Only the outside part is attracted — inside, the penetration term with its
//!   compliance margin decides, so the two terms never fight over the 2 mm margin. `|H|` counts
//!   the hands with a contact term.
//! - penetration (Eq. 9) `L_pen = Σ_{v ∈ hand regions} [−S_{s_o}(v) − ε]₊²`, `S_s(p) = s S_0(p/s)`
//!   from the object SDF grid built once by the caller (Eq. S5,
//!   [`SdfGrid::scaled_value_and_gradient`]).
//! - regulariser (Eq. 10) `L_reg = Σ_r λ_r/n_r Σ_k [d_rk² + α_r B_r(d_rk)]`, `d` the geodesic angle
//!   between `R_k` and its value `R⁰_k` at the stage's start, `B(d) = ([d − τ]₊/τ)^p`; groups: each
//!   arm (shoulder, elbow, wrist; λ 0.5, no barrier) and the fingers of each hand (λ 0.3, τ 3°,
//!   p 4, α 20). `d` is taken from the quaternion of `R⁰ᵀR` with `atan2` ([`so3::log_f64`]), so
//!   `d²` is smooth at 0; its gradient is `∇_θ d² = 2 J_l(θ)ᵀ R⁰ φ`, `φ = log(R⁰ᵀR)`.
//!
//! # Additions to the paper (issue 15)
//! Each is off when its weight is 0 (or its list empty); the pipeline's defaults turn them on
//! (`pipeline::config::RefineConfig`), measured in `tests/it/accuracy.rs`.
//! - **Joint limits** in L_reg: `λ_lim Σ_fingers P(θ_k)`, the anatomical range-of-motion prior of
//!   [`crate::body::limits`] (zero inside the published ranges, quadratic outside), gradient
//!   `λ_lim ∇_θ P`. It is the only term that sees the axial twist of a hinge joint (PIP, DIP, IP),
//!   which neither the keypoints (a twist barely moves a joint centre) nor contact constrain.
//! - **Hinge prior** in L_reg (off by default): `λ_h Σ_fingers H(θ_k)`, `H` the squared abduction
//!   and twist of the joints that have none of their own (interphalangeal hinges; MCP twist), no
//!   dead band ([`crate::body::limits::JointLimit::hinge`], Kapandji vol. 1). The synthetic noise
//!   rotates every finger joint 15° about a random axis, two thirds of it off the flexion axis,
//!   and the true synthetic grasps are pure flexion, so this is the term that sees that part.
//!   Measured on the tuning set of `tests/it/accuracy.rs` (median hand PA-MPJPE 12.62 mm before
//!   refinement; after: 11.18 with the defaults): λ_h = 1000 gives 12.32 mm (CPP 99.2 → 94.5 %),
//!   with a 15° finger barrier and `w_kp` 1 11.79 mm; λ_h = 100 with the aligned keypoints, a 15°
//!   barrier and `w_kp` 1: 11.37 mm (CPP 96.8 %). Against the 3° barrier the prior cannot turn a
//!   joint far enough, and with a looser barrier the contact terms, not the image, decide the articulation.
//! - **Palm-aligned keypoints** (fine stage, off by default): the finger keypoints mapped by the
//!   2D similarity that takes the palm's keypoints onto the palm's projections at the stage's
//!   start (`Problem::align_finger_targets`), so that the hand's placement error (depth bias,
//!   wrist position, roll) is not made up for by bending the fingers. Tuning set: PA-MPJPE 11.21
//!   mm alone (PD 1.32 → 1.28 mm); with a 15° barrier and `w_kp` 1: 11.18 mm, PD 1.11 mm, wrist
//!   error 8.9 → 7.3 mm, centre error 17.8 → 14.8 mm; with a 30° barrier and `w_kp` 10: **9.68
//!   mm** (−23 %; CPP 100 → 97.0 %, PD 1.35 mm, IV 0.69 cm³); on the held-out set PA-MPJPE
//!   12.32 → 8.72 mm (−29 %; CPP 97.9 %, PD 1.20 mm, IV 0.25 cm³), but a noise-free lemon's
//!   joints move 38.6 mm and the `hard` preset's CPP falls 100 → 70.3 %: the per-finger barrier
//!   and the contact guard below make it safe (the pipeline's defaults now).
//! - **Per-finger barrier from the evidence** (fine stage; off when
//!   [`EvidenceOptions::barrier_deg`] is 0): the barrier that holds every finger within `τ` of
//!   its start keeps a true grasp in place but also keeps a wrong one, and loosening it for all
//!   fingers lets the contact pairs bend the fingers that were right. So the image decides, per
//!   finger: after the palm alignment, a finger whose two keypoints its own joints move (PIP and
//!   DIP, the thumb's MCP and IP) lie farther from its projections, RMS, than
//!   `max(k σ̂, floor)` gets the threshold `τ_e` on its three joints and its two keypoints' weight
//!   times `g`; a finger that agrees keeps `τ` and its weight. `σ̂` is the keypoints' own noise,
//!   estimated from the palm similarity's residual (4 parameters fitted to 10 coordinates leave
//!   6/10 of the noise), so nothing but the keypoints' disagreement beyond their scatter frees a
//!   finger: on noise-free scenes nothing disagrees and nothing moves.
//!   (`Problem::align_finger_targets`.) Measured with palm-aligned keypoints, `τ_e` 30°, `g` 100,
//!   `k` 2, floor 3 px, the contact guard on and the paper's penetration weights on the tuning
//!   set of `tests/it/accuracy.rs`: PA-MPJPE 12.62 → 10.44 mm (CPP 99.8 %, PD 1.18 mm, IV 0.13
//!   cm³; without the guard 9.23 mm, but CPP 97.2 % and PD 1.53 mm); on the held-out set 12.32 →
//!   9.17 mm (−25.6 %). The same barrier and gain for every finger (a global 30° barrier, `w_kp`
//!   10) moved a noise-free lemon's joints 38.6 mm: with every finger free, the pairs and the
//!   closing term bend fingers that were right. With `k` 3 and a 4 px floor too few fingers are
//!   loosened (tuning set 10.39 mm).
//! - **Contact guard** (fine stage, [`GraspFitOptions::contact_guard`]): the kept iterate is the
//!   best, under the selection objective, whose contact plausibility is at least the stage
//!   start's for every hand: the fraction of the hand-region vertices within 10 mm of the object
//!   that are no deeper than 2 mm, the evaluation's CPP (0 for a hand with no vertex within
//!   10 mm, as the evaluation counts it: a hand drawn off the object fails the guard; until
//!   this was so, the domino's palm closing could leave it at CPP 0 %). It is measured as the evaluation
//!   measures it: the fit's grid gives each vertex's distance, and a vertex whose grid distance
//!   lies within one grid cell of either edge of the band gets the exact distance to the object
//!   mesh instead (`measure::ExactObject`, a BVH of the fit's object built once per guarded
//!   stage), since the grid's values lie up to half a cell above the true distance and its
//!   interpolation errs by a fraction of a cell more. An earlier version judged on the grid with
//!   0.5 mm of depth slack for the iterates; it let the paper mug of `tests/it/grasp.rs` (seed 3)
//!   fall from CPP 91.9 to 89.3 % on the mesh while the slackened grid figure held, and now that
//!   scene keeps 91.9 → 92.2 % (the guard's figure and the evaluation's agree to the vertex). The
//!   start always qualifies, so the refinement never lowers that fraction. It is needed where
//!   the keypoints are too noisy to trust in depth: a loosened finger follows its keypoints along
//!   the camera ray, and the keypoint term (pixels²) outweighs the penetration term (metres²)
//!   there. Every iterate is kept (allocated before the loop) and checked after the stage, best
//!   first.
//! - **Penetration weights and margin** (the pipeline's `RefineConfig`, not this module's
//!   defaults, which stay the paper's): with the evidence rule's keypoint gain the paper's
//!   penetration weights (3e3 → 1.5e4) are no match for the keypoints, so the loosened fingers
//!   sink in and the guard can only keep an early iterate: on the tuning set it refused every
//!   step on three scenes (milk 2, ball 1, bread 2) and all but the first few dozen on two more
//!   (mug 2, domino 1). The pipeline uses 3e4 → 1.5e6 (a hundred times the late weight, as the
//!   gain is a hundred) and `ε` = 1.5 mm, inside the CPP band's 2 mm edge (with `ε` = 2 mm the
//!   vertices pressed on the surface settle just past the edge and the guard still refused
//!   over 200 iterates on five tuning scenes). Tuning set: PA-MPJPE 12.62 → **9.22 mm** (was
//!   10.63 with the paper's weights; no scene refused, CPP 100 %, PD 0.95 mm); held-out set
//!   12.32 → **7.28 mm** (−40.9 %; was 9.17; CPP 100 %, PD 0.87 mm, IV 0.06 cm³). Noise `none`:
//!   no finger loosened, joints moved ≤ 2.3 mm (3.1 mm while the synthetic lemon's thumb was flexed past
//!   its anatomical range, which the joint-limit prior pulled back); `hard`: CPP stays 100 → 100 % on the three
//!   scenes, and the scene the guard kept at its start (milk 23) now improves 21.99 → 19.19 mm.
//! - **Size anchor** in L_reg: `λ_s (ln s_o)²`, gradient `2 λ_s ln s_o / s_o`. The penetration term
//!   pushes on `s_o` from one side only (a smaller object leaves the fingers), so without it
//!   `s_o` shrinks the object whenever a finger sinks in; the anchor makes the push two-sided.
//! - **Closing** in the contact term: for each of [`RefineHand::closing_fingers`] (and the palm
//!   with [`RefineHand::closing_palm`]), the candidate vertex nearest the surface `v*` (a finger's
//!   middle and distal segments; the palm vertices) is drawn onto it: `ℓ_g += (1/|F|) Σ_f
//!   [S_{s_o}(v*_f)]₊²` (coarse: `[·]₊`), `|F|` the closing groups. Only the nearest vertex: a
//!   finger must touch, not lie flat on the surface. The joints of a closing finger get the
//!   barrier threshold [`GraspFitOptions::closing_barrier_deg`] instead of `τ`, since an open
//!   finger must turn by tens of degrees to close. (`v*` is re-chosen every evaluation; the
//!   term is continuous, its gradient is that of the current `v*`.)
//!
//! # The schedule
//! Adam. With one contacting hand: the fine stage only, 500 iterations at lr 3e-3 over both arm
//! chains' and hands' rotations and `s_o`, weights (kp, pen, reg, cont) = (0.01, 3e3 → 1.5e4 from
//! iteration 200, 100, 3e4). With two: first the coarse stage (both arm chains only, fingers and
//! `s_o` frozen, 500 iterations at lr 1e-2, weights (1, 1e4 → 5e4, 100, 1e4), mean pair
//! distances), then the fine stage from its result. Each stage regularises towards, and anchors
//! the arm projections at, its own starting pose (for the fine stage after a coarse stage: the
//! coarse result), so the coarse stage's arm correction is not pulled back.
//!
//! `s_o` is parametrised as `s_o = lo + (hi − lo) σ(u)` (σ the logistic function), so it stays
//! inside `[lo, hi]` without clamping and its gradient never vanishes at a bound; `u` starts where
//! `s_o = 1` (clamped into the range).
//!
//! Each stage keeps its best iterate, the initial one included, judged by the stage's *final*
//! objective (the late penetration weight): losses before and after the weight switch are
//! otherwise not comparable, and the kept iterate can never be worse under that objective than
//! either the start or the last iterate. A non-finite loss or gradient ends the stage with its best
//! finite iterate, and [`StageFit::stopped`] says why.
//!
//! # Gradients and cost
//! Gradients are analytic: the upstream gradients on posed hand vertices and joints, weighted,
//! go through one vector–Jacobian product per hand and iteration
//! ([`BodyModel::pose_vjp_with`]); forward kinematics is updated in place for the arm subtrees
//! only ([`PosedSkeleton::update_transforms`]) and vertices are skinned for the hand regions and
//! pair vertices only, from a [`PackedSkin`] of them (bit for bit the model's skinning). The SDF
//! gradient is computed only where a term uses it (a vertex past the margin, a closing finger's
//! nearest candidate outside the surface; the measures take values alone). A hand vertex's SDF is looked up only when a Lipschitz bound
//! ([`SdfGrid::lipschitz_bound`]) from its last look-up cannot rule out a depth beyond the margin
//! (exact: the loss and gradient are those of the full sum). Nothing is allocated inside the
//! iteration loop.
//!
//! # Files
//! - `problem`: the fixed data of one fit (hands, joints, vertices, targets), the parameter
//!   vector and the reused workspace.
//! - `loss`: the evaluation loop and one function per loss term.
//! - `schedule`: a stage's weights over time and the Adam loop keeping the best iterate.
//! - `measure`: contact, penetration and reprojection measures per hand.
//!
//! [`FINGER_JOINT_KEYPOINTS`]: crate::body::layout::FINGER_JOINT_KEYPOINTS
//! [`so3::log_f64`]: crate::body::so3::log_f64
//! [`PosedSkeleton::update_transforms`]: crate::body::PosedSkeleton::update_transforms
//! [`PackedSkin`]: crate::body::PackedSkin

mod loss;
mod measure;
mod problem;
mod schedule;
#[cfg(test)]
pub(crate) mod tests;

use glam::Vec2;

use self::problem::{Problem, Workspace};
use self::schedule::Schedule;
use crate::body::{BodyModel, BodyPose, Finger, Side};
use crate::camera::CameraIntrinsics;
use crate::geometry::{SdfGrid, SurfacePoint, TriMesh};

/// One contacting hand as the refinement sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineHand {
    pub side: Side,
    /// WiLoR keypoints (pixels, OpenPose order) and their confidences.
    pub keypoints: [Vec2; 21],
    pub confidences: [f32; 21],
    /// (body-model vertex index, point on the object mesh) fixed one-to-one pairs.
    pub pairs: Vec<(u32, SurfacePoint)>,
    /// True: too few pairs, use nearest-surface contact over `palm_vertices`.
    pub nearest_surface: bool,
    /// Body-model vertex indices of the palm (used when `nearest_surface`).
    pub palm_vertices: Vec<u32>,
    /// Fingers judged open by error (they should touch the object but do not): each is closed
    /// onto the surface by the contact term's closing part (see the module docs).
    pub closing_fingers: Vec<Finger>,
    /// Close the palm onto the surface the same way: its vertex nearest the surface (of
    /// `palm_vertices`) is drawn onto it. Set when the hand has no pair that touches after seating.
    pub closing_palm: bool,
}

/// The four terms of the objective (unweighted) and a weighted total.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LossTerms {
    pub total: f64,
    /// Pixels².
    pub kp: f64,
    /// Metres² (coarse stage: metres).
    pub cont: f64,
    /// Metres², summed over hand vertices.
    pub pen: f64,
    /// Radians² (plus the barrier).
    pub reg: f64,
}

/// Per-iteration losses of one stage. Entry `t` is the loss at the parameters after `t` Adam
/// steps (entry 0 the start); `total` uses the weights of that iteration.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct LossCurves {
    pub total: Vec<f32>,
    pub kp: Vec<f32>,
    pub cont: Vec<f32>,
    pub pen: Vec<f32>,
    pub reg: Vec<f32>,
    /// Summaries with `total` under the stage's final weights (the selection objective).
    pub start: LossTerms,
    pub end: LossTerms,
    pub best: LossTerms,
    /// Entry of the kept iterate.
    pub best_iteration: usize,
    /// Adam steps taken.
    pub steps: u32,
    /// A non-finite loss or gradient stopped the stage.
    pub stopped_early: bool,
    /// Better iterates the contact guard passed over (0: it kept the stage's best).
    #[serde(skip_serializing_if = "is_zero")]
    pub guard_rejected: u32,
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

/// The weights of the four terms in the total (Eq. 11).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    pub kp: f64,
    pub cont: f64,
    pub pen: f64,
    pub reg: f64,
}

/// One Adam stage of the fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageOptions {
    /// Adam steps (the loss is evaluated once more after the last).
    pub iterations: u32,
    pub lr: f64,
    /// The weights before the penetration switch.
    pub weights: LossWeights,
    /// The penetration weight from iteration `penetration_switch` on (0-based).
    pub late_penetration: f64,
    pub penetration_switch: u32,
}

/// The numbers of the fit (defaults: the paper's, supplement S2.6).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspFitOptions {
    /// The fine stage: arms, fingers and `s_o`, squared pair distances.
    pub fine: StageOptions,
    /// The coarse stage, run first when two or more hands are refined (and `iterations > 0`):
    /// arm chains only, plain pair distances.
    pub coarse: StageOptions,
    /// The range `[lo, hi]` of `s_o`.
    pub object_scale: (f64, f64),
    /// The compliance margin `ε` of the penetration term, mm.
    pub penetration_epsilon_mm: f64,
    /// `λ` of the arm groups and of the finger groups of the regulariser.
    pub reg_arms: f64,
    pub reg_fingers: f64,
    /// The finger barrier's threshold `τ` (degrees), power `p` and scale `α`.
    pub finger_barrier_deg: f64,
    pub finger_barrier_power: f64,
    pub finger_barrier_scale: f64,
    /// `λ_lim` of the anatomical joint-limit prior in the regulariser (0: off).
    pub joint_limits: f64,
    /// `λ_h` of the hinge prior in the regulariser (0: off): `λ_h Σ_fingers H(θ_k)`, the
    /// abduction and twist of the joints that have none of their own ([`JointLimit::hinge`]).
    ///
    /// [`JointLimit::hinge`]: crate::body::limits::JointLimit::hinge
    pub hinge_prior: f64,
    /// Fine stage: the finger keypoints mapped by the 2D similarity that takes the palm's
    /// keypoints onto its projections at the stage's start (`Problem::align_finger_targets`).
    pub align_keypoints: bool,
    /// `λ_s` of the object-size anchor `λ_s (ln s_o)²` in the regulariser (0: off).
    pub object_scale_anchor: f64,
    /// The per-finger barrier from the evidence (fine stage; see the module docs).
    pub evidence: EvidenceOptions,
    /// Fine stage: keep the best iterate under which no hand's contact plausibility (the
    /// grid's CPP, see the module docs) falls below its value at the stage's start.
    pub contact_guard: bool,
    /// The barrier's threshold `τ` (degrees) for the joints of a closing finger.
    pub closing_barrier_deg: f64,
    /// Joints pinned at their starting rotation (the editor's locks): their parameters get no
    /// update in either stage, so they come back bit-identical.
    pub fixed: FixedJoints,
}

/// Which fingers the fine stage lets follow their keypoints: a finger whose palm-aligned
/// keypoints disagree with its projection at the stage's start by more than the keypoints' noise
/// gets the barrier threshold `barrier_deg` instead of `τ` and its keypoints' weight times
/// `keypoint_gain`; the others keep both (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvidenceOptions {
    /// The loosened barrier's threshold, degrees (0: the rule is off).
    pub barrier_deg: f64,
    /// Factor on the keypoint weights of a loosened finger's joints.
    pub keypoint_gain: f64,
    /// A finger disagrees when its RMS keypoint residual exceeds this many times the noise
    /// estimated from the palm alignment's residual…
    pub noise_factor: f64,
    /// …and this floor, px.
    pub floor_px: f64,
}

impl EvidenceOptions {
    /// The rule off.
    pub const OFF: Self = Self { barrier_deg: 0.0, keypoint_gain: 1.0, noise_factor: 3.0, floor_px: 4.0 };
}

/// A per-hand mask of the refined joints whose rotations the fit must not change: bit `k` of a
/// side is joint `k` of the hand's list (0 shoulder, 1 elbow, 2 wrist, then `3 + mano_index`
/// of each finger joint, [`Finger::mano_index`] · 3 + level − 1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FixedJoints {
    /// Left, right.
    bits: [u32; 2],
}

impl FixedJoints {
    /// No joint pinned.
    pub const NONE: Self = Self { bits: [0; 2] };

    fn slot(side: Side) -> usize {
        match side {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    /// Pins the three joints of `finger` of `side`.
    pub fn fix_finger(&mut self, side: Side, finger: Finger) {
        let first = 3 + 3 * finger.mano_index();
        self.bits[Self::slot(side)] |= 0b111 << first;
    }

    /// Pins the wrist of `side`.
    pub fn fix_wrist(&mut self, side: Side) {
        self.bits[Self::slot(side)] |= 1 << 2;
    }

    /// Whether joint `k` of `side`'s list (see the type docs) is pinned.
    pub fn is_fixed(&self, side: Side, k: usize) -> bool {
        k < 32 && self.bits[Self::slot(side)] & (1 << k) != 0
    }

    pub fn is_empty(&self) -> bool {
        self.bits == [0; 2]
    }
}

impl Default for GraspFitOptions {
    fn default() -> Self {
        Self {
            fine: StageOptions {
                iterations: 500,
                lr: 3e-3,
                weights: LossWeights { kp: 0.01, cont: 3e4, pen: 3e3, reg: 100.0 },
                late_penetration: 1.5e4,
                penetration_switch: 200,
            },
            coarse: StageOptions {
                iterations: 500,
                lr: 1e-2,
                weights: LossWeights { kp: 1.0, cont: 1e4, pen: 1e4, reg: 100.0 },
                late_penetration: 5e4,
                penetration_switch: 200,
            },
            object_scale: (0.95, 1.05),
            penetration_epsilon_mm: 2.0,
            reg_arms: 0.5,
            reg_fingers: 0.3,
            finger_barrier_deg: 3.0,
            finger_barrier_power: 4.0,
            finger_barrier_scale: 20.0,
            joint_limits: 0.0,
            hinge_prior: 0.0,
            align_keypoints: false,
            object_scale_anchor: 0.0,
            evidence: EvidenceOptions::OFF,
            contact_guard: false,
            closing_barrier_deg: 30.0,
            fixed: FixedJoints::NONE,
        }
    }
}

/// The two stages of the fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitStage {
    Coarse,
    Fine,
}

impl FitStage {
    pub fn name(self) -> &'static str {
        match self {
            Self::Coarse => "coarse",
            Self::Fine => "fine",
        }
    }

    /// The name of the stage's learning rate in messages (as the pipeline configuration has it).
    fn lr_name(self) -> &'static str {
        match self {
            Self::Coarse => "coarse_lr",
            Self::Fine => "lr",
        }
    }
}

impl std::fmt::Display for FitStage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why the fit could not run, or why a stage stopped early ([`StageFit::stopped`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GraspFitError {
    #[error("the SDF scale must be finite and > 0, got {0}")]
    BadSdfScale(f64),
    #[error("object scale range [{lo}, {hi}] must be positive and ordered")]
    BadObjectScaleRange { lo: f64, hi: f64 },
    #[error("{} must be positive, got {lr}", .stage.lr_name())]
    BadLearningRate { stage: FitStage, lr: f64 },
    #[error("penetration_epsilon_mm must be non-negative, got {0}")]
    BadPenetrationMargin(f64),
    #[error("finger_barrier_deg must be positive, got {0}")]
    BadFingerBarrier(f64),
    #[error("{field} must be finite and non-negative, got {value}")]
    BadEvidence { field: &'static str, value: f64 },
    #[error("the input pose is not finite")]
    PoseNotFinite,
    #[error("the {} hand is listed twice", .0.name())]
    HandListedTwice(Side),
    #[error(
        "{} hand: pair ({vertex}, object vertices {object_vertices:?}) out of range ({body_vertices} body \
         vertices, {object_len} object vertices)",
        .side.name()
    )]
    PairOutOfRange {
        side: Side,
        vertex: u32,
        object_vertices: [u32; 3],
        body_vertices: usize,
        object_len: usize,
    },
    #[error("{} hand: palm vertex {vertex} out of range ({body_vertices} body vertices)", .side.name())]
    PalmVertexOutOfRange { side: Side, vertex: u32, body_vertices: usize },
    #[error(
        "{stage} stage: non-finite loss at iteration {iteration} (kp {}, cont {}, pen {}, reg {})",
        .terms.kp, .terms.cont, .terms.pen, .terms.reg
    )]
    NonFiniteLoss { stage: FitStage, iteration: u32, terms: LossTerms },
    #[error("{stage} stage: non-finite gradient at iteration {iteration}")]
    NonFiniteGradient { stage: FitStage, iteration: u32 },
}

/// What the fit works on.
#[derive(Clone, Copy, Debug)]
pub struct GraspFitInputs<'a> {
    pub model: &'a BodyModel,
    /// `Θ⁰`, the pose the fit starts from.
    pub pose: &'a BodyPose,
    pub camera: &'a CameraIntrinsics,
    /// The camera-space object the hands' pairs point into.
    pub object: &'a TriMesh,
    /// The SDF grid of `object / sdf_scale`: the fit looks it up with the scale `sdf_scale · s_o`
    /// (Eq. S5), so one grid serves every seating depth.
    pub sdf: &'a SdfGrid,
    pub sdf_scale: f64,
    /// The contacting hands, each side at most once.
    pub hands: &'a [RefineHand],
}

/// How a hand's contact term was formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ContactTerm {
    /// Its fixed pairs.
    Pairs,
    /// Nearest-surface distance of its palm vertices (too few pairs, or none).
    Surface,
    /// Neither pairs nor palm vertices: no contact term.
    None,
}

/// Contact, penetration and reprojection of one hand at one iterate, measured with the fit's own
/// SDF grid.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HandMeasure {
    /// Mean pair distance `‖h_i − s_o o_j‖` (nearest-surface hands: mean `[S]₊` over the palm), mm.
    pub contact_mean_mm: f64,
    /// Deepest and mean depth of the penetrating hand-region vertices, mm, and their number.
    pub pd_max_mm: f64,
    pub pd_mean_mm: f64,
    pub penetrating: usize,
    /// Confidence-weighted RMS reprojection error of the 15 finger joints, px.
    pub finger_rms_px: f64,
}

/// What the fit did to one hand.
#[derive(Clone, Debug, PartialEq)]
pub struct HandFit {
    pub side: Side,
    pub contact: ContactTerm,
    /// Pairs in the contact term (0 unless [`ContactTerm::Pairs`]).
    pub pairs: usize,
    /// At the start of the fit and at its result.
    pub start: HandMeasure,
    pub end: HandMeasure,
    /// Largest rotation of a finger joint and of an arm joint away from the input pose, degrees.
    pub max_finger_rotation_deg: f64,
    pub max_arm_rotation_deg: f64,
    /// The fingers the evidence rule loosened (OpenPose order).
    pub evidence_fingers: Vec<Finger>,
}

/// One stage's losses and, when it stopped early, why.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageFit {
    pub curves: LossCurves,
    /// A non-finite loss or gradient ([`GraspFitError::NonFiniteLoss`],
    /// [`GraspFitError::NonFiniteGradient`]); the stage kept its best finite iterate.
    pub stopped: Option<GraspFitError>,
}

/// Result of [`fit_grasp`].
#[derive(Clone, Debug, PartialEq)]
pub struct GraspFit {
    /// The input pose with the refined arm and finger rotations.
    pub pose: BodyPose,
    /// `s_o`: the refined object is `s_o` times the camera-space input object.
    pub object_scale: f64,
    /// The coarse two-arm stage, when it ran.
    pub coarse: Option<StageFit>,
    pub fine: StageFit,
    /// In the order of the input hands.
    pub hands: Vec<HandFit>,
}

/// Refines the arms and fingers of `inputs.hands` and the object scale `s_o` (see the module
/// docs). Without hands the inputs are still checked, and the pose comes back unchanged with
/// `s_o = 1` (clamped into its range).
pub fn fit_grasp(inputs: &GraspFitInputs<'_>, options: &GraspFitOptions) -> Result<GraspFit, GraspFitError> {
    fit_grasp_with_progress(inputs, options, &mut |_| {})
}

/// [`fit_grasp`], calling `progress` with the fraction of the planned Adam steps (coarse stage,
/// when it runs, then fine) taken so far.
pub fn fit_grasp_with_progress(
    inputs: &GraspFitInputs<'_>,
    options: &GraspFitOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<GraspFit, GraspFitError> {
    let sdf_scale = inputs.sdf_scale;
    if !(sdf_scale.is_finite() && sdf_scale > 0.0) {
        return Err(GraspFitError::BadSdfScale(sdf_scale));
    }
    let mut problem = Problem::new(inputs, options)?;
    let (lo, hi) = options.object_scale;
    if inputs.hands.is_empty() {
        return Ok(GraspFit {
            pose: inputs.pose.clone(),
            object_scale: 1.0_f64.clamp(lo, hi),
            coarse: None,
            fine: StageFit::default(),
            hands: Vec::new(),
        });
    }
    let pose = inputs.pose;
    let mut ws = Workspace::new(inputs.model, pose, &problem);
    let mut params = problem.params_from_pose(pose);
    let start = problem.measure(&params, &mut ws);

    let run_coarse = problem.hands.len() >= 2 && options.coarse.iterations > 0;
    let coarse_steps = if run_coarse { options.coarse.iterations } else { 0 };
    let planned = f64::from(coarse_steps + options.fine.iterations).max(1.0);
    let coarse = if run_coarse {
        problem.set_reference(&params, &mut ws);
        let schedule = Schedule::coarse(&options.coarse);
        Some(problem.run_stage(&schedule, &mut params, &mut ws, &mut |t| progress(f64::from(t) / planned)))
    } else {
        None
    };
    problem.set_reference(&params, &mut ws);
    problem.align_finger_targets(&params, &mut ws, options.align_keypoints, &options.evidence);
    let fine = problem.run_stage(&Schedule::fine(&options.fine), &mut params, &mut ws, &mut |t| {
        progress(f64::from(coarse_steps + t) / planned)
    });

    let end = problem.measure(&params, &mut ws);
    let refined = problem.pose_from_params(pose, &params);
    let object_scale = problem.scale.value(params[problem.scale_index()]);
    let hands = problem
        .hands
        .iter()
        .zip(start.into_iter().zip(end))
        .map(|(hand, (start, end))| {
            let (max_arm_rotation_deg, max_finger_rotation_deg) =
                measure::max_rotations_deg(hand, pose, &refined);
            HandFit {
                side: hand.side,
                contact: hand.contact,
                pairs: hand.pairs.len(),
                start,
                end,
                max_finger_rotation_deg,
                max_arm_rotation_deg,
                evidence_fingers: hand.evidence_fingers.clone(),
            }
        })
        .collect();
    Ok(GraspFit { pose: refined, object_scale, coarse, fine, hands })
}
