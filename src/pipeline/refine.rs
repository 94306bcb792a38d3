//! Stage 10, contact-aware joint refinement (paper §3.4, Eq. 7–11; supplement S2.6, Eq. S5).
//!
//! Refines, for every contacting hand `g`, the shoulder, elbow and wrist rotations and the 15
//! finger rotations, together with one bounded object scalar `s_o` that multiplies the
//! camera-space object (`V_o' = s_o V_o`, which keeps every projected object point). The trunk and
//! the object orientation stay fixed.
//!
//! The objective is `L = w_kp L_kp + w_pen L_pen + w_reg L_reg + w_cont L_cont` with
//!
//! - `L_kp = Σ_g [Σ_i c_i ‖Π(J_gi) − p̂_gi‖² / (2 Σ_i c_i) + Σ_a ‖Π(A_ga) − Π(A⁰_ga)‖² / 6]`
//!   (pixels²): the hand's 15 SMPL-H finger joints against the WiLoR keypoints (OpenPose indices
//!   [`FINGER_JOINT_KEYPOINTS`], weighted by the keypoint confidences `c_i`; a keypoint with a
//!   non-finite position or a non-positive confidence is left out), plus the projected shoulder,
//!   elbow and wrist held at their projections in the stage's starting pose. "MSE" is the mean over
//!   coordinates, hence the factor 2 (3 joints × 2 for the arm).
//! - `L_cont = (1/|H|) Σ_g ℓ_g`, `ℓ_g = (1/|C_g|) Σ_{(i,j)} ‖h_i − s_o o_j‖²` over the fixed pairs
//!   (the coarse stage averages `‖·‖`, not squared). A hand flagged `nearest_surface` (too few
//!   pairs) uses its palm vertices instead: `ℓ_g = mean_v [S_{s_o}(v)]₊²` (coarse: `[S]₊`). Only the
//!   outside part is attracted — inside, the penetration term with its compliance margin decides,
//!   so the two terms never fight over the 2 mm margin. `|H|` counts the hands with a contact term.
//! - `L_pen = Σ_{v ∈ hand regions} [−S_{s_o}(v) − ε]₊²`, `S_s(p) = s S_0(p/s)` from the object
//!   SDF grid built once by the caller (Eq. S5, [`SdfGrid::scaled_value_and_gradient`]).
//! - `L_reg = Σ_r λ_r/n_r Σ_k [d_rk² + α_r B_r(d_rk)]`, `d` the geodesic angle between `R_k` and
//!   its value `R⁰_k` at the stage's start, `B(d) = ([d − τ]₊/τ)^p`; groups: each arm (shoulder,
//!   elbow, wrist; λ 0.5, no barrier) and the fingers of each hand (λ 0.3, τ 3°, p 4, α 20). `d` is
//!   taken from the quaternion of `R⁰ᵀR` with `atan2`, so `d²` is smooth at 0; its gradient is
//!   `∇_θ d² = 2 J_l(θ)ᵀ R⁰ φ`, `φ = log(R⁰ᵀR)`.
//!
//! Optimisation (Adam). With one contacting hand: the fine stage only, 500 iterations at lr
//! 3e-3 over both arm chains' and hands' rotations and `s_o`, weights (kp, pen, reg, cont) =
//! (0.01, 3e3 → 1.5e4 from iteration 200, 100, 3e4). With two: first the coarse stage (both arm
//! chains only, fingers and `s_o` frozen, 500 iterations at lr 1e-2, weights (1, 1e4 → 5e4, 100,
//! 1e4), mean pair distances), then the fine stage from its result. Each stage regularises
//! towards, and anchors the arm projections at, its own starting pose (for the fine stage after a
//! coarse stage: the coarse result), so the coarse stage's arm correction is not pulled back.
//!
//! `s_o` is parametrised as `s_o = lo + (hi − lo) σ(u)` (σ the logistic function), so it stays
//! inside `[lo, hi]` without clamping and its gradient never vanishes at a bound; `u` starts where
//! `s_o = 1` (clamped into the range).
//!
//! Each stage keeps its best iterate, the initial one included, judged by the stage's *final*
//! objective (the late penetration weight): losses before and after the weight switch are
//! otherwise not comparable, and the kept iterate can never be worse under that objective than
//! either the start or the last iterate. A non-finite loss or gradient ends the stage with its best
//! finite iterate and a warning.
//!
//! Gradients are analytic: the upstream gradients on posed hand vertices and joints, weighted,
//! go through one vector–Jacobian product per hand and iteration
//! ([`BodyModel::pose_vjp_with`]); forward kinematics is updated in place for the arm subtrees
//! only and vertices are skinned for the hand regions and pair vertices only. A hand vertex's SDF
//! is looked up only when a Lipschitz bound from its last look-up cannot rule out a depth beyond
//! the margin (exact: the loss and gradient are those of the full sum). Nothing is allocated inside
//! the iteration loop.
//!
//! Warnings: a hand still deeper than [`PENETRATION_WARN_MARGINS`] margins after refinement, `s_o`
//! within 2 % of the range from a bound, a hand without any contact term, a non-finite loss.

use glam::{Affine3A, DMat3, DQuat, DVec3, Vec2, Vec3, Vec3A};

use super::config::RefineConfig;
use super::hands::FINGER_JOINT_KEYPOINTS;
use super::{StageError, StageId, Warning};
use crate::body::{
    BodyModel, BodyPose, Joint, PoseGradient, PosedSkeleton, Side, SkinnedPoint, VjpScratch, so3,
};
use crate::geometry::{SdfGrid, SurfacePoint, TriMesh};
use crate::io::manifest::CameraIntrinsics;
use crate::optim::adam::Adam;

/// Joints refined per hand: shoulder, elbow, wrist, then the 15 finger joints in MANO order.
const JOINTS_PER_HAND: usize = 18;
/// Parameters per hand (axis-angle of each joint).
const PARAMS_PER_HAND: usize = 3 * JOINTS_PER_HAND;
/// Arm joints at the front of each hand's joint list.
const ARM_JOINTS: usize = 3;
/// Keypoint-like points per hand: the 15 finger joints, then shoulder, elbow, wrist.
const POINTS_PER_HAND: usize = 18;
/// Slack (m) for rounding in the bound that skips SDF look-ups of vertices far from the object.
const CULL_SLACK_M: f32 = 1e-6;
/// A refined hand whose deepest vertex is more than this many compliance margins (at least 1 mm
/// each) inside the object gets a warning.
pub const PENETRATION_WARN_MARGINS: f64 = 2.5;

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
}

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

fn stage_error(message: impl Into<String>) -> StageError {
    StageError { stage: StageId::Refine, message: message.into() }
}

fn warn(warnings: &mut Vec<Warning>, message: impl Into<String>) {
    warnings.push(Warning { stage: StageId::Refine, message: message.into() });
}

/// Refines the arms and fingers of the contacting `hands` and the object scale `s_o` (see the
/// module docs). `pose` is Θ⁰ after seating, `object` the seated camera-space object and `sdf`
/// its SDF grid.
#[allow(clippy::too_many_arguments)]
pub fn refine_grasp(
    model: &BodyModel,
    pose: &BodyPose,
    camera: &CameraIntrinsics,
    object: &TriMesh,
    sdf: &SdfGrid,
    hands: &[RefineHand],
    config: &RefineConfig,
    warnings: &mut Vec<Warning>,
) -> Result<RefineOutput, StageError> {
    refine_grasp_scaled(model, pose, camera, object, sdf, 1.0, hands, config, warnings)
}

