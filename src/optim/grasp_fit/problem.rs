//! The fixed data of one grasp fit, its parameter vector and the buffers reused by every
//! evaluation.
//!
//! Parameters: per hand, the axis-angle vectors of its [`JOINTS_PER_HAND`] joints (shoulder,
//! elbow, wrist, then the 15 finger joints in MANO order), hands in input order; last, the `u` of
//! the object scale `s_o = lo + (hi − lo) σ(u)` ([`ScaleParam`]).

use glam::{DQuat, DVec3, Vec2, Vec3};

use super::{
    ContactTerm, EvidenceOptions, FitStage, GraspFitError, GraspFitInputs, GraspFitOptions, RefineHand,
};
use crate::body::layout::FINGER_JOINT_KEYPOINTS;
use crate::body::{
    BodyModel, BodyPose, Finger, HandLimits, Joint, PackedSkin, PoseGradient, PosedSkeleton, Side,
    SkinnedPoint, VjpScratch,
};
use crate::camera::CameraIntrinsics;
use crate::geometry::{SdfGrid, TriMesh};

/// Joints refined per hand: shoulder, elbow, wrist, then the 15 finger joints in MANO order.
pub(super) const JOINTS_PER_HAND: usize = 18;
/// Parameters per hand (axis-angle of each joint).
pub(super) const PARAMS_PER_HAND: usize = 3 * JOINTS_PER_HAND;
/// Arm joints at the front of each hand's joint list.
pub(super) const ARM_JOINTS: usize = 3;
/// Keypoint-like points per hand: the 15 finger joints, then shoulder, elbow, wrist.
pub(super) const POINTS_PER_HAND: usize = 18;

/// The bounded object scale `s = lo + (hi − lo) σ(u)`.
#[derive(Clone, Copy, Debug)]
pub(super) struct ScaleParam {
    lo: f64,
    hi: f64,
}

impl ScaleParam {
    pub(super) fn value(self, u: f64) -> f64 {
        self.lo + (self.hi - self.lo) * sigmoid(u)
    }

    /// `ds/du`.
    pub(super) fn derivative(self, u: f64) -> f64 {
        let s = sigmoid(u);
        (self.hi - self.lo) * s * (1.0 - s)
    }