/// [`refine_grasp`] with an SDF grid built for `object / sdf_scale` rather than for `object`: the
/// seated object is `N V_o` and the grid of `V_o` serves it unchanged through Eq. S5 with the scale
/// `N s_o` (so moving N in the editor never rebuilds the grid).
#[allow(clippy::too_many_arguments)]
pub fn refine_grasp_scaled(
    model: &BodyModel,
    pose: &BodyPose,
    camera: &CameraIntrinsics,
    object: &TriMesh,
    sdf: &SdfGrid,
    sdf_scale: f64,
    hands: &[RefineHand],
    config: &RefineConfig,
    warnings: &mut Vec<Warning>,
) -> Result<RefineOutput, StageError> {
    if !(sdf_scale.is_finite() && sdf_scale > 0.0) {
        return Err(StageError {
            stage: StageId::Refine,
            message: format!("the SDF scale must be finite and > 0, got {sdf_scale}"),
        });
    }
    let mut problem = Problem::new(model, pose, camera, object, sdf, hands, config)?;
    problem.sdf_base = sdf_scale as f32;
    let s0 = 1.0_f64.clamp(config.object_scale_lo, config.object_scale_hi);
    if hands.is_empty() {
        warn(warnings, "no contacting hand: nothing refined");
        return Ok(RefineOutput {
            pose: pose.clone(),
            object_scale: s0,
            coarse: None,
            fine: LossCurves::default(),
            iterations: 0,
            hands: Vec::new(),
        });
    }
    for (h, hand) in problem.hands.iter().enumerate() {
        if hand.contact == ContactKind::None {
            warn(
                warnings,
                format!(
                    "{} hand: no contact pairs and no palm vertices, refined without a contact term",
                    hands[h].side.name()
                ),
            );
        } else if hand.contact == ContactKind::Surface && !hands[h].nearest_surface {
            warn(
                warnings,
                format!("{} hand: no contact pairs, nearest-surface contact used", hands[h].side.name()),
            );
        }
    }
    let mut ws = Workspace::new(model, pose, &problem);
    let mut params = problem.params_from_pose(pose);
    let start = problem.measure(&params, &mut ws);

    let coarse = if problem.hands.len() >= 2 && config.coarse_iterations > 0 {
        problem.set_reference(&params, &mut ws);
        let schedule = Schedule::coarse(config);
        Some(problem.run_stage(&schedule, &mut params, &mut ws, warnings, "coarse"))
    } else {
        None
    };
    problem.set_reference(&params, &mut ws);
    let fine = problem.run_stage(&Schedule::fine(config), &mut params, &mut ws, warnings, "fine");

    let end = problem.measure(&params, &mut ws);
    let refined = problem.pose_from_params(pose, &params);
    let object_scale = problem.scale.value(params[problem.scale_index()]);
    let eps_mm = config.penetration_epsilon_mm;
    let mut out_hands = Vec::with_capacity(problem.hands.len());
    for (h, hand) in problem.hands.iter().enumerate() {
        let (a, b) = (&start[h], &end[h]);
        let rot = |k: usize| {
            let j = hand.joints[k];
            let r0 = DQuat::from_scaled_axis(pose.rotations.get(j).copied().unwrap_or(Vec3::ZERO).as_dvec3());
            let r1 = DQuat::from_scaled_axis(refined.rotations[j].as_dvec3());
            quat_log(r0.conjugate() * r1).length().to_degrees()
        };
        let max_arm_rotation_deg = (0..ARM_JOINTS).map(rot).fold(0.0, f64::max);
        let max_finger_rotation_deg = (ARM_JOINTS..JOINTS_PER_HAND).map(rot).fold(0.0, f64::max);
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
        out_hands.push(RefinedHand {
            side: hand.side,
            pairs: hand.pairs.len(),
            nearest_surface: hand.contact == ContactKind::Surface,
            contact_mean_mm: [a.contact_mean_mm, b.contact_mean_mm],
            pd_max_mm: [a.pd_max_mm, b.pd_max_mm],
            pd_mean_mm: [a.pd_mean_mm, b.pd_mean_mm],
            penetrating_vertices: [a.penetrating, b.penetrating],
            finger_rms_px: [a.finger_rms_px, b.finger_rms_px],
            max_finger_rotation_deg,
            max_arm_rotation_deg,
        });
    }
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
    let iterations = coarse.as_ref().map_or(0, |c| c.steps) + fine.steps;
    Ok(RefineOutput { pose: refined, object_scale, coarse, fine, iterations, hands: out_hands })
}

/// The bounded object scale `s = lo + (hi − lo) σ(u)`.
#[derive(Clone, Copy, Debug)]
struct ScaleParam {
    lo: f64,
    hi: f64,
}

impl ScaleParam {
    fn value(self, u: f64) -> f64 {
        self.lo + (self.hi - self.lo) * sigmoid(u)
    }

    /// `ds/du`.
    fn derivative(self, u: f64) -> f64 {
        let s = sigmoid(u);
        (self.hi - self.lo) * s * (1.0 - s)
    }

    /// The `u` of scale `s` (clamped into the open range).
    fn inverse(self, s: f64) -> f64 {
        let span = self.hi - self.lo;
        if span <= 0.0 {
            return 0.0;
        }
        let f = ((s - self.lo) / span).clamp(1e-6, 1.0 - 1e-6);
        (f / (1.0 - f)).ln()
    }
}

fn sigmoid(u: f64) -> f64 {
    1.0 / (1.0 + (-u).exp())
}

/// The weights of one iteration.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Weights {
    kp: f64,
    cont: f64,
    pen: f64,
    reg: f64,
}

impl Weights {
    fn total(&self, t: &LossTerms) -> f64 {
        self.kp * t.kp + self.cont * t.cont + self.pen * t.pen + self.reg * t.reg
    }
}

/// One stage's schedule.
#[derive(Clone, Copy, Debug)]
struct Schedule {
    iterations: u32,
    lr: f64,
    early: Weights,
    late_pen: f64,
    switch: u32,
    /// Squared pair distances (fine) or plain ones (coarse).
    squared: bool,
    fingers: bool,
    scale: bool,
}

impl Schedule {
    fn fine(c: &RefineConfig) -> Self {
        Self {
            iterations: c.iterations,
            lr: c.lr,
            early: Weights {
                kp: c.w_keypoints,
                cont: c.w_contact,
                pen: c.w_penetration,
                reg: c.w_regularisation,
            },
            late_pen: c.w_penetration_late,
            switch: c.penetration_switch,
            squared: true,
            fingers: true,
            scale: true,
        }
    }

    fn coarse(c: &RefineConfig) -> Self {
        Self {
            iterations: c.coarse_iterations,
            lr: c.coarse_lr,
            early: Weights {
                kp: c.coarse_w_keypoints,
                cont: c.coarse_w_contact,
                pen: c.coarse_w_penetration,
                reg: c.coarse_w_regularisation,
            },
            late_pen: c.coarse_w_penetration_late,
            switch: c.penetration_switch,
            squared: false,
            fingers: false,
            scale: false,
        }
    }

    /// The weights at iteration `t` (0-based: the paper's iterations 1–200 are `t < 200`).
    fn weights(&self, t: u32) -> Weights {
        if t < self.switch { self.early } else { self.final_weights() }
    }

    fn final_weights(&self) -> Weights {
        Weights { pen: self.late_pen, ..self.early }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ContactKind {
    Pairs,
    Surface,
    None,
}

/// One hand's fixed data.
#[derive(Clone, Debug)]
struct HandProblem {
    side: Side,
    /// Shoulder, elbow, wrist, 15 finger joints (model indices).
    joints: [usize; JOINTS_PER_HAND],
    /// Body-model vertices posed each iteration: the hand region, pair and palm vertices.
    vertices: Vec<u32>,
    /// Positions in `vertices` of the hand region (penetration).
    region: Vec<u32>,
    /// Pairs: position in `vertices`, unscaled object vertex.
    pairs: Vec<(u32, Vec3)>,
    /// Positions in `vertices` of the palm (nearest-surface contact).
    palm: Vec<u32>,
    contact: ContactKind,
    /// Finger joints (15) then shoulder, elbow, wrist.
    points: [SkinnedPoint; POINTS_PER_HAND],
    /// WiLoR keypoints for the fingers; the stage's starting projections for the arm.
    targets: [Vec2; POINTS_PER_HAND],
    /// MSE weights (0 for a keypoint left out).
    point_weights: [f32; POINTS_PER_HAND],
    /// `R⁰` of each joint (the stage's start).
    reference: [DQuat; JOINTS_PER_HAND],
}

/// Everything the loss needs, fixed over a run.
struct Problem<'a> {
    model: &'a BodyModel,
    camera: &'a CameraIntrinsics,
    sdf: &'a SdfGrid,
    /// The grid is of the object divided by this: lookups use the scale `sdf_base · s_o`.
    sdf_base: f32,
    hands: Vec<HandProblem>,
    /// Joints whose transforms depend on a refined rotation, ascending (parents first).
    dirty: Vec<usize>,
    epsilon: f32,
    /// A Lipschitz constant of the grid SDF (see [`grid_lipschitz`]), for skipping vertices that
    /// cannot be deeper than the margin.
    lipschitz: f32,
    scale: ScaleParam,
    reg_arms: f64,
    reg_fingers: f64,
    barrier_tau: f64,
    barrier_power: f64,
    barrier_alpha: f64,
    contact_hands: usize,
}

/// Reused buffers.
struct Workspace {
    skel: PosedSkeleton,
    posed: Vec<Vec3>,
    d_vertices: Vec<Vec3>,
    active_ids: Vec<u32>,
    active_grads: Vec<Vec3>,
    d_points: [Vec3; POINTS_PER_HAND],
    scratch: VjpScratch,
    vjp: PoseGradient,
    grad: Vec<f64>,
    /// Per hand and hand-region vertex: the unscaled-object point `q = v / s_o` and `S_0(q)` where
    /// its SDF was last evaluated (`−∞`: never).
    pen_cache: Vec<Vec<(Vec3, f32)>>,
}

impl Workspace {
    fn new(model: &BodyModel, pose: &BodyPose, problem: &Problem<'_>) -> Self {
        let n = problem.hands.iter().map(|h| h.vertices.len()).max().unwrap_or(0);
        Self {
            skel: model.forward(pose),
            posed: Vec::with_capacity(n),
            d_vertices: Vec::with_capacity(n),
            active_ids: Vec::with_capacity(n),
            active_grads: Vec::with_capacity(n),
            d_points: [Vec3::ZERO; POINTS_PER_HAND],
            scratch: VjpScratch::default(),
            vjp: PoseGradient::default(),
            grad: vec![0.0; problem.num_params()],
            pen_cache: problem
                .hands
                .iter()
                .map(|h| vec![(Vec3::ZERO, f32::NEG_INFINITY); h.region.len()])
                .collect(),
        }
    }
}

/// Per-hand measurements at one iterate.
#[derive(Clone, Copy, Debug, Default)]
struct HandMeasure {
    contact_mean_mm: f64,
    pd_max_mm: f64,
    pd_mean_mm: f64,
    penetrating: usize,
    finger_rms_px: f64,
}

/// The image point of `p` and the rows `∂u/∂p`, `∂v/∂p`; `None` behind the camera.
fn project_with_jacobian(camera: &CameraIntrinsics, p: Vec3) -> Option<(Vec2, Vec3, Vec3)> {
    let q = camera.project(p)?;
    let (fx, fy, z) = (camera.fx as f32, camera.fy as f32, p.z);
    let du = Vec3::new(fx / z, 0.0, -fx * p.x / (z * z));
    let dv = Vec3::new(0.0, fy / z, -fy * p.y / (z * z));
    Some((q, du, dv))
}

/// `log` of a unit quaternion as an axis-angle vector, angle in `[0, π]`, smooth at identity.
fn quat_log(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let n = v.length();
    if n < 1e-12 {
        return 2.0 * v / q.w.max(1e-300);
    }
    v * (2.0 * n.atan2(q.w) / n)
}

/// The left Jacobian of SO(3) in f64.
fn left_jacobian(theta: DVec3) -> DMat3 {
    let t2 = theta.length_squared();
    let (a, b) = if t2 < 1e-8 {
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t = t2.sqrt();
        ((1.0 - t.cos()) / t2, (t - t.sin()) / (t2 * t))
    };
    let k = DMat3::from_cols(
        DVec3::new(0.0, theta.z, -theta.y),
        DVec3::new(-theta.z, 0.0, theta.x),
        DVec3::new(theta.y, -theta.x, 0.0),
    );
    DMat3::IDENTITY + k * a + (k * k) * b
}

/// A Lipschitz constant of `sdf` over all of space: inside the box the trilinear interpolant's
/// gradient has components bounded by the largest node difference along each axis over a cell;
/// outside, the distance to the box (1-Lipschitz) is added.
fn grid_lipschitz(sdf: &SdfGrid) -> f32 {
    let [nx, ny, nz] = sdf.dims().map(|d| d as usize);
    let v = sdf.values();
    let mut m = [0f32; 3];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let n = i + nx * (j + ny * k);
                let c = v[n];
                if i + 1 < nx {
                    m[0] = m[0].max((v[n + 1] - c).abs());
                }
                if j + 1 < ny {
                    m[1] = m[1].max((v[n + nx] - c).abs());
                }
                if k + 1 < nz {
                    m[2] = m[2].max((v[n + nx * ny] - c).abs());
                }
            }
        }
    }
    let inside = Vec3::from_array(m).length() / sdf.cell_size();
    // Never below the true SDF's 1 (√3 for a sampled one) plus the outside term, and finite.
    if inside.is_finite() { inside.max(1.0) * 1.01 + 1.0 } else { f32::INFINITY }
}

/// Sets joint `j`'s rotation in `skel` (local rotation and pose feature; not the transforms).
fn set_joint_rotation(skel: &mut PosedSkeleton, j: usize, theta: Vec3) {
    skel.axis_angles[j] = theta;
    let r = so3::exp(theta);
    skel.local_rotations[j] = r;
    if j >= 1 && skel.pose_feature.len() >= 9 * j {
        let m = glam::Mat3::from(r) - glam::Mat3::IDENTITY;
        skel.pose_feature[9 * (j - 1)..9 * j].copy_from_slice(&m.transpose().to_cols_array());
    }
}

/// Recomputes the transforms of `dirty` (ascending) exactly as [`BodyModel::forward`] does.
fn update_transforms(model: &BodyModel, skel: &mut PosedSkeleton, dirty: &[usize]) {
    for &j in dirty {
        let a = match model.parents[j] {
            Some(p) => {
                let parent = skel.world_from_joint[p];
                Affine3A {
                    matrix3: parent.matrix3 * skel.local_rotations[j],
                    translation: parent
                        .transform_point3a(Vec3A::from(skel.rest_joints[j] - skel.rest_joints[p])),
                }
            }
            None => Affine3A {
                matrix3: skel.local_rotations[j],
                translation: skel.world_from_joint[j].translation,
            },
        };
        skel.world_from_joint[j] = a;
        skel.world_from_rest[j] = Affine3A {
            matrix3: a.matrix3,
            translation: a.translation - a.matrix3 * Vec3A::from(skel.rest_joints[j]),
        };
    }
}