    /// The `u` of scale `s` (clamped into the open range).
    pub(super) fn inverse(self, s: f64) -> f64 {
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

/// One hand's fixed data.
#[derive(Clone, Debug)]
pub(super) struct HandProblem {
    pub(super) side: Side,
    /// Shoulder, elbow, wrist, 15 finger joints (model indices).
    pub(super) joints: [usize; JOINTS_PER_HAND],
    /// Body-model vertices posed each iteration: the hand region, pair and palm vertices.
    pub(super) vertices: Vec<u32>,
    /// `vertices` packed for posing (`None` for a model with blend shapes).
    pub(super) skin: Option<PackedSkin>,
    /// Positions in `vertices` of the hand region (penetration).
    pub(super) region: Vec<u32>,
    /// Pairs: position in `vertices`, unscaled object vertex.
    pub(super) pairs: Vec<(u32, Vec3)>,
    /// Positions in `vertices` of the palm (nearest-surface contact).
    pub(super) palm: Vec<u32>,
    pub(super) contact: ContactTerm,
    /// Finger joints (15) then shoulder, elbow, wrist.
    pub(super) points: [SkinnedPoint; POINTS_PER_HAND],
    /// WiLoR keypoints for the fingers; the stage's starting projections for the arm.
    pub(super) targets: [Vec2; POINTS_PER_HAND],
    /// MSE weights (0 for a keypoint left out).
    pub(super) point_weights: [f32; POINTS_PER_HAND],
    /// The WiLoR keypoints of the 15 finger joints as given (`targets` may be them aligned).
    pub(super) finger_keypoints: [Vec2; 15],
    /// The palm's keypoints (wrist and the four finger MCPs, OpenPose 0, 5, 9, 13, 17): points,
    /// WiLoR positions and confidences (0: left out).
    pub(super) palm_points: [SkinnedPoint; 5],
    pub(super) palm_keypoints: [Vec2; 5],
    pub(super) palm_weights: [f32; 5],
    /// `R⁰` of each joint (the stage's start).
    pub(super) reference: [DQuat; JOINTS_PER_HAND],
    /// The anatomical limits of the 15 finger joints.
    pub(super) limits: HandLimits,
    /// Per closing finger: positions in `vertices` of its middle and distal segments.
    pub(super) closing: Vec<Vec<u32>>,
    /// Per joint (shoulder, elbow, wrist, fingers): the barrier threshold `τ`, radians.
    pub(super) barrier_tau: [f64; JOINTS_PER_HAND],
    /// The fingers the evidence rule loosened for the fine stage (OpenPose order).
    pub(super) evidence_fingers: Vec<Finger>,
}

/// Everything the loss needs, fixed over a run.
pub(super) struct Problem<'a> {
    pub(super) model: &'a BodyModel,
    pub(super) camera: &'a CameraIntrinsics,
    pub(super) sdf: &'a SdfGrid,
    /// The camera-space object at `s_o = 1` (the contact guard's exact distances).
    pub(super) object: &'a TriMesh,
    /// The grid is of the object divided by this: lookups use the scale `sdf_base · s_o`.
    pub(super) sdf_base: f32,
    pub(super) hands: Vec<HandProblem>,
    /// Joints whose transforms depend on a refined rotation, ascending (parents first).
    pub(super) dirty: Vec<usize>,
    pub(super) epsilon: f32,
    /// A Lipschitz constant of the grid SDF ([`SdfGrid::lipschitz_bound`]), for skipping vertices
    /// that cannot be deeper than the margin.
    pub(super) lipschitz: f32,
    pub(super) scale: ScaleParam,
    pub(super) reg_arms: f64,
    pub(super) reg_fingers: f64,
    pub(super) barrier_power: f64,
    pub(super) barrier_alpha: f64,
    pub(super) joint_limits: f64,
    pub(super) hinge: f64,
    pub(super) scale_anchor: f64,
    pub(super) contact_hands: usize,
    /// The joints pinned at their start ([`GraspFitOptions::fixed`]).
    pub(super) fixed: super::FixedJoints,
    /// [`GraspFitOptions::contact_guard`].
    pub(super) contact_guard: bool,
}

/// Reused buffers.
pub(super) struct Workspace {
    pub(super) skel: PosedSkeleton,
    pub(super) posed: Vec<Vec3>,
    pub(super) d_vertices: Vec<Vec3>,
    pub(super) active_ids: Vec<u32>,
    pub(super) active_grads: Vec<Vec3>,
    pub(super) d_points: [Vec3; POINTS_PER_HAND],
    pub(super) scratch: VjpScratch,
    pub(super) vjp: PoseGradient,
    pub(super) grad: Vec<f64>,
    /// Per hand and hand-region vertex: the unscaled-object point `q = v / s_o` and `S_0(q)` where
    /// its SDF was last evaluated (`−∞`: never).
    pub(super) pen_cache: Vec<Vec<(Vec3, f32)>>,
}

impl Workspace {
    pub(super) fn new(model: &BodyModel, pose: &BodyPose, problem: &Problem<'_>) -> Self {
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

/// Checks the options and the pose.
fn check_options(options: &GraspFitOptions, pose: &BodyPose) -> Result<(), GraspFitError> {
    let (lo, hi) = options.object_scale;
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
        return Err(GraspFitError::BadObjectScaleRange { lo, hi });
    }
    for (stage, lr) in [(FitStage::Fine, options.fine.lr), (FitStage::Coarse, options.coarse.lr)] {
        if !(lr.is_finite() && lr > 0.0) {
            return Err(GraspFitError::BadLearningRate { stage, lr });
        }
    }
    let eps = options.penetration_epsilon_mm;
    if !(eps.is_finite() && eps >= 0.0) {
        return Err(GraspFitError::BadPenetrationMargin(eps));
    }
    for deg in [options.finger_barrier_deg, options.closing_barrier_deg] {
        let tau = deg.to_radians();
        if !(tau.is_finite() && tau > 0.0) {
            return Err(GraspFitError::BadFingerBarrier(deg));
        }
    }
    let e = &options.evidence;
    for (field, value) in [
        ("evidence_barrier_deg", e.barrier_deg),
        ("evidence_keypoint_gain", e.keypoint_gain),
        ("evidence_noise_factor", e.noise_factor),
        ("evidence_floor_px", e.floor_px),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(GraspFitError::BadEvidence { field, value });
        }
    }
    if pose.rotations.iter().any(|r| !r.is_finite()) || !pose.translation.is_finite() {
        return Err(GraspFitError::PoseNotFinite);
    }
    Ok(())
}

/// Checks that `hand`'s pair and palm vertices exist and that its side is not taken by `earlier`.
fn check_hand(
    hand: &RefineHand,
    earlier: &[RefineHand],
    body_vertices: usize,
    object_len: usize,
) -> Result<(), GraspFitError> {
    let side = hand.side;
    if earlier.iter().any(|o| o.side == side) {
        return Err(GraspFitError::HandListedTwice(side));
    }
    if let Some(&(vertex, o)) = hand.pairs.iter().find(|&&(v, o)| {
        v as usize >= body_vertices
            || o.vertices.iter().any(|&j| j as usize >= object_len)
            || !o.weights.iter().all(|w| w.is_finite())
    }) {
        return Err(GraspFitError::PairOutOfRange {
            side,
            vertex,
            object_vertices: o.vertices,
            body_vertices,
            object_len,
        });
    }
    if let Some(&vertex) = hand.palm_vertices.iter().find(|&&v| v as usize >= body_vertices) {
        return Err(GraspFitError::PalmVertexOutOfRange { side, vertex, body_vertices });
    }
    Ok(())
}

impl<'a> Problem<'a> {
    pub(super) fn new(inputs: &GraspFitInputs<'a>, options: &GraspFitOptions) -> Result<Self, GraspFitError> {
        let GraspFitInputs { model, pose, camera, object, sdf, sdf_scale, hands } = *inputs;
        check_options(options, pose)?;
        let nv = model.num_vertices();
        let no = object.positions.len();
        let mut dirty_flags = vec![false; model.num_joints()];
        let mut out = Vec::with_capacity(hands.len());
        for (h, hand) in hands.iter().enumerate() {
            check_hand(hand, &hands[..h], nv, no)?;
            let side = hand.side;
            let hand_joints = model.hand_joints(side);
            let mut joints = [0usize; JOINTS_PER_HAND];
            joints[0] = model.joint(Joint::Shoulder(side));
            joints[1] = model.joint(Joint::Elbow(side));
            joints[2..].copy_from_slice(&hand_joints);
            for (j, flag) in dirty_flags.iter_mut().enumerate() {
                *flag |= model.is_ancestor_or_self(joints[0], j);
            }

            let contact = if !hand.pairs.is_empty() && !hand.nearest_surface {
                ContactTerm::Pairs
            } else if !hand.palm_vertices.is_empty() && !hand.closing_palm {
                ContactTerm::Surface
            } else if !hand.pairs.is_empty() {
                ContactTerm::Pairs
            } else {
                ContactTerm::None
            };
            let region_ids = model.hand_region(side);
            let mut vertices: Vec<u32> = region_ids.clone();
            if contact == ContactTerm::Pairs {
                vertices.extend(hand.pairs.iter().map(|p| p.0));
            }
            if contact == ContactTerm::Surface || hand.closing_palm {
                vertices.extend_from_slice(&hand.palm_vertices);
            }
            vertices.sort_unstable();
            vertices.dedup();
            let local = |v: u32| vertices.binary_search(&v).expect("vertex listed") as u32;
            let region: Vec<u32> = region_ids.iter().map(|&v| local(v)).collect();
            // A closing finger's candidates: the region vertices weighted most on its level-2 or
            // level-3 joint.
            let mut closing: Vec<Vec<u32>> = hand
                .closing_fingers
                .iter()
                .map(|&finger| {
                    let segs = [model.hand_joint(side, finger, 2), model.hand_joint(side, finger, 3)];
                    region_ids
                        .iter()
                        .filter(|&&v| {
                            let inf = &model.weights[v as usize];
                            let top = inf.iter().max_by(|a, b| a.1.total_cmp(&b.1)).map(|(j, _)| j);
                            top.is_some_and(|j| segs.contains(&j))
                        })
                        .map(|&v| local(v))
                        .collect::<Vec<u32>>()
                })
                .filter(|c| !c.is_empty())
                .collect();
            if hand.closing_palm && !hand.palm_vertices.is_empty() {
                let mut palm: Vec<u32> = hand.palm_vertices.iter().map(|&v| local(v)).collect();
                palm.sort_unstable();
                palm.dedup();
                closing.push(palm);
            }
            let pairs: Vec<(u32, Vec3)> = if contact == ContactTerm::Pairs {
                hand.pairs
                    .iter()
                    .map(|&(v, o)| (local(v), o.at(&object.positions).expect("checked above")))
                    .collect()
            } else {
                Vec::new()
            };
            let palm: Vec<u32> = if contact == ContactTerm::Surface {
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
            let finger_keypoints = std::array::from_fn(|k| targets[k]);
            let palm_ids = [0usize, 5, 9, 13, 17];
            let palm_points = palm_ids.map(|i| kp_points[i]);
            let palm_keypoints = palm_ids.map(|i| hand.keypoints[i]);
            let palm_weights = palm_ids.map(|i| if valid(i) { hand.confidences[i] } else { 0.0 });
            out.push(HandProblem {
                side,
                joints,
                skin: model.packed_skin(&vertices),
                vertices,
                region,
                pairs,
                palm,
                contact,
                points,
                targets,
                point_weights,
                finger_keypoints,
                palm_points,
                palm_keypoints,
                palm_weights,
                reference: [DQuat::IDENTITY; JOINTS_PER_HAND],
                limits: HandLimits::new(model, side),
                closing,
                barrier_tau: std::array::from_fn(|k| {
                    let closing_joint = k >= ARM_JOINTS
                        && hand.closing_fingers.iter().any(|f| f.mano_index() == (k - ARM_JOINTS) / 3);
                    if closing_joint {
                        options.closing_barrier_deg.to_radians()
                    } else {
                        options.finger_barrier_deg.to_radians()
                    }
                }),
                evidence_fingers: Vec::new(),
            });
        }
        let dirty = dirty_flags.iter().enumerate().filter(|(_, d)| **d).map(|(j, _)| j).collect();
        let contact_hands =
            out.iter().filter(|h| h.contact != ContactTerm::None || !h.closing.is_empty()).count();
        let (lo, hi) = options.object_scale;
        Ok(Self {
            model,
            camera,
            sdf,
            object,
            sdf_base: sdf_scale as f32,
            hands: out,
            dirty,
            epsilon: (options.penetration_epsilon_mm * 1e-3) as f32,
            lipschitz: sdf.lipschitz_bound(),
            scale: ScaleParam { lo, hi },
            reg_arms: options.reg_arms,
            reg_fingers: options.reg_fingers,
            barrier_power: options.finger_barrier_power,
            barrier_alpha: options.finger_barrier_scale,
            joint_limits: options.joint_limits,
            hinge: options.hinge_prior,
            scale_anchor: options.object_scale_anchor,
            contact_hands,
            fixed: options.fixed,
            contact_guard: options.contact_guard,
        })
    }

    pub(super) fn num_params(&self) -> usize {
        PARAMS_PER_HAND * self.hands.len() + 1
    }

    /// Whether parameter `i` belongs to a pinned joint.
    pub(super) fn is_fixed_param(&self, i: usize) -> bool {
        let h = i / PARAMS_PER_HAND;
        self.hands.get(h).is_some_and(|hand| self.fixed.is_fixed(hand.side, (i % PARAMS_PER_HAND) / 3))
    }

    pub(super) fn scale_index(&self) -> usize {
        PARAMS_PER_HAND * self.hands.len()
    }

    pub(super) fn params_from_pose(&self, pose: &BodyPose) -> Vec<f64> {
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

    pub(super) fn pose_from_params(&self, pose: &BodyPose, params: &[f64]) -> BodyPose {
        let mut out = pose.clone();
        for (h, hand) in self.hands.iter().enumerate() {
            for (k, &j) in hand.joints.iter().enumerate() {
                out.set_model_joint(j, joint_param(params, h, k));
            }
        }
        out
    }

    /// The posed positions of `hand`'s vertices under `ws.skel`, into `ws.posed`.
    pub(super) fn pose_vertices(&self, hand: &HandProblem, ws: &mut Workspace) {
        match &hand.skin {
            Some(skin) => skin.pose(&ws.skel, &mut ws.posed),
            None => self.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed),
        }
    }

    /// Poses `ws.skel` at `params`.
    pub(super) fn set_skeleton(&self, params: &[f64], ws: &mut Workspace) {
        for (h, hand) in self.hands.iter().enumerate() {
            for (k, &j) in hand.joints.iter().enumerate() {
                ws.skel.set_joint_rotation(j, joint_param(params, h, k));
            }
        }
        ws.skel.update_transforms(self.model, &self.dirty);
    }

    /// Makes `params` the stage's start: the regularisation reference and the arm anchors.
    pub(super) fn set_reference(&mut self, params: &[f64], ws: &mut Workspace) {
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
}

/// The 2D similarity `b ≈ cb + z (a − ca)` (z a complex number as `(zr, zi)`) that takes the
/// palm's keypoints `a` onto its projections `b`, confidence-weighted least squares, and its
/// weighted mean squared residual per point (px²).
#[derive(Clone, Copy, Debug)]
struct PalmSimilarity {
    ca: glam::DVec2,
    cb: glam::DVec2,
    z: glam::DVec2,
    residual_px2: f64,
}

impl PalmSimilarity {
    fn apply(&self, a: Vec2) -> Vec2 {
        let d = a.as_dvec2() - self.ca;
        let (zr, zi) = (self.z.x, self.z.y);
        (self.cb + glam::DVec2::new(zr * d.x - zi * d.y, zi * d.x + zr * d.y)).as_vec2()
    }

    /// Fits the similarity to `(a, b, w)`; `None` with fewer than two points or a degenerate
    /// spread.
    fn fit(pairs: &[(glam::DVec2, glam::DVec2, f64)]) -> Option<Self> {
        let sw: f64 = pairs.iter().map(|p| p.2).sum();
        if pairs.len() < 2 || sw.is_nan() || sw <= 0.0 {
            return None;
        }
        let ca = pairs.iter().map(|&(a, _, w)| w * a).sum::<glam::DVec2>() / sw;
        let cb = pairs.iter().map(|&(_, b, w)| w * b).sum::<glam::DVec2>() / sw;
        // z = Σ w conj(a') b' / Σ w |a'|², complex numbers as 2D vectors.
        let (mut re, mut im, mut aa) = (0.0, 0.0, 0.0);
        for &(a, b, w) in pairs {
            let (a, b) = (a - ca, b - cb);
            re += w * (a.x * b.x + a.y * b.y);
            im += w * (a.x * b.y - a.y * b.x);
            aa += w * a.length_squared();
        }
        if aa.is_nan() || aa <= 0.0 {
            return None;
        }
        let mut sim = Self { ca, cb, z: glam::DVec2::new(re / aa, im / aa), residual_px2: 0.0 };
        sim.residual_px2 = pairs
            .iter()
            .map(|&(a, b, w)| w * (sim.apply(a.as_vec2()).as_dvec2() - b).length_squared())
            .sum::<f64>()
            / sw;
        Some(sim)
    }
}

/// The fraction of pure keypoint noise a 4-parameter similarity fitted to five 2D points leaves
/// in their residual: (10 − 4) / 10 of the coordinates' degrees of freedom.
const PALM_RESIDUAL_DOF_FRACTION: f64 = 0.6;

impl Problem<'_> {
    /// Before the fine stage, for every hand: with `align`, the palm-aligned keypoints (the finger
    /// keypoints mapped by the 2D similarity — scale, rotation, translation; least squares,
    /// confidence-weighted — that takes the palm's WiLoR keypoints onto the palm's projections at
    /// `params`). The palm is rigid in the model, so what separates its keypoints from its
    /// projections is the placement of the hand (its depth, wrist position and roll), not the
    /// fingers; without the alignment the fingers bend to make up for it. Then the evidence rule
    /// (when `evidence.barrier_deg > 0`): a finger whose two keypoints that its own joints move
    /// (OpenPose `4f + 2`, `4f + 3`: the joints after its base) lie farther from its
    /// projections, RMS, than `max(noise_factor σ̂, floor_px)` gets the loosened barrier and
    /// keypoint gain. `σ̂²`, the mean squared residual per point that pure keypoint noise gives,
    /// is estimated from the palm similarity's own residual, which keeps
    /// [`PALM_RESIDUAL_DOF_FRACTION`] of it. A hand with fewer than two palm keypoints keeps its
    /// targets and its barrier.
    pub(super) fn align_finger_targets(
        &mut self,
        params: &[f64],
        ws: &mut Workspace,
        align: bool,
        evidence: &EvidenceOptions,
    ) {
        self.set_skeleton(params, ws);
        for hand in &mut self.hands {
            let mut pairs = [(glam::DVec2::ZERO, glam::DVec2::ZERO, 0.0f64); 5];
            let mut n = 0;
            for k in 0..5 {
                let w = f64::from(hand.palm_weights[k]);
                let Some(b) = self.camera.project(self.model.point_position(&ws.skel, hand.palm_points[k]))
                else {
                    continue;
                };
                if w <= 0.0 {
                    continue;
                }
                pairs[n] = (hand.palm_keypoints[k].as_dvec2(), b.as_dvec2(), w);
                n += 1;
            }
            let Some(sim) = PalmSimilarity::fit(&pairs[..n]) else { continue };
            if align {
                for k in 0..15 {
                    if hand.point_weights[k] > 0.0 {
                        hand.targets[k] = sim.apply(hand.finger_keypoints[k]);
                    }
                }
            }
            if evidence.barrier_deg <= 0.0 {
                continue;
            }
            let noise = (sim.residual_px2 / PALM_RESIDUAL_DOF_FRACTION).sqrt();
            let threshold = (evidence.noise_factor * noise).max(evidence.floor_px);
            for (f, &finger) in Finger::OPENPOSE_ORDER.iter().enumerate() {
                // Points 3f + 1, 3f + 2 of the finger-joint list: the finger's second and third
                // joints, which its first and second rotations move (its base is on the palm).
                let moved = [3 * f + 1, 3 * f + 2];
                let (mut se, mut sw) = (0.0f64, 0.0f64);
                for &k in &moved {
                    let wk = f64::from(hand.point_weights[k]);
                    let x = self.model.point_position(&ws.skel, hand.points[k]);
                    let Some(q) = self.camera.project(x) else { continue };
                    if wk > 0.0 {
                        se += wk * f64::from((q - hand.targets[k]).length_squared());
                        sw += wk;
                    }
                }
                if sw <= 0.0 || (se / sw).sqrt() <= threshold {
                    continue;
                }
                hand.evidence_fingers.push(finger);
                for &k in &moved {
                    hand.point_weights[k] *= evidence.keypoint_gain as f32;
                }
                let first = ARM_JOINTS + 3 * finger.mano_index();
                for tau in &mut hand.barrier_tau[first..first + 3] {
                    *tau = tau.max(evidence.barrier_deg.to_radians());
                }
            }
        }
    }
}

pub(super) fn joint_param(params: &[f64], h: usize, k: usize) -> Vec3 {
    joint_param_f64(params, h, k).as_vec3()
}

pub(super) fn joint_param_f64(params: &[f64], h: usize, k: usize) -> DVec3 {
    let i = PARAMS_PER_HAND * h + 3 * k;
    DVec3::new(params[i], params[i + 1], params[i + 2])
}