impl<'a> Problem<'a> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &'a BodyModel,
        pose: &BodyPose,
        camera: &'a CameraIntrinsics,
        object: &TriMesh,
        sdf: &'a SdfGrid,
        hands: &[RefineHand],
        config: &RefineConfig,
    ) -> Result<Self, StageError> {
        let (lo, hi) = (config.object_scale_lo, config.object_scale_hi);
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return Err(stage_error(format!("object scale range [{lo}, {hi}] must be positive and ordered")));
        }
        for (name, lr) in [("lr", config.lr), ("coarse_lr", config.coarse_lr)] {
            if !(lr.is_finite() && lr > 0.0) {
                return Err(stage_error(format!("{name} must be positive, got {lr}")));
            }
        }
        let eps = config.penetration_epsilon_mm;
        if !(eps.is_finite() && eps >= 0.0) {
            return Err(stage_error(format!("penetration_epsilon_mm must be non-negative, got {eps}")));
        }
        let tau = config.finger_barrier_deg.to_radians();
        if !(tau.is_finite() && tau > 0.0) {
            return Err(stage_error(format!(
                "finger_barrier_deg must be positive, got {}",
                config.finger_barrier_deg
            )));
        }
        if pose.rotations.iter().any(|r| !r.is_finite()) || !pose.translation.is_finite() {
            return Err(stage_error("the input pose is not finite"));
        }
        let nv = model.num_vertices();
        let no = object.positions.len();
        let mut dirty_flags = vec![false; model.num_joints()];
        let mut out = Vec::with_capacity(hands.len());
        for (h, hand) in hands.iter().enumerate() {
            let side = hand.side;
            if hands[..h].iter().any(|o| o.side == side) {
                return Err(stage_error(format!("the {} hand is listed twice", side.name())));
            }
            if let Some(&(v, o)) = hand.pairs.iter().find(|&&(v, o)| {
                v as usize >= nv
                    || o.vertices.iter().any(|&j| j as usize >= no)
                    || !o.weights.iter().all(|w| w.is_finite())
            }) {
                return Err(stage_error(format!(
                    "{} hand: pair ({v}, object vertices {:?}) out of range ({nv} body vertices, {no} object vertices)",
                    side.name(),
                    o.vertices
                )));
            }
            if let Some(&v) = hand.palm_vertices.iter().find(|&&v| v as usize >= nv) {
                return Err(stage_error(format!(
                    "{} hand: palm vertex {v} out of range ({nv} body vertices)",
                    side.name()
                )));
            }
            let hand_joints = model.hand_joints(side);
            let mut joints = [0usize; JOINTS_PER_HAND];
            joints[0] = model.joint(Joint::Shoulder(side));
            joints[1] = model.joint(Joint::Elbow(side));
            joints[2..].copy_from_slice(&hand_joints);
            for (j, flag) in dirty_flags.iter_mut().enumerate() {
                *flag |= model.is_ancestor_or_self(joints[0], j);
            }

            let contact = if !hand.pairs.is_empty() && !hand.nearest_surface {
                ContactKind::Pairs
            } else if !hand.palm_vertices.is_empty() {
                ContactKind::Surface
            } else if !hand.pairs.is_empty() {
                ContactKind::Pairs
            } else {
                ContactKind::None
            };
            let region_ids = model.hand_region(side);
            let mut vertices: Vec<u32> = region_ids.clone();
            if contact == ContactKind::Pairs {
                vertices.extend(hand.pairs.iter().map(|p| p.0));
            }
            if contact == ContactKind::Surface {
                vertices.extend_from_slice(&hand.palm_vertices);
            }
            vertices.sort_unstable();
            vertices.dedup();
            let local = |v: u32| vertices.binary_search(&v).expect("vertex listed") as u32;
            let region: Vec<u32> = region_ids.iter().map(|&v| local(v)).collect();
            let pairs: Vec<(u32, Vec3)> = if contact == ContactKind::Pairs {
                hand.pairs
                    .iter()
                    .map(|&(v, o)| (local(v), o.at(&object.positions).expect("checked above")))
                    .collect()
            } else {
                Vec::new()
            };
            let palm: Vec<u32> = if contact == ContactKind::Surface {
                let mut p: Vec<u32> = hand.palm_vertices.iter().map(|&v| local(v)).collect();
                p.sort_unstable();
                p.dedup();
                p
            } else {
                Vec::new()
            };

            let kp_points = model.hand_keypoint_points(side);
            let mut points = [SkinnedPoint::Joint(joints[0]); POINTS_PER_HAND];
            let mut targets = [Vec2::ZERO; POINTS_PER_HAND];
            let mut point_weights = [0f32; POINTS_PER_HAND];
            let valid = |i: usize| {
                let c = hand.confidences[i];
                c.is_finite() && c > 0.0 && hand.keypoints[i].is_finite()
            };
            let total_c: f32 =
                FINGER_JOINT_KEYPOINTS.iter().filter(|&&i| valid(i)).map(|&i| hand.confidences[i]).sum();
            for (k, &i) in FINGER_JOINT_KEYPOINTS.iter().enumerate() {
                points[k] = kp_points[i];
                if valid(i) && total_c > 0.0 {
                    targets[k] = hand.keypoints[i];
                    point_weights[k] = hand.confidences[i] / (2.0 * total_c);
                }
            }
            for a in 0..ARM_JOINTS {
                points[15 + a] = SkinnedPoint::Joint(joints[a]);
                point_weights[15 + a] = 1.0 / (2.0 * ARM_JOINTS as f32);
            }
            out.push(HandProblem {
                side,
                joints,
                vertices,
                region,
                pairs,
                palm,
                contact,
                points,
                targets,
                point_weights,
                reference: [DQuat::IDENTITY; JOINTS_PER_HAND],
            });
        }
        let dirty = dirty_flags.iter().enumerate().filter(|(_, d)| **d).map(|(j, _)| j).collect();
        let contact_hands = out.iter().filter(|h| h.contact != ContactKind::None).count();
        Ok(Self {
            model,
            camera,
            sdf,
            sdf_base: 1.0,
            hands: out,
            dirty,
            epsilon: (eps * 1e-3) as f32,
            lipschitz: grid_lipschitz(sdf),
            scale: ScaleParam { lo, hi },
            reg_arms: config.reg_arms,
            reg_fingers: config.reg_fingers,
            barrier_tau: tau,
            barrier_power: config.finger_barrier_power,
            barrier_alpha: config.finger_barrier_scale,
            contact_hands,
        })
    }

    fn num_params(&self) -> usize {
        PARAMS_PER_HAND * self.hands.len() + 1
    }

    fn scale_index(&self) -> usize {
        PARAMS_PER_HAND * self.hands.len()
    }

    fn params_from_pose(&self, pose: &BodyPose) -> Vec<f64> {
        let mut p = vec![0.0; self.num_params()];
        for (h, hand) in self.hands.iter().enumerate() {
            for (k, &j) in hand.joints.iter().enumerate() {
                let r = pose.rotations.get(j).copied().unwrap_or(Vec3::ZERO);
                for c in 0..3 {
                    p[PARAMS_PER_HAND * h + 3 * k + c] = f64::from(r[c]);
                }
            }
        }
        p[self.scale_index()] = self.scale.inverse(1.0);
        p
    }

    fn pose_from_params(&self, pose: &BodyPose, params: &[f64]) -> BodyPose {
        let mut out = pose.clone();
        for (h, hand) in self.hands.iter().enumerate() {
            for (k, &j) in hand.joints.iter().enumerate() {
                out.set_model_joint(j, joint_param(params, h, k));
            }
        }
        out
    }

    /// Poses `ws.skel` at `params`.
    fn set_skeleton(&self, params: &[f64], ws: &mut Workspace) {
        for (h, hand) in self.hands.iter().enumerate() {
            for (k, &j) in hand.joints.iter().enumerate() {
                set_joint_rotation(&mut ws.skel, j, joint_param(params, h, k));
            }
        }
        update_transforms(self.model, &mut ws.skel, &self.dirty);
    }

    /// Makes `params` the stage's start: the regularisation reference and the arm anchors.
    fn set_reference(&mut self, params: &[f64], ws: &mut Workspace) {
        self.set_skeleton(params, ws);
        for (h, hand) in self.hands.iter_mut().enumerate() {
            for k in 0..JOINTS_PER_HAND {
                hand.reference[k] = DQuat::from_scaled_axis(joint_param_f64(params, h, k));
            }
            for a in 0..ARM_JOINTS {
                let p = self.model.point_position(&ws.skel, hand.points[15 + a]);
                match self.camera.project(p) {
                    Some(q) => {
                        hand.targets[15 + a] = q;
                        hand.point_weights[15 + a] = 1.0 / (2.0 * ARM_JOINTS as f32);
                    }
                    None => hand.point_weights[15 + a] = 0.0,
                }
            }
        }
    }

    /// The loss terms at `params` under `w`; with `want_grad`, `∂(weighted total)/∂params` into
    /// `ws.grad` (all parameters, frozen ones included).
    fn evaluate(
        &self,
        params: &[f64],
        w: Weights,
        squared: bool,
        ws: &mut Workspace,
        want_grad: bool,
    ) -> LossTerms {
        self.set_skeleton(params, ws);
        let u = params[self.scale_index()];
        let s = self.scale.value(u);
        // The grid's scale; ∂/∂s_o = sdf_base · ∂/∂(scale), applied to `d_ds` below.
        let sf = s as f32 * self.sdf_base;
        let base = f64::from(self.sdf_base);
        let mut terms = LossTerms::default();
        let mut d_s = 0.0f64;
        let w_cont_hand = if self.contact_hands > 0 { w.cont / self.contact_hands as f64 } else { 0.0 };
        let (w_pen, w_kp) = (w.pen as f32, w.kp as f32);
        for (h, hand) in self.hands.iter().enumerate() {
            self.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed);
            ws.d_vertices.clear();
            ws.d_vertices.resize(hand.vertices.len(), Vec3::ZERO);

            // Penetration.
            // S_s(v) = s S_0(v/s) ≥ s (S_0(q₀) − L ‖v/s − q₀‖): a vertex whose bound clears the
            // margin contributes nothing and is not looked up (exact, only faster).
            let mut pen = 0.0f64;
            let inv_s = 1.0 / sf;
            let cache = &mut ws.pen_cache[h];
            for (slot, &li) in cache.iter_mut().zip(&hand.region) {
                let v = ws.posed[li as usize];
                let q = v * inv_s;
                let (q0, d0) = *slot;
                if sf * (d0 - self.lipschitz * (q - q0).length() - CULL_SLACK_M) >= -self.epsilon {
                    continue;
                }
                let sd = self.sdf.scaled_value_and_gradient(v, sf);
                *slot = (q, sd.value * inv_s);
                let depth = -sd.value - self.epsilon;
                if depth > 0.0 {
                    pen += f64::from(depth * depth);
                    let g = -2.0 * depth;
                    ws.d_vertices[li as usize] += (w_pen * g) * sd.grad_p;
                    d_s += w.pen * base * f64::from(g * sd.d_ds);
                }
            }
            terms.pen += pen;

            // Contact.
            let wc = w_cont_hand as f32;
            let mut cont = 0.0f64;
            match hand.contact {
                ContactKind::Pairs => {
                    let inv_n = 1.0 / hand.pairs.len() as f32;
                    for &(li, o) in &hand.pairs {
                        // The pairs' object vertices are of the seated mesh itself: s_o alone.
                        let diff = ws.posed[li as usize] - s as f32 * o;
                        if squared {
                            cont += f64::from(diff.length_squared() * inv_n);
                            let g = (2.0 * inv_n) * diff;
                            ws.d_vertices[li as usize] += wc * g;
                            d_s -= w_cont_hand * f64::from(g.dot(o));
                        } else {
                            let r = diff.length();
                            cont += f64::from(r * inv_n);
                            if r > 1e-12 {
                                let g = (inv_n / r) * diff;
                                ws.d_vertices[li as usize] += wc * g;
                                d_s -= w_cont_hand * f64::from(g.dot(o));
                            }
                        }
                    }
                }
                ContactKind::Surface => {
                    let inv_n = 1.0 / hand.palm.len() as f32;
                    for &li in &hand.palm {
                        let sd = self.sdf.scaled_value_and_gradient(ws.posed[li as usize], sf);
                        if sd.value > 0.0 {
                            let g = if squared {
                                cont += f64::from(sd.value * sd.value * inv_n);
                                2.0 * sd.value * inv_n
                            } else {
                                cont += f64::from(sd.value * inv_n);
                                inv_n
                            };
                            ws.d_vertices[li as usize] += (wc * g) * sd.grad_p;
                            d_s += w_cont_hand * base * f64::from(g * sd.d_ds);
                        }
                    }
                }
                ContactKind::None => {}
            }
            if hand.contact != ContactKind::None {
                terms.cont += cont / self.contact_hands as f64;
            }

            // Keypoints: fingers against WiLoR, arm against its starting projection.
            let mut kp = 0.0f64;
            for k in 0..POINTS_PER_HAND {
                ws.d_points[k] = Vec3::ZERO;
                let wk = hand.point_weights[k];
                if wk <= 0.0 {
                    continue;
                }
                let x = self.model.point_position(&ws.skel, hand.points[k]);
                let Some((q, du, dv)) = project_with_jacobian(self.camera, x) else { continue };
                let r = q - hand.targets[k];
                kp += f64::from(wk * r.length_squared());
                ws.d_points[k] = (w_kp * 2.0 * wk) * (r.x * du + r.y * dv);
            }
            terms.kp += kp;

            // Regularisation (f64).
            let mut reg = 0.0f64;
            let base = PARAMS_PER_HAND * h;
            for k in 0..JOINTS_PER_HAND {
                let finger = k >= ARM_JOINTS;
                let (lambda, n) = if finger {
                    (self.reg_fingers, (JOINTS_PER_HAND - ARM_JOINTS) as f64)
                } else {
                    (self.reg_arms, ARM_JOINTS as f64)
                };
                let scale = lambda / n;
                if scale == 0.0 {
                    if want_grad {
                        for c in 0..3 {
                            ws.grad[base + 3 * k + c] = 0.0;
                        }
                    }
                    continue;
                }
                let theta = joint_param_f64(params, h, k);
                let r0 = hand.reference[k];
                let phi = quat_log(r0.conjugate() * DQuat::from_scaled_axis(theta));
                let d = phi.length();
                let mut value = d * d;
                // ∂value/∂φ direction: 2φ for d², α B'(d) φ/d for the barrier.
                let mut coef = 2.0;
                if finger && self.barrier_alpha != 0.0 && d > self.barrier_tau {
                    let x = (d - self.barrier_tau) / self.barrier_tau;
                    value += self.barrier_alpha * x.powf(self.barrier_power);
                    let db = self.barrier_power / self.barrier_tau * x.powf(self.barrier_power - 1.0);
                    coef += self.barrier_alpha * db / d;
                }
                reg += scale * value;
                if want_grad {
                    let g = left_jacobian(theta).transpose() * (r0 * (coef * phi)) * (w.reg * scale);
                    for c in 0..3 {
                        ws.grad[base + 3 * k + c] = g[c];
                    }
                }
            }
            terms.reg += reg;

            if want_grad {
                ws.active_ids.clear();
                ws.active_grads.clear();
                for (&v, &g) in hand.vertices.iter().zip(&ws.d_vertices) {
                    if g != Vec3::ZERO {
                        ws.active_ids.push(v);
                        ws.active_grads.push(g);
                    }
                }
                self.model.pose_vjp_with(
                    &ws.skel,
                    &ws.active_ids,
                    &ws.active_grads,
                    &hand.points,
                    &ws.d_points,
                    &hand.joints,
                    &mut ws.scratch,
                    &mut ws.vjp,
                );
                for (k, r) in ws.vjp.rotations.iter().enumerate() {
                    for c in 0..3 {
                        ws.grad[base + 3 * k + c] += f64::from(r[c]);
                    }
                }
            }
        }
        terms.total = w.total(&terms);
        if want_grad {
            let i = self.scale_index();
            ws.grad[i] = d_s * self.scale.derivative(u);
        }
        terms
    }

    /// Runs one stage from `params`, leaving its best iterate in `params`.
    fn run_stage(
        &self,
        schedule: &Schedule,
        params: &mut [f64],
        ws: &mut Workspace,
        warnings: &mut Vec<Warning>,
        name: &str,
    ) -> LossCurves {
        let n = params.len();
        let cap = schedule.iterations as usize + 1;
        let mut curves = LossCurves {
            total: Vec::with_capacity(cap),
            kp: Vec::with_capacity(cap),
            cont: Vec::with_capacity(cap),
            pen: Vec::with_capacity(cap),
            reg: Vec::with_capacity(cap),
            ..LossCurves::default()
        };
        let mut adam = Adam::new(n, schedule.lr);
        let mut best = params.to_vec();
        let mut best_value = f64::INFINITY;
        let final_w = schedule.final_weights();
        let scale_index = self.scale_index();
        let frozen = |i: usize| {
            if i == scale_index {
                !schedule.scale
            } else {
                !schedule.fingers && (i % PARAMS_PER_HAND) >= 3 * ARM_JOINTS
            }
        };
        for t in 0..=schedule.iterations {
            let w = schedule.weights(t);
            let want_grad = t < schedule.iterations;
            let terms = self.evaluate(params, w, schedule.squared, ws, want_grad);
            let finite =
                [terms.kp, terms.cont, terms.pen, terms.reg, terms.total].iter().all(|x| x.is_finite());
            if !finite {
                warn(
                    warnings,
                    format!(
                        "{name} stage: non-finite loss at iteration {t} (kp {}, cont {}, pen {}, reg {}); \
                         kept the best finite iterate",
                        terms.kp, terms.cont, terms.pen, terms.reg
                    ),
                );
                curves.stopped_early = true;
                break;
            }
            curves.total.push(terms.total as f32);
            curves.kp.push(terms.kp as f32);
            curves.cont.push(terms.cont as f32);
            curves.pen.push(terms.pen as f32);
            curves.reg.push(terms.reg as f32);
            let summary = LossTerms { total: final_w.total(&terms), ..terms };
            if t == 0 {
                curves.start = summary;
            }
            curves.end = summary;
            if summary.total < best_value {
                best_value = summary.total;
                best.copy_from_slice(params);
                curves.best = summary;
                curves.best_iteration = t as usize;
            }
            if !want_grad {
                break;
            }
            for (i, g) in ws.grad.iter_mut().enumerate() {
                if frozen(i) {
                    *g = 0.0;
                }
            }
            if ws.grad.iter().any(|g| !g.is_finite()) {
                warn(
                    warnings,
                    format!(
                        "{name} stage: non-finite gradient at iteration {t}; kept the best finite iterate"
                    ),
                );
                curves.stopped_early = true;
                break;
            }
            adam.step(params, &ws.grad);
            curves.steps += 1;
        }
        // The start when nothing beat it (a non-finite selection objective included).
        params.copy_from_slice(&best);
        curves
    }

    /// Contact, penetration and keypoint measurements per hand at `params`.
    fn measure(&self, params: &[f64], ws: &mut Workspace) -> Vec<HandMeasure> {
        self.set_skeleton(params, ws);
        let s = self.scale.value(params[self.scale_index()]) as f32 * self.sdf_base;
        let mut out = Vec::with_capacity(self.hands.len());
        for hand in &self.hands {
            self.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed);
            let mut m = HandMeasure::default();
            let mut depth_sum = 0.0;
            for &li in &hand.region {
                let d = -f64::from(self.sdf.scaled_value_and_gradient(ws.posed[li as usize], s).value);
                if d > 0.0 {
                    m.penetrating += 1;
                    depth_sum += d;
                    m.pd_max_mm = m.pd_max_mm.max(1e3 * d);
                }
            }
            if m.penetrating > 0 {
                m.pd_mean_mm = 1e3 * depth_sum / m.penetrating as f64;
            }
            m.contact_mean_mm = match hand.contact {
                ContactKind::Pairs => {
                    1e3 * hand
                        .pairs
                        .iter()
                        .map(|&(li, o)| f64::from((ws.posed[li as usize] - s * o).length()))
                        .sum::<f64>()
                        / hand.pairs.len() as f64
                }
                ContactKind::Surface => {
                    1e3 * hand
                        .palm
                        .iter()
                        .map(|&li| {
                            f64::from(
                                self.sdf.scaled_value_and_gradient(ws.posed[li as usize], s).value.max(0.0),
                            )
                        })
                        .sum::<f64>()
                        / hand.palm.len() as f64
                }
                ContactKind::None => 0.0,
            };
            let (mut se, mut wsum) = (0.0f64, 0.0f64);
            for k in 0..15 {
                let wk = f64::from(hand.point_weights[k]);
                if wk <= 0.0 {
                    continue;
                }
                let x = self.model.point_position(&ws.skel, hand.points[k]);
                if let Some(q) = self.camera.project(x) {
                    se += wk * f64::from((q - hand.targets[k]).length_squared());
                    wsum += wk;
                }
            }
            m.finger_rms_px = if wsum > 0.0 { (se / wsum).sqrt() } else { 0.0 };
            out.push(m);
        }
        out
    }
}

fn joint_param(params: &[f64], h: usize, k: usize) -> Vec3 {
    joint_param_f64(params, h, k).as_vec3()
}

fn joint_param_f64(params: &[f64], h: usize, k: usize) -> DVec3 {
    let i = PARAMS_PER_HAND * h + 3 * k;
    DVec3::new(params[i], params[i + 1], params[i + 2])
}

#[cfg(test)]
mod tests {
    use std::sync::OnceLock;

    use super::*;
    use crate::geometry::{MeshSdf, SdfGridOptions};
    use crate::metrics::{SignedDistanceToMesh, contact_metrics};
    use crate::synth::noise::NoisePreset;
    use crate::synth::scene::{HandsChoice, SynthOptions, SynthScene, generate};

    struct Fixture {
        model: BodyModel,
        scene: SynthScene,
        sdf: SdfGrid,
        hands: Vec<RefineHand>,
    }

    /// Hand-region vertices within 5 mm of the surface, each paired with its nearest object vertex
    /// not taken yet (closest first), when that is within 6 mm.
    fn true_pairs(
        model: &BodyModel,
        pose: &BodyPose,
        side: Side,
        object: &TriMesh,
    ) -> Vec<(u32, SurfacePoint)> {
        let sdf = MeshSdf::new(object).unwrap();
        let region = model.hand_region(side);
        let mut posed = Vec::new();
        model.posed_vertices_of(&model.forward(pose), &region, &mut posed);
        let nearest = |p: Vec3, taken: &[bool]| {
            object
                .positions
                .iter()
                .enumerate()
                .filter(|(j, _)| !taken[*j])
                .map(|(j, o)| (j, (*o - p).length()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
        };
        let none = vec![false; object.positions.len()];
        let mut cands: Vec<(f32, usize)> = posed
            .iter()
            .enumerate()
            .filter(|(_, p)| sdf.signed_distance(**p).abs() <= 0.005)
            .filter_map(|(i, p)| nearest(*p, &none).map(|(_, d)| (d, i)))
            .collect();
        cands.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut taken = none;
        let mut pairs = Vec::new();
        for (_, i) in cands {
            if let Some((j, d)) = nearest(posed[i], &taken)
                && d <= 0.006
            {
                taken[j] = true;
                pairs.push((region[i], SurfacePoint::vertex(j as u32)));
            }
        }
        pairs
    }

    fn build(choice: HandsChoice) -> Fixture {
        let model = BodyModel::builtin_makehuman().unwrap();
        let opts = SynthOptions {
            object: "ball".into(),
            seed: 3,
            hands: choice,
            noise: NoisePreset::None,
            pose_init: false,
            amodal: true,
        };
        let scene = generate(&model, &opts).unwrap();
        let sdf = SdfGrid::build(&scene.object_camera, SdfGridOptions::default()).unwrap();
        let hands = scene
            .hands
            .iter()
            .map(|h| RefineHand {
                side: h.side,
                keypoints: h.true_keypoints,
                confidences: [1.0; 21],
                pairs: true_pairs(&model, &scene.body_pose, h.side, &scene.object_camera),
                nearest_surface: false,
                palm_vertices: Vec::new(),
            })
            .collect();
        Fixture { model, scene, sdf, hands }
    }

    fn right() -> &'static Fixture {
        static F: OnceLock<Fixture> = OnceLock::new();
        F.get_or_init(|| build(HandsChoice::Right))
    }

    fn both() -> &'static Fixture {
        static F: OnceLock<Fixture> = OnceLock::new();
        F.get_or_init(|| build(HandsChoice::Both))
    }

    /// `mesh` scaled by `k` about its box centre.
    fn scaled_about_centre(mesh: &TriMesh, k: f32) -> TriMesh {
        let c = mesh.aabb().unwrap().center();
        TriMesh::new(mesh.positions.iter().map(|&p| c + k * (p - c)).collect(), mesh.triangles.clone())
    }

    /// Every finger joint of `side` rotated `deg` degrees back towards rest (not past it).
    fn opened(model: &BodyModel, pose: &BodyPose, side: Side, deg: f32) -> BodyPose {
        let mut p = pose.clone();
        for j in Joint::hand(side) {
            let t = p.get(model, j);
            let a = t.length();
            let k = if a > 0.0 { (a - deg.to_radians()).max(0.0) / a } else { 0.0 };
            p.set(model, j, t * k);
        }
        p
    }

    fn hand_vertices(model: &BodyModel, pose: &BodyPose, side: Side) -> Vec<Vec3> {
        let mut v = Vec::new();
        model.posed_vertices_of(&model.forward(pose), &model.hand_region(side), &mut v);
        v
    }

    /// Fingers with a vertex within 2 mm of the object (or inside).
    fn fingers_in_contact(
        model: &BodyModel,
        pose: &BodyPose,
        side: Side,
        object: &SignedDistanceToMesh,
    ) -> usize {
        let skel = model.forward(pose);
        let region = model.hand_region(side);
        crate::body::Finger::MANO_ORDER
            .iter()
            .filter(|&&finger| {
                let joints: Vec<usize> = (1..=3).map(|l| model.hand_joint(side, finger, l)).collect();
                region.iter().any(|&v| {
                    let inf = &model.weights[v as usize];
                    let on: f32 = inf.iter().filter(|(j, _)| joints.contains(j)).map(|(_, w)| w).sum();
                    on > 0.5 && object.signed_distance(model.posed_vertex(&skel, v as usize)) < 0.002
                })
            })
            .count()
    }

    /// Largest displacement of the refined arm joints and hand keypoints.
    fn max_joint_motion_mm(model: &BodyModel, a: &BodyPose, b: &BodyPose, sides: &[Side]) -> f64 {
        let (sa, sb) = (model.forward(a), model.forward(b));
        let mut m = 0.0f64;
        for &side in sides {
            for j in [Joint::Shoulder(side), Joint::Elbow(side), Joint::Wrist(side)] {
                let j = model.joint(j);
                m = m.max(f64::from((sa.joint_position(j) - sb.joint_position(j)).length()));
            }
            for (p, q) in model.hand_keypoints(&sa, side).iter().zip(model.hand_keypoints(&sb, side)) {
                m = m.max(f64::from((*p - q).length()));
            }
        }
        1e3 * m
    }

    fn pose_is_finite(p: &BodyPose) -> bool {
        p.rotations.iter().all(|r| r.is_finite()) && p.translation.is_finite()
    }

    #[test]
    fn incremental_kinematics_matches_forward() {
        let f = right();
        let pose0 = &f.scene.body_pose;
        let problem = Problem::new(
            &f.model,
            pose0,
            &f.scene.camera,
            &f.scene.object_camera,
            &f.sdf,
            &f.hands,
            &RefineConfig::default(),
        )
        .unwrap();
        let mut ws = Workspace::new(&f.model, pose0, &problem);
        let mut params = problem.params_from_pose(pose0);
        for (i, p) in params.iter_mut().enumerate().take(PARAMS_PER_HAND) {
            *p += 0.05 * ((i * 7 % 11) as f64 - 5.0) / 5.0;
        }
        problem.set_skeleton(&params, &mut ws);
        let full = f.model.forward(&problem.pose_from_params(pose0, &params));
        for j in 0..f.model.num_joints() {
            assert!(
                ws.skel.world_from_rest[j].abs_diff_eq(full.world_from_rest[j], 1e-6),
                "joint {j}: {:?} vs {:?}",
                ws.skel.world_from_rest[j],
                full.world_from_rest[j]
            );
        }
        assert!(problem.dirty.len() >= JOINTS_PER_HAND && problem.dirty.len() < f.model.num_joints());
    }

    /// Central differences of the weighted total, with the step actually seen after rounding
    /// the rotation to f32.
    fn fd(
        problem: &Problem<'_>,
        params: &[f64],
        w: Weights,
        squared: bool,
        ws: &mut Workspace,
        i: usize,
        h: f64,
    ) -> f64 {
        let mut p = params.to_vec();
        let is_rot = i != problem.scale_index();
        let (plus, minus) = if is_rot {
            (f64::from((params[i] + h) as f32), f64::from((params[i] - h) as f32))
        } else {
            (params[i] + h, params[i] - h)
        };
        p[i] = plus;
        let lp = problem.evaluate(&p, w, squared, ws, false).total;
        p[i] = minus;
        let lm = problem.evaluate(&p, w, squared, ws, false).total;
        (lp - lm) / (plus - minus)
    }

    /// Checks the gradient blocks of the arm joints, two finger joints and s_o.
    fn check_gradient(
        problem: &Problem<'_>,
        params: &[f64],
        w: Weights,
        squared: bool,
        ws: &mut Workspace,
        label: &str,
    ) {
        problem.evaluate(params, w, squared, ws, true);
        let grad = ws.grad.clone();
        // (label, first parameter, count, step)
        let groups = [
            ("shoulder", 0, 3, 1e-4),
            ("elbow", 3, 3, 1e-4),
            ("wrist", 6, 3, 2e-4),
            ("index1", 9, 3, 5e-4),
            ("thumb2", 9 + 3 * 13, 3, 5e-4),
            ("s_o", problem.scale_index(), 1, 2e-3),
        ];
        for (name, first, count, h) in groups {
            let a: Vec<f64> = grad[first..first + count].to_vec();
            let n: Vec<f64> =
                (first..first + count).map(|i| fd(problem, params, w, squared, ws, i, h)).collect();
            let err = a.iter().zip(&n).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
            let norm = n.iter().map(|y| y * y).sum::<f64>().sqrt();
            assert!(norm > 1e-9, "{label} {name}: zero gradient {n:?}");
            eprintln!("{label} {name}: relative error {:.2e}", err / norm);
            assert!(
                err <= 1e-2 * norm,
                "{label} {name}: analytic {a:?} vs numeric {n:?} (rel {})",
                err / norm
            );
        }
    }

    #[test]
    fn loss_gradient_matches_finite_differences() {
        let f = right();
        let pose0 = &f.scene.body_pose;
        // A slightly bigger object: hand vertices sit inside by more than the margin.
        let object = scaled_about_centre(&f.scene.object_camera, 1.1);
        let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
        let mut hands = f.hands.clone();
        for (i, k) in hands[0].keypoints.iter_mut().enumerate() {
            *k += Vec2::new(3.0 * (i as f32 * 0.7).sin(), 2.5 * (i as f32 * 1.3).cos());
        }
        let config = RefineConfig::default();
        let mut problem =
            Problem::new(&f.model, pose0, &f.scene.camera, &object, &sdf, &hands, &config).unwrap();
        let mut ws = Workspace::new(&f.model, pose0, &problem);
        let reference = problem.params_from_pose(pose0);
        problem.set_reference(&reference, &mut ws);
        // Away from the reference: arm by ~2°, fingers by ~6° (past the 3° barrier), s_o ≠ 1.
        let mut params = reference.clone();
        for k in 0..JOINTS_PER_HAND {
            let mag = if k < ARM_JOINTS { 0.035 } else { 0.1 };
            for c in 0..3 {
                params[3 * k + c] += mag * ((3 * k + c) as f64 * 2.1).sin() / 3f64.sqrt();
            }
        }
        params[problem.scale_index()] = 0.4;
        // The terms are all active.
        problem.set_skeleton(&params, &mut ws);
        let s = problem.scale.value(0.4) as f32;
        let hand = &problem.hands[0];
        f.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed);
        let inside = hand
            .region
            .iter()
            .filter(|&&li| sdf.scaled_value_and_gradient(ws.posed[li as usize], s).value < -problem.epsilon)
            .count();
        assert!(inside >= 5, "only {inside} vertices deeper than the margin");
        let beyond = (ARM_JOINTS..JOINTS_PER_HAND)
            .filter(|&k| {
                quat_log(
                    hand.reference[k].conjugate() * DQuat::from_scaled_axis(joint_param_f64(&params, 0, k)),
                )
                .length()
                    > problem.barrier_tau
            })
            .count();
        assert!(beyond >= 10, "only {beyond} finger joints past the barrier");

        let fine = Schedule::fine(&config).weights(0);
        check_gradient(&problem, &params, fine, true, &mut ws, "fine");
        let coarse = Schedule::coarse(&config).final_weights();
        check_gradient(&problem, &params, coarse, false, &mut ws, "coarse");
        // Each term alone.
        let zero = Weights { kp: 0.0, cont: 0.0, pen: 0.0, reg: 0.0 };
        for (label, w) in [
            ("kp", Weights { kp: 1.0, ..zero }),
            ("cont", Weights { cont: 1.0, ..zero }),
            ("pen", Weights { pen: 1.0, ..zero }),
        ] {
            problem.evaluate(&params, w, true, &mut ws, true);
            let a = ws.grad[9..12].to_vec();
            let n: Vec<f64> = (9..12).map(|i| fd(&problem, &params, w, true, &mut ws, i, 5e-4)).collect();
            let err = a.iter().zip(&n).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
            let norm = n.iter().map(|y| y * y).sum::<f64>().sqrt();
            assert!(err <= 1e-2 * norm, "{label} alone: {a:?} vs {n:?}");
        }
        // Regularisation alone, arm (no barrier) and finger (barrier), and smooth at d = 0.
        let w = Weights { reg: 1.0, ..zero };
        problem.evaluate(&params, w, true, &mut ws, true);
        let a = ws.grad.clone();
        for i in [0, 1, 2, 4, 10, 20, 40, 53] {
            let n = fd(&problem, &params, w, true, &mut ws, i, 1e-4);
            assert!((a[i] - n).abs() <= 1e-3 * n.abs().max(1e-3), "reg param {i}: {} vs {n}", a[i]);
        }
        let mut at_ref = reference.clone();
        at_ref[problem.scale_index()] = 0.4;
        let t = problem.evaluate(&at_ref, w, true, &mut ws, true);
        assert!(t.reg.abs() < 1e-12 && ws.grad.iter().all(|g| g.is_finite() && g.abs() < 1e-9), "{t:?}");
    }

    #[test]
    fn skipping_far_vertices_changes_nothing() {
        let f = right();
        let pose0 = &f.scene.body_pose;
        let object = scaled_about_centre(&f.scene.object_camera, 1.08);
        let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
        let config = RefineConfig::default();
        let mut problem =
            Problem::new(&f.model, pose0, &f.scene.camera, &object, &sdf, &f.hands, &config).unwrap();
        assert!(problem.lipschitz.is_finite() && problem.lipschitz >= 2.0, "{}", problem.lipschitz);
        let mut ws = Workspace::new(&f.model, pose0, &problem);
        let mut params = problem.params_from_pose(pose0);
        problem.set_reference(&params, &mut ws);
        let w = Schedule::fine(&config).weights(0);
        let mut skipped = 0;
        for step in 0..40 {
            let culled = problem.evaluate(&params, w, true, &mut ws, true);
            let culled_grad = ws.grad.clone();
            let mut fresh_ws = Workspace::new(&f.model, pose0, &problem);
            let fresh = problem.evaluate(&params, w, true, &mut fresh_ws, true);
            assert_eq!(culled, fresh, "step {step}");
            assert_eq!(culled_grad, fresh_ws.grad, "step {step}");
            // Vertices not looked up this time keep an older cached point.
            let s = problem.scale.value(params[problem.scale_index()]) as f32;
            skipped = problem.hands[0]
                .region
                .iter()
                .zip(&ws.pen_cache[0])
                .filter(|&(&li, &(q, _))| q != ws.posed[li as usize] * (1.0 / s))
                .count();
            // Drift every parameter by up to 0.005 per step (Adam's fine steps are ≤ lr = 0.003).
            for (i, p) in params.iter_mut().enumerate() {
                *p += 0.005 * ((i * 31 + step * 17) as f64).sin();
            }
        }
        let n = problem.hands[0].region.len();
        eprintln!("SDF look-ups skipped: {skipped} of {n}");
        assert!(skipped > n / 3, "only {skipped} of {n} skipped");
    }

    #[test]
    fn nearest_surface_gradient_matches_finite_differences() {
        let f = right();
        let pose0 = opened(&f.model, &f.scene.body_pose, Side::Right, 8.0);
        let mut hands = f.hands.clone();
        // Palm stand-ins: the pair vertices of the true grasp.
        hands[0].palm_vertices = hands[0].pairs.iter().map(|p| p.0).collect();
        hands[0].pairs.clear();
        hands[0].nearest_surface = true;
        let config = RefineConfig::default();
        let mut problem =
            Problem::new(&f.model, &pose0, &f.scene.camera, &f.scene.object_camera, &f.sdf, &hands, &config)
                .unwrap();
        assert_eq!(problem.hands[0].contact, ContactKind::Surface);
        let mut ws = Workspace::new(&f.model, &pose0, &problem);
        let mut params = problem.params_from_pose(&pose0);
        problem.set_reference(&params, &mut ws);
        params[problem.scale_index()] = -0.3;
        let zero = Weights { kp: 0.0, cont: 0.0, pen: 0.0, reg: 0.0 };
        let t = problem.evaluate(&params, Weights { cont: 1.0, ..zero }, true, &mut ws, false);
        assert!(t.cont > 1e-7, "palm not off the surface: {t:?}");
        for squared in [true, false] {
            check_gradient(&problem, &params, Weights { cont: 1.0, ..zero }, squared, &mut ws, "surface");
        }
    }

    #[test]
    fn opened_fingers_close_back_onto_the_object() {
        let f = right();
        let side = Side::Right;
        let pose0 = opened(&f.model, &f.scene.body_pose, side, 12.0);
        let object = SignedDistanceToMesh::new(&f.scene.object_camera).unwrap();
        let before = contact_metrics(&hand_vertices(&f.model, &pose0, side), &object);
        let fingers_before = fingers_in_contact(&f.model, &pose0, side, &object);
        let mut warnings = Vec::new();
        let out = refine_grasp(
            &f.model,
            &pose0,
            &f.scene.camera,
            &f.scene.object_camera,
            &f.sdf,
            &f.hands,
            &RefineConfig::default(),
            &mut warnings,
        )
        .unwrap();
        assert!(pose_is_finite(&out.pose) && out.object_scale.is_finite());
        assert!(out.coarse.is_none());
        assert_eq!(out.fine.total.len(), 501);
        assert_eq!(out.iterations, 500);
        let scaled = TriMesh::new(
            f.scene.object_camera.positions.iter().map(|&p| out.object_scale as f32 * p).collect(),
            f.scene.object_camera.triangles.clone(),
        );
        let object_after = SignedDistanceToMesh::new(&scaled).unwrap();
        let after = contact_metrics(&hand_vertices(&f.model, &out.pose, side), &object_after);
        let fingers_after = fingers_in_contact(&f.model, &out.pose, side, &object_after);
        let h = &out.hands[0];
        eprintln!(
            "opened: contact {:?} mm, loss {:.4e} -> {:.4e}, pd mean {:.2} -> {:.2} mm, max {:.2} -> {:.2}, \
             cpp {:.1} -> {:.1} %, fingers {fingers_before} -> {fingers_after}, s_o {:.4}, rot finger {:.1}° arm \
             {:.1}°, best it {}, warnings {warnings:?}",
            h.contact_mean_mm,
            out.fine.start.cont,
            out.fine.best.cont,
            before.pd_mean_mm,
            after.pd_mean_mm,
            before.pd_max_mm,
            after.pd_max_mm,
            before.cpp_percent,
            after.cpp_percent,
            out.object_scale,
            h.max_finger_rotation_deg,
            h.max_arm_rotation_deg,
            out.fine.best_iteration
        );
        assert!(out.fine.best.cont < 0.7 * out.fine.start.cont, "{:?}", out.fine);
        assert!(h.contact_mean_mm[1] < h.contact_mean_mm[0]);
        assert!(out.fine.best.total <= out.fine.start.total && out.fine.best.total <= out.fine.end.total);
        assert!(after.pd_mean_mm <= 3.0, "mean penetration {} mm", after.pd_mean_mm);
        assert!(fingers_after >= fingers_before, "{fingers_before} -> {fingers_after}");
        assert!(h.max_finger_rotation_deg > 1.0, "fingers did not move");
    }

    #[test]
    fn the_true_grasp_stays_put() {
        let f = right();
        let side = Side::Right;
        let pose0 = &f.scene.body_pose;
        let mut warnings = Vec::new();
        let out = refine_grasp(
            &f.model,
            pose0,
            &f.scene.camera,
            &f.scene.object_camera,
            &f.sdf,
            &f.hands,
            &RefineConfig::default(),
            &mut warnings,
        )
        .unwrap();
        let moved = max_joint_motion_mm(&f.model, pose0, &out.pose, &[side]);
        let scaled = TriMesh::new(
            f.scene.object_camera.positions.iter().map(|&p| out.object_scale as f32 * p).collect(),
            f.scene.object_camera.triangles.clone(),
        );
        let after = contact_metrics(
            &hand_vertices(&f.model, &out.pose, side),
            &SignedDistanceToMesh::new(&scaled).unwrap(),
        );
        eprintln!(
            "true grasp: {} pairs, joints moved {moved:.2} mm, cpp {:.1} -> {:.1} %, pd max {:.2} mm, s_o {:.4}, {:?}",
            f.hands[0].pairs.len(),
            f.scene.hands[0].contact.cpp_percent,
            after.cpp_percent,
            after.pd_max_mm,
            out.object_scale,
            out.hands[0]
        );
        assert!(f.hands[0].pairs.len() >= 20);
        assert!(moved < 3.0, "joints moved {moved} mm");
        assert!(after.cpp_percent >= 80.0, "CPP {}", after.cpp_percent);
        assert!(warnings.is_empty(), "{warnings:?}");
    }

    #[test]
    fn an_object_too_thick_to_hold_stays_finite_and_is_flagged() {
        let f = right();
        let object = scaled_about_centre(&f.scene.object_camera, 1.3);
        let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
        let mut warnings = Vec::new();
        let out = refine_grasp(
            &f.model,
            &f.scene.body_pose,
            &f.scene.camera,
            &object,
            &sdf,
            &f.hands,
            &RefineConfig::default(),
            &mut warnings,
        )
        .unwrap();
        let h = &out.hands[0];
        eprintln!("thick: {h:?}, s_o {}, warnings {warnings:?}", out.object_scale);
        assert!(pose_is_finite(&out.pose) && out.object_scale.is_finite());
        assert!(out.fine.total.iter().all(|x| x.is_finite()));
        assert!(h.pd_max_mm[0] > 10.0, "the thick object should start deep inside the hand");
        assert!(h.pd_max_mm[1] <= h.pd_max_mm[0]);
        let flagged = warnings.iter().any(|w| w.message.contains("penetrates"));
        assert_eq!(flagged, h.pd_max_mm[1] > PENETRATION_WARN_MARGINS * 2.0, "{warnings:?}");

        // No iterations to get out (refinement frees it within ten): flagged.
        let short = RefineConfig { iterations: 0, ..Default::default() };
        let mut warnings = Vec::new();
        let out = refine_grasp(
            &f.model,
            &f.scene.body_pose,
            &f.scene.camera,
            &object,
            &sdf,
            &f.hands,
            &short,
            &mut warnings,
        )
        .unwrap();
        assert!(pose_is_finite(&out.pose) && out.object_scale.is_finite());
        assert!(out.hands[0].pd_max_mm[1] > PENETRATION_WARN_MARGINS * 2.0, "{:?}", out.hands[0]);
        assert!(warnings.iter().any(|w| w.message.contains("penetrates")), "{warnings:?}");
    }

    #[test]
    fn two_hands_run_the_coarse_stage_first() {
        let f = both();
        assert_eq!(f.hands.len(), 2);
        let mut pose0 = f.scene.body_pose.clone();
        for side in Side::BOTH {
            pose0 = opened(&f.model, &pose0, side, 10.0);
            // Nudge each elbow so the arms have something to fix.
            let j = Joint::Elbow(side);
            let e = pose0.get(&f.model, j);
            pose0.set(&f.model, j, e + Vec3::new(0.0, 0.04, 0.0));
        }
        let config = RefineConfig::default();
        let mut warnings = Vec::new();
        let out = refine_grasp(
            &f.model,
            &pose0,
            &f.scene.camera,
            &f.scene.object_camera,
            &f.sdf,
            &f.hands,
            &config,
            &mut warnings,
        )
        .unwrap();
        let coarse = out.coarse.as_ref().expect("the coarse stage runs for two hands");
        eprintln!(
            "two hands: coarse cont {:.3e} -> {:.3e}, fine cont {:.3e} -> {:.3e}, hands {:?}, warnings {warnings:?}",
            coarse.start.cont, coarse.best.cont, out.fine.start.cont, out.fine.best.cont, out.hands
        );
        assert_eq!(coarse.total.len(), config.coarse_iterations as usize + 1);
        assert_eq!(out.fine.total.len(), config.iterations as usize + 1);
        assert_eq!(out.iterations, config.coarse_iterations + config.iterations);
        assert!(pose_is_finite(&out.pose));
        assert!(coarse.best.cont < coarse.start.cont);
        // Fingers are frozen in the coarse stage: its regularisation only sees the arms.
        for h in &out.hands {
            assert!(h.contact_mean_mm[1] < h.contact_mean_mm[0], "{h:?}");
            assert!(h.pd_mean_mm[1] <= 3.0, "{h:?}");
        }
    }

    #[test]
    fn bad_inputs_are_errors_and_no_hand_is_a_no_op() {
        let f = right();
        let (pose, cam, obj, sdf) = (&f.scene.body_pose, &f.scene.camera, &f.scene.object_camera, &f.sdf);
        let config = RefineConfig::default();
        let mut w = Vec::new();
        let mut bad = f.hands.clone();
        bad[0].pairs.push((0, SurfacePoint::vertex(obj.positions.len() as u32)));
        let e = refine_grasp(&f.model, pose, cam, obj, sdf, &bad, &config, &mut w).unwrap_err();
        assert_eq!(e.stage, StageId::Refine);
        assert!(e.message.contains("out of range"), "{e}");
        let twice = vec![f.hands[0].clone(), f.hands[0].clone()];
        assert!(refine_grasp(&f.model, pose, cam, obj, sdf, &twice, &config, &mut w).is_err());
        let swapped = RefineConfig { object_scale_lo: 1.1, object_scale_hi: 0.9, ..config.clone() };
        assert!(refine_grasp(&f.model, pose, cam, obj, sdf, &f.hands, &swapped, &mut w).is_err());

        let out = refine_grasp(&f.model, pose, cam, obj, sdf, &[], &config, &mut w).unwrap();
        assert_eq!(&out.pose, pose);
        assert!(w.iter().any(|w| w.message.contains("nothing refined")));
    }

    #[test]
    fn a_non_finite_loss_stops_and_keeps_a_finite_pose() {
        let f = right();
        let pose0 = opened(&f.model, &f.scene.body_pose, Side::Right, 6.0);
        // The late penetration weight is NaN: the iterations after the switch are non-finite.
        let config = RefineConfig {
            w_penetration_late: f64::NAN,
            iterations: 60,
            penetration_switch: 30,
            ..Default::default()
        };
        let mut warnings = Vec::new();
        let out = refine_grasp(
            &f.model,
            &pose0,
            &f.scene.camera,
            &f.scene.object_camera,
            &f.sdf,
            &f.hands,
            &config,
            &mut warnings,
        )
        .unwrap();
        assert!(pose_is_finite(&out.pose) && out.object_scale.is_finite());
        assert!(out.fine.stopped_early);
        assert_eq!((out.fine.total.len(), out.fine.steps), (30, 30), "stops at the first NaN loss");
        assert!(warnings.iter().any(|w| w.message.contains("non-finite")), "{warnings:?}");
        // The selection objective is NaN throughout, so nothing beats the start.
        assert_eq!(out.pose, pose0);
    }

    /// `cargo test --release --lib pipeline::refine -- --ignored timing --nocapture`
    #[test]
    #[ignore]
    fn timing() {
        for (label, f) in [("one hand", right()), ("two hands", both())] {
            let mut pose0 = f.scene.body_pose.clone();
            for h in &f.hands {
                pose0 = opened(&f.model, &pose0, h.side, 10.0);
            }
            let mut best = f64::INFINITY;
            for _ in 0..3 {
                let mut warnings = Vec::new();
                let t = std::time::Instant::now();
                let out = refine_grasp(
                    &f.model,
                    &pose0,
                    &f.scene.camera,
                    &f.scene.object_camera,
                    &f.sdf,
                    &f.hands,
                    &RefineConfig::default(),
                    &mut warnings,
                )
                .unwrap();
                best = best.min(t.elapsed().as_secs_f64());
                assert!(pose_is_finite(&out.pose));
            }
            let n: usize = f.hands.iter().map(|h| f.model.hand_region(h.side).len()).sum();
            eprintln!("{label}: {:.1} ms ({n} hand-region vertices)", 1e3 * best);
        }
        // Where one fine iteration of one hand goes.
        let f = right();
        let config = RefineConfig::default();
        let problem = Problem::new(
            &f.model,
            &f.scene.body_pose,
            &f.scene.camera,
            &f.scene.object_camera,
            &f.sdf,
            &f.hands,
            &config,
        )
        .unwrap();
        let mut ws = Workspace::new(&f.model, &f.scene.body_pose, &problem);
        let params = problem.params_from_pose(&f.scene.body_pose);
        let n = 2000;
        let time = |label: &str, ws: &mut Workspace, run: &mut dyn FnMut(&mut Workspace)| {
            let t = std::time::Instant::now();
            for _ in 0..n {
                run(ws);
            }
            eprintln!("{label}: {:.2} µs", 1e6 * t.elapsed().as_secs_f64() / n as f64);
        };
        let hand = &problem.hands[0];
        time("set_skeleton", &mut ws, &mut |ws| problem.set_skeleton(&params, ws));
        time("skin", &mut ws, &mut |ws| f.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed));
        time("sdf", &mut ws, &mut |ws| {
            let mut acc = 0.0;
            for &li in &hand.region {
                acc += f.sdf.scaled_value_and_gradient(ws.posed[li as usize], 1.0).value;
            }
            std::hint::black_box(acc);
        });
        let w = Schedule::fine(&config).weights(0);
        time("evaluate", &mut ws, &mut |ws| {
            problem.evaluate(&params, w, true, ws, false);
        });
        time("evaluate + gradient", &mut ws, &mut |ws| {
            problem.evaluate(&params, w, true, ws, true);
        });
        eprintln!(
            "{} joints, {} dirty, {} vertices",
            f.model.num_joints(),
            problem.dirty.len(),
            hand.vertices.len()
        );
    }
}
